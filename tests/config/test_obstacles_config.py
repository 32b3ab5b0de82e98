"""[[obstacles]] and [avoidance] in team files: parsed, checked, and errors located."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.config import ConfigError, TeamConfig, load_team, team_from_dict
from herdsman.config.schema import (
    MAX_OBSTACLE_POINTS,
    AvoidanceConfig,
    CharacterConfig,
    CircleObstacleConfig,
    PolygonObstacleConfig,
)
from herdsman.service.assembly import AssemblyError, assemble

TEAM = """name = "t"
[course]
file = "corridor"
[[groups]]
name = "herd"
type = "diff_drive"
count = 3
"""

ROCK = """
[[obstacles]]
shape = "circle"
name = "rock"
centre_m = [30.0, 0.5]
radius_m = 2.0
"""

WALL = """
[[obstacles]]
shape = "polygon"
points_m = [[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]
"""

WALKER = """
[[obstacles]]
shape = "character"
name = "walker"
radius_m = 0.8
waypoints_m = [[70, 4], [70, -4]]
speed_m_s = 1.5
"""


def _load(tmp_path: Path, text: str) -> TeamConfig:
    path = tmp_path / "team.toml"
    path.write_text(text, encoding="utf-8")
    return load_team(path)


def test_every_shape_is_read_with_its_defaults(tmp_path: Path) -> None:
    team = _load(tmp_path, TEAM + ROCK + WALL + WALKER)
    rock, wall, walker = team.obstacles
    assert isinstance(rock, CircleObstacleConfig)
    assert (rock.name, rock.centre_m, rock.radius_m) == ("rock", (30.0, 0.5), 2.0)
    assert isinstance(wall, PolygonObstacleConfig)
    assert wall.name is None
    assert wall.points_m[2] == (54.0, 2.0)
    assert isinstance(walker, CharacterConfig)
    assert walker.loop is True
    assert walker.waypoints_m == [(70.0, 4.0), (70.0, -4.0)]
    assert team.avoidance == AvoidanceConfig()
    assert (team.avoidance.influence_m, team.avoidance.weight) == (1.5, 2.0)
    assert (team.avoidance.lookahead_s, team.avoidance.avoid_other_groups) == (1.0, True)


def test_avoidance_parameters_are_read(tmp_path: Path) -> None:
    text = TEAM + (
        "[avoidance]\ninfluence_m = 2.5\nweight = 3\nlookahead_s = 0.5\n"
        "avoid_other_groups = false\n"
    )
    avoidance = _load(tmp_path, text).avoidance
    assert (avoidance.influence_m, avoidance.weight, avoidance.lookahead_s) == (2.5, 3.0, 0.5)
    assert avoidance.avoid_other_groups is False


def test_a_team_without_obstacles_has_none() -> None:
    team = team_from_dict(
        {
            "name": "t",
            "course": {"file": "oval"},
            "groups": [{"name": "a", "type": "turtle", "count": 1}],
        }
    )
    assert team.obstacles == []


def test_overrides_keep_the_obstacles(tmp_path: Path) -> None:
    team = _load(tmp_path, TEAM + ROCK + WALKER)
    copy = team.with_overrides(seed=9, duration_s=5.0)
    assert copy.obstacles == team.obstacles
    assert copy.seed == 9


def test_a_concave_polygon_in_either_winding_is_valid(tmp_path: Path) -> None:
    clockwise = WALL.replace(
        "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]",
        "[[50, -1], [53, -1], [53, 2], [54, 2], [54, -2], [50, -2]]",
    )
    assert len(_load(tmp_path, TEAM + clockwise).obstacles) == 1


def test_a_looping_track_may_come_back_to_its_start(tmp_path: Path) -> None:
    text = TEAM + WALKER.replace("[[70, 4], [70, -4]]", "[[70, 4], [70, -4], [70, 4]]")
    (walker,) = _load(tmp_path, text).obstacles
    assert isinstance(walker, CharacterConfig)
    assert len(walker.waypoints_m) == 3


@dataclass(frozen=True)
class Bad:
    """A bad [[obstacles]] file, and what its error must say."""

    text: str
    where: str
    key: str
    fragments: tuple[str, ...]


BAD = {
    "unknown shape": Bad(
        ROCK.replace('"circle"', '"cirle"'),
        "obstacle 'rock'",
        "shape",
        (
            "must be 'circle' (centre_m, radius_m), 'polygon' (points_m) or 'character'",
            "got 'cirle'",
            "did you mean 'circle'?",
        ),
    ),
    "shape not a string": Bad(
        ROCK.replace('"circle"', "3"), "obstacle 'rock'", "shape", ("got 3",)
    ),
    "missing shape": Bad(
        ROCK.replace('shape = "circle"\n', ""),
        "obstacle 'rock'",
        "shape",
        ("required but missing", "'circle' (centre_m, radius_m)"),
    ),
    "unknown key with the shape's keys": Bad(
        ROCK.replace("radius_m", "radius"),
        "obstacle 'rock'",
        "radius",
        (
            "unknown key 'radius'",
            "did you mean 'radius_m'?",
            "allowed keys: shape, name, centre_m, radius_m",
        ),
    ),
    "missing key with its description": Bad(
        ROCK.replace("radius_m = 2.0\n", ""),
        "obstacle 'rock'",
        "radius_m",
        ("required but missing; radius in metres",),
    ),
    "negative radius": Bad(
        ROCK.replace("2.0", "-2.0"), "obstacle 'rock'", "radius_m", ("greater than 0", "-2.0")
    ),
    "centre not a point": Bad(
        ROCK.replace("[30.0, 0.5]", "[30.0, 0.5, 1.0]"),
        "obstacle 'rock'",
        "centre_m",
        ("must be a point [x, y] in metres", "[30.0, 0.5, 1.0]"),
    ),
    "centre not finite": Bad(
        ROCK.replace("[30.0, 0.5]", "[nan, 0.5]"),
        "obstacle 'rock'",
        "centre_m",
        ("finite numbers",),
    ),
    "an unnamed obstacle is numbered": Bad(
        WALL.replace("[54, 2], [53, 2]", "[54, 2], [53, 'x']"),
        "obstacle #1",
        "points_m[3]",
        ("finite numbers in metres", "[53, 'x']"),
    ),
    "the second obstacle is #2": Bad(
        ROCK
        + WALL.replace(
            "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]", "[[0, 0], [1, 0]]"
        ),
        "obstacle #2",
        "points_m",
        ("a polygon needs at least 3 points; got 2",),
    ),
    "polygon on a line": Bad(
        WALL.replace(
            "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]", "[[0, 0], [1, 1], [3, 3]]"
        ),
        "obstacle #1",
        "points_m",
        ("encloses no area",),
    ),
    "self-crossing polygon": Bad(
        WALL.replace(
            "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]",
            "[[0, 0], [2, 2], [2, 0], [0, 2]]",
        ),
        "obstacle #1",
        "points_m[2]",
        (
            "the edge from points_m[2] to points_m[3] meets the edge from points_m[0] to "
            "points_m[1]",
        ),
    ),
    "polygon touching itself at a corner": Bad(
        WALL.replace(
            "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]",
            "[[0, 0], [4, 0], [2, 2], [3, 3], [1, 3], [2, 2]]",
        ),
        "obstacle #1",
        "points_m[4]",
        ("the edge from points_m[4] to points_m[5] meets the edge from points_m[1]",),
    ),
    "polygon folding back on itself": Bad(
        WALL.replace(
            "[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]",
            "[[0, 0], [4, 0], [2, 0], [2, 2]]",
        ),
        "obstacle #1",
        "points_m[1]",
        ("meets the edge",),
    ),
    "polygon repeating its first point": Bad(
        WALL.replace("[50, -1]]", "[50, -1], [50, -2]]"),
        "obstacle #1",
        "points_m[6]",
        ("repeats the first point", "drop the last point"),
    ),
    "polygon repeating a point": Bad(
        WALL.replace("[54, 2], [53, 2]", "[54, 2], [54, 2], [53, 2]"),
        "obstacle #1",
        "points_m[3]",
        ("repeats the point before it",),
    ),
    "character with one waypoint": Bad(
        WALKER.replace("[[70, 4], [70, -4]]", "[[70, 4]]"),
        "obstacle 'walker'",
        "waypoints_m",
        ("at least 2 waypoints; got 1",),
    ),
    "character without a speed": Bad(
        WALKER.replace("speed_m_s = 1.5\n", ""),
        "obstacle 'walker'",
        "speed_m_s",
        ("required but missing; speed along the waypoints in m/s",),
    ),
    "character loop not a boolean": Bad(
        WALKER + 'loop = "yes"\n',
        "obstacle 'walker'",
        "loop",
        ("true or false", "'yes'"),
    ),
    "points not an array": Bad(
        WALL.replace("[[50, -2], [54, -2], [54, 2], [53, 2], [53, -1], [50, -1]]", '"square"'),
        "obstacle #1",
        "points_m",
        ("must be an array of points [x, y] in metres", "'square' (string)"),
    ),
    "duplicate names": Bad(
        ROCK + ROCK.replace("30.0", "40.0"),
        "obstacle 'rock'",
        "name",
        ("already the name of obstacle #1 (this is obstacle #2)",),
    ),
    "a top-level key below [[obstacles]]": Bad(
        ROCK + "seed = 3\n",
        "obstacle 'rock'",
        "seed",
        ("'seed' is a top-level key", "move it above the first [table] header"),
    ),
    "obstacles written as a table": Bad(
        '[obstacles]\nshape = "circle"\n',
        "",
        "obstacles",
        ("must be an array of tables, each written [[obstacles]]",),
    ),
    "avoidance influence not positive": Bad(
        "[avoidance]\ninfluence_m = 0.0\n", "avoidance", "influence_m", ("greater than 0",)
    ),
    "avoidance unknown key": Bad(
        "[avoidance]\nwieght = 1.0\n",
        "avoidance",
        "wieght",
        (
            "did you mean 'weight'?",
            "allowed keys: influence_m, weight, lookahead_s, avoid_other_groups",
        ),
    ),
}


@pytest.mark.parametrize("case", list(BAD.values()), ids=list(BAD))
def test_a_bad_obstacle_names_the_file_the_obstacle_and_the_key(tmp_path: Path, case: Bad) -> None:
    path = tmp_path / "team.toml"
    path.write_text(TEAM + case.text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    err = caught.value
    matching = [
        problem
        for problem in err.problems
        if problem.where == case.where and problem.key == case.key
    ]
    assert matching, err.problems
    line = str(matching[0])
    assert line.startswith(f"{path}: ")
    for fragment in case.fragments:
        assert fragment in line, line
    assert "pydantic" not in str(err)
    assert "union" not in str(err).lower()


def test_an_obstacle_that_is_not_a_table_is_located_without_a_key() -> None:
    data = {
        "name": "t",
        "course": {"file": "oval"},
        "groups": [{"name": "a", "type": "turtle", "count": 1}],
        "obstacles": [{"shape": "circle", "centre_m": [0, 0], "radius_m": 1}, 7],
    }
    with pytest.raises(ConfigError) as caught:
        team_from_dict(data)
    (problem,) = caught.value.problems
    assert (problem.where, problem.key) == ("obstacle #2", "")
    assert "must be a table; got 7 (integer)" in problem.message


def test_every_problem_in_every_obstacle_is_reported_at_once(tmp_path: Path) -> None:
    text = (
        TEAM
        + ROCK.replace("2.0", "-1.0")
        + WALKER.replace("1.5", "0")
        + ROCK.replace('"rock"', '"stone"').replace('"circle"', '"square"')
    )
    with pytest.raises(ConfigError) as caught:
        _load(tmp_path, text)
    located = {(problem.where, problem.key) for problem in caught.value.problems}
    assert located == {
        ("obstacle 'rock'", "radius_m"),
        ("obstacle 'walker'", "speed_m_s"),
        ("obstacle 'stone'", "shape"),
    }


def test_too_many_points_are_refused(tmp_path: Path) -> None:
    points = ", ".join(f"[{k}, {k * k}]" for k in range(MAX_OBSTACLE_POINTS + 1))
    text = TEAM + f'[[obstacles]]\nshape = "polygon"\npoints_m = [{points}]\n'
    with pytest.raises(ConfigError, match=f"at most {MAX_OBSTACLE_POINTS} points"):
        _load(tmp_path, text)


_value = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-1e3, 1e3), max_size=3),
    st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3), max_size=8),
    st.lists(st.lists(st.integers(-3, 3), min_size=2, max_size=2), max_size=8),
)
_keys = st.sampled_from(
    ["shape", "name", "centre_m", "radius_m", "points_m", "waypoints_m", "speed_m_s", "loop", "x"]
)
_obstacle = st.dictionaries(_keys, _value, max_size=6) | st.fixed_dictionaries(
    {
        "shape": st.sampled_from(["circle", "polygon", "character", "blob"]),
        "points_m": st.lists(st.lists(st.integers(-3, 3), min_size=2, max_size=2), max_size=7),
        "waypoints_m": st.lists(st.lists(st.integers(-3, 3), min_size=2, max_size=2), max_size=4),
    }
)


@settings(max_examples=200, deadline=None)
@given(st.lists(_obstacle | _value, max_size=4) | _value)
def test_any_obstacles_give_a_team_or_a_config_error(obstacles: object) -> None:
    data = {
        "name": "t",
        "course": {"file": "oval"},
        "groups": [{"name": "a", "type": "turtle", "count": 1}],
        "obstacles": obstacles,
    }
    try:
        team = team_from_dict(data)
    except ConfigError:
        return  # the one error a bad file may cause
    try:
        built = assemble(team)
    except AssemblyError:
        return
    assert built.obstacles.n_obstacles == len(team.obstacles)
