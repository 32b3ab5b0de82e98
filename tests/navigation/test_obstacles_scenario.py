"""Obstacle avoidance through the whole stack: team file → run → metrics.json and telemetry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from herdsman.config import load_team, team_from_dict
from herdsman.controller.navigation.obstacles import ObstacleTerm
from herdsman.service.assembly import Team, assemble
from herdsman.service.run import run_team

ROCK_X_M = 30.0
ROCK_RADIUS_M = 2.0
HALF_WIDTH_M = 5.0
FOOTPRINT_M = 0.3  # the shipped diff_drive type

# 14 diff-drive robots, two abreast, converge on the centre line (keep_lane = false) of a
# straight 90 m course and herd (the defaults of [navigation.herding]); a rock of radius
# 2 m sits on the centre line 16 m ahead of the front row.
SPLIT_AND_REJOIN = f"""
name = "split"
seed = 2
duration_s = 40.0

[course]
points_m = [[0, 0], [90, 0]]
half_width_m = {HALF_WIDTH_M}

[navigation]
nominal_speed_m_s = 1.2
keep_lane = false

[spawn]
along_m = 14.0
spacing_m = 2.0
per_row = 2

[[groups]]
name = "herd"
type = "diff_drive"
count = 14

[[obstacles]]
shape = "circle"
name = "rock"
centre_m = [{ROCK_X_M}, 0.0]
radius_m = {ROCK_RADIUS_M}
"""


def _track(telemetry: Path) -> np.ndarray:
    """Positions (T, N, 2) from the run's telemetry, in time order."""
    xy = []
    with telemetry.open("rb") as stream:
        for _, _, message in make_reader(stream).iter_messages(topics=["/herdsman/robots"]):
            sample = json.loads(message.data)
            xy.append(np.column_stack([sample["x_m"], sample["y_m"]]))
    return np.array(xy)


def test_a_group_splits_around_a_rock_on_the_centre_line_and_rejoins(tmp_path: Path) -> None:
    path = tmp_path / "split.toml"
    path.write_text(SPLIT_AND_REJOIN, encoding="utf-8")
    outputs = run_team(load_team(path), tmp_path / "run")

    metrics = json.loads(outputs.metrics.read_text())
    assert metrics["obstacle_penetrations"] == 0
    assert metrics["collisions"] == 0
    assert metrics["path_outside_fraction"] == 0.0
    assert all(robot["obstacle_penetrations"] == 0 for robot in metrics["robots"])

    xy = _track(outputs.telemetry)
    x, y = xy[..., 0], xy[..., 1]
    clearance = np.hypot(x - ROCK_X_M, y) - ROCK_RADIUS_M - FOOTPRINT_M
    assert clearance.min() > 0.0
    # Split: beside the rock, robots pass on both sides.
    beside = np.abs(x - ROCK_X_M) < 1.0
    left = int(((y > 0.0) & beside).any(axis=0).sum())
    right = int(((y < 0.0) & beside).any(axis=0).sum())
    assert left >= 4
    assert right >= 4
    assert left + right == xy.shape[1]
    # Rejoin: once the last robot is past the rock, the group closes up behind it again.
    past = int(np.argmax(x.min(axis=1) > ROCK_X_M + 1.0))
    assert past > 0
    spread_passing = float(y[past].std())
    assert spread_passing > 1.0
    assert (x[-1] > ROCK_X_M + 10.0).all()
    assert float(y[-1].std()) < 0.5 * spread_passing
    assert (np.abs(y[past:]) < HALF_WIDTH_M - FOOTPRINT_M).all()
    assert outputs.plot.stat().st_size > 0


def _team(**extra: object) -> Team:
    data: dict[str, object] = {
        "name": "t",
        "course": {"file": "corridor"},
        "groups": [{"name": "herd", "type": "diff_drive", "count": 4}],
        **extra,
    }
    return assemble(team_from_dict(data))


def _obstacle_terms(team: Team) -> list[ObstacleTerm]:
    return [term for term in team.navigation().terms if isinstance(term, ObstacleTerm)]


def test_the_team_files_obstacles_become_the_navigation_term() -> None:
    team = _team(
        obstacles=[
            {"shape": "polygon", "points_m": [[50, -1], [52, -1], [51, 1]]},
            {"shape": "circle", "name": "rock", "centre_m": [30, 0], "radius_m": 2},
            {
                "shape": "character",
                "radius_m": 0.8,
                "waypoints_m": [[70, 4], [70, -4]],
                "speed_m_s": 1.5,
            },
        ],
        avoidance={"influence_m": 2.5, "weight": 3.0, "lookahead_s": 0.5},
    )
    obstacles = team.obstacles
    assert obstacles.names == ("rock", "obstacle #1", "obstacle #3")  # circles, polygons, …
    assert obstacles.static.circles[0].radius_m == 2.0
    assert obstacles.characters[0].position_at(2.0).tolist() == pytest.approx([70.0, 1.0])
    (term,) = _obstacle_terms(team)
    assert term.obstacles is obstacles
    assert (term.parameters.influence_m, term.parameters.weight) == (2.5, 3.0)
    assert term.parameters.lookahead_s == 0.5


def test_the_term_is_always_built_unless_avoidance_is_off() -> None:
    # one group, no obstacles: still a term, for robots a fault may isolate later
    (alone,) = _obstacle_terms(_team())
    assert not alone.avoids_other_groups
    two_groups = [
        {"name": "a", "type": "diff_drive", "count": 2},
        {"name": "b", "type": "point_mass", "count": 2},
    ]
    (term,) = _obstacle_terms(_team(groups=two_groups))
    assert term.avoids_other_groups
    (quiet,) = _obstacle_terms(_team(groups=two_groups, avoidance={"avoid_other_groups": False}))
    assert not quiet.avoids_other_groups
    rock = [{"shape": "circle", "centre_m": [30, 0], "radius_m": 2}]
    assert _obstacle_terms(_team(obstacles=rock, avoidance={"weight": 0.0})) == []


@pytest.mark.parametrize("seed", [5, 3])
def test_the_shipped_split_and_rejoin_team_passes_its_pillar_without_contact(
    tmp_path: Path, seed: int
) -> None:
    # Before herd mates were kept out of contact, the squeeze between the pillar and the
    # group pressed mates together: 1 to 4 contacts a run (seed 3: 4).
    team = load_team(Path(__file__).parents[2] / "config" / "teams" / "split_rejoin.toml")
    outputs = run_team(team.model_copy(update={"seed": seed}), tmp_path / "run")
    metrics = json.loads(outputs.metrics.read_text())
    assert metrics["collisions"] == 0
    assert metrics["obstacle_penetrations"] == 0
    assert metrics["path_outside_fraction"] == 0.0
