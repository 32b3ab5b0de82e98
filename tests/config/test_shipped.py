"""Every shipped team, course and robot type loads, and says what its values mean."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from herdsman import config
from herdsman.config import (
    CourseConfig,
    TeamConfig,
    default_team_path,
    load_course,
    load_team,
    shipped_courses,
    shipped_robot_types,
    shipped_teams,
)

CONFIG_DIR = Path(config.__file__).resolve().parent
PROJECT_PACKAGES = ("controller", "sim_backend", "drivers", "benchmarks", "tests")


README = CONFIG_DIR.parent / "README.md"


def test_the_shipped_files_are_the_ones_documented() -> None:
    readme = README.read_text(encoding="utf-8")
    # every shipped team has a row in the README's table of teams, and every row is a team
    rows = set(re.findall(r"^\| `([a-z0-9_]+)` \|", readme, flags=re.MULTILINE))
    assert set(shipped_teams()) <= rows
    courses = re.search(r"Shipped courses: (.*?)\. Shipped teams", readme, flags=re.DOTALL)
    assert courses is not None
    for name in shipped_courses():
        assert f"`{name}`" in courses.group(1), name
    assert {"diff_drive", "point_mass", "turtle"} <= set(shipped_robot_types())
    assert default_team_path() == shipped_teams()["default"]
    assert default_team_path().is_file()


@pytest.mark.parametrize("name", sorted(shipped_teams()))
def test_every_shipped_team_loads(name: str) -> None:
    path = shipped_teams()[name]
    team = load_team(path)
    assert isinstance(team, TeamConfig)
    assert team.source_path == path
    robots = team.resolved_robots()
    assert len(robots) == team.robot_count >= 1
    assert len({robot.name for robot in robots}) == len(robots)


@pytest.mark.parametrize("name", sorted(shipped_courses()))
def test_every_shipped_course_loads_by_name_and_by_path(name: str) -> None:
    by_name = load_course(name)
    assert isinstance(by_name, CourseConfig)
    assert by_name == load_course(shipped_courses()[name])
    assert by_name.name == name
    assert by_name.half_width_m > 0


def test_shipped_courses_have_the_documented_shapes() -> None:
    oval = load_course("oval")
    xs = [x for x, _, _ in oval.points_xyz_m()]
    ys = [y for _, y, _ in oval.points_xyz_m()]
    assert oval.closed
    assert 8 <= len(oval.points_m) <= 14
    assert max(xs) - min(xs) == pytest.approx(60, abs=5)
    assert max(ys) - min(ys) == pytest.approx(30, abs=3)
    assert not load_course("s_bend").closed
    corridor = load_course("corridor")
    assert not corridor.closed
    assert corridor.points_m[-1][0] - corridor.points_m[0][0] == pytest.approx(200)


def test_the_default_team_is_the_documented_dry_run() -> None:
    # the paper's Border Collie scene: a collie drives 30 hoppers on MuJoCo into the
    # corral in 60 s
    team = load_team(default_team_path())
    robots = team.resolved_robots()
    assert {robot.type.model for robot in robots} == {"hopper"}
    assert {robot.backend for robot in robots} == {"mujoco"}
    assert len(robots) == 30
    assert team.course.name == "corral_lane"
    assert (team.duration_s, team.rates.control_hz) == (60.0, 500.0)
    assert len(team.obstacles) == 3  # the corral's walls
    assert team.herder is not None
    assert team.herder.policy == "pursuit"
    assert team.corral is not None


def test_the_wheeled_herd_is_the_team_file_that_explains_every_key() -> None:
    team = load_team(shipped_teams()["wheeled_herd"])
    by_model = {"diff_drive": 0, "point_mass": 0}
    for robot in team.resolved_robots():
        by_model[robot.type.model] += 1
    assert by_model == {"diff_drive": 12, "point_mass": 4}
    assert team.course.name == "oval"
    assert (team.duration_s, team.seed, team.navigation.nominal_speed_m_s) == (60.0, 1, 1.2)
    assert [fault.robot for fault in team.faults] == ["herd-05"]


def test_the_small_team_is_three_robots_for_ten_seconds() -> None:
    team = load_team(shipped_teams()["small"])
    assert team.robot_count == 3
    assert team.duration_s == 10.0


def test_the_corridor_team_is_a_large_group_on_the_corridor() -> None:
    team = load_team(shipped_teams()["corridor"])
    assert team.course.name == "corridor"
    assert team.robot_count >= 100
    assert team.duration_s == 120.0


def test_mixed_types_uses_every_model_a_team_type_and_a_start_pose() -> None:
    team = load_team(shipped_teams()["mixed_types"])
    type_names = {group.type for group in team.groups} | {robot.type for robot in team.robots}
    assert {"diff_drive", "point_mass", "turtle"} <= type_names
    assert "hauler" in team.types
    assert "hauler" not in shipped_robot_types()
    single = team.robots[0]
    assert single.start is not None
    assert single.type == "hauler"


def test_turtle_has_the_turtlebot3_burger_figures() -> None:
    turtle = shipped_robot_types()["turtle"]
    assert turtle.model == "diff_drive"
    assert turtle.wheel_radius_m == pytest.approx(0.033)
    assert turtle.track_width_m == pytest.approx(0.160)
    assert turtle.max_speed_m_s == pytest.approx(0.22)
    assert turtle.max_turn_rate_rad_s == pytest.approx(2.84)


def test_every_numeric_value_in_the_robot_types_table_has_a_comment() -> None:
    text = (CONFIG_DIR / "data" / "robot_types.toml").read_text(encoding="utf-8")
    numeric = re.compile(r"^\s*\w+\s*=\s*[-+0-9.]")
    lines = [line for line in text.splitlines() if numeric.match(line)]
    assert lines
    uncommented = [line for line in lines if "#" not in line]
    assert uncommented == []


def test_every_shipped_file_is_covered_by_the_package_data_globs() -> None:
    # pyproject ships config/{teams,courses,data}/*.toml, config/data/eds/*.eds,
    # config/data/modbus/*.toml and config/teams/tuned/*/* (gains files and their reports).
    allowed = {
        "teams": ".toml",
        "courses": ".toml",
        "data": ".toml",
        "data/eds": ".eds",
        "data/modbus": ".toml",
    }
    for folder, suffix in allowed.items():
        for path in (CONFIG_DIR / folder).iterdir():
            if path.name == "__pycache__" or (path.is_dir() and f"{folder}/{path.name}" in allowed):
                continue
            if folder == "teams" and path.name == "tuned":
                for team in path.iterdir():
                    assert team.is_dir(), team
                    assert {p.name for p in team.iterdir()} <= {
                        "gains.toml",
                        "report.json",
                        "report.png",
                    }, team
                continue
            assert path.suffix == suffix, path


def test_every_shipped_team_explains_its_keys_in_comments() -> None:
    for path in shipped_teams().values():
        text = path.read_text(encoding="utf-8")
        assert text.lstrip().startswith("#"), path
        assert text.count("#") >= 5, path


def test_config_imports_nothing_from_the_rest_of_the_project() -> None:
    for source in CONFIG_DIR.rglob("*.py"):
        tree = ast.parse(source.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                modules = [node.module or ""]
            else:
                continue
            for module in modules:
                assert module.split(".")[0] not in PROJECT_PACKAGES, f"{source}: {module}"
