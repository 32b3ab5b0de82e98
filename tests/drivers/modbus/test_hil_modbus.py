"""The hardware plant and the Modbus driver against emulated ZLAC8015D drives.

Everything goes through pymodbus and Modbus frames (loopback TCP, RTU over a pty in the
RTU tests) to the emulated drives; their motors are what moves.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from herdsman.config.hardware import HardwareConfig
from herdsman.controller.hal.types import Health
from herdsman.drivers.errors import DeviceFaultError, DriverError
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.hil import check_emergency_stop
from tests.drivers.modbus.rig import WHEEL_RAD_S, drive, drive_of, forward, make_plant


@pytest.fixture
def plant() -> Iterator[EmulatedHardwarePlant]:
    made = make_plant(3, timeout_s=0.02, retries=1)
    made.configure()
    made.activate()
    yield made
    made.shutdown()


def test_every_drive_is_configured_and_enabled_at_activation(plant: EmulatedHardwarePlant) -> None:
    for unit in (1, 2, 3):
        emulated = drive_of(plant, unit)
        assert emulated.enabled
        assert emulated.mode == 3  # velocity mode
        assert emulated.comm_timeout_s == pytest.approx(0.1)  # [hardware] watchdog_s


def test_wheels_turn_at_the_commanded_speed_and_mirrored_axes_turn_backwards(
    plant: EmulatedHardwarePlant,
) -> None:
    end = drive(plant, 1.0, lambda _s: forward(plant))[-1]
    # 5 rad/s is 47.7 rpm, sent as 48 rpm (1 rpm steps): 0.6 % fast
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.01)
    assert drive_of(plant, 1).motors[0].velocity_rad_s > 4.9
    assert drive_of(plant, 1).motors[1].velocity_rad_s < -4.9
    assert np.all(end.health == Health.OK)


def test_a_silent_unit_times_out_its_robot_is_faulted_and_the_others_go_on(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.2, lambda _s: forward(plant))
    drive_of(plant, 2).injection.silent = True
    started = time.perf_counter()
    states = drive(plant, 0.1, lambda _s: forward(plant))
    wall_s = time.perf_counter() - started
    assert states[1].health[1] == Health.STALE
    end = states[-1]
    assert end.health[1] == Health.FAULT
    assert end.health_reason[1].startswith("robot 'agv-1' joint 'wheel_left' (line id 2)")
    assert "no reply for 3 cycles" in end.health_reason[1]
    assert list(end.health[[0, 2]]) == [Health.OK, Health.OK]
    # real timeouts: each missed transaction waited timeout × (retries + 1) = 0.04 s, and
    # the fault came within missed_reads_to_fault cycles of that budget
    assert 0.1 < wall_s < 5.0
    joint = plant.spec.joint_indices("wheel_left")[1]
    frozen = states[0].joint_position[joint]
    assert all(state.joint_position[joint] == frozen for state in states[1:])
    others = plant.spec.joint_indices("wheel_left")[[0, 2]]
    assert np.all(end.joint_velocity[others] > 4.5)
    # recovery after re-arm, from the measured state
    drive_of(plant, 2).injection.silent = False
    pose = plant.read().position_xy_m[1].copy()
    plant.clear_fault(1)
    resumed = drive(plant, 0.5, lambda _s: forward(plant))
    assert resumed[0].health[1] == Health.OK
    np.testing.assert_allclose(resumed[0].position_xy_m[1], pose, atol=1e-3)
    assert resumed[-1].joint_velocity[joint] > 4.5


def test_an_over_current_fault_is_latched_with_its_reason_and_rearm_recovers(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.2, lambda _s: forward(plant))
    emulated = drive_of(plant, 3)
    emulated.fault_persists = True
    plant.emulated_buses["line"].hardware_fault(3)
    states = drive(plant, 0.1, lambda _s: forward(plant))
    assert states[1].health[2] == Health.FAULT
    assert states[1].health_reason[2] == (
        "robot 'agv-2' joint 'wheel_left' (line id 3): over-current (fault code 0x0004)"
    )
    assert not emulated.enabled
    # the cause is still there: re-arm refuses and says why
    with pytest.raises(DeviceFaultError, match=r"still faulted after fault reset.*over-current"):
        plant.clear_fault(2)
    assert plant.read().health[2] == Health.FAULT
    emulated.fault_persists = False
    plant.clear_fault(2)
    assert emulated.enabled
    assert emulated.fault_codes == [0, 0]
    resumed = drive(plant, 0.5, lambda _s: forward(plant))
    assert resumed[-1].health[2] == Health.OK
    assert resumed[-1].joint_velocity[plant.spec.joint_indices("wheel_left")[2]] > 4.5


def test_an_exception_code_on_a_read_register_is_named_and_isolates_the_robot(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.1, lambda _s: forward(plant))
    drive_of(plant, 1).injection.register_exceptions[0x20AB] = 2
    states = drive(plant, 0.1, lambda _s: forward(plant))
    bus = plant.buses[0]
    assert "unit 1: illegal data address (exception 2) reading 0x20A5" in bus.last_errors  # type: ignore[attr-defined]
    assert states[-1].health[0] == Health.FAULT
    assert list(states[-1].health[1:]) == [Health.OK, Health.OK]


def test_delayed_answers_are_timeouts_never_values(plant: EmulatedHardwarePlant) -> None:
    drive(plant, 0.1, lambda _s: forward(plant))
    drive_of(plant, 1).injection.delay_s = 0.1  # > timeout × (retries + 1) = 0.04 s
    states = drive(plant, 0.2, lambda _s: forward(plant))
    # Late replies are answered in turn by the server, so whether three misses come in a
    # row depends on the machine's timing; that every delayed reply is a miss does not.
    missed = [state for state in states if state.health[0] != Health.OK]
    assert missed, "the delayed unit was never reported"
    assert all("no reply" in state.health_reason[0] for state in missed)
    # a reply that does come is a real (late) reading: forward only, never garbage or 0
    joint = plant.spec.joint_indices("wheel_left")[0]
    positions = np.array([state.joint_position[joint] for state in states])
    assert np.all(np.diff(positions) >= 0)
    assert positions[-1] - positions[0] < WHEEL_RAD_S * 1.0
    drive_of(plant, 1).injection.delay_s = 0.0
    time.sleep(0.15)  # late replies drain
    plant.clear_fault(0)
    assert drive(plant, 0.3, lambda _s: forward(plant))[-1].health[0] == Health.OK


def test_a_drive_that_restarts_is_noticed_and_its_jumped_position_never_passed_on(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.5, lambda _s: forward(plant))
    before = plant.read()
    drive_of(plant, 2).restart()  # mode 0, disabled, encoder counts from 0 again
    states = drive(plant, 0.1, lambda _s: forward(plant))
    assert states[1].health[1] == Health.FAULT
    assert "drive restarted" in states[1].health_reason[1] or (
        "position jumped" in states[1].health_reason[1]
    )
    left = plant.spec.joint_indices("wheel_left")[1]
    # the reset encoder (≈ 0) never reached the joint values, so odometry did not jump
    assert all(abs(s.joint_position[left] - before.joint_position[left]) < 0.5 for s in states)
    np.testing.assert_allclose(states[-1].position_xy_m[1], before.position_xy_m[1], atol=0.05)
    assert list(states[-1].health[[0, 2]]) == [Health.OK, Health.OK]
    plant.clear_fault(1)
    assert drive_of(plant, 2).mode == 3
    assert drive_of(plant, 2).enabled
    resumed = drive(plant, 0.3, lambda _s: forward(plant))
    assert resumed[-1].health[1] == Health.OK
    np.testing.assert_allclose(resumed[0].position_xy_m[1], states[-1].position_xy_m[1], atol=1e-3)


def test_a_stalled_loop_trips_the_drive_watchdog_and_the_driver_enables_again(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.3, lambda _s: forward(plant))
    plant.advance(plant.read().time_s + 0.5)  # no frames for 0.5 s; the watchdog is 0.1 s
    for unit in (1, 2, 3):
        assert drive_of(plant, unit).watchdog_trips == 1
        assert not drive_of(plant, unit).enabled
        assert abs(drive_of(plant, unit).motors[0].velocity_rad_s) < 0.05
    end = drive(plant, 0.5, lambda _s: forward(plant))[-1]
    assert plant.buses[0].watchdog_rearms == 1  # type: ignore[attr-defined]
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.01)


@pytest.mark.parametrize("stop", ["torque_off", "zero_goal"])
def test_stop_leaves_the_drives_as_the_team_file_says(stop: str) -> None:
    plant = make_plant(2, settings=HardwareConfig(stop=stop))  # type: ignore[arg-type]
    try:
        plant.configure()
        plant.activate()
        drive(plant, 0.3, lambda _s: forward(plant))
        plant.deactivate()
        for unit in (1, 2):
            emulated = drive_of(plant, unit)
            assert emulated.targets_raw == [0, 0]
            assert emulated.enabled == (stop == "zero_goal")
    finally:
        plant.shutdown()


@pytest.mark.parametrize("stop", ["torque_off", "zero_goal"])
def test_emergency_stop_in_every_state_runs_the_disable_sequence_or_zeroes_targets(
    stop: str,
) -> None:
    def safe(plant: EmulatedHardwarePlant) -> None:
        for unit in (1, 2):
            emulated = drive_of(plant, unit)
            assert emulated.targets_raw == [0, 0]
            assert emulated.enabled == (stop == "zero_goal")

    check_emergency_stop(
        lambda: make_plant(2, settings=HardwareConfig(stop=stop)),  # type: ignore[arg-type]
        lambda p, s: drive(p, s, lambda _s: forward(p)),
        safe,
    )


def test_a_nan_goal_is_never_written() -> None:
    plant = make_plant(1)
    try:
        plant.configure()
        plant.activate()
        drive(plant, 0.1, lambda _s: forward(plant, float("nan")))
        assert drive_of(plant, 1).targets_raw == [0, 0]
    finally:
        plant.shutdown()


def test_a_timeout_budget_longer_than_the_watchdog_is_refused_at_configure() -> None:
    plant = make_plant(1, timeout_s=0.1, retries=1, settings=HardwareConfig(watchdog_s=0.1))
    with pytest.raises(DriverError, match=r"timeout_s × \(retries \+ 1\) = 0.200 s"):
        plant.configure()
    plant.shutdown()


def test_a_missing_unit_is_named_at_configure() -> None:
    plant = make_plant(2, timeout_s=0.01, retries=0)
    drive_of(plant, 2).injection.silent = True
    with pytest.raises(DriverError, match=r"unit 2 \(robot 'agv-1'.*no reply to the probe"):
        plant.configure()
    plant.shutdown()


def test_modbus_rtu_over_a_pty_drives_and_isolates_a_silent_unit() -> None:
    plant = make_plant(2, protocol="modbus_rtu", timeout_s=0.05, retries=0)
    try:
        plant.configure()
        plant.activate()
        assert plant.emulated_buses["line"].bus_config.port.startswith("/dev/pts/")
        end = drive(plant, 0.4, lambda _s: forward(plant))[-1]
        np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.01)
        drive_of(plant, 1).injection.silent = True
        end = drive(plant, 0.1, lambda _s: forward(plant))[-1]
        # the other robot goes on (on a loaded machine a reply may come late: stale at worst)
        assert end.health[0] == Health.FAULT
        assert end.health[1] != Health.FAULT
        assert "no reply for 3 cycles" in end.health_reason[0]
    finally:
        plant.shutdown()
