"""The shipped #3 scenes, run whole through the real stack on the reduced-order plant."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from herdsman.config import load_team, shipped_teams
from herdsman.service.run import run_team


def _run(name: str, folder: Path) -> dict[str, object]:
    outputs = run_team(load_team(shipped_teams()[name]), folder)
    summary: dict[str, object] = json.loads(outputs.metrics.read_text())
    return summary


@pytest.mark.timeout(180)
def test_thirty_robots_herd_along_the_twisting_path_past_obstacles(tmp_path: Path) -> None:
    metrics = _run("twisting_obstacles", tmp_path)
    assert metrics["n_robots"] == 30
    assert metrics["collisions"] == 0
    assert metrics["obstacle_penetrations"] == 0
    assert metrics["path_outside_fraction"] < 0.02
    spacing_m = metrics["spacing_target_m"]
    assert spacing_m == 2.0
    nearest = metrics["nearest_neighbour_mean_m"]
    assert isinstance(nearest, float)
    assert 0.75 * spacing_m <= nearest <= 1.25 * spacing_m
    assert metrics["settle_time_s"] is not None
    assert metrics["robots_faulted"] == 0


@pytest.mark.timeout(180)
def test_a_group_splits_around_the_pillar_and_rejoins(tmp_path: Path) -> None:
    metrics = _run("split_rejoin", tmp_path)
    assert metrics["obstacle_penetrations"] == 0
    assert metrics["path_outside_fraction"] < 0.02
    robots = metrics["robots"]
    assert isinstance(robots, list)
    # everyone got past the pillar (at 60 m along the corridor) and kept going
    assert min(robot["progress_m"] for robot in robots) > 70.0
    nearest = metrics["nearest_neighbour_mean_m"]
    assert isinstance(nearest, float)
    assert 0.75 * 2.0 <= nearest <= 1.25 * 2.0
