"""The hopper controller as whole-array numpy passes: the reference the compiled one must match.

This is :class:`herdsman.controller.locomotion.hopper.HopperLocomotion` as it was written before its
per-hopper work moved into one compiled pass (numba): the same laws, as masks and
``np.where`` over the group. ``tests/locomotion/test_hopper_kernel.py`` runs both side by
side along hopping runs and checks they agree.
"""

from __future__ import annotations

import math

import numpy as np

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
    compact_index,
)
from herdsman.controller.joint import JointGains, pd_efforts
from herdsman.controller.locomotion._indexing import model_joints
from herdsman.controller.locomotion.hopper import (
    HopperGains,
    hip_angles_for,
    rotation_from_rpy,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import HIP_PITCH, HIP_ROLL, HOPPER, LEG, YAW_WHEEL


class HopperLocomotionReference:
    """The hopper controller as whole-array numpy operations (its original formulation).

    Args:
        spec: The plant's spec; its ``hopper`` robots are driven.
        gains: Controller gains.

    Raises:
        SpecError: a hopper without its four joints.
    """

    def __init__(self, spec: PlantSpec, *, gains: HopperGains | None = None) -> None:
        self._gains = gains if gains is not None else HopperGains()
        robots = spec.robots_with_model(HOPPER)
        self._robots = robots
        roll = model_joints(spec, robots, HIP_ROLL, HOPPER)
        pitch = model_joints(spec, robots, HIP_PITCH, HOPPER)
        leg = model_joints(spec, robots, LEG, HOPPER)
        wheel = model_joints(spec, robots, YAW_WHEEL, HOPPER)
        self._roll, self._pitch = compact_index(roll), compact_index(pitch)
        self._leg, self._wheel = compact_index(leg), compact_index(wheel)
        self._robot_index = compact_index(robots)
        n = robots.size
        g = self._gains
        self._leg_max_m = spec.joint_position_max[leg].copy()
        self._hip_min_rad = np.concatenate(
            (spec.joint_position_min[roll], spec.joint_position_min[pitch])
        )
        self._hip_max_rad = np.concatenate(
            (spec.joint_position_max[roll], spec.joint_position_max[pitch])
        )
        self._thrust_max_n = g.thrust_max_fraction * spec.joint_effort_limit[leg]
        self._flight_gains = JointGains(
            stiffness=np.full(2 * n, g.flight_hip_stiffness_n_m_rad),
            damping=np.full(2 * n, g.flight_hip_damping_n_m_s_rad),
            effort_limit=np.concatenate(
                (spec.joint_effort_limit[roll], spec.joint_effort_limit[pitch])
            ),
        )
        self._stance_gains = JointGains(
            stiffness=np.full(2 * n, g.stance_hip_stiffness_n_m_rad),
            damping=np.full(2 * n, g.stance_hip_damping_n_m_s_rad),
            effort_limit=self._flight_gains.effort_limit,
        )
        self._wheel_limit = spec.joint_effort_limit[wheel].copy()
        self._max_speed_m_s = spec.max_speed_m_s[robots].copy()
        # Per-hopper memory.
        self.in_stance: BoolArray = np.zeros(n, dtype=np.bool_)
        self.stance_time_s = np.full(n, g.stance_time_s)
        self.thrust_n = np.minimum(np.full(n, g.thrust_initial_n), self._thrust_max_n)
        self.thrust_loss_n = self.thrust_n.copy()
        """Learned thrust that replaces the losses of one hop (N)."""
        self.apex_height_m = np.full(n, np.nan)
        """Last measured apex height of the hip above its lift-off height (m), NaN before."""
        self._stance_start_s = np.zeros(n)
        self._liftoff_z_m = np.full(n, np.nan)
        self._last_vz_m_s = np.zeros(n)
        self._speed_integral_m = np.zeros((n, 2))
        self._last_time_s = math.nan

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots this controller drives."""
        return self._robots

    @property
    def gains(self) -> HopperGains:
        """The controller's gains."""
        return self._gains

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write EFFORT commands for every hopper joint into ``commands``.

        Args:
            state: State of the whole group.
            desired: Desired velocity of every robot of the spec.
            commands: Commands of the whole plant, (J,), modified in place.
        """
        if self._robots.size == 0:
            return
        g = self._gains
        robots = self._robot_index
        rpy = state.attitude_rpy_rad[robots]
        position = state.position_world_m[robots]
        velocity = state.velocity_world_m_s[robots]
        omega_world = state.angular_velocity_world_rad_s[robots]
        q_roll = state.joint_position[self._roll]
        q_pitch = state.joint_position[self._pitch]
        leg_m = state.joint_position[self._leg]
        leg_rate = state.joint_velocity[self._leg]
        hip_position = np.concatenate((q_roll, q_pitch))
        hip_velocity = np.concatenate(
            (state.joint_velocity[self._roll], state.joint_velocity[self._pitch])
        )
        yaw = rpy[:, 2]
        heading = desired.heading_rad[robots]
        speed = desired.speed_m_s[robots]
        wanted = np.isfinite(heading) & np.isfinite(speed)
        heading = np.where(wanted, heading, np.where(np.isfinite(yaw), yaw, 0.0))
        speed = np.where(wanted, np.clip(speed, 0.0, self._max_speed_m_s), 0.0)

        self._update_phases(state.time_s, position[:, 2], velocity[:, 2], leg_m)
        stance = self.in_stance

        rotation = rotation_from_rpy(rpy)
        omega_body = np.einsum("rji,rj->ri", rotation, omega_world)

        # 2. Foot placement, in the desired heading's frame (along, across).
        cos_h, sin_h = np.cos(heading), np.sin(heading)
        along = velocity[:, 0] * cos_h + velocity[:, 1] * sin_h
        across = -velocity[:, 0] * sin_h + velocity[:, 1] * cos_h
        half_stance = 0.5 * self.stance_time_s
        elapsed_s = state.time_s - self._last_time_s
        self._last_time_s = state.time_s
        if math.isfinite(elapsed_s) and elapsed_s > 0.0:
            # Accumulated in the world frame, so a turn does not scramble it.
            error_world = velocity[:, :2] - speed[:, None] * np.stack((cos_h, sin_h), axis=1)
            error_world = np.where(np.isfinite(error_world), error_world, 0.0)
            bound = g.speed_integral_limit_m
            self._speed_integral_m = np.clip(
                self._speed_integral_m + g.speed_integral_gain_1_s * elapsed_s * error_world,
                -bound,
                bound,
            )
        integral_x, integral_y = self._speed_integral_m[:, 0], self._speed_integral_m[:, 1]
        integral_along = integral_x * cos_h + integral_y * sin_h
        integral_across = -integral_x * sin_h + integral_y * cos_h
        foot_along = along * half_stance + g.speed_gain_s * (along - speed) + integral_along
        foot_across = across * half_stance + g.speed_gain_s * across + integral_across
        offset = np.hypot(foot_along, foot_across)
        shrink = np.minimum(1.0, g.max_foot_offset_m / np.maximum(offset, 1e-12))
        foot_along *= shrink
        foot_across *= shrink
        length = np.maximum(leg_m, 1e-3)
        foot_world = np.empty((leg_m.size, 3))
        foot_world[:, 0] = foot_along * cos_h - foot_across * sin_h
        foot_world[:, 1] = foot_along * sin_h + foot_across * cos_h
        foot_world[:, 2] = -np.sqrt(np.maximum(length**2 - (offset * shrink) ** 2, 1e-6))
        foot_world /= np.linalg.norm(foot_world, axis=1, keepdims=True)
        flight_roll, flight_pitch = hip_angles_for(np.einsum("rji,rj->ri", rotation, foot_world))

        # 3. Stance: the hip angles at which the body would be level, the leg staying put.
        leg_body = np.stack(
            (
                -np.sin(q_pitch),
                np.cos(q_pitch) * np.sin(q_roll),
                -np.cos(q_pitch) * np.cos(q_roll),
            ),
            axis=1,
        )
        leg_world = np.einsum("rij,rj->ri", rotation, leg_body)
        cos_y, sin_y = np.cos(yaw), np.sin(yaw)
        leg_level = np.stack(
            (
                cos_y * leg_world[:, 0] + sin_y * leg_world[:, 1],
                -sin_y * leg_world[:, 0] + cos_y * leg_world[:, 1],
                leg_world[:, 2],
            ),
            axis=1,
        )
        level_roll, level_pitch = hip_angles_for(leg_level)
        # Body rate about the two hip axes (roll: body x; pitch: the rolled y axis).
        rate_roll = omega_body[:, 0]
        rate_pitch = omega_body[:, 1] * np.cos(q_roll) + omega_body[:, 2] * np.sin(q_roll)

        stance2 = np.concatenate((stance, stance))
        target = np.where(
            stance2,
            np.concatenate((level_roll, level_pitch)),
            np.concatenate((flight_roll, flight_pitch)),
        )
        target = np.clip(target, self._hip_min_rad, self._hip_max_rad)
        target_rate = np.where(stance2, hip_velocity + np.concatenate((rate_roll, rate_pitch)), 0.0)
        hip_stance = pd_efforts(
            self._stance_gains,
            target_position=target,
            position=hip_position,
            velocity=hip_velocity,
            target_velocity=target_rate,
        )
        hip_flight = pd_efforts(
            self._flight_gains,
            target_position=target,
            position=hip_position,
            velocity=hip_velocity,
            target_velocity=target_rate,
        )
        hip = np.where(stance2, hip_stance, hip_flight)
        n = leg_m.size

        # 1. Thrust while the leg extends in stance; a negative thrust command pushes
        # while the leg is compressed instead, which takes energy out (the leg only pushes).
        extending = leg_rate > 0.0
        thrust = np.where(
            extending, np.maximum(self.thrust_n, 0.0), np.maximum(-self.thrust_n, 0.0)
        )
        thrust = np.where(stance & np.isfinite(leg_m) & np.isfinite(leg_rate), thrust, 0.0)

        # 4. Heading through the reaction wheel.
        yaw_error = wrap_angles(wrap_angles(heading) - np.where(np.isfinite(yaw), yaw, heading))
        body_torque = (
            g.yaw_stiffness_n_m_rad * yaw_error - g.yaw_damping_n_m_s_rad * omega_world[:, 2]
        )
        wheel_rate = state.joint_velocity[self._wheel]
        wheel = -body_torque - g.wheel_damping_n_m_s_rad * wheel_rate
        wheel = np.where(np.isfinite(wheel), wheel, 0.0)
        wheel = np.clip(wheel, -self._wheel_limit, self._wheel_limit)

        for joints in (self._roll, self._pitch, self._leg, self._wheel):
            commands.mode[joints] = CommandMode.EFFORT
        commands.value[self._roll] = hip[:n]
        commands.value[self._pitch] = hip[n:]
        commands.value[self._leg] = thrust
        commands.value[self._wheel] = wheel

    def _update_phases(
        self, time_s: float, height_m: FloatArray, vertical_m_s: FloatArray, leg_m: FloatArray
    ) -> None:
        """Touchdown, lift-off and apex events from the leg compression and the body's climb."""
        g = self._gains
        compression = self._leg_max_m - leg_m
        touchdown = ~self.in_stance & (compression > g.touchdown_compression_m)
        liftoff = self.in_stance & (compression < g.liftoff_compression_m)
        if touchdown.any():
            self._stance_start_s[touchdown] = time_s
        if liftoff.any():
            measured = time_s - self._stance_start_s[liftoff]
            # A stance far off the expected one (a stumble, the first landing) is ignored.
            plausible = (measured > 0.3 * self.stance_time_s[liftoff]) & (
                measured < 3.0 * self.stance_time_s[liftoff]
            )
            self.stance_time_s[liftoff] = np.where(plausible, measured, self.stance_time_s[liftoff])
            self._liftoff_z_m[liftoff] = height_m[liftoff]
        self.in_stance = (self.in_stance | touchdown) & ~liftoff
        apex = ~self.in_stance & (self._last_vz_m_s > 0.0) & (vertical_m_s <= 0.0)
        apex &= np.isfinite(self._liftoff_z_m)
        if apex.any():
            measured_height = height_m[apex] - self._liftoff_z_m[apex]
            self.apex_height_m[apex] = measured_height
            error = g.hop_height_m - measured_height
            limit = self._thrust_max_n[apex]
            loss = np.clip(self.thrust_loss_n[apex] + g.thrust_loss_gain_n_per_m * error, 0, limit)
            self.thrust_loss_n[apex] = loss
            self.thrust_n[apex] = np.clip(loss + g.thrust_gain_n_per_m * error, -limit, limit)
        self._last_vz_m_s = np.where(np.isfinite(vertical_m_s), vertical_m_s, 0.0)
