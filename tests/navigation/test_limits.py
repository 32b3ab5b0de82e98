from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.limits import clamp_to_mobility

PERIOD_S = 0.1


def _clamp(
    heading_rad: float,
    speed_m_s: float,
    *,
    current_heading_rad: float = 0.0,
    current_speed_m_s: float = 0.0,
    max_speed_m_s: float = 2.0,
    max_accel_m_s2: float = 5.0,
    max_turn_rate_rad_s: float = 1.0,
) -> tuple[float, float]:
    out = clamp_to_mobility(
        DesiredVelocity(np.array([heading_rad]), np.array([speed_m_s])),
        current_heading_rad=np.array([current_heading_rad]),
        current_speed_m_s=np.array([current_speed_m_s]),
        max_speed_m_s=np.array([max_speed_m_s]),
        max_accel_m_s2=np.array([max_accel_m_s2]),
        max_turn_rate_rad_s=np.array([max_turn_rate_rad_s]),
        period_s=PERIOD_S,
    )
    return float(out.heading_rad[0]), float(out.speed_m_s[0])


@pytest.mark.parametrize(
    ("desired_m_s", "current_m_s", "expected_m_s"),
    [
        (1.2, 1.0, 1.2),  # reachable: unchanged
        (3.0, 1.0, 1.5),  # accelerate by at most 5 m/s² × 0.1 s
        (0.0, 1.8, 1.3),  # brake by at most the same
        (10.0, 1.9, 2.0),  # speed limit
        (1.0, 3.0, 2.0),  # already too fast: the speed limit wins over the acceleration limit
        (-1.0, 0.2, 0.0),  # never negative
        (0.4, -2.0, 0.0),  # a (signed) reverse speed still gives a non-negative request
    ],
)
def test_speed_is_clamped(desired_m_s: float, current_m_s: float, expected_m_s: float) -> None:
    _, speed = _clamp(0.0, desired_m_s, current_speed_m_s=current_m_s)
    assert speed == pytest.approx(expected_m_s, abs=1e-12)


@pytest.mark.parametrize(
    ("desired_rad", "current_rad", "expected_rad"),
    [
        (0.05, 0.0, 0.05),  # within one period's turn
        (math.pi / 2, 0.0, 0.1),  # at most 1 rad/s × 0.1 s
        (-math.pi / 2, 0.0, -0.1),
        (-3.1, 3.1, -3.1),  # 0.083 rad across ±π: reachable, the short way
        (-3.0, 3.0, 3.1),  # 0.28 rad the short way, left across π: limited to 0.1
        (3.0, -3.0, -3.1),  # and to the right
        (0.2 + 4 * math.pi, 0.0, 0.1),  # desired headings are wrapped first
        (0.0, 2 * math.pi + 0.05, 0.0),  # and current ones
    ],
)
def test_heading_change_is_limited_the_short_way(
    desired_rad: float, current_rad: float, expected_rad: float
) -> None:
    heading, _ = _clamp(desired_rad, 1.0, current_heading_rad=current_rad)
    assert wrap_angles(heading - expected_rad) == pytest.approx(0.0, abs=1e-12)
    assert -math.pi <= heading < math.pi


def test_scalars_broadcast_over_the_group() -> None:
    out = clamp_to_mobility(
        DesiredVelocity(np.array([1.0, -1.0, 0.0]), np.array([5.0, 0.1, 1.0])),
        current_heading_rad=0.0,
        current_speed_m_s=1.0,
        max_speed_m_s=2.0,
        max_accel_m_s2=np.array([1.0, 1.0, 100.0]),
        max_turn_rate_rad_s=2.0,
        period_s=0.5,
    )
    np.testing.assert_allclose(out.heading_rad, [1.0, -1.0, 0.0])
    np.testing.assert_allclose(out.speed_m_s, [1.5, 0.5, 1.0])


def test_non_finite_values_never_come_out() -> None:
    out = clamp_to_mobility(
        DesiredVelocity(
            np.array([np.nan, 0.5, np.inf, 0.3, 0.2]), np.array([1.0, np.nan, 1.0, np.inf, 1.0])
        ),
        current_heading_rad=np.array([0.2, 0.0, np.nan, 0.0, 0.0]),
        current_speed_m_s=np.array([0.5, 0.5, 0.5, np.nan, 0.5]),
        max_speed_m_s=np.array([2.0, 2.0, 2.0, 2.0, np.nan]),
        max_accel_m_s2=np.array([np.inf, np.inf, np.inf, np.inf, 1.0]),
        max_turn_rate_rad_s=np.array([1.0, 1.0, 1.0, 1.0, -1.0]),
        period_s=PERIOD_S,
    )
    assert np.isfinite(out.heading_rad).all()
    assert np.isfinite(out.speed_m_s).all()
    # NaN heading → current heading; NaN speed → 0; no current heading → no turn limit
    # (here the desired is not finite either: 0); infinite speed → 0; NaN/negative limits
    # allow nothing.
    np.testing.assert_allclose(out.heading_rad, [0.2, 0.1, 0.0, 0.1, 0.0])
    np.testing.assert_allclose(out.speed_m_s, [1.0, 0.0, 1.0, 0.0, 0.0])


def test_unlimited_limits() -> None:
    heading, speed = _clamp(
        3.0, 7.0, max_speed_m_s=math.inf, max_accel_m_s2=math.inf, max_turn_rate_rad_s=math.inf
    )
    assert (heading, speed) == (pytest.approx(3.0), pytest.approx(7.0))


@pytest.mark.parametrize("period_s", [0.0, -0.1, math.nan, math.inf])
def test_period_must_be_positive_and_finite(period_s: float) -> None:
    with pytest.raises(ValueError, match="period_s"):
        clamp_to_mobility(
            DesiredVelocity(np.zeros(1), np.zeros(1)),
            current_heading_rad=0.0,
            current_speed_m_s=0.0,
            max_speed_m_s=1.0,
            max_accel_m_s2=1.0,
            max_turn_rate_rad_s=1.0,
            period_s=period_s,
        )


def test_arrays_of_the_wrong_length_are_refused() -> None:
    with pytest.raises(ValueError, match="max_speed_m_s"):
        clamp_to_mobility(
            DesiredVelocity(np.zeros(3), np.zeros(3)),
            current_heading_rad=0.0,
            current_speed_m_s=0.0,
            max_speed_m_s=np.ones(2),
            max_accel_m_s2=1.0,
            max_turn_rate_rad_s=1.0,
            period_s=0.1,
        )


_ANY_FLOAT = st.floats(allow_nan=False, allow_infinity=False)
_LIMIT = st.floats(0.0, 1e6, allow_nan=False)


def _group(elements: st.SearchStrategy[float], n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, n, elements=elements)


@st.composite
def _scene(draw: st.DrawFn, elements: st.SearchStrategy[float]) -> dict[str, object]:
    n = draw(st.integers(1, 8))
    return {
        "desired": DesiredVelocity(draw(_group(elements, n)), draw(_group(elements, n))),
        "current_heading_rad": draw(_group(elements, n)),
        "current_speed_m_s": draw(_group(elements, n)),
        "max_speed_m_s": draw(_group(_LIMIT, n)),
        "max_accel_m_s2": draw(_group(_LIMIT, n)),
        "max_turn_rate_rad_s": draw(_group(_LIMIT, n)),
        "period_s": draw(st.floats(1e-4, 10.0)),
    }


@settings(max_examples=50, deadline=None)
@given(_scene(_ANY_FLOAT))
def test_outputs_are_finite_and_within_limits_for_any_finite_input(
    scene: dict[str, object],
) -> None:
    out = clamp_to_mobility(**scene)  # type: ignore[arg-type]
    assert np.isfinite(out.heading_rad).all()
    assert np.isfinite(out.speed_m_s).all()
    assert ((out.heading_rad >= -math.pi) & (out.heading_rad < math.pi)).all()
    assert (out.speed_m_s >= 0.0).all()
    assert (out.speed_m_s <= scene["max_speed_m_s"]).all()  # type: ignore[operator]


@settings(max_examples=50, deadline=None)
@given(_scene(st.floats(-100.0, 100.0)))
def test_changes_stay_within_one_period_of_the_limits(scene: dict[str, object]) -> None:
    out = clamp_to_mobility(**scene)  # type: ignore[arg-type]
    period_s = float(scene["period_s"])  # type: ignore[arg-type]
    current_heading = np.asarray(scene["current_heading_rad"])
    current_speed = np.asarray(scene["current_speed_m_s"])
    max_speed = np.asarray(scene["max_speed_m_s"])
    max_change = np.asarray(scene["max_accel_m_s2"]) * period_s
    turn = np.abs(wrap_angles(out.heading_rad - current_heading))
    max_turn = np.asarray(scene["max_turn_rate_rad_s"]) * period_s
    assert (turn <= max_turn + 1e-9).all()
    # Where the acceleration window and [0, max_speed] overlap, the speed is in both.
    low = np.maximum(current_speed - max_change, 0.0)
    high = np.minimum(current_speed + max_change, max_speed)
    feasible = low <= high
    assert (out.speed_m_s[feasible] >= low[feasible] - 1e-9).all()
    assert (out.speed_m_s[feasible] <= high[feasible] + 1e-9).all()
    # A reachable request is granted as it is.
    desired = scene["desired"]
    assert isinstance(desired, DesiredVelocity)
    reachable = (desired.speed_m_s >= low) & (desired.speed_m_s <= high)
    np.testing.assert_allclose(out.speed_m_s[reachable], desired.speed_m_s[reachable])
