"""The shipped mixed-bus team (Dynamixel, CANopen, ODrive CAN, Modbus RTU) under --emulate."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from herdsman.config import shipped_teams, team_from_dict
from herdsman.controller.hal.types import Health
from herdsman.controller.runtime.loop import ControlLoop
from herdsman.service.assembly import Team, assemble
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant

TEAM_FILE = shipped_teams()["mixed_buses"]
ROBOTS = ("turtle", "cia402-cart", "odrive-cart", "agv")


def _team(**changes: Any) -> Team:
    data = tomllib.loads(Path(TEAM_FILE).read_text())
    data.update(changes)
    return assemble(team_from_dict(data, source_path=TEAM_FILE)).emulated()


def test_every_family_faults_its_own_robot_and_the_others_go_on_then_rearm() -> None:
    # Spawn rows of two across the 1.6 m lane: turtle and cia402-cart in front, odrive-cart
    # and agv behind. Three fail; the one in front that stays healthy has a free road.
    faults = [
        {"robot": "turtle", "at_s": 1.0, "reason": "scheduled"},
        {"robot": "odrive-cart", "at_s": 2.0, "reason": "scheduled"},
        {"robot": "agv", "at_s": 3.0, "reason": "scheduled"},
    ]
    team = _team(faults=faults)
    plant = team.create_plant()
    assert isinstance(plant, EmulatedHardwarePlant)
    with plant:
        plant.configure()
        plant.activate()
        start_xy = plant.read().position_xy_m.copy()
        loop = ControlLoop(plant, team.navigation(), team.locomotion(), rates=team.rates)
        loop.run(duration_s=5.0)
        state = plant.read()
        assert [state.health[i] for i in (0, 2, 3)] == [Health.FAULT] * 3
        assert state.health[1] == Health.OK
        reasons = state.health_reason
        assert reasons[0].endswith("overheating")
        assert reasons[2].endswith("motor over-temperature (axis IDLE)")
        assert reasons[3].endswith("over-current (fault code 0x0004)")
        # the CiA 402 cart kept driving at the nominal 0.15 m/s
        assert np.hypot(*(state.position_xy_m[1] - start_xy[1])) > 0.5
        # re-armed, every robot drives again from where it stands
        for robot in (0, 2, 3):
            plant.clear_fault(robot)
        end = ControlLoop(plant, team.navigation(), team.locomotion(), rates=team.rates)
        end.run(duration_s=3.0)
        final = plant.read()
    assert np.all(final.health == Health.OK), final.health_reason
    moved_m = np.hypot(*(final.position_xy_m - state.position_xy_m).T)
    assert np.all(moved_m > 0.15), moved_m


def test_the_canopen_drive_faults_too() -> None:
    team = _team(faults=[{"robot": "cia402-cart", "at_s": 1.0, "reason": "scheduled"}])
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        ControlLoop(plant, team.navigation(), team.locomotion(), rates=team.rates).run(
            duration_s=2.0
        )
        state = plant.read()
    assert state.health[1] == Health.FAULT
    assert "EMCY 0x4310 (excess temperature, drive)" in state.health_reason[1]
    assert [state.health[i] for i in (0, 2, 3)] == [Health.OK] * 3
