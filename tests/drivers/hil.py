"""Shared set-up of the hardware-in-the-loop tests: a team on emulated Dynamixel servos."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herdsman.config import TeamConfig, shipped_teams, team_from_dict
from herdsman.controller.hal.errors import LifecycleError
from herdsman.controller.hal.plant import LifecycleState
from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.controller.runtime.loop import ControlLoop
from herdsman.service.assembly import Team, assemble
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant

TEAM_FILE = shipped_teams()["turtles_dynamixel"]


def team_data(**changes: Any) -> dict[str, Any]:
    """The shipped Dynamixel team as plain data, with top-level tables replaced."""
    data = tomllib.loads(Path(TEAM_FILE).read_text())
    data.update(changes)
    return data


def team_config(data: dict[str, Any] | None = None) -> TeamConfig:
    return team_from_dict(data if data is not None else team_data(), source_path=TEAM_FILE)


def emulated_team(data: dict[str, Any] | None = None) -> Team:
    return assemble(team_config(data)).emulated()


def simulated_twin(data: dict[str, Any] | None = None) -> Team:
    """The same team with every robot on the reduced-order plant instead of servos."""
    data = dict(data if data is not None else team_data())
    data.pop("buses")
    data.pop("hardware")
    data["robots"] = [
        {k: v for k, v in robot.items() if k != "devices"} | {"backend": "sim"}
        for robot in data["robots"]
    ]
    return assemble(team_config(data))


def forward(plant: EmulatedHardwarePlant, wheel_rad_s: float) -> JointCommands:
    n = plant.spec.n_joints
    return JointCommands(
        mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=np.full(n, wheel_rad_s)
    )


def drive(
    plant: EmulatedHardwarePlant,
    seconds: float,
    commands: Callable[[PlantState], JointCommands],
    period_s: float = 0.02,
) -> list[PlantState]:
    """Read, write, advance at ``period_s`` for ``seconds``; every state read."""
    states = [plant.read()]
    start_s = states[0].time_s
    for k in range(1, round(seconds / period_s) + 1):
        plant.write(commands(states[-1]))
        plant.advance(start_s + k * period_s)
        states.append(plant.read())
    return states


def run_loop(team: Team, seconds: float) -> PlantState:
    """Run the team's real control loop for ``seconds``; the last state."""
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        loop = ControlLoop(plant, team.navigation(), team.locomotion(), rates=team.rates)
        loop.run(duration_s=seconds)
        return plant.read()


def check_emergency_stop(
    make_plant: Callable[[], EmulatedHardwarePlant],
    go: Callable[[EmulatedHardwarePlant, float], list[PlantState]],
    assert_safe: Callable[[EmulatedHardwarePlant], None],
) -> None:
    """The emergency stop in every lifecycle state, as an operator uses it.

    It never raises; it latches (commands refused, ``activate`` refused, the first reason
    kept); ``assert_safe`` finds the actuators in the configured stop state; and after
    ``release_emergency_stop`` + ``activate`` every robot drives again.
    """
    plant = make_plant()
    with plant:
        plant.emergency_stop("before configure")
        plant.configure()
        with pytest.raises(LifecycleError, match="emergency stop"):
            plant.activate()
        plant.release_emergency_stop()
        plant.activate()
        go(plant, 0.1)
        plant.deactivate()
        plant.emergency_stop("while inactive")
        assert_safe(plant)
        plant.release_emergency_stop()
        plant.activate()
        go(plant, 0.3)
        plant.emergency_stop("while driving")
        plant.emergency_stop("pressed again")
        assert plant.lifecycle_state is LifecycleState.INACTIVE
        assert plant.emergency_stop_reason == "while driving"
        with pytest.raises(LifecycleError):
            plant.write(forward(plant, 1.0))
        state = plant.read()
        assert np.all(state.health == Health.FAULT)
        assert set(state.health_reason) == {"while driving"}
        assert_safe(plant)
        with pytest.raises(LifecycleError, match="emergency stop"):
            plant.activate()
        plant.release_emergency_stop()
        plant.activate()
        end = go(plant, 0.5)[-1]
        assert np.all(end.health == Health.OK), end.health_reason
        assert np.all(np.abs(end.joint_velocity) > 1.0)
    plant.emergency_stop("after shutdown")
    assert plant.lifecycle_state is LifecycleState.FINALIZED
