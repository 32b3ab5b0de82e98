"""The shipped peloton: 6 bicyclists ride the first kilometre of the Atlanta loop.

The team file config/teams/peloton.toml as the CLI assembles it (course, spawn rows,
herding navigation at 10 Hz, the mujoco plant at 1 ms), with the bicycle locomotion
controller at 100 Hz. Every rider must cover 1 km along the course without a fall (the
plant faults a robot whose frame tilts past 1 rad) or a collision (a MuJoCo contact between
two robots), staying on the road.
"""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.config import load_team
from herdsman.config.loader import shipped_teams
from herdsman.controller.hal.types import Health
from herdsman.service.assembly import assemble

DISTANCE_M = 1000.0
TIME_LIMIT_S = 240.0


@pytest.mark.slow
def test_six_bicyclists_ride_a_kilometre_without_falls_or_collisions() -> None:
    team = assemble(load_team(shipped_teams()["peloton"]))
    assert team.spec.n_robots == 6
    assert sorted({robot.robot_type for robot in team.spec.robots}) == [
        "bicycle_alien",
        "bicycle_human",
    ]
    navigation = team.navigation()
    locomotion = team.locomotion()  # each rider type's own gains, as a run has them
    control_hz = team.rates.control_hz
    every = round(control_hz / team.rates.navigation_hz)
    plant = team.create_plant()
    with plant:
        plant.configure()
        plant.activate()
        state = plant.read()
        start_s = team.path.project(state.position_xy_m).s_m
        desired = navigation.update(state, period_s=every / control_hz)
        closest_m = np.inf
        widest_m = 0.0
        tick = 0
        progress = np.zeros(6)
        while progress.min() < DISTANCE_M:
            assert state.time_s < TIME_LIMIT_S, f"only {progress.min():.0f} m in {TIME_LIMIT_S} s"
            if tick % every == 0:
                desired = navigation.update(state, period_s=every / control_hz)
            plant.write(locomotion.commands(state, desired))
            tick += 1
            plant.advance(tick / control_hz)
            state = plant.read()
            assert np.all(state.health == Health.OK), state.health_reason
            assert state.contact_pairs.shape[0] == 0
            if tick % every == 0:
                gaps = np.linalg.norm(
                    state.position_xy_m[:, None, :] - state.position_xy_m[None, :, :], axis=2
                )
                closest_m = min(closest_m, float(gaps[np.triu_indices(6, 1)].min()))
                projection = team.path.project(state.position_xy_m)
                progress = projection.s_m - start_s
                widest_m = max(widest_m, float(np.abs(projection.lateral_m).max()))
    assert plant.contact_events == 0
    assert closest_m > 1.0
    assert widest_m < team.path.half_width_m
