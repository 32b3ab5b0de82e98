"""The README's team-file reference is a valid team file, so the documentation cannot rot."""

from __future__ import annotations

import re
from pathlib import Path

from herdsman.config import load_team
from herdsman.service.cli import EXIT_OK, main

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_readme_team_file_reference_loads_and_checks(tmp_path: Path) -> None:
    blocks = re.findall(r"```toml\n(.*?)```", README.read_text(encoding="utf-8"), re.DOTALL)
    assert blocks, "README.md has no ```toml block"
    team_file = tmp_path / "readme.toml"
    team_file.write_text(blocks[0], encoding="utf-8")
    team = load_team(team_file)
    assert {"scouts", "leader"} <= {robot.group for robot in team.resolved_robots()}
    assert team.obstacles
    assert team.faults
    assert main(["check", str(team_file)]) == EXIT_OK
