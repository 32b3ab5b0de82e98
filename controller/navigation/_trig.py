"""Sine, cosine and arctangent for compiled loops: polynomials the compiler can overlap.

libm's ``sin``, ``cos`` and ``atan2`` are calls, one per robot per pass, that cannot be
overlapped with the loop around it: the sine and cosine of the headings would be most of
the herding vote pass. numpy's own ``sin``, ``cos`` and ``arctan2`` of float64 arrays are
SIMD loops only on CPUs with AVX-512 (Intel's SVML); elsewhere (AVX2, as on AMD EPYC) they
call libm element by element: ``arctan2`` over 10,000 headings took 0.25 ms there, 25 ns
an angle. :func:`sin_cos_into` and :func:`atan2_into` are a handful of multiply-adds per
angle instead, in loops without branches that the compiler turns into SIMD code on any
x86-64 (or ARM) CPU, within two ulps of libm (the tests measure them against
``math.sin``, ``math.cos`` and ``math.atan2``). A kernel that needs them takes them as
arrays; the ``*_rows`` forms compute a range of rows, for passes split over threads.

Sine and cosine: Cody–Waite reduction, ``x = n·π/2 + r`` with ``n`` the nearest integer
to ``x·2/π`` and ``|r| ≤ π/4`` (plus rounding), subtracting ``n`` times π/2 split into
three doubles whose first two carry 33 significant bits, so that ``n·P1`` and ``n·P2`` are
exact for ``|n| < 2²⁰``; then the Taylor series of sin and cos at ``r``, to the terms in
``r¹⁷`` and ``r¹⁶`` (the next terms are below 1e-19 for ``|r| ≤ π/4``), in Horner form;
then the quadrant ``n mod 4`` picks and signs them. Arguments of magnitude
:data:`FAST_LIMIT_RAD` or more, and non-finite ones, go to libm.

Arctangent of ``y / x``: ``t = min(|x|, |y|) / max(|x|, |y|)`` in [0, 1]; above
``tan(π/12)``, ``atan t = π/6 + atan u`` with ``u = (√3·t − 1) / (t + √3)``, so that
``|u| ≤ tan(π/12) ≈ 0.268``; then the Taylor series of atan at ``u`` to the term in
``u²⁹`` (the next is below 1e-19), in Horner form; then the octant: ``π/2 − a`` where
``|y| > |x|``, ``π − a`` where ``x < 0``, and the sign of ``y``, each with π split into two
doubles. Zeros of both, infinities and NaN go to libm.

π comes from its decimal digits (:data:`_PI_DIGITS`); the splits, √3 and the coefficients
``1/k!`` and ``1/k`` are computed from them at import, in exact rational arithmetic.
"""

from __future__ import annotations

import math
import struct
from fractions import Fraction
from typing import Any, Final

import numpy as np
from numba import prange

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation._split_kernels import chunk_rows

# π to 60 decimal places (far beyond the 3 × 53 bits of the split).
_PI_DIGITS: Final = "3.141592653589793238462643383279502884197169399375105820974944"

FAST_LIMIT_RAD: Final = 1.0e6
"""Arguments of this magnitude or more (n ≥ 2²⁰ · … would lose the split's exactness)
take libm's sin and cos."""


def _top_bits(value: Fraction, bits: int) -> float:
    """``value`` rounded to a double, then cut to its first ``bits`` significant bits."""
    (raw,) = struct.unpack("<Q", struct.pack("<d", float(value)))
    (cut,) = struct.unpack("<d", struct.pack("<Q", raw & ~((1 << (52 - bits + 1)) - 1)))
    return float(cut)


def _split_half_pi() -> tuple[float, float, float]:
    """π/2 as ``P1 + P2 + P3``: P1 and P2 of 33 significant bits, P3 the rest, rounded."""
    half_pi = Fraction(_PI_DIGITS) / 2
    first = _top_bits(half_pi, 33)
    rest = half_pi - Fraction(first)
    second = _top_bits(rest, 33)
    third = float(rest - Fraction(second))
    return first, second, third


_P1, _P2, _P3 = _split_half_pi()
_TWO_OVER_PI: Final = float(2 / Fraction(_PI_DIGITS))


def _coefficient(k: int) -> float:
    """``(−1)^⌊k/2⌋ / k!``, the Taylor coefficient of ``r^k`` in sin (k odd) or cos (even)."""
    return float(Fraction((-1) ** (k // 2), math.factorial(k)))


_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = (_coefficient(k) for k in range(3, 18, 2))
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = (_coefficient(k) for k in range(2, 17, 2))


def _split_pi_multiple(multiple: Fraction) -> tuple[float, float]:
    """``multiple · π`` as ``high + low``: the double nearest it, and the rest rounded."""
    value = multiple * Fraction(_PI_DIGITS)
    high = float(value)
    return high, float(value - Fraction(high))


def _sqrt3() -> float:
    """√3 rounded to a double: Newton's iteration in exact arithmetic, then rounded."""
    root = Fraction(7, 4)
    for _ in range(8):  # quadratic convergence: far beyond 53 bits
        root = (root + 3 / root) / 2
    return float(root)


_PI_HI, _PI_LO = _split_pi_multiple(Fraction(1))
_HALF_PI_HI, _HALF_PI_LO = _split_pi_multiple(Fraction(1, 2))
_SIXTH_PI_HI, _SIXTH_PI_LO = _split_pi_multiple(Fraction(1, 6))
_SQRT3: Final = _sqrt3()
# tan(π/12) = 2 − √3: below it atan is its series, above it π/6 + the series of the rest.
_TAN_TWELFTH_PI: Final = float(2 - Fraction(_SQRT3))
# (−1)^k / (2k + 1): the Taylor coefficient of u^(2k+1) in atan u, for k = 1 … 14.
(
    _A3,
    _A5,
    _A7,
    _A9,
    _A11,
    _A13,
    _A15,
    _A17,
    _A19,
    _A21,
    _A23,
    _A25,
    _A27,
    _A29,
) = (float(Fraction((-1) ** k, 2 * k + 1)) for k in range(1, 15))


@compiled(inline=True)
def _reduced_sin_cos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` for ``|x| < FAST_LIMIT_RAD``: no branch, so a loop of it is SIMD."""
    n = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - n * _P1) - n * _P2) - n * _P3
    r2 = r * r
    sine = r + r * r2 * (
        _S3
        + r2 * (_S5 + r2 * (_S7 + r2 * (_S9 + r2 * (_S11 + r2 * (_S13 + r2 * (_S15 + r2 * _S17))))))
    )
    cosine = 1.0 + r2 * (
        _C2
        + r2 * (_C4 + r2 * (_C6 + r2 * (_C8 + r2 * (_C10 + r2 * (_C12 + r2 * (_C14 + r2 * _C16))))))
    )
    # The quadrant picks and signs them, with selects.
    quadrant = np.int64(n)
    odd = (quadrant & 1) != 0
    first = cosine if odd else sine
    second = sine if odd else cosine
    sine_sign = -1.0 if (quadrant & 2) != 0 else 1.0
    cosine_sign = -1.0 if ((quadrant + 1) & 2) != 0 else 1.0
    return sine_sign * first, cosine_sign * second


@compiled
def sin_cos_rows(lo: int, hi: int, x: FloatArray, out_sin: FloatArray, out_cos: FloatArray) -> None:
    """:func:`sin_cos_into` of rows ``[lo, hi)`` (the same operations, so the same bits)."""
    for i in range(lo, hi):
        # Out-of-range lanes (and NaN) compute the sine and cosine of 0, replaced below:
        # the quadrant's integer conversion is only defined for finite, moderate values.
        angle = x[i]
        out_sin[i], out_cos[i] = _reduced_sin_cos(angle if abs(angle) < FAST_LIMIT_RAD else 0.0)
    for i in range(lo, hi):
        if not abs(x[i]) < FAST_LIMIT_RAD:
            out_sin[i] = math.sin(x[i])
            out_cos[i] = math.cos(x[i])


@compiled
def sin_cos_into(x: FloatArray, out_sin: FloatArray, out_cos: FloatArray) -> None:
    """``out_sin, out_cos = sin x, cos x`` elementwise, within two ulps of libm's.

    Two passes: the polynomial over every element (a loop without branches, which the
    compiler makes SIMD, a fraction of the cost of libm's pair), then
    libm's sin and cos where ``|x| ≥ FAST_LIMIT_RAD`` or ``x`` is not finite (NaN out for
    inf and NaN).

    Args:
        x: (N,) angles, in rad.
        out_sin: (N,) receives their sines.
        out_cos: (N,) receives their cosines.
    """
    sin_cos_rows(0, x.shape[0], x, out_sin, out_cos)


@compiled(parallel=True)
def sin_cos_rows_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`sin_cos_rows` over rows ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        sin_cos_rows(lo, hi, *args)


@compiled(inline=True)
def _octant_atan2(y: float, x: float) -> float:
    """``atan2(y, x)`` for finite ``x, y`` not both zero: no branch, so a loop of it is SIMD.

    Other inputs give garbage (the caller replaces it with libm's).
    """
    ax = abs(x)
    ay = abs(y)
    steep = ay > ax
    t = (ax if steep else ay) / (ay if steep else ax)  # in [0, 1]
    far = t > _TAN_TWELFTH_PI
    u = (_SQRT3 * t - 1.0) / (t + _SQRT3) if far else t
    z = u * u
    # Horner, innermost first.
    q = _A29
    q = _A27 + z * q
    q = _A25 + z * q
    q = _A23 + z * q
    q = _A21 + z * q
    q = _A19 + z * q
    q = _A17 + z * q
    q = _A15 + z * q
    q = _A13 + z * q
    q = _A11 + z * q
    q = _A9 + z * q
    q = _A7 + z * q
    q = _A5 + z * q
    q = _A3 + z * q
    series = u + u * z * q
    angle = (_SIXTH_PI_HI + (series + _SIXTH_PI_LO)) if far else series
    angle = ((_HALF_PI_HI - angle) + _HALF_PI_LO) if steep else angle
    angle = ((_PI_HI - angle) + _PI_LO) if x < 0.0 else angle
    return math.copysign(angle, y)


@compiled
def atan2_rows(lo: int, hi: int, y: FloatArray, x: FloatArray, out: FloatArray) -> None:
    """:func:`atan2_into` of rows ``[lo, hi)``."""
    special = False
    for i in range(lo, hi):
        out[i] = _octant_atan2(y[i], x[i])
        special |= ~(np.isfinite(x[i]) & np.isfinite(y[i]) & ((x[i] != 0.0) | (y[i] != 0.0)))
    if not special:
        # Only when needed: LLVM vectorises the loop below by calling libm for every lane.
        return
    for i in range(lo, hi):
        # Zeros of both (the signed-zero cases), infinities and NaN: libm.
        if not (math.isfinite(x[i]) and math.isfinite(y[i]) and (x[i] != 0.0 or y[i] != 0.0)):
            out[i] = math.atan2(y[i], x[i])


@compiled
def atan2_into(y: FloatArray, x: FloatArray, out: FloatArray) -> None:
    """``out = atan2(y, x)`` elementwise, in (−π, π], within two ulps of libm's.

    Two passes: the series over every element (a loop without branches, which the compiler
    makes SIMD), then libm's ``atan2`` where ``x`` and ``y`` are both zero or either is not
    finite.

    Args:
        y: (N,) ordinates.
        x: (N,) abscissae.
        out: (N,) receives the angles, in rad.
    """
    atan2_rows(0, y.shape[0], y, x, out)
