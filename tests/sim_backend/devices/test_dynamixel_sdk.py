"""The emulated servos seen through dynamixel-sdk itself, in process, on simulated time."""

from __future__ import annotations

import math

import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.control_table import (
    HardwareError,
    Item,
    OperatingMode,
    model_by_name,
)
from herdsman.drivers.dynamixel.protocol import ALERT_BIT, ErrorCode
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo
from tests.sim_backend.devices.conftest import MakeBus

OK = sdk.COMM_SUCCESS
VELOCITY_UNIT_RAD_S = 0.229 * 2 * math.pi / 60


def test_ping_read_and_write(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1, 2), model="XL430-W250")
    assert bus.packet.ping(bus.port, 1) == (1060, OK, 0)
    assert bus.packet.ping(bus.port, 7)[1] == sdk.COMM_RX_TIMEOUT
    assert bus.packet.read2ByteTxRx(bus.port, 2, 0) == (1060, OK, 0)
    assert bus.packet.read1ByteTxRx(bus.port, 2, 6) == (46, OK, 0)
    assert bus.write1(2, 65, 1) == (OK, 0)
    assert bus.packet.read1ByteTxRx(bus.port, 2, 65) == (1, OK, 0)
    assert bus.servo(2).value(Item.LED) == 1


@pytest.mark.parametrize(
    ("address", "data", "error"),
    [
        (11, [1], ErrorCode.ACCESS),  # EEPROM with torque on
        (0, [0, 0], ErrorCode.ACCESS),  # read only
        (14, [0], ErrorCode.ACCESS),  # undefined address
        (104, [1, 0], ErrorCode.DATA_LENGTH),  # half of Goal Velocity
        (68, [3], ErrorCode.DATA_RANGE),  # Status Return Level 0–2
        (104, list((201).to_bytes(4, "little")), ErrorCode.DATA_LIMIT),  # > Velocity Limit 200
        (116, list((4096).to_bytes(4, "little")), ErrorCode.DATA_LIMIT),  # > Max Position Limit
    ],
)
def test_writes_the_device_refuses(
    make_bus: MakeBus, address: int, data: list[int], error: int
) -> None:
    bus = make_bus(ids=(1,))
    assert bus.write1(1, 64, 1) == (OK, 0)
    before = bus.packet.readTxRx(bus.port, 1, 0, 147)[0]
    assert bus.packet.writeTxRx(bus.port, 1, address, len(data), data) == (OK, error)
    after = bus.packet.readTxRx(bus.port, 1, 0, 147)[0]
    assert before[:120] == after[:120]  # nothing changed


def test_eeprom_is_writable_with_torque_off(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    assert bus.write1(1, 11, OperatingMode.VELOCITY) == (OK, 0)
    assert bus.write4(1, 44, 300) == (OK, 0)
    assert bus.write1(1, 11, 2) == (OK, ErrorCode.DATA_RANGE)  # no mode 2
    assert bus.servo(1).operating_mode == OperatingMode.VELOCITY


def test_goals_wait_for_torque_and_the_velocity_loop_lags(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 11, OperatingMode.VELOCITY)
    assert bus.write4(1, 104, 100) == (OK, 0)  # stored with torque off
    bus.run(1.0)
    assert bus.read4_signed(1, 128)[0] == 0
    assert bus.read4_signed(1, 132)[0] == 0
    bus.write1(1, 64, 1)
    bus.run(0.05)  # one time constant
    velocity = bus.read4_signed(1, 128)[0]
    assert 100 * (1 - math.exp(-1)) - 2 <= velocity <= 100 * (1 - math.exp(-1)) + 2
    bus.run(0.5)
    assert bus.read4_signed(1, 128)[0] == 100
    assert bus.packet.read1ByteTxRx(bus.port, 1, 122)[0] == 1  # Moving
    # The shaft turned at the goal: ticks = ∫ω dt.
    turned = bus.servo(1).shaft_position_rad
    assert bus.read4_signed(1, 132)[0] == round(turned / (2 * math.pi / 4096)) % 4096


def test_position_mode_reaches_the_goal_within_the_profile_velocity(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 64, 1)
    bus.write4(1, 112, 20)  # Profile Velocity: 20 × 0.229 rpm
    bus.write4(1, 116, 3000)
    peak = 0
    for _ in range(40):
        bus.run(0.25)
        peak = max(peak, bus.read4_signed(1, 128)[0])
    assert peak == 20
    assert abs(bus.read4_signed(1, 132)[0] - 3000) <= 2
    assert bus.packet.read1ByteTxRx(bus.port, 1, 123)[0] & 0x01  # in position


def test_extended_position_counts_turns(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 11, OperatingMode.EXTENDED_POSITION)
    bus.write1(1, 64, 1)
    assert bus.write4(1, 116, -10_000) == (OK, 0)
    bus.run(5.0)
    assert abs(bus.read4_signed(1, 132)[0] + 10_000) <= 2
    assert bus.servo(1).shaft_position_rad == pytest.approx(-10_000 * 2 * math.pi / 4096, abs=0.01)


def test_current_mode_accelerates_the_inertia(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 11, OperatingMode.CURRENT)
    bus.write1(1, 64, 1)
    assert bus.packet.write2ByteTxRx(bus.port, 1, 102, 200) == (OK, 0)  # 200 × 2.69 mA
    bus.run(0.01)
    model = model_by_name("XM430-W350")
    torque = 200 * 0.00269 * model.torque_n_m_per_a
    inertia = 0.05 * model.stall_torque_n_m / model.no_load_speed_rad_s  # default τ_m 50 ms
    early = bus.read4_signed(1, 128)[0] * VELOCITY_UNIT_RAD_S
    assert early == pytest.approx(torque / inertia * 0.01, rel=0.1)
    assert bus.packet.read2ByteTxRx(bus.port, 1, 126)[0] == 200
    bus.run(2.0)
    # Unloaded, a constant current accelerates the shaft until the supply runs out: ω₀.
    late = bus.read4_signed(1, 128)[0] * VELOCITY_UNIT_RAD_S
    assert late == pytest.approx(model.no_load_speed_rad_s, rel=0.02)
    assert bus.packet.read2ByteTxRx(bus.port, 1, 126)[0] < 20
    # A load as large as the commanded torque: the shaft slows until the motor line gives
    # that torque, τ_s (1 − ω/ω₀) = τ, and holds that speed.
    bus.servo(1).external_torque_n_m = -torque
    bus.run(2.0)
    loaded = bus.read4_signed(1, 128)[0] * VELOCITY_UNIT_RAD_S
    expected = model.no_load_speed_rad_s * (1 - torque / model.stall_torque_n_m)
    assert loaded == pytest.approx(expected, rel=0.03)


def test_pwm_mode_and_reversed_drive_mode(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 10, 1)  # reverse
    bus.write1(1, 11, OperatingMode.PWM)
    bus.write1(1, 64, 1)
    bus.packet.write2ByteTxRx(bus.port, 1, 100, 885)  # full duty
    bus.run(1.0)
    velocity = bus.read4_signed(1, 128)[0]
    assert velocity * VELOCITY_UNIT_RAD_S == pytest.approx(
        model_by_name("XM430-W350").no_load_speed_rad_s, rel=0.02
    )
    assert bus.servo(1).shaft_velocity_rad_s < 0  # reversed: the shaft turns the other way


def test_group_sync_write_read_and_fast_sync_read(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1, 2, 3))
    write = sdk.GroupSyncWrite(bus.port, bus.packet, 104, 4)
    torque = sdk.GroupSyncWrite(bus.port, bus.packet, 64, 1)
    for device_id in (1, 2, 3):
        bus.servo(device_id).set_value(Item.OPERATING_MODE, OperatingMode.VELOCITY)
        assert write.addParam(device_id, list((10 * device_id).to_bytes(4, "little")))
        assert torque.addParam(device_id, [1])
    assert torque.txPacket() == OK
    assert write.txPacket() == OK
    bus.run(1.0)
    read = sdk.GroupSyncRead(bus.port, bus.packet, 126, 10)
    for device_id in (1, 2, 3):
        read.addParam(device_id)
    assert read.txRxPacket() == OK
    assert [read.getData(i, 128, 4) for i in (1, 2, 3)] == [10, 20, 30]
    positions = [read.getData(i, 132, 4) for i in (1, 2, 3)]
    assert read.fastSyncRead() == OK
    assert [read.getData(i, 128, 4) for i in (1, 2, 3)] == [10, 20, 30]
    assert [read.getData(i, 132, 4) for i in (1, 2, 3)] == positions


def test_fast_sync_read_fails_on_firmware_without_it(make_bus: MakeBus) -> None:
    model = model_by_name("XM430-W350")
    servos = [EmulatedServo(1, model), EmulatedServo(2, model, firmware_version=44)]
    bus = make_bus(servos=servos)
    read = sdk.GroupSyncRead(bus.port, bus.packet, 132, 4)
    read.addParam(1)
    read.addParam(2)
    assert read.txRxPacket() == OK
    assert read.fastSyncRead() != OK


def test_group_bulk_read(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1, 2))
    read = sdk.GroupBulkRead(bus.port, bus.packet)
    assert read.addParam(1, 144, 2)
    assert read.addParam(2, 0, 2)
    assert read.txRxPacket() == OK
    assert read.getData(1, 144, 2) == 120  # 12.0 V
    assert read.getData(2, 0, 2) == 1020


def test_reg_write_waits_for_action(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    assert bus.packet.regWriteTxRx(bus.port, 1, 65, 1, [1]) == (OK, 0)
    assert bus.packet.read1ByteTxRx(bus.port, 1, 69)[0] == 1  # Registered Instruction
    assert bus.servo(1).value(Item.LED) == 0
    assert bus.packet.action(bus.port, 1) == OK
    assert bus.servo(1).value(Item.LED) == 1


def test_hardware_error_latches_until_reboot(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1, 2))
    bus.write1(1, 64, 1)
    bus.write1(1, 65, 1)
    bus.chain.faults.overheat(1)
    value, result, error = bus.packet.read1ByteTxRx(bus.port, 1, 70)
    assert (value, result) == (HardwareError.OVERHEATING, OK)
    assert error & ALERT_BIT
    assert bus.packet.read1ByteTxRx(bus.port, 1, 64)[0] == 0  # torque cleared
    assert bus.packet.ping(bus.port, 1)[2] & ALERT_BIT
    assert bus.packet.ping(bus.port, 2)[2] == 0
    assert bus.write1(1, 64, 1) == (OK, ALERT_BIT | ErrorCode.RESULT_FAIL)
    assert bus.packet.read1ByteTxRx(bus.port, 1, 146)[0] > 80  # above Temperature Limit
    assert bus.packet.reboot(bus.port, 1) == (OK, ALERT_BIT)  # answered, then rebooted
    assert bus.packet.read1ByteTxRx(bus.port, 1, 70) == (0, OK, 0)
    assert bus.packet.read1ByteTxRx(bus.port, 1, 65)[0] == 0  # RAM back to initial values
    assert bus.write1(1, 64, 1) == (OK, 0)


def test_bus_watchdog_trips_refuses_goals_and_clears(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1, 2))
    bus.write1(1, 11, OperatingMode.VELOCITY)
    bus.write1(1, 64, 1)
    bus.write4(1, 104, 50)
    assert bus.write1(1, 98, 5) == (OK, 0)  # 100 ms
    for _ in range(10):  # commands keep coming: no trip
        bus.run(0.05)
        assert bus.write4(1, 104, 50) == (OK, 0)
    for _ in range(5):  # traffic to another servo does not feed servo 1's watchdog
        bus.run(0.03)
        bus.packet.ping(bus.port, 2)
    value, result, _ = bus.packet.read1ByteTxRx(bus.port, 1, 98)
    assert (value, result) == (0xFF, OK)  # −1: tripped
    assert bus.read4_signed(1, 128)[0] == 0
    assert bus.read4_signed(1, 104)[0] == 0
    assert bus.write4(1, 104, 50) == (OK, ErrorCode.DATA_RANGE)
    assert bus.write1(1, 98, 5) == (OK, ErrorCode.DATA_RANGE)  # only 0 clears it
    assert bus.write1(1, 98, 0) == (OK, 0)
    assert bus.write4(1, 104, 50) == (OK, 0)
    bus.run(0.5)
    assert bus.read4_signed(1, 128)[0] == 50


def test_status_return_level(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    assert bus.write1(1, 68, 1) == (OK, 0)  # answered: level 2 when it arrived
    assert bus.write1(1, 65, 1)[0] == sdk.COMM_RX_TIMEOUT  # applied, but no status
    assert bus.packet.read1ByteTxRx(bus.port, 1, 65) == (1, OK, 0)
    bus.packet.write1ByteTxOnly(bus.port, 1, 68, 0)
    assert bus.packet.read1ByteTxRx(bus.port, 1, 65)[1] == sdk.COMM_RX_TIMEOUT
    assert bus.packet.ping(bus.port, 1) == (1020, OK, 0)  # ping is always answered


def test_a_servo_at_another_baud_rate_is_deaf_until_the_port_matches(make_bus: MakeBus) -> None:
    model = model_by_name("XL430-W250")
    servos = [EmulatedServo(1, model), EmulatedServo(2, model, baud_rate_bps=57_600)]
    bus = make_bus(servos=servos)
    assert bus.packet.ping(bus.port, 2)[1] == sdk.COMM_RX_TIMEOUT
    assert bus.port.setBaudRate(57_600)
    assert bus.packet.ping(bus.port, 2) == (1060, OK, 0)
    assert bus.packet.ping(bus.port, 1)[1] == sdk.COMM_RX_TIMEOUT


def test_changing_the_id_and_factory_reset_and_clear(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    assert bus.write1(1, 7, 9) == (OK, 0)
    assert bus.packet.ping(bus.port, 9)[:2] == (1020, OK)
    assert bus.chain.ids == (9,)
    assert bus.packet.factoryReset(bus.port, 9, 0x02) == (OK, 0)  # keeps id and baud rate
    assert bus.packet.read1ByteTxRx(bus.port, 9, 9) == (250, OK, 0)  # RDT back to default
    bus.servo(9).set_value(Item.OPERATING_MODE, OperatingMode.EXTENDED_POSITION)
    bus.write1(9, 64, 1)
    bus.write4(9, 116, 9000)
    bus.run(4.0)
    assert abs(bus.read4_signed(9, 132)[0] - 9000) <= 2
    bus.write1(9, 64, 0)
    bus.run(1.0)
    assert bus.packet.clearMultiTurn(bus.port, 9) == (OK, 0)
    assert 0 <= bus.read4_signed(9, 132)[0] < 4096


def test_the_stuck_fault_holds_the_shaft(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.write1(1, 11, OperatingMode.VELOCITY)
    bus.write1(1, 64, 1)
    bus.chain.faults.stuck(1)
    bus.write4(1, 104, 100)
    bus.run(1.0)
    assert bus.read4_signed(1, 128)[0] == 0
    assert bus.read4_signed(1, 132)[0] == 0
    stall_units = round(2.3 / 0.00269)
    assert bus.packet.read2ByteTxRx(bus.port, 1, 126)[0] == stall_units
    bus.chain.faults.clear()
    bus.run(0.5)
    assert bus.read4_signed(1, 128)[0] == 100
