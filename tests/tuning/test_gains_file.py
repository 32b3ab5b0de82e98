"""Robot types' own gains: in the team file, from a gains file, into the controllers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from herdsman.config import ConfigError, TeamConfig, load_team, team_from_dict
from herdsman.config.gains_file import apply_gains_file
from herdsman.controller.locomotion import DiffDriveLocomotion
from herdsman.controller.navigation.herding import HerdingTerm
from herdsman.service.assembly import AssemblyError, assemble
from herdsman.service.tuning.session import gains_toml


def _team(types: dict[str, object] | None = None) -> TeamConfig:
    return team_from_dict(
        {
            "name": "gains",
            "course": {"file": "oval"},
            "navigation": {"herding": {"kp_per_s": 1.0}},
            "types": types or {},
            "groups": [
                {"name": "wheels", "type": "diff_drive", "count": 3},
                {"name": "dots", "type": "point_mass", "count": 2},
            ],
        }
    )


def test_an_empty_gains_file_changes_nothing(tmp_path: Path) -> None:
    config = apply_gains_file(_team(), _write(tmp_path, "", ""))
    team = assemble(config)
    navigation = team.navigation()
    herding = navigation.terms[0]
    assert isinstance(herding, HerdingTerm)
    np.testing.assert_array_equal(herding.gains(5).kp_per_s, np.ones(5))


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / (name or "empty.toml")
    path.write_text(text)
    return path


def test_a_gains_file_sets_each_types_gains(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "gains.toml",
        "[types.point_mass.gains]\nkp_per_s = 0.25\nlookahead_s = 1.5\n"
        "[types.diff_drive.gains]\nheading_gain_per_s = 4.0\n",
    )
    team = assemble(apply_gains_file(_team(), path))
    navigation = team.navigation()
    herding = navigation.terms[0]
    assert isinstance(herding, HerdingTerm)
    np.testing.assert_array_equal(herding.gains(5).kp_per_s, [1.0, 1.0, 1.0, 0.25, 0.25])
    ahead, _ = navigation.path_following.lookahead_per_robot_m(5)
    speed = team.config.navigation.nominal_speed_m_s
    np.testing.assert_allclose(ahead, np.array([2.0, 2.0, 2.0, 1.5, 1.5]) * speed)
    locomotion = team.locomotion()
    drive = locomotion.parts[0]
    assert isinstance(drive, DiffDriveLocomotion)
    np.testing.assert_array_equal(drive.heading_gain_per_s, [4.0, 4.0, 4.0])


def test_gains_tuning_writes_are_read_back(tmp_path: Path) -> None:
    config = _team({"walker": _type("bicycle")})
    gains = {
        "point_mass": config.types["point_mass"].gains.model_copy(update={"kd": 0.5}),
        "walker": config.types["walker"].gains.model_copy(
            update={"locomotion": {"speed_gain_n_m_s": 80.0}}
        ),
    }
    path = _write(tmp_path, "tuned.toml", gains_toml("gains", gains, "A test."))
    again = apply_gains_file(config, path)
    assert again.types["point_mass"].gains.kd == 0.5
    assert again.types["walker"].gains.locomotion == {"speed_gain_n_m_s": 80.0}


def _type(model: str, **gains: object) -> dict[str, object]:
    return {
        "model": model,
        "radius_m": 1.0,
        "mass_kg": 90.0,
        "max_speed_m_s": 9.0,
        "max_accel_m_s2": 0.8,
        "max_turn_rate_rad_s": 0.4,
        "motor_time_constant_s": 0.05,
        "drive_effort_limit": 40.0,
        "gains": gains,
    }


@pytest.mark.parametrize(
    ("text", "where", "key"),
    [
        ("[types.walker.gains]\nkd = 1.0\n", "type 'walker'", ""),
        ("[types.point_mass.gains]\nkd = -1.0\n", "type 'point_mass'", "gains.kd"),
        ("[types.point_mass.gains]\nkp = 1.0\n", "type 'point_mass'", "gains.kp"),
        ("[navigation]\nlookahead_s = 1.0\n", "", "navigation"),
    ],
)
def test_a_bad_gains_file_names_the_file_the_type_and_the_key(
    tmp_path: Path, text: str, where: str, key: str
) -> None:
    path = _write(tmp_path, "bad.toml", text)
    with pytest.raises(ConfigError) as caught:
        apply_gains_file(_team(), path)
    problem = caught.value.problems[0]
    assert problem.path == path
    assert problem.where == where
    assert problem.key == key
    assert str(path) in str(caught.value)


def test_a_locomotion_gain_the_model_lacks_is_located() -> None:
    config = _team({"glider": _type("point_mass", locomotion={"speed_gain_s": 0.1})})
    with pytest.raises(AssemblyError, match=r"types.glider.gains.locomotion"):
        assemble(config)


def test_a_team_file_takes_up_its_gains_file(tmp_path: Path) -> None:
    (tmp_path / "tuned.toml").write_text("[types.point_mass.gains]\nkd = 0.75\n")
    team = tmp_path / "team.toml"
    team.write_text(
        'name = "t"\ngains_file = "tuned.toml"\n[course]\nfile = "oval"\n'
        '[[groups]]\nname = "dots"\ntype = "point_mass"\ncount = 2\n'
    )
    assert load_team(team).types["point_mass"].gains.kd == 0.75
    (tmp_path / "tuned.toml").unlink()
    with pytest.raises(ConfigError, match=r"gains_file.*no such gains file"):
        load_team(team)
