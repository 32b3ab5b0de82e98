"""Robots isolated by a fault are obstacles for the others (they stay where they stopped)."""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import Health
from herdsman.controller.navigation.obstacle_shapes import Obstacles
from herdsman.controller.navigation.obstacles import (
    FAULTED_RADIUS_FACTOR,
    AvoidanceParameters,
    ObstacleTerm,
)
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathFollowing
from herdsman.controller.navigation.terms import NavigationContext
from tests.navigation.states import make_state

STRAIGHT = CatmullRomPath(np.array([[-40.0, 0.0], [60.0, 0.0]]), half_width_m=5.0, closed=False)


def _context(xy: list[list[float]], health: list[int]) -> NavigationContext:
    position = np.asarray(xy, dtype=np.float64)
    n = position.shape[0]
    velocity = np.tile([1.0, 0.0], (n, 1))
    state = make_state(position, velocity_xy_m_s=velocity, health=np.asarray(health, np.int8))
    following = PathFollowing(STRAIGHT, nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0)
    target = following.compute(state.position_xy_m, state.velocity_xy_m_s)
    return NavigationContext(
        state=state,
        position_xy_m=state.position_xy_m,
        velocity_xy_m_s=state.velocity_xy_m_s,
        heading_rad=state.yaw_rad,
        active=state.health != Health.FAULT,
        period_s=0.1,
        path=STRAIGHT,
        path_target=target,
    )


def _term(n: int) -> ObstacleTerm:
    return ObstacleTerm(
        Obstacles(), radius_m=np.full(n, 0.3), max_speed_m_s=2.0, parameters=AvoidanceParameters()
    )


def test_a_faulted_robot_ahead_is_steered_round() -> None:
    # robot 0 drives along the centre line towards robot 1, which stopped 1.5 m ahead of it,
    # slightly left of the line: the vote turns robot 0 away to the right and is strong.
    healthy = _term(2).compute(_context([[0.0, 0.0], [1.5, 0.1]], [Health.OK, Health.OK]))
    assert healthy.weight[0] == 0.0  # same group, both fine: nothing to avoid
    vote = _term(2).compute(_context([[0.0, 0.0], [1.5, 0.1]], [Health.OK, Health.FAULT]))
    assert vote.weight[0] > 0.5
    assert vote.direction_xy[0, 1] < 0.0  # away from the obstacle's side
    assert vote.weight[1] == 0.0  # the faulted robot itself casts no vote


def test_the_faulted_robot_counts_bigger_than_its_footprint_and_far_robots_ignore_it() -> None:
    assert FAULTED_RADIUS_FACTOR > 1.0
    far = _term(2).compute(_context([[-10.0, 0.0], [1.5, 0.0]], [Health.OK, Health.FAULT]))
    assert far.weight[0] == 0.0
    assert np.all(np.isfinite(far.direction_xy))
