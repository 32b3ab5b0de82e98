"""Navigation gains per robot, and copies of a scenario that share one controller."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import HerdingGains, HerdingParameters, herding_terms
from herdsman.controller.navigation.obstacle_shapes import Circle, MovingObstacle, Obstacles
from herdsman.controller.navigation.obstacles import AvoidanceParameters, ObstacleTerm
from herdsman.controller.navigation.path import CatmullRomPath
from tests.navigation.states import make_state

_PATH = CatmullRomPath(
    [[0.0, 0.0], [30.0, 0.0], [50.0, 20.0], [30.0, 40.0], [0.0, 40.0], [-20.0, 20.0]],
    half_width_m=4.0,
    closed=True,
)
_PARAMETERS = NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0)
_HERDING = HerdingParameters(spacing_m=1.5, view_radius_m=5.0)


def _group(n: int, seed: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(2.0, 9.0, n), rng.uniform(-2.5, 2.5, n)])
    yaw = rng.normal(0.0, 0.3, n)
    velocity = rng.uniform(0.2, 1.0, n)[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    return xy, yaw, velocity


def _controller(
    n: int,
    *,
    gains: HerdingGains | None = None,
    lookahead: FloatArray | None = None,
    offset: FloatArray | None = None,
    obstacles: Obstacles | None = None,
) -> NavigationController:
    terms = list(herding_terms(_HERDING, gains=gains))
    terms.append(
        ObstacleTerm(
            obstacles or Obstacles(),
            radius_m=np.full(n, 0.3),
            max_speed_m_s=10.0,
            parameters=AvoidanceParameters(),
        )
    )
    return NavigationController(
        _PATH,
        # Limits that do not bind over one period, so what the votes ask shows.
        max_speed_m_s=np.full(n, 10.0),
        max_accel_m_s2=np.full(n, 100.0),
        max_turn_rate_rad_s=np.full(n, 100.0),
        parameters=_PARAMETERS,
        terms=terms,
        lookahead_per_robot_s=lookahead,
        path_offset_xy_m=offset,
    )


def _update(
    controller: NavigationController, xy: FloatArray, yaw: FloatArray, velocity: FloatArray
) -> DesiredVelocity:
    state = make_state(xy, yaw_rad=yaw, velocity_xy_m_s=velocity)
    return controller.update(state, period_s=0.1)


def test_gains_of_the_parameters_for_every_robot_give_the_same_bits() -> None:
    n = 12
    xy, yaw, velocity = _group(n, 1)
    plain = _update(_controller(n), xy, yaw, velocity)
    own = _update(
        _controller(
            n,
            gains=HerdingGains.uniform(_HERDING, n),
            lookahead=np.full(n, _PARAMETERS.lookahead_s),
        ),
        xy,
        yaw,
        velocity,
    )
    np.testing.assert_array_equal(own.heading_rad, plain.heading_rad)
    np.testing.assert_array_equal(own.speed_m_s, plain.speed_m_s)


def test_a_robot_with_its_own_gains_changes_only_its_own_request() -> None:
    n = 12
    xy, yaw, velocity = _group(n, 2)
    plain = _update(_controller(n), xy, yaw, velocity)
    per_robot = [_HERDING] * n
    per_robot[2] = dataclasses.replace(_HERDING, kp_per_s=3.0, speed_gain_per_s=2.0)
    lookahead = np.full(n, _PARAMETERS.lookahead_s)
    lookahead[7] = 0.5
    own = _update(
        _controller(n, gains=HerdingGains.per_robot(per_robot), lookahead=lookahead),
        xy,
        yaw,
        velocity,
    )
    changed = (own.heading_rad != plain.heading_rad) | (own.speed_m_s != plain.speed_m_s)
    assert set(np.flatnonzero(changed)) == {2, 7}


def test_copies_of_a_scene_far_apart_request_what_the_scene_does_alone() -> None:
    n = 10
    xy, yaw, velocity = _group(n, 3)
    scene = Obstacles(
        circles=[Circle((9.0, 0.5), 0.6)],
        characters=[MovingObstacle([[6.0, -3.0], [6.0, 3.0]], radius_m=0.4, speed_m_s=0.5)],
    )
    alone = _update(_controller(n, obstacles=scene), xy, yaw, velocity)
    shift = np.array([5000.0, -3000.0])
    both_xy = np.vstack([xy, xy + shift])
    offsets = np.vstack([np.zeros((n, 2)), np.tile(shift, (n, 1))])
    copies = Obstacles.combined([scene, scene.translated(shift)])
    both = _update(
        _controller(2 * n, offset=offsets, obstacles=copies),
        both_xy,
        np.concatenate([yaw, yaw]),
        np.vstack([velocity, velocity]),
    )
    for copy in (slice(0, n), slice(n, 2 * n)):
        np.testing.assert_allclose(both.heading_rad[copy], alone.heading_rad, atol=1e-9)
        np.testing.assert_allclose(both.speed_m_s[copy], alone.speed_m_s, atol=1e-9)


def test_per_robot_arrays_of_another_length_are_refused() -> None:
    with pytest.raises(ValueError, match="lookahead_per_robot_s"):
        _controller(5, lookahead=np.ones(4))
    with pytest.raises(ValueError, match="path_offset_xy_m"):
        _controller(5, offset=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite and ≥ 0"):
        HerdingGains.uniform(dataclasses.replace(_HERDING), 3).__class__(
            kp_per_s=np.array([1.0, -1.0]),
            kd=np.ones(2),
            weight=np.ones(2),
            velocity_matching_weight=np.ones(2),
            speed_gain_per_s=np.ones(2),
        )
