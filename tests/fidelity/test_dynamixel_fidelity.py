"""The emulated Dynamixel X-series servos, checked through ROBOTIS' dynamixel_sdk only.

References (ROBOTIS e-manual): the XL430-W250 / XM430-W350 control-table pages
(https://emanual.robotis.com/docs/en/dxl/x/xl430-w250/, sections "Control Table",
"Torque Enable (64)", "Shutdown (63)", "Hardware Error Status (70)", "Bus Watchdog (98)",
"Present Position (132)", "Indirect Address", "Backup Ready (147)", "Status Return Level
(68)") and the Protocol 2.0 page (https://emanual.robotis.com/docs/en/dxl/protocol2/,
sections "Status Packet" (error byte), "Ping", "Factory Reset", "Reboot", "Clear", "Control
Table Backup", "Sync Read", "Fast Sync Read", "Bulk Read").

Every request and every answer goes through dynamixel_sdk's PacketHandler and group
objects; the emulator objects are touched only to set up what a hand or a power supply
would (turning the shaft, the supply voltage).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.control_table import model_by_name
from herdsman.drivers.dynamixel.port import SerialPortHandler
from herdsman.sim_backend.devices.dynamixel import (
    EmulatedServo,
    InProcessSerial,
    MotorParameters,
    ServoChain,
    TcpServer,
)

OK = sdk.COMM_SUCCESS
ALERT = 0x80
RESULT_FAIL, ACCESS, DATA_RANGE = 0x01, 0x07, 0x04
# Addresses (XL430-W250 control table).
OPERATING_MODE, TEMPERATURE_LIMIT, MAX_VOLTAGE, MIN_VOLTAGE, SHUTDOWN = 11, 31, 32, 34, 63
TORQUE_ENABLE, STATUS_RETURN_LEVEL, HARDWARE_ERROR = 64, 68, 70
BUS_WATCHDOG, GOAL_VELOCITY, GOAL_POSITION = 98, 104, 116
PRESENT_POSITION, PRESENT_VOLTAGE, PRESENT_TEMPERATURE, BACKUP_READY = 132, 144, 146, 147
INDIRECT_ADDRESS_1, INDIRECT_DATA_1 = 168, 224
OVERHEATING_BIT, INPUT_VOLTAGE_BIT = 0x04, 0x01
BACKUP_INSTRUCTION = 0x20


@dataclass
class _Clock:
    now_s: float = 0.0

    def __call__(self) -> float:
        return self.now_s


@dataclass
class Line:
    """An emulated chain behind an in-process serial object, on a clock the test moves."""

    chain: ServoChain
    port: SerialPortHandler
    packet: sdk.Protocol2PacketHandler
    clock: _Clock = field(default_factory=_Clock)

    def run(self, duration_s: float) -> None:
        self.clock.now_s += duration_s
        self.chain.advance(self.clock.now_s)

    def write1(self, device_id: int, address: int, value: int) -> tuple[int, int]:
        result, error = self.packet.write1ByteTxRx(self.port, device_id, address, value)
        return int(result), int(error)

    def write2(self, device_id: int, address: int, value: int) -> tuple[int, int]:
        result, error = self.packet.write2ByteTxRx(self.port, device_id, address, value)
        return int(result), int(error)

    def write4(self, device_id: int, address: int, value: int) -> tuple[int, int]:
        data = value & 0xFFFF_FFFF
        result, error = self.packet.write4ByteTxRx(self.port, device_id, address, data)
        return int(result), int(error)

    def read1(self, device_id: int, address: int) -> tuple[int, int, int]:
        value, result, error = self.packet.read1ByteTxRx(self.port, device_id, address)
        return int(value), int(result), int(error)

    def read4(self, device_id: int, address: int) -> int:
        value, result, _ = self.packet.read4ByteTxRx(self.port, device_id, address)
        assert result == OK, self.packet.getTxRxResult(result)
        return int(value) - (1 << 32) if value >= 1 << 31 else int(value)


MakeLine = Callable[..., Line]


@pytest.fixture
def make_line() -> Iterator[MakeLine]:
    """``make_line(ids=(1,), model="XL430-W250", servos=None)``: ports closed after."""
    lines: list[Line] = []

    def make(
        ids: Sequence[int] = (1,),
        model: str = "XL430-W250",
        servos: Sequence[EmulatedServo] | None = None,
    ) -> Line:
        chain = ServoChain(servos) if servos else ServoChain.of_model(ids, model)
        clock = _Clock()
        chain.advance(0.0)
        port = SerialPortHandler(InProcessSerial(chain, clock=clock, baudrate=1_000_000))
        assert port.openPort()
        line = Line(chain, port, sdk.PacketHandler(2.0), clock)
        lines.append(line)
        return line

    yield make
    for line in lines:
        line.port.closePort()


def _raw(line: Line, device_id: int, instruction: int, parameters: bytes) -> tuple[int, int]:
    """Send an instruction the SDK has no method for; ``(result, error)`` of its status."""
    packet = [0] * (10 + len(parameters))
    packet[4] = device_id
    packet[5], packet[6] = (len(parameters) + 3) & 0xFF, (len(parameters) + 3) >> 8
    packet[7] = instruction
    packet[8 : 8 + len(parameters)] = list(parameters)
    _, result, error = line.packet.txRxPacket(line.port, packet)
    return int(result), int(error)


# --- control table ------------------------------------------------------------------------


def test_ping_answers_model_number_and_firmware(make_line: MakeLine) -> None:
    """Protocol 2.0, "Ping": the status carries Model Number and Firmware Version."""
    line = make_line(model="XL430-W250")
    assert line.packet.ping(line.port, 1) == (1060, OK, 0)


def test_one_read_covers_the_table_from_0_through_backup_ready(make_line: MakeLine) -> None:
    """Control Table: addresses 0–147 are one readable span; Backup Ready (147) is 0 at first."""
    line = make_line()
    data, result, error = line.packet.readTxRx(line.port, 1, 0, 148)
    assert (result, error) == (OK, 0)
    assert len(data) == 148
    assert data[0] | data[1] << 8 == 1060
    assert data[BACKUP_READY] == 0


def test_indirect_data_reads_and_writes_the_items_its_addresses_name(make_line: MakeLine) -> None:
    """Indirect Address: Indirect Address n names the byte Indirect Data n reads and writes."""
    line = make_line()
    # Initial value: Indirect Address n points at Indirect Data n.
    value, result, _ = line.packet.read2ByteTxRx(line.port, 1, INDIRECT_ADDRESS_1)
    assert (value, result) == (INDIRECT_DATA_1, OK)
    for n in range(4):
        assert line.write2(1, INDIRECT_ADDRESS_1 + 2 * n, PRESENT_POSITION + n) == (OK, 0)
        assert line.write2(1, INDIRECT_ADDRESS_1 + 2 * (4 + n), GOAL_POSITION + n) == (OK, 0)
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, 0)
    assert line.write4(1, INDIRECT_DATA_1 + 4, 3000) == (OK, 0)  # Goal Position through 5–8
    assert line.read4(1, GOAL_POSITION) == 3000
    line.run(3.0)
    assert line.read4(1, INDIRECT_DATA_1) == line.read4(1, PRESENT_POSITION)
    assert abs(line.read4(1, INDIRECT_DATA_1) - 3000) <= 5
    # Writes through Indirect Data obey the target's rules (half an item: data length).
    assert line.write1(1, INDIRECT_DATA_1 + 4, 7) == (OK, 0x05)


def test_indirect_address_outside_the_ram_area_is_refused(make_line: MakeLine) -> None:
    """Indirect Address: its range starts at 64 (RAM); below is a data range error."""
    line = make_line()
    assert line.write2(1, INDIRECT_ADDRESS_1, 10) == (OK, DATA_RANGE)


def test_eeprom_is_write_protected_while_torque_is_on(make_line: MakeLine) -> None:
    """Torque Enable (64): with torque on the EEPROM area refuses writes (access error)."""
    line = make_line()
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, 0)
    assert line.write1(1, OPERATING_MODE, 1) == (OK, ACCESS)
    assert line.read1(1, OPERATING_MODE)[0] == 3


def test_read_only_and_out_of_range_writes_are_refused(make_line: MakeLine) -> None:
    """Status Packet error byte: read-only items give access error, bad values data range."""
    line = make_line()
    assert line.write1(1, PRESENT_TEMPERATURE, 1) == (OK, ACCESS)
    assert line.write1(1, BACKUP_READY, 1) == (OK, ACCESS)
    assert line.write1(1, STATUS_RETURN_LEVEL, 3) == (OK, DATA_RANGE)
    assert line.write1(1, TEMPERATURE_LIMIT, 101) == (OK, DATA_RANGE)


def test_status_return_level_decides_which_instructions_are_answered(make_line: MakeLine) -> None:
    """Status Return Level (68): 0 answers PING only, 1 PING and READ, 2 every instruction."""
    line = make_line()
    assert line.write1(1, STATUS_RETURN_LEVEL, 1) == (OK, 0)  # answered at level 2
    assert line.read1(1, STATUS_RETURN_LEVEL)[:2] == (1, OK)
    assert line.write1(1, 65, 1)[0] == sdk.COMM_RX_TIMEOUT  # no status for WRITE
    line.packet.write1ByteTxOnly(line.port, 1, STATUS_RETURN_LEVEL, 0)
    assert line.read1(1, 65)[1] == sdk.COMM_RX_TIMEOUT
    assert line.packet.ping(line.port, 1) == (1060, OK, 0)


# --- hardware errors -----------------------------------------------------------------------


def test_temperature_limit_below_the_temperature_is_an_overheating_error(
    make_line: MakeLine,
) -> None:
    """Shutdown (63), Hardware Error Status (70): temperature over Temperature Limit (31).

    Overheating is in the initial Shutdown value, so the error latches: torque is cut,
    every status carries the alert bit, and Torque Enable = 1 is refused until REBOOT.
    """
    line = make_line()
    temperature = line.read1(1, PRESENT_TEMPERATURE)[0]
    assert line.write1(1, TEMPERATURE_LIMIT, temperature - 1)[0] == OK
    value, result, error = line.read1(1, HARDWARE_ERROR)
    assert (value & OVERHEATING_BIT, result, error & ALERT) == (OVERHEATING_BIT, OK, ALERT)
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, ALERT | RESULT_FAIL)
    assert line.read1(1, TORQUE_ENABLE)[0] == 0
    # REBOOT clears it, but the limit is still below the temperature: detected again.
    assert line.packet.reboot(line.port, 1)[0] == OK
    assert line.read1(1, HARDWARE_ERROR)[0] & OVERHEATING_BIT


def test_input_voltage_error_needs_its_shutdown_bit(make_line: MakeLine) -> None:
    """Shutdown (63): only the errors it enables are detected; input voltage is bit 0.

    The XL430's initial Shutdown (52) leaves the input voltage error out: a voltage below
    Min Voltage Limit (34) goes unnoticed until bit 0 is set.
    """
    line = make_line()
    present = line.packet.read2ByteTxRx(line.port, 1, PRESENT_VOLTAGE)[0]
    assert line.write2(1, MIN_VOLTAGE, present + 5) == (OK, 0)
    assert line.read1(1, HARDWARE_ERROR)[:3] == (0, OK, 0)
    assert line.write1(1, SHUTDOWN, 53)[0] == OK
    value, _, error = line.read1(1, HARDWARE_ERROR)
    assert value == INPUT_VOLTAGE_BIT
    assert error & ALERT


def test_a_supply_above_max_voltage_limit_is_an_input_voltage_error(make_line: MakeLine) -> None:
    """Max Voltage Limit (32), Shutdown (63) = 53 on the XL330: the error latches at power-on."""
    model = model_by_name("XL330-M288")
    servo = EmulatedServo(1, model, motor=MotorParameters(input_voltage_v=7.5))
    line = make_line(servos=[servo])
    assert line.read1(1, HARDWARE_ERROR)[0] == INPUT_VOLTAGE_BIT
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, ALERT | RESULT_FAIL)


# --- position and motion -------------------------------------------------------------------


def test_present_position_is_multi_turn_with_the_torque_off(make_line: MakeLine) -> None:
    """Present Position (132): one turn (0–4095) in Position Control Mode only with torque on.

    With the torque off the value counts whole turns in every Operating Mode (11).
    """
    servo = EmulatedServo(1, model_by_name("XL430-W250"))
    line = make_line(servos=[servo])
    servo.set_shaft_state(position_rad=2.5 * 2 * math.pi)  # turned by hand, torque off
    assert line.read4(1, PRESENT_POSITION) == round(2.5 * 4096)
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, 0)
    assert 0 <= line.read4(1, PRESENT_POSITION) <= 4095
    assert line.write1(1, TORQUE_ENABLE, 0) == (OK, 0)
    before = line.read4(1, PRESENT_POSITION)
    servo.set_shaft_state(position_rad=servo.shaft_position_rad - 3 * 2 * math.pi)
    assert line.read4(1, PRESENT_POSITION) == before - 3 * 4096


def test_bus_watchdog_trip_refuses_goal_writes_until_cleared(make_line: MakeLine) -> None:
    """Bus Watchdog (98): no instruction for its time with torque on stops the servo.

    The item then reads −1, Profile Acceleration (108) and Profile Velocity (112) are
    applied as 0 (the e-manual's Bus Watchdog example, step 4), and Goal writes get a data
    range error until 0 is written.
    """
    line = make_line()
    assert line.write1(1, OPERATING_MODE, 1) == (OK, 0)
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, 0)
    assert line.write1(1, BUS_WATCHDOG, 5) == (OK, 0)  # 100 ms
    assert line.write4(1, 108, 20) == (OK, 0)  # Profile Acceleration
    assert line.write4(1, 112, 40) == (OK, 0)  # Profile Velocity
    assert line.write4(1, GOAL_VELOCITY, 50) == (OK, 0)
    line.run(0.5)
    assert line.read1(1, BUS_WATCHDOG)[0] == 0xFF  # −1
    assert (line.read4(1, 108), line.read4(1, 112)) == (0, 0)
    line.run(0.5)
    assert line.read4(1, 128) == 0  # stopped
    assert line.write4(1, GOAL_VELOCITY, 60) == (OK, DATA_RANGE)
    assert line.write1(1, BUS_WATCHDOG, 0) == (OK, 0)
    assert line.write4(1, GOAL_VELOCITY, 60) == (OK, 0)


# --- instructions --------------------------------------------------------------------------


def test_factory_reset_options_keep_what_they_say(make_line: MakeLine) -> None:
    """Protocol 2.0, "Factory Reset": 0x01 keeps the ID, 0x02 keeps ID and baud rate."""
    line = make_line(ids=(5,))
    assert line.write1(5, TEMPERATURE_LIMIT, 50) == (OK, 0)
    assert line.packet.factoryReset(line.port, 5, 0x02) == (OK, 0)
    assert line.read1(5, TEMPERATURE_LIMIT)[:2] == (72, OK)
    assert line.read1(5, 8)[0] == 3  # 1 Mbps kept
    assert line.packet.factoryReset(line.port, 5, 0x03) == (OK, DATA_RANGE)
    assert line.packet.factoryReset(line.port, 5, 0x01) == (OK, 0)
    assert line.packet.ping(line.port, 5)[1] == sdk.COMM_RX_TIMEOUT  # now 57,600 bps


def test_clear_multi_turn_restarts_the_turn_count(make_line: MakeLine) -> None:
    """Protocol 2.0, "Clear": option 1 brings Present Position back inside one turn."""
    servo = EmulatedServo(1, model_by_name("XL430-W250"))
    line = make_line(servos=[servo])
    servo.set_shaft_state(position_rad=3.25 * 2 * math.pi)
    assert line.read4(1, PRESENT_POSITION) == round(3.25 * 4096)
    assert line.packet.clearMultiTurn(line.port, 1) == (OK, 0)
    assert line.read4(1, PRESENT_POSITION) == round(0.25 * 4096)


def test_control_table_backup_stores_and_restores_the_eeprom(make_line: MakeLine) -> None:
    """Protocol 2.0, "Control Table Backup" (0x20, key "CTRL"); Backup Ready (147)."""
    line = make_line()
    assert line.write1(1, TEMPERATURE_LIMIT, 60) == (OK, 0)
    assert _raw(line, 1, BACKUP_INSTRUCTION, b"\x01CTRL") == (OK, 0)
    assert line.read1(1, BACKUP_READY)[0] == 1
    assert line.write1(1, TEMPERATURE_LIMIT, 65) == (OK, 0)
    assert _raw(line, 1, BACKUP_INSTRUCTION, b"\x02CTRL") == (OK, 0)
    assert line.read1(1, TEMPERATURE_LIMIT)[0] == 60
    assert line.packet.reboot(line.port, 1)[0] == OK
    assert line.read1(1, BACKUP_READY)[0] == 1  # the backup is kept in flash
    assert line.write1(1, TORQUE_ENABLE, 1) == (OK, 0)
    assert _raw(line, 1, BACKUP_INSTRUCTION, b"\x01CTRL") == (OK, ACCESS)
    assert _raw(line, 1, BACKUP_INSTRUCTION, b"\x01CTRX") == (OK, DATA_RANGE)


IDS_12 = tuple(range(1, 13))


def test_sync_read_fast_sync_read_and_bulk_read_of_twelve_servos(make_line: MakeLine) -> None:
    """Protocol 2.0, "Sync Read", "Fast Sync Read", "Bulk Read": one answer per servo."""
    line = make_line(ids=IDS_12)
    sync = sdk.GroupSyncRead(line.port, line.packet, PRESENT_POSITION, 4)
    for device_id in IDS_12:
        assert sync.addParam(device_id)
    assert sync.txRxPacket() == OK
    assert all(sync.isAvailable(i, PRESENT_POSITION, 4) for i in IDS_12)
    assert sync.fastSyncRead() == OK
    assert all(sync.isAvailable(i, PRESENT_POSITION, 4) for i in IDS_12)
    bulk = sdk.GroupBulkRead(line.port, line.packet)
    for device_id in IDS_12:
        assert bulk.addParam(device_id, PRESENT_TEMPERATURE, 1)
    assert bulk.txRxPacket() == OK
    temperature = bulk.getData(3, PRESENT_TEMPERATURE, 1)
    assert temperature == line.read1(3, PRESENT_TEMPERATURE)[0]


# --- wire time ----------------------------------------------------------------------------


@contextlib.contextmanager
def _served(chain: ServoChain) -> Iterator[SerialPortHandler]:
    server = TcpServer(chain, wire_time=True, baud_rate=1_000_000)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    port = SerialPortHandler(server.url)
    try:
        assert port.openPort()
        assert port.setBaudRate(1_000_000)
        yield port
    finally:
        port.closePort()
        server.stop()
        thread.join(timeout=5.0)
        server.close()


def _byte_s(n_bytes: int) -> float:
    return n_bytes * 10 / 1_000_000  # 8N1 at 1 Mbps


def test_a_served_chain_answers_after_the_wire_time_and_return_delay() -> None:
    """Return Delay Time (9): a status starts that long after the request has arrived.

    PING: 10 request bytes + 14 status bytes on the wire, plus 500 µs (initial value 250 ×
    2 µs). SYNC READ of 4 bytes from 12 servos: 26 request bytes, then per servo its return
    delay and a 15-byte status. Served over TCP, replies never come earlier than that.
    """
    chain = ServoChain.of_model(IDS_12, "XL430-W250")
    packet = sdk.PacketHandler(2.0)
    with _served(chain) as port:
        start = time.perf_counter()
        assert packet.ping(port, 1)[1] == OK
        assert time.perf_counter() - start >= _byte_s(10 + 14) + 500e-6
        sync = sdk.GroupSyncRead(port, packet, PRESENT_POSITION, 4)
        for device_id in IDS_12:
            sync.addParam(device_id)
        start = time.perf_counter()
        assert sync.txRxPacket() == OK
        assert time.perf_counter() - start >= _byte_s(26) + 12 * (500e-6 + _byte_s(15))
