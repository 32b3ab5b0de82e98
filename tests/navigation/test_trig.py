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
