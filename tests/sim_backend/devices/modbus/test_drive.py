"""The emulated Modbus drive: register rules, motor lag, watchdog, faults, restart, threads."""

from __future__ import annotations

import math
import threading

import pytest

from herdsman.drivers.modbus.register_map import load_map
from herdsman.sim_backend.devices.modbus.drive import EmulatedDrive
from tests.contract.leaks import leaked_threads
from tests.drivers.modbus.rig import make_plant

ZLAC = load_map("ZLAC8015D")


def enabled_drive() -> EmulatedDrive:
    drive = EmulatedDrive(1, ZLAC, [0.05, 0.05])
    assert drive.write(0x200D, [3]) == 0
    assert drive.write(0x200E, [0x08]) == 0
    return drive


def test_registers_power_up_and_refuse_what_the_drive_refuses() -> None:
    drive = EmulatedDrive(1, ZLAC, [0.05, 0.05])
    assert drive.read(0x200D, 2) == [0, 0]  # no mode, control word 0
    assert drive.write(0x200D, [9]) == 3  # no such mode: illegal data value
    assert drive.write(0x200E, [0x42]) == 3
    assert drive.write(0x2088, [0x1000]) == 3  # 4096 rpm is beyond ±3000
    assert drive.write(0x20AB, [1]) == 2  # read-only
    assert drive.write(0x20A7, [1]) == 2
    assert drive.read(0x2050, 1) == 2  # nothing there


def test_the_motor_follows_its_target_with_the_first_order_lag_only_while_enabled() -> None:
    drive = EmulatedDrive(1, ZLAC, [0.05, 0.05])
    assert drive.write(0x2080, [0, 0, 0, 0]) == 0  # no acceleration/deceleration ramp
    drive.write(0x2088, [60, (-60) & 0xFFFF])  # stored while disabled
    drive.advance(0.5)
    assert drive.motors[0].velocity_rad_s == 0.0
    drive.write(0x200D, [3])
    drive.write(0x200E, [0x08])
    drive.advance(0.55)  # one time constant
    target = 2 * math.pi  # 60 rpm
    assert drive.motors[0].velocity_rad_s == pytest.approx(target * (1 - math.exp(-1)))
    drive.advance(1.5)
    words = drive.read(0x20A5, 8)
    assert isinstance(words, list)
    assert words[6] == 600
    assert words[7] == (-600) & 0xFFFF
    counts = (words[2] << 16) | words[3]
    assert counts == round(drive.motors[0].position_rad / (2 * math.pi / 16384))


def test_the_comm_watchdog_stops_the_drive_in_emulated_time() -> None:
    drive = enabled_drive()
    drive.write(0x2000, [100])  # 100 ms
    drive.write(0x2088, [60, 60])
    drive.advance(0.09)
    assert drive.enabled
    drive.advance(0.5)
    assert not drive.enabled
    assert drive.watchdog_trips == 1
    assert drive.targets_raw == [0, 0]


def test_a_fault_disables_and_a_fault_reset_clears_it_unless_it_persists() -> None:
    drive = enabled_drive()
    drive.inject_fault(1, "motor over-temperature")
    assert drive.read(0x20A5, 2) == [0, 0x0400]
    assert not drive.enabled
    drive.fault_persists = True
    drive.write(0x200E, [0x06])
    drive.write(0x200E, [0x08])
    assert not drive.enabled
    drive.fault_persists = False
    drive.write(0x200E, [0x06])
    drive.write(0x200E, [0x08])
    assert drive.enabled
    assert drive.fault_codes == [0, 0]


def test_a_restart_resets_mode_enable_watchdog_and_encoder() -> None:
    drive = enabled_drive()
    drive.write(0x2000, [100])
    drive.write(0x2088, [60, 60])
    drive.advance(0.05)
    drive.advance(0.06)
    drive.restart()
    assert drive.read(0x200D, 2) == [0, 0]
    assert drive.read(0x2000, 1) == [0]
    assert drive.read(0x20A7, 2) == [0, 0]
    assert not drive.enabled


@pytest.mark.parametrize("protocol", ["modbus_tcp", "modbus_rtu"])
@pytest.mark.parametrize("configure", [False, True])
def test_the_emulator_leaves_no_thread_behind(protocol: str, configure: bool) -> None:
    before = set(threading.enumerate())
    plant = make_plant(1, protocol=protocol)
    if configure:
        plant.configure()
        plant.activate()
        assert any(t.name == "modbus emulator line" for t in threading.enumerate())
    plant.shutdown()
    assert leaked_threads(before) == []


def test_the_speed_reference_ramps_and_slows_to_rest_before_reversing() -> None:
    drive = enabled_drive()
    assert drive.write(0x2080, [1000, 1000, 500, 500]) == 0  # accel 1 s, decel 0.5 s per 3000 rpm
    drive.write(0x2088, [300, 300])
    drive.advance(0.05)
    rpm = 60 / (2 * math.pi)
    assert drive.motors[0].reference_rad_s * rpm == pytest.approx(150.0)
    drive.advance(0.2)
    assert drive.motors[0].reference_rad_s * rpm == pytest.approx(300.0)
    drive.write(0x2088, [(-300) & 0xFFFF, 300])
    drive.advance(0.225)  # 25 ms of deceleration: 150 rpm down
    assert drive.motors[0].reference_rad_s * rpm == pytest.approx(150.0)
    drive.advance(0.25 + 0.05 + 0.1)  # to rest (50 ms), then 100 ms of acceleration
    assert drive.motors[0].reference_rad_s * rpm == pytest.approx(-300.0)
    assert drive.motors[1].reference_rad_s * rpm == pytest.approx(300.0)


def test_temperatures_rise_with_running_and_bus_voltage_matches_faults() -> None:
    drive = enabled_drive()
    words = drive.read(0x20A4, 1)
    assert words == [(25 << 8) | 25]
    assert drive.read(0x20B0, 1) == [250]
    drive.write(0x2088, [3000, 0])
    drive.advance(1800.0)
    hot = drive.read(0x20A4, 1)
    assert isinstance(hot, list)
    assert 35 <= hot[0] >> 8 <= 40
    assert hot[0] & 0xFF == 25
    assert drive.read(0x20A1, 1) == [2400]
    drive.inject_fault(1, "under-voltage")
    assert drive.read(0x20A1, 1) == [1600]
