"""Compiled differential-drive wheel speeds (numba), behind :mod:`.diff_drive`'s methods.

Nothing here is public. :class:`~herdsman.controller.locomotion.diff_drive.DiffDriveLocomotion`
validates shapes, builds the tables and calls :func:`write_velocity_kernel` and
:func:`wheel_speeds_kernel`; ``tests/locomotion/references.py`` keeps the whole-array numpy
formulation these are tested against (``tests/locomotion/test_diff_drive_kernel.py``).

Same bits as numpy
------------------

The per-robot steps do the floating-point operations of the numpy formulation in the same
order, with numpy's tie and signed-zero rules (``np.clip`` and ``np.maximum`` return the
second operand on a tie: :func:`_clip`, :func:`_maximum`), and numba without ``fastmath``
neither reassociates nor contracts multiply-adds. So a robot's wheel speeds are the numpy
code's for that robot alone, to the last bit. What may differ:

* on a group: ``wrap_angle`` picks its formula from the largest angle of the whole array,
  so in numpy one robot's large angle can change the last bits of other robots' heading
  errors; here (:func:`~herdsman.controller.compiled.wrap_angle`) each robot's own angle
  picks it, and a robot's commands depend on its own inputs only.
* ``math.cos`` is libm's cosine; ``np.cos`` may use a vectorised one that differs from it
  by an ulp on some CPUs (on others they agree on every input tried).

Cost
----

The whole law as one loop over the robots is slow for compiled code: one robot's chain of
dependent operations (three wraps, clips, a cosine, a division) is long and the cosine
call keeps the processor from overlapping many robots. So a call runs four loops, each its
own compiled function, over scratch rows:

1. inputs → heading error and clipped speed (branchy: sanitising and wrapping);
2. the cosine factor (one libm call per moving robot; about half of the total);
3. the wheel speeds and their common scaling (no branches or calls: LLVM vectorises it);
4. the scatter into the command arrays; fused with step 3 where the wheels of robot r
   are joints ``2r + first`` and ``2r + first + 1`` (a group of differential drives
   alone), which makes the stores regular enough to vectorise too.

That costs a fraction of the numpy formulation. Index tables are unsigned, which spares
every gathered index numba's negative-index wrap-around (a large part of step 1's cost).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final, TypeVar

import numpy as np
import numpy.typing as npt

from herdsman.controller.compiled import compiled, wrap_angle
from herdsman.controller.hal.types import CommandMode, FloatArray, Int8Array

_Function = TypeVar("_Function", bound=Callable[..., Any])

UIntArray = npt.NDArray[np.uintp]
"""Indices as unsigned integers (see the module docstring)."""

# Rows of the (3, R) index table: a robot's row of the state and its wheel joints.
I_ROBOT, I_LEFT, I_RIGHT = range(3)
N_INDEX: Final = 3
# Rows of the (7, R) parameter table (rows, so that step 3 reads each one contiguously).
# The heading gain is a row too: each robot may have its own.
(
    P_MAX_SPEED_M_S,
    P_MAX_TURN_RATE_RAD_S,
    P_HALF_TRACK_M,
    P_INVERSE_WHEEL_RADIUS_PER_M,
    P_INVERSE_LEFT_LIMIT_S_RAD,
    P_INVERSE_RIGHT_LIMIT_S_RAD,
    P_HEADING_GAIN_PER_S,
) = range(7)
N_PARAMETERS: Final = 7

_VELOCITY: Final = int(CommandMode.VELOCITY)
# Above this heading error (a little more than π/2) cos is negative, so max(cos e, 0) is
# exactly 0 and the cosine need not be computed. The margin over π/2 (3.7e-6 rad) is far
# above any cosine's rounding error.
_NO_FORWARD_ERROR_RAD: Final = 1.5708
# Rows of the kernels' scratch table.
_S_ERROR, _S_SPEED, _S_ALONG = range(3)


@compiled(inline=True)
def _clip(value: float, low: float, high: float) -> float:
    """``np.clip`` of one finite value: a bound on a tie, as numpy (so ``-0.0`` → ``0.0``).

    :func:`herdsman.controller.locomotion._scalar.clip` returns ``value`` on a tie, which differs
    in the sign of a zero speed; the callers here pass finite values only.
    """
    bounded = value if value > low else low
    return bounded if bounded < high else high


@compiled(inline=True)
def _maximum(first: float, second: float) -> float:
    """``np.maximum`` of two values: NaN if either is, ``second`` on a tie, as numpy."""
    return first if first > second or math.isnan(first) else second


@compiled(inline=True)
def heading_error_and_speed(
    yaw_rad: float, heading_rad: float, speed_m_s: float, max_speed_m_s: float
) -> tuple[float, float]:
    """Wrapped heading error (rad) and the speed clipped to ``[0, max_speed_m_s]`` (m/s).

    Zero for both when an input is not finite.
    """
    if abs(yaw_rad) < math.pi and abs(heading_rad) < math.pi and abs(speed_m_s) < math.inf:
        # The usual case (plants and navigation report wrapped angles). wrap returns an
        # angle below π in magnitude as it is, so this is the formula below without the
        # two calls that would change nothing (and mostly without the third).
        difference_rad = heading_rad - yaw_rad
        error_rad = difference_rad if abs(difference_rad) < math.pi else wrap_angle(difference_rad)
    else:
        if not (math.isfinite(yaw_rad) and math.isfinite(heading_rad) and math.isfinite(speed_m_s)):
            # Zero heading error and zero speed: zero wheel speeds, by the formulas below.
            yaw_rad, heading_rad, speed_m_s = 0.0, 0.0, 0.0
        # Wrapped before subtracting: the difference of two huge finite angles may overflow.
        error_rad = wrap_angle(wrap_angle(heading_rad) - wrap_angle(yaw_rad))
    return error_rad, _clip(speed_m_s, 0.0, max_speed_m_s)


@compiled(inline=True)
def forward_factor(error_rad: float, limited_speed_m_s: float) -> float:
    """``max(cos e, 0)``, or 0 where the forward speed is 0 whatever the factor.

    Skipping the cosine there gives the same bits: the clipped speed is then +0.0, and
    +0.0 times any finite non-negative factor is +0.0.
    """
    if limited_speed_m_s > 0.0 and abs(error_rad) < _NO_FORWARD_ERROR_RAD:
        return _maximum(math.cos(error_rad), 0.0)
    return 0.0


@compiled(inline=True)
def wheel_pair(
    error_rad: float,
    limited_speed_m_s: float,
    along: float,
    parameters: FloatArray,
    r: int,
) -> tuple[float, float]:
    """Left and right wheel speeds (rad/s) of column ``r`` of the parameter table."""
    max_turn_rate = parameters[P_MAX_TURN_RATE_RAD_S, r]
    turn_rad_s = _clip(
        parameters[P_HEADING_GAIN_PER_S, r] * error_rad, -max_turn_rate, max_turn_rate
    )
    forward_m_s = limited_speed_m_s * along
    rim_m_s = turn_rad_s * parameters[P_HALF_TRACK_M, r]
    inverse_radius = parameters[P_INVERSE_WHEEL_RADIUS_PER_M, r]
    left_rad_s = (forward_m_s - rim_m_s) * inverse_radius
    right_rad_s = (forward_m_s + rim_m_s) * inverse_radius
    # The larger fraction of its limit either wheel asks for; above 1, both are scaled.
    over = _maximum(
        abs(left_rad_s) * parameters[P_INVERSE_LEFT_LIMIT_S_RAD, r],
        abs(right_rad_s) * parameters[P_INVERSE_RIGHT_LIMIT_S_RAD, r],
    )
    scale = 1.0 / _maximum(over, 1.0)
    return left_rad_s * scale, right_rad_s * scale


# --- the four steps (module docstring), each its own compiled loop ---------------------


@compiled
def _gathered_errors(
    index: UIntArray,
    attitude_rpy_rad: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    parameters: FloatArray,
    error_rad: FloatArray,
    limited_speed_m_s: FloatArray,
) -> None:
    """Step 1 for robots read from the whole group's arrays through ``index``."""
    for r in range(index.shape[1]):
        robot = index[I_ROBOT, r]
        error_rad[r], limited_speed_m_s[r] = heading_error_and_speed(
            attitude_rpy_rad[robot, 2],
            heading_rad[robot],
            speed_m_s[robot],
            parameters[P_MAX_SPEED_M_S, r],
        )


@compiled
def _direct_errors(
    yaw_rad: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    parameters: FloatArray,
    error_rad: FloatArray,
    limited_speed_m_s: FloatArray,
) -> None:
    """Step 1 for inputs already in parameter-table order."""
    for r in range(parameters.shape[1]):
        error_rad[r], limited_speed_m_s[r] = heading_error_and_speed(
            yaw_rad[r], heading_rad[r], speed_m_s[r], parameters[P_MAX_SPEED_M_S, r]
        )


@compiled
def _forward_factors(
    error_rad: FloatArray, limited_speed_m_s: FloatArray, along: FloatArray
) -> None:
    """Step 2."""
    for r in range(error_rad.shape[0]):
        along[r] = forward_factor(error_rad[r], limited_speed_m_s[r])


@compiled
def _wheel_speeds(
    error_rad: FloatArray,
    limited_speed_m_s: FloatArray,
    along: FloatArray,
    parameters: FloatArray,
    left_rad_s: FloatArray,
    right_rad_s: FloatArray,
) -> None:
    """Step 3."""
    for r in range(error_rad.shape[0]):
        left_rad_s[r], right_rad_s[r] = wheel_pair(
            error_rad[r], limited_speed_m_s[r], along[r], parameters, r
        )


@compiled
def _scatter(
    index: UIntArray,
    left_rad_s: FloatArray,
    right_rad_s: FloatArray,
    mode: Int8Array,
    value: FloatArray,
) -> None:
    """Step 4: VELOCITY commands of each robot's wheel joints."""
    for r in range(index.shape[1]):
        left, right = index[I_LEFT, r], index[I_RIGHT, r]
        mode[left] = _VELOCITY
        value[left] = left_rad_s[r]
        mode[right] = _VELOCITY
        value[right] = right_rad_s[r]


@compiled
def _wheel_speeds_into_pairs(
    error_rad: FloatArray,
    limited_speed_m_s: FloatArray,
    along: FloatArray,
    parameters: FloatArray,
    first_joint: int,
    mode: Int8Array,
    value: FloatArray,
) -> None:
    """Steps 3 and 4 at once where robot r's wheels are joints ``first + 2r`` and ``+ 1``.

    That is the layout of a group of differential drives alone; the stores then form a
    regular pattern that LLVM vectorises along with step 3, a good part of the whole call
    saved.
    """
    count = error_rad.shape[0]
    pair_mode = mode[first_joint : first_joint + 2 * count]
    pair_value = value[first_joint : first_joint + 2 * count]
    for r in range(count):
        left_rad_s, right_rad_s = wheel_pair(
            error_rad[r], limited_speed_m_s[r], along[r], parameters, r
        )
        pair_mode[2 * r] = _VELOCITY
        pair_mode[2 * r + 1] = _VELOCITY
        pair_value[2 * r] = left_rad_s
        pair_value[2 * r + 1] = right_rad_s


# --- entry points ------------------------------------------------------------------------


@compiled
def write_velocity_kernel(
    attitude_rpy_rad: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    index: UIntArray,
    first_pair_joint: int,
    parameters: FloatArray,
    mode: Int8Array,
    value: FloatArray,
) -> None:
    """Wheel speeds of every robot of ``index``, written as VELOCITY commands.

    ``attitude_rpy_rad`` (N, 3), ``heading_rad`` and ``speed_m_s`` (N,) are the whole
    group's; ``mode`` and ``value`` (J,) the whole plant's. ``first_pair_joint`` ≥ 0 says
    that robot r's wheels are joints ``first_pair_joint + 2r`` and ``+ 1`` (the index
    table's wheel rows are then not read); −1 that they are not. No bounds are checked:
    the caller makes sure the index table fits these shapes.
    """
    # Scratch for the whole group rather than in blocks: faster for groups of thousands,
    # and (a reused heap block, no page faults) no slower for far larger ones.
    scratch = np.empty((3, index.shape[1]))
    error_rad, limited_speed_m_s, along = scratch[_S_ERROR], scratch[_S_SPEED], scratch[_S_ALONG]
    _gathered_errors(
        index, attitude_rpy_rad, heading_rad, speed_m_s, parameters, error_rad, limited_speed_m_s
    )
    _forward_factors(error_rad, limited_speed_m_s, along)
    if first_pair_joint >= 0:
        _wheel_speeds_into_pairs(
            error_rad,
            limited_speed_m_s,
            along,
            parameters,
            first_pair_joint,
            mode,
            value,
        )
        return
    wheels_rad_s = np.empty((2, index.shape[1]))
    left_rad_s, right_rad_s = wheels_rad_s[0], wheels_rad_s[1]
    _wheel_speeds(
        error_rad,
        limited_speed_m_s,
        along,
        parameters,
        left_rad_s,
        right_rad_s,
    )
    _scatter(index, left_rad_s, right_rad_s, mode, value)


@compiled
def wheel_speeds_kernel(
    yaw_rad: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    parameters: FloatArray,
    left_rad_s: FloatArray,
    right_rad_s: FloatArray,
) -> None:
    """Wheel speeds of every robot; the (R,) inputs are in parameter-table order."""
    scratch = np.empty((3, parameters.shape[1]))
    error_rad, limited_speed_m_s, along = scratch[_S_ERROR], scratch[_S_SPEED], scratch[_S_ALONG]
    _direct_errors(yaw_rad, heading_rad, speed_m_s, parameters, error_rad, limited_speed_m_s)
    _forward_factors(error_rad, limited_speed_m_s, along)
    _wheel_speeds(
        error_rad,
        limited_speed_m_s,
        along,
        parameters,
        left_rad_s,
        right_rad_s,
    )


def warm_kernels() -> None:
    """Load (or compile) both entry points for the argument types of a control tick.

    Called once per process (the caller caches it), so that the first tick does not pay
    for loading machine code from ``__pycache__``.
    """
    no_robots = np.zeros(0)
    no_parameters = np.zeros((N_PARAMETERS, 0))
    wheel_speeds_kernel(no_robots, no_robots, no_robots, no_parameters, np.zeros(0), np.zeros(0))
    write_velocity_kernel(
        np.zeros((0, 3)),
        no_robots,
        no_robots,
        np.zeros((N_INDEX, 0), dtype=np.uintp),
        -1,
        no_parameters,
        np.zeros(0, dtype=np.int8),
        np.zeros(0),
    )
