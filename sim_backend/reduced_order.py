r"""Vectorised reduced-order plant: differential-drive robots and planar point masses.

Every robot of the group lives in one set of numpy arrays per model; ``read``, ``write``
and ``advance`` loop over the two models and over physics steps, never over robots.

The per-tick work is compiled (numba, ``cache=True``, no fastmath): each hook is one or a
few passes that fuse the numpy passes of its reference with the same operations in the
same order, so the state is the same to the bit, and write into arrays kept between ticks
(``read`` alone allocates: the state it returns owns fresh arrays, which nothing the plant
keeps aliases). The numpy formulations stay (``ReducedOrderPlant(..., compiled=False)``
runs them), and ``tests/sim_backend/test_reduced_order_fused.py`` compares the two over
every layout of the model groups. The yaw stays numpy's ``arctan2`` (its SIMD loop differs
from libm's ``atan2`` by an ulp on about 1 % of the angles, and is faster). A physics step
of the diff drives without effort commands is a few loops the compiler vectorises; with
effort commands, and for the point masses, a step stays numpy passes. The contact check
is compiled too (:mod:`herdsman.sim_backend.contacts`).

Measured on the 2-core development machine, the plant alone (constant wheel goals), the
compiled passes against the numpy code they replaced, in one process: ``read`` +
``write`` + a 10 ms ``advance`` (two 5 ms physics steps and the contact check) of 10,000
diff drives ≈ 0.47 ms instead of ≈ 0.97 ms, of 100,000 ≈ 4.9 ms instead of ≈ 11.4 ms;
in ``benchmarks/navigation.py``'s loop (navigation with herding every 10 ms, one 10 ms
physics step), the plant's part at 10,000 robots ≈ 0.50 ms a tick instead of ≈ 1.03 ms
(``read`` ≈ 0.22 ms, ``write`` ≈ 0.17 ms with the safety filter, ``advance`` ≈ 0.11 ms).
Since the safety filter's fast path and the one-pass ``set_commands`` (commands copied,
counted and turned into body goals at once), ``write`` ≈ 0.06 ms of such a tick instead
of ≈ 0.12 ms, measured A/B in the same loop (minimum of 300 ticks).

Models (per robot; ``dt`` is the physics step, ``τ`` the motor time constant,
``c`` = :data:`ROLLING_DAMPING_1_S`)
-------------------------------------------------------------------------------------------

**diff_drive** (joints ``wheel_left``, ``wheel_right``; wheel radius ``r``, track ``b``,
mass ``m``, yaw inertia ``I = m·R²/2`` of a uniform disc of the footprint radius ``R``)::

    body velocity      v = r (ω_R + ω_L) / 2            ω_z = r (ω_R − ω_L) / b
    VELOCITY (goal ω*) ω ← ω + (ω* − ω) (1 − e^(−dt/τ))          exact first-order lag
    EFFORT   (torque)  F = (τ_L + τ_R) / r                T_z = (τ_R − τ_L) b / (2 r)
                       dv/dt = F/m − c v                  dω_z/dt = T_z/I − c ω_z
                       ω_{L,R} ← ω_{L,R} + dt (dv/dt ∓ (b/2) dω_z/dt) / r
    DISABLED / fault   ω ← ω e^(−dt/τ)             torque off: friction stops the wheel
    pose (exact arc)   φ = ω_z dt,   s = sinc(φ/2) = sin(φ/2)/(φ/2)
                       x += v dt s cos(ψ + φ/2),   y += v dt s sin(ψ + φ/2),   ψ += φ

**point_mass** (joints ``drive_x``, ``drive_y`` = world-frame components of the drive)::

    VELOCITY (goal u*) u ← u + (u* − u) (1 − e^(−dt/τ))       per world component
    EFFORT   (force F) u ← u + dt (F/m − c u)
    DISABLED / fault   u ← u e^(−dt/τ)
    position           p += u dt
    heading            once per advance, ψ turns toward atan2(u_y, u_x) by at most
                       max_turn_rate · elapsed while |u| > HEADING_MIN_SPEED_M_S (the
                       heading does not act on the motion of a point mass)

Each joint follows its own mode; a robot whose two joints are in different modes mixes the
two rules (the effort wheel's acceleration is computed with the other wheel's torque taken
as zero). Effort is applied without lag: the motor time constant is the velocity loop's.

Order of the mobility limits (after the actuator update and the optional noise, every
physics step; ``v₀`` is the previous step's forward speed / velocity vector)::

    1. yaw rate      |ω_z| ≤ max_turn_rate_rad_s             (diff drive)
    2. speed         |v| ≤ max_speed_m_s                      (vector norm for point masses)
    3. acceleration  |v − v₀| ≤ max_accel_m_s2 · dt           (vector norm for point masses)
    4. diff drive: the wheel speeds are those of the limited (v, ω_z),
       ω_L = (v − ω_z b/2)/r,  ω_R = (v + ω_z b/2)/r, so wheels and body always agree.

Step 3 moves the velocity toward ``v₀``, which already satisfies step 2, so both hold
after it. The limits bind every mode: a faulted or disabled robot coasting through the
motor lag decelerates at most at ``max_accel_m_s2``.

Time and integration
--------------------

``advance(until_s)`` takes fixed steps of ``physics_step_s`` from the current plant time;
when ``until_s`` is not a whole number of steps away (within a relative 1e-9, so
``k·0.01 − (k−1)·0.01`` still counts as two 5 ms steps) the last step is shorter, and plant
time is set to ``until_s`` exactly, so it never drifts. Velocities are updated first and
the pose then follows the new velocity over the step (semi-implicit Euler; exact arcs for
the diff drive). Headings are kept as unit vectors (cos ψ, sin ψ): a rotation per step
needs no angle wrapping, and yaw is computed in ``read``. The diff drive's state is its
body velocity (v, ω_z): both wheels of a robot share one time constant, so the lag on the
wheel speeds is the same lag on (v, ω_z), and the wheels follow from it.

What the state reports
----------------------

* ``position_world_m``: x, y integrated; z stays at its initial value (flat ground);
  roll = pitch = 0; yaw wrapped to (−π, π].
* ``velocity_world_m_s``: the body velocity in the world frame; angular z = yaw rate.
* ``joint_position``: wheel angle (rad, integrated) for a wheel; world x or y (m) for a
  point-mass drive joint. ``joint_velocity``: wheel speed (rad/s) / drive velocity (m/s).
* ``joint_effort``: in EFFORT mode the commanded torque (N·m) / force (N); in VELOCITY mode
  the inverse-dynamics estimate of what the velocity loop had to deliver in the last
  physics step (``m (dv/dt + c v)``, split over the wheels with the yaw torque); 0 when
  DISABLED or faulted.
* ``contact_pairs``: pairs whose footprints overlap after the last ``advance`` (see
  :mod:`herdsman.sim_backend.contacts`). This is a reduced-order plant: there is **no collision
  response**, robots pass through each other; contacts are reported and counted only.

Options (``PlantSetup.options``)
--------------------------------

* ``velocity_noise_std_m_s`` (float ≥ 0, default 0): actuator noise. Every physics step,
  each wheel's rim speed (diff drive) or each world velocity component (point mass) gets
  an independent zero-mean Gaussian perturbation of this standard deviation, drawn from
  ``np.random.default_rng(setup.seed)`` before the limits are applied.
* ``faults`` (list of mappings, default empty): scheduled faults
  ``{"robot": name, "at_s": time, "reason": text}``; each fires at the first physics-step
  boundary at or after ``at_s`` (so dry runs can demonstrate fault isolation).

Unknown option keys raise :class:`~herdsman.controller.hal.SpecError`, so a typo in a team file is
reported instead of ignored.
"""

from __future__ import annotations

import abc
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

import numpy as np
from numba import njit

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import LifecyclePlant, LifecycleState, PlantSetup
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.robot_models import (
    DIFF_DRIVE,
    DRIVE_X,
    DRIVE_Y,
    POINT_MASS,
    WHEEL_LEFT,
    WHEEL_RIGHT,
)
from herdsman.sim_backend.contacts import ContactTracker

ROLLING_DAMPING_1_S: Final = 0.5
"""Linear rolling damping ``c`` (1/s) in EFFORT mode: free rolling speed decays as e^(−c t)."""
HEADING_MIN_SPEED_M_S: Final = 0.01
"""Below this speed a point mass keeps its heading (it has no direction of travel)."""
OPTION_VELOCITY_NOISE: Final = "velocity_noise_std_m_s"
OPTION_FAULTS: Final = "faults"
KNOWN_OPTIONS: Final = (OPTION_FAULTS, OPTION_VELOCITY_NOISE)

_STEP_TOLERANCE: Final = 1e-9
"""Relative tolerance under which a time span counts as a whole number of physics steps."""
_MODEL_JOINTS: Final = {DIFF_DRIVE: (WHEEL_LEFT, WHEEL_RIGHT), POINT_MASS: (DRIVE_X, DRIVE_Y)}
_DRIVEN_MODES: Final = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})

Index = slice | IntArray
"""Robots or joints of one model: a slice when they are evenly spaced (fast), else indices."""


_SHORT_SERIES_MAX_HALF_ANGLE_RAD: Final = 0.0065
"""Largest half angle for the series to the fourth power (error ≤ 1e-16, half an ulp)."""
_SERIES_MAX_HALF_ANGLE_RAD: Final = 0.02
"""Largest half angle for the series to the sixth power (error < 1e-18)."""
_NO_NOISE: Final = np.zeros((2, 1))
"""Stands in for the noise array of a step without noise (never read)."""
_MAGNITUDE_BITS: Final = 0x7FFF_FFFF_FFFF_FFFF
"""All bits of a float64 but its sign."""
_INFINITY_BITS: Final = 0x7FF0_0000_0000_0000
"""The bits of +inf: a float64's magnitude bits beyond these are a NaN's."""
_NO_ROBOTS: Final = np.zeros(0, dtype=np.intp)
"""No rows: ``_finish_kernel`` then copies no positions out."""
_NO_BODY_GOALS: Final = np.zeros(0)
"""Stands in for the body-goal arrays of a group without them (never read)."""
# Plain ints for the compiled passes (numba freezes globals when it compiles).
_OK_CODE: Final = int(Health.OK)
_VELOCITY_CODE: Final = int(CommandMode.VELOCITY)
_EFFORT_CODE: Final = int(CommandMode.EFFORT)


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


@njit(inline="always", nogil=True, error_model="numpy")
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


_half_angle_series = njit(inline="always", nogil=True, error_model="numpy")(_half_angle_series_of)
""":func:`_half_angle_series_of` compiled, for one robot at a time inside the kernels."""


@njit(inline="always", nogil=True, error_model="numpy")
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


@njit(inline="always", nogil=True, error_model="numpy")
def _series_arc(a: int, dt_s: float, short: bool, renormalise: bool, state: Any) -> None:
    """Robot ``a``'s arc with the half-angle series: the second half of a physics step."""
    turn = state[7][a] * dt_s  # the new yaw rate
    half = 0.5 * turn
    sinc_half, cos_half = _half_angle_series(half * half, short)
    _move_along_arc(a, dt_s, turn, half, sinc_half, cos_half, renormalise, state)


@njit(inline="always", nogil=True, error_model="numpy")
def _terms_arc(a: int, dt_s: float, renormalise: bool, state: Any) -> None:
    """Robot ``a``'s arc with the terms left in the heading outputs (see the step kernel)."""
    turn = state[7][a] * dt_s
    half = 0.5 * turn
    cos_half = state[8][a]
    sinc_half = state[9][a]
    _move_along_arc(a, dt_s, turn, half, sinc_half, cos_half, renormalise, state)


@njit(cache=True, nogil=True, error_model="numpy")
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
    with ``renormalise`` (the last step of an advance), also those of
    ``renormalise_heading`` on the new heading. Two passes over the robots, because the
    half-angle series is chosen from the largest turn of the step. ``shared``: every robot
    has the same parameters (``lag_fraction``, ``max_speed_change_m_s``, ``per_track`` to
    ``max_speed_m_s``), and the passes read element 0.

    Each pass is one of a few loops specialised on these flags (the loop bodies are
    inlined with constant flags), so that no loop holds a branch or a call and the
    compiler vectorises it: at 10,000 robots ≈ 40 µs a step instead of ≈ 110 µs (with
    the renormalisation, which used to be a numpy pass of its own). When some robot turns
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


@njit(cache=True, nogil=True, error_model="numpy")
def _finish_kernel(
    robots: Any,
    renormalise: bool,
    heading_cos: Any,
    heading_sin: Any,
    x_m: Any,
    y_m: Any,
    plant_x_m: Any,
    plant_y_m: Any,
) -> None:
    """End of an advance: ``renormalise_heading`` (optional), then the positions out.

    The heading pass has the operations of the numpy one (length, then two divisions);
    it is a loop of its own so that the compiler can vectorise it. The positions go to
    the plant-wide arrays at the group's rows, as ``plant_x_m[robots] = x_m`` does (an
    empty ``robots`` skips it: the group's positions are views of the plant's).
    """
    if renormalise:
        for a in range(heading_cos.size):
            length = math.sqrt(heading_cos[a] * heading_cos[a] + heading_sin[a] * heading_sin[a])
            heading_cos[a] /= length
            heading_sin[a] /= length
    for a in range(robots.size):
        row = robots[a]
        plant_x_m[row] = x_m[a]
        plant_y_m[row] = y_m[a]


@njit(cache=True, nogil=True, error_model="numpy")
def _count_modes(mode: Any) -> tuple[int, int]:
    """The number of joints of (M, 2) C-ordered modes in VELOCITY mode and in EFFORT mode."""
    n_velocity = 0
    n_effort = 0
    flat = mode.reshape(-1)  # one flat loop: the compiler vectorises it
    for joint in range(flat.size):
        n_velocity += flat[joint] == _VELOCITY_CODE
        n_effort += flat[joint] == _EFFORT_CODE
    return n_velocity, n_effort


@njit(inline="always", nogil=True, error_model="numpy")
def _body_goals_of(
    left_mode: int,
    right_mode: int,
    left_value: float,
    right_value: float,
    wheel_radius_m: float,
    per_track: float,
) -> tuple[float, float]:
    """One robot's (v*, ω*_z) from its wheel commands: the operations of ``_refresh_commands``.

    With the wheel goals ω* (the value in VELOCITY mode, else 0): ``0.5 (r ω*_L + r ω*_R)``
    and ``(r ω*_R − r ω*_L) / b``. One formulation for every compiled pass that takes
    commands, so they give the same bits.
    """
    left_goal = left_value if left_mode == _VELOCITY_CODE else 0.0
    right_goal = right_value if right_mode == _VELOCITY_CODE else 0.0
    rim_left_m_s = left_goal * wheel_radius_m
    rim_right_m_s = right_goal * wheel_radius_m
    return 0.5 * (rim_left_m_s + rim_right_m_s), (rim_right_m_s - rim_left_m_s) * per_track


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(inline="always", nogil=True, error_model="numpy")
def _take_command_row(a: int, row: int, body_goals: bool, arrays: Any) -> tuple[int, int]:
    """Robot ``a`` (plant row ``row``) of :func:`_take_commands_kernel`.

    Returns how many of its two joints are in VELOCITY mode and how many in EFFORT mode.
    """
    (
        mode,
        value,
        mode_pairs,
        value_pairs,
        wheel_radius_m,
        per_track,
        speed_goal_m_s,
        yaw_rate_goal_rad_s,
    ) = arrays
    left_mode = mode[2 * row]
    right_mode = mode[2 * row + 1]
    left_value = value[2 * row]
    right_value = value[2 * row + 1]
    mode_pairs[a, 0] = left_mode
    mode_pairs[a, 1] = right_mode
    value_pairs[a, 0] = left_value
    value_pairs[a, 1] = right_value
    if body_goals:
        speed_goal_m_s[a], yaw_rate_goal_rad_s[a] = _body_goals_of(
            left_mode, right_mode, left_value, right_value, wheel_radius_m[a], per_track[a]
        )
    n_velocity = (left_mode == _VELOCITY_CODE) + (right_mode == _VELOCITY_CODE)
    n_effort = (left_mode == _EFFORT_CODE) + (right_mode == _EFFORT_CODE)
    return n_velocity, n_effort


@njit(cache=True, nogil=True, error_model="numpy")
def _take_commands_kernel(
    robots: Any,
    contiguous: bool,
    mode: Any,
    value: Any,
    mode_pairs: Any,
    value_pairs: Any,
    body_goals: bool,
    wheel_radius_m: Any,
    per_track: Any,
    speed_goal_m_s: Any,
    yaw_rate_goal_rad_s: Any,
) -> tuple[int, int]:
    """A compiled ``set_commands`` in one pass: the group's rows of flat (J,) commands.

    What the block copy into ``mode_pairs`` and ``value_pairs``, :func:`_count_modes`
    and (with ``body_goals``, for the diff drives) :func:`_body_goals_kernel` do, fused:
    the same values, each robot's commands read once. ``contiguous``: the group's rows
    are ``robots[0] + a`` (the loop then indexes views by its counter, and vectorises).

    Returns:
        The number of the group's joints in VELOCITY mode and in EFFORT mode.
    """
    m = robots.size
    n_velocity = 0
    n_effort = 0
    if not contiguous:
        arrays = (
            mode,
            value,
            mode_pairs,
            value_pairs,
            wheel_radius_m,
            per_track,
            speed_goal_m_s,
            yaw_rate_goal_rad_s,
        )
        for a in range(m):
            velocity, effort = _take_command_row(a, robots[a], body_goals, arrays)
            n_velocity += velocity
            n_effort += effort
        return n_velocity, n_effort
    # Consecutive rows: flat loops over views from the group's first joint, each simple
    # enough to vectorise (one loop per robot measured ≈ 1.8× slower at 10,000 robots).
    first = robots[0] if m else 0
    pairs = slice(2 * first, 2 * (first + m))
    group_mode = mode[pairs]
    group_value = value[pairs]
    flat_mode = mode_pairs.reshape(-1)
    flat_value = value_pairs.reshape(-1)
    for joint in range(2 * m):
        code = group_mode[joint]
        flat_mode[joint] = code
        n_velocity += code == _VELOCITY_CODE
        n_effort += code == _EFFORT_CODE
    for joint in range(2 * m):
        flat_value[joint] = group_value[joint]
    if body_goals:
        for a in range(m):
            speed_goal_m_s[a], yaw_rate_goal_rad_s[a] = _body_goals_of(
                group_mode[2 * a],
                group_mode[2 * a + 1],
                group_value[2 * a],
                group_value[2 * a + 1],
                wheel_radius_m[a],
                per_track[a],
            )
    return n_velocity, n_effort


@njit(inline="always", nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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

    The operations of ``ReducedOrderPlant._read_reference``: the plant-wide position and
    health, ``fill_pose`` (its yaw comes in, from numpy's ``arctan2``) and
    ``_DiffDriveGroup.fill_state`` with its ``_scatter`` passes. Every other element of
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


@njit(cache=True, nogil=True, error_model="numpy")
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

    The operations of ``ReducedOrderPlant._read_reference`` with
    ``_PointMassGroup.fill_state``: drive joints at the world position and velocity, and
    the effort estimate ``m ((u − u₀) / dt + c u)`` where a joint is in VELOCITY mode
    (the mass read at ``a · per_robot``). The yaw comes in, from numpy's ``arctan2``.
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


def _rotate(
    cos_a: FloatArray, sin_a: FloatArray, cos_b: FloatArray, sin_b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(cos, sin) of a + b from those of a and b."""
    # In place where possible: at 100,000 robots these passes are bound by memory traffic.
    new_cos = cos_a * cos_b
    product = sin_a * sin_b
    new_cos -= product
    new_sin = sin_a * cos_b
    np.multiply(cos_a, sin_b, out=product)
    new_sin += product
    return new_cos, new_sin


def heading_yaw_rad(heading_cos: FloatArray, heading_sin: FloatArray) -> FloatArray:
    """Yaw in (−π, π] of heading vectors.

    Args:
        heading_cos: (M,) cos ψ.
        heading_sin: (M,) sin ψ.

    Returns:
        (M,) ψ; adding 0.0 turns a sine of −0.0 into +0.0, so −π never appears.
    """
    yaw: FloatArray = np.arctan2(heading_sin + 0.0, heading_cos)
    return yaw


def _compact_index(indices: IntArray) -> Index:
    """A slice equal to ``indices`` when they form an increasing arithmetic progression."""
    if indices.size == 0:
        return slice(0, 0)
    start = int(indices[0])
    step = int(indices[1] - indices[0]) if indices.size > 1 else 1
    if step > 0 and np.array_equal(indices, np.arange(start, start + step * indices.size, step)):
        return slice(start, start + step * indices.size, step)
    return indices


@dataclass(frozen=True)
class ScheduledFault:
    """A fault that fires when plant time reaches ``at_s``.

    Attributes:
        robot_index: Index of the robot that fails.
        at_s: Plant time (s) at which it fails.
        reason: What the robot's health reason will say.
    """

    robot_index: int
    at_s: float
    reason: str


def parse_scheduled_faults(spec: PlantSpec, raw: object) -> tuple[ScheduledFault, ...]:
    """Validate the ``faults`` option.

    Args:
        spec: The plant's spec (to resolve robot names).
        raw: A sequence of mappings ``{"robot": str, "at_s": float, "reason": str}``;
            ``reason`` is optional.

    Returns:
        The faults, sorted by time (stable for equal times).

    Raises:
        SpecError: not a sequence of mappings, an unknown key or robot, a time that is not
            finite and ≥ 0, or a reason that is not a non-empty string.
    """
    if isinstance(raw, str | bytes) or not isinstance(raw, Sequence):
        raise SpecError(f"option 'faults' must be a list of tables, got {type(raw).__name__}")
    faults: list[ScheduledFault] = []
    for number, entry in enumerate(raw):
        where = f"option 'faults' entry {number}"
        if not isinstance(entry, Mapping):
            raise SpecError(f"{where} must be a table, got {type(entry).__name__}")
        unknown = set(entry) - {"robot", "at_s", "reason"}
        if unknown:
            raise SpecError(f"{where}: unknown keys {sorted(unknown)}; known: robot, at_s, reason")
        if "robot" not in entry or "at_s" not in entry:
            raise SpecError(f"{where} needs 'robot' and 'at_s'")
        robot = entry["robot"]
        if not isinstance(robot, str):
            raise SpecError(f"{where}: 'robot' must be a robot name, got {robot!r}")
        at_s = entry["at_s"]
        if isinstance(at_s, bool) or not isinstance(at_s, int | float) or not 0 <= at_s < np.inf:
            raise SpecError(f"{where} (robot {robot!r}): 'at_s' must be a finite time ≥ 0")
        reason = entry.get("reason", "scheduled fault")
        if not isinstance(reason, str) or not reason:
            raise SpecError(f"{where} (robot {robot!r}): 'reason' must be a non-empty string")
        faults.append(ScheduledFault(spec.robot_index(robot), float(at_s), reason))
    return tuple(sorted(faults, key=lambda fault: fault.at_s))


def _parse_noise(options: Mapping[str, Any]) -> float:
    noise = options.get(OPTION_VELOCITY_NOISE, 0.0)
    if isinstance(noise, bool) or not isinstance(noise, int | float) or not 0 <= noise < np.inf:
        raise SpecError(f"option {OPTION_VELOCITY_NOISE!r} must be a finite number ≥ 0")
    return float(noise)


class _StepCoefficients(NamedTuple):
    """Per-robot constants of one physics step of length dt."""

    lag_fraction: FloatArray
    """1 − e^(−dt/τ): the share of the gap to the goal a motor closes in one step."""
    max_speed_change_m_s: FloatArray
    """max_accel · dt."""
    max_speed_change_floor_m_s: FloatArray
    """The same, but never 0, so it can divide."""
    shared: bool
    """Whether every robot has the same coefficients, bit for bit (see :func:`_same_bits`)."""


def _same_bits(*arrays: FloatArray) -> bool:
    """Whether each array holds one value, bit for bit: then a kernel may read element 0.

    Compared as bits, not as numbers: 0.0 and −0.0 are equal numbers, but a limit of −0.0
    can give a result of the other sign. The coefficients of a step are compared after
    they are computed, not inferred from equal parameters: numpy's SIMD loops and their
    scalar tails need not round a transcendental function alike.
    """
    for array in arrays:
        bits = np.ascontiguousarray(array, dtype=np.float64).view(np.uint64)
        if bits.size and not bool(np.all(bits == bits[0])):
            return False
    return True


class _PlantRecords(NamedTuple):
    """The plant-wide arrays a group's ``read_into`` copies into its rows."""

    time_s: float
    x_m: FloatArray
    y_m: FloatArray
    z_m: FloatArray
    health: Int8Array
    fault_time_s: FloatArray


class _StateArrays(NamedTuple):
    """The fresh arrays of one ``read``, in the order of the read kernels' outputs."""

    position_world_m: FloatArray
    attitude_rpy_rad: FloatArray
    velocity_world_m_s: FloatArray
    angular_velocity_world_rad_s: FloatArray
    joint_position: FloatArray
    joint_velocity: FloatArray
    joint_effort: FloatArray
    health: Int8Array
    last_good_time_s: FloatArray


class _ModelGroup(abc.ABC):
    """The robots of one model: their parameters, state and current commands.

    Per-joint arrays have shape (2, M): row 0 is the model's first joint (left wheel,
    drive x), row 1 the second, so each row is contiguous. Headings are kept as unit
    vectors (cos ψ, sin ψ): rotating them needs no wrap and no trigonometry per step, and
    yaw is computed once per ``read``.

    The per-tick work (``set_commands``, ``read_into``, ``finish_advance`` and the diff
    drive's ``step``) runs as compiled passes that write into the group's own arrays in
    place; the numpy formulations they fuse are kept (``*_reference``, ``fill_pose``,
    ``fill_state``) and run instead when ``compiled`` is false. Both leave the same state
    to the bit (``tests/sim_backend/test_reduced_order_fused.py``).

    Args:
        spec: The plant's spec.
        robots: (M,) indices of the robots of this model.
        physics_step_s: Nominal physics step, whose coefficients are cached.
        compiled: Run the compiled passes (false: the numpy references).
    """

    def __init__(
        self, spec: PlantSpec, robots: IntArray, physics_step_s: float, *, compiled: bool = True
    ) -> None:
        self.compiled = compiled
        self.robots = np.ascontiguousarray(robots, dtype=np.intp)
        self.size = int(robots.size)
        self.robot_index: Index = _compact_index(robots)
        # Consecutive robots: compiled passes then address rows as robots[0] + a.
        rows = self.robot_index
        self._contiguous = isinstance(rows, slice) and rows.step == 1
        # The flat commands a compiled set_commands reads unchecked (see set_commands).
        self._joint_shape = (spec.n_joints,)
        # _check_spec verified the layout: two joints per robot, in robot order.
        self.joint_index = (_compact_index(2 * robots), _compact_index(2 * robots + 1))
        members = [spec.robots[int(i)] for i in robots]
        self.radius_m = np.array([robot.radius_m for robot in members], dtype=np.float64)
        self.mass_kg = np.array([robot.mass_kg for robot in members], dtype=np.float64)
        self.time_constant_s = np.array(
            [robot.motor_time_constant_s for robot in members], dtype=np.float64
        )
        self.max_speed_m_s = spec.max_speed_m_s[robots]
        self.max_accel_m_s2 = spec.max_accel_m_s2[robots]
        self.max_turn_rate_rad_s = spec.max_turn_rate_rad_s[robots]
        self._nominal_step_s = physics_step_s
        self._nominal_coefficients = self._compute_coefficients(physics_step_s)
        self._last_step_s = physics_step_s

        m = self.size
        self.x_m = np.zeros(m)
        self.y_m = np.zeros(m)
        self.heading_cos = np.ones(m)
        self.heading_sin = np.zeros(m)
        self.yaw_rate_rad_s = np.zeros(m)
        # The commands robot by robot, (M, 2), as the flat (J,) joint axis lays them out:
        # a compiled set_commands is then one block copy. ``mode`` and ``value`` are their
        # (2, M) transposes, the layout of every other per-joint array.
        self._mode_pairs = np.full((m, 2), CommandMode.DISABLED, dtype=np.int8)
        self._value_pairs = np.zeros((m, 2))
        self.any_effort = False
        self.all_velocity = False
        # Follow from mode and value (_refresh_commands); the compiled passes read mode and
        # value only, so after a compiled set_commands these are made when first asked for.
        self._velocity_goal = np.zeros((2, m))
        self._effort_goal = np.zeros((2, m))
        self._is_velocity = np.zeros((2, m), dtype=np.bool_)
        self._is_effort = np.zeros((2, m), dtype=np.bool_)
        self._joint_arrays_stale = False
        # Scratch of read_into: never handed out, so reused by every read.
        self._sin_plus_zero = np.empty(m)
        self._yaw_rad = np.empty(m)
        # Whether the last physics step already renormalised the headings (see step).
        self._heading_renormalised = False
        # Whether x_m and y_m are views of the plant-wide arrays (see bind_positions).
        self._positions_bound = False

    def bind_positions(self, plant_x_m: FloatArray, plant_y_m: FloatArray) -> None:
        """Keep the positions in the plant-wide arrays when the group's rows allow it.

        A compiled group whose robots are consecutive makes ``x_m`` and ``y_m`` views of
        the plant's rows (every pass updates them in place), so ``finish_advance`` has
        nothing to copy out. Call before :meth:`reset`.

        Args:
            plant_x_m: (N,) plant-wide x positions.
            plant_y_m: (N,) plant-wide y positions.
        """
        rows = self.robot_index
        self._positions_bound = (
            self.compiled and isinstance(rows, slice) and rows.step == 1 and self.size > 0
        )
        if self._positions_bound:
            self.x_m = plant_x_m[rows]
            self.y_m = plant_y_m[rows]

    def _coefficients(self, dt_s: float) -> _StepCoefficients:
        if dt_s == self._nominal_step_s:
            return self._nominal_coefficients
        return self._compute_coefficients(dt_s)

    def _compute_coefficients(self, dt_s: float) -> _StepCoefficients:
        ratio = np.divide(
            dt_s,
            self.time_constant_s,
            out=np.full(self.size, np.inf),
            where=self.time_constant_s > 0,
        )
        max_change_m_s = self.max_accel_m_s2 * dt_s
        lag_fraction = -np.expm1(-ratio)  # τ = 0: no lag, fraction 1
        return _StepCoefficients(
            lag_fraction=lag_fraction,
            max_speed_change_m_s=max_change_m_s,
            max_speed_change_floor_m_s=np.maximum(max_change_m_s, np.finfo(np.float64).tiny),
            shared=_same_bits(lag_fraction, max_change_m_s),
        )

    def reset(self, x_m: FloatArray, y_m: FloatArray, yaw_rad: FloatArray) -> None:
        """Put every robot at rest at the given pose with disabled joints."""
        if self._positions_bound:
            self.x_m[...] = x_m
            self.y_m[...] = y_m
        else:
            self.x_m = x_m.copy()
            self.y_m = y_m.copy()
        self.heading_cos = np.cos(yaw_rad)
        self.heading_sin = np.sin(yaw_rad)
        self.yaw_rate_rad_s = np.zeros(self.size)
        self._last_step_s = self._nominal_step_s
        self.disable(slice(None))
        self._reset_motion()

    @property
    def mode(self) -> Int8Array:
        """(2, M) command modes (a view: assigning into it changes the commands)."""
        return self._mode_pairs.T

    @mode.setter
    def mode(self, mode: Int8Array) -> None:
        self._mode_pairs[...] = mode.T

    @property
    def value(self) -> FloatArray:
        """(2, M) command values (a view: assigning into it changes the commands)."""
        return self._value_pairs.T

    @value.setter
    def value(self, value: FloatArray) -> None:
        self._value_pairs[...] = value.T

    def set_commands(self, mode: Int8Array, value: FloatArray) -> None:
        """Take this model's joints from flat, already filtered (J,) commands.

        Contiguous int8 modes and float64 values of the plant's J joints (what ``write``
        passes) take one compiled pass (:func:`_take_commands_kernel`: ≈ 14 µs instead of
        ≈ 21 µs at 10,000 diff drives); anything else the numpy copies it fuses.

        Args:
            mode: (J,) command modes of every joint of the plant.
            value: (J,) command values.
        """
        if not self.compiled:
            self.set_commands_reference(mode, value)
            return
        if (
            type(mode) is np.ndarray
            and type(value) is np.ndarray
            and mode.dtype == np.int8
            and value.dtype == np.float64
            and mode.shape == self._joint_shape
            and value.shape == self._joint_shape
            and mode.flags.c_contiguous
            and value.flags.c_contiguous
        ):
            # What the plant's write passes (the safety filter's fresh arrays): one pass.
            n_velocity, n_effort = self._take_commands(mode, value)
        else:
            # Anything else as numpy would take it (casts, broadcasting, its errors).
            # A robot's two joints are neighbours in the flat axis (_check_spec): as (N, 2)
            # pairs, the group's rows are one block copy (a gather for scattered robots).
            rows = self.robot_index
            mode_pairs = np.reshape(mode, (-1, 2))
            value_pairs = np.reshape(value, (-1, 2))
            self._mode_pairs[...] = mode_pairs[rows]
            self._value_pairs[...] = value_pairs[rows]
            n_velocity, n_effort = _count_modes(self._mode_pairs)
            self._derive_body_goals()
        self.all_velocity = n_velocity == 2 * self.size
        self.any_effort = n_effort > 0
        self._joint_arrays_stale = True

    def set_commands_reference(self, mode: Int8Array, value: FloatArray) -> None:
        """:meth:`set_commands` as numpy passes (the reference of the compiled pass)."""
        first, second = self.joint_index
        self.mode = np.stack((mode[first], mode[second]))
        self.value = np.stack((value[first], value[second]))
        self._refresh_commands()

    @abc.abstractmethod
    def _derive_body_goals(self) -> None:
        """Derive what the model's compiled steps need from new commands, if anything."""

    @abc.abstractmethod
    def _take_commands(self, mode: Int8Array, value: FloatArray) -> tuple[int, int]:
        """Take flat (J,) commands in one compiled pass (:func:`_take_commands_kernel`).

        The block copy, the mode counts and :meth:`_derive_body_goals`'s work at once;
        returns the number of the group's joints in VELOCITY mode and in EFFORT mode.
        """

    @property
    def is_velocity(self) -> BoolArray:
        """(2, M) joints in VELOCITY mode."""
        self._update_joint_arrays()
        return self._is_velocity

    @property
    def is_effort(self) -> BoolArray:
        """(2, M) joints in EFFORT mode."""
        self._update_joint_arrays()
        return self._is_effort

    @property
    def velocity_goal(self) -> FloatArray:
        """(2, M) velocity goals: the value in VELOCITY mode, else 0."""
        self._update_joint_arrays()
        return self._velocity_goal

    @property
    def effort_goal(self) -> FloatArray:
        """(2, M) effort goals: the value in EFFORT mode, else 0."""
        self._update_joint_arrays()
        return self._effort_goal

    def _update_joint_arrays(self) -> None:
        """Make the per-joint arrays of the last compiled ``set_commands`` (numpy passes)."""
        if self._joint_arrays_stale:
            self._joint_arrays_stale = False
            self._refresh_joint_arrays()

    def disable(self, rows: Index) -> None:
        """Zero goals for some robots (faulted, deactivated, or just re-armed)."""
        self.mode[:, rows] = CommandMode.DISABLED
        self.value[:, rows] = 0.0
        self._refresh_commands()

    def _refresh_commands(self) -> None:
        self._joint_arrays_stale = False
        self._refresh_joint_arrays()
        self.any_effort = bool(self._is_effort.any())
        self.all_velocity = bool(self._is_velocity.all())

    def _refresh_joint_arrays(self) -> None:
        self._is_velocity = self.mode == CommandMode.VELOCITY
        self._is_effort = self.mode == CommandMode.EFFORT
        # A disabled joint has velocity goal 0, so the lag brings it to rest.
        self._velocity_goal = np.where(self._is_velocity, self.value, 0.0)
        self._effort_goal = np.where(self._is_effort, self.value, 0.0)

    def step(self, dt_s: float, noise: FloatArray | None, *, last: bool = False) -> None:
        """Integrate one physics step.

        Args:
            dt_s: Step length (s), > 0.
            noise: (2, M) perturbations (m/s) of each wheel's rim speed (diff drive) or of
                each world velocity component (point mass), or ``None``.
            last: The last step of an advance: a compiled step may then renormalise the
                headings on the way (``finish_advance`` does it otherwise).
        """
        self._heading_renormalised = False
        self._step(dt_s, self._coefficients(dt_s), noise, last)
        self._last_step_s = dt_s

    def renormalise_heading(self) -> None:
        """Undo the rounding drift of the heading vectors' length (once per advance)."""
        length = np.sqrt(self.heading_cos * self.heading_cos + self.heading_sin * self.heading_sin)
        self.heading_cos /= length
        self.heading_sin /= length

    def finish_advance(
        self, elapsed_s: float, plant_x_m: FloatArray, plant_y_m: FloatArray
    ) -> None:
        """Work done once per ``advance`` rather than every physics step.

        Renormalises the headings (unless the last step did) and writes the group's
        positions into the plant-wide arrays at its rows.

        Args:
            elapsed_s: Plant time the advance covered (s), > 0.
            plant_x_m: (N,) plant-wide x positions, written at this group's rows.
            plant_y_m: (N,) plant-wide y positions, written at this group's rows.
        """
        renormalise = not self._heading_renormalised
        self._heading_renormalised = False
        # Still views of these very arrays? (A copied plant's are copies: they go out.)
        bound = self._positions_bound and self.x_m.base is plant_x_m and self.y_m.base is plant_y_m
        if not self.compiled:
            self.renormalise_heading()
            plant_x_m[self.robot_index] = self.x_m
            plant_y_m[self.robot_index] = self.y_m
        elif renormalise or not bound:
            _finish_kernel(
                _NO_ROBOTS if bound else self.robots,
                renormalise,
                self.heading_cos,
                self.heading_sin,
                self.x_m,
                self.y_m,
                plant_x_m,
                plant_y_m,
            )

    def joint_effort(self, estimate: FloatArray) -> FloatArray:
        """(2, M) reported efforts: commanded in EFFORT, ``estimate`` in VELOCITY, else 0."""
        # effort_goal is already 0 on every joint that is not in EFFORT mode.
        effort: FloatArray = np.where(self.is_velocity, estimate, self.effort_goal)
        return effort

    def scatter_joints(self, flat: FloatArray, per_joint: FloatArray) -> None:
        """Write (2, M) values into a flat (J,) joint array."""
        first, second = self.joint_index
        flat[first] = per_joint[0]
        flat[second] = per_joint[1]

    def fill_pose(self, attitude_rpy_rad: FloatArray, angular_velocity: FloatArray) -> None:
        """Write yaw and yaw rate into the plant-wide (N, 3) arrays (numpy reference)."""
        rows = self.robot_index
        if isinstance(rows, slice):  # straight into the plant-wide arrays (views)
            np.arctan2(self.heading_sin + 0.0, self.heading_cos, out=attitude_rpy_rad[rows, 2])
        else:
            attitude_rpy_rad[rows, 2] = heading_yaw_rad(self.heading_cos, self.heading_sin)
        angular_velocity[rows, 2] = self.yaw_rate_rad_s

    def read_into(self, records: _PlantRecords, out: _StateArrays) -> None:
        """Write every field of this group's rows of a ``read`` into fresh arrays.

        The compiled pass of what ``ReducedOrderPlant._read_reference`` does with numpy
        (the plant-wide copies, :meth:`fill_pose` and :meth:`fill_state`), then the yaw.
        numpy's ``arctan2`` (its SIMD loop) differs from libm's ``atan2``, which a compiled
        pass would call, by an ulp on about 1 % of the angles, and is several times faster:
        the yaw stays the numpy pass of :func:`heading_yaw_rad`.

        Args:
            records: The plant-wide time, positions and health.
            out: The arrays of the state being read (from ``np.empty``): every element of
                this group's rows is written.
        """
        # Into a contiguous buffer first: the read pass then writes whole attitude rows.
        np.add(self.heading_sin, 0.0, out=self._sin_plus_zero)  # −0.0 → 0.0: never −π
        np.arctan2(self._sin_plus_zero, self.heading_cos, out=self._yaw_rad)
        self._read_kernel(records, out)

    @abc.abstractmethod
    def _read_kernel(self, records: _PlantRecords, out: _StateArrays) -> None:
        """Run this model's compiled read pass (see :meth:`read_into`)."""

    @abc.abstractmethod
    def _reset_motion(self) -> None:
        """Zero every velocity and joint position."""

    @abc.abstractmethod
    def _step(
        self,
        dt_s: float,
        coefficients: _StepCoefficients,
        noise: FloatArray | None,
        last: bool = False,
    ) -> None:
        """Integrate one physics step with precomputed coefficients (``last``: see step)."""

    @abc.abstractmethod
    def fill_state(
        self,
        velocity_world_m_s: FloatArray,
        joint_position: FloatArray,
        joint_velocity: FloatArray,
        joint_effort: FloatArray,
    ) -> None:
        """Write this model's velocities and joint arrays into the plant-wide arrays."""


class _DiffDriveGroup(_ModelGroup):
    """Differential-drive robots: unicycle kinematics driven by two wheels.

    The state is the body velocity (v, ω_z) plus the distance driven and the angle turned;
    wheel speeds and angles follow from them (``ω_L,R = (v ∓ ω_z b/2)/r``), so wheels and
    body always agree and each physics step costs fewer array passes. Because both wheels
    of a robot share one motor time constant, the lag on the wheel speeds equals the same
    lag on (v, ω_z).
    """

    def __init__(
        self, spec: PlantSpec, robots: IntArray, physics_step_s: float, *, compiled: bool = True
    ) -> None:
        super().__init__(spec, robots, physics_step_s, compiled=compiled)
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
        if self.any_effort or not self.compiled:
            self._step_reference(dt_s, coefficients, noise)
            return
        # One compiled pass (the numpy passes of _step_reference and, on the last step of
        # an advance, renormalise_heading, fused: at 100,000 robots ≈ 0.5 ms with 0.01 s
        # steps and ≈ 1.3 ms with 0.1 s ones, against ≈ 2.9 and ≈ 4.3 ms; the same state
        # to the bit). The new velocities go where the previous step's "before" values
        # were, the new headings into the spare pair: no allocation, and no array is both
        # read and written by it.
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

    def _step_reference(
        self, dt_s: float, coefficients: _StepCoefficients, noise: FloatArray | None
    ) -> None:
        """One physics step as whole-array numpy passes (with effort commands, and tests)."""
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

    def fill_state(
        self,
        velocity_world_m_s: FloatArray,
        joint_position: FloatArray,
        joint_velocity: FloatArray,
        joint_effort: FloatArray,
    ) -> None:
        """Body velocity along the heading; wheel angles, speeds and torques."""
        rows = self.robot_index
        if isinstance(rows, slice):  # write straight into the plant-wide array (a view)
            np.multiply(self.speed_m_s, self.heading_cos, out=velocity_world_m_s[rows, 0])
            np.multiply(self.speed_m_s, self.heading_sin, out=velocity_world_m_s[rows, 1])
        else:
            velocity_world_m_s[rows, 0] = self.speed_m_s * self.heading_cos
            velocity_world_m_s[rows, 1] = self.speed_m_s * self.heading_sin
        self._scatter_wheels(joint_position, self.distance_m, self.turned_rad)
        self._scatter_wheels(joint_velocity, self.speed_m_s, self.yaw_rate_rad_s)
        # Inverse dynamics of the last physics step: the force and yaw torque that produced
        # its change of speed and yaw rate against the rolling damping, split over the wheels.
        per_step = 1.0 / self._last_step_s
        half_torque_n_m = self.speed_m_s - self._speed_before_m_s
        half_torque_n_m *= per_step
        scratch = ROLLING_DAMPING_1_S * self.speed_m_s
        half_torque_n_m += scratch  # now the acceleration against the damping
        half_torque_n_m *= self._half_torque_per_accel
        rim_torque_n_m = self.yaw_rate_rad_s - self._yaw_rate_before_rad_s
        rim_torque_n_m *= per_step
        np.multiply(ROLLING_DAMPING_1_S, self.yaw_rate_rad_s, out=scratch)
        rim_torque_n_m += scratch  # now the yaw acceleration against the damping
        rim_torque_n_m *= self._rim_torque_per_yaw_accel
        self._scatter(joint_effort, half_torque_n_m, rim_torque_n_m, estimate=True)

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

    def _scatter_wheels(self, flat: FloatArray, along: FloatArray, turn: FloatArray) -> None:
        """Write wheel values (rad, rad/s) of body values (m and rad, or m/s and rad/s)."""
        rim = turn * self.half_track_m
        self._scatter(flat, along, rim, estimate=False)

    def _scatter(
        self, flat: FloatArray, middle: FloatArray, offset: FloatArray, *, estimate: bool
    ) -> None:
        """Write ``middle ∓ offset`` into the (J,) array's left and right wheel joints.

        Wheel values (``estimate`` false) are divided by the wheel radius; efforts
        (``estimate`` true) are taken where a wheel is in VELOCITY mode, the commanded
        effort elsewhere.
        """
        for joint, combine in zip(self.joint_index, (np.subtract, np.add), strict=True):
            row = 0 if combine is np.subtract else 1
            direct = isinstance(joint, slice)
            out = flat[joint] if direct else np.empty(self.size)
            combine(middle, offset, out=out)
            if not estimate:
                out *= self._per_wheel_radius
            elif not self.all_velocity:
                np.copyto(out, self.effort_goal[row], where=~self.is_velocity[row])
            if not direct:
                flat[joint] = out


class _PointMassGroup(_ModelGroup):
    """Planar point masses driven by world-frame velocity or force components."""

    def __init__(
        self, spec: PlantSpec, robots: IntArray, physics_step_s: float, *, compiled: bool = True
    ) -> None:
        super().__init__(spec, robots, physics_step_s, compiled=compiled)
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
        if self.compiled:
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
        else:
            plant_x_m[self.robot_index] = self.x_m
            plant_y_m[self.robot_index] = self.y_m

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

    def fill_state(
        self,
        velocity_world_m_s: FloatArray,
        joint_position: FloatArray,
        joint_velocity: FloatArray,
        joint_effort: FloatArray,
    ) -> None:
        """World velocity; drive joints at the world position, velocity and force."""
        rows = self.robot_index
        velocity_world_m_s[rows, 0] = self.velocity_m_s[0]
        velocity_world_m_s[rows, 1] = self.velocity_m_s[1]
        self.scatter_joints(joint_position, np.stack((self.x_m, self.y_m)))
        self.scatter_joints(joint_velocity, self.velocity_m_s)
        accel_m_s2 = (self.velocity_m_s - self._velocity_before_m_s) / self._last_step_s
        estimate = self.mass_kg * (accel_m_s2 + ROLLING_DAMPING_1_S * self.velocity_m_s)
        self.scatter_joints(joint_effort, self.joint_effort(estimate))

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


def _check_spec(spec: PlantSpec) -> None:
    """Raise :class:`SpecError` unless every robot is one this plant can simulate."""
    if spec.n_joints != 2 * spec.n_robots:
        raise SpecError(
            f"the sim plant needs two joints per robot; spec has {spec.n_joints} joints "
            f"for {spec.n_robots} robots"
        )
    for index, robot in enumerate(spec.robots):
        where = f"robot {robot.name!r}"
        if robot.model not in _MODEL_JOINTS:
            raise SpecError(f"{where}: the sim plant has no model {robot.model!r}")
        names = (spec.joints[2 * index].name, spec.joints[2 * index + 1].name)
        owners = (spec.joints[2 * index].robot_index, spec.joints[2 * index + 1].robot_index)
        if names != _MODEL_JOINTS[robot.model] or owners != (index, index):
            raise SpecError(
                f"{where}: joints {names} do not match model {robot.model!r}, which needs "
                f"{_MODEL_JOINTS[robot.model]}; build the spec with robot_models.build_spec"
            )
        for joint in spec.joints[2 * index : 2 * index + 2]:
            if not joint.modes <= _DRIVEN_MODES:
                raise SpecError(
                    f"{where}: joint {joint.name!r} accepts {sorted(m.name for m in joint.modes)}; "
                    "the sim plant drives velocity and effort only"
                )
        limits = robot.limits
        numbers = {
            "radius_m": robot.radius_m,
            "mass_kg": robot.mass_kg,
            "motor_time_constant_s": robot.motor_time_constant_s,
            "max_speed_m_s": limits.max_speed_m_s,
            "max_accel_m_s2": limits.max_accel_m_s2,
            "max_turn_rate_rad_s": limits.max_turn_rate_rad_s,
        }
        for name, number in numbers.items():
            if not 0 <= number < np.inf:
                raise SpecError(f"{where}: {name} must be finite and ≥ 0, got {number}")
        if not robot.mass_kg > 0:
            raise SpecError(f"{where}: mass_kg must be > 0, got {robot.mass_kg}")
        if robot.model == DIFF_DRIVE:
            for name, number in {
                "wheel_radius_m": robot.wheel_radius_m,
                "track_width_m": robot.track_width_m,
                "radius_m": robot.radius_m,
            }.items():
                if not 0 < number < np.inf:
                    raise SpecError(f"{where}: {name} must be finite and > 0, got {number}")


class ReducedOrderPlant(LifecyclePlant):
    """A group of differential-drive robots and point masses, integrated as arrays.

    Backend ``"sim"`` of :func:`herdsman.controller.hal.create_plant`. The module docstring lists
    the equations, the order of the mobility limits and what each state field means.
    Time starts at 0 on ``configure``; ``advance`` integrates with fixed steps of
    ``setup.physics_step_s`` (the last one shorter when ``until_s`` is not a whole number
    of steps away). The plant holds no threads, files or sockets.

    Args:
        spec: Robots and joints; every robot's model must be ``diff_drive`` or
            ``point_mass`` with the joints :func:`herdsman.controller.robot_models.build_spec` lays
            out.
        setup: Initial poses, seed, physics step and options (see the module docstring).
        compiled: Run ``read``, ``write`` and ``advance`` as the compiled passes (the
            default). False runs the numpy formulations they fuse instead, the references
            the tests compare them with: the same states to the bit, only slower.

    Raises:
        SpecError: the spec has a robot this plant cannot simulate, the setup does not
            match the spec, or an option is unknown or invalid. Later, ``advance`` raises
            it for a time earlier than the plant's.

    Attributes:
        contact_events: Number of times a pair of robots came into contact (see
            :class:`herdsman.sim_backend.contacts.ContactTracker`); overlaps present at
            ``configure`` count once.

    Example:
        >>> from herdsman.controller.hal import create_plant
        >>> plant = create_plant("sim", spec, setup)  # doctest: +SKIP
        >>> with plant:  # doctest: +SKIP
        ...     plant.configure(); plant.activate()
        ...     plant.write(commands); plant.advance(0.01); state = plant.read()
    """

    def __init__(self, spec: PlantSpec, setup: PlantSetup, *, compiled: bool = True) -> None:
        super().__init__(spec)
        self._compiled = compiled
        setup.check(spec)
        _check_spec(spec)
        unknown = set(setup.options) - set(KNOWN_OPTIONS)
        if unknown:
            raise SpecError(
                f"unknown sim options {sorted(unknown)}; known options: {list(KNOWN_OPTIONS)}"
            )
        self._setup = setup
        self._physics_step_s = float(setup.physics_step_s)
        self._noise_std_m_s = _parse_noise(setup.options)
        self._scheduled_faults = parse_scheduled_faults(spec, setup.options.get(OPTION_FAULTS, []))
        self._next_fault = 0

        n = spec.n_robots
        # The spec is frozen: its sizes, read every tick, are kept as plain ints.
        self._n_robots = n
        self._n_joints = spec.n_joints
        models = np.array([robot.model for robot in spec.robots], dtype=object)
        self._groups: list[_ModelGroup] = []
        self._group_of_robot = np.zeros(n, dtype=np.intp)
        self._row_in_group = np.zeros(n, dtype=np.intp)
        for model, group_class in ((DIFF_DRIVE, _DiffDriveGroup), (POINT_MASS, _PointMassGroup)):
            robots = np.flatnonzero(models == model).astype(np.intp)
            if robots.size:
                self._group_of_robot[robots] = len(self._groups)
                self._row_in_group[robots] = np.arange(robots.size)
                self._groups.append(
                    group_class(spec, robots, self._physics_step_s, compiled=compiled)
                )

        self._time_s = 0.0
        self._rng = np.random.default_rng(setup.seed)
        self._x_m = np.zeros(n)
        self._y_m = np.zeros(n)
        self._z_m = np.zeros(n)
        self._health = np.full(n, Health.OK, dtype=np.int8)
        self._fault_time_s = np.zeros(n)
        self._reasons = [""] * n
        self._reasons_tuple: tuple[str, ...] = tuple(self._reasons)
        self._n_faulted = 0
        self._faulted_joints = np.zeros(0, dtype=np.intp)  # joints of FAULT robots
        self._contacts = ContactTracker(spec.radius_m)
        self.contact_events = 0

    # ---- lifecycle hooks ------------------------------------------------------------------

    def _on_configure(self) -> None:
        initial = self._setup.initial_position_world_m
        self._time_s = 0.0
        self._rng = np.random.default_rng(self._setup.seed)
        self._x_m = initial[:, 0].astype(np.float64, copy=True)
        self._y_m = initial[:, 1].astype(np.float64, copy=True)
        self._z_m = initial[:, 2].astype(np.float64, copy=True)
        yaw_rad = np.asarray(self._setup.initial_yaw_rad, dtype=np.float64)
        for group in self._groups:
            rows = group.robots
            group.bind_positions(self._x_m, self._y_m)
            group.reset(self._x_m[rows], self._y_m[rows], yaw_rad[rows])
        self._check_contacts()
        self._fire_due_faults(self._time_s)

    def _on_activate(self) -> None:
        # Zero goals: reactivation never jumps to targets written before a deactivate.
        for group in self._groups:
            group.disable(slice(None))

    def _on_deactivate(self) -> None:
        for group in self._groups:
            group.disable(slice(None))

    def _on_shutdown(self) -> None:
        # Nothing to release: no threads, files or devices. Drop the commands so a
        # lingering reference to the plant holds no live goals.
        for group in self._groups:
            group.disable(slice(None))

    # ---- read / write / advance -----------------------------------------------------------

    def _on_read(self) -> PlantState:
        if not self._compiled:
            return self._read_reference()
        n, n_joints = self._n_robots, self._n_joints
        # Fresh arrays every read (the state must not alias what the plant mutates later);
        # the group passes write every element, so none needs zeroing first. Positional:
        # in _StateArrays's field order (keywords cost ≈ 0.5 µs a read).
        out = _StateArrays(
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty(n_joints),
            np.empty(n_joints),
            np.empty(n_joints),
            np.empty(n, dtype=np.int8),
            np.empty(n),
        )
        records = _PlantRecords(
            self._time_s, self._x_m, self._y_m, self._z_m, self._health, self._fault_time_s
        )
        for group in self._groups:
            group.read_into(records, out)
        return PlantState.assemble(
            time_s=self._time_s,
            position_world_m=out.position_world_m,
            attitude_rpy_rad=out.attitude_rpy_rad,
            velocity_world_m_s=out.velocity_world_m_s,
            angular_velocity_world_rad_s=out.angular_velocity_world_rad_s,
            joint_position=out.joint_position,
            joint_velocity=out.joint_velocity,
            joint_effort=out.joint_effort,
            health=out.health,
            health_reason=self._reasons_tuple,
            last_good_time_s=out.last_good_time_s,
            contact_pairs=self._contacts.pairs,
        )

    def _read_reference(self) -> PlantState:
        """``read`` as whole-array numpy passes: the reference of the compiled read."""
        n, n_joints = self.spec.n_robots, self.spec.n_joints
        position = np.empty((n, 3))
        position[:, 0] = self._x_m
        position[:, 1] = self._y_m
        position[:, 2] = self._z_m
        attitude = np.zeros((n, 3))
        velocity = np.zeros((n, 3))
        angular_velocity = np.zeros((n, 3))
        joint_position = np.empty(n_joints)
        joint_velocity = np.empty(n_joints)
        joint_effort = np.empty(n_joints)
        for group in self._groups:
            group.fill_pose(attitude, angular_velocity)
            group.fill_state(velocity, joint_position, joint_velocity, joint_effort)
        health = self._health.copy()
        last_good = np.where(health == Health.OK, self._time_s, self._fault_time_s)
        return PlantState(
            time_s=self._time_s,
            position_world_m=position,
            attitude_rpy_rad=attitude,
            velocity_world_m_s=velocity,
            angular_velocity_world_rad_s=angular_velocity,
            joint_position=joint_position,
            joint_velocity=joint_velocity,
            joint_effort=joint_effort,
            health=health,
            health_reason=self._reasons_tuple,
            last_good_time_s=last_good,
            contact_pairs=self._contacts.pairs,
        )

    def _on_write(self, commands: JointCommands) -> None:
        if not self._compiled:
            self._write_reference(commands)
            return
        if self._n_faulted:
            # As _write_reference does, by the joints of the faulted robots it keeps.
            commands.mode[self._faulted_joints] = CommandMode.DISABLED
            commands.value[self._faulted_joints] = 0.0
        for group in self._groups:
            group.set_commands(commands.mode, commands.value)

    def _write_reference(self, commands: JointCommands) -> None:
        """``write``'s hook as whole-array numpy passes: the reference of the compiled one."""
        if self._n_faulted:
            # A robot may have faulted after the reading the safety filter used. Disable it
            # here too, in place: these arrays are the filter's fresh output, which write()
            # returns, so the caller sees what was really sent.
            faulted = self._health[self.spec.joint_robot_index] == Health.FAULT
            commands.mode[faulted] = CommandMode.DISABLED
            commands.value[faulted] = 0.0
        for group in self._groups:
            group.set_commands_reference(commands.mode, commands.value)

    def _on_advance(self, until_s: float) -> None:
        start_s = self._time_s
        if until_s < start_s:
            raise SpecError(
                f"advance({until_s!r}) would go back in time: the plant is at {start_s!r} s"
            )
        step_s = self._physics_step_s
        exact_steps = (until_s - start_s) / step_s
        n_steps = round(exact_steps)
        if abs(exact_steps - n_steps) > _STEP_TOLERANCE * max(1.0, exact_steps):
            n_steps = math.ceil(exact_steps)  # the last step is shorter
        for k in range(n_steps):
            step_start_s = start_s + k * step_s
            if self._next_fault < len(self._scheduled_faults):  # mostly none left: no call
                self._fire_due_faults(step_start_s)
            dt_s = step_s if k < n_steps - 1 else until_s - step_start_s
            if abs(dt_s - step_s) <= _STEP_TOLERANCE * step_s:
                dt_s = step_s  # reuse the cached coefficients despite rounding
            if dt_s <= 0.0:
                break
            for group in self._groups:
                noise = None
                if self._noise_std_m_s > 0.0:
                    noise = self._rng.standard_normal((2, group.size)) * self._noise_std_m_s
                group.step(dt_s, noise, last=k == n_steps - 1)
        self._time_s = float(until_s)
        if self._next_fault < len(self._scheduled_faults):
            self._fire_due_faults(self._time_s)
        if n_steps:
            for group in self._groups:
                group.finish_advance(until_s - start_s, self._x_m, self._y_m)
            self._check_contacts()

    def _check_contacts(self) -> None:
        if self._compiled:
            self._contacts.update(self._x_m, self._y_m)
        else:
            self._contacts.update_reference(self._x_m, self._y_m)
        self.contact_events = self._contacts.events

    # ---- health -----------------------------------------------------------------------------

    def _robot(self, robot_index: int) -> int:
        try:
            index = operator.index(robot_index)
        except TypeError:
            raise SpecError(f"robot index must be an integer, got {robot_index!r}") from None
        if not 0 <= index < self.spec.n_robots:
            raise SpecError(f"no robot {index}: the plant has {self.spec.n_robots} robots")
        return index

    def _set_fault(self, robot_index: int, reason: str, time_s: float) -> None:
        if self._health[robot_index] == Health.FAULT:
            return  # the first reason and time are the informative ones
        self._health[robot_index] = Health.FAULT
        self._fault_time_s[robot_index] = time_s
        self._reasons[robot_index] = reason
        self._reasons_tuple = tuple(self._reasons)
        self._n_faulted += 1
        self._update_faulted_joints()
        group = self._groups[self._group_of_robot[robot_index]]
        group.disable(np.array([self._row_in_group[robot_index]]))

    def _update_faulted_joints(self) -> None:
        self._faulted_joints = np.flatnonzero(
            self._health[self.spec.joint_robot_index] == Health.FAULT
        )

    def _fire_due_faults(self, time_s: float) -> None:
        tolerance_s = _STEP_TOLERANCE * self._physics_step_s
        faults = self._scheduled_faults
        while self._next_fault < len(faults) and faults[self._next_fault].at_s <= (
            time_s + tolerance_s
        ):
            fault = faults[self._next_fault]
            self._set_fault(fault.robot_index, fault.reason, time_s)
            self._next_fault += 1

    def inject_fault(self, robot_index: int, reason: str) -> None:
        """Make one robot fail now, as a broken motor driver would.

        The robot's health becomes FAULT with ``reason``; its ``last_good_time_s`` stays at
        the current plant time; its joints get no drive (they coast to a stop through the
        motor lag) and its commands are disabled in what ``write`` returns. A robot that
        is already faulted keeps its first reason and time.

        Args:
            robot_index: Index of the robot.
            reason: Why it failed; shown in ``health_reason``.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot, or an empty reason.
        """
        self._require("inject_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = self._robot(robot_index)
        if not isinstance(reason, str) or not reason:
            raise SpecError("a fault needs a non-empty reason")
        self._set_fault(index, reason, self._time_s)

    def clear_fault(self, robot_index: int) -> None:
        """Re-arm a faulted robot: health OK again, starting from its measured state.

        Its joints hold zero goals (they are disabled) until the next ``write``, so the
        robot never jumps to a target written before the fault. Does nothing to a robot
        that is not faulted.

        Args:
            robot_index: Index of the robot.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot.
        """
        self._require("clear_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = self._robot(robot_index)
        if self._health[index] != Health.FAULT:
            return
        self._health[index] = Health.OK
        self._reasons[index] = ""
        self._reasons_tuple = tuple(self._reasons)
        self._n_faulted -= 1
        self._update_faulted_joints()
        group = self._groups[self._group_of_robot[index]]
        group.disable(np.array([self._row_in_group[index]]))
