"""Every bus family loses its transport under a running emulated team, then gets it back.

The shipped mixed-bus team (one robot per bus: Dynamixel, CANopen, ODrive CAN and Modbus,
here on Modbus TCP) runs on emulated devices. One bus's transport is killed: its robot must
be FAULT with a reason naming the bus and the cause, the other three must stay OK and keep
driving, and no exception may reach the caller. Once the transport is back the plant must
reconnect by itself, the robot must stay FAULT until ``clear_fault``, and then drive again.

This kernel has no CAN at all (no SocketCAN, no vcan), so a CAN controller going bus-off or
failing its sends cannot happen for real: :class:`FlakyVirtualBus` is python-can's virtual
bus with a switch that makes it raise ``CanOperationError`` on send and receive, or report
``BusState.ERROR``, as a real interface does. The other cases are real: a virtual bus shut
down, a pymodbus server stopped (its clients' connections close).
"""

from __future__ import annotations

import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import can.interfaces.virtual
import numpy as np
import pytest

from herdsman.config import shipped_teams, team_from_dict
from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.drivers.errors import BusLostError
from herdsman.service.assembly import assemble
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant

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


class Switch:
    """How the flaky CAN buses behave now: ``"ok"``, ``"error"`` or ``"bus_off"``."""

    def __init__(self) -> None:
        self.mode = "ok"
        self.openable = True
        self.made: list[FlakyVirtualBus] = []


class FlakyVirtualBus(can.interfaces.virtual.VirtualBus):
    """The real virtual bus, failing as its :class:`Switch` says (see the module doc)."""

    def __init__(self, switch: Switch, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._switch = switch

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._switch.mode == "error":
            raise can.CanOperationError("send failed: no ACK (error frame)")
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._switch.mode == "error":
            raise can.CanOperationError("receive failed: controller error")
        return super()._recv_internal(timeout)

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self._switch.mode == "bus_off" else can.BusState.ACTIVE


@pytest.fixture
def switch(monkeypatch: pytest.MonkeyPatch) -> Switch:
    """CAN buses the drivers open are flaky ones; the emulators' own stay plain."""
    real_bus = can.Bus
    flaky = Switch()

    def bus(*args: Any, **kwargs: Any) -> Any:
        caller = sys._getframe(1).f_globals.get("__name__")
        if caller not in _DRIVER_MODULES or kwargs.get("interface") != "virtual":
            return real_bus(*args, **kwargs)
        if flaky.mode != "ok" or not flaky.openable:
            raise can.CanOperationError("cannot open: controller error")
        kwargs.pop("interface")
        made = FlakyVirtualBus(flaky, **kwargs)
        flaky.made.append(made)
        return made

    monkeypatch.setattr(can, "Bus", bus)
    return flaky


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


def kill_odrive(
    plant: EmulatedHardwarePlant, monkeypatch: pytest.MonkeyPatch
) -> Callable[[], None]:
    """The ODrive driver's end of its virtual channel fails every send and receive."""
    end = plant.emulated_buses["odrive"].port

    def fail(*_args: Any, **_kwargs: Any) -> Any:
        raise can.CanOperationError("send failed: controller error")

    monkeypatch.setattr(end, "send", fail)
    monkeypatch.setattr(end, "_recv_internal", fail)
    return monkeypatch.undo


def kill_canopen(mode: str, switch: Switch) -> Callable[[], None]:
    if mode == "shutdown":
        switch.made[-1].shutdown()
        switch.openable = False  # and it cannot be opened again until restored
    else:
        switch.mode = mode

    def restore() -> None:
        switch.mode = "ok"
        switch.openable = True

    return restore


def kill_modbus(plant: EmulatedHardwarePlant) -> Callable[[], None]:
    # The emulator has no public stop: its server starts again on the next connection.
    plant.emulated_buses["rs485"]._stop_server()  # type: ignore[attr-defined]
    return lambda: None


CASES = {
    "canopen_send_error": ("canopen", "send failed"),
    "canopen_bus_off": ("canopen", "bus-off"),
    "canopen_shutdown": ("canopen", "closed bus"),
    "odrive_error": ("odrive", "controller error"),
    "modbus_tcp_server_stopped": ("rs485", ""),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_lost_transport_faults_only_its_robots_and_clear_fault_restores_them(
    case: str, plant: EmulatedHardwarePlant, switch: Switch, monkeypatch: pytest.MonkeyPatch
) -> None:
    bus, cause_part = CASES[case]
    robot = BUS_OF_ROBOT.index(bus)
    others = [r for r in range(len(ROBOTS)) if r != robot]
    cycle_until(plant, lambda s: s.time_s > 0.3)
    if bus == "canopen":
        restore = kill_canopen(case.removeprefix("canopen_").replace("send_", ""), switch)
    elif bus == "odrive":
        restore = kill_odrive(plant, monkeypatch)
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
