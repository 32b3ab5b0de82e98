"""run.png of riders on a course with elevation: the profile panels are drawn under the map."""

from __future__ import annotations

import json
import struct
from pathlib import Path

from herdsman.service.cli import EXIT_OK, main

_TEAM = """
name = "climbers"
seed = 3
duration_s = 3.0

[rates]
navigation_hz = 10.0
control_hz = 100.0
telemetry_hz = 10.0
physics_step_s = 0.001

[course]
closed = false
half_width_m = 5.0
points_m = [[0, 0, 0], [100, 0, 2], [200, 10, 6], [300, 10, 4]]

[navigation]
nominal_speed_m_s = 5.0

[spawn]
along_m = 10.0
spacing_m = 4.0
per_row = 2

[types.bicycle_human]
model = "bicycle"
radius_m = 1.0
mass_kg = 90.8
max_speed_m_s = 9.0
max_accel_m_s2 = 0.8
max_turn_rate_rad_s = 0.4
motor_time_constant_s = 0.05
drive_effort_limit = 40.0
joint_effort_limits = { steer = 40.0, leg_left = 1000.0, leg_right = 1000.0, lean = 300.0 }

[[groups]]
name = "riders"
type = "bicycle_human"
count = 2
backend = "mujoco"
"""


def _png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", header[16:24])
    return width, height


def test_riders_on_hills_get_the_profile_panels(tmp_path: Path) -> None:
    hilly = tmp_path / "climbers.toml"
    hilly.write_text(_TEAM)
    flat = tmp_path / "flat.toml"
    flat.write_text(
        _TEAM.replace(
            "[[0, 0, 0], [100, 0, 2], [200, 10, 6], [300, 10, 4]]",
            "[[0, 0], [100, 0], [200, 10], [300, 10]]",
        )
    )
    sizes = {}
    for team in (hilly, flat):
        out = tmp_path / team.stem
        assert main(["run", str(team), "--out", str(out)]) == EXIT_OK
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["robots_faulted"] == 0
        sizes[team.stem] = _png_size(out / "run.png")
    # The profile adds a row: the figure is taller (11.5 in against 9 in for this long,
    # narrow course, at 100 dpi, less what the tight bounding box trims).
    assert sizes["climbers"][1] > sizes["flat"][1] + 150
