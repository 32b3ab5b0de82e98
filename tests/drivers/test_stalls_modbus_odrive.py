"""Stalls at every phase of the loop (read, compute, write, advance), Modbus and ODrive.

Each test stalls one phase past the devices' watchdog or the bus timeout and checks the
recovery the driver's module docstring promises for that phase, against the project's
emulator and the independent double alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal.types import Health
from tests.drivers.modbus.devices import KINDS, modbus_rig
from tests.drivers.modbus.test_against_devices import bus_of, forward, run
from tests.drivers.odrive.devices import odrive_rig

WHEEL_RAD_S = 5.0


@pytest.fixture(params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    """Which kind of device: the emulator or the double."""
    return str(request.param)


# -- Modbus (watchdog_s = 0.1 s, timeout 0.02 s) -----------------------------------------


def test_modbus_read_stall_is_stale_then_fault_then_re_armed(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=1) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.2)
        rig.drive(1).set_silent(True)  # every read waits timeout × (retries + 1), in vain
        states = run(rig, 0.1)
        assert states[1].health[0] == Health.STALE
        assert states[-1].health[0] == Health.FAULT
        assert states[-1].health[1] == Health.OK
        rig.drive(1).set_silent(False)
        plant.clear_fault(0)
        end = run(rig, 0.5)[-1]
        assert np.all(end.health == Health.OK), end.health_reason


def test_modbus_compute_stall_trips_the_drives_and_the_next_write_re_enables(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        plant.read()
        rig.stall(0.3)  # between read() and write()
        assert not rig.drive(1).enabled
        assert rig.drive(1).watchdog_trips == 1
        plant.write(forward(plant))
        assert bus_of(rig).watchdog_rearms == 1
        end = run(rig, 0.5)[-1]
        assert np.all(end.health == Health.OK)
        assert rig.drive(1).speed_rad_s(0) > 4.5


def test_modbus_write_stall_makes_the_next_read_stale_and_then_recovers(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=1) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        plant.read()
        rig.drive(1).set_silent(True)
        plant.write(forward(plant))  # the target write of unit 1 gets no reply
        rig.drive(1).set_silent(False)
        plant.advance(rig.time.now_s() + 0.02)
        state = plant.read()
        assert state.health[0] == Health.STALE, state.health_reason
        assert state.health[1] == Health.OK, state.health_reason
        end = run(rig, 0.3)[-1]
        assert np.all(end.health == Health.OK), end.health_reason


def test_modbus_advance_stall_trips_the_drives_and_the_next_write_re_enables(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        plant.write(forward(plant))
        plant.advance(plant.read().time_s + 0.4)  # an advance that overslept
        assert rig.drive(2).watchdog_trips == 1
        end = run(rig, 0.5)[-1]
        assert bus_of(rig).watchdog_rearms == 1
        assert np.all(end.health == Health.OK)
        assert rig.drive(2).speed_rad_s(0) > 4.5


# -- ODrive (axis watchdog 0.1 s, heartbeat timeout 0.1 s, estimates valid 0.05 s) -------


def test_odrive_read_stall_is_stale_then_fault_then_re_armed(kind: str) -> None:
    with odrive_rig(kind, watchdog_s=0.1) as rig:
        rig.run(0.2, WHEEL_RAD_S)
        rig.silence(1)
        for _ in range(7):
            rig.cycle(WHEEL_RAD_S)
        sample = rig.bus.read(rig.now_s)
        assert not sample.ok[0]
        assert not sample.fault[0]
        rig.run(0.1, WHEEL_RAD_S)
        assert "no heartbeat from node 1" in rig.bus.read(rig.now_s).fault[0]
        rig.silence(1, False)
        rig.stall(0.05)
        rig.bus.read(rig.now_s)
        rig.bus.rearm(np.array([0]), rig.now_s)
        rig.run(0.5, WHEEL_RAD_S)
        assert rig.bus.read(rig.now_s).fault == ("", "")


@pytest.mark.parametrize("phase", ["compute", "write", "advance"])
def test_odrive_stall_past_the_watchdog_faults_until_re_armed(kind: str, phase: str) -> None:
    with odrive_rig(kind, watchdog_s=0.1) as rig:
        rig.run(0.3, WHEEL_RAD_S)
        goal = np.full(2, WHEEL_RAD_S)
        kind_goal = np.full(2, 2, dtype=np.int8)
        if phase == "compute":
            rig.bus.read(rig.now_s)
            rig.stall(0.3)
            rig.bus.write(kind_goal, goal, rig.now_s)
        elif phase == "write":
            rig.stall(0.15)  # the write call itself is late
            rig.bus.write(kind_goal, goal, rig.now_s)
            rig.stall(0.15)
        else:
            rig.bus.write(kind_goal, goal, rig.now_s)
            rig.stall(0.3)
        rig.stall(0.05)
        fault = rig.bus.read(rig.now_s).fault
        assert all("watchdog timer expired" in text for text in fault), fault
        rig.bus.rearm(np.array([0, 1]), rig.now_s)
        rig.run(0.5, WHEEL_RAD_S)
        assert rig.bus.read(rig.now_s).fault == ("", "")
        assert rig.velocity_rad_s(1) == pytest.approx(WHEEL_RAD_S, rel=0.02)
