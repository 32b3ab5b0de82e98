"""[herder] and [corral] in team files: parsed, checked, errors located, assembled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from herdsman.config import ConfigError, load_team
from herdsman.controller.navigation.flee import FleeTerm
from herdsman.controller.navigation.obstacle_shapes import MovingObstacle
from herdsman.controller.navigation.obstacles import ObstacleTerm
from herdsman.controller.navigation.pursuit import PursuingHerder
from herdsman.service.assembly import assemble

TEAM = """name = "t"
[course]
file = "corridor"
[[groups]]
name = "herd"
type = "diff_drive"
count = 4
"""

CORRAL = """
[corral]
points_m = [[80, -5], [90, -5], [90, 5], [80, 5]]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "team.toml"
    path.write_text(TEAM + text, encoding="utf-8")
    return path


def test_a_pursuing_herder_drives_to_the_corral_and_robots_flee_it(tmp_path: Path) -> None:
    team = assemble(load_team(_write(tmp_path, CORRAL + "[herder]\nname = 'dog'\n")))
    (dog,) = team.obstacles.characters
    assert isinstance(dog, PursuingHerder)
    assert team.obstacles.herder_names == ("dog",)
    assert dog.parameters.goal_xy_m == pytest.approx((85.0, 0.0))  # the corral's middle
    # Behind the robots' start: 2 m behind the hindmost, on their heading (+x here).
    start_x = team.setup.initial_position_world_m[:, 0]
    assert dog.start_xy_m[0] < start_x.min() - 1.5
    assert team.corral is not None
    assert team.corral.name == "corral"
    terms = team.navigation().terms
    flee = [term for term in terms if isinstance(term, FleeTerm)]
    assert len(flee) == 1
    assert flee[0].herders == (dog,)
    assert flee[0].parameters.flight_distance_m == 4.0
    # The flee term votes before avoidance, which then sees the herder where it is now.
    kinds = [type(term) for term in terms]
    assert kinds.index(FleeTerm) < kinds.index(ObstacleTerm)


def test_a_waypoint_herder_and_its_keys(tmp_path: Path) -> None:
    text = """
[herder]
policy = "waypoints"
waypoints_m = [[10, 3], [10, -3]]
loop = false
speed_m_s = 2.0
flight_distance_m = 6.0
flee_weight = 3.0
flee_speed_m_s = 1.0
"""
    team = assemble(load_team(_write(tmp_path, text)))
    (herder,) = team.obstacles.herders
    assert isinstance(herder, MovingObstacle)
    assert herder.name == "herder"
    assert not herder.loop
    assert herder.position_at(1.0).tolist() == pytest.approx([10.0, 1.0])
    flee = team.flee_parameters
    assert (flee.flight_distance_m, flee.weight, flee.flee_speed_m_s) == (6.0, 3.0, 1.0)


BAD = {
    "pursuit without a goal or corral": ("[herder]\n", "herder.goal_m", "[corral]"),
    "waypoints missing": ("[herder]\npolicy = 'waypoints'\n", "herder.waypoints_m", "required"),
    "a pursuit key on waypoints": (
        "[herder]\npolicy = 'waypoints'\nwaypoints_m = [[0, 0], [1, 0]]\ngoal_m = [1, 1]\n",
        "herder.goal_m",
        "only with policy = 'pursuit'",
    ),
    "a waypoint key on pursuit": (
        CORRAL + "[herder]\nloop = false\n",
        "herder.loop",
        "only with policy = 'waypoints'",
    ),
    "an unknown policy": (CORRAL + "[herder]\npolicy = 'chase'\n", "herder.policy", "pursuit"),
    "a negative flight distance": (
        CORRAL + "[herder]\nflight_distance_m = -1.0\n",
        "herder.flight_distance_m",
        "greater than 0",
    ),
    "a misspelt key": (CORRAL + "[herder]\nspeed = 1.0\n", "herder.speed", "speed_m_s"),
    "a bad goal": ("[herder]\ngoal_m = [1, 'x']\n", "herder.goal_m", "finite numbers"),
    "a repeated waypoint": (
        "[herder]\npolicy = 'waypoints'\nwaypoints_m = [[0, 0], [0, 0], [1, 0]]\n",
        "herder.waypoints_m[1]",
        "repeats",
    ),
    "a crossing corral": (
        "[corral]\npoints_m = [[0, 0], [1, 1], [0, 1], [1, 0]]\n",
        "corral.points_m[2]",
        "meets the edge",
    ),
    "a corral of two points": ("[corral]\npoints_m = [[0, 0], [1, 1]]\n", "corral.points_m", "3"),
    "a herder named like an obstacle": (
        CORRAL
        + "[herder]\nname = 'rock'\n"
        + "[[obstacles]]\nshape = 'circle'\nname = 'rock'\ncentre_m = [30, 0]\nradius_m = 1\n",
        "herder.name",
        "obstacle #1",
    ),
}


@pytest.mark.parametrize("case", list(BAD.values()), ids=list(BAD))
def test_a_bad_herder_or_corral_names_the_file_and_the_key(
    tmp_path: Path, case: tuple[str, str, str]
) -> None:
    text, key, fragment = case
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    matching = [problem for problem in caught.value.problems if problem.key == key]
    assert matching, caught.value.problems
    line = str(matching[0])
    assert line.startswith(f"{path}: ")
    assert fragment in line, line


def test_the_default_team_is_the_collie_scene() -> None:
    team = assemble(load_team(Path(__file__).parents[2] / "config" / "teams" / "default.toml"))
    (collie,) = team.obstacles.herders
    assert isinstance(collie, PursuingHerder)
    assert team.corral is not None
    assert np.ptp(team.corral.vertices_xy_m[:, 0]) == pytest.approx(15.0)
