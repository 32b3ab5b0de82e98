"""The flee term: robots move away from a herder within their flight distance."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.flee import FleeParameters, FleeTerm
from herdsman.controller.navigation.obstacle_shapes import MovingObstacle, OperatedCharacter
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathFollowing
from herdsman.controller.navigation.pursuit import PursuingHerder, PursuitParameters
from herdsman.controller.navigation.terms import NavigationContext
from tests.navigation.states import make_state

STRAIGHT = CatmullRomPath(
    np.array([[-50.0, 0.0], [0.0, 0.0], [50.0, 0.0]]), half_width_m=10.0, closed=False
)
NOMINAL_M_S = 1.0
TOP_M_S = 2.0


def _context(
    xy: npt.ArrayLike, *, time_s: float = 0.0, active: npt.ArrayLike | None = None
) -> NavigationContext:
    position = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = position.shape[0]
    state = make_state(position, time_s=time_s)
    following = PathFollowing(
        STRAIGHT, nominal_speed_m_s=NOMINAL_M_S, lookahead_s=2.0, edge_margin_m=1.0
    )
    target = following.compute(state.position_xy_m, state.velocity_xy_m_s)
    return NavigationContext(
        state=state,
        position_xy_m=state.position_xy_m,
        velocity_xy_m_s=state.velocity_xy_m_s,
        heading_rad=state.yaw_rad,
        active=np.ones(n, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_),
        period_s=0.1,
        path=STRAIGHT,
        path_target=target,
    )


def _standing(xy: tuple[float, float], name: str = "dog") -> OperatedCharacter:
    return OperatedCharacter(xy, radius_m=0.5, speed_m_s=1.5, name=name)


def _term(*herders: object, n: int, **parameters: float) -> FleeTerm:
    return FleeTerm(
        herders,  # type: ignore[arg-type]
        max_speed_m_s=np.full(n, TOP_M_S),
        parameters=FleeParameters(**parameters),
    )


def _unit(direction: FloatArray) -> FloatArray:
    length = np.hypot(direction[:, 0], direction[:, 1])
    return direction / np.where(length > 0, length, 1.0)[:, None]


def test_a_robot_within_the_flight_distance_moves_straight_away_from_the_herder() -> None:
    dog = _standing((0.0, 0.0))
    xy = [[3.0, 0.0], [0.0, -2.0], [-1.0, 1.0]]
    vote = _term(dog, n=3, flight_distance_m=4.0).compute(_context(xy))
    away = np.asarray(xy) / np.hypot(*np.asarray(xy).T)[:, None]
    np.testing.assert_allclose(_unit(vote.direction_xy), away, atol=1e-12)
    assert vote.edge_gated


def test_the_weight_rises_linearly_as_the_herder_comes_closer() -> None:
    dog = _standing((0.0, 0.0))
    distances = np.array([0.5, 1.0, 2.0, 3.0, 3.9, 4.0, 6.0])
    xy = np.column_stack([distances, np.zeros_like(distances)])
    vote = _term(dog, n=len(distances), flight_distance_m=4.0, weight=2.0).compute(_context(xy))
    expected = 2.0 * np.clip((4.0 - distances) / 4.0, 0.0, 1.0)
    np.testing.assert_allclose(vote.weight, expected, atol=1e-12)
    assert np.all(np.diff(vote.weight) <= 0.0)
    assert vote.weight[-2:].tolist() == [0.0, 0.0]  # at and beyond the flight distance


def test_the_speed_asked_for_rises_from_the_path_speed_to_the_flee_speed() -> None:
    dog = _standing((0.0, 0.0))
    xy = [[4.5, 0.0], [2.0, 0.0], [1e-3, 0.0]]
    vote = _term(dog, n=3, flight_distance_m=4.0, flee_speed_m_s=1.6).compute(_context(xy))
    assert vote.speed_m_s is not None
    assert vote.speed_m_s[0] == pytest.approx(NOMINAL_M_S)
    assert vote.speed_m_s[1] == pytest.approx(NOMINAL_M_S + 0.5 * (1.6 - NOMINAL_M_S))
    assert vote.speed_m_s[2] == pytest.approx(1.6, abs=1e-3)
    # Without a flee speed, each robot's top speed.
    top = _term(dog, n=3, flight_distance_m=4.0).compute(_context(xy))
    assert top.speed_m_s is not None
    assert top.speed_m_s[2] == pytest.approx(TOP_M_S, abs=1e-3)


def test_a_herder_on_top_of_a_robot_sends_it_the_way_the_herder_goes() -> None:
    walker = MovingObstacle([[0.0, 0.0], [0.0, 10.0]], radius_m=0.5, speed_m_s=1.0, loop=False)
    vote = _term(walker, n=1).compute(_context([[0.0, 0.0]]))
    np.testing.assert_allclose(_unit(vote.direction_xy), [[0.0, 1.0]], atol=1e-12)
    assert vote.weight[0] == pytest.approx(FleeParameters().weight)
    # Standing on it: along the path.
    standing = _term(_standing((0.0, 0.0)), n=1).compute(_context([[0.0, 0.0]]))
    np.testing.assert_allclose(_unit(standing.direction_xy), [[1.0, 0.0]], atol=1e-9)


def test_two_herders_on_opposite_sides_cancel_and_closer_ones_count_more() -> None:
    left, right = _standing((-2.0, 0.0), "left"), _standing((2.0, 0.0), "right")
    vote = _term(left, right, n=1).compute(_context([[0.0, 0.0]]))
    assert vote.weight[0] == pytest.approx(0.0, abs=1e-12)
    near = _standing((1.0, 0.0), "near")
    lopsided = _term(left, near, n=1).compute(_context([[0.0, 0.0]]))
    assert _unit(lopsided.direction_xy)[0, 0] == pytest.approx(-1.0)


def test_inactive_robots_and_robots_or_herders_not_finite_get_no_vote() -> None:
    dog = _standing((0.0, 0.0))
    context = _context([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]], active=[True, True, False])
    position = context.position_xy_m.copy()
    position[1, 0] = np.nan  # (the controller replaces such readings; the term copes too)
    vote = _term(dog, n=3).compute(dataclasses.replace(context, position_xy_m=position))
    assert np.isfinite(vote.direction_xy).all()
    assert vote.speed_m_s is not None
    assert np.isfinite(vote.speed_m_s).all()
    assert vote.weight[0] > 0.0
    assert vote.weight[1:].tolist() == [0.0, 0.0]

    class Lost:
        name = "lost"
        radius_m = 0.5
        speed_m_s = 1.0

        def position_at(self, time_s: float) -> FloatArray:
            return np.array([math.nan, 0.0])

        def velocity_at(self, time_s: float) -> FloatArray:
            return np.zeros(2)

    nowhere = _term(Lost(), n=1).compute(_context([[0.0, 0.0]]))
    assert nowhere.weight.tolist() == [0.0]
    assert np.isfinite(nowhere.direction_xy).all()


def test_the_term_moves_a_pursuing_herder_before_voting() -> None:
    dog = PursuingHerder(
        (-10.0, 0.0),
        radius_m=0.5,
        speed_m_s=1.0,
        parameters=PursuitParameters(goal_xy_m=(20.0, 0.0), stand_off_m=0.0),
        name="dog",
    )
    wrapped = OperatedCharacter(radius_m=0.5, speed_m_s=1.0, name="dog", script=dog)
    term = _term(wrapped, n=2)
    term.compute(_context([[0.0, -0.5], [0.0, 0.5]], time_s=0.0))
    assert dog.velocity_at(0.0).tolist() == pytest.approx([1.0, 0.0])
    assert wrapped.position_at(2.0).tolist() == pytest.approx([-8.0, 0.0])
    # Taken over by the operator, the script is no longer told anything.
    wrapped.command_velocity([0.0, 0.0], 2.0)
    term.compute(_context([[0.0, 10.0], [0.0, 11.0]], time_s=2.0))
    assert dog.velocity_at(2.0).tolist() == pytest.approx([1.0, 0.0])


def test_parameters_out_of_range_are_refused() -> None:
    with pytest.raises(ValueError, match="flight_distance_m"):
        FleeParameters(flight_distance_m=0.0)
    with pytest.raises(ValueError, match="weight"):
        FleeParameters(weight=-1.0)
    with pytest.raises(ValueError, match="flee_speed_m_s"):
        FleeParameters(flee_speed_m_s=math.inf)
    with pytest.raises(ValueError, match="built for 2"):
        _term(_standing((0.0, 0.0)), n=2).compute(_context([[0.0, 0.0]]))
