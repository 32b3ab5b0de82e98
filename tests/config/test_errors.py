"""Bad team files fail with one ConfigError that names the file, the place and the key."""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import pytest

from herdsman.config import (
    ConfigError,
    Problem,
    load_course,
    load_team,
    shipped_courses,
    shipped_robot_types,
    team_from_dict,
)

GROUP = """
[[groups]]
name = "scouts"
type = "diff_drive"
count = 3
"""

TEAM = 'name = "t"\n\n[course]\nfile = "oval"\n' + GROUP

INLINE_COURSE = 'name = "t"\n\n[course]\npoints_m = {points}\n' + GROUP

TEAM_TYPE = """
[types.x]
model = "diff_drive"
radius_m = 0.3
mass_kg = 10.0
max_speed_m_s = 2.0
max_accel_m_s2 = 1.0
max_turn_rate_rad_s = 2.0
motor_time_constant_s = 0.05
drive_effort_limit = 4.0
track_width_m = 0.4
"""


@dataclass(frozen=True)
class Bad:
    """A bad file, and what its error must say."""

    text: str
    where: str
    key: str
    fragments: tuple[str, ...]


BAD_FILES = {
    "wrong type": Bad(
        TEAM.replace("count = 3", 'count = "ten"'),
        "group 'scouts'",
        "count",
        ("must be an integer", "got 'ten' (string)"),
    ),
    "a string is not taken for a number": Bad(
        TEAM.replace("count = 3", 'count = "3"'), "group 'scouts'", "count", ("integer",)
    ),
    "a boolean is not a number": Bad(
        "duration_s = true\n" + TEAM,
        "",
        "duration_s",
        ("must be a number", "got true (boolean)"),
    ),
    "unknown key with suggestion": Bad(
        TEAM.replace("count = 3", 'count = 3\nbakend = "sim"'),
        "group 'scouts'",
        "bakend",
        ("unknown key 'bakend'", "did you mean 'backend'?", "allowed keys: name, type, count"),
    ),
    "unknown top-level key": Bad(
        'nmae = "x"\n' + TEAM, "", "nmae", ("unknown key", "did you mean 'name'?")
    ),
    "top-level key below a table header": Bad(
        TEAM + "duration_s = 5.0\n",
        "group 'scouts'",
        "duration_s",
        ("'duration_s' is a top-level key", "move it above the first [table] header"),
    ),
    "source_path cannot be set from the file": Bad(
        'source_path = "elsewhere.toml"\n' + TEAM, "", "source_path", ("unknown key",)
    ),
    "missing course": Bad(
        'name = "t"\n' + GROUP, "", "course", ("missing course", 'file = "', "points_m")
    ),
    "course file not found": Bad(
        TEAM.replace('file = "oval"', 'file = "tracks/nowhere.toml"'),
        "course",
        "file",
        (
            "no such file",
            "nowhere.toml",
            "shipped courses: " + ", ".join(sorted(shipped_courses())),
        ),
    ),
    "unknown shipped course": Bad(
        TEAM.replace('file = "oval"', 'file = "ovl"'),
        "course",
        "file",
        ("no shipped course 'ovl'", "did you mean 'oval'?"),
    ),
    "file and inline course mixed": Bad(
        TEAM.replace('file = "oval"', 'file = "oval"\nclosed = true'),
        "course",
        "file",
        ("either file", "not both", "closed"),
    ),
    "negative rate": Bad(
        TEAM + "[rates]\nnavigation_hz = -10.0\n",
        "rates",
        "navigation_hz",
        ("must be greater than 0", "got -10.0"),
    ),
    "control_hz not a multiple of navigation_hz": Bad(
        TEAM + "[rates]\ncontrol_hz = 25.0\n",
        "rates",
        "control_hz",
        ("must be an integer multiple of navigation_hz (10.0); got 25.0",),
    ),
    "physics step longer than the control period": Bad(
        TEAM + "[rates]\nphysics_step_s = 0.05\n",
        "rates",
        "physics_step_s",
        ("at most the control period", "0.01 s", "got 0.05"),
    ),
    "duplicate robot names": Bad(
        TEAM + '[[robots]]\nname = "scouts-01"\ntype = "point_mass"\n',
        "robot 'scouts-01'",
        "name",
        ("group 'scouts'", "scouts-00 … scouts-02"),
    ),
    "duplicate single robots": Bad(
        TEAM + '[[robots]]\nname = "a"\ntype = "turtle"\n[[robots]]\nname = "a"\ntype = "turtle"\n',
        "robot 'a'",
        "name",
        ("already the name of robot #1 (this is robot #2)",),
    ),
    "duplicate group names": Bad(
        TEAM + GROUP, "group 'scouts'", "name", ("already the name of group #1 (this is group #2)",)
    ),
    "unknown robot type": Bad(
        TEAM.replace('type = "diff_drive"', 'type = "turtel"'),
        "group 'scouts'",
        "type",
        (
            "unknown robot type 'turtel'",
            "did you mean 'turtle'?",
            "known types: " + ", ".join(sorted(shipped_robot_types())),
        ),
    ),
    "diff_drive type without wheel radius": Bad(
        TEAM.replace('type = "diff_drive"', 'type = "x"') + TEAM_TYPE,
        "type 'x'",
        "wheel_radius_m",
        ("required for model 'diff_drive'",),
    ),
    "point_mass type with wheels": Bad(
        TEAM.replace('type = "diff_drive"', 'type = "x"')
        + TEAM_TYPE.replace('"diff_drive"', '"point_mass"'),
        "type 'x'",
        "track_width_m",
        ("only for model 'diff_drive'",),
    ),
    "unknown model": Bad(
        TEAM + TEAM_TYPE.replace('"diff_drive"', '"tank"'),
        "type 'x'",
        "model",
        ("must be 'diff_drive', 'point_mass', 'hopper' or 'bicycle'", "got 'tank'"),
    ),
    "limit override above the type's": Bad(
        TEAM + "[groups.limits]\nmax_speed_m_s = 3.0\n",
        "group 'scouts'",
        "limits.max_speed_m_s",
        ("may only lower", "type 'diff_drive'", "max_speed_m_s = 2.0", "got 3.0"),
    ),
    "empty team": Bad(
        'name = "t"\n[course]\nfile = "oval"\n', "", "groups", ("[[groups]]", "[[robots]]")
    ),
    "non-finite course point": Bad(
        INLINE_COURSE.format(points="[[0, 0], [nan, 1], [2, 2]]"),
        "course",
        "points_m[1]",
        ("finite",),
    ),
    "infinite course point": Bad(
        INLINE_COURSE.format(points="[[0, 0], [1, inf], [2, 2]]"),
        "course",
        "points_m[1]",
        ("finite",),
    ),
    "duplicate course points": Bad(
        INLINE_COURSE.format(points="[[0, 0], [1, 1], [1, 1.0, 0.0], [2, 2]]"),
        "course",
        "points_m[2]",
        ("repeats the point before it",),
    ),
    "too few course points": Bad(
        INLINE_COURSE.format(points="[[0, 0]]"),
        "course",
        "points_m",
        ("at least 2 points", "got 1"),
    ),
    "course point of four coordinates": Bad(
        INLINE_COURSE.format(points="[[0, 0], [1, 2, 3, 4]]"),
        "course",
        "points_m[1]",
        ("[x, y] or [x, y, z]",),
    ),
    "bad group name": Bad(
        TEAM.replace('name = "scouts"', 'name = "my scouts"'),
        "group 'my scouts'",
        "name",
        ("letters, digits, '_' or '-'",),
    ),
    "group without a name": Bad(
        TEAM.replace('name = "scouts"\n', ""), "group #1", "name", ("required but missing",)
    ),
    "count too large": Bad(
        TEAM.replace("count = 3", "count = 1_000_001"),
        "group 'scouts'",
        "count",
        ("less than or equal to 1000000",),
    ),
    "groups written as a table": Bad(
        'name = "t"\n[course]\nfile = "oval"\n[groups]\nname = "a"\n',
        "",
        "groups",
        ("array of tables", "[[groups]]"),
    ),
    "robot start pose without x": Bad(
        TEAM + '[[robots]]\nname = "lead"\ntype = "turtle"\nstart = { y_m = 1.0 }\n',
        "robot 'lead'",
        "start.x_m",
        ("required but missing",),
    ),
    "spawn rows wider than the course": Bad(
        TEAM + "[spawn]\nper_row = 9\n",
        "spawn",
        "per_row",
        ("must be at most 5", "got 9"),
    ),
    "edge margin wider than the course": Bad(
        TEAM + "[navigation]\nedge_margin_m = 5.0\n",
        "navigation",
        "edge_margin_m",
        ("less than the course's half_width_m (5.0)",),
    ),
    "invalid type name": Bad(
        TEAM + TEAM_TYPE.replace("[types.x]", '[types."x y"]') + "wheel_radius_m = 0.1\n",
        "type 'x y'",
        "",
        ("letters, digits",),
    ),
}


def _line_with(err: ConfigError, *needles: str) -> str | None:
    for line in str(err).splitlines():
        if all(needle in line for needle in needles):
            return line
    return None


@pytest.mark.parametrize("case", list(BAD_FILES.values()), ids=list(BAD_FILES))
def test_a_bad_file_names_the_file_the_place_and_the_key(tmp_path: Path, case: Bad) -> None:
    path = tmp_path / "team.toml"
    path.write_text(case.text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    err = caught.value
    located = [f"{case.where}: " if case.where else f"{path}: "]
    if case.key:
        located.append(f"key '{case.key}'")
    line = _line_with(err, str(path), *located, *case.fragments)
    assert line is not None, str(err)
    assert any(
        problem.where == case.where and problem.key == case.key for problem in err.problems
    ), err.problems
    assert "pydantic" not in str(err)
    assert "Traceback" not in str(err)


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ('name = "t"\ncount = \n', "line 2, column 9"),
        ('name = "t"\n[course\n', "line 2, column 8"),
        ('name = "t"\nname = "u"\n', "line 2, column"),
        ('name = "t', "line 1, column 10"),
    ],
)
def test_a_toml_syntax_error_gives_line_and_column(tmp_path: Path, text: str, where: str) -> None:
    path = tmp_path / "team.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: {where}")
    assert "invalid TOML: " in message
    assert caught.value.key == ""


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    assert str(caught.value) == f"{path}: no such file"
    assert caught.value.path == path


def test_a_folder_is_not_a_team_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is a folder"):
        load_team(tmp_path)


def test_text_that_is_not_utf8_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_team(path)


def test_deeply_nested_arrays_are_an_error_not_a_crash(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=str(path)):
        load_team(path)


def test_every_problem_is_reported_at_once(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_text(
        "duration_s = -1\n"
        + TEAM.replace("count = 3", "count = 0")
        + "[groups.limits]\nmax_speedd_m_s = 1.0\n",
        encoding="utf-8",
    )
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    err = caught.value
    keys = {(problem.where, problem.key) for problem in err.problems}
    assert keys == {
        ("", "duration_s"),
        ("group 'scouts'", "count"),
        ("group 'scouts'", "limits.max_speedd_m_s"),
    }
    assert len(str(err).splitlines()) == 3
    assert all(line.startswith(f"{path}: ") for line in str(err).splitlines())
    assert (err.path, err.where, err.key) == (path, "", "duration_s")


def test_errors_in_a_course_file_name_the_course_file(tmp_path: Path) -> None:
    course = tmp_path / "courses" / "track.toml"
    course.parent.mkdir()
    course.write_text("closed = true\npoints_m = [[0, 0], [1, 0]]\n", encoding="utf-8")
    team = tmp_path / "team.toml"
    team.write_text(TEAM.replace('"oval"', '"courses/track.toml"'), encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_team(team)
    assert str(caught.value) == (
        f"{course}: key 'points_m': a closed course needs at least 3 points; got 2"
    )


def test_load_course_reports_unknown_names_and_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no shipped course 'moon'; shipped courses: "):
        load_course("moon")
    with pytest.raises(ConfigError, match="no such file"):
        load_course(tmp_path / "moon.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("points_m = [[0, 0], [1, 0]]\nwidth = 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"key 'width': unknown key 'width'; allowed keys: "):
        load_course(bad)


def test_a_team_from_a_dict_is_checked_like_a_file() -> None:
    with pytest.raises(ConfigError) as caught:
        team_from_dict({"name": "t", "course": {"file": "oval"}, "groups": [{"name": "a"}]})
    assert {problem.key for problem in caught.value.problems} == {"type", "count"}
    assert str(caught.value).startswith("<team>: group 'a': ")


def test_config_error_formats_its_parts() -> None:
    assert str(ConfigError("t.toml", "no such file")) == "t.toml: no such file"
    err = ConfigError.single(Path("t.toml"), "group 'a'", "backend", "unknown backend 'x'")
    assert str(err) == "t.toml: group 'a': key 'backend': unknown backend 'x'"
    assert (err.where, err.key, err.message) == ("group 'a'", "backend", "unknown backend 'x'")
    assert str(ConfigError("t.toml", "bad", key="seed")) == "t.toml: key 'seed': bad"
    with pytest.raises(ValueError, match="needs a message"):
        ConfigError("t.toml")


def test_config_error_survives_pickling() -> None:
    problems = [
        Problem(path=Path("a.toml"), where="rates", key="control_hz", message="bad"),
        Problem(path=Path("a.toml"), message="worse"),
    ]
    err = ConfigError(problems=problems)
    copy = pickle.loads(pickle.dumps(err))
    assert isinstance(copy, ConfigError)
    assert copy.problems == problems
    assert str(copy) == str(err) == "a.toml: rates: key 'control_hz': bad\na.toml: worse"


def test_a_fault_for_a_robot_that_does_not_exist_names_the_fault(tmp_path: Path) -> None:
    team = tmp_path / "faults.toml"
    team.write_text(
        'name = "f"\ncourse = { file = "oval" }\n'
        '[[groups]]\nname = "herd"\ntype = "diff_drive"\ncount = 3\n'
        '[[faults]]\nrobot = "herd-02"\nat_s = 1.0\n'
        '[[faults]]\nrobot = "herd-07"\nat_s = 2.0\nreason = "wheel jammed"\n'
    )
    with pytest.raises(ConfigError) as caught:
        load_team(team)
    message = str(caught.value)
    assert "fault #2" in message
    assert "key 'robot'" in message
    assert "herd-07" in message
    assert "fault #1" not in message


def test_scheduled_faults_load(tmp_path: Path) -> None:
    team = tmp_path / "faults.toml"
    team.write_text(
        'name = "f"\ncourse = { file = "oval" }\n'
        '[[groups]]\nname = "herd"\ntype = "diff_drive"\ncount = 3\n'
        '[[faults]]\nrobot = "herd-01"\nat_s = 1.5\nreason = "wheel jammed"\n'
    )
    loaded = load_team(team)
    assert [(f.robot, f.at_s, f.reason) for f in loaded.faults] == [
        ("herd-01", 1.5, "wheel jammed")
    ]
