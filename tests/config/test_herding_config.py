"""``[navigation.herding]``: defaults, and bad values named by place and dotted key."""

from __future__ import annotations

from pathlib import Path

import pytest

from herdsman.config import ConfigError, load_team, team_from_dict
from herdsman.config.schema import HerdingConfig

TEAM = """name = "t"

[course]
file = "oval"

[navigation]
nominal_speed_m_s = 1.0

[navigation.herding]
{herding}

[[groups]]
name = "scouts"
type = "diff_drive"
count = 3
"""


def test_herding_is_on_by_default_with_the_documented_values() -> None:
    team = team_from_dict(
        {
            "name": "t",
            "course": {"file": "oval"},
            "groups": [{"name": "a", "type": "diff_drive", "count": 2}],
        }
    )
    herding = team.navigation.herding
    assert herding == HerdingConfig()
    assert herding.enabled
    assert (herding.spacing_m, herding.n_neighbours, herding.view_radius_m) == (2.0, 6, 5.0)
    assert herding.fov_deg == 360.0
    assert herding.same_group_only


def test_a_herding_table_is_read_from_the_file(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_text(
        TEAM.format(herding="spacing_m = 1.5\nkp_per_s = 0.8\nenabled = false"), encoding="utf-8"
    )
    herding = load_team(path).navigation.herding
    assert (herding.spacing_m, herding.kp_per_s, herding.enabled) == (1.5, 0.8, False)


@pytest.mark.parametrize(
    ("herding", "key", "message"),
    [
        ("spacing_m = -1.0", "herding.spacing_m", "must be greater than 0; got -1.0"),
        (
            "n_neighbours = 0",
            "herding.n_neighbours",
            "must be greater than or equal to 1; got 0",
        ),
        ("fov_deg = 400.0", "herding.fov_deg", "must be less than or equal to 360; got 400.0"),
        ("kd = -0.5", "herding.kd", "must be greater than or equal to 0; got -0.5"),
        (
            "spacing_m = 6.0",
            "herding.spacing_m",
            "must be less than view_radius_m (5.0), or no robot sees a neighbour at that "
            "distance; got 6.0",
        ),
        ('same_group_only = "yes"', "herding.same_group_only", "must be true or false"),
        ('kp_per_s = "1"', "herding.kp_per_s", "must be a number; got '1' (string)"),
        ("spacing = 2.0", "herding.spacing", "unknown key 'spacing'; did you mean 'spacing_m'?"),
    ],
)
def test_a_bad_herding_value_names_the_navigation_table_and_the_dotted_key(
    tmp_path: Path, herding: str, key: str, message: str
) -> None:
    path = tmp_path / "team.toml"
    path.write_text(TEAM.format(herding=herding), encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_team(path)
    err = caught.value
    assert f"{path}: navigation: key '{key}': {message}" in str(err).splitlines()[0]
    assert (err.where, err.key) == ("navigation", key)
    assert len(err.problems) == 1


def test_bad_herding_values_in_a_dict_read_like_those_of_a_file() -> None:
    with pytest.raises(ConfigError) as caught:
        team_from_dict(
            {
                "name": "t",
                "course": {"file": "oval"},
                "navigation": {"herding": {"spacing_m": -1.0, "weight": -2.0}},
                "groups": [{"name": "a", "type": "diff_drive", "count": 2}],
            }
        )
    lines = str(caught.value).splitlines()
    assert "navigation: key 'herding.spacing_m': must be greater than 0; got -1.0" in lines[0]
    assert (
        "navigation: key 'herding.weight': must be greater than or equal to 0; got -2.0"
        in (lines[1])
    )


def test_herding_must_be_a_table() -> None:
    with pytest.raises(ConfigError, match="key 'herding': must be a table; got 3"):
        team_from_dict(
            {
                "name": "t",
                "course": {"file": "oval"},
                "navigation": {"herding": 3},
                "groups": [{"name": "a", "type": "diff_drive", "count": 2}],
            }
        )
