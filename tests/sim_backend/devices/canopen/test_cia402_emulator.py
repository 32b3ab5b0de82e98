"""The emulated CiA 402 drive: its state machine, and its node on the virtual bus."""

from __future__ import annotations

import time
from collections.abc import Iterator
from types import SimpleNamespace

import can
import canopen
import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.drivers.canopen.codec import decode_emcy
from herdsman.drivers.canopen.objects import Command, DriveState, Obj
from herdsman.sim_backend.devices.canopen.drive import Cia402Drive, DriveMotor
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

_PARAMETERS = {
    (Obj.FEED_CONSTANT, 1): 65536,
    (Obj.FEED_CONSTANT, 2): 1,
    (Obj.RATED_TORQUE, 0): 640,
    (Obj.MAX_PROFILE_VELOCITY, 0): 3276800,
    (Obj.PROFILE_VELOCITY, 0): 1638400,
    (Obj.MAX_TORQUE, 0): 3000,
    (Obj.QUICK_STOP_OPTION, 0): 6,
}


def _drive() -> Cia402Drive:
    return Cia402Drive(lambda i, s: _PARAMETERS.get((i, s), 0), motor=DriveMotor())


def _enable(drive: Cia402Drive) -> None:
    for command in (Command.SHUTDOWN, Command.SWITCH_ON, Command.ENABLE_OPERATION):
        drive.write_controlword(command)


def test_the_state_machine_follows_cia_402() -> None:
    drive = _drive()
    assert drive.state is DriveState.SWITCH_ON_DISABLED
    drive.write_controlword(Command.ENABLE_OPERATION)  # not allowed from here
    assert drive.state is DriveState.SWITCH_ON_DISABLED
    drive.write_controlword(Command.SHUTDOWN)
    assert drive.state is DriveState.READY_TO_SWITCH_ON
    drive.write_controlword(Command.SWITCH_ON)
    assert drive.state is DriveState.SWITCHED_ON
    drive.write_controlword(Command.ENABLE_OPERATION)
    assert drive.state is DriveState.OPERATION_ENABLED
    assert drive.statusword & 0x6F == 0x27
    drive.write_controlword(Command.QUICK_STOP)
    assert drive.state is DriveState.QUICK_STOP_ACTIVE
    drive.write_controlword(Command.ENABLE_OPERATION)  # 16, option code 6
    assert drive.state is DriveState.OPERATION_ENABLED
    drive.write_controlword(Command.DISABLE_VOLTAGE)
    assert drive.state is DriveState.SWITCH_ON_DISABLED


def test_velocity_mode_follows_the_motor_lag_and_power_off_coasts() -> None:
    drive = _drive()
    drive.mode = 3
    _enable(drive)
    drive.target_velocity_units = 65536  # one turn per second
    for _ in range(50):
        drive.step(0.001)
    assert drive.velocity_rad_s == pytest.approx(6.2832 * (1 - 2.718281828**-1), rel=1e-3)
    drive.write_controlword(Command.SHUTDOWN)
    before = drive.velocity_rad_s
    drive.step(0.05)
    assert drive.velocity_rad_s == pytest.approx(before / 2.718281828, rel=1e-3)
    assert drive.torque_n_m == 0.0


def test_profile_position_takes_a_set_point_on_the_rising_edge_of_bit_4() -> None:
    drive = _drive()
    drive.mode = 1
    _enable(drive)
    drive.target_position_units = 65536
    drive.write_controlword(0x2F)  # no edge yet
    for _ in range(200):
        drive.step(0.001)
    assert drive.angle_rad == pytest.approx(0.0, abs=1e-9)
    drive.write_controlword(0x3F)  # rising edge of bit 4, change set immediately
    assert drive.statusword & 0x1000  # set-point acknowledged
    for _ in range(2000):
        drive.step(0.001)
    assert drive.angle_rad == pytest.approx(6.2832, abs=1e-3)
    assert drive.statusword & 0x0400  # target reached


def test_a_fault_needs_a_rising_edge_of_bit_7_and_a_persistent_one_stays() -> None:
    drive = _drive()
    _enable(drive)
    drive.fault(0x2310, register=0x03, persistent=True)
    assert drive.state is DriveState.FAULT
    drive.write_controlword(Command.FAULT_RESET)
    assert drive.state is DriveState.FAULT
    drive.persistent_fault = False
    drive.write_controlword(Command.FAULT_RESET)  # bit 7 still high: no edge
    assert drive.state is DriveState.FAULT
    drive.write_controlword(0)
    drive.write_controlword(Command.FAULT_RESET)
    assert drive.state is DriveState.SWITCH_ON_DISABLED
    assert drive.error_code == 0


@pytest.fixture
def emulator() -> Iterator[CanOpenEmulatedBus]:
    clock = SimpleNamespace(now_s=0.0)
    bus = BusConfig(name="can", protocol="canopen", interface="socketcan", port="can0")
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="can", id=5))]
    made = CanOpenEmulatedBus(bus, devices, clock=lambda: clock.now_s)
    yield made
    made.close()


def _collect(bus: can.BusABC, seconds: float = 0.2) -> list[can.Message]:
    frames = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        message = bus.recv(timeout=0.01)
        if message is not None:
            frames.append(message)
    return frames


def test_a_node_answers_sdo_sends_tpdos_on_sync_and_heartbeats_on_the_emulated_clock(
    emulator: CanOpenEmulatedBus,
) -> None:
    assert emulator.bus_config.interface == "virtual"
    network = canopen.Network(can.Bus(interface="virtual", channel=emulator.bus_config.port))
    network.NOTIFIER_CYCLE = 0.02
    try:
        node = network.add_node(5, canopen.import_od("config/data/eds/herdsman_cia402.eds", 5))
        network.connect()
        assert node.sdo[Obj.DEVICE_TYPE].raw == 0x00020192
        node.sdo[Obj.PRODUCER_HEARTBEAT_TIME].raw = 10
        node.sdo[Obj.TPDO1_COMMUNICATION][2].raw = 1  # synchronous
        network.send_message(0, bytes((1, 5)))  # NMT start
        emulator.advance(0.05)
        network.sync.transmit()
    finally:
        network.disconnect()
    assert emulator.node(5).node.nmt.state == "OPERATIONAL"


def test_heartbeats_tpdos_and_emcys_reach_the_bus(emulator: CanOpenEmulatedBus) -> None:
    listener = can.Bus(interface="virtual", channel=emulator.bus_config.port)
    try:
        sdo = canopen.Network(listener)
        sdo.send_message(0x605, bytes((0x2B, 0x17, 0x10, 0, 10, 0, 0, 0)))  # 0x1017 = 10 ms
        sdo.send_message(0x605, bytes((0x2F, 0x00, 0x18, 2, 1, 0, 0, 0)))  # TPDO1 type 1
        sdo.send_message(0, bytes((1, 5)))  # NMT start
        emulator.advance(0.05)
        sdo.send_message(0x80, b"")  # SYNC
        emulator.hardware_fault(5)
        frames = _collect(listener)
    finally:
        listener.shutdown()
    ids = [frame.arbitration_id for frame in frames]
    assert ids.count(0x705) == 5  # heartbeats at 10 ms of emulated time, over 50 ms
    tpdos = [frame for frame in frames if frame.arbitration_id == 0x185]
    assert [len(frame.data) for frame in tpdos] == [2]  # factory mapping: statusword only
    emcy = [decode_emcy(f.data) for f in frames if f.arbitration_id == 0x85]
    assert emcy[-1].code == 0x4310
    assert emulator.node(5).drive.state is DriveState.FAULT


def test_profile_acceleration_limits_the_velocity_demand() -> None:
    parameters = dict(_PARAMETERS)
    parameters[(Obj.PROFILE_ACCELERATION, 0)] = 65536  # 1 rev/s²
    drive = Cia402Drive(lambda i, s: parameters.get((i, s), 0), motor=DriveMotor())
    drive.mode = 3
    _enable(drive)
    drive.target_velocity_units = 65536
    for _ in range(1000):
        drive.step(0.001)
    # The ramp reached 1 rev/s at 1 s; the lag trails it by τ · a = 0.05 rev/s.
    assert drive.velocity_rad_s / 6.283185 == pytest.approx(0.95, abs=0.01)


def test_quick_stop_option_0_switches_off_at_once_and_fault_reset_calls_back() -> None:
    parameters = dict(_PARAMETERS)
    parameters[(Obj.QUICK_STOP_OPTION, 0)] = 0
    resets: list[int] = []
    drive = Cia402Drive(
        lambda i, s: parameters.get((i, s), 0),
        motor=DriveMotor(),
        error_reset=lambda: resets.append(1),
    )
    _enable(drive)
    drive.write_controlword(Command.QUICK_STOP)
    assert drive.state is DriveState.SWITCH_ON_DISABLED
    drive.fault(0x4310, register=0x09, persistent=False)
    drive.write_controlword(Command.FAULT_RESET)
    assert drive.state is DriveState.SWITCH_ON_DISABLED
    assert resets == [1]
