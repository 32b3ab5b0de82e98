"""Planar point masses of the reduced-order plant, driven by world-frame components."""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import FloatArray, Int8Array, IntArray, PlantSpec
from herdsman.sim_backend.reduced_order.group import (
    _EFFORT_CODE,
    _OK_CODE,
    _VELOCITY_CODE,
    _finish_kernel,
    _ModelGroup,
    _PlantRecords,
    _rotate,
    _same_bits,
    _StateArrays,
    _StepCoefficients,
    _take_commands_kernel,
)
from herdsman.sim_backend.reduced_order.options import (
    GRAVITY_M_S2,
    HEADING_MIN_SPEED_M_S,
    ROLLING_DAMPING_1_S,
)

_NO_BODY_GOALS: Final = np.zeros(0)
"""Stands in for the body-goal arrays of a group without them (never read)."""


@compiled
def _point_mass_read_kernel(
    robots: Any,
    time_s: float,
    plant_x_m: Any,
    plant_y_m: Any,
    plant_z_m: Any,
    plant_health: Any,
    fault_time_s: Any,
    yaw_rate_rad_s: Any,
    x_m: Any,
    y_m: Any,
    velocity_m_s: Any,
    velocity_before_m_s: Any,
    last_step_s: float,
    per_robot: int,
    mass_kg: Any,
    mode: Any,
    value: Any,
    yaw_rad: Any,
    position_world_m: Any,
    attitude_rpy_rad: Any,
    velocity_world_m_s: Any,
    angular_velocity_world_rad_s: Any,
    joint_position: Any,
    joint_velocity: Any,
    joint_effort: Any,
    health: Any,
    last_good_time_s: Any,
) -> None:
    """Every field of ``read`` for the point-mass rows, in one pass.

    The operations of the whole-array numpy read (the tests' oracle): drive joints at the
    world position and velocity, and the effort estimate ``m ((u − u₀) / dt + c u)`` where
    a joint is in VELOCITY mode (the mass read at ``a · per_robot``). The yaw comes in,
    from numpy's ``arctan2``.
    """
    for a in range(robots.size):
        row = robots[a]
        left = 2 * row
        position_world_m[row, 0] = plant_x_m[row]
        position_world_m[row, 1] = plant_y_m[row]
        position_world_m[row, 2] = plant_z_m[row]
        code = plant_health[row]
        health[row] = code
        last_good_time_s[row] = time_s if code == _OK_CODE else fault_time_s[row]
        attitude_rpy_rad[row, 0] = 0.0
        attitude_rpy_rad[row, 1] = 0.0
        attitude_rpy_rad[row, 2] = yaw_rad[a]
        angular_velocity_world_rad_s[row, 0] = 0.0
        angular_velocity_world_rad_s[row, 1] = 0.0
        angular_velocity_world_rad_s[row, 2] = yaw_rate_rad_s[a]
        velocity_world_m_s[row, 2] = 0.0
        joint_position[left] = x_m[a]
        joint_position[left + 1] = y_m[a]
        for axis in range(2):
            velocity = velocity_m_s[axis, a]
            velocity_world_m_s[row, axis] = velocity
            joint_velocity[left + axis] = velocity
            joint_mode = mode[a, axis]
            if joint_mode == _VELOCITY_CODE:
                accel_m_s2 = (velocity - velocity_before_m_s[axis, a]) / last_step_s
                joint_effort[left + axis] = mass_kg[a * per_robot] * (
                    accel_m_s2 + ROLLING_DAMPING_1_S * velocity
                )
            else:
                joint_effort[left + axis] = value[a, axis] if joint_mode == _EFFORT_CODE else 0.0


class _PointMassGroup(_ModelGroup):
    """Planar point masses driven by world-frame velocity or force components."""

    def __init__(self, spec: PlantSpec, robots: IntArray, physics_step_s: float) -> None:
        super().__init__(spec, robots, physics_step_s)
        self._max_speed_floor_m_s = np.maximum(self.max_speed_m_s, np.finfo(np.float64).tiny)
        self._mass_shared = _same_bits(self.mass_kg)
        self._reset_motion()

    def _reset_motion(self) -> None:
        self.velocity_m_s = np.zeros((2, self.size))
        self._velocity_before_m_s = np.zeros((2, self.size))

    def _derive_body_goals(self) -> None:
        # The point-mass step is numpy passes over the (2, M) goals, made when it asks.
        return

    def _take_commands(self, mode: Int8Array, value: FloatArray) -> tuple[int, int]:
        counts: tuple[int, int] = _take_commands_kernel(
            self.robots,
            self._contiguous,
            mode,
            value,
            self._mode_pairs,
            self._value_pairs,
            False,
            _NO_BODY_GOALS,
            _NO_BODY_GOALS,
            _NO_BODY_GOALS,
            _NO_BODY_GOALS,
        )
        return counts

    def _step(
        self,
        dt_s: float,
        coefficients: _StepCoefficients,
        noise: FloatArray | None,
        last: bool = False,
    ) -> None:
        velocity = self.velocity_m_s
        new_velocity = self.velocity_goal - velocity
        new_velocity *= coefficients.lag_fraction
        new_velocity += velocity
        if self.any_effort:
            accel = self.effort_goal / self.mass_kg - ROLLING_DAMPING_1_S * velocity
            if self.terrain is not None:
                # Down the slope's steepest descent: the drive force must supply it.
                accel -= self.gravity_accel_m_s2()
            new_velocity = np.where(self.is_effort, velocity + accel * dt_s, new_velocity)
        if noise is not None:
            new_velocity += noise

        # Speed, then acceleration. Scaling by limit / max(size, limit) is 1 within the
        # limit and needs no mask; scaling the change toward the previous velocity (which
        # obeys the speed limit) keeps both limits.
        speed_m_s = np.sqrt(new_velocity[0] ** 2 + new_velocity[1] ** 2)
        new_velocity *= self.max_speed_m_s / np.maximum(speed_m_s, self._max_speed_floor_m_s)
        change = new_velocity - velocity
        change_m_s = np.sqrt(change[0] ** 2 + change[1] ** 2)
        change *= coefficients.max_speed_change_m_s / np.maximum(
            change_m_s, coefficients.max_speed_change_floor_m_s
        )
        change += velocity
        new_velocity = change

        self.x_m += new_velocity[0] * dt_s
        self.y_m += new_velocity[1] * dt_s
        self._velocity_before_m_s = velocity
        self.velocity_m_s = new_velocity

    def finish_advance(
        self, elapsed_s: float, plant_x_m: FloatArray, plant_y_m: FloatArray
    ) -> None:
        """Turn the heading toward the direction of travel, at most max_turn_rate · elapsed.

        The heading of a point mass does not act on its motion, so it is updated once per
        ``advance`` rather than every physics step. The positions then go to the
        plant-wide arrays, as for every group.
        """
        self._turn_heading(elapsed_s)
        _finish_kernel(
            self.robots,
            False,
            self.heading_cos,
            self.heading_sin,
            self.x_m,
            self.y_m,
            plant_x_m,
            plant_y_m,
        )

    def _turn_heading(self, elapsed_s: float) -> None:
        vx, vy = self.velocity_m_s
        cos_h, sin_h = self.heading_cos, self.heading_sin
        speed_m_s = np.sqrt(vx * vx + vy * vy)
        moving = speed_m_s > HEADING_MIN_SPEED_M_S
        error_rad = np.arctan2(cos_h * vy - sin_h * vx, cos_h * vx + sin_h * vy)
        largest_rad = self.max_turn_rate_rad_s * elapsed_s
        turn_rad = np.where(moving, np.clip(error_rad, -largest_rad, largest_rad), 0.0)
        # Robots that can face their direction of travel within this advance do so exactly
        # (the unit velocity); only the few still turning need a rotation.
        per_speed = 1.0 / np.maximum(speed_m_s, HEADING_MIN_SPEED_M_S)
        new_cos = np.where(moving, vx * per_speed, cos_h)
        new_sin = np.where(moving, vy * per_speed, sin_h)
        turning = np.flatnonzero(moving & (np.abs(error_rad) > largest_rad))
        if turning.size:
            cos_t, sin_t = np.cos(turn_rad[turning]), np.sin(turn_rad[turning])
            new_cos[turning], new_sin[turning] = _rotate(
                cos_h[turning], sin_h[turning], cos_t, sin_t
            )
        self.heading_cos, self.heading_sin = new_cos, new_sin
        self.yaw_rate_rad_s = turn_rad / elapsed_s

    def gravity_accel_m_s2(self) -> FloatArray:
        """(2, M) world components of gravity's pull down the slope, g ∇h / √(1 + |∇h|²).

        Its size is g sin θ, θ the slope's angle, and it points up the steepest ascent
        (the acceleration is its negative).
        """
        assert self.terrain is not None
        dh_dx, dh_dy = self.terrain.slope_at(self.x_m, self.y_m)
        scale = GRAVITY_M_S2 / np.sqrt(1.0 + dh_dx * dh_dx + dh_dy * dh_dy)
        return np.stack((dh_dx * scale, dh_dy * scale))

    def add_gravity_efforts(self, joint_effort: FloatArray) -> None:
        """Each drive joint in VELOCITY mode supplies its component of m g ∇h / √(1 + |∇h|²)."""
        force_n = self.mass_kg * self.gravity_accel_m_s2()
        for axis in (0, 1):
            velocity = self._mode_pairs[:, axis] == _VELOCITY_CODE
            index = np.asarray(2 * self.robots + axis)[velocity]
            joint_effort[index] += force_n[axis][velocity]

    def _read_kernel(self, records: _PlantRecords, out: _StateArrays) -> None:
        _point_mass_read_kernel(
            self.robots,
            *records,
            self.yaw_rate_rad_s,
            self.x_m,
            self.y_m,
            self.velocity_m_s,
            self._velocity_before_m_s,
            self._last_step_s,
            0 if self._mass_shared else 1,
            self.mass_kg,
            self._mode_pairs,
            self._value_pairs,
            self._yaw_rad,
            *out,
        )
