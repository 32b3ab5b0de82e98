from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathFollowing
from tests.navigation.courses import loop_points

NOMINAL_M_S = 1.5
LOOKAHEAD_S = 2.0
LOOKAHEAD_M = NOMINAL_M_S * LOOKAHEAD_S


def _straight(length_m: float = 100.0) -> CatmullRomPath:
    return CatmullRomPath([[0.0, 0.0], [length_m, 0.0]], closed=False, half_width_m=5.0)


def _following(path: CatmullRomPath, **overrides: float) -> PathFollowing:
    parameters = {
        "nominal_speed_m_s": NOMINAL_M_S,
        "lookahead_s": LOOKAHEAD_S,
        "edge_margin_m": 1.0,
    } | overrides
    return PathFollowing(path, **parameters)  # type: ignore[arg-type]


def test_target_is_the_lookahead_distance_ahead() -> None:
    path = _straight()
    following = _following(path)
    position = np.array([[10.0, 0.0], [20.0, 2.0], [30.0, -3.5], [55.5, 0.1]])
    target = following.compute(position, np.zeros((4, 2)))
    np.testing.assert_allclose(target.target_xy_m[:, 0], position[:, 0] + LOOKAHEAD_M)
    np.testing.assert_allclose(target.target_xy_m[:, 1], 0.0, atol=1e-12)
    expected = target.target_xy_m - position
    expected /= np.linalg.norm(expected, axis=1)[:, None]
    np.testing.assert_allclose(target.direction_xy, expected)
    assert not target.outside.any()
    np.testing.assert_array_equal(target.edge_urgency, 0.0)
    np.testing.assert_allclose(target.speed_m_s, NOMINAL_M_S)


def test_target_follows_the_curve_and_wraps_on_a_closed_path() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    following = _following(path)
    s = np.array([0.0, 50.0, path.length_m - 1.0])
    target = following.compute(path.point_at(s)[:, :2], np.zeros((3, 2)))
    np.testing.assert_allclose(target.target_xy_m, path.point_at(s + LOOKAHEAD_M)[:, :2], atol=1e-6)
    assert target.target_xy_m[2] == pytest.approx(path.point_at(LOOKAHEAD_M - 1.0)[:2], abs=1e-6)
    np.testing.assert_array_equal(target.remaining_m, np.inf)


@pytest.mark.parametrize("lateral_m", [-9.0, -6.0, -5.01, 5.01, 6.0, 20.0])
def test_robots_outside_the_edges_steer_back_toward_the_centre(lateral_m: float) -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    following = _following(path)
    s = np.array([10.0, 120.0, 250.0])
    tangent = path.tangent_at(s)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    position = path.point_at(s)[:, :2] + lateral_m * left
    target = following.compute(position, np.zeros((3, 2)))
    assert target.outside.all()
    np.testing.assert_array_equal(target.edge_urgency, 1.0)
    # The target is the closest centre point pulled forward by min(look-ahead, half width / 2).
    lead_m = min(LOOKAHEAD_M, path.half_width_m / 2.0)
    assert following.return_lead_m == lead_m
    np.testing.assert_allclose(
        target.target_xy_m, path.point_at(target.projection.s_m + lead_m)[:, :2], atol=1e-9
    )
    inward = -math.copysign(1.0, lateral_m) * left
    along = np.einsum("ij,ij->i", target.direction_xy, tangent)
    across = np.einsum("ij,ij->i", target.direction_xy, inward)
    assert (across > math.cos(math.atan(2.0)) - 1e-3).all()  # at least 63° toward the centre
    assert (along > 0.0).all()  # and still forward along the course


def test_edge_urgency_ramps_across_the_margin() -> None:
    following = _following(_straight(), edge_margin_m=1.0)
    lateral = np.array([0.0, 3.9, -4.0, 4.25, -4.5, 5.0, 7.0, -100.0])
    np.testing.assert_allclose(
        following.edge_urgency(lateral), [0.0, 0.0, 0.0, 0.25, 0.5, 1.0, 1.0, 1.0]
    )
    step = _following(_straight(), edge_margin_m=0.0)
    np.testing.assert_array_equal(step.edge_urgency(np.array([4.99, 5.0, 6.0])), [0.0, 1.0, 1.0])


def test_target_slides_continuously_toward_the_return_point() -> None:
    path = _straight()
    following = _following(path, edge_margin_m=2.0)
    lateral = np.linspace(2.5, 6.0, 200)
    position = np.column_stack([np.full(200, 40.0), lateral])
    target = following.compute(position, np.zeros((200, 2)))
    # Ahead by the look-ahead inside, by the return lead outside, linear in between.
    expected_x = 40.0 + np.interp(lateral, [3.0, 5.0], [LOOKAHEAD_M, following.return_lead_m])
    np.testing.assert_allclose(target.target_xy_m[:, 0], expected_x, atol=1e-9)
    assert np.abs(np.diff(target.target_xy_m[:, 0])).max() < 0.05


def test_speed_brakes_to_zero_at_the_end_of_an_open_path() -> None:
    path = _straight(100.0)
    following = _following(path, braking_decel_m_s2=1.0)
    braking_m = NOMINAL_M_S**2 / 2.0
    assert float(following.braking_distance_m()) == pytest.approx(braking_m)
    x = np.array([10.0, 100.0 - braking_m - 0.01, 99.5, 99.9, 100.0, 103.0])
    target = following.compute(np.column_stack([x, np.zeros(6)]), np.zeros((6, 2)))
    np.testing.assert_allclose(target.remaining_m, [90.0, braking_m + 0.01, 0.5, 0.1, 0.0, 0.0])
    np.testing.assert_allclose(
        target.speed_m_s, [NOMINAL_M_S, NOMINAL_M_S, 1.0, math.sqrt(0.2), 0.0, 0.0]
    )
    # The target stops at the end; at the end the direction is the path's.
    np.testing.assert_allclose(target.target_xy_m[2:, 0], 100.0)
    np.testing.assert_allclose(target.direction_xy[4], [1.0, 0.0])
    assert np.isfinite(target.direction_xy).all()


def test_braking_deceleration_may_differ_per_robot() -> None:
    following = _following(_straight(100.0), braking_decel_m_s2=np.array([0.5, 2.0]))
    target = following.compute(np.array([[99.0, 0.0], [99.0, 0.0]]), np.zeros((2, 2)))
    np.testing.assert_allclose(target.speed_m_s, [1.0, NOMINAL_M_S])
    with pytest.raises(ValueError, match="braking_decel_m_s2"):
        following.compute(np.zeros((3, 2)), np.zeros((3, 2)))


def test_velocity_is_split_along_and_across_the_path() -> None:
    following = _following(_straight())
    target = following.compute(np.array([[5.0, 1.0]]), np.array([[1.2, -0.4]]))
    assert target.along_track_speed_m_s[0] == pytest.approx(1.2)
    assert target.lateral_speed_m_s[0] == pytest.approx(-0.4)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"nominal_speed_m_s": -1.0}, "nominal_speed_m_s"),
        ({"lookahead_s": math.nan}, "lookahead_s"),
        ({"edge_margin_m": -0.5}, "edge_margin_m"),
        ({"edge_margin_m": 6.0}, "half width"),
        ({"braking_decel_m_s2": 0.0}, "braking_decel_m_s2"),
    ],
)
def test_bad_parameters_are_refused(overrides: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _following(_straight(), **overrides)


def test_shapes_are_checked() -> None:
    following = _following(_straight())
    with pytest.raises(ValueError, match="velocity_xy_m_s"):
        following.compute(np.zeros((2, 2)), np.zeros((3, 2)))


def test_each_update_returns_arrays_of_its_own() -> None:
    # A navigation controller keeps the last result, and users may hold any: a later
    # update must not write into them.
    path = CatmullRomPath(loop_points(), closed=True)
    following = _following(path)
    rng = np.random.default_rng(3)
    position = path.point_at(rng.uniform(0.0, path.length_m, 50))[:, :2]
    velocity = rng.normal(0.0, 1.0, (50, 2))
    first = following.compute(position, velocity)
    names = [name for name in vars(first) if name != "projection"]
    kept = {name: getattr(first, name).copy() for name in names}
    second = following.compute(position + 2.0, -velocity, first.projection.s_m)
    for name in names:
        np.testing.assert_array_equal(getattr(first, name), kept[name])
        for other in names:
            assert not np.shares_memory(getattr(first, name), getattr(second, other))


def test_braking_decelerations_fit_every_group_size() -> None:
    scalar = _following(_straight(), braking_decel_m_s2=2.0)
    per_robot = PathFollowing(
        _straight(),
        nominal_speed_m_s=NOMINAL_M_S,
        lookahead_s=LOOKAHEAD_S,
        edge_margin_m=1.0,
        braking_decel_m_s2=np.array([0.5, 2.0, 8.0]),
    )
    near_end = np.array([[99.0, 0.0], [99.0, 0.0], [99.0, 0.0], [99.0, 0.0]])
    for n in (3, 4, 3):  # the scalar one broadcast to each size in turn
        limit = scalar.compute(near_end[:n], np.zeros((n, 2))).speed_limit_m_s
        np.testing.assert_allclose(limit, math.sqrt(2.0 * 2.0 * 1.0))
    for _ in range(2):  # checked on every call, not only the first
        limit = per_robot.compute(near_end[:3], np.zeros((3, 2))).speed_limit_m_s
        np.testing.assert_allclose(limit, np.sqrt(2.0 * np.array([0.5, 2.0, 8.0])))
        with pytest.raises(ValueError, match=r"braking_decel_m_s2 has shape \(3,\), expected"):
            per_robot.compute(near_end, np.zeros((4, 2)))
