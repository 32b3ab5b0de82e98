"""The corral's figures: robots inside at the end, when the last entered; herders' tracks."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from herdsman.controller.corral_metrics import CorralMetrics
from herdsman.controller.hal.types import JointCommands
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.obstacle_shapes import MovingObstacle, Polygon
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime.loop import CycleRecord
from tests.contract.specs import diff_drive_robot
from tests.navigation.states import make_state

PEN = Polygon([[10.0, -5.0], [20.0, -5.0], [20.0, 5.0], [10.0, 5.0]], name="pen")
SPEC = build_spec([diff_drive_robot(f"r{i}") for i in range(3)])


def _record(index: int, xy: npt.ArrayLike, time_s: float) -> CycleRecord:
    state = make_state(xy, time_s=time_s)
    commands = JointCommands.disabled(SPEC)
    desired = DesiredVelocity(heading_rad=np.zeros(3), speed_m_s=np.zeros(3))
    return CycleRecord(index, time_s, state, desired, commands, commands, False)


def test_robots_inside_at_the_end_and_the_last_entry_are_counted() -> None:
    metrics = CorralMetrics(3, corral=PEN, cycles_per_sample=1)
    # r0 starts inside; r1 enters at 2 s; r2 enters at 1 s, leaves at 3 s, is back at 4 s.
    frames = [
        [[15, 0], [0, 0], [5, 0]],
        [[15, 0], [5, 0], [11, 0]],
        [[15, 0], [12, 0], [11, 0]],
        [[15, 0], [12, 0], [9, 0]],
        [[15, 0], [12, 0], [11, 1]],
    ]
    for index, xy in enumerate(frames):
        metrics.on_cycle(_record(index, xy, float(index)))
    assert metrics.summary() == {
        "corral_robots_inside": 3,
        "corral_robots": 3,
        "corral_last_entry_s": 4.0,
        "corral_all_inside_s": 2.0,
    }


def test_a_robot_out_at_the_end_is_not_counted_and_none_inside_gives_none() -> None:
    metrics = CorralMetrics(3, corral=PEN, cycles_per_sample=2)
    metrics.on_cycle(_record(0, [[15, 0], [15, 1], [15, 2]], 0.0))
    metrics.on_cycle(_record(1, [[0, 0], [0, 1], [0, 2]], 0.1))  # not a sample
    metrics.on_cycle(_record(2, [[15, 0], [25, 1], [15, 2]], 0.2))
    summary = metrics.summary()
    assert summary["corral_robots_inside"] == 2
    assert summary["corral_last_entry_s"] == 0.0
    assert summary["corral_all_inside_s"] == 0.0
    empty = CorralMetrics(3, corral=PEN, cycles_per_sample=1)
    empty.on_cycle(_record(0, [[0, 0], [0, 1], [0, 2]], 0.0))
    assert empty.summary()["corral_robots_inside"] == 0
    assert empty.summary()["corral_last_entry_s"] is None
    assert empty.summary()["corral_all_inside_s"] is None


def test_a_missing_reading_keeps_where_the_robot_was_last_seen() -> None:
    metrics = CorralMetrics(3, corral=PEN, cycles_per_sample=1)
    metrics.on_cycle(_record(0, [[15, 0], [0, 0], [0, 0]], 0.0))
    metrics.on_cycle(_record(1, [[math.nan, 0], [0, 0], [0, 0]], 1.0))
    assert metrics.inside.tolist() == [True, False, False]
    assert metrics.summary()["corral_last_entry_s"] == 0.0


def test_without_a_corral_only_the_herders_tracks_are_kept() -> None:
    walker = MovingObstacle([[0, 0], [10, 0]], radius_m=0.5, speed_m_s=1.0, loop=False)
    metrics = CorralMetrics(3, corral=None, herders=(walker,), cycles_per_sample=1)
    for index in range(3):
        metrics.on_cycle(_record(index, [[0, 0], [0, 1], [0, 2]], float(index)))
    assert metrics.summary() == {}
    assert metrics.herder_time_s == [0.0, 1.0, 2.0]
    np.testing.assert_allclose(np.stack(metrics.herder_xy_m)[:, 0], [[0, 0], [1, 0], [2, 0]])
