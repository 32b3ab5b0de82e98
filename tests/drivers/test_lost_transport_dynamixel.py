"""A Dynamixel chain whose emulator process is killed: its robots fault, the others go on.

Two chains, each served by an emulator in its own child process over TCP (the way
``herdsman emulate`` serves one). Killing one process (SIGKILL) resets the connection of
its chain; the plant must fault that chain's robot with the cause, keep the other chain's
robots driving, reconnect once an emulator listens on the same port again, and re-arm the
robot on ``clear_fault``.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.drivers.errors import BusLostError
from herdsman.drivers.hardware_plant import HardwarePlant
from herdsman.service.assembly import assemble
from herdsman.sim_backend.devices.dynamixel import EmulatorProcess
from tests.drivers.hil import team_config, team_data

# Generous: a loaded machine may take seconds to start a Python child process.
_WAIT_S = 20.0
_WHEEL_RAD_S = 2.0


def two_chains(url_a: str, url_b: str) -> dict[str, Any]:
    """The shipped team with turtle-1 on chain 'a' and the other two on chain 'b'."""
    data = team_data()
    bus = dict(data["buses"][0])
    data["buses"] = [
        bus | {"name": "a", "port": url_a},
        bus | {"name": "b", "port": url_b},
    ]
    robots = []
    for index, robot in enumerate(data["robots"]):
        devices = {
            joint: device | {"bus": "a" if index == 0 else "b"}
            for joint, device in robot["devices"].items()
        }
        robots.append(robot | {"devices": devices})
    data["robots"] = robots
    return data


def forward(plant: HardwarePlant) -> JointCommands:
    n = plant.spec.n_joints
    return JointCommands(
        mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=np.full(n, _WHEEL_RAD_S)
    )


def cycle_until(
    plant: HardwarePlant, done: Any, timeout_s: float = _WAIT_S, period_s: float = 0.02
) -> list[PlantState]:
    """Read, write, advance until ``done(state)`` or the timeout; every state read."""
    states = [plant.read()]
    deadline = time.monotonic() + timeout_s
    while not done(states[-1]):
        if time.monotonic() > deadline:
            raise AssertionError(f"not reached in {timeout_s} s; last: {states[-1].health_reason}")
        plant.write(forward(plant))
        plant.advance(states[-1].time_s + period_s)
        states.append(plant.read())
    return states


def moving(states: list[PlantState], robot: int, plant: HardwarePlant) -> bool:
    joints = np.flatnonzero(plant.spec.joint_robot_index == robot)
    first, last = states[0].joint_position[joints], states[-1].joint_position[joints]
    return bool(np.all(np.abs(last - first) > 0.05))


@pytest.fixture
def emulators() -> Iterator[list[EmulatorProcess]]:
    started = [
        EmulatorProcess(ids=[1, 2], model="XL430-W250", transport="tcp"),
        EmulatorProcess(ids=[3, 4, 5, 6], model="XL430-W250", transport="tcp"),
    ]
    try:
        for emulator in started:
            emulator.start()
        yield started
    finally:
        for emulator in started:
            emulator.stop()


def test_a_killed_emulator_faults_its_chain_only_and_the_chain_comes_back(
    emulators: list[EmulatorProcess],
) -> None:
    url_a, url_b = (str(e.url) for e in emulators)
    team = assemble(team_config(two_chains(url_a, url_b)))
    with team.create_plant() as plant:
        assert isinstance(plant, HardwarePlant)
        plant.configure()
        plant.activate()
        cycle_until(plant, lambda s: s.time_s > 0.3)
        assert all(status.connected for status in plant.bus_status().values())

        pid = emulators[0].pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        states = cycle_until(plant, lambda s: s.health[0] == Health.FAULT)
        reason = states[-1].health_reason[0]
        assert reason.startswith("bus 'a': connection lost (")
        status = plant.bus_status()
        assert not status["a"].connected
        assert status["a"].cause
        assert status["b"].connected
        # The other chain goes on: still OK and still driving.
        after = cycle_until(plant, lambda s: s.time_s > states[-1].time_s + 0.5)
        assert all(s.health[1] == s.health[2] == Health.OK for s in after)
        assert moving(after, 1, plant)
        assert moving(after, 2, plant)
        with pytest.raises(BusLostError):
            plant.clear_fault(0)
        assert plant.bus_status()["a"].reconnect_attempts >= 1

        port = int(url_a.rsplit(":", 1)[1])
        revived = EmulatorProcess(ids=[1, 2], model="XL430-W250", transport="tcp", tcp_port=port)
        emulators.append(revived)
        revived.start()
        cycle_until(plant, lambda s: plant.bus_status()["a"].connected)
        # Back on the wire, but still faulted until re-armed.
        state = cycle_until(plant, lambda s: True)[-1]
        assert state.health[0] == Health.FAULT
        plant.clear_fault(0)
        back = cycle_until(plant, lambda s: s.time_s > state.time_s + 0.5)
        assert back[-1].health[0] == Health.OK
        assert moving(back[2:], 0, plant)
        assert plant.bus_status()["a"].losses == 1
