"""The Modbus driver and the hardware plant against both kinds of ZLAC8015D drive.

Every scenario runs against the project's emulator and against the independent double
(:mod:`tests.doubles.modbus.zlac8015d`, written from the drive's manual on pymodbus' own
server and datastore): a scenario that passes on one and fails on the other is a bug in
one of them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from herdsman.config.hardware import HardwareConfig
from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.drivers.errors import DriverError
from herdsman.drivers.hardware_plant import HardwarePlant
from herdsman.drivers.modbus.bus import ModbusBus
from tests.drivers.modbus.devices import KINDS, ModbusRig, modbus_rig, rpm_step_rad_s

WHEEL_RAD_S = 5.0
PERIOD_S = 0.02


def forward(plant: HardwarePlant, wheel_rad_s: float = WHEEL_RAD_S) -> JointCommands:
    """Every wheel at ``wheel_rad_s``."""
    n = plant.spec.n_joints
    return JointCommands(
        mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=np.full(n, wheel_rad_s)
    )


def run(
    rig: ModbusRig,
    seconds: float,
    commands: Callable[[HardwarePlant], JointCommands] = forward,
    period_s: float = PERIOD_S,
) -> list[PlantState]:
    """Read, write, advance at ``period_s`` for ``seconds``; every state read."""
    plant = rig.plant
    states = [plant.read()]
    start_s = states[0].time_s
    for k in range(1, round(seconds / period_s) + 1):
        plant.write(commands(plant))
        plant.advance(start_s + k * period_s)
        states.append(plant.read())
    return states


def bus_of(rig: ModbusRig) -> ModbusBus:
    """The plant's one Modbus bus."""
    bus = rig.plant.buses[0]
    assert isinstance(bus, ModbusBus)
    return bus


@pytest.fixture(params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    """Which kind of drive: the emulator or the double."""
    return str(request.param)


def test_open_activate_and_a_velocity_round_trip(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.05, retries=0) as rig:
        rig.plant.configure()
        rig.plant.activate()
        assert all(rig.drive(unit).enabled for unit in (1, 2))
        end = run(rig, 1.0)[-1]
        np.testing.assert_allclose(end.joint_velocity, rpm_step_rad_s(WHEEL_RAD_S), rtol=0.02)
        assert rig.drive(1).speed_rad_s(0) > 4.9
        assert rig.drive(1).speed_rad_s(1) < -4.9  # the mirrored right wheel
        assert np.all(end.health == Health.OK)


@pytest.mark.parametrize("stop", ["torque_off", "zero_goal"])
def test_stop_and_emergency_stop_leave_every_drive_stopped(kind: str, stop: str) -> None:
    settings = HardwareConfig(stop=stop)  # type: ignore[arg-type]
    with modbus_rig(kind, settings=settings, timeout_s=0.05, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        plant.deactivate()
        for unit in (1, 2):
            assert rig.drive(unit).enabled == (stop == "zero_goal")
        rig.stall(1.0)
        for unit in (1, 2):
            assert abs(rig.drive(unit).speed_rad_s(0)) < 0.05
        plant.activate()
        run(rig, 0.3)
        plant.emergency_stop("pressed")
        rig.stall(1.0)
        state = plant.read()
        assert set(state.health_reason) == {"pressed"}
        for unit in (1, 2):
            assert abs(rig.drive(unit).speed_rad_s(0)) < 0.05
        assert plant.stop_failures == {}


def test_a_lost_drive_makes_its_robot_stale_then_faulted_and_re_arms(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=1) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.2)
        rig.drive(2).set_silent(True)
        states = run(rig, 0.1)
        assert states[1].health[1] == Health.STALE
        assert states[-1].health[1] == Health.FAULT
        assert "no reply for 3 cycles" in states[-1].health_reason[1]
        assert states[-1].health[0] == Health.OK, states[-1].health_reason
        rig.drive(2).set_silent(False)
        plant.clear_fault(1)
        end = run(rig, 0.5)[-1]
        assert np.all(end.health == Health.OK), end.health_reason
        assert rig.drive(2).speed_rad_s(0) > 4.5


def test_a_restarted_drive_is_faulted_and_comes_back_after_re_arm(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.05, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        rig.drive(2).restart()
        states = run(rig, 0.2)
        assert states[-1].health[1] == Health.FAULT
        assert "restarted" in states[-1].health_reason[1] or "jumped" in states[-1].health_reason[1]
        plant.clear_fault(1)
        end = run(rig, 0.5)[-1]
        assert np.all(end.health == Health.OK), end.health_reason
        assert rig.drive(2).enabled


def test_a_stall_past_the_watchdog_stops_the_drives_and_the_driver_enables_them_again(
    kind: str,
) -> None:
    with modbus_rig(kind, timeout_s=0.02, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        rig.stall(0.5)  # watchdog_s = 0.1: every drive stops by itself
        for unit in (1, 2):
            assert rig.drive(unit).watchdog_trips == 1
            assert not rig.drive(unit).enabled
        end = run(rig, 0.5)[-1]
        assert bus_of(rig).watchdog_rearms == 1
        np.testing.assert_allclose(end.joint_velocity, rpm_step_rad_s(WHEEL_RAD_S), rtol=0.02)


def test_a_drive_that_refuses_its_targets_is_faulted_with_its_reason_and_stopped(
    kind: str,
) -> None:
    with modbus_rig(kind, timeout_s=0.05, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        rig.drive(2).refuse_target_writes(3)
        states = run(rig, 0.5)
        reason = states[-1].health_reason[1]
        assert states[-1].health[1] == Health.FAULT
        assert "illegal data value (exception 3)" in reason
        assert "0x2088" in reason
        assert states[-1].health[0] == Health.OK
        # The zero targets are refused too, but the disable step still went out.
        assert not rig.drive(2).enabled
        assert abs(rig.drive(2).speed_rad_s(0)) < 0.05
        assert "zero targets" in plant.stop_failures["agv-1"]


def test_a_drive_that_refuses_every_stop_step_is_left_to_its_watchdog(kind: str) -> None:
    with modbus_rig(kind, timeout_s=0.05, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        rig.drive(2).refuse_every_write(4)
        states = run(rig, 0.5)
        assert states[-1].health[1] == Health.FAULT
        failure = plant.stop_failures["agv-1"]
        assert "zero targets" in failure
        assert "control = 7" in failure
        assert "server device failure (exception 4)" in failure
        # No frame reaches the drive any more, so its own watchdog (0.1 s) stopped it,
        # though the other drive's traffic goes on.
        assert rig.drive(2).watchdog_trips == 1
        assert not rig.drive(2).enabled
        assert abs(rig.drive(2).speed_rad_s(0)) < 0.05
        assert rig.drive(1).enabled
        assert states[-1].health[0] == Health.OK


def test_slow_but_answered_replies_make_the_robots_stale_not_slower(kind: str) -> None:
    # Wall clock, as on hardware: replies take 0.8 × the timeout; one drive, whose own
    # watchdog (0.5 s) is fed by every frame, so it must never be re-enabled.
    settings = HardwareConfig(watchdog_s=0.5)
    with modbus_rig(
        kind,
        n=1,
        wall=True,
        settings=settings,
        timeout_s=0.05,
        retries=0,
        cycle_overrun_margin_s=0.03,
    ) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        rig.drive(1).set_delay(0.04)
        states = run(rig, 1.0, period_s=0.05)
        late = [s for s in states[2:] if s.health[0] == Health.STALE]
        assert late, [s.health_reason for s in states]
        assert "bus 'line': cycle took" in late[-1].health_reason[0]
        assert "period 50 ms" in late[-1].health_reason[0]
        assert bus_of(rig).watchdog_rearms == 0
        assert rig.drive(1).watchdog_trips == 0
        assert rig.drive(1).speed_rad_s(0) > 0.95 * rpm_step_rad_s(WHEEL_RAD_S)


def test_open_refuses_a_line_whose_answered_replies_outlast_the_watchdog(kind: str) -> None:
    settings = HardwareConfig(watchdog_s=0.2)
    with modbus_rig(kind, n=1, wall=True, settings=settings, timeout_s=0.1, retries=0) as rig:
        rig.drive(1).set_delay(0.08)
        with pytest.raises(DriverError, match=r"replies take \d+ ms .* watchdog_s"):
            rig.plant.configure()


def test_reads_between_slow_writes_feed_the_watchdog_so_the_drive_is_not_re_enabled(
    kind: str,
) -> None:
    # A slow cycle: 0.45 s between two target writes, a read in between. The drive's
    # watchdog (0.5 s) counts from the last frame (the read), so it never tripped and must
    # not get zero targets and an enable again.
    settings = HardwareConfig(watchdog_s=0.5)
    with modbus_rig(kind, n=1, settings=settings, timeout_s=0.05, retries=0) as rig:
        plant = rig.plant
        plant.configure()
        plant.activate()
        run(rig, 0.3)
        for _ in range(3):
            plant.write(forward(plant))
            rig.stall(0.3)
            plant.read()
            rig.stall(0.15)
        plant.write(forward(plant))
        assert bus_of(rig).watchdog_rearms == 0
        assert rig.drive(1).watchdog_trips == 0
        assert rig.drive(1).speed_rad_s(0) > 0.95 * rpm_step_rad_s(WHEEL_RAD_S)
