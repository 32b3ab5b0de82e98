"""The SIMD sine and cosine against libm's, over the angles navigation meets and beyond."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation import _trig


def _ulps(got: FloatArray, want: FloatArray) -> FloatArray:
    spacing = np.spacing(np.maximum(np.abs(want), np.finfo(np.float64).tiny))
    return np.asarray(np.abs(got - want) / spacing)


@pytest.mark.parametrize("half_range", [1e-8, math.pi, 50.0, 1e5, 0.999e6])
def test_sines_and_cosines_are_within_two_ulps_of_libm(half_range: float) -> None:
    x = np.random.default_rng(1).uniform(-half_range, half_range, 200_000)
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _trig.sin_cos_into(x, sine, cosine)
    assert _ulps(sine, np.array([math.sin(v) for v in x])).max() <= 2.0
    assert _ulps(cosine, np.array([math.cos(v) for v in x])).max() <= 2.0


def test_quadrant_edges_and_exact_values() -> None:
    edges = np.array([k * math.pi / 4 for k in range(-16, 17)])
    x = np.concatenate([edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf), [0.0]])
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _trig.sin_cos_into(x, sine, cosine)
    assert _ulps(sine, np.array([math.sin(v) for v in x])).max() <= 2.0
    assert _ulps(cosine, np.array([math.cos(v) for v in x])).max() <= 2.0
    assert sine[-1] == 0.0
    assert cosine[-1] == 1.0


def test_huge_and_non_finite_angles_take_libm() -> None:
    x = np.array([_trig.FAST_LIMIT_RAD, -3.5e7, 1e300, math.inf, -math.inf, math.nan])
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _trig.sin_cos_into(x, sine, cosine)
    np.testing.assert_array_equal(sine[:3], [math.sin(v) for v in x[:3]])
    np.testing.assert_array_equal(cosine[:3], [math.cos(v) for v in x[:3]])
    assert np.isnan(sine[3:]).all()
    assert np.isnan(cosine[3:]).all()


def test_the_split_of_half_pi_adds_up_and_its_first_parts_are_short() -> None:
    assert math.pi / 2 == _trig._P1 + _trig._P2 + _trig._P3
    for part in (_trig._P1, _trig._P2):
        mantissa, _ = math.frexp(part)
        assert (mantissa * 2**33).is_integer()  # 33 significant bits: n·P exact, |n| < 2²⁰


def _libm_atan2(y: FloatArray, x: FloatArray) -> FloatArray:
    return np.array([math.atan2(a, b) for a, b in zip(y, x, strict=True)])


@pytest.mark.parametrize("scale", [1.0, 1e-7, 1e7, 1e-300, 1e300])
def test_arctangents_are_within_three_ulps_of_libm(scale: float) -> None:
    rng = np.random.default_rng(2)
    y, x = rng.normal(0.0, scale, 200_000), rng.normal(0.0, scale, 200_000)
    got = np.empty_like(x)
    _trig.atan2_into(y, x, got)
    assert _ulps(got, _libm_atan2(y, x)).max() <= 3.0


def test_arctangents_along_the_octant_edges_and_axes() -> None:
    # Directions around every multiple of π/12 (where the reduction switches), the
    # diagonals and the axes, one side of them and the other.
    angle = np.concatenate(
        [np.arange(-12, 13) * math.pi / 12, np.linspace(-math.pi, math.pi, 20_001)]
    )
    angle = np.concatenate([angle, np.nextafter(angle, np.inf), np.nextafter(angle, -np.inf)])
    y, x = np.sin(angle), np.cos(angle)
    y = np.concatenate([y, [1.0, -1.0, 0.0, 0.0, 1e-310, 1.0, 3.0]])
    x = np.concatenate([x, [0.0, 0.0, 1.0, -1.0, 1.0, 1e-310, 3.0]])
    got = np.empty_like(x)
    _trig.atan2_into(y, x, got)
    assert _ulps(got, _libm_atan2(y, x)).max() <= 3.0
    assert ((got >= -math.pi) & (got <= math.pi)).all()


def test_zeros_infinities_and_nan_take_libm_with_their_signs() -> None:
    y = np.array([0.0, -0.0, 0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan, 1.0, math.inf])
    x = np.array([0.0, 0.0, -0.0, -0.0, math.inf, -math.inf, math.inf, 1.0, 1.0, math.nan, -5.0])
    got = np.empty_like(x)
    _trig.atan2_into(y, x, got)
    want = _libm_atan2(y, x)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def test_rows_and_the_split_form_give_the_whole_pass_to_the_bit() -> None:
    rng = np.random.default_rng(4)
    y, x = rng.normal(size=5003), rng.normal(size=5003)
    whole = np.empty_like(x)
    _trig.atan2_into(y, x, whole)
    parts = np.full_like(x, np.nan)
    for lo, hi in ((0, 1000), (1000, 4321), (4321, 5003)):
        _trig.atan2_rows(lo, hi, y, x, parts)
    np.testing.assert_array_equal(parts, whole)
    sine, cosine = np.empty_like(x), np.empty_like(x)
    _trig.sin_cos_into(x, sine, cosine)
    split_sine, split_cosine = np.empty_like(x), np.empty_like(x)
    _trig.sin_cos_rows_split(3, x.size, x, split_sine, split_cosine)
    np.testing.assert_array_equal(split_sine, sine)
    np.testing.assert_array_equal(split_cosine, cosine)
