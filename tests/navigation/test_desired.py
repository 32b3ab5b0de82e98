from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.compiled import wrap_angle, wrap_angles
from herdsman.controller.navigation.desired import DesiredVelocity


def test_vector_round_trip() -> None:
    desired = DesiredVelocity(np.array([0.0, math.pi / 2, -3.0]), np.array([1.0, 2.0, 0.5]))
    vector = desired.as_vector_xy()
    np.testing.assert_allclose(vector[0], [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(vector[1], [0.0, 2.0], atol=1e-15)
    back = DesiredVelocity.from_vector_xy(vector, fallback_heading_rad=0.0)
    np.testing.assert_allclose(back.heading_rad, desired.heading_rad, atol=1e-15)
    np.testing.assert_allclose(back.speed_m_s, desired.speed_m_s, atol=1e-15)


def test_vectors_without_direction_keep_the_fallback_heading() -> None:
    # The last one's length overflows.
    vectors = np.array([[0.0, 0.0], [1e-12, 0.0], [np.nan, 1.0], [np.inf, 0.0], [1.5e308, 1.5e308]])
    desired = DesiredVelocity.from_vector_xy(
        vectors, fallback_heading_rad=np.array([0.5, 1.0, 1.5, np.nan, 2.0])
    )
    np.testing.assert_array_equal(desired.heading_rad, [0.5, 1.0, 1.5, 0.0, 2.0])
    np.testing.assert_array_equal(desired.speed_m_s, np.zeros(5))
    huge = DesiredVelocity.from_vector_xy(np.array([[1e308, 1e308]]), fallback_heading_rad=0.0)
    assert huge.heading_rad[0] == pytest.approx(math.pi / 4)
    assert np.isfinite(huge.speed_m_s).all()


def test_stopped_keeps_headings() -> None:
    desired = DesiredVelocity.stopped([0.1, -0.2])
    np.testing.assert_array_equal(desired.heading_rad, [0.1, -0.2])
    np.testing.assert_array_equal(desired.speed_m_s, [0.0, 0.0])
    assert desired.n_robots == 2


def test_shapes_must_match() -> None:
    with pytest.raises(ValueError, match=r"shape \(N,\)"):
        DesiredVelocity(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match=r"shape \(N,\)"):
        DesiredVelocity(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        DesiredVelocity.from_vector_xy(np.zeros(4), fallback_heading_rad=0.0)


def test_wrap_angle_examples() -> None:
    np.testing.assert_allclose(
        wrap_angles([0.0, math.pi, -math.pi, 3 * math.pi / 2, 7.0, -7.0]),
        [0.0, -math.pi, -math.pi, -math.pi / 2, 7.0 - 2 * math.pi, -7.0 + 2 * math.pi],
        atol=1e-12,
    )
    assert np.isnan(wrap_angles([np.nan, np.inf])).all()


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20))
def test_wrap_angle_lands_in_range_and_keeps_the_direction(angles: list[float]) -> None:
    angle = np.array(angles)
    wrapped = wrap_angles(angle)
    assert ((wrapped >= -math.pi) & (wrapped < math.pi)).all()
    moderate = np.abs(angle) < 1e6
    np.testing.assert_allclose(np.cos(wrapped[moderate]), np.cos(angle[moderate]), atol=1e-9)
    np.testing.assert_allclose(np.sin(wrapped[moderate]), np.sin(angle[moderate]), atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(width=64), min_size=1, max_size=20))
def test_the_scalar_wrap_is_the_array_wrap_of_each_angle_alone(angles: list[float]) -> None:
    # The compiled scalar wrap picks its formula by the angle's own magnitude; the array
    # wrap picks it for the whole array, so an array of one angle must give the same bits.
    for angle in angles:
        alone = wrap_angles(np.array([angle]))[0]
        got = wrap_angle(angle)
        assert (math.isnan(got) and math.isnan(alone)) or got == alone
        assert math.copysign(1.0, got) == math.copysign(1.0, alone) or math.isnan(got)


def test_the_exact_array_wrap_wraps_small_angles_too() -> None:
    angle = np.array([0.1, -0.1, 3.0])
    np.testing.assert_array_equal(
        wrap_angles(angle, exact=True), np.mod(angle + math.pi, 2 * math.pi) - math.pi
    )
