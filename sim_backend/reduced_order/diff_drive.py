"""Differential-drive robots of the reduced-order plant: unicycle kinematics on two wheels."""

from __future__ import annotations

from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, Int8Array, IntArray, PlantSpec
from herdsman.sim_backend.reduced_order.diff_drive_kernels import (
    _SERIES_MAX_HALF_ANGLE_RAD,
    _SHORT_SERIES_MAX_HALF_ANGLE_RAD,
    _body_goals_kernel,
    _diff_drive_read_kernel,
    _diff_drive_step_kernel,
    _half_angle_series_of,
)
from herdsman.sim_backend.reduced_order.group import (
    _VELOCITY_CODE,
    _ModelGroup,
    _PlantRecords,
    _rotate,
    _same_bits,
    _StateArrays,
    _StepCoefficients,
    _take_commands_kernel,
)
from herdsman.sim_backend.reduced_order.options import GRAVITY_M_S2, ROLLING_DAMPING_1_S

_NO_NOISE: Final = np.zeros((2, 1))
"""Stands in for the noise array of a step without noise (never read)."""


def half_angle_terms(angle_rad: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """sin(θ/2), cos(θ/2) and sinc(θ/2) = sin(θ/2)/(θ/2) of many angles θ.

    Physics steps turn robots by small angles (|θ/2| ≤ 0.0063 at 2.5 rad/s and 5 ms), where
    a short Taylor series is exact to double precision and several times cheaper than
    ``np.sin`` and ``np.cos``. The series is chosen for the largest angle of the call; the
    few angles beyond both series are computed with ``np.sin`` and ``np.cos``.

    Args:
        angle_rad: (M,) angles θ (rad).

    Returns:
        ``(sin_half, cos_half, sinc_half)``, each (M,).
    """
    half = 0.5 * angle_rad
    half_sq = half * half
    largest_sq = float(half_sq.max(initial=0.0))
    short = largest_sq <= _SHORT_SERIES_MAX_HALF_ANGLE_RAD**2
    sinc_half, cos_half = _half_angle_series_of(half_sq, short)
    if largest_sq > _SERIES_MAX_HALF_ANGLE_RAD**2:
        large = np.flatnonzero(half_sq > _SERIES_MAX_HALF_ANGLE_RAD**2)
        sinc_half[large] = np.sin(half[large]) / half[large]
        cos_half[large] = np.cos(half[large])
    return half * sinc_half, cos_half, sinc_half


class _DiffDriveGroup(_ModelGroup):
    """Differential-drive robots: unicycle kinematics driven by two wheels.

    The state is the body velocity (v, ω_z) plus the distance driven and the angle turned;
    wheel speeds and angles follow from them (``ω_L,R = (v ∓ ω_z b/2)/r``), so wheels and
    body always agree and each physics step costs fewer array passes. Because both wheels
    of a robot share one motor time constant, the lag on the wheel speeds equals the same
    lag on (v, ω_z).
    """

    def __init__(self, spec: PlantSpec, robots: IntArray, physics_step_s: float) -> None:
        super().__init__(spec, robots, physics_step_s)
        members = [spec.robots[int(i)] for i in robots]
        self.wheel_radius_m = np.array([robot.wheel_radius_m for robot in members])
        self.half_track_m = 0.5 * np.array([robot.track_width_m for robot in members])
        # Products and reciprocals used every step: multiplying is cheaper than dividing.
        self._per_wheel_radius = 1.0 / self.wheel_radius_m
        self._per_track = 0.5 / self.half_track_m
        self.yaw_inertia_kg_m2 = 0.5 * self.mass_kg * self.radius_m**2
        # Per-robot factors of the inverse dynamics that ``fill_state`` reports each read.
        self._half_torque_per_accel = 0.5 * self.mass_kg * self.wheel_radius_m
        self._rim_torque_per_yaw_accel = (
            self.yaw_inertia_kg_m2 * self._per_track * self.wheel_radius_m
        )
        self._speed_goal_m_s = np.zeros(self.size)
        self._yaw_rate_goal_rad_s = np.zeros(self.size)
        self._has_effort_flags = np.zeros(self.size, dtype=np.bool_)
        # The compiled step writes the new headings here and swaps them in: the arrays a
        # step replaces are never handed out, so the next step can overwrite them.
        self._spare_heading_cos = np.empty(self.size)
        self._spare_heading_sin = np.empty(self.size)
        # Parameters each compiled pass reads per robot, unless the group shares them.
        self._limits_shared = _same_bits(
            self._per_track, self.max_turn_rate_rad_s, self.max_speed_m_s
        )
        self._inertia_shared = _same_bits(
            self.half_track_m,
            self._per_wheel_radius,
            self._half_torque_per_accel,
            self._rim_torque_per_yaw_accel,
        )
        self._reset_motion()

    def _reset_motion(self) -> None:
        m = self.size
        self.speed_m_s = np.zeros(m)
        self.distance_m = np.zeros(m)
        self.turned_rad = np.zeros(m)
        self._speed_before_m_s = np.zeros(m)
        self._yaw_rate_before_rad_s = np.zeros(m)

    def _derive_body_goals(self) -> None:
        _body_goals_kernel(
            self._mode_pairs,
            self._value_pairs,
            self.wheel_radius_m,
            self._per_track,
            self._speed_goal_m_s,
            self._yaw_rate_goal_rad_s,
        )

    def _take_commands(self, mode: Int8Array, value: FloatArray) -> tuple[int, int]:
        counts: tuple[int, int] = _take_commands_kernel(
            self.robots,
            self._contiguous,
            mode,
            value,
            self._mode_pairs,
            self._value_pairs,
            True,
            self.wheel_radius_m,
            self._per_track,
            self._speed_goal_m_s,
            self._yaw_rate_goal_rad_s,
        )
        return counts

    @property
    def _has_effort(self) -> BoolArray:
        """(M,) robots with a wheel in EFFORT mode."""
        self._update_joint_arrays()
        return self._has_effort_flags

    def _refresh_joint_arrays(self) -> None:
        super()._refresh_joint_arrays()
        self._has_effort_flags = self._is_effort[0] | self._is_effort[1]

    def _refresh_commands(self) -> None:
        super()._refresh_commands()
        rim_goal_m_s = self.velocity_goal * self.wheel_radius_m
        self._speed_goal_m_s = 0.5 * (rim_goal_m_s[0] + rim_goal_m_s[1])
        self._yaw_rate_goal_rad_s = (rim_goal_m_s[1] - rim_goal_m_s[0]) * self._per_track

    def _wheel_speeds(self, speed_m_s: FloatArray, yaw_rate_rad_s: FloatArray) -> FloatArray:
        """(2, M) wheel speeds (rad/s) of body velocities."""
        rim_offset_m_s = yaw_rate_rad_s * self.half_track_m
        wheels = np.stack((speed_m_s - rim_offset_m_s, speed_m_s + rim_offset_m_s))
        wheels *= self._per_wheel_radius
        return wheels

    def _effort_step(
        self,
        dt_s: float,
        lag_fraction: FloatArray,
        speed_m_s: FloatArray,
        yaw_rate_rad_s: FloatArray,
    ) -> None:
        """Overwrite (v, ω_z) of robots with a wheel in EFFORT mode, wheel by wheel."""
        radius_m, half_track_m = self.wheel_radius_m, self.half_track_m
        speed_before_m_s, yaw_rate_before_rad_s = self.speed_m_s, self.yaw_rate_rad_s
        wheel = self._wheel_speeds(speed_before_m_s, yaw_rate_before_rad_s)
        lagged = wheel + (self.velocity_goal - wheel) * lag_fraction
        force_n = (self.effort_goal[0] + self.effort_goal[1]) * self._per_wheel_radius
        yaw_torque_n_m = (self.effort_goal[1] - self.effort_goal[0]) * half_track_m / radius_m
        accel_m_s2 = force_n / self.mass_kg - ROLLING_DAMPING_1_S * speed_before_m_s
        if self.terrain is not None:
            # Uphill, gravity pulls back along the track: the torque must supply it.
            accel_m_s2 -= GRAVITY_M_S2 * self.sin_slope()
        yaw_accel_rad_s2 = (
            yaw_torque_n_m / self.yaw_inertia_kg_m2 - ROLLING_DAMPING_1_S * yaw_rate_before_rad_s
        )
        rim_accel_m_s2 = np.stack(
            (
                accel_m_s2 - yaw_accel_rad_s2 * half_track_m,
                accel_m_s2 + yaw_accel_rad_s2 * half_track_m,
            )
        )
        new_wheel = np.where(self.is_effort, wheel + rim_accel_m_s2 * (dt_s / radius_m), lagged)
        rim_m_s = new_wheel * radius_m
        np.copyto(speed_m_s, 0.5 * (rim_m_s[0] + rim_m_s[1]), where=self._has_effort)
        np.copyto(
            yaw_rate_rad_s, (rim_m_s[1] - rim_m_s[0]) * self._per_track, where=self._has_effort
        )

    def _step(
        self,
        dt_s: float,
        coefficients: _StepCoefficients,
        noise: FloatArray | None,
        last: bool = False,
    ) -> None:
        if self.any_effort:
            self._step_numpy(dt_s, coefficients, noise)
            return
        # One compiled pass (the numpy passes of _step_numpy and, on the last step of an
        # advance, the renormalisation of the headings, fused: the same state to the bit,
        # in one pass over memory instead of many). The new velocities go where the
        # previous step's "before" values were, the new headings into the spare pair: no
        # allocation, and no array is both read and written by it.
        speed_m_s = self._speed_before_m_s
        yaw_rate_rad_s = self._yaw_rate_before_rad_s
        heading_cos = self._spare_heading_cos
        heading_sin = self._spare_heading_sin
        _diff_drive_step_kernel(
            dt_s,
            coefficients.shared and self._limits_shared,
            coefficients.lag_fraction,
            coefficients.max_speed_change_m_s,
            self._speed_goal_m_s,
            self._yaw_rate_goal_rad_s,
            self.speed_m_s,
            self.yaw_rate_rad_s,
            noise is not None,
            noise if noise is not None else _NO_NOISE,
            self._per_track,
            self.max_turn_rate_rad_s,
            self.max_speed_m_s,
            self.heading_cos,
            self.heading_sin,
            self.x_m,
            self.y_m,
            self.distance_m,
            self.turned_rad,
            last,
            speed_m_s,
            yaw_rate_rad_s,
            heading_cos,
            heading_sin,
        )
        self._heading_renormalised = last
        self._speed_before_m_s = self.speed_m_s
        self._yaw_rate_before_rad_s = self.yaw_rate_rad_s
        self.speed_m_s = speed_m_s
        self.yaw_rate_rad_s = yaw_rate_rad_s
        self._spare_heading_cos = self.heading_cos
        self._spare_heading_sin = self.heading_sin
        self.heading_cos = heading_cos
        self.heading_sin = heading_sin

    def _step_numpy(
        self, dt_s: float, coefficients: _StepCoefficients, noise: FloatArray | None
    ) -> None:
        """One physics step as whole-array numpy passes (the step with effort commands)."""
        speed_before_m_s = self.speed_m_s
        yaw_rate_before_rad_s = self.yaw_rate_rad_s
        lag_fraction = coefficients.lag_fraction

        # Actuators: velocity goals (0 for disabled wheels) through the first-order lag.
        speed_m_s = self._speed_goal_m_s - speed_before_m_s
        speed_m_s *= lag_fraction
        speed_m_s += speed_before_m_s
        yaw_rate_rad_s = self._yaw_rate_goal_rad_s - yaw_rate_before_rad_s
        yaw_rate_rad_s *= lag_fraction
        yaw_rate_rad_s += yaw_rate_before_rad_s
        if self.any_effort:
            self._effort_step(dt_s, lag_fraction, speed_m_s, yaw_rate_rad_s)
        if noise is not None:
            # Independent rim-speed noise on each wheel, seen by the body.
            speed_m_s += 0.5 * (noise[0] + noise[1])
            yaw_rate_rad_s += (noise[1] - noise[0]) * self._per_track

        # Mobility limits, in the documented order.
        np.clip(
            yaw_rate_rad_s, -self.max_turn_rate_rad_s, self.max_turn_rate_rad_s, out=yaw_rate_rad_s
        )
        np.clip(speed_m_s, -self.max_speed_m_s, self.max_speed_m_s, out=speed_m_s)
        speed_m_s -= speed_before_m_s
        largest_change_m_s = coefficients.max_speed_change_m_s
        np.clip(speed_m_s, -largest_change_m_s, largest_change_m_s, out=speed_m_s)
        speed_m_s += speed_before_m_s

        # Exact arc for constant (v, ω) over the step: the chord of length
        # v·dt·sinc(φ/2) points along the heading turned by φ/2.
        turn_rad = yaw_rate_rad_s * dt_s
        sin_half, cos_half, sinc_half = half_angle_terms(turn_rad)
        mid_cos, mid_sin = _rotate(self.heading_cos, self.heading_sin, cos_half, sin_half)
        step_m = speed_m_s * dt_s
        self.distance_m += step_m
        self.turned_rad += turn_rad
        step_m *= sinc_half
        self.x_m += step_m * mid_cos
        self.y_m += step_m * mid_sin
        self.heading_cos, self.heading_sin = _rotate(mid_cos, mid_sin, cos_half, sin_half)

        self._speed_before_m_s = speed_before_m_s
        self._yaw_rate_before_rad_s = yaw_rate_before_rad_s
        self.speed_m_s = speed_m_s
        self.yaw_rate_rad_s = yaw_rate_rad_s

    def sin_slope(self) -> FloatArray:
        """(M,) sin θ of the ground's slope along each robot's heading (uphill > 0)."""
        assert self.terrain is not None
        dh_dx, dh_dy = self.terrain.slope_at(self.x_m, self.y_m)
        rise = dh_dx * self.heading_cos + dh_dy * self.heading_sin
        sine: FloatArray = rise / np.sqrt(1.0 + rise * rise)
        return sine

    def add_gravity_efforts(self, joint_effort: FloatArray) -> None:
        """Each wheel in VELOCITY mode supplies half of m g sin θ at its rim: (m r / 2) g sin θ."""
        torque_n_m = self._half_torque_per_accel * (GRAVITY_M_S2 * self.sin_slope())
        for side in (0, 1):
            velocity = self._mode_pairs[:, side] == _VELOCITY_CODE
            index = np.asarray(2 * self.robots + side)[velocity]
            joint_effort[index] += torque_n_m[velocity]

    def _read_kernel(self, records: _PlantRecords, out: _StateArrays) -> None:
        _diff_drive_read_kernel(
            self.robots,
            self._contiguous,
            self._inertia_shared,
            self.all_velocity,
            *records,
            self.heading_cos,
            self.heading_sin,
            self.speed_m_s,
            self.yaw_rate_rad_s,
            self._speed_before_m_s,
            self._yaw_rate_before_rad_s,
            self.distance_m,
            self.turned_rad,
            self.half_track_m,
            self._per_wheel_radius,
            1.0 / self._last_step_s,
            self._half_torque_per_accel,
            self._rim_torque_per_yaw_accel,
            self._mode_pairs,
            self._value_pairs,
            self._yaw_rad,
            *out,
        )
