"""Shared set-up of the hardware-in-the-loop tests: a team on emulated Dynamixel servos."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from herdsman.config import TeamConfig, shipped_teams, team_from_dict
from herdsman.controller.hal.types import CommandMode, JointCommands, PlantState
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
