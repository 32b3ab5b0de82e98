r"""One-legged hopper: desired velocity → hip torques, leg thrust and body yaw, Raibert style.

Raibert's three-part controller (M. H. Raibert, *Legged Robots That Balance*, MIT Press
1986, ch. 2–3), for every hopper of the spec at once, plus the body's yaw:

1. **Hop height — thrust in stance.** While the leg extends after the bottom of stance, the
   leg actuator pushes with a thrust ``F``. After every apex, with ``h`` its height above
   the previous lift-off and ``h*`` the desired hop height, ``F = F_loss + k_h (h* − h)``
   and ``F_loss ← F_loss + k_i (h* − h)``: the work of one thrust sets the next hop's energy
   directly (hence proportional; an integral on top of the energy's own accumulation would
   oscillate), and ``F_loss`` learns what the leg's damping and the landing lose. The leg
   can only push, so a negative ``F`` (too much energy: after a push, or a drop) pushes
   with ``|F|`` while the leg is being compressed, which takes energy out; without it an
   overshoot would only decay through the small losses, over many hops.
2. **Speed — foot placement in flight.** In the frame of the desired heading ψ*, with
   ``v`` the horizontal velocity and ``v*`` the desired one (``speed*`` along ψ*, 0 across),
   the foot goes to ``x_f = v T_s / 2 + k_v (v − v*)`` from the hip: ``v T_s / 2`` is the
   neutral point (the body passes over the foot at mid-stance and keeps its speed), the
   second term the correction. ``T_s`` is the last stance's measured duration. The true
   neutral point differs a little from ``v T_s / 2`` (the leg's mass, the thrust), which
   would leave a steady speed error, so a slow integral ``k_i ∫(v − v*) dt`` (its size
   bounded) is added to ``x_f``. The hip
   angles that point the leg there are held by the joint PD (:mod:`herdsman.controller.joint`).
3. **Body attitude — hip torque in stance.** With the foot on the ground the hip torques
   turn the body: the hip targets are the angles at which the body would be level with
   the leg where it is, and the targets' velocity is the leg's, so the PD acts as
   ``τ = k θ + b ω`` on the body's tilt θ and rate ω.
4. **Heading — the reaction wheel.** The body turns toward ψ* with ``τ_body = k_ψ
   wrap_angle(ψ* − ψ) − b_ψ ψ̇``, made by the wheel's reaction (the wheel gets ``−τ_body``),
   whatever the phase; a light damping of the wheel's own speed keeps it from winding up.

Phases come from the leg's compression, as on Raibert's machines: stance while the leg is
shorter than its full extension by more than :attr:`HopperGains.touchdown_compression_m`,
flight once it is back within :attr:`HopperGains.liftoff_compression_m`; the thrust phase
is the part of stance in which the leg extends. The controller reads each hopper's body
attitude (``attitude_rpy_rad``), angular velocity, velocity, height and joint states, and
keeps per-hopper memory (phase, last stance time, thrust, last lift-off height), so it must
be called every control tick (500 Hz–1 kHz).

A hopper whose desired heading or speed is not finite is asked to hop in place facing its
current yaw; a hip joint whose state is not finite gets zero effort, as from
:func:`herdsman.controller.joint.pd_efforts`.

Each hopper may have its own gains (:class:`HopperLocomotion` takes one set for all or one
per robot): they are packed once into a table the compiled pass reads row by row.

The four parts run as one compiled pass over the hoppers (numba), the law of
:func:`herdsman.controller.joint.pd_efforts` inlined for the hips: a fraction of the cost of
the same laws as whole-array numpy operations (``tests/locomotion/hopper_reference.py``
keeps that formulation; ``tests/locomotion/test_hopper_kernel.py`` checks both agree along hopping
runs).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.compiled import compiled, wrap_angle
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Int8Array,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.locomotion._indexing import gain_table, model_joints, robot_gains
from herdsman.controller.locomotion._scalar import clip, pd_effort
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import HIP_PITCH, HIP_ROLL, HOPPER, LEG, YAW_WHEEL

__all__ = ["HopperGains", "HopperLocomotion"]


@dataclass(frozen=True, kw_only=True)
class HopperGains:
    """Gains of the hopper controller (SI units in the names).

    Attributes:
        hop_height_m: Desired apex height of the hip above its lift-off height.
        thrust_initial_n: Thrust of the first hops (and first loss estimate), before any apex
            was measured.
        thrust_gain_n_per_m: Thrust per metre of apex height error (``k_h``).
        thrust_loss_gain_n_per_m: Change of the loss estimate per metre of apex height
            error, per hop (``k_i``).
        thrust_max_fraction: Largest thrust as a fraction of the leg's effort limit.
        speed_gain_s: ``k_v`` of the foot placement: metres of foot offset per m/s of
            velocity error.
        speed_integral_gain_1_s: ``k_i``: foot offset per metre of accumulated speed error
            (1/s).
        speed_integral_limit_m: Largest foot offset the integral may add.
        stance_time_s: Stance duration assumed until one is measured.
        max_foot_offset_m: Largest horizontal foot offset from the hip.
        flight_hip_stiffness_n_m_rad: Hip PD stiffness while placing the foot.
        flight_hip_damping_n_m_s_rad: Hip PD damping while placing the foot.
        stance_hip_stiffness_n_m_rad: Hip PD stiffness on body attitude in stance.
        stance_hip_damping_n_m_s_rad: Hip PD damping on body rate in stance.
        yaw_stiffness_n_m_rad: Body yaw torque per radian of heading error.
        yaw_damping_n_m_s_rad: Body yaw torque per rad/s of yaw rate.
        wheel_damping_n_m_s_rad: Torque per rad/s of the reaction wheel's own speed.
        touchdown_compression_m: Leg compression at which stance begins.
        liftoff_compression_m: Leg compression below which flight begins again.
    """

    hop_height_m: float = 0.10
    thrust_initial_n: float = 30.0
    thrust_gain_n_per_m: float = 1500.0
    thrust_loss_gain_n_per_m: float = 200.0
    thrust_max_fraction: float = 0.8
    speed_gain_s: float = 0.05
    speed_integral_gain_1_s: float = 0.05
    speed_integral_limit_m: float = 0.05
    stance_time_s: float = 0.2
    max_foot_offset_m: float = 0.25
    flight_hip_stiffness_n_m_rad: float = 120.0
    flight_hip_damping_n_m_s_rad: float = 4.0
    stance_hip_stiffness_n_m_rad: float = 150.0
    stance_hip_damping_n_m_s_rad: float = 15.0
    yaw_stiffness_n_m_rad: float = 3.0
    yaw_damping_n_m_s_rad: float = 2.0
    wheel_damping_n_m_s_rad: float = 0.01
    touchdown_compression_m: float = 0.004
    liftoff_compression_m: float = 0.001

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HopperGains.{name} must be finite and ≥ 0, got {value}")
        for name in ("hop_height_m", "stance_time_s", "thrust_max_fraction"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"HopperGains.{name} must be > 0")
        if self.liftoff_compression_m >= self.touchdown_compression_m:
            raise ValueError("liftoff_compression_m must be below touchdown_compression_m")


def rotation_from_rpy(rpy_rad: FloatArray) -> FloatArray:
    """(R, 3, 3) rotation matrices Rz(yaw) Ry(pitch) Rx(roll) from (R, 3) roll-pitch-yaw."""
    cr, cp, cy = np.cos(rpy_rad).T
    sr, sp, sy = np.sin(rpy_rad).T
    rotation = np.empty((rpy_rad.shape[0], 3, 3))
    rotation[:, 0, 0] = cy * cp
    rotation[:, 0, 1] = cy * sp * sr - sy * cr
    rotation[:, 0, 2] = cy * sp * cr + sy * sr
    rotation[:, 1, 0] = sy * cp
    rotation[:, 1, 1] = sy * sp * sr + cy * cr
    rotation[:, 1, 2] = sy * sp * cr - cy * sr
    rotation[:, 2, 0] = -sp
    rotation[:, 2, 1] = cp * sr
    rotation[:, 2, 2] = cp * cr
    return rotation


def hip_angles_for(direction_body: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Hip roll and pitch that point the leg along unit vectors given in the body frame.

    The leg hangs along −z of its link; the link is rolled about the body x axis, then
    pitched about the rolled y axis, so the leg points along
    ``(−sin q_p, cos q_p sin q_r, −cos q_p cos q_r)``.

    Args:
        direction_body: (R, 3) unit vectors from hip to foot, body frame.

    Returns:
        ``(roll, pitch)``, each (R,) in rad.
    """
    pitch = np.arcsin(np.clip(-direction_body[:, 0], -1.0, 1.0))
    roll = np.arctan2(direction_body[:, 1], -direction_body[:, 2])
    return roll, pitch


# Rows of the kernel's per-hopper tables (each row is one (R,) array).
_I_ROBOT, _I_ROLL, _I_PITCH, _I_LEG, _I_WHEEL = range(5)
(
    _P_LEG_MAX,
    _P_ROLL_MIN,
    _P_PITCH_MIN,
    _P_ROLL_MAX,
    _P_PITCH_MAX,
    _P_THRUST_MAX,
    _P_ROLL_LIMIT,
    _P_PITCH_LIMIT,
    _P_WHEEL_LIMIT,
    _P_MAX_SPEED,
) = range(10)
_N_PARAMETERS: Final = 10
(
    _M_STANCE_TIME,
    _M_THRUST,
    _M_THRUST_LOSS,
    _M_APEX_HEIGHT,
    _M_STANCE_START,
    _M_LIFTOFF_Z,
    _M_LAST_VZ,
    _M_INTEGRAL_X,
    _M_INTEGRAL_Y,
) = range(9)
_N_MEMORY: Final = 9
# Gains, in this order, in each row of the kernel's (R, G) gain table.
_GAIN_FIELDS: Final = (
    "hop_height_m",
    "thrust_gain_n_per_m",
    "thrust_loss_gain_n_per_m",
    "speed_gain_s",
    "speed_integral_gain_1_s",
    "speed_integral_limit_m",
    "max_foot_offset_m",
    "flight_hip_stiffness_n_m_rad",
    "flight_hip_damping_n_m_s_rad",
    "stance_hip_stiffness_n_m_rad",
    "stance_hip_damping_n_m_s_rad",
    "yaw_stiffness_n_m_rad",
    "yaw_damping_n_m_s_rad",
    "wheel_damping_n_m_s_rad",
    "touchdown_compression_m",
    "liftoff_compression_m",
)
_EFFORT: Final = int(CommandMode.EFFORT)


@compiled
def _maximum(a: float, b: float) -> float:
    # np.maximum: NaN if either is NaN.
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@compiled
def _minimum(a: float, b: float) -> float:
    # np.minimum: NaN if either is NaN.
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@compiled
def _hopper_kernel(
    time_s: float,
    elapsed_s: float,
    attitude_rpy_rad: FloatArray,
    position_world_m: FloatArray,
    velocity_world_m_s: FloatArray,
    angular_velocity_world_rad_s: FloatArray,
    joint_position: FloatArray,
    joint_velocity: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    index: IntArray,
    gains: FloatArray,
    parameters: FloatArray,
    memory: FloatArray,
    in_stance: BoolArray,
    out_mode: Int8Array,
    out_value: FloatArray,
) -> None:
    """One control tick of every hopper: the module docstring's four parts, per hopper.

    The operations (and their order) are those of the whole-array numpy formulation this
    kernel replaced, kept in ``tests/locomotion/hopper_reference.py``; the tests check
    both agree along a hopping run. ``gains`` is (R, G): row r holds hopper r's gains, in
    the order of ``_GAIN_FIELDS``.
    """
    integrate = math.isfinite(elapsed_s) and elapsed_s > 0.0
    for r in range(index.shape[1]):
        hop_height = gains[r, 0]
        thrust_gain = gains[r, 1]
        thrust_loss_gain = gains[r, 2]
        speed_gain = gains[r, 3]
        integral_gain = gains[r, 4]
        bound = gains[r, 5]
        max_foot_offset = gains[r, 6]
        flight_k, flight_b = gains[r, 7], gains[r, 8]
        stance_k, stance_b = gains[r, 9], gains[r, 10]
        yaw_k, yaw_b = gains[r, 11], gains[r, 12]
        wheel_b = gains[r, 13]
        touchdown_compression = gains[r, 14]
        liftoff_compression = gains[r, 15]
        integral_step = integral_gain * elapsed_s
        robot = index[_I_ROBOT, r]
        j_roll, j_pitch = index[_I_ROLL, r], index[_I_PITCH, r]
        j_leg, j_wheel = index[_I_LEG, r], index[_I_WHEEL, r]
        roll, pitch, yaw = (
            attitude_rpy_rad[robot, 0],
            attitude_rpy_rad[robot, 1],
            attitude_rpy_rad[robot, 2],
        )
        height = position_world_m[robot, 2]
        vx, vy, vz = (
            velocity_world_m_s[robot, 0],
            velocity_world_m_s[robot, 1],
            velocity_world_m_s[robot, 2],
        )
        wx, wy, wz = (
            angular_velocity_world_rad_s[robot, 0],
            angular_velocity_world_rad_s[robot, 1],
            angular_velocity_world_rad_s[robot, 2],
        )
        q_roll, q_pitch = joint_position[j_roll], joint_position[j_pitch]
        leg = joint_position[j_leg]
        rate_roll_joint, rate_pitch_joint = joint_velocity[j_roll], joint_velocity[j_pitch]
        leg_rate = joint_velocity[j_leg]
        wheel_rate = joint_velocity[j_wheel]

        heading, speed = heading_rad[robot], speed_m_s[robot]
        if math.isfinite(heading) and math.isfinite(speed):
            speed = clip(speed, 0.0, parameters[_P_MAX_SPEED, r])
        else:
            heading = yaw if math.isfinite(yaw) else 0.0
            speed = 0.0

        # Phases: touchdown, lift-off, apex (and the thrust learnt at each apex).
        compression = parameters[_P_LEG_MAX, r] - leg
        stance = in_stance[r]
        if not stance and compression > touchdown_compression:
            memory[_M_STANCE_START, r] = time_s
            stance = True
        elif stance and compression < liftoff_compression:
            expected = memory[_M_STANCE_TIME, r]
            measured = time_s - memory[_M_STANCE_START, r]
            # A stance far off the expected one (a stumble, the first landing) is ignored.
            if measured > 0.3 * expected and measured < 3.0 * expected:
                memory[_M_STANCE_TIME, r] = measured
            memory[_M_LIFTOFF_Z, r] = height
            stance = False
        in_stance[r] = stance
        liftoff_z = memory[_M_LIFTOFF_Z, r]
        if not stance and memory[_M_LAST_VZ, r] > 0.0 and vz <= 0.0 and math.isfinite(liftoff_z):
            measured_height = height - liftoff_z
            memory[_M_APEX_HEIGHT, r] = measured_height
            error = hop_height - measured_height
            limit = parameters[_P_THRUST_MAX, r]
            loss = clip(memory[_M_THRUST_LOSS, r] + thrust_loss_gain * error, 0.0, limit)
            memory[_M_THRUST_LOSS, r] = loss
            memory[_M_THRUST, r] = clip(loss + thrust_gain * error, -limit, limit)
        memory[_M_LAST_VZ, r] = vz if math.isfinite(vz) else 0.0

        # Body frame: R = Rz(yaw) Ry(pitch) Rx(roll).
        cr, cp, cy = math.cos(roll), math.cos(pitch), math.cos(yaw)
        sr, sp, sy = math.sin(roll), math.sin(pitch), math.sin(yaw)
        r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
        r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
        r20, r21, r22 = -sp, cp * sr, cp * cr

        # 2. Speed: the integral of the velocity error, kept up in both phases.
        cos_h, sin_h = math.cos(heading), math.sin(heading)
        integral_x, integral_y = memory[_M_INTEGRAL_X, r], memory[_M_INTEGRAL_Y, r]
        if integrate:
            # Accumulated in the world frame, so a turn does not scramble it.
            error_x = vx - speed * cos_h
            error_y = vy - speed * sin_h
            if not math.isfinite(error_x):
                error_x = 0.0
            if not math.isfinite(error_y):
                error_y = 0.0
            integral_x = clip(integral_x + integral_step * error_x, -bound, bound)
            integral_y = clip(integral_y + integral_step * error_y, -bound, bound)
            memory[_M_INTEGRAL_X, r] = integral_x
            memory[_M_INTEGRAL_Y, r] = integral_y
        # Only the phase's own hip targets are computed (they share nothing else).
        if stance:
            # 3. Stance: the hip angles at which the body would be level, the leg staying put.
            leg_x = -math.sin(q_pitch)
            leg_y = math.cos(q_pitch) * math.sin(q_roll)
            leg_z = -math.cos(q_pitch) * math.cos(q_roll)
            world_x = r00 * leg_x + r01 * leg_y + r02 * leg_z
            world_y = r10 * leg_x + r11 * leg_y + r12 * leg_z
            world_z = r20 * leg_x + r21 * leg_y + r22 * leg_z
            level_x = cy * world_x + sy * world_y
            level_y = -sy * world_x + cy * world_y

            target_roll = math.atan2(level_y, -world_z)
            target_pitch = math.asin(clip(-level_x, -1.0, 1.0))
            # Body rate about the two hip axes (roll: body x; pitch: the rolled y axis).
            omega_x = r00 * wx + r10 * wy + r20 * wz
            omega_y = r01 * wx + r11 * wy + r21 * wz
            omega_z = r02 * wx + r12 * wy + r22 * wz
            target_rate_roll = rate_roll_joint + omega_x
            target_rate_pitch = rate_pitch_joint + (
                omega_y * math.cos(q_roll) + omega_z * math.sin(q_roll)
            )
            hip_k, hip_b = stance_k, stance_b
        else:
            # 2. Foot placement, in the desired heading's frame (along, across).
            along = vx * cos_h + vy * sin_h
            across = -vx * sin_h + vy * cos_h
            half_stance = 0.5 * memory[_M_STANCE_TIME, r]
            integral_along = integral_x * cos_h + integral_y * sin_h
            integral_across = -integral_x * sin_h + integral_y * cos_h
            foot_along = along * half_stance + speed_gain * (along - speed) + integral_along
            foot_across = across * half_stance + speed_gain * across + integral_across
            offset = math.hypot(foot_along, foot_across)
            shrink = _minimum(1.0, max_foot_offset / _maximum(offset, 1e-12))
            foot_along *= shrink
            foot_across *= shrink
            length = _maximum(leg, 1e-3)
            foot_x = foot_along * cos_h - foot_across * sin_h
            foot_y = foot_along * sin_h + foot_across * cos_h
            foot_z = -math.sqrt(_maximum(length**2 - (offset * shrink) ** 2, 1e-6))
            norm = math.sqrt(foot_x * foot_x + foot_y * foot_y + foot_z * foot_z)
            foot_x /= norm
            foot_y /= norm
            foot_z /= norm
            # The foot direction in the body frame; the hip angles that point the leg there.
            foot_body_x = r00 * foot_x + r10 * foot_y + r20 * foot_z
            foot_body_y = r01 * foot_x + r11 * foot_y + r21 * foot_z
            foot_body_z = r02 * foot_x + r12 * foot_y + r22 * foot_z

            target_roll = math.atan2(foot_body_y, -foot_body_z)
            target_pitch = math.asin(clip(-foot_body_x, -1.0, 1.0))
            target_rate_roll = 0.0
            target_rate_pitch = 0.0
            hip_k, hip_b = flight_k, flight_b
        target_roll = clip(target_roll, parameters[_P_ROLL_MIN, r], parameters[_P_ROLL_MAX, r])
        target_pitch = clip(target_pitch, parameters[_P_PITCH_MIN, r], parameters[_P_PITCH_MAX, r])
        hip_roll = pd_effort(
            hip_k,
            hip_b,
            parameters[_P_ROLL_LIMIT, r],
            target_roll,
            q_roll,
            rate_roll_joint,
            target_rate_roll,
        )
        hip_pitch = pd_effort(
            hip_k,
            hip_b,
            parameters[_P_PITCH_LIMIT, r],
            target_pitch,
            q_pitch,
            rate_pitch_joint,
            target_rate_pitch,
        )

        # 1. Thrust while the leg extends in stance; a negative thrust command pushes
        # while the leg is compressed instead, which takes energy out (the leg only pushes).
        thrust = 0.0
        if stance and math.isfinite(leg) and math.isfinite(leg_rate):
            wanted = memory[_M_THRUST, r]
            thrust = _maximum(wanted, 0.0) if leg_rate > 0.0 else _maximum(-wanted, 0.0)

        # 4. Heading through the reaction wheel.
        yaw_error = wrap_angle(wrap_angle(heading) - (yaw if math.isfinite(yaw) else heading))
        body_torque = yaw_k * yaw_error - yaw_b * wz
        wheel = -body_torque - wheel_b * wheel_rate
        if not math.isfinite(wheel):
            wheel = 0.0
        wheel_limit = parameters[_P_WHEEL_LIMIT, r]
        wheel = clip(wheel, -wheel_limit, wheel_limit)

        out_mode[j_roll] = _EFFORT
        out_mode[j_pitch] = _EFFORT
        out_mode[j_leg] = _EFFORT
        out_mode[j_wheel] = _EFFORT
        out_value[j_roll] = hip_roll
        out_value[j_pitch] = hip_pitch
        out_value[j_leg] = thrust
        out_value[j_wheel] = wheel


@functools.cache
def _warm_kernel() -> None:
    """Load the kernel once per process, so that a run's first ticks do not pay for it.

    Called with the argument types of a control tick (and no hoppers); compiles only the
    first time after an edit.
    """
    no_robots, no_joints = np.zeros((0, 3)), np.zeros(0)
    _hopper_kernel(
        0.0,
        math.nan,
        no_robots,
        no_robots,
        no_robots,
        no_robots,
        no_joints,
        no_joints,
        no_joints,
        no_joints,
        np.zeros((5, 0), dtype=np.intp),
        np.zeros((0, len(_GAIN_FIELDS))),
        np.zeros((_N_PARAMETERS, 0)),
        np.zeros((_N_MEMORY, 0)),
        np.zeros(0, dtype=np.bool_),
        np.zeros(0, dtype=np.int8),
        no_joints,
    )


class HopperLocomotion:
    """Hip, leg and reaction-wheel efforts for the hoppers of a spec.

    One compiled pass over the hoppers per tick (numba; the first use after installing
    or editing this module compiles it, later processes load it from ``__pycache__``).

    Args:
        spec: The plant's spec; its ``hopper`` robots are driven.
        gains: Controller gains: None for the defaults, one set for every hopper, or a
            sequence with one set per robot of the spec (N entries; those of robots that
            are not hoppers are not read).

    Raises:
        SpecError: a hopper without its four joints.
        ValueError: a sequence of gains without one entry per robot of the spec.
        TypeError: a hopper's entry of the sequence is not a :class:`HopperGains`.

    Attributes:
        in_stance: (R,) whether each hopper is in stance.
        stance_time_s: (R,) last measured stance duration (s).
        thrust_n: (R,) thrust of the current hop (N); negative: energy is taken out.
        thrust_loss_n: (R,) learnt thrust that replaces the losses of one hop (N).
        apex_height_m: (R,) last measured apex height of the hip above its lift-off
            height (m), NaN before the first apex.
    """

    def __init__(
        self,
        spec: PlantSpec,
        *,
        gains: HopperGains | Sequence[HopperGains] | None = None,
    ) -> None:
        self._spec = spec
        robots = spec.robots_with_model(HOPPER)
        self._robots = robots
        self._robot_gains = robot_gains(spec, robots, gains, HopperGains(), "gains")
        per_robot = self._robot_gains
        roll = model_joints(spec, robots, HIP_ROLL, HOPPER)
        pitch = model_joints(spec, robots, HIP_PITCH, HOPPER)
        leg = model_joints(spec, robots, LEG, HOPPER)
        wheel = model_joints(spec, robots, YAW_WHEEL, HOPPER)
        n = robots.size
        self._index = np.ascontiguousarray(np.stack((robots, roll, pitch, leg, wheel)), np.intp)
        self._gain_table = gain_table(per_robot, _GAIN_FIELDS)
        parameters = np.empty((_N_PARAMETERS, n))
        parameters[_P_LEG_MAX] = spec.joint_position_max[leg]
        parameters[_P_ROLL_MIN] = spec.joint_position_min[roll]
        parameters[_P_PITCH_MIN] = spec.joint_position_min[pitch]
        parameters[_P_ROLL_MAX] = spec.joint_position_max[roll]
        parameters[_P_PITCH_MAX] = spec.joint_position_max[pitch]
        parameters[_P_THRUST_MAX] = (
            np.array([entry.thrust_max_fraction for entry in per_robot], dtype=np.float64)
            * spec.joint_effort_limit[leg]
        )
        parameters[_P_ROLL_LIMIT] = spec.joint_effort_limit[roll]
        parameters[_P_PITCH_LIMIT] = spec.joint_effort_limit[pitch]
        parameters[_P_WHEEL_LIMIT] = spec.joint_effort_limit[wheel]
        parameters[_P_MAX_SPEED] = spec.max_speed_m_s[robots]
        self._parameters = parameters
        # Per-hopper memory: one table the kernel updates in place; the public attributes
        # are views of its rows.
        memory = np.zeros((_N_MEMORY, n))
        memory[_M_STANCE_TIME] = [entry.stance_time_s for entry in per_robot]
        memory[_M_THRUST] = np.minimum(
            np.array([entry.thrust_initial_n for entry in per_robot], dtype=np.float64),
            parameters[_P_THRUST_MAX],
        )
        memory[_M_THRUST_LOSS] = memory[_M_THRUST]
        memory[_M_APEX_HEIGHT] = np.nan
        memory[_M_LIFTOFF_Z] = np.nan
        self._memory = memory
        self.in_stance: BoolArray = np.zeros(n, dtype=np.bool_)
        self.stance_time_s: FloatArray = memory[_M_STANCE_TIME]
        self.thrust_n: FloatArray = memory[_M_THRUST]
        self.thrust_loss_n: FloatArray = memory[_M_THRUST_LOSS]
        self.apex_height_m: FloatArray = memory[_M_APEX_HEIGHT]
        self._last_time_s = math.nan
        _warm_kernel()

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots this controller drives."""
        return self._robots

    def reset_robots(self, robot_indices: IntArray) -> None:
        """Start the gait memory of some hoppers afresh, as for a hopper about to land.

        For a hopper the plant just put in the air (a simulation that switched it to its
        articulated model): its phase, stance-time and apex estimates and speed integrals
        are a new hopper's; the thrust it learnt replaces a hop's losses is kept (it
        belongs to the hopper, not to the hop) and is the next hop's thrust.

        Args:
            robot_indices: Indices, in the spec, of robots to reset; those that are not
                hoppers are ignored.
        """
        rows = np.flatnonzero(np.isin(self._robots, robot_indices))
        memory = self._memory
        memory[_M_STANCE_TIME, rows] = [self._robot_gains[row].stance_time_s for row in rows]
        memory[_M_THRUST, rows] = memory[_M_THRUST_LOSS, rows]
        memory[_M_APEX_HEIGHT, rows] = np.nan
        memory[_M_LIFTOFF_Z, rows] = np.nan
        for slot in (_M_STANCE_START, _M_LAST_VZ, _M_INTEGRAL_X, _M_INTEGRAL_Y):
            memory[slot, rows] = 0.0
        self.in_stance[rows] = False

    @property
    def gains(self) -> HopperGains:
        """The gains every hopper uses (the defaults when the spec has no hoppers).

        Raises:
            ValueError: the hoppers have different gains (see :attr:`robot_gains`).
        """
        if not self._robot_gains:
            return HopperGains()
        first = self._robot_gains[0]
        if any(entry != first for entry in self._robot_gains):
            raise ValueError("the hoppers have different gains; see robot_gains")
        return first

    @property
    def robot_gains(self) -> tuple[HopperGains, ...]:
        """(R,) gains of each hopper, in the order of :attr:`robot_indices`."""
        return self._robot_gains

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write EFFORT commands for every hopper joint into ``commands``.

        Args:
            state: State of the whole group.
            desired: Desired velocity of every robot of the spec.
            commands: Commands of the whole plant, (J,), modified in place.

        Raises:
            SpecError: ``state``, ``desired`` or ``commands`` do not have the spec's
                robots and joints (the compiled pass does not check bounds).
        """
        if self._robots.size == 0:
            return
        n, j = self._spec.n_robots, self._spec.n_joints
        robot_shape = (n, 3)
        if (
            state.attitude_rpy_rad.shape != robot_shape
            or state.position_world_m.shape != robot_shape
            or state.velocity_world_m_s.shape != robot_shape
            or state.angular_velocity_world_rad_s.shape != robot_shape
            or state.joint_position.shape != (j,)
            or state.joint_velocity.shape != (j,)
            or desired.heading_rad.shape != (n,)
            or desired.speed_m_s.shape != (n,)
            or commands.mode.shape != (j,)
            or commands.value.shape != (j,)
        ):
            raise SpecError(
                f"hopper locomotion needs the state, desired velocities and commands of "
                f"{n} robots and {j} joints"
            )
        elapsed_s = state.time_s - self._last_time_s
        self._last_time_s = state.time_s
        _hopper_kernel(
            float(state.time_s),
            float(elapsed_s),
            state.attitude_rpy_rad,
            state.position_world_m,
            state.velocity_world_m_s,
            state.angular_velocity_world_rad_s,
            state.joint_position,
            state.joint_velocity,
            desired.heading_rad,
            desired.speed_m_s,
            self._index,
            self._gain_table,
            self._parameters,
            self._memory,
            self.in_stance,
            commands.mode,
            commands.value,
        )
