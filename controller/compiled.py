"""The options of every numba-compiled function in herdsman, in one place.

``cache=True`` keeps the machine code in ``__pycache__`` beside the sources, so a process
compiles a kernel only the first time it is called on a machine (compilation is lazy: a
kernel that a team never calls is never compiled). ``nogil=True`` lets other Python
threads (the service's API, telemetry, a bus's reader) run while a kernel does.
``error_model="numpy"`` drops the zero-divisor check Python semantics would put before
every division; kernels keep their divisors away from zero themselves. No ``fastmath``:
numba then neither reassociates nor contracts multiply-adds, so a kernel does the operations
of the numpy formulation it is tested against in the same order, and gives the same bits.

Beside the decorator, the scalar helpers kernels of several packages share:
:func:`wrap_angle` (with :func:`wrap_angles`, its array form) and :func:`vector_length`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final, TypeVar, cast, overload

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = [
    "FAST_WRAP_LIMIT_RAD",
    "LARGEST_SQUARE",
    "SMALLEST_SQUARE",
    "compiled",
    "vector_length",
    "wrap_angle",
    "wrap_angles",
]

_Function = TypeVar("_Function", bound=Callable[..., Any])


@overload
def compiled(function: _Function, /) -> _Function: ...


@overload
def compiled(
    *, inline: bool = False, parallel: bool = False
) -> Callable[[_Function], _Function]: ...


def compiled(
    function: _Function | None = None, /, *, inline: bool = False, parallel: bool = False
) -> _Function | Callable[[_Function], _Function]:
    """``numba.njit`` with herdsman's options, typed so that a kernel keeps its signature.

    Use as ``@compiled`` or ``@compiled(inline=True)``.

    Args:
        function: The function to compile (when used without arguments).
        inline: Inline the function into its compiled callers (numba IR level), so a small
            helper costs no call.
        parallel: Compile ``prange`` loops to run on numba's thread pool.

    Returns:
        The compiled function, or a decorator that compiles one.
    """
    options: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}
    if inline:
        options["inline"] = "always"
    if parallel:
        options["parallel"] = True
    decorator = cast(Callable[[_Function], _Function], njit(**options))
    return decorator if function is None else decorator(function)


_PI: Final = math.pi
_TWO_PI: Final = 2.0 * math.pi

FAST_WRAP_LIMIT_RAD: Final = 1e9
"""Below this magnitude an angle is wrapped by ``floor`` (losing less than 1e-6 rad), above
it (and for NaN and ±inf) by the exact, slower modulo."""


@compiled(inline=True)
def _wrap_exact(angle_rad: float) -> float:
    """The modulo (fmod-based) wrap into [−π, π): exact, for any angle; NaN for NaN, ±inf."""
    exact = float(np.mod(angle_rad + _PI, _TWO_PI)) - _PI
    return -_PI if exact >= _PI else exact


@compiled(inline=True)
def _wrap_fast(angle_rad: float) -> float:
    """The ``floor`` wrap into [−π, π), for angles below :data:`FAST_WRAP_LIMIT_RAD`.

    Faster than the modulo and exact enough there; the two corrections keep rounding from
    leaving the interval.
    """
    wrapped = angle_rad - _TWO_PI * math.floor((angle_rad + _PI) * (1.0 / _TWO_PI))
    if wrapped >= _PI:
        wrapped -= _TWO_PI
    if wrapped < -_PI:
        wrapped += _TWO_PI
    return wrapped


@compiled(inline=True)
def wrap_angle(angle_rad: float) -> float:
    """One angle wrapped into [−π, π), for compiled code (and Python floats).

    The formula is chosen by the angle's own magnitude: none below π (the angle comes back
    as it is), ``floor`` below :data:`FAST_WRAP_LIMIT_RAD`, the exact modulo above.

    Args:
        angle_rad: An angle, in rad.

    Returns:
        The angle in [−π, π), in rad; NaN for NaN and ±inf.
    """
    magnitude = abs(angle_rad)
    if magnitude < _PI:
        return angle_rad
    if not magnitude < FAST_WRAP_LIMIT_RAD:
        return _wrap_exact(angle_rad)
    return _wrap_fast(angle_rad)


@compiled
def _wrap_all(
    angle_rad: npt.NDArray[np.float64], exact: bool, out: npt.NDArray[np.float64]
) -> None:
    """``out`` = every angle wrapped by one formula (:func:`wrap_angles` chooses which)."""
    for i in range(angle_rad.size):
        out[i] = _wrap_exact(angle_rad[i]) if exact else _wrap_fast(angle_rad[i])


def wrap_angles(angle_rad: npt.ArrayLike, *, exact: bool = False) -> npt.NDArray[np.float64]:
    """Angles wrapped into [−π, π): the formulas of :func:`wrap_angle`, over an array.

    Unlike :func:`wrap_angle`, the formula is chosen once for the whole array, by its
    largest magnitude (NaN counting as huge), so that the result of an array does not
    depend on how it is cut up by robot: angles all below π come back as they are (the
    input array itself, when it is one of float64), otherwise all are wrapped by ``floor``,
    or all by the modulo if any magnitude is not below :data:`FAST_WRAP_LIMIT_RAD`.

    Args:
        angle_rad: Angles in rad, any shape.
        exact: Wrap every angle by the modulo (also angles below π, which it may round):
            for callers whose results were made that way.

    Returns:
        Same shape, in [−π, π), in rad; NaN stays NaN and ±inf becomes NaN.
    """
    angle = np.asarray(angle_rad, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        largest = float(np.max(np.abs(angle), initial=0.0))
    if largest < _PI and not exact:
        return angle
    out = np.empty(angle.shape)
    _wrap_all(angle.ravel(), exact or not largest < FAST_WRAP_LIMIT_RAD, out.reshape(-1))
    return out


SMALLEST_SQUARE: Final = 1e-290
"""Between this and :data:`LARGEST_SQUARE` a square of a length is neither subnormal nor
infinite, so its square root is the length to within an ulp."""
LARGEST_SQUARE: Final = 1e290
"""See :data:`SMALLEST_SQUARE`."""


@compiled(inline=True)
def vector_length(x: float, y: float) -> float:
    """``|(x, y)|``: the square root of the square, ``hypot`` only where it under- or overflows.

    Within an ulp of ``hypot``, which is a libm call costing several times as much. Every
    kernel that compares or combines lengths takes them here, so that they agree to the bit.

    Args:
        x: First component.
        y: Second component.

    Returns:
        The length, in the unit of the components.
    """
    square = x * x + y * y
    if SMALLEST_SQUARE < square < LARGEST_SQUARE:
        return math.sqrt(square)
    return math.hypot(x, y)
