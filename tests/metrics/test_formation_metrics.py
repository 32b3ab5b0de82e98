"""Formation metrics against hand-computed scenes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from herdsman.controller.formation_metrics import FormationMetrics
from herdsman.controller.hal import Health, JointCommands
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime import CycleRecord
from tests.navigation.states import diff_drive_robot, state_for


def _spec(groups: list[str]):
    robots = [
        dataclasses.replace(diff_drive_robot(f"r{i}"), group=group)
        for i, group in enumerate(groups)
    ]
    return build_spec(robots)


def _record(spec, xy, *, index=0, time_s=0.0, speed=None, desired_speed=None, health=None):
    n = spec.n_robots
    velocity = np.zeros((n, 2))
    if speed is not None:
        velocity[:, 0] = speed
    state = state_for(spec, xy, velocity_xy_m_s=velocity, health=health, time_s=time_s)
    desired = DesiredVelocity(
        heading_rad=np.zeros(n),
        speed_m_s=np.zeros(n) if desired_speed is None else np.asarray(desired_speed, float),
    )
    commands = JointCommands.disabled(spec)
    return CycleRecord(index, time_s, state, desired, commands, commands, True)


def test_spacing_error_uses_the_nearest_robot_of_the_same_group() -> None:
    # r0 and r1 (group a) are 3 m apart; r2 (group b) sits 1 m from r0 and is ignored for a.
    spec = _spec(["a", "a", "b", "b"])
    metrics = FormationMetrics(spec, spacing_m=2.0, nominal_speed_m_s=1.0, navigation_period_s=0.1)
    metrics.on_cycle(_record(spec, [[0, 0], [3, 0], [0, 1], [0, 3.5]]))
    # nearest same-group distances: a: 3, 3; b: 2.5, 2.5 → errors 1, 1, 0.5, 0.5
    assert metrics.series.nearest_neighbour_mean_m[-1] == pytest.approx(2.75)
    assert metrics.series.spacing_error_mean_m[-1] == pytest.approx(0.75)


def test_faulted_robots_are_left_out_and_a_lone_robot_has_no_spacing() -> None:
    spec = _spec(["a", "a", "a"])
    metrics = FormationMetrics(spec, spacing_m=2.0, nominal_speed_m_s=1.0, navigation_period_s=0.1)
    health = [Health.OK, Health.FAULT, Health.OK]
    metrics.on_cycle(_record(spec, [[0, 0], [1, 0], [2.5, 0]], health=health))
    assert metrics.series.nearest_neighbour_mean_m[-1] == pytest.approx(2.5)
    lone = _spec(["a", "b"])
    alone = FormationMetrics(lone, spacing_m=2.0, nominal_speed_m_s=1.0, navigation_period_s=0.1)
    alone.on_cycle(_record(lone, [[0, 0], [1, 0]]))
    assert math.isnan(alone.series.spacing_error_mean_m[-1])
    assert alone.summary()["spacing_error_mean_m"] is None  # JSON has no NaN


def test_settle_time_is_when_the_running_means_enter_the_bands_for_good() -> None:
    spec = _spec(["a", "a"])
    # Period 0.5 s: the running means are over the last 2 samples (SETTLE_WINDOW_S = 1 s).
    metrics = FormationMetrics(spec, spacing_m=2.0, nominal_speed_m_s=1.0, navigation_period_s=0.5)

    def sample(k: int, gap: float, speed: float) -> None:
        metrics.on_cycle(
            _record(
                spec, [[0, 0], [gap, 0]], index=k, time_s=0.5 * k, speed=speed, desired_speed=[1, 1]
            )
        )

    # Spacing errors 2, 2, 0.2, 0.2, 0.2 (band 0.5) → running means 2, 2, 1.1, 0.2, 0.2;
    # speed errors 0.5, 0.5, 0.5, 0, 0 (band 0.1) → running means 0.5, 0.5, 0.5, 0.25, 0.
    for k, (gap, speed) in enumerate([(4, 0.5), (4, 0.5), (2.2, 0.5), (2.2, 1.0), (2.2, 1.0)]):
        sample(k, gap, speed)
    assert metrics.settle_time_s() == pytest.approx(2.0)
    # One sample with speed error 0.15: its running mean is 0.075, still inside the band.
    sample(5, 2.2, 0.85)
    sample(6, 2.2, 1.0)
    assert metrics.settle_time_s() == pytest.approx(2.0)
    # Speed error 0.3 for two samples: running means 0.15, 0.3, out of the band.
    sample(7, 2.2, 0.7)
    sample(8, 2.2, 0.7)
    assert metrics.settle_time_s() is None


def test_oscillation_is_zero_for_steady_turning_and_positive_for_weaving() -> None:
    spec = _spec(["a"])

    def run(yaw_rates: list[float]) -> float:
        metrics = FormationMetrics(
            spec, spacing_m=None, nominal_speed_m_s=1.0, navigation_period_s=0.1
        )
        for k, rate in enumerate(yaw_rates):
            record = _record(spec, [[0, 0]], index=k, time_s=0.1 * k)
            record.state.angular_velocity_world_rad_s[:, 2] = rate
            metrics.on_cycle(record)
        return float(metrics.summary()["heading_oscillation_rad_s"])

    assert run([0.3] * 40) == pytest.approx(0.0, abs=1e-12)
    assert run([0.5, -0.5] * 20) > 0.4
