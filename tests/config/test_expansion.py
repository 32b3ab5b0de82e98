"""Groups expand into named robots in file order, with their limit overrides applied."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from herdsman.config import (
    ConfigError,
    CourseConfig,
    GroupConfig,
    SpawnConfig,
    TeamConfig,
    load_team,
    shipped_robot_types,
    team_from_dict,
)


def _team(**overrides: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "t",
        "course": {"file": "oval"},
        "groups": [
            {"name": "scouts", "type": "diff_drive", "count": 3},
            {"name": "pucks", "type": "point_mass", "count": 2},
        ],
        "robots": [
            {"name": "lead", "type": "turtle", "start": {"x_m": 1.0, "y_m": -2.0}},
            {"name": "tail", "type": "point_mass"},
        ],
    }
    data.update(overrides)
    return data


def test_groups_expand_in_file_order_then_single_robots() -> None:
    robots = team_from_dict(_team()).resolved_robots()
    assert [robot.name for robot in robots] == [
        "scouts-00",
        "scouts-01",
        "scouts-02",
        "pucks-00",
        "pucks-01",
        "lead",
        "tail",
    ]
    assert [robot.group for robot in robots] == ["scouts"] * 3 + ["pucks"] * 2 + ["lead", "tail"]
    assert [robot.type_name for robot in robots][3:] == [
        "point_mass",
        "point_mass",
        "turtle",
        "point_mass",
    ]
    assert all(robot.backend == "sim" for robot in robots)
    lead = robots[5]
    assert lead.start is not None
    assert (lead.start.x_m, lead.start.y_m, lead.start.yaw_rad, lead.start.z_m) == (
        1.0,
        -2.0,
        0.0,
        0.0,
    )
    assert robots[0].start is None


@pytest.mark.parametrize(
    ("count", "first", "last"),
    [
        (1, "g-00", "g-00"),
        (10, "g-00", "g-09"),
        (11, "g-00", "g-10"),
        (100, "g-00", "g-99"),
        (101, "g-000", "g-100"),
        (1000, "g-000", "g-999"),
        (1001, "g-0000", "g-1000"),
    ],
)
def test_names_are_padded_to_the_width_of_count_minus_one(
    count: int, first: str, last: str
) -> None:
    group = GroupConfig(name="g", type="diff_drive", count=count)
    assert (group.robot_name(0), group.robot_name(count - 1)) == (first, last)
    team = team_from_dict(_team(groups=[{"name": "g", "type": "diff_drive", "count": count}]))
    names = [robot.name for robot in team.resolved_robots()]
    assert (names[0], names[count - 1]) == (first, last)


def test_limit_overrides_lower_the_type_limits_of_their_robots_only() -> None:
    data = _team()
    data["groups"][0]["limits"] = {"max_speed_m_s": 1.0, "max_accel_m_s2": 0.5}
    data["robots"][0]["limits"] = {"max_turn_rate_rad_s": 1.0}
    team = team_from_dict(data)
    robots = {robot.name: robot for robot in team.resolved_robots()}
    shipped = shipped_robot_types()
    scout = robots["scouts-01"].type
    assert (scout.max_speed_m_s, scout.max_accel_m_s2) == (1.0, 0.5)
    assert scout.max_turn_rate_rad_s == shipped["diff_drive"].max_turn_rate_rad_s
    assert scout.wheel_radius_m == shipped["diff_drive"].wheel_radius_m
    assert robots["lead"].type.max_turn_rate_rad_s == 1.0
    assert robots["lead"].type.max_speed_m_s == shipped["turtle"].max_speed_m_s
    assert robots["pucks-00"].type == shipped["point_mass"]
    assert team.types["diff_drive"] == shipped["diff_drive"]  # the table itself is untouched
    # robots of one group share one type instance
    assert robots["scouts-00"].type is robots["scouts-02"].type


def test_an_override_equal_to_the_type_limit_is_allowed() -> None:
    data = _team()
    data["groups"][0]["limits"] = {
        "max_speed_m_s": shipped_robot_types()["diff_drive"].max_speed_m_s
    }
    assert team_from_dict(data).robot_count == 7


def test_a_team_type_replaces_a_shipped_type_of_the_same_name() -> None:
    heavy = {
        "model": "point_mass",
        "radius_m": 0.5,
        "mass_kg": 50.0,
        "max_speed_m_s": 0.5,
        "max_accel_m_s2": 0.2,
        "max_turn_rate_rad_s": 1.0,
        "motor_time_constant_s": 0.2,
        "drive_effort_limit": 20.0,
    }
    team = team_from_dict(_team(types={"diff_drive": heavy, "heavy": heavy}))
    assert team.types["diff_drive"].model == "point_mass"
    assert team.types["heavy"].mass_kg == 50.0
    assert team.types["turtle"] == shipped_robot_types()["turtle"]
    scout = team.resolved_robots()[0]
    assert (scout.type_name, scout.type.model) == ("diff_drive", "point_mass")


def test_a_third_party_backends_options_are_passed_through_read_only() -> None:
    data = _team()
    data["groups"][0]["backend"] = "gazebo"
    data["groups"][0]["options"] = {"noise": {"speed": 0.1}, "port": "/dev/ttyUSB0"}
    robots = team_from_dict(data).resolved_robots()
    assert robots[0].options["noise"] == {"speed": 0.1}
    with pytest.raises(TypeError):
        robots[0].options["port"] = "elsewhere"  # type: ignore[index]
    assert robots[3].options == {}


@pytest.mark.parametrize(
    ("backend", "options", "problem"),
    [
        ("sim", {"velocity_noise_std_m_s": -0.1}, "options.velocity_noise_std_m_s"),
        ("sim", {"noise": 0.1}, "options.noise"),
        ("mujoco", {"solver_iterations": 0}, "options.solver_iterations"),
        ("mujoco", {"fall_tilt_rad": "steep"}, "options.fall_tilt_rad"),
        ("mujoco", {"parallel_models": 0}, "options.parallel_models"),
        ("mujoco", {"parallel_models": "many"}, "options.parallel_models"),
    ],
)
def test_a_shipped_backends_options_are_checked_when_the_file_loads(
    backend: str, options: dict[str, object], problem: str
) -> None:
    data = _team()
    data["groups"][0]["backend"] = backend
    data["groups"][0]["options"] = options
    with pytest.raises(ConfigError) as caught:
        team_from_dict(data)
    (found,) = caught.value.problems
    assert found.where.startswith("group ")
    assert found.key == problem


def test_a_shipped_backends_valid_options_load() -> None:
    data = _team()
    data["groups"][0]["options"] = {"velocity_noise_std_m_s": 0.02}
    robots = team_from_dict(data).resolved_robots()
    assert robots[0].options == {"velocity_noise_std_m_s": 0.02}


def test_a_group_of_100000_robots_resolves() -> None:
    team = team_from_dict(_team(groups=[{"name": "big", "type": "point_mass", "count": 100_000}]))
    robots = team.resolved_robots()
    assert len(robots) == team.robot_count == 100_002
    assert (robots[0].name, robots[99_999].name, robots[-1].name) == (
        "big-00000",
        "big-99999",
        "tail",
    )
    assert len({robot.name for robot in robots}) == len(robots)


def test_a_single_robot_may_use_a_name_a_group_does_not_expand_to() -> None:
    robots = [
        {"name": name, "type": "turtle"}
        for name in ("scouts-1", "scouts-003", "scouts-03", "scouts-x", "scout-00")
    ]
    team = team_from_dict(_team(robots=robots))
    assert team.robot_count == 10


def test_a_single_robot_may_not_take_a_group_name() -> None:
    with pytest.raises(ConfigError, match="is the name of group 'scouts'"):
        team_from_dict(_team(robots=[{"name": "scouts", "type": "turtle"}]))


def test_with_overrides_validates_and_keeps_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_text(
        'name = "t"\nduration_s = 30.0\nseed = 4\n[course]\nfile = "oval"\n'
        '[[groups]]\nname = "a"\ntype = "turtle"\ncount = 2\n',
        encoding="utf-8",
    )
    team = load_team(path)
    changed = team.with_overrides(duration_s=5.0, seed=11)
    assert (changed.duration_s, changed.seed) == (5.0, 11)
    assert changed.source_path == path
    assert changed.groups == team.groups
    assert team.with_overrides() == team
    assert team.with_overrides(seed=2).duration_s == 30.0
    with pytest.raises(ConfigError) as caught:
        team.with_overrides(duration_s=-1.0)
    assert str(caught.value) == f"{path}: key 'duration_s': must be greater than 0; got -1.0"
    with pytest.raises(ConfigError, match="key 'seed'"):
        team.with_overrides(seed=-3)
    with pytest.raises(ConfigError, match="key 'duration_s': must be a finite number"):
        team.with_overrides(duration_s=float("inf"))


def test_a_course_file_is_relative_to_the_team_file(tmp_path: Path) -> None:
    (tmp_path / "tracks").mkdir()
    (tmp_path / "tracks" / "loop.toml").write_text(
        "closed = true\nhalf_width_m = 3.0\npoints_m = [[0, 0], [10, 0, 1.5], [10, 10]]\n",
        encoding="utf-8",
    )
    (tmp_path / "team.toml").write_text(
        'name = "t"\n[course]\nfile = "tracks/loop.toml"\n'
        '[[groups]]\nname = "a"\ntype = "turtle"\ncount = 2\n',
        encoding="utf-8",
    )
    team = load_team(tmp_path / "team.toml")
    assert team.course.name == "loop"  # named after the file
    assert team.course.points_xyz_m() == [(0.0, 0.0, 0.0), (10.0, 0.0, 1.5), (10.0, 10.0, 0.0)]
    assert team.course.half_width_m == 3.0


def test_an_inline_course_takes_the_defaults() -> None:
    team = team_from_dict(_team(course={"points_m": [[0, 0], [50, 0]]}))
    assert team.course == CourseConfig(name="course", points_m=[(0.0, 0.0), (50.0, 0.0)])
    assert (team.course.closed, team.course.half_width_m) == (False, 5.0)


def test_defaults_of_the_optional_tables() -> None:
    team = team_from_dict(_team())
    assert (team.rates.navigation_hz, team.rates.control_hz) == (10.0, 100.0)
    assert (team.rates.telemetry_hz, team.rates.physics_step_s) == (10.0, 0.005)
    assert (team.navigation.nominal_speed_m_s, team.navigation.edge_margin_m) == (1.0, 1.0)
    assert (team.spawn.along_m, team.spawn.spacing_m, team.spawn.per_row) == (0.0, 2.0, None)
    assert (team.seed, team.duration_s, team.description) == (0, 60.0, "")
    assert team.source_path is None


def test_rates_may_be_any_integer_multiples() -> None:
    team = team_from_dict(
        _team(
            rates={
                "navigation_hz": 30.0,
                "control_hz": 990.0,
                "telemetry_hz": 33.0,
                "physics_step_s": 0.001,
            }
        )
    )
    assert team.rates.control_hz == 990.0
    team = team_from_dict(
        _team(rates={"navigation_hz": 0.1, "control_hz": 0.3, "telemetry_hz": 0.3})
    )
    assert team.rates.control_hz == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("half_width_m", "spacing_m", "expected"), [(5.0, 2.0, 5), (5.0, 1.5, 6), (0.5, 2.0, 1)]
)
def test_robots_per_row_fill_the_course_width(
    half_width_m: float, spacing_m: float, expected: int
) -> None:
    assert SpawnConfig(spacing_m=spacing_m).robots_per_row(half_width_m) == expected
    assert SpawnConfig(per_row=2).robots_per_row(half_width_m) == 2


def test_the_models_are_frozen() -> None:
    team = team_from_dict(_team())
    with pytest.raises(ValueError, match="frozen"):
        team.name = "other"  # type: ignore[misc]
    assert isinstance(team, TeamConfig)
