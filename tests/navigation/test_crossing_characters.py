"""Robots never touch a walker that crosses their way, on courses made up for the test.

Each scene is drawn from a seed: a winding course, a group herding along it on the
reduced-order plant, and a walker faster than the group's cruise that crosses the course
back and forth at a random place, angle, size and speed. Before robots predicted a
character along its own track (and weighed ways out of it), such walkers ran into 1–3
robots a run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herdsman.config import team_from_dict
from herdsman.service.run import run_team


def crossing_scene(seed: int, robot_type: str) -> dict[str, Any]:
    """A team file (as a dict) with a walker crossing a winding course, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    bend_m = float(rng.uniform(1.0, 4.0))
    cross_x_m = float(rng.uniform(30.0, 45.0))
    cross_y_m = float(rng.uniform(-3.0, 3.0))
    angle_rad = float(rng.uniform(-0.5, 0.5))
    reach_m = 7.0
    dx, dy = reach_m * np.sin(angle_rad), reach_m * np.cos(angle_rad)
    return {
        "name": "crossing",
        "seed": seed,
        "duration_s": 40.0,
        "course": {
            "points_m": [[0, 0], [20, bend_m], [40, -bend_m], [70, 0]],
            "half_width_m": 5.0,
        },
        "navigation": {"nominal_speed_m_s": 1.2},
        "spawn": {"along_m": 12.0, "spacing_m": 1.5},
        "groups": [{"name": "herd", "type": robot_type, "count": 12}],
        "obstacles": [
            {
                "shape": "character",
                "name": "walker",
                "radius_m": float(rng.uniform(0.4, 0.8)),
                "waypoints_m": [
                    [cross_x_m - dx, cross_y_m - dy],
                    [cross_x_m + dx, cross_y_m + dy],
                ],
                "speed_m_s": float(rng.uniform(1.05, 1.95)),
            }
        ],
    }


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "robot_type"),
    [(0, "diff_drive"), (1, "diff_drive"), (2, "point_mass"), (3, "point_mass")],
)
def test_no_robot_touches_a_walker_crossing_its_way(
    tmp_path: Path, seed: int, robot_type: str
) -> None:
    summary = run_team(team_from_dict(crossing_scene(seed, robot_type)), tmp_path).summary
    assert summary["obstacle_penetrations"] == 0
    assert summary["collisions"] == 0
    # The walker did cross the group's way: the robots went past its crossing.
    assert min(robot["distance_m"] for robot in summary["robots"]) > 30.0
