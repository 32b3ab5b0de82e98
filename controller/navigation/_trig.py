"""Sine and cosine for compiled loops: polynomials the compiler can inline and overlap.

libm's ``sin`` and ``cos`` are correctly rounded calls, one call per robot per pass that
cannot be overlapped with the loop around it: the sine and cosine of the headings would be
most of the herding vote pass.
:func:`sin_cos_into` is a handful of multiply-adds per angle instead, in a loop without
branches that the compiler turns into SIMD code, within two ulps of libm (the tests
measure it against ``math.sin`` and ``math.cos``). A kernel that needs the sines and
cosines of the headings takes them as arrays from it.

Method: Cody–Waite reduction, ``x = n·π/2 + r`` with ``n`` the nearest integer to
``x·2/π`` and ``|r| ≤ π/4`` (plus rounding), subtracting ``n`` times π/2 split into three
doubles whose first two carry 33 significant bits, so that ``n·P1`` and ``n·P2`` are exact
for ``|n| < 2²⁰``; then the Taylor series of sin and cos at ``r``, to the terms in
``r¹⁷`` and ``r¹⁶`` (the next terms are below 1e-19 for ``|r| ≤ π/4``), in Horner form;
then the quadrant ``n mod 4`` picks and signs them. Arguments of magnitude
:data:`FAST_LIMIT_RAD` or more, and non-finite ones, go to libm.

π comes from its decimal digits (:data:`_PI_DIGITS`); the split and the coefficients
``1/k!`` are computed from them at import, in exact rational arithmetic.
"""

from __future__ import annotations

import math
import struct
from fractions import Fraction
from typing import Final

import numpy as np

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import FloatArray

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
    n = x.shape[0]
    for i in range(n):
        # Out-of-range lanes (and NaN) compute the sine and cosine of 0, replaced below:
        # the quadrant's integer conversion is only defined for finite, moderate values.
        angle = x[i]
        out_sin[i], out_cos[i] = _reduced_sin_cos(angle if abs(angle) < FAST_LIMIT_RAD else 0.0)
    for i in range(n):
        if not abs(x[i]) < FAST_LIMIT_RAD:
            out_sin[i] = math.sin(x[i])
            out_cos[i] = math.cos(x[i])
