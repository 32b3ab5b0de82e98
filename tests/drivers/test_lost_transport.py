"""Every bus family loses its transport under a running emulated team, then gets it back.

The shipped mixed-bus team (one robot per bus: Dynamixel, CANopen, ODrive CAN and Modbus,
here on Modbus TCP) runs on emulated devices. One bus's transport is killed: its robot must
be FAULT with a reason naming the bus and the cause, the other three must stay OK and keep
driving, and no exception may reach the caller. Once the transport is back the plant must
reconnect by itself, the robot must stay FAULT until ``clear_fault``, and then drive again.

The faults are those of :mod:`tests.drivers.transport_faults` (CAN ones on a switched
virtual bus, since this kernel has no CAN; a real stopped pymodbus server).
"""

from __future__ import annotations

import itertools
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herdsman.config import shipped_teams, team_from_dict
from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.drivers.errors import BusLostError
from herdsman.drivers.hardware_plant import RECONNECT_MAX_S
from herdsman.service.assembly import assemble
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.transport_faults import (
    Switch,
    flaky_can,
    kill_canopen,
    kill_modbus,
    kill_odrive,
)

TEAM_FILE = shipped_teams()["mixed_buses"]
ROBOTS = ("turtle", "cia402-cart", "odrive-cart", "agv")
BUS_OF_ROBOT = ("servos", "canopen", "odrive", "rs485")
PERIOD_S = 0.01
# Plant (emulated) time allowed for a fault to be seen or a bus to come back: generous,
# it is far beyond the timeouts and back-off involved.
WITHIN_S = 8.0
# Wall-clock guard against a test that never converges on a loaded machine.
WALL_LIMIT_S = 120.0
_DRIVER_MODULES = ("herdsman.drivers.canopen.bus", "herdsman.drivers.odrive.bus")


@pytest.fixture
def switch() -> Iterator[Switch]:
    """CAN buses the drivers open are flaky ones; the emulators' own stay plain."""
    with flaky_can() as flaky:
        yield flaky


def team_data() -> dict[str, Any]:
    data = tomllib.loads(Path(TEAM_FILE).read_text())
    for bus in data["buses"]:
        if bus["name"] == "rs485":
            # TCP: a stopped server closes the connection (RTU would only go quiet).
            bus["protocol"] = "modbus_tcp"
            bus["port"] = "127.0.0.1:15020"
    return data


@pytest.fixture
def plant(switch: Switch) -> Iterator[EmulatedHardwarePlant]:
    del switch  # installed before the plant opens its buses
    team = assemble(team_from_dict(team_data(), source_path=TEAM_FILE)).emulated()
    made = team.create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    with made:
        made.configure()
        made.activate()
        yield made


def forward(plant: EmulatedHardwarePlant) -> JointCommands:
    n = plant.spec.n_joints
    return JointCommands(
        mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=np.full(n, 3.0)
    )


def cycle_until(
    plant: EmulatedHardwarePlant, done: Callable[[PlantState], bool], within_s: float = WITHIN_S
) -> list[PlantState]:
    """Read, write, advance until ``done(state)``; fails after ``within_s`` of plant time."""
    states = [plant.read()]
    start_s = states[0].time_s
    wall_deadline = time.monotonic() + WALL_LIMIT_S
    while not done(states[-1]):
        now_s = states[-1].time_s
        if now_s - start_s > within_s or time.monotonic() > wall_deadline:
            raise AssertionError(f"not reached in {within_s} s: {list(states[-1].health_reason)}")
        plant.write(forward(plant))
        plant.advance(now_s + PERIOD_S)
        states.append(plant.read())
    return states


def travel_rad(plant: EmulatedHardwarePlant, states: list[PlantState], robot: int) -> float:
    joints = np.flatnonzero(plant.spec.joint_robot_index == robot)
    moved = np.abs(states[-1].joint_position[joints] - states[0].joint_position[joints])
    return float(moved.min())


CASES = {
    "canopen_send_error": ("canopen", "send failed"),
    "canopen_bus_off": ("canopen", "bus-off"),
    "canopen_shutdown": ("canopen", "closed bus"),
    "odrive_error": ("odrive", "controller error"),
    "modbus_tcp_server_stopped": ("rs485", ""),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_lost_transport_faults_only_its_robots_and_clear_fault_restores_them(
    case: str, plant: EmulatedHardwarePlant, switch: Switch
) -> None:
    bus, cause_part = CASES[case]
    robot = BUS_OF_ROBOT.index(bus)
    others = [r for r in range(len(ROBOTS)) if r != robot]
    cycle_until(plant, lambda s: s.time_s > 0.3)
    if bus == "canopen":
        restore = kill_canopen(case.removeprefix("canopen_").replace("send_", ""), switch)
    elif bus == "odrive":
        restore = kill_odrive(plant)
    else:
        restore = kill_modbus(plant)

    states = cycle_until(plant, lambda s: s.health[robot] == Health.FAULT)
    reason = states[-1].health_reason[robot]
    assert reason.startswith(f"bus '{bus}': connection lost ("), reason
    assert cause_part in reason
    assert not plant.bus_status()[bus].connected or bus == "rs485"
    going_on = cycle_until(plant, lambda s: s.time_s > states[-1].time_s + 0.5)
    for other in others:
        assert all(s.health[other] == Health.OK for s in going_on), going_on[-1].health_reason
        assert travel_rad(plant, going_on, other) > 0.3
    assert all(s.health[robot] == Health.FAULT for s in going_on)
    if bus != "rs485":
        assert plant.bus_status()[bus].reconnect_attempts >= 1
        with pytest.raises(BusLostError):
            plant.clear_fault(robot)

    restore()
    reconnected = cycle_until(plant, lambda s: plant.bus_status()[bus].connected)
    still = cycle_until(plant, lambda s: s.time_s > reconnected[-1].time_s + 0.1)
    assert still[-1].health[robot] == Health.FAULT  # back on the wire, not re-armed yet
    plant.clear_fault(robot)
    back = cycle_until(plant, lambda s: s.time_s > still[-1].time_s + 1.0)
    assert back[-1].health[robot] == Health.OK, back[-1].health_reason
    assert travel_rad(plant, back[5:], robot) > 0.3
    assert all(back[-1].health[other] == Health.OK for other in others)
    assert plant.bus_status()[bus].losses == 1


def test_reconnect_attempts_back_off_exponentially_up_to_the_cap(
    plant: EmulatedHardwarePlant, switch: Switch
) -> None:
    cycle_until(plant, lambda s: s.time_s > 0.2)
    kill_canopen("error", switch)
    lost = cycle_until(plant, lambda s: s.health[1] == Health.FAULT)[-1].time_s
    waits: list[float] = []
    attempts_seen = 0

    def record(state: PlantState) -> bool:
        nonlocal attempts_seen
        status = plant.bus_status()["canopen"]
        if status.reconnect_attempts > attempts_seen:
            attempts_seen = status.reconnect_attempts
            waits.append(status.next_attempt_s - state.time_s)
        return state.time_s > lost + 16.0

    states = cycle_until(plant, record, within_s=20.0)
    # 0.1 s doubling: 0.2, 0.4, … after the failed attempts, never above the cap.
    assert len(waits) >= 6
    assert waits[0] == pytest.approx(0.2, abs=0.02)
    for before, after in itertools.pairwise(waits):
        assert after == pytest.approx(min(2 * before, RECONNECT_MAX_S), abs=0.02)
    assert max(waits) <= RECONNECT_MAX_S + 1e-9
    assert waits[-1] == pytest.approx(RECONNECT_MAX_S, abs=0.02)
    assert all(s.health[1] == Health.FAULT for s in states)
    assert all(s.health[0] == s.health[2] == s.health[3] == Health.OK for s in states)


def test_a_bus_lost_while_the_team_is_armed_faults_only_its_robots(switch: Switch) -> None:
    team = assemble(team_from_dict(team_data(), source_path=TEAM_FILE)).emulated()
    made = team.create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    with made:
        made.configure()
        restore = kill_canopen("error", switch)
        made.activate()  # no CAN error escapes: the CANopen bus is lost, the others arm
        state = made.read()
        reasons = dict(zip(made.spec.robot_names, state.health_reason, strict=True))
        assert reasons["cia402-cart"].startswith("bus 'canopen': connection lost (")
        assert [reasons[name] for name in ("turtle", "odrive-cart", "agv")] == ["", "", ""]
        assert not made.bus_status()["canopen"].connected
        restore()
