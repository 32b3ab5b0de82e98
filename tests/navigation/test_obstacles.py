"""Obstacle geometry, scripted characters and the avoidance term, against hand-worked cases."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from random import Random

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.herding import HerdingParameters, HerdingTerm
from herdsman.controller.navigation.obstacle_shapes import (
    Circle,
    MovingObstacle,
    Obstacles,
    Polygon,
    StaticObstacles,
    circle_surface,
    polygon_surface,
)
from herdsman.controller.navigation.obstacles import AvoidanceParameters, ObstacleTerm
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathFollowing
from herdsman.controller.navigation.terms import NavigationContext, TermOutput
from tests.navigation.states import make_state

SQRT_HALF = math.sqrt(0.5)
SQUARE = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
# An L: the arms are 1 m thick, the notch's reflex corner is at (1, 1).
ELL = [[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [1.0, 1.0], [1.0, 4.0], [0.0, 4.0]]
STRAIGHT = CatmullRomPath(np.array([[-40.0, 0.0], [60.0, 0.0]]), half_width_m=5.0, closed=False)
NOMINAL_M_S = 1.0


# --- geometry --------------------------------------------------------------------------------


def test_circle_distance_normal_and_closest_point() -> None:
    points = [[3.0, 4.0], [0.5, 0.0], [0.0, -2.0]]
    surface = circle_surface(points, [0.0, 0.0], 2.0)
    np.testing.assert_allclose(surface.signed_distance_m, [3.0, -1.5, 0.0])
    np.testing.assert_allclose(surface.normal_xy, [[0.6, 0.8], [1.0, 0.0], [0.0, -1.0]])
    np.testing.assert_allclose(surface.closest_xy_m, [[1.2, 1.6], [2.0, 0.0], [0.0, -2.0]])


def test_at_a_circles_centre_the_fallback_normal_is_used() -> None:
    surface = circle_surface([[1.0, 1.0]], [1.0, 1.0], 0.5, fallback_normal_xy=[[0.0, 1.0]])
    assert surface.signed_distance_m.tolist() == [-0.5]
    assert surface.normal_xy.tolist() == [[0.0, 1.0]]
    assert surface.closest_xy_m.tolist() == [[1.0, 1.5]]
    default = circle_surface([[1.0, 1.0]], [1.0, 1.0], 0.5)
    assert default.normal_xy.tolist() == [[1.0, 0.0]]


@pytest.mark.parametrize("winding", [1, -1], ids=["counter-clockwise", "clockwise"])
def test_square_inside_negative_outside_positive_whatever_the_winding(winding: int) -> None:
    square = Polygon(SQUARE[::winding])
    points = [[1.0, 0.5], [3.0, 1.0], [3.0, 3.0], [2.0, 2.0], [1.0, 0.0], [1.0, 1.9]]
    surface = polygon_surface(points, square)
    np.testing.assert_allclose(
        surface.signed_distance_m, [-0.5, 1.0, math.sqrt(2.0), 0.0, 0.0, -0.1], atol=1e-12
    )
    normal = surface.normal_xy
    np.testing.assert_allclose(normal[0], [0.0, -1.0])  # nearest edge: the bottom
    np.testing.assert_allclose(normal[1], [1.0, 0.0])
    np.testing.assert_allclose(normal[2], [SQRT_HALF, SQRT_HALF])  # off the corner
    np.testing.assert_allclose(surface.closest_xy_m[2], [2.0, 2.0])
    np.testing.assert_allclose(normal[4], [0.0, -1.0])  # on an edge: the edge's normal
    np.testing.assert_allclose(normal[5], [0.0, 1.0])
    assert np.isfinite(normal).all()
    np.testing.assert_allclose(np.hypot(normal[:, 0], normal[:, 1]), 1.0)


def test_concave_polygon_the_notch_is_outside() -> None:
    ell = Polygon(ELL)
    points = [[1.5, 2.5], [0.5, 2.0], [3.0, 0.5], [2.0, 1.5], [1.0, 1.0], [5.0, 2.0], [-1.0, -1.0]]
    surface = polygon_surface(points, ell)
    np.testing.assert_allclose(
        surface.signed_distance_m, [0.5, -0.5, -0.5, 0.5, 0.0, math.sqrt(2.0), math.sqrt(2.0)]
    )
    # In the notch the nearest boundary is the inner edge x = 1.
    np.testing.assert_allclose(surface.closest_xy_m[0], [1.0, 2.5])
    np.testing.assert_allclose(surface.normal_xy[0], [1.0, 0.0])
    np.testing.assert_allclose(surface.normal_xy[3], [0.0, 1.0])
    # Off a convex corner the nearest point is the corner.
    np.testing.assert_allclose(surface.closest_xy_m[5], [4.0, 1.0])
    np.testing.assert_allclose(surface.normal_xy[5], [SQRT_HALF, SQRT_HALF])
    np.testing.assert_allclose(surface.normal_xy[6], [-SQRT_HALF, -SQRT_HALF])
    assert np.isfinite(surface.normal_xy[4]).all()  # the reflex corner itself


def test_the_surface_relation_holds_point_equals_closest_plus_distance_times_normal() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-3.0, 7.0, size=(400, 2))
    obstacles = StaticObstacles([Circle((5.0, 5.0), 1.5)], [Polygon(ELL), Polygon(SQUARE)])
    dense = obstacles.surface(points)
    assert dense.signed_distance_m.shape == (400, 3)
    rebuilt = dense.closest_xy_m + dense.signed_distance_m[..., None] * dense.normal_xy
    np.testing.assert_allclose(rebuilt, np.broadcast_to(points[:, None, :], rebuilt.shape))


def _reference_polygon_distance(point: FloatArray, vertices: FloatArray) -> float:
    """Brute force, one edge at a time; sign from the winding number."""
    best = math.inf
    winding = 0.0
    for k in range(len(vertices)):
        a, b = vertices[k], vertices[(k + 1) % len(vertices)]
        t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(point - (a + t * (b - a)))))
        angle_a = math.atan2(*(a - point)[::-1])
        angle_b = math.atan2(*(b - point)[::-1])
        winding += (angle_b - angle_a + math.pi) % (2.0 * math.pi) - math.pi
    return -best if abs(winding) > math.pi else best


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.5, 3.0), min_size=3, max_size=9),
    st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)), min_size=1, max_size=8),
)
def test_star_polygon_distances_match_a_brute_force_reference(
    radii: list[float], points: list[tuple[float, float]]
) -> None:
    # A star-shaped polygon (vertices at increasing angles) is simple, convex or not.
    angle = np.linspace(0.0, 2.0 * math.pi, len(radii), endpoint=False)
    vertices = np.column_stack([np.cos(angle), np.sin(angle)]) * np.array(radii)[:, None]
    polygon = Polygon(vertices)
    query = np.array(points)
    got = polygon_surface(query, polygon).signed_distance_m
    want = [_reference_polygon_distance(p, vertices) for p in query]
    np.testing.assert_allclose(got, want, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(0.1, 4.0)),
        min_size=1,
        max_size=12,
    ),
    st.floats(0.0, 5.0),
    st.integers(0, 2**32 - 1),
)
def test_candidate_pairs_hold_every_pair_within_reach(
    shapes: list[tuple[float, float, float]], reach_m: float, seed: int
) -> None:
    circles = [Circle((x, y), r) for x, y, r in shapes[::2]]
    polygons = [Polygon(np.array(SQUARE) * r / 2.0 + np.array([x, y])) for x, y, r in shapes[1::2]]
    obstacles = StaticObstacles(circles, polygons)
    points = np.random.default_rng(seed).uniform(-40.0, 40.0, size=(300, 2))
    robot, obstacle = obstacles.candidate_pairs(points, reach_m)
    found = set(zip(robot.tolist(), obstacle.tolist(), strict=True))
    dense = obstacles.surface(points).signed_distance_m
    near = set(zip(*(index.tolist() for index in np.nonzero(dense <= reach_m)), strict=True))
    assert near <= found
    assert len(found) == len(robot)  # no pair twice


def test_non_finite_points_have_no_candidates() -> None:
    obstacles = StaticObstacles([Circle((0.0, 0.0), 1.0)])
    robot, _ = obstacles.candidate_pairs(np.array([[np.nan, 0.0], [np.inf, 0.0], [0, 0]]), 1.0)
    assert robot.tolist() == [2]
    with pytest.raises(ValueError, match="reach_m"):
        obstacles.candidate_pairs(np.zeros((1, 2)), math.inf)


@pytest.mark.parametrize(
    ("vertices", "message"),
    [
        ([[0, 0], [1, 0]], "V ≥ 3"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], "must differ"),
        ([[0, 0], [1, 0], [2, 0]], "area"),
        ([[0, 0], [1, 0], [np.nan, 1]], "finite"),
    ],
)
def test_bad_polygons_are_refused(vertices: list[list[float]], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Polygon(vertices)


def test_bad_circles_are_refused() -> None:
    with pytest.raises(ValueError, match="radius"):
        Circle((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="centre"):
        Circle((math.nan, 0.0), 1.0)


# --- moving obstacles ----------------------------------------------------------------------


def test_a_looping_character_drives_round_its_track() -> None:
    walker = MovingObstacle([[0, 0], [4, 0], [4, 3]], radius_m=0.5, speed_m_s=1.0)
    assert walker.track_length_m == pytest.approx(12.0)  # 4 + 3 + 5 back to the start
    np.testing.assert_allclose(walker.position_at(0.0), [0.0, 0.0])
    np.testing.assert_allclose(walker.position_at(2.0), [2.0, 0.0])
    np.testing.assert_allclose(walker.velocity_at(2.0), [1.0, 0.0])
    np.testing.assert_allclose(walker.position_at(5.0), [4.0, 1.0])
    np.testing.assert_allclose(walker.velocity_at(5.0), [0.0, 1.0])
    np.testing.assert_allclose(walker.position_at(9.5), [2.0, 1.5])  # 2.5 m down the diagonal
    np.testing.assert_allclose(walker.velocity_at(9.5), [-0.8, -0.6])
    np.testing.assert_allclose(walker.position_at(14.0), walker.position_at(2.0))
    np.testing.assert_allclose(walker.position_at(-3.0), [0.0, 0.0])  # waits at the start
    assert walker.velocity_at(-3.0).tolist() == [0.0, 0.0]


def test_a_character_without_loop_stops_at_its_last_waypoint() -> None:
    walker = MovingObstacle([[0, 0], [3, 4]], radius_m=0.5, speed_m_s=2.0, loop=False)
    np.testing.assert_allclose(walker.position_at(1.0), [1.2, 1.6])
    np.testing.assert_allclose(walker.velocity_at(1.0), [1.2, 1.6])
    np.testing.assert_allclose(walker.position_at(100.0), [3.0, 4.0])
    assert walker.velocity_at(100.0).tolist() == [0.0, 0.0]


def test_a_characters_position_is_a_function_of_time_alone() -> None:
    walker = MovingObstacle([[0, 0], [10, 0], [10, 5]], radius_m=0.8, speed_m_s=1.5)
    times = [7.3, 0.1, 55.0, 7.3, 0.1]
    first = [walker.position_at(t).tolist() for t in times]
    again = [walker.position_at(t).tolist() for t in reversed(times)][::-1]
    assert first == again
    assert first[0] == first[3]


@pytest.mark.parametrize(
    ("waypoints", "options", "message"),
    [
        ([[0, 0]], {}, "W ≥ 2"),
        ([[0, 0], [0, 0]], {}, "differ"),
        ([[0, 0], [1, 0]], {"speed_m_s": 0.0}, "speed_m_s"),
        ([[0, 0], [1, 0]], {"radius_m": -1.0}, "radius_m"),
    ],
)
def test_bad_characters_are_refused(
    waypoints: list[list[float]], options: dict[str, float], message: str
) -> None:
    arguments = {"radius_m": 0.5, "speed_m_s": 1.0, **options}
    with pytest.raises(ValueError, match=message):
        MovingObstacle(waypoints, radius_m=arguments["radius_m"], speed_m_s=arguments["speed_m_s"])


def test_overlapping_lists_every_footprint_inside_an_obstacle() -> None:
    walker = MovingObstacle([[20, 0], [20, 10]], radius_m=1.0, speed_m_s=1.0, loop=False)
    square = Polygon(np.array(SQUARE) + np.array([10.0, 0.0]))
    obstacles = Obstacles(circles=[Circle((0.0, 0.0), 1.0)], polygons=[square], characters=[walker])
    xy = np.array([[1.2, 0], [1.4, 0], [12.1, 1], [20, 5.5], [np.nan, 0], [0.5, 0.5], [11, 1]])
    pairs = obstacles.overlapping(xy, 0.3, time_s=5.0)
    # robot 0 touches the circle (1.2 − 1 < 0.3), robot 2 the square (0.1 < 0.3), robot 3 the
    # character (at (20, 5)); robots 5 and 6 are inside the circle and the square.
    assert pairs.tolist() == [[0, 0], [2, 1], [3, 2], [5, 0], [6, 1]]
    assert obstacles.names == ("", "", "")
    assert Obstacles().overlapping(xy, 0.3, 0.0).shape == (0, 2)


# --- the avoidance term -------------------------------------------------------------------------


def _context(
    xy: npt.ArrayLike,
    *,
    yaw: npt.ArrayLike = 0.0,
    velocity: npt.ArrayLike | None = None,
    path: CatmullRomPath = STRAIGHT,
    time_s: float = 0.0,
    active: npt.ArrayLike | None = None,
) -> NavigationContext:
    position = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = position.shape[0]
    state = make_state(position, yaw_rad=yaw, velocity_xy_m_s=velocity, time_s=time_s)
    following = PathFollowing(
        path, nominal_speed_m_s=NOMINAL_M_S, lookahead_s=2.0, edge_margin_m=1.0
    )
    target = following.compute(state.position_xy_m, state.velocity_xy_m_s)
    return NavigationContext(
        state=state,
        position_xy_m=state.position_xy_m,
        velocity_xy_m_s=state.velocity_xy_m_s,
        heading_rad=state.yaw_rad,
        active=np.ones(n, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_),
        period_s=0.1,
        path=path,
        path_target=target,
    )


def _term(
    obstacles: Obstacles,
    n: int,
    *,
    group: list[str] | None = None,
    parameters: AvoidanceParameters | None = None,
) -> ObstacleTerm:
    return ObstacleTerm(
        obstacles,
        radius_m=np.full(n, 0.3),
        max_speed_m_s=2.0,
        parameters=parameters or AvoidanceParameters(),
        group=group,
    )


ROCK = Obstacles(circles=[Circle((0.0, 0.0), 2.0, name="rock")])


def _unit(vote: TermOutput) -> FloatArray:
    direction = vote.direction_xy
    length = np.hypot(direction[:, 0], direction[:, 1])
    return direction / np.where(length > 0, length, 1.0)[:, None]


def test_far_from_every_obstacle_there_is_no_vote() -> None:
    context = _context([[-20.0, 0.0], [10.0, 3.0]])
    vote = _term(ROCK, 2).compute(context)
    assert vote.weight.tolist() == [0.0, 0.0]
    assert vote.speed_m_s is not None
    np.testing.assert_allclose(vote.speed_m_s, context.path_target.speed_m_s)


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["left", "right"])
def test_a_robot_heading_at_an_obstacle_goes_around_on_its_own_side(side: float) -> None:
    # 0.3 m off the centre line, 0.5 m clearance in front of the rock, facing it.
    context = _context([[-2.8, 0.3 * side]])
    vote = _term(ROCK, 1).compute(context)
    direction = _unit(vote)[0]
    assert vote.weight[0] > 1.0
    assert direction[1] * side > 0.7  # mostly sideways, to its own side
    assert vote.speed_m_s is not None
    assert vote.speed_m_s[0] < 0.5 * NOMINAL_M_S  # heading into it: slow down


def test_exactly_head_on_a_robot_goes_to_the_left_of_the_path() -> None:
    vote = _term(ROCK, 1).compute(_context([[-3.0, 0.0]]))
    assert _unit(vote)[0, 1] > 0.7


def test_a_robot_passing_alongside_is_pushed_out_and_keeps_going() -> None:
    context = _context([[0.0, 2.6]], velocity=[[1.0, 0.0]])
    vote = _term(ROCK, 1).compute(context)
    direction = _unit(vote)[0]
    assert direction[0] > 0.0  # forward along the path
    assert direction[1] > 0.0  # away from the rock
    assert vote.speed_m_s is not None
    assert vote.speed_m_s[0] == pytest.approx(NOMINAL_M_S)  # not heading into it


def test_the_vote_grows_as_the_clearance_shrinks_and_overrules_the_path_at_contact() -> None:
    distance = np.array([4.0, 3.5, 3.0, 2.6, 2.35, 2.3, 1.0])
    context = _context(np.column_stack([-distance, np.full(7, 0.01)]))
    vote = _term(ROCK, 7).compute(context)
    assert vote.weight[0] == 0.0  # clearance 1.7 m > influence 1.5 m
    assert np.all(np.diff(vote.weight) > 0.0)
    # Near contact the outward part of the vote alone outweighs a path vote straight in.
    outward = vote.weight * _unit(vote)[:, 0] * -1.0
    assert outward[4:].min() > 1.0


def test_looking_ahead_a_robot_closing_fast_turns_before_the_influence_distance() -> None:
    # Clearance 2.2 m (beyond the 1.5 m influence); at 2 m/s it is 0.2 m away in 1 s.
    xy = [[-4.5, 0.2], [-4.5, 0.2]]
    context = _context(xy, velocity=[[2.0, 0.0], [0.0, 0.0]])
    vote = _term(ROCK, 2).compute(context)
    assert vote.weight[0] > 0.5
    assert vote.weight[1] == 0.0
    blind = _term(ROCK, 2, parameters=AvoidanceParameters(lookahead_s=0.0)).compute(context)
    assert blind.weight[0] == 0.0


def test_a_robot_moving_away_is_not_hurried_by_the_prediction() -> None:
    context = _context([[-2.6, 0.0]], velocity=[[-1.5, 0.0]], yaw=math.pi)
    vote = _term(ROCK, 1).compute(context)
    still = _term(ROCK, 1).compute(_context([[-2.6, 0.0]], yaw=math.pi))
    assert vote.weight[0] == pytest.approx(still.weight[0])
    assert vote.speed_m_s is not None
    assert vote.speed_m_s[0] == pytest.approx(NOMINAL_M_S)


def test_no_nan_at_a_centre_on_an_edge_at_a_vertex_or_deep_inside() -> None:
    ell = Polygon(np.array(ELL) + np.array([10.0, 0.0]))
    obstacles = Obstacles(circles=[Circle((0.0, 0.0), 2.0)], polygons=[ell])
    # circle: centre, edge; L: corner, reflex corner, edge, inside
    xy = [[0.0, 0.0], [2.0, 0.0], [10.0, 0.0], [11.0, 1.0], [10.5, 0.0], [10.5, 2.0]]
    for velocity in (None, np.array([[1.0, 0.0]] * 6)):
        vote = _term(obstacles, 6).compute(_context(xy, velocity=velocity))
        assert np.isfinite(vote.direction_xy).all()
        assert np.isfinite(vote.weight).all()
        assert (vote.weight > 0.0).all()
        assert vote.speed_m_s is not None
        assert np.isfinite(vote.speed_m_s).all()
        # At the centre of the circle the way out is to the left of the path, and onward.
        # (t + 2n) / √5 with t the path direction and n its left: closeness is at its cap.
        assert _unit(vote)[0].tolist() == pytest.approx(
            [1.0 / math.sqrt(5.0), 2.0 / math.sqrt(5.0)], abs=0.01
        )


def test_inactive_robots_do_not_vote() -> None:
    context = _context([[-2.6, 0.0], [-2.6, 0.5]], active=[False, True])
    vote = _term(ROCK, 2).compute(context)
    assert vote.weight[0] == 0.0
    assert vote.weight[1] > 0.0


def test_obstacle_votes_are_not_faded_by_the_edge_gate() -> None:
    # A rock at the edge; the robot is 4.5 m off the centre (urgency 0.5), 0.3 m clear of it.
    rock = Obstacles(circles=[Circle((0.0, 6.0), 1.2)])
    context = _context([[0.0, 4.5]])
    assert context.path_target.edge_urgency[0] == pytest.approx(0.5)
    vote = _term(rock, 1).compute(context)
    assert vote.edge_gated is False
    assert vote.weight[0] > 0.0


class _SidewaysTerm:
    """Votes straight to the right (−y) with weight 5, gated or not."""

    def __init__(self, *, edge_gated: bool) -> None:
        self.edge_gated = edge_gated

    def compute(self, context: NavigationContext) -> TermOutput:
        n = context.position_xy_m.shape[0]
        return TermOutput(np.tile([0.0, -1.0], (n, 1)), np.full(n, 5.0), edge_gated=self.edge_gated)


@pytest.mark.parametrize("edge_gated", [True, False])
def test_the_combiner_fades_only_gated_votes_at_an_edge(edge_gated: bool) -> None:
    # At the left edge (urgency 1) a gated vote is ignored; an ungated one still counts.
    state = make_state([[0.0, 5.0]], yaw_rad=0.0, velocity_xy_m_s=[[1.0, 0.0]])
    controller = NavigationController(
        STRAIGHT,
        max_speed_m_s=[2.0],
        max_accel_m_s2=[1.5],
        max_turn_rate_rad_s=[100.0],
        parameters=NavigationParameters(
            nominal_speed_m_s=NOMINAL_M_S, lookahead_s=2.0, edge_margin_m=1.0
        ),
    )
    alone = controller.update(state, period_s=0.1).heading_rad[0]
    controller.reset()
    controller_with = NavigationController(
        STRAIGHT,
        max_speed_m_s=[2.0],
        max_accel_m_s2=[1.5],
        max_turn_rate_rad_s=[100.0],
        parameters=controller.parameters,
        terms=[_SidewaysTerm(edge_gated=edge_gated)],
    )
    combined = controller_with.update(state, period_s=0.1).heading_rad[0]
    if edge_gated:
        assert combined == pytest.approx(alone)
    else:
        assert combined < alone - 0.3  # pulled further to the right


def test_robots_of_other_groups_are_avoided_and_group_mates_are_not() -> None:
    xy = [[0.0, 0.0], [0.0, 0.8], [5.0, 0.0], [5.0, 0.8]]
    vote = _term(Obstacles(), 4, group=["a", "b", "a", "a"]).compute(_context(xy))
    assert vote.weight[2] == 0.0
    assert vote.weight[3] == 0.0
    assert vote.weight[0] > 0.0
    assert vote.weight[1] > 0.0
    direction = _unit(vote)
    assert direction[0, 1] < 0.0 < direction[1, 1]  # apart
    assert direction[0, 0] > 0.0
    assert direction[1, 0] > 0.0
    off = AvoidanceParameters(avoid_other_groups=False)
    term = _term(Obstacles(), 4, group=["a", "b", "a", "a"], parameters=off)
    assert not term.avoids_other_groups
    assert term.compute(_context(xy)).weight.tolist() == [0.0] * 4


def test_coincident_robots_of_two_groups_part() -> None:
    vote = _term(Obstacles(), 2, group=["b", "a"]).compute(_context([[1.0, 1.0], [1.0, 1.0]]))
    direction = _unit(vote)
    assert direction[1, 1] > 0.5 > -0.5 > direction[0, 1]  # group a left, group b right


def test_a_robot_whose_reading_was_replaced_is_no_obstacle() -> None:
    context = _context([[0.0, 0.0], [0.0, 0.8]])
    state = context.state
    broken = make_state([[0.0, 0.0], [np.nan, np.nan]])
    replaced = NavigationContext(
        state=broken,
        position_xy_m=state.position_xy_m,  # robot 1 parked where it was: not a body
        velocity_xy_m_s=context.velocity_xy_m_s,
        heading_rad=context.heading_rad,
        active=np.array([True, False]),
        period_s=0.1,
        path=STRAIGHT,
        path_target=context.path_target,
    )
    vote = _term(Obstacles(), 2, group=["a", "b"]).compute(replaced)
    assert vote.weight.tolist() == [0.0, 0.0]


def test_a_character_is_avoided_where_it_is_at_the_plant_time() -> None:
    walker = MovingObstacle([[0, 10], [0, -10]], radius_m=0.8, speed_m_s=1.0, loop=False)
    obstacles = Obstacles(characters=[walker])
    xy = [[-1.6, 0.0]]
    early = _term(obstacles, 1).compute(_context(xy, time_s=0.0))  # it is at (0, 10)
    now = _term(obstacles, 1).compute(_context(xy, time_s=10.0))  # it is at (0, 0)
    assert early.weight[0] == 0.0
    assert now.weight[0] > 1.0
    # Level with it as it walks on down (−y): the robot is sent round behind it, not
    # into its way.
    assert _unit(now)[0, 1] > 0.0


def test_the_term_refuses_a_context_of_another_size() -> None:
    with pytest.raises(ValueError, match="built for 3"):
        _term(ROCK, 3).compute(_context([[0.0, 0.0]]))
    with pytest.raises(ValueError, match="group"):
        _term(ROCK, 2, group=["a"])


# --- properties ------------------------------------------------------------------------------

_coordinate = st.floats(-6.0, 6.0, allow_nan=False)


@dataclass(frozen=True)
class Scene:
    """Robots near the obstacles of :func:`_world`, before it is rotated and shifted."""

    xy: FloatArray
    velocity: FloatArray
    yaw: FloatArray
    groups: list[str]
    time_s: float

    def permuted(self, order: IntArray) -> Scene:
        return Scene(
            self.xy[order],
            self.velocity[order],
            self.yaw[order],
            [self.groups[k] for k in order],
            self.time_s,
        )


@st.composite
def _scenes(draw: st.DrawFn) -> Scene:
    n = draw(st.integers(1, 7))
    # Robots are coincident or at least 1 mm apart, and velocities 0 or at least 1 mm/s:
    # robots 1e-9 m apart become exactly coincident once the scene is shifted by 50 m, and
    # the coincident case is decided by a tie-break, so the symmetry would fail on round-off.
    xy = np.array([[draw(_coordinate), draw(_coordinate)] for _ in range(n)])
    xy = np.round(xy, 3)
    component = st.floats(-2, 2).filter(lambda v: v == 0.0 or abs(v) >= 1e-3)
    velocity = np.array([[draw(component), draw(component)] for _ in range(n)])
    yaw = np.array([draw(st.floats(-math.pi, math.pi)) for _ in range(n)])
    groups = [draw(st.sampled_from(["a", "b", "c"])) for _ in range(n)]
    return Scene(xy, velocity, yaw, groups, draw(st.floats(0.0, 30.0)))


def _rotation(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def _world(angle_rad: float, shift: FloatArray) -> tuple[CatmullRomPath, Obstacles]:
    rotation = _rotation(angle_rad)

    def move(points: npt.ArrayLike) -> FloatArray:
        return np.asarray(points, dtype=np.float64) @ rotation.T + shift

    path = CatmullRomPath(
        move([[-40.0, 0.0], [0.0, 1.0], [60.0, 0.0]]), half_width_m=5.0, closed=False
    )
    centre = move([[1.0, -0.5]])[0]
    obstacles = Obstacles(
        circles=[Circle((float(centre[0]), float(centre[1])), 1.5)],
        polygons=[Polygon(move(np.array(ELL) * 0.8 + np.array([-4.0, 0.5])))],
        characters=[MovingObstacle(move([[-3.0, -4.0], [3.0, 4.0]]), radius_m=0.8, speed_m_s=1.2)],
    )
    return path, obstacles


def _vote(scene: Scene, angle_rad: float, shift: FloatArray) -> TermOutput:
    path, obstacles = _world(angle_rad, shift)
    rotation = _rotation(angle_rad)
    context = _context(
        scene.xy @ rotation.T + shift,
        yaw=scene.yaw + angle_rad,
        velocity=scene.velocity @ rotation.T,
        path=path,
        time_s=scene.time_s,
    )
    return _term(obstacles, len(scene.groups), group=scene.groups).compute(context)


@settings(max_examples=80, deadline=None)
@given(_scenes(), st.floats(-math.pi, math.pi), st.floats(-50, 50), st.floats(-50, 50))
def test_rotating_and_translating_the_scene_rotates_the_votes(
    scene: Scene, angle_rad: float, dx: float, dy: float
) -> None:
    shift = np.array([dx, dy])
    base = _vote(scene, 0.0, np.zeros(2))
    moved = _vote(scene, angle_rad, shift)
    scale = 1.0 + float(np.abs(base.weight).max())
    np.testing.assert_allclose(moved.weight, base.weight, rtol=1e-6, atol=1e-7 * scale)
    np.testing.assert_allclose(
        moved.direction_xy, base.direction_xy @ _rotation(angle_rad).T, rtol=1e-6, atol=1e-7 * scale
    )
    assert moved.speed_m_s is not None
    assert base.speed_m_s is not None
    np.testing.assert_allclose(moved.speed_m_s, base.speed_m_s, rtol=1e-6, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(_scenes(), st.randoms(use_true_random=False))
def test_permuting_the_robots_permutes_the_votes(scene: Scene, random: Random) -> None:
    n = len(scene.groups)
    order = np.array(random.sample(range(n), n), dtype=np.intp)
    base = _vote(scene, 0.0, np.zeros(2))
    other = _vote(scene.permuted(order), 0.0, np.zeros(2))
    # Every robot sees all the others (k ≥ N - 1): only summation order may differ.
    scale = 1.0 + float(np.abs(base.weight).max())
    np.testing.assert_allclose(other.weight, base.weight[order], rtol=1e-9, atol=1e-12 * scale)
    np.testing.assert_allclose(
        other.direction_xy, base.direction_xy[order], rtol=1e-9, atol=1e-12 * scale
    )


_any_coordinate = st.floats(-1e6, 1e6, allow_nan=False) | st.sampled_from([0.0, 1.0, 2.0, -2.0])


@settings(max_examples=120, deadline=None)
@given(
    st.lists(st.tuples(_any_coordinate, _any_coordinate), min_size=1, max_size=8),
    st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=8, max_size=8),
    st.floats(-1e6, 1e6),
)
def test_the_controller_with_the_term_gives_finite_velocities_within_limits(
    points: list[tuple[float, float]], velocities: list[tuple[float, float]], time_s: float
) -> None:
    n = len(points)
    obstacles = Obstacles(
        circles=[Circle((0.0, 0.0), 2.0)],
        polygons=[Polygon(ELL)],
        characters=[MovingObstacle([[0, 0], [2, 0]], radius_m=1.0, speed_m_s=1.0)],
    )
    term = _term(obstacles, n, group=["a", "b"] * (n // 2) + ["a"] * (n % 2))
    controller = NavigationController(
        STRAIGHT,
        max_speed_m_s=np.full(n, 2.0),
        max_accel_m_s2=np.full(n, 1.5),
        max_turn_rate_rad_s=np.full(n, 2.5),
        parameters=NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0),
        terms=[term],
    )
    state = make_state(points, velocity_xy_m_s=np.array(velocities[:n]), time_s=time_s)
    desired = controller.update(state, period_s=0.1)
    assert np.isfinite(desired.heading_rad).all()
    assert np.isfinite(desired.speed_m_s).all()
    assert (desired.speed_m_s >= 0.0).all()
    assert (desired.speed_m_s <= 2.0).all()


# --- herd mates kept out of contact ---------------------------------------------------------


def _mates_term(n: int, clearance_m: float = 0.4) -> tuple[ObstacleTerm, HerdingTerm]:
    herding = HerdingTerm(HerdingParameters(spacing_m=2.0, n_neighbours=4, view_radius_m=5.0))
    term = ObstacleTerm(
        Obstacles(),
        radius_m=np.full(n, 0.3),
        max_speed_m_s=2.0,
        parameters=AvoidanceParameters(mate_clearance_m=clearance_m),
        herding=herding,
    )
    return term, herding


def test_mates_pressed_together_are_pushed_apart() -> None:
    # Side by side, 0.7 m between centres: 0.1 m between the footprints (clearance 0.4).
    context = _context([[0.0, -0.35], [0.0, 0.35], [10.0, 0.0]])
    term, _ = _mates_term(3)
    vote = term.compute(context)
    direction = _unit(vote)
    assert vote.weight[0] > 1.0
    assert vote.weight[1] > 1.0
    assert direction[0, 1] < -0.3  # the lower one away downwards
    assert direction[1, 1] > 0.3  # the upper one upwards
    assert vote.weight[2] == 0.0  # 10 m from both: nothing to avoid


def test_mates_at_herding_distances_are_left_to_herding() -> None:
    # 1.2 m between centres: 0.6 m between footprints, beyond the clearance; at rest.
    context = _context([[0.0, -0.6], [0.0, 0.6]])
    term, _ = _mates_term(2)
    assert term.compute(context).weight.tolist() == [0.0, 0.0]
    off, _ = _mates_term(2, clearance_m=0.0)
    assert off.compute(_context([[0.0, -0.35], [0.0, 0.35]])).weight.tolist() == [0.0, 0.0]


def test_mates_closing_fast_are_pushed_apart_before_they_are_close() -> None:
    # 1.5 m apart (0.9 m between footprints) but closing at 1 m/s each: within the clearance
    # at the one-second look-ahead.
    velocity = [[0.0, 1.0], [0.0, -1.0]]
    context = _context(
        [[0.0, -0.75], [0.0, 0.75]], yaw=[math.pi / 2, -math.pi / 2], velocity=velocity
    )
    term, _ = _mates_term(2)
    vote = term.compute(context)
    assert (vote.weight > 0.0).all()
    # Each goes round the other, forward along the path (as round a robot of another group).
    assert (_unit(vote)[:, 0] > 0.5).all()


def test_a_mate_without_a_usable_reading_is_not_avoided() -> None:
    context = _context([[0.0, -0.35], [0.0, 0.35]])
    term, _ = _mates_term(2)
    # The controller stands a robot without a usable reading somewhere (here: its mate's
    # neighbour at 0.7 m); that is not a body to avoid.
    stand_in = dataclasses.replace(
        context, position_xy_m=context.position_xy_m + np.array([[0.0, 0.0], [0.0, 1e-9]])
    )
    vote = term.compute(stand_in)
    assert vote.weight[0] == 0.0
    assert vote.weight[1] > 1.0  # robot 0's reading is real: robot 1 still avoids it


def test_a_crowd_of_mates_has_room_for_every_pair() -> None:
    # 40 × 40 robots 0.65 m apart: every robot has 4 mates 0.05 m from contact, more pairs
    # than the first room holds.
    grid = np.stack(np.meshgrid(np.arange(40.0), np.arange(40.0)), axis=-1).reshape(-1, 2)
    context = _context(0.65 * grid - [10.0, 12.0])
    term, _ = _mates_term(grid.shape[0])
    vote = term.compute(context)
    assert (vote.weight > 0.0).all()
