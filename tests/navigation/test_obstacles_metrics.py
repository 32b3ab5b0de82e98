"""``obstacle_penetrations``: events where a footprint starts to overlap an obstacle."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal import JointCommands
from herdsman.controller.hal.types import PlantSpec
from herdsman.controller.metrics import PENETRATION_CHECK_PERIOD_S, GroupMetrics
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.obstacle_shapes import (
    Circle,
    MovingObstacle,
    Obstacles,
    Polygon,
)
from herdsman.controller.navigation.path import PathProjection
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime import CycleRecord
from tests.navigation.states import diff_drive_robot, state_for


class _NoProjection:
    @property
    def last_projection(self) -> PathProjection | None:
        return None


def _spec(n: int) -> PlantSpec:
    return build_spec([diff_drive_robot(f"r{k}") for k in range(n)])


def _record(spec: PlantSpec, xy: npt.ArrayLike, index: int, time_s: float) -> CycleRecord:
    state = state_for(spec, xy, time_s=time_s)
    n = spec.n_robots
    commands = JointCommands.disabled(spec)
    desired = DesiredVelocity(np.zeros(n), np.zeros(n))
    return CycleRecord(index, time_s, state, desired, commands, commands, False)


def _metrics(spec: PlantSpec, obstacles: Obstacles | None) -> GroupMetrics:
    return GroupMetrics(
        spec,
        _NoProjection(),
        nominal_speed_m_s=1.0,
        path_length_m=100.0,
        half_width_m=5.0,
        obstacles=obstacles,
    )


def test_an_overlap_counts_once_when_it_starts_and_again_after_leaving() -> None:
    # Footprint 0.3 m; the rock's edge is at x = 1. Robot 1 stays far away.
    spec = _spec(2)
    metrics = _metrics(spec, Obstacles(circles=[Circle((0.0, 0.0), 1.0)]))
    far = [30.0, 0.0]
    for k, x in enumerate([2.0, 1.31, 1.29, 1.1, 1.25, 1.4, 1.2]):
        metrics.on_cycle(_record(spec, [[x, 0.0], far], k, PENETRATION_CHECK_PERIOD_S * k))
    summary = metrics.summary()
    assert summary["obstacle_penetrations"] == 2  # entered at 1.29, left at 1.4, in at 1.2
    assert [robot["obstacle_penetrations"] for robot in summary["robots"]] == [2, 0]
    np.testing.assert_allclose(metrics.penetration_points_xy_m, [[1.29, 0.0], [1.2, 0.0]])


def test_penetrations_are_checked_at_their_period_not_every_cycle() -> None:
    spec = _spec(1)
    metrics = _metrics(spec, Obstacles(circles=[Circle((0.0, 0.0), 1.0)]))
    # in for one 5 ms cycle between two checks: not seen; in at a check: seen
    for k, x in enumerate([2.0, 1.1, 2.0, 2.0, 1.1]):
        metrics.on_cycle(_record(spec, [[x, 0.0]], k, 0.005 * k))
    assert metrics.obstacle_penetrations == 1
    np.testing.assert_allclose(metrics.penetration_points_xy_m, [[1.1, 0.0]])


def test_touching_two_obstacles_at_once_is_two_events() -> None:
    spec = _spec(1)
    square = Polygon([[1.0, -1.0], [3.0, -1.0], [3.0, 1.0], [1.0, 1.0]])
    metrics = _metrics(spec, Obstacles(circles=[Circle((0.0, 0.0), 0.9)], polygons=[square]))
    metrics.on_cycle(_record(spec, [[0.95, 0.0]], 0, 0.0))
    assert metrics.obstacle_penetrations == 2


def test_a_character_walking_into_a_robot_is_an_event() -> None:
    spec = _spec(1)
    walker = MovingObstacle([[-5.0, 0.0], [5.0, 0.0]], radius_m=0.5, speed_m_s=1.0, loop=False)
    metrics = _metrics(spec, Obstacles(characters=[walker]))
    for k, time_s in enumerate([0.0, 2.0, 4.5, 5.0, 9.0]):  # the walker passes x = 0 at 5 s
        metrics.on_cycle(_record(spec, [[0.0, 0.0]], k, time_s))
    assert metrics.summary()["obstacle_penetrations"] == 1


def test_without_obstacles_the_count_is_zero_and_the_old_constructor_still_works() -> None:
    spec = _spec(1)
    metrics = GroupMetrics(
        spec, _NoProjection(), nominal_speed_m_s=1.0, path_length_m=100.0, half_width_m=5.0
    )
    metrics.on_cycle(_record(spec, [[0.0, 0.0]], 0, 0.0))
    assert metrics.summary()["obstacle_penetrations"] == 0
    assert metrics.penetration_points_xy_m.shape == (0, 2)
    empty = _metrics(spec, Obstacles())
    empty.on_cycle(_record(spec, [[0.0, 0.0]], 0, 0.0))
    assert empty.summary()["obstacle_penetrations"] == 0


def test_robots_without_a_reading_penetrate_nothing() -> None:
    spec = _spec(2)
    metrics = _metrics(spec, Obstacles(circles=[Circle((0.0, 0.0), 1.0)]))
    metrics.on_cycle(_record(spec, [[np.nan, np.nan], [0.0, 0.0]], 0, 0.0))
    assert metrics.obstacle_penetrations == 1
