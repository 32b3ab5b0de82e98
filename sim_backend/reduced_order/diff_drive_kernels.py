"""Compiled passes of the diff-drive group: its physics step, body goals and read.

Each pass fuses whole-array numpy passes (the diff-drive group's ``_step_numpy``, and the
read and command formulations the tests keep as oracles) with the same operations in the
same order, so the state is the same to the bit.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

from herdsman.controller.compiled import compiled
from herdsman.sim_backend.reduced_order.group import (
    _EFFORT_CODE,
    _OK_CODE,
    _VELOCITY_CODE,
    _body_goals_of,
)
from herdsman.sim_backend.reduced_order.options import ROLLING_DAMPING_1_S

_SHORT_SERIES_MAX_HALF_ANGLE_RAD: Final = 0.0065
"""Largest half angle for the series to the fourth power (error ≤ 1e-16, half an ulp)."""
_SERIES_MAX_HALF_ANGLE_RAD: Final = 0.02
"""Largest half angle for the series to the sixth power (error < 1e-18)."""
_MAGNITUDE_BITS: Final = 0x7FFF_FFFF_FFFF_FFFF
"""All bits of a float64 but its sign."""
_INFINITY_BITS: Final = 0x7FF0_0000_0000_0000
"""The bits of +inf: a float64's magnitude bits beyond these are a NaN's."""


def _half_angle_series_of(half_sq: Any, short: bool) -> tuple[Any, Any]:
    """sinc(θ/2) and cos(θ/2) by Taylor series from (θ/2)², of a float or an array.

    Horner form: sinc = 1 − h²/6 + h⁴/120 − h⁶/5040, cos = 1 − h²/2 + h⁴/24 − h⁶/720, the
    h⁶ terms dropped when ``short``. One formulation for :func:`half_angle_terms` (arrays)
    and the compiled step (one robot at a time), so both give the same bits.
    """
    if short:
        sinc_half = half_sq * (1.0 / 120.0)
        cos_half = half_sq * (1.0 / 24.0)
    else:
        sinc_half = (half_sq * (-1.0 / 5040.0) + 1.0 / 120.0) * half_sq
        cos_half = (half_sq * (-1.0 / 720.0) + 1.0 / 24.0) * half_sq
    sinc_half = (sinc_half - 1.0 / 6.0) * half_sq + 1.0
    cos_half = (cos_half - 0.5) * half_sq + 1.0
    return sinc_half, cos_half


@compiled(inline=True)
def _lag_and_limit(
    a: int,
    lag_fraction: float,
    max_speed_change_m_s: float,
    per_track: float,
    max_turn_rate_rad_s: float,
    max_speed_m_s: float,
    has_noise: bool,
    arrays: Any,
) -> None:
    """Robot ``a``'s new (v, ω_z), given its parameters: the first half of a physics step.

    ``arrays``: the goals, the previous (v, ω_z), the noise and the two outputs of
    :func:`_diff_drive_step_kernel`, as a tuple (a function inlined into a loop takes no
    star arguments).
    """
    (
        speed_goal_m_s,
        yaw_rate_goal_rad_s,
        speed_before_m_s,
        yaw_rate_before_rad_s,
        noise,
        out_speed_m_s,
        out_yaw_rate_rad_s,
    ) = arrays
    before = speed_before_m_s[a]
    speed = (speed_goal_m_s[a] - before) * lag_fraction + before
    yaw_before = yaw_rate_before_rad_s[a]
    yaw_rate = (yaw_rate_goal_rad_s[a] - yaw_before) * lag_fraction + yaw_before
    if has_noise:
        speed += 0.5 * (noise[0, a] + noise[1, a])
        yaw_rate += (noise[1, a] - noise[0, a]) * per_track
    yaw_rate = min(max(yaw_rate, -max_turn_rate_rad_s), max_turn_rate_rad_s)
    speed = min(max(speed, -max_speed_m_s), max_speed_m_s)
    change = speed - before
    out_speed_m_s[a] = min(max(change, -max_speed_change_m_s), max_speed_change_m_s) + before
    out_yaw_rate_rad_s[a] = yaw_rate


_half_angle_series = compiled(inline=True)(_half_angle_series_of)
""":func:`_half_angle_series_of` compiled, for one robot at a time inside the kernels."""


@compiled(inline=True)
def _move_along_arc(
    a: int,
    dt_s: float,
    turn: float,
    half: float,
    sinc_half: float,
    cos_half: float,
    renormalise: bool,
    state: Any,
) -> None:
    """Robot ``a``'s pose after its exact arc, from the half-angle terms of its turn.

    ``state``: the heading, position, distance and turn arrays of
    :func:`_diff_drive_step_kernel`, the new speeds and yaw rates, and the new heading's
    outputs (a tuple: a function inlined into a loop takes no star arguments).
    """
    (
        heading_cos,
        heading_sin,
        x_m,
        y_m,
        distance_m,
        turned_rad,
        speed_m_s,
        _yaw_rate_rad_s,
        out_heading_cos,
        out_heading_sin,
    ) = state
    sin_half = half * sinc_half
    # _rotate twice: the heading turned by half the turn, then by the other half.
    c = heading_cos[a]
    s = heading_sin[a]
    mid_cos = c * cos_half - s * sin_half
    mid_sin = s * cos_half + c * sin_half
    step_m = speed_m_s[a] * dt_s
    distance_m[a] += step_m
    turned_rad[a] += turn
    step_m *= sinc_half
    x_m[a] += step_m * mid_cos
    y_m[a] += step_m * mid_sin
    new_cos = mid_cos * cos_half - mid_sin * sin_half
    new_sin = mid_sin * cos_half + mid_cos * sin_half
    if renormalise:
        length = math.sqrt(new_cos * new_cos + new_sin * new_sin)
        new_cos /= length
        new_sin /= length
    out_heading_cos[a] = new_cos
    out_heading_sin[a] = new_sin


@compiled(inline=True)
def _series_arc(a: int, dt_s: float, short: bool, renormalise: bool, state: Any) -> None:
    """Robot ``a``'s arc with the half-angle series: the second half of a physics step."""
    turn = state[7][a] * dt_s  # the new yaw rate
    half = 0.5 * turn
    sinc_half, cos_half = _half_angle_series(half * half, short)
    _move_along_arc(a, dt_s, turn, half, sinc_half, cos_half, renormalise, state)


@compiled(inline=True)
def _terms_arc(a: int, dt_s: float, renormalise: bool, state: Any) -> None:
    """Robot ``a``'s arc with the terms left in the heading outputs (see the step kernel)."""
    turn = state[7][a] * dt_s
    half = 0.5 * turn
    cos_half = state[8][a]
    sinc_half = state[9][a]
    _move_along_arc(a, dt_s, turn, half, sinc_half, cos_half, renormalise, state)


@compiled
def _diff_drive_step_kernel(
    dt_s: float,
    shared: bool,
    lag_fraction: Any,
    max_speed_change_m_s: Any,
    speed_goal_m_s: Any,
    yaw_rate_goal_rad_s: Any,
    speed_before_m_s: Any,
    yaw_rate_before_rad_s: Any,
    has_noise: bool,
    noise: Any,
    per_track: Any,
    max_turn_rate_rad_s: Any,
    max_speed_m_s: Any,
    heading_cos: Any,
    heading_sin: Any,
    x_m: Any,
    y_m: Any,
    distance_m: Any,
    turned_rad: Any,
    renormalise: bool,
    out_speed_m_s: Any,
    out_yaw_rate_rad_s: Any,
    out_heading_cos: Any,
    out_heading_sin: Any,
) -> None:
    """``_DiffDriveGroup._step`` without effort commands, one robot at a time.

    The operations, and their order, of the numpy passes (lag, noise, limits, then
    :func:`half_angle_terms` and the exact arc), so the state is the same to the last bit;
    with ``renormalise`` (the last step of an advance), also the renormalisation of the
    new heading (its length, then two divisions). Two passes over the robots, because the
    half-angle series is chosen from the largest turn of the step. ``shared``: every robot
    has the same parameters (``lag_fraction``, ``max_speed_change_m_s``, ``per_track`` to
    ``max_speed_m_s``), and the passes read element 0.

    Each pass is one of a few loops specialised on these flags (the loop bodies are
    inlined with constant flags), so that no loop holds a branch or a call and the
    compiler vectorises it. When some robot turns
    by more than the series covers, sin and cos are a scalar fix-up loop of their own.
    """
    m = speed_goal_m_s.size
    if m == 0:
        return
    arrays = (
        speed_goal_m_s,
        yaw_rate_goal_rad_s,
        speed_before_m_s,
        yaw_rate_before_rad_s,
        noise,
        out_speed_m_s,
        out_yaw_rate_rad_s,
    )
    if shared:  # the parameters read once, before the loop: it vectorises then
        lag = lag_fraction[0]
        change_limit = max_speed_change_m_s[0]
        track = per_track[0]
        turn_limit = max_turn_rate_rad_s[0]
        speed_limit = max_speed_m_s[0]
        if has_noise:
            for a in range(m):
                _lag_and_limit(a, lag, change_limit, track, turn_limit, speed_limit, True, arrays)
        else:
            for a in range(m):
                _lag_and_limit(a, lag, change_limit, track, turn_limit, speed_limit, False, arrays)
    elif has_noise:
        for a in range(m):
            _lag_and_limit(
                a,
                lag_fraction[a],
                max_speed_change_m_s[a],
                per_track[a],
                max_turn_rate_rad_s[a],
                max_speed_m_s[a],
                True,
                arrays,
            )
    else:
        for a in range(m):
            _lag_and_limit(
                a,
                lag_fraction[a],
                max_speed_change_m_s[a],
                per_track[a],
                max_turn_rate_rad_s[a],
                max_speed_m_s[a],
                False,
                arrays,
            )

    # The series is chosen as numpy's max of the squared half turns would choose it. Every
    # operation from ω_z to (ω_z dt / 2)² is monotonic in |ω_z| and even in ω_z, so that
    # max is the one of the largest |ω_z|; its bits are the largest of |ω_z|'s bits (an
    # integer reduction, which vectorises), and only a NaN has bits beyond infinity's.
    yaw_bits = out_yaw_rate_rad_s.view(np.int64)
    largest_bits = 0
    for a in range(m):
        largest_bits = max(largest_bits, yaw_bits[a] & _MAGNITUDE_BITS)
    unknown = largest_bits > _INFINITY_BITS  # a NaN turn: numpy's max is NaN, no series
    magnitude = np.empty(1, dtype=np.int64)
    magnitude[0] = largest_bits
    largest_half = 0.5 * (magnitude.view(np.float64)[0] * dt_s)
    largest_sq = largest_half * largest_half
    short = not unknown and largest_sq <= _SHORT_SERIES_MAX_HALF_ANGLE_RAD**2
    exact_needed = not unknown and largest_sq > _SERIES_MAX_HALF_ANGLE_RAD**2

    state = (
        heading_cos,
        heading_sin,
        x_m,
        y_m,
        distance_m,
        turned_rad,
        out_speed_m_s,
        out_yaw_rate_rad_s,
        out_heading_cos,
        out_heading_sin,
    )
    if short and renormalise:
        for a in range(m):
            _series_arc(a, dt_s, True, True, state)
    elif short:
        for a in range(m):
            _series_arc(a, dt_s, True, False, state)
    elif not exact_needed and renormalise:
        for a in range(m):
            _series_arc(a, dt_s, False, True, state)
    elif not exact_needed:
        for a in range(m):
            _series_arc(a, dt_s, False, False, state)
    else:
        # Some turns are beyond the series: the terms of every robot go to the heading
        # outputs first (the series, then sin and cos where needed), so that only that
        # fix-up is a scalar loop; the arcs then read them back.
        for a in range(m):
            half = 0.5 * (out_yaw_rate_rad_s[a] * dt_s)
            sinc_half, cos_half = _half_angle_series(half * half, False)
            out_heading_cos[a] = cos_half
            out_heading_sin[a] = sinc_half
        for a in range(m):
            half = 0.5 * (out_yaw_rate_rad_s[a] * dt_s)
            if half * half > _SERIES_MAX_HALF_ANGLE_RAD**2:
                out_heading_sin[a] = math.sin(half) / half
                out_heading_cos[a] = math.cos(half)
        if renormalise:
            for a in range(m):
                _terms_arc(a, dt_s, True, state)
        else:
            for a in range(m):
                _terms_arc(a, dt_s, False, state)


@compiled
def _body_goals_kernel(
    mode: Any,
    value: Any,
    wheel_radius_m: Any,
    per_track: Any,
    speed_goal_m_s: Any,
    yaw_rate_goal_rad_s: Any,
) -> None:
    """The body goals of ``_DiffDriveGroup._refresh_commands`` from (M, 2) commands.

    The operations of :func:`_body_goals_of`, robot by robot. A loop simple enough (two
    outputs, no reduction) for the compiler to vectorise.
    """
    for a in range(mode.shape[0]):
        speed_goal_m_s[a], yaw_rate_goal_rad_s[a] = _body_goals_of(
            mode[a, 0], mode[a, 1], value[a, 0], value[a, 1], wheel_radius_m[a], per_track[a]
        )


@compiled(inline=True)
def _diff_drive_read_row(
    a: int,
    row: int,
    k: int,
    all_velocity: bool,
    time_s: float,
    per_step: float,
    inputs: Any,
    outputs: Any,
) -> None:
    """Robot ``a`` (plant row ``row``, parameters at ``k``) of :func:`_diff_drive_read_kernel`.

    The (N, 3) and (M, 2) arrays come flattened, so that their strides are constants, and
    the body is branch-free (unconditional loads, selects), so that a loop of it
    vectorises. ``all_velocity``: every joint of the group is in VELOCITY mode, and the
    commands need not be read.
    """
    (
        plant_x_m,
        plant_y_m,
        plant_z_m,
        plant_health,
        fault_time_s,
        heading_cos,
        heading_sin,
        speed_m_s,
        yaw_rate_rad_s,
        speed_before_m_s,
        yaw_rate_before_rad_s,
        distance_m,
        turned_rad,
        half_track_m,
        per_wheel_radius,
        half_torque_per_accel,
        rim_torque_per_yaw_accel,
        mode,
        value,
        yaw_rad,
    ) = inputs
    (
        position,
        attitude,
        velocity,
        angular_velocity,
        joint_position,
        joint_velocity,
        joint_effort,
        health,
        last_good_time_s,
    ) = outputs
    triple = 3 * row
    left = 2 * row
    position[triple] = plant_x_m[row]
    position[triple + 1] = plant_y_m[row]
    position[triple + 2] = plant_z_m[row]
    code = plant_health[row]
    health[row] = code
    fault_s = fault_time_s[row]
    last_good_time_s[row] = time_s if code == _OK_CODE else fault_s
    attitude[triple] = 0.0
    attitude[triple + 1] = 0.0
    attitude[triple + 2] = yaw_rad[a]
    speed = speed_m_s[a]
    yaw_rate = yaw_rate_rad_s[a]
    velocity[triple] = speed * heading_cos[a]
    velocity[triple + 1] = speed * heading_sin[a]
    velocity[triple + 2] = 0.0
    angular_velocity[triple] = 0.0
    angular_velocity[triple + 1] = 0.0
    angular_velocity[triple + 2] = yaw_rate
    # _scatter_wheels: wheel angles and speeds.
    half_track = half_track_m[k]
    per_radius = per_wheel_radius[k]
    rim_m = turned_rad[a] * half_track
    joint_position[left] = (distance_m[a] - rim_m) * per_radius
    joint_position[left + 1] = (distance_m[a] + rim_m) * per_radius
    rim_m_s = yaw_rate * half_track
    joint_velocity[left] = (speed - rim_m_s) * per_radius
    joint_velocity[left + 1] = (speed + rim_m_s) * per_radius
    # The efforts: the inverse-dynamics estimate in VELOCITY mode, else the effort goal
    # (the value in EFFORT mode, else 0).
    half_torque_n_m = (speed - speed_before_m_s[a]) * per_step
    half_torque_n_m += ROLLING_DAMPING_1_S * speed
    half_torque_n_m *= half_torque_per_accel[k]
    rim_torque_n_m = (yaw_rate - yaw_rate_before_rad_s[a]) * per_step
    rim_torque_n_m += ROLLING_DAMPING_1_S * yaw_rate
    rim_torque_n_m *= rim_torque_per_yaw_accel[k]
    left_estimate = half_torque_n_m - rim_torque_n_m
    right_estimate = half_torque_n_m + rim_torque_n_m
    if all_velocity:
        joint_effort[left] = left_estimate
        joint_effort[left + 1] = right_estimate
    else:
        left_mode = mode[2 * a]
        right_mode = mode[2 * a + 1]
        left_goal = value[2 * a] if left_mode == _EFFORT_CODE else 0.0
        right_goal = value[2 * a + 1] if right_mode == _EFFORT_CODE else 0.0
        joint_effort[left] = left_estimate if left_mode == _VELOCITY_CODE else left_goal
        joint_effort[left + 1] = right_estimate if right_mode == _VELOCITY_CODE else right_goal


@compiled
def _diff_drive_read_kernel(
    robots: Any,
    contiguous: bool,
    shared: bool,
    all_velocity: bool,
    time_s: float,
    plant_x_m: Any,
    plant_y_m: Any,
    plant_z_m: Any,
    plant_health: Any,
    fault_time_s: Any,
    heading_cos: Any,
    heading_sin: Any,
    speed_m_s: Any,
    yaw_rate_rad_s: Any,
    speed_before_m_s: Any,
    yaw_rate_before_rad_s: Any,
    distance_m: Any,
    turned_rad: Any,
    half_track_m: Any,
    per_wheel_radius: Any,
    per_step: float,
    half_torque_per_accel: Any,
    rim_torque_per_yaw_accel: Any,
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
    """Every field of ``read`` for the diff-drive rows, in one pass.

    The operations of the whole-array numpy read (the tests' oracle): the plant-wide
    position and health, the pose (its yaw comes in, from numpy's ``arctan2``), the body
    velocity and the wheel angles, speeds and efforts. Every other element of
    the group's rows is written, the zeros included: the outputs come from ``np.empty``.
    ``contiguous``: the group's rows are ``robots[0] + a``; ``shared``: the wheel and
    inertia parameters are the same for every robot (element 0 is read). Consecutive rows
    take one of a few loops specialised on the flags (see
    :func:`_diff_drive_step_kernel`), which vectorise; scattered rows one scalar loop.
    """
    m = robots.size
    position = position_world_m.reshape(-1)
    attitude = attitude_rpy_rad.reshape(-1)
    velocity = velocity_world_m_s.reshape(-1)
    angular_velocity = angular_velocity_world_rad_s.reshape(-1)
    state = (
        heading_cos,
        heading_sin,
        speed_m_s,
        yaw_rate_rad_s,
        speed_before_m_s,
        yaw_rate_before_rad_s,
        distance_m,
        turned_rad,
        half_track_m,
        per_wheel_radius,
        half_torque_per_accel,
        rim_torque_per_yaw_accel,
        mode.reshape(-1),
        value.reshape(-1),
        yaw_rad,
    )
    if not contiguous:
        # Concatenated: numba builds no tuple from a starred item.
        inputs = (plant_x_m, plant_y_m, plant_z_m, plant_health, fault_time_s) + state  # noqa: RUF005
        outputs = (
            position,
            attitude,
            velocity,
            angular_velocity,
            joint_position,
            joint_velocity,
            joint_effort,
            health,
            last_good_time_s,
        )
        for a in range(m):
            _diff_drive_read_row(
                a, robots[a], 0 if shared else a, False, time_s, per_step, inputs, outputs
            )
        return
    # Views that start at the group's first row, so that the loop indexes every array by
    # its counter (an offset index hides the strides from the compiler).
    first = robots[0] if m else 0
    rows = slice(first, first + m)
    triples = slice(3 * first, 3 * (first + m))
    pairs = slice(2 * first, 2 * (first + m))
    inputs = (  # noqa: RUF005 (as above)
        plant_x_m[rows],
        plant_y_m[rows],
        plant_z_m[rows],
        plant_health[rows],
        fault_time_s[rows],
    ) + state
    outputs = (
        position[triples],
        attitude[triples],
        velocity[triples],
        angular_velocity[triples],
        joint_position[pairs],
        joint_velocity[pairs],
        joint_effort[pairs],
        health[rows],
        last_good_time_s[rows],
    )
    if shared and all_velocity:
        for a in range(m):
            _diff_drive_read_row(a, a, 0, True, time_s, per_step, inputs, outputs)
    elif shared:
        for a in range(m):
            _diff_drive_read_row(a, a, 0, False, time_s, per_step, inputs, outputs)
    elif all_velocity:
        for a in range(m):
            _diff_drive_read_row(a, a, a, True, time_s, per_step, inputs, outputs)
    else:
        for a in range(m):
            _diff_drive_read_row(a, a, a, False, time_s, per_step, inputs, outputs)
