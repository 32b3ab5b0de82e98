"""Whatever a file holds, loading it returns a team or raises ConfigError, nothing else."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from herdsman.config import (
    ConfigError,
    CourseConfig,
    GroupConfig,
    LimitsOverride,
    NavigationConfig,
    RatesConfig,
    RobotConfig,
    RobotTypeConfig,
    SpawnConfig,
    StartPose,
    TeamConfig,
    load_team,
)
from tests.config.toml_writer import dumps

FUZZ = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

MODELS: tuple[type[BaseModel], ...] = (
    TeamConfig,
    RatesConfig,
    CourseConfig,
    NavigationConfig,
    SpawnConfig,
    RobotTypeConfig,
    GroupConfig,
    RobotConfig,
    LimitsOverride,
    StartPose,
)
SCHEMA_KEYS = sorted({key for model in MODELS for key in model.model_fields} | {"file"})
WORDS = ["oval", "s_bend", "corridor", "nowhere.toml", "diff_drive", "point_mass", "turtle", ""]

keys = st.sampled_from(SCHEMA_KEYS) | st.text(max_size=12)
scalars = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.sampled_from([0, 1, -1, 3, 10, 100, 1_000_000, 1_000_001])
    | st.floats()
    | st.sampled_from([0.0, -0.0, 1e-9, 0.005, 0.5, 2.0, 25.0, 1e300, math.inf, math.nan])
    | st.text(max_size=20)
    | st.sampled_from(WORDS)
    | st.dates()
    | st.times()
)
values = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(keys, children, max_size=4),
    max_leaves=12,
)
documents = st.dictionaries(keys, values, max_size=8)

VALID_TEAM: dict[str, Any] = {
    "name": "fuzz",
    "seed": 2,
    "duration_s": 10.0,
    "rates": {"navigation_hz": 10.0, "control_hz": 100.0, "telemetry_hz": 5.0},
    "course": {"closed": True, "points_m": [[0, 0], [20, 0], [20, 10, 1.0], [0, 10]]},
    "navigation": {"nominal_speed_m_s": 1.0, "edge_margin_m": 0.5},
    "spawn": {"along_m": 4.0, "spacing_m": 2.0, "per_row": 3},
    "types": {
        "cart": {
            "model": "diff_drive",
            "radius_m": 0.4,
            "mass_kg": 20.0,
            "max_speed_m_s": 1.0,
            "max_accel_m_s2": 0.5,
            "max_turn_rate_rad_s": 1.0,
            "motor_time_constant_s": 0.1,
            "drive_effort_limit": 8.0,
            "wheel_radius_m": 0.1,
            "track_width_m": 0.5,
        }
    },
    "groups": [
        {"name": "a", "type": "diff_drive", "count": 3, "limits": {"max_speed_m_s": 1.0}},
        {"name": "b", "type": "point_mass", "count": 2, "options": {"velocity_noise_std_m_s": 0.1}},
    ],
    "robots": [
        {"name": "lead", "type": "cart", "start": {"x_m": 1.0, "y_m": 0.0, "yaw_rad": 0.1}},
        {"name": "a-99", "type": "turtle"},
    ],
}


def _check_error(err: ConfigError, path: Path) -> None:
    text = str(err)
    assert err.problems
    lines = text.splitlines()
    # one problem a line, each naming its file (the team, or a course file beside it)
    assert len(lines) == len(err.problems)
    for line in lines:
        assert line.startswith(str(path.parent)), line
    assert "pydantic" not in text
    assert "For further information" not in text


def _check_outcome(path: Path) -> None:
    try:
        team = load_team(path)
    except ConfigError as err:
        _check_error(err, path)
        return
    assert isinstance(team, TeamConfig)
    if team.robot_count <= 10_000:
        names = [robot.name for robot in team.resolved_robots()]
        assert len(set(names)) == len(names) == team.robot_count


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz") / "team.toml"


def test_the_valid_team_of_the_fuzz_tests_is_valid(scratch: Path) -> None:
    scratch.write_text(dumps(VALID_TEAM), encoding="utf-8")
    assert load_team(scratch).robot_count == 7


@FUZZ
@given(text=st.text(max_size=200))
def test_random_text_raises_only_config_error(scratch: Path, text: str) -> None:
    scratch.write_text(text, encoding="utf-8")
    _check_outcome(scratch)


@FUZZ
@given(raw=st.binary(max_size=100))
def test_random_bytes_raise_only_config_error(scratch: Path, raw: bytes) -> None:
    scratch.write_bytes(raw)
    _check_outcome(scratch)


@FUZZ
@given(document=documents)
def test_random_structures_raise_only_config_error(scratch: Path, document: dict[str, Any]) -> None:
    scratch.write_text(dumps(document), encoding="utf-8")
    _check_outcome(scratch)


@st.composite
def mutated_teams(draw: st.DrawFn) -> dict[str, Any]:
    """The valid team with a few random replacements, deletions and additions."""
    team = copy.deepcopy(VALID_TEAM)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        node: Any = team
        while True:
            children = list(node.items()) if isinstance(node, dict) else list(enumerate(node))
            containers = [(key, child) for key, child in children if isinstance(child, dict | list)]
            if not containers or not draw(st.booleans()):
                break
            node = draw(st.sampled_from(containers))[1]
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        if isinstance(node, dict):
            if action == "add" or not node:
                node[draw(keys)] = draw(values)
            else:
                key = draw(st.sampled_from(sorted(node)))
                if action == "delete":
                    del node[key]
                else:
                    node[key] = draw(values)
        elif action == "add" or not node:
            node.append(draw(values))
        else:
            index = draw(st.integers(min_value=0, max_value=len(node) - 1))
            if action == "delete":
                del node[index]
            else:
                node[index] = draw(values)
    return team


@FUZZ
@given(team=mutated_teams())
def test_mutated_teams_raise_only_config_error(scratch: Path, team: dict[str, Any]) -> None:
    scratch.write_text(dumps(team), encoding="utf-8")
    _check_outcome(scratch)


def _same(left: Any, right: Any) -> bool:
    if isinstance(left, float) and isinstance(right, float) and math.isnan(left):
        return math.isnan(right)
    if isinstance(left, dict) and isinstance(right, dict):
        return left.keys() == right.keys() and all(_same(left[k], right[k]) for k in left)
    if isinstance(left, list) and isinstance(right, list):
        return len(left) == len(right) and all(map(_same, left, right))
    return bool(left == right) and type(left) is type(right)


@FUZZ
@given(document=documents)
def test_the_test_toml_writer_round_trips(document: dict[str, Any]) -> None:
    assert _same(tomllib.loads(dumps(document)), document)
