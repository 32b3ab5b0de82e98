"""Lean, cadence and hop apexes from hand-made states."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from herdsman.controller.character_metrics import CharacterMetrics, crank_torque_n_m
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


def test_the_legs_crank_torque_is_their_mean_power_over_the_mean_crank_speed() -> None:
    spec = _spec()
    metrics = CharacterMetrics(spec, cycles_per_sample=4)
    left, right = (spec.joint_indices(leg)[1] for leg in ("leg_left", "leg_right"))
    crank = spec.joint_indices("crank")[1]
    # Each leg pushes half a turn: the power swings between the legs, 600 W on average.
    for k in range(400):
        record = _record(spec, k, hop_z_m=0.5, roll_rad=0.0, crank_rad_s=6.0)
        phase = math.sin(k * 0.3)
        record.state.joint_effort[left] = 400.0 * max(phase, 0.0)
        record.state.joint_effort[right] = 400.0 * max(-phase, 0.0)
        record.state.joint_velocity[left] = 1.5 * abs(phase) * 2.0
        record.state.joint_velocity[right] = 1.5 * abs(phase) * 2.0
        assert record.state.joint_velocity[crank] == 6.0
        metrics.on_cycle(record)
    assert len(metrics.leg_power_w) == 100
    power = np.stack(metrics.leg_power_w)[:, 0]
    rate = np.stack(metrics.crank_rate_rad_s)[:, 0]
    np.testing.assert_allclose(rate, 6.0)
    # 1200 W sin² on average is 600 W; over a long window the torque is 600 / 6.
    torque = crank_torque_n_m(power[:, None], rate[:, None], window=60)
    assert float(np.mean(power)) == pytest.approx(600.0, rel=0.02)
    assert torque[50, 0] == pytest.approx(100.0, rel=0.03)
    # A crank that barely turns has no torque to speak of.
    still = crank_torque_n_m(power[:, None], np.full((100, 1), 0.1), window=10)
    assert np.isnan(still).all()


def test_the_crank_torque_of_a_run_shorter_than_its_window_has_one_value_per_sample() -> None:
    power = np.full((4, 2), 300.0)
    rate = np.full((4, 2), 6.0)
    torque = crank_torque_n_m(power, rate, window=6)
    assert torque.shape == (4, 2)
    np.testing.assert_allclose(torque, 50.0)
