"""Lean, cadence and hop apexes from hand-made states."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from herdsman.controller.character_metrics import CharacterMetrics
from herdsman.controller.hal.types import JointCommands, PlantSpec, PlantState
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime.loop import CycleRecord
from tests.contract.specs import diff_drive_robot
from tests.locomotion.hopper_sim import hopper_robot


def _spec() -> PlantSpec:
    bicycle = dataclasses.replace(
        hopper_robot("rider"), model="bicycle", robot_type="bicycle_human", joint_effort_limits={}
    )
    return build_spec([hopper_robot("hop"), bicycle, diff_drive_robot("cart")])


def _record(
    spec: PlantSpec, index: int, *, hop_z_m: float, roll_rad: float, crank_rad_s: float
) -> CycleRecord:
    n, j = spec.n_robots, spec.n_joints
    position = np.zeros((n, 3))
    position[0, 2] = hop_z_m
    attitude = np.zeros((n, 3))
    attitude[1, 0] = roll_rad
    velocity = np.zeros(j)
    velocity[spec.joint_indices("crank")[1]] = crank_rad_s
    state = PlantState(
        time_s=index * 0.01,
        position_world_m=position,
        attitude_rpy_rad=attitude,
        velocity_world_m_s=np.zeros((n, 3)),
        angular_velocity_world_rad_s=np.zeros((n, 3)),
        joint_position=np.zeros(j),
        joint_velocity=velocity,
        joint_effort=np.zeros(j),
        health=np.zeros(n, dtype=np.int8),
        health_reason=("",) * n,
        last_good_time_s=np.zeros(n),
    )
    commands = JointCommands.disabled(spec)
    desired = DesiredVelocity(heading_rad=np.zeros(n), speed_m_s=np.zeros(n))
    return CycleRecord(index, state.time_s, state, desired, commands, commands, False)


def test_apexes_lean_and_cadence_are_measured() -> None:
    spec = _spec()
    metrics = CharacterMetrics(spec, cycles_per_sample=5)
    assert metrics.active
    # two hops: 0.5 → 0.7 → 0.5 → 0.65 → 0.5 m, sampled every cycle
    heights = np.concatenate(
        [
            np.linspace(0.5, 0.7, 11),
            np.linspace(0.7, 0.5, 11)[1:],
            np.linspace(0.5, 0.65, 9)[1:],
            np.linspace(0.65, 0.5, 9)[1:],
        ]
    )
    for k, z in enumerate(heights):
        roll = math.radians(10.0) * math.sin(k / 5.0)
        metrics.on_cycle(_record(spec, k, hop_z_m=float(z), roll_rad=roll, crank_rad_s=2 * math.pi))
    assert metrics.apexes_m == [0.7, 0.65]
    summary = metrics.summary()
    assert summary["hopper_hops"] == 2
    assert summary["hopper_apex_mean_m"] == 0.675
    assert summary["bicycle_crank_mean_rpm"] == 60.0
    assert 9.0 < summary["bicycle_lean_max_deg"] <= 10.0
    # sampled series every 5 cycles; the traced hopper every cycle
    assert len(metrics.time_s) == len(range(0, len(heights), 5))
    assert len(metrics.traced_height_m) == len(heights)


def test_a_team_without_characters_records_nothing() -> None:
    metrics = CharacterMetrics(build_spec([diff_drive_robot("cart")]), cycles_per_sample=1)
    assert not metrics.active
    assert metrics.summary() == {}
