"""run.png of riders on a course with elevation: the profile panels are drawn under the map."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np

from herdsman.controller.character_metrics import CharacterMetrics
from herdsman.controller.formation_metrics import FormationSeries
from herdsman.controller.hal.types import JointCommands, PlantSpec, PlantState
from herdsman.controller.metrics import GroupTimeSeries
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime.loop import CycleRecord
from herdsman.controller.runtime.status import CycleStatusLog
from herdsman.service.plot import TrajectoryRecorder, plot_run
from tests.locomotion.hopper_sim import hopper_robot

LOOP_M = [[0.0, 0.0, 0.0], [200.0, 0.0, 4.0], [200.0, 150.0, -3.0], [0.0, 150.0, 1.0]]


def _riders() -> PlantSpec:
    riders = [
        dataclasses.replace(
            hopper_robot(name), model="bicycle", robot_type="bicycle_human", joint_effort_limits={}
        )
        for name in ("rider-0", "rider-1")
    ]
    return build_spec(riders)


def _ride(spec: PlantSpec, course: CatmullRomPath) -> tuple[CharacterMetrics, TrajectoryRecorder]:
    """Two riders going round at 5 m/s, pedalling 200 W at 6 rad/s, sampled every 10 cycles."""
    characters = CharacterMetrics(spec, cycles_per_sample=10)
    tracks = TrajectoryRecorder(spec, cycles_per_sample=10)
    n, j = spec.n_robots, spec.n_joints
    legs = [spec.joint_indices(leg) for leg in ("leg_left", "leg_right")]
    crank = spec.joint_indices("crank")
    for k in range(600):
        s = 5.0 * k * 0.01 + np.array([0.0, 4.0])
        position = course.point_at(s)
        effort, rate = np.zeros(j), np.zeros(j)
        effort[legs[0]] = 200.0 * (1.0 + math.sin(k * 0.2))
        rate[legs[0]] = 1.0
        rate[crank] = 6.0
        state = PlantState(
            time_s=k * 0.01,
            position_world_m=position,
            attitude_rpy_rad=np.zeros((n, 3)),
            velocity_world_m_s=np.column_stack([course.tangent_at(s) * 5.0, np.zeros(n)]),
            angular_velocity_world_rad_s=np.zeros((n, 3)),
            joint_position=np.zeros(j),
            joint_velocity=rate,
            joint_effort=effort,
            health=np.zeros(n, dtype=np.int8),
            health_reason=("",) * n,
            last_good_time_s=np.zeros(n),
        )
        commands = JointCommands.disabled(spec)
        desired = DesiredVelocity(heading_rad=np.zeros(n), speed_m_s=np.full(n, 5.0))
        record = CycleRecord(k, state.time_s, state, desired, commands, commands, False)
        characters.on_cycle(record)
        tracks.on_cycle(record)
    return characters, tracks


def _plot(path: Path, points_m: list[list[float]]) -> tuple[int, int]:
    """Draw a run on the loop through ``points_m``; the PNG's (width, height) in pixels."""
    spec = _riders()
    course = CatmullRomPath(points_m, closed=True, half_width_m=6.0)
    characters, tracks = _ride(spec, course)
    plot_run(
        path,
        title="riders",
        spec=spec,
        course=course,
        trajectories=tracks,
        series=GroupTimeSeries(
            time_s=[0.0, 6.0],
            speed_mean_m_s=[5.0, 5.0],
            desired_speed_mean_m_s=[5.0, 5.0],
            speed_error_mean_m_s=[0.0, 0.0],
            outside_fraction=[0.0, 0.0],
            lateral_abs_mean_m=[0.0, 0.0],
            collisions_cumulative=[0, 0],
            robots_ok=[2, 2],
        ),
        formation=FormationSeries(),
        spacing_m=None,
        status=CycleStatusLog(0),
        control_period_s=0.01,
        nominal_speed_m_s=5.0,
        collision_points_xy_m=np.zeros((0, 2)),
        characters=characters,
    )
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", header[16:24])
    return int(width), int(height)


def test_riders_on_hills_get_the_profile_panels(tmp_path: Path) -> None:
    hilly = _plot(tmp_path / "hilly.png", LOOP_M)
    flat = _plot(tmp_path / "flat.png", [point[:2] for point in LOOP_M])
    # The profile rows make the figure taller (14 in against 10.5 in at 100 dpi, less what
    # the tight bounding box trims).
    assert hilly[1] > flat[1] + 250
