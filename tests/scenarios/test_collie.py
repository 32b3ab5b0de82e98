"""The Border Collie scene: a pursuing herder pens the herd; no robot touches a character.

The default team is the paper's scene (30 MuJoCo hoppers). Its runs here keep to a test's
budget: the same team file with point masses standing in for the hoppers on the
reduced-order plant (as Brogan & Hodgins 2002 stand simplified models in for large
groups), over several seeds, and one MuJoCo run with fewer hoppers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from herdsman.config import TeamConfig, load_team, team_from_dict
from herdsman.service.run import run_team

DEFAULT = Path(__file__).parents[2] / "config" / "teams" / "default.toml"


def _default_with(**changes: Any) -> TeamConfig:
    team = load_team(DEFAULT)
    data = team.model_dump(exclude_unset=True)
    data.pop("types", None)  # the shipped types are merged again
    data.update(changes)
    return team_from_dict(data, source_path=DEFAULT)


def _stand_ins(count: int, seed: int, kind: str = "point_mass") -> TeamConfig:
    return _default_with(
        seed=seed,
        groups=[{"name": "herd", "type": kind, "count": count}],
        rates={"navigation_hz": 10.0, "control_hz": 100.0, "telemetry_hz": 10.0},
        duration_s=50.0,
    )


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1997, 7, 42])
def test_the_collie_pens_the_whole_herd_of_stand_ins(tmp_path: Path, seed: int) -> None:
    outputs = run_team(_stand_ins(12, seed), tmp_path / "run")
    summary = outputs.summary
    assert summary["corral_robots_inside"] == 12
    assert summary["corral_last_entry_s"] < 50.0
    assert summary["obstacle_penetrations"] == 0
    assert outputs.plot.stat().st_size > 0


@pytest.mark.slow
def test_the_collie_pens_a_smaller_herd_of_mujoco_hoppers(tmp_path: Path) -> None:
    # The default team itself, with 12 hoppers instead of 30 (2 rows instead of 5).
    config = _default_with(
        groups=[{"name": "herd", "type": "hopper", "count": 12, "backend": "mujoco"}],
        duration_s=55.0,
    )
    summary = run_team(config, tmp_path / "run").summary
    assert summary["backend"] == "mujoco"
    assert summary["corral_robots_inside"] == 12
    assert summary["corral_last_entry_s"] < 55.0
    assert summary["obstacle_penetrations"] == 0
    assert summary["robots_faulted"] == 0
