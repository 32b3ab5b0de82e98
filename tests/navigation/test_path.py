from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.navigation.path import CatmullRomPath, PathProjection
from tests.navigation.courses import circle_points, hairpin_points, hill_points, loop_points


def _arc_difference(a: np.ndarray, b: np.ndarray, length_m: float) -> np.ndarray:
    """Shortest signed difference of arc lengths on a closed path."""
    return (a - b + length_m / 2.0) % length_m - length_m / 2.0


def _left_normal(tangent: np.ndarray) -> np.ndarray:
    return np.column_stack([-tangent[:, 1], tangent[:, 0]])


# --- construction --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("points", "closed"),
    [(hill_points(), False), (loop_points(), True), (hairpin_points(), False)],
)
def test_spline_passes_through_every_control_point(points: np.ndarray, closed: bool) -> None:
    path = CatmullRomPath(points, closed=closed)
    control = path.control_points_m
    projection = path.project(control[:, :2])
    np.testing.assert_allclose(projection.lateral_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(path.point_at(projection.s_m), control, atol=1e-9)
    # Control points are dense samples, stored exactly.
    gaps = np.linalg.norm(path.samples_xyz_m[None, :, :] - control[:, None, :], axis=2)
    assert gaps.min(axis=1).max() == 0.0


def test_straight_two_point_path_has_the_length_of_the_segment() -> None:
    path = CatmullRomPath([[1.0, 2.0], [4.0, 6.0]], closed=False)
    assert path.length_m == pytest.approx(5.0, rel=1e-12)
    s = np.linspace(0.0, 5.0, 11)
    expected = np.column_stack([1.0 + 0.6 * s, 2.0 + 0.8 * s, np.zeros_like(s)])
    np.testing.assert_allclose(path.point_at(s), expected, atol=1e-12)
    np.testing.assert_allclose(path.heading_at(s), math.atan2(4.0, 3.0), atol=1e-12)
    np.testing.assert_allclose(path.curvature_at(s), 0.0, atol=1e-12)


def test_arc_length_is_measured_in_the_ground_plane() -> None:
    flat = CatmullRomPath(hill_points()[:, :2], closed=False)
    hill = CatmullRomPath(hill_points(), closed=False)
    assert hill.length_m == pytest.approx(flat.length_m, rel=1e-12)
    np.testing.assert_allclose(hill.samples_xyz_m[:, :2], flat.samples_xyz_m[:, :2], atol=1e-12)


@pytest.mark.parametrize("radius_m", [5.0, 16.0, 200.0])
def test_sixteen_points_on_a_circle_make_a_circle(radius_m: float) -> None:
    path = CatmullRomPath(circle_points(radius_m), closed=True)
    assert path.length_m == pytest.approx(2.0 * math.pi * radius_m, rel=0.005)
    s = np.linspace(0.0, path.length_m, 2000, endpoint=False)
    curvature = path.curvature_at(s)
    assert curvature.mean() == pytest.approx(1.0 / radius_m, rel=0.01)
    np.testing.assert_allclose(curvature, 1.0 / radius_m, rtol=0.15)
    radius = np.linalg.norm(path.point_at(s)[:, :2], axis=1)
    np.testing.assert_allclose(radius, radius_m, rtol=0.002)


def test_curvature_is_negative_on_a_clockwise_circle() -> None:
    path = CatmullRomPath(circle_points(10.0, clockwise=True), closed=True)
    s = np.linspace(0.0, path.length_m, 500, endpoint=False)
    assert (path.curvature_at(s) < 0.0).all()
    assert path.curvature_at(s).mean() == pytest.approx(-0.1, rel=0.01)


@pytest.mark.parametrize(
    ("points", "closed"), [(hill_points(), False), (loop_points(), True), (hairpin_points(), False)]
)
def test_point_at_is_uniform_in_arc_length(points: np.ndarray, closed: bool) -> None:
    path = CatmullRomPath(points, closed=closed)
    step_m = 0.05
    s = np.linspace(0.0, path.length_m - step_m, 3000)
    a = path.point_at(s)[:, :2]
    b = path.point_at(s + step_m)[:, :2]
    np.testing.assert_allclose(np.linalg.norm(b - a, axis=1), step_m, rtol=1e-3)


def test_dense_samples_respect_the_spacing() -> None:
    path = CatmullRomPath(loop_points(), closed=True, sample_spacing_m=0.25)
    steps = np.diff(path.samples_s_m)
    assert steps.max() <= 0.25 + 1e-9
    assert steps.min() > 0.0


def test_tight_bends_get_denser_samples() -> None:
    path = CatmullRomPath(circle_points(0.5, 8), closed=True, sample_spacing_m=0.25)
    turn_per_sample = np.diff(path.samples_s_m) * 2.0  # curvature ≈ 1 / 0.5 m
    assert turn_per_sample.max() < 0.06


def test_closed_path_wraps_and_open_path_clamps() -> None:
    loop = CatmullRomPath(loop_points(), closed=True)
    s = np.array([0.0, 1.5, 100.0, loop.length_m - 0.1])
    np.testing.assert_allclose(loop.point_at(s + loop.length_m), loop.point_at(s), atol=1e-9)
    np.testing.assert_allclose(loop.point_at(s - 3 * loop.length_m), loop.point_at(s), atol=1e-9)
    np.testing.assert_allclose(loop.point_at(loop.length_m), loop.point_at(0.0), atol=1e-12)
    np.testing.assert_allclose(loop.wrap_s(-1.0), loop.length_m - 1.0)
    assert 0.0 <= float(loop.wrap_s(-1e-18)) < loop.length_m
    np.testing.assert_allclose(loop.tangent_at(loop.length_m), loop.tangent_at(0.0), atol=1e-12)

    road = CatmullRomPath(hill_points(), closed=False)
    np.testing.assert_allclose(road.point_at(-5.0), hill_points()[0], atol=1e-12)
    np.testing.assert_allclose(road.point_at(road.length_m + 5.0), hill_points()[-1], atol=1e-12)
    np.testing.assert_allclose(road.wrap_s([-1.0, 3.0, 1e9]), [0.0, 3.0, road.length_m])


def test_queries_keep_the_shape_of_their_arc_lengths() -> None:
    path = CatmullRomPath(hill_points(), closed=False)
    s = np.linspace(0.0, path.length_m, 12).reshape(3, 4)
    assert path.point_at(s).shape == (3, 4, 3)
    assert path.tangent_at(s).shape == (3, 4, 2)
    assert path.heading_at(s).shape == (3, 4)
    assert path.curvature_at(s).shape == (3, 4)
    assert path.elevation_at(s).shape == (3, 4)
    assert path.point_at(2.0).shape == (3,)
    np.testing.assert_allclose(np.linalg.norm(path.tangent_at(s), axis=-1), 1.0)


def test_tangent_is_the_direction_of_travel() -> None:
    path = CatmullRomPath(circle_points(10.0, 24), closed=True)
    s = np.linspace(0.0, path.length_m, 100, endpoint=False)
    position = path.point_at(s)[:, :2]
    tangent = path.tangent_at(s)
    # Counter-clockwise circle: the tangent is the radius turned left by 90°.
    expected = _left_normal(position / np.linalg.norm(position, axis=1)[:, None])
    np.testing.assert_allclose(tangent, expected, atol=2e-3)
    forward = path.point_at(s + 0.01)[:, :2] - position
    assert (np.einsum("ij,ij->i", forward, tangent) > 0.0).all()


def test_elevation_interpolates_between_control_points() -> None:
    ramp = CatmullRomPath([[0.0, 0.0, 0.0], [10.0, 0.0, 1.0], [20.0, 0.0, 2.0]], closed=False)
    s = np.linspace(0.0, 20.0, 41)
    np.testing.assert_allclose(ramp.elevation_at(s), s / 10.0, atol=1e-9)

    hill = CatmullRomPath(hill_points(), closed=False)
    at_controls = hill.project(hill_points()[:, :2]).s_m
    np.testing.assert_allclose(hill.elevation_at(at_controls), hill_points()[:, 2], atol=1e-12)
    z = hill.elevation_at(np.linspace(0.0, hill.length_m, 500))
    assert np.all(np.abs(np.diff(z)) < 0.2)  # continuous at 0.16 m steps
    assert z.max() <= 7.0
    assert z.min() >= -1.0


def test_edges_lie_half_a_width_either_side() -> None:
    path = CatmullRomPath(loop_points(), closed=True, half_width_m=4.0)
    left, right = path.edges_xy(400)
    assert left.shape == right.shape == (400, 2)
    np.testing.assert_allclose(left[0], left[-1], atol=1e-9)
    assert path.project(left).lateral_m == pytest.approx(np.full(400, 4.0), abs=1e-2)
    assert path.project(right).lateral_m == pytest.approx(np.full(400, -4.0), abs=1e-2)
    with pytest.raises(ValueError, match="n_samples"):
        path.edges_xy(1)


# --- validation ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("points", "closed", "message"),
    [
        ([[0.0, 0.0]], False, "at least 2 points"),
        ([[0.0, 0.0], [1.0, 0.0]], True, "at least 3 points"),
        ([[0.0, 0.0], [np.nan, 1.0], [2.0, 0.0]], False, "point 1 is not finite"),
        ([[0.0, 0.0], [1.0, np.inf]], False, "point 1 is not finite"),
        ([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [2.0, 0.0]], False, "points 1 and 2"),
        ([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0]], False, "points 0 and 1"),
        ([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 0.0]], True, "repeats its first"),
        ([0.0, 1.0, 2.0], False, r"shape \(M, 2\) or \(M, 3\)"),
        ([[0.0, 1.0, 2.0, 3.0], [1.0, 1.0, 1.0, 1.0]], False, r"shape \(M, 2\) or \(M, 3\)"),
        ([["a", "b"], ["c", "d"]], False, "array of numbers"),
    ],
)
def test_bad_control_points_are_refused_with_a_clear_message(
    points: object, closed: bool, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        CatmullRomPath(points, closed=closed)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"half_width_m": 0.0},
        {"half_width_m": -1.0},
        {"half_width_m": math.inf},
        {"sample_spacing_m": 0.0},
        {"sample_spacing_m": math.nan},
    ],
)
def test_bad_width_or_spacing_is_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        CatmullRomPath(hill_points(), closed=False, **kwargs)


def test_queries_refuse_non_finite_input() -> None:
    path = CatmullRomPath(hill_points(), closed=False)
    with pytest.raises(ValueError, match="finite"):
        path.point_at(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="finite"):
        path.project(np.array([[0.0, np.inf]]))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        path.project(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="hint_s_m"):
        path.project(np.zeros((3, 2)), hint_s_m=np.zeros(2))


# --- projection ----------------------------------------------------------------------


def test_projection_recovers_known_lateral_offsets() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    rng = np.random.default_rng(7)
    s = rng.uniform(0.0, path.length_m, 2000)
    lateral = rng.uniform(-3.0, 3.0, 2000)
    points = path.point_at(s)[:, :2] + lateral[:, None] * _left_normal(path.tangent_at(s))
    for hint in (None, s):
        projection = path.project(points, hint_s_m=hint)
        np.testing.assert_allclose(projection.lateral_m, lateral, atol=2e-3)
        np.testing.assert_allclose(
            _arc_difference(projection.s_m, s, path.length_m), 0.0, atol=0.05
        )
        np.testing.assert_allclose(
            np.linalg.norm(projection.closest_xy_m - points, axis=1), np.abs(lateral), atol=2e-3
        )
        np.testing.assert_allclose(np.linalg.norm(projection.tangent_xy, axis=1), 1.0)
        assert ((projection.s_m >= 0.0) & (projection.s_m < path.length_m)).all()


def test_left_of_the_direction_of_travel_is_positive() -> None:
    # Counter-clockwise circle: the centre is on the left.
    path = CatmullRomPath(circle_points(10.0), closed=True)
    projection = path.project(np.array([[8.0, 0.0], [12.0, 0.0], [0.0, -7.0]]))
    np.testing.assert_allclose(projection.lateral_m, [2.0, -2.0, 3.0], atol=1e-2)
    straight = CatmullRomPath([[0.0, 0.0], [10.0, 0.0]], closed=False)
    projection = straight.project(np.array([[3.0, 1.5], [4.0, -2.5]]))
    np.testing.assert_allclose(projection.lateral_m, [1.5, -2.5], atol=1e-12)
    np.testing.assert_allclose(projection.s_m, [3.0, 4.0], atol=1e-12)


def test_points_beyond_the_ends_of_an_open_path_project_onto_the_ends() -> None:
    path = CatmullRomPath([[0.0, 0.0], [10.0, 0.0]], closed=False)
    projection = path.project(np.array([[-3.0, 1.0], [14.0, -2.0]]))
    np.testing.assert_allclose(projection.s_m, [0.0, 10.0])
    np.testing.assert_allclose(projection.closest_xy_m, [[0.0, 0.0], [10.0, 0.0]], atol=1e-12)
    # Only the offset across the path counts as lateral.
    np.testing.assert_allclose(projection.lateral_m, [1.0, -2.0], atol=1e-12)


def _brute_force_distance(path: CatmullRomPath, points: np.ndarray) -> np.ndarray:
    vertices = path.samples_xyz_m[:, :2]
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip(np.einsum("nkj,kj->nk", ap, ab) / np.einsum("kj,kj->k", ab, ab), 0.0, 1.0)
    gap = ap - t[..., None] * ab[None]
    return np.linalg.norm(gap, axis=2).min(axis=1)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-150.0, 150.0), st.floats(-150.0, 150.0)), min_size=1, max_size=8)
)
def test_projection_without_hint_finds_the_closest_point(points: list[tuple[float, float]]) -> None:
    path = CatmullRomPath(loop_points(), closed=True, sample_spacing_m=0.5)
    xy = np.array(points)
    projection = path.project(xy)
    distance = np.linalg.norm(projection.closest_xy_m - xy, axis=1)
    # The foot is where the smooth tangent is perpendicular to the offset: as near as the
    # polyline's nearest point up to a hair (d·θ²/8 with θ the turn per sample).
    nearest = _brute_force_distance(path, xy)
    assert np.all(distance >= nearest - 1e-9)
    assert np.all(distance <= nearest * 1.001 + 1e-3)
    np.testing.assert_allclose(np.abs(projection.lateral_m), distance, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        path.point_at(projection.s_m)[:, :2], projection.closest_xy_m, atol=1e-9
    )


def test_projection_is_continuous_across_the_inner_side_of_a_vertex() -> None:
    # On the loop's axis of symmetry, a point inside the bend at a control point is equally
    # near the two polyline segments meeting there; the projection must not jump.
    path = CatmullRomPath(loop_points(), closed=True)
    y = np.linspace(-1e-3, 1e-3, 101)
    projection = path.project(np.column_stack([np.full(101, 60.0), y]))
    s = _arc_difference(projection.s_m, np.zeros(101), path.length_m)
    assert np.abs(np.diff(s)).max() < 1e-4
    np.testing.assert_allclose(projection.lateral_m, 5.0, atol=1e-3)


def test_hint_keeps_a_robot_on_its_branch_of_a_hairpin() -> None:
    path = CatmullRomPath(hairpin_points(), closed=False)
    # 2.5 m left of the outbound branch (y = 0), 1.5 m from the return branch (y = 4).
    robot = np.array([[10.0, 2.5]])
    unhinted = path.project(robot)
    assert unhinted.s_m[0] > path.length_m / 2.0  # the nearest point is on the way back
    assert unhinted.lateral_m[0] == pytest.approx(1.5, abs=1e-2)

    hinted = path.project(robot, hint_s_m=np.array([9.5]))
    assert hinted.s_m[0] == pytest.approx(10.0, abs=1e-2)
    assert hinted.lateral_m[0] == pytest.approx(2.5, abs=1e-2)

    # Driving along the outbound branch at that offset, each projection hinting the next.
    s = np.array([9.5])
    for x in np.arange(10.0, 19.0, 0.3):  # where the outbound branch is straight
        projection = path.project(np.array([[x, 2.5]]), hint_s_m=s)
        s = projection.s_m
        assert s[0] == pytest.approx(x, abs=0.05)
        assert projection.lateral_m[0] == pytest.approx(2.5, abs=1e-2)


def test_hint_falls_back_to_the_global_search_when_far_off() -> None:
    path = CatmullRomPath(hairpin_points(), closed=False)
    # Hinted at the start of the outbound branch, the robot is really on the return branch,
    # far beyond the window: 5.7 m from the nearest point the hinted search can reach, on
    # the centre line of the other branch.
    robot = np.array([[16.0, 4.0]])
    projection = path.project(robot, hint_s_m=np.array([2.0]))
    assert projection.lateral_m[0] == pytest.approx(0.0, abs=1e-6)
    assert projection.s_m[0] > path.length_m / 2.0
    # Within the half width of its own branch, a robot stays on it, however close the
    # other branch is.
    projection = path.project(np.array([[5.0, 4.0]]), hint_s_m=np.array([2.0]))
    assert projection.s_m[0] == pytest.approx(5.0, abs=1e-6)
    assert projection.lateral_m[0] == pytest.approx(4.0, abs=1e-6)


def test_non_finite_hints_mean_no_hint() -> None:
    path = CatmullRomPath(hairpin_points(), closed=False)
    robots = np.array([[10.0, 2.5], [10.0, 2.5]])
    projection = path.project(robots, hint_s_m=np.array([np.nan, 9.5]))
    np.testing.assert_allclose(projection.lateral_m, [1.5, 2.5], atol=1e-2)


def test_hints_on_a_closed_path_wrap_across_the_start() -> None:
    path = CatmullRomPath(circle_points(10.0), closed=True)
    start = path.point_at(0.0)[:2]
    tangent = path.tangent_at(0.0)
    behind = start - 0.3 * tangent
    ahead = start + 0.3 * tangent
    projection = path.project(
        np.array([behind, ahead]), hint_s_m=np.array([0.1, path.length_m - 0.1])
    )
    np.testing.assert_allclose(
        _arc_difference(projection.s_m, np.array([-0.3, 0.3]), path.length_m), 0.0, atol=1e-2
    )


def test_projection_of_no_robots_is_empty() -> None:
    path = CatmullRomPath(hill_points(), closed=False)
    projection = path.project(np.zeros((0, 2)), hint_s_m=np.zeros(0))
    assert projection.s_m.shape == (0,)
    assert projection.closest_xy_m.shape == (0, 2)


def _projection_bytes(projection: PathProjection) -> list[bytes]:
    return [
        np.ascontiguousarray(array).tobytes()
        for array in (
            projection.s_m,
            projection.lateral_m,
            projection.closest_xy_m,
            projection.tangent_xy,
        )
    ]


def _scattered_on(path: CatmullRomPath, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points within about a half width of the course, and their exact arc lengths."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, path.length_m, n)
    points = path.point_at(s)[:, :2] + rng.normal(0.0, path.half_width_m / 2.0, (n, 2))
    return points, path.project(points).s_m


def test_a_hinted_projection_checks_its_inputs_in_order() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    points, s = _scattered_on(path, 50, seed=11)
    bad = points.copy()
    bad[31, 1] = np.inf
    # The hinted pass checks the points itself; its error is the one numpy's check gave,
    # whatever the hints, and comes before the errors about the hints.
    for hint in (s, np.full(50, np.nan), np.full(50, 1e300), s[:-1]):
        with pytest.raises(ValueError, match="points_xy must be finite"):
            path.project(bad, hint_s_m=hint)
    with pytest.raises(ValueError, match="hint_window_m must be positive"):
        path.project(points, hint_s_m=s[:-1], hint_window_m=0.0)
    with pytest.raises(ValueError, match=r"hint_s_m must have shape \(50,\), got \(49,\)"):
        path.project(points, hint_s_m=s[:-1])


def test_hints_of_any_array_type_give_the_same_projection() -> None:
    path = CatmullRomPath(hill_points(), closed=False)
    points, s = _scattered_on(path, 300, seed=12)
    hint = s + 0.4
    expected = _projection_bytes(path.project(points, hint_s_m=hint))
    # A list, and a strided view of the points (read in place by the compiled pass).
    strided = np.zeros((300, 3))
    strided[:, :2] = points
    assert _projection_bytes(path.project(points.tolist(), hint_s_m=hint.tolist())) == expected
    assert _projection_bytes(path.project(strided[:, :2], hint_s_m=hint)) == expected
    assert _projection_bytes(path.project(points, hint_s_m=list(hint))) == expected


def test_points_without_a_hint_project_as_if_no_hints_were_given() -> None:
    path = CatmullRomPath(hairpin_points(), closed=False)
    points, s = _scattered_on(path, 400, seed=13)
    unhinted = path.project(points)
    everything_missing = path.project(points, hint_s_m=np.full(400, np.nan))
    assert _projection_bytes(everything_missing) == _projection_bytes(unhinted)
    hint = s.copy()
    hint[::3] = np.nan
    hint[1::7] = -np.inf
    missing = ~np.isfinite(hint)
    some_missing = path.project(points, hint_s_m=hint)
    for got, want in zip(
        (some_missing.s_m, some_missing.lateral_m, some_missing.closest_xy_m),
        (unhinted.s_m, unhinted.lateral_m, unhinted.closest_xy_m),
        strict=True,
    ):
        np.testing.assert_array_equal(got[missing], want[missing])
    assert np.isfinite(some_missing.s_m).all()


def test_each_projection_returns_arrays_of_its_own() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    points, s = _scattered_on(path, 200, seed=14)
    first = path.project(points, hint_s_m=s)
    kept = _projection_bytes(first)
    second = path.project(points + 1.0, hint_s_m=s)
    assert _projection_bytes(first) == kept  # a later call did not overwrite them
    for a in (first.s_m, first.lateral_m, first.closest_xy_m, first.tangent_xy):
        for b in (second.s_m, second.lateral_m, second.closest_xy_m, second.tangent_xy):
            assert not np.shares_memory(a, b)
