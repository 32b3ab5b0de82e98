"""The emulated ZLAC8015D line, checked through pymodbus' own clients only.

References: "Modbus Application Protocol Specification V1.1b3" (MBAP = §4.1, exceptions
= §7, function descriptions = §6), "Modbus over Serial Line Specification and
Implementation Guide V1.02" (broadcast = §2.1, RTU framing and CRC = §2.5.1), and the
ZLTECH ZLAC8015D manual, RS-485 chapter (register table 2000h–20B0h, function codes
03h/06h/10h).
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusIOException

from herdsman.config.hardware import BusConfig
from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus, rtu_wire_time_s

UNITS = (1, 2)
TIMEOUT_S = 0.5


def _line(protocol: str, *, wire_time: bool = False) -> ModbusEmulatedBus:
    port = "/dev/ttyUSB0" if protocol == "modbus_rtu" else "127.0.0.1:502"
    bus = BusConfig(name="line", protocol=protocol, port=port, baud_rate=115200)  # type: ignore[arg-type]
    devices = [
        SimpleNamespace(
            device=SimpleNamespace(id=unit, model="ZLAC8015D", channel=axis),
            robot=SimpleNamespace(motor_time_constant_s=0.05),
        )
        for unit in UNITS
        for axis in (0, 1)
    ]
    line = ModbusEmulatedBus(bus, devices, clock=time.monotonic, wire_time=wire_time)
    line.serve()
    return line


def _client(line: ModbusEmulatedBus) -> Any:
    port = line.bus_config.port
    if line.bus_config.protocol == "modbus_rtu":
        client: Any = ModbusSerialClient(port=port, baudrate=115200, timeout=TIMEOUT_S, retries=0)
    else:
        host, number = port.rsplit(":", 1)
        client = ModbusTcpClient(host, port=int(number), timeout=TIMEOUT_S, retries=0)
    assert client.connect()
    return client


@pytest.fixture(params=["modbus_tcp", "modbus_rtu"])
def line(request: pytest.FixtureRequest) -> Iterator[tuple[ModbusEmulatedBus, Any]]:
    """The emulated line (units 1 and 2) and a pymodbus client on it."""
    bus = _line(request.param)
    client = _client(bus)
    try:
        yield bus, client
    finally:
        client.close()
        bus.close()


@pytest.fixture
def rtu() -> Iterator[tuple[ModbusEmulatedBus, Any]]:
    """The emulated RTU line and a pymodbus serial client on its pty."""
    bus = _line("modbus_rtu")
    client = _client(bus)
    try:
        yield bus, client
    finally:
        client.close()
        bus.close()


def _exception_code(reply: Any) -> int:
    assert reply.isError(), reply
    return int(reply.exception_code)


def test_read_holding_registers_returns_the_power_on_mode_and_control_word(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """03h reads 200Dh (mode, 0 at power-on) and 200Eh (control word) — manual, 200Dh/200Eh."""
    _, client = line
    reply = client.read_holding_registers(0x200D, count=2, device_id=1)
    assert not reply.isError()
    assert reply.registers == [0, 0]


UNSUPPORTED = {
    "read coils 01h": lambda c: c.read_coils(0, count=1, device_id=1),
    "read discrete inputs 02h": lambda c: c.read_discrete_inputs(0, count=1, device_id=1),
    "read input registers 04h": lambda c: c.read_input_registers(0x20AB, count=1, device_id=1),
    "write single coil 05h": lambda c: c.write_coil(0, True, device_id=1),
    "diagnostics 08h": lambda c: c.diag_query_data(b"\x12\x34", device_id=1),
    "write multiple coils 0Fh": lambda c: c.write_coils(0, [True], device_id=1),
    "report server id 11h": lambda c: c.report_device_id(device_id=1),
    "mask write register 16h": lambda c: c.mask_write_register(
        address=0x2080, and_mask=0xFFFF, or_mask=0, device_id=1
    ),
    "read/write multiple 17h": lambda c: c.readwrite_registers(
        read_address=0x2080, read_count=1, write_address=0x2080, values=[100], device_id=1
    ),
    "device identification 2Bh/0Eh": lambda c: c.read_device_information(device_id=1),
}


@pytest.mark.parametrize("name", list(UNSUPPORTED))
def test_functions_the_drive_lacks_are_refused_with_illegal_function(
    line: tuple[ModbusEmulatedBus, Any], name: str
) -> None:
    """Exception 01 for every function but 03h/06h/10h — spec §7 code 01; manual RS-485."""
    _, client = line
    assert _exception_code(UNSUPPORTED[name](client)) == 1


def _raw_exception(client: Any, unit: int, pdu: bytes) -> int:
    """Send a hand-built PDU through the client's own port; the exception code answered."""
    port = client.socket  # pymodbus' socket or pyserial port
    if isinstance(port, socket.socket):
        port.sendall(struct.pack(">HHHB", 0x0101, 0, len(pdu) + 1, unit) + pdu)
        port.settimeout(5.0)
        reply = port.recv(64)[7:]
    else:
        frame = bytes([unit]) + pdu
        port.write(frame + _crc16(frame))
        port.timeout = 5.0
        reply = port.read(5)[1:3]
    assert reply[0] == pdu[0] | 0x80, reply
    return reply[1]


@pytest.mark.parametrize("count", [0, 126])
def test_a_read_quantity_outside_1_to_125_is_an_illegal_data_value(
    line: tuple[ModbusEmulatedBus, Any], count: int
) -> None:
    """03h with quantity 0 or 126 → exception 03 — spec §6.3 (1..125) and its state diagram."""
    _, client = line
    assert _raw_exception(client, 1, struct.pack(">BHH", 3, 0x2000, count)) == 3


@pytest.mark.parametrize(("count", "data"), [(124, b"\x00\x00" * 124), (2, b"\x00\x01")])
def test_a_bad_write_multiple_quantity_or_byte_count_is_an_illegal_data_value(
    line: tuple[ModbusEmulatedBus, Any], count: int, data: bytes
) -> None:
    """10h with quantity 124 (> 123) or byte count ≠ 2 × quantity → 03 — spec §6.12."""
    _, client = line
    pdu = struct.pack(">BHHB", 16, 0x2080, count, len(data)) + data
    assert _raw_exception(client, 1, pdu) == 3


def test_a_read_outside_the_register_table_is_an_illegal_data_address(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """03h at an address the drive lacks (2050h, or a run into a gap) → 02 — spec §7."""
    _, client = line
    assert _exception_code(client.read_holding_registers(0x2050, count=1, device_id=1)) == 2
    assert _exception_code(client.read_holding_registers(0x20A0, count=2, device_id=1)) == 2


def test_a_write_to_a_read_only_register_is_an_illegal_data_address(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """06h to the actual speed 20ABh or the bus voltage 20A1h → 02 — manual table (R only)."""
    _, client = line
    assert _exception_code(client.write_register(0x20AB, 1, device_id=1)) == 2
    assert _exception_code(client.write_register(0x20A1, 1, device_id=1)) == 2


def test_values_outside_the_documented_range_are_an_illegal_data_value(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """Target 4000 rpm (range ±3000), mode 9, control 42h → 03 — manual 2088h/200Dh/200Eh."""
    _, client = line
    assert _exception_code(client.write_register(0x2088, 4000, device_id=1)) == 3
    assert _exception_code(client.write_register(0x200D, 9, device_id=1)) == 3
    assert _exception_code(client.write_register(0x200E, 0x42, device_id=1)) == 3
    assert _exception_code(client.write_register(0x2080, 40000, device_id=1)) == 3


def test_a_refused_multiple_write_changes_nothing(line: tuple[ModbusEmulatedBus, Any]) -> None:
    """10h over 2088h/2089h with one value out of range → 03 and neither target set — §6.12."""
    _, client = line
    assert _exception_code(client.write_registers(0x2088, [100, 4000], device_id=1)) == 3
    assert client.read_holding_registers(0x2088, count=2, device_id=1).registers == [0, 0]


def test_write_multiple_sets_the_ramp_times_and_reads_them_back(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """10h to 2080h–2083h (accel/decel time, ms, default 500) — manual 2080h–2083h, §6.12."""
    _, client = line
    assert client.read_holding_registers(0x2080, count=4, device_id=1).registers == [500] * 4
    reply = client.write_registers(0x2080, [100, 200, 300, 400], device_id=1)
    assert not reply.isError()
    assert (reply.address, reply.count) == (0x2080, 4)
    assert client.read_holding_registers(0x2080, count=4, device_id=1).registers == [
        100,
        200,
        300,
        400,
    ]


def test_status_registers_hold_plausible_bus_voltage_and_temperatures(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """20A1h bus voltage 0.01 V; 20A4h motor temperatures 1 °C per byte; 20B0h 0.1 °C."""
    _, client = line
    volts = client.read_holding_registers(0x20A1, count=1, device_id=1).registers[0] * 0.01
    assert 18.0 <= volts <= 60.0
    packed = client.read_holding_registers(0x20A4, count=1, device_id=1).registers[0]
    assert 0 <= packed >> 8 <= 80
    assert 0 <= packed & 0xFF <= 80
    raw = client.read_holding_registers(0x20B0, count=1, device_id=1).registers[0]
    assert 0.0 <= raw * 0.1 <= 80.0


def test_an_injected_over_temperature_shows_in_the_fault_code_and_the_temperature(
    line: tuple[ModbusEmulatedBus, Any],
) -> None:
    """Motor over-temperature (fault bit 0400h at 20A5h) reads a hot motor at 20A4h."""
    bus, client = line
    bus.drive(1).inject_fault(0, "motor over-temperature")
    assert client.read_holding_registers(0x20A5, count=1, device_id=1).registers == [0x0400]
    packed = client.read_holding_registers(0x20A4, count=1, device_id=1).registers[0]
    assert packed >> 8 >= 90


def test_the_acceleration_time_ramps_the_speed(line: tuple[ModbusEmulatedBus, Any]) -> None:
    """Accel time 1000 ms (0 → 3000 rpm): 300 rpm takes ~100 ms — manual 2080h, speed mode."""
    bus, client = line
    assert not client.write_registers(0x2080, [1000, 1000], device_id=1).isError()
    assert not client.write_register(0x200D, 3, device_id=1).isError()
    assert not client.write_register(0x200E, 0x08, device_id=1).isError()
    assert not client.write_registers(0x2088, [300, 300], device_id=1).isError()
    drive = bus.drive(1)
    bus.advance(0.05)  # the emulated clock starts at 0
    half_way = drive.motors[0].velocity_rad_s
    assert half_way < 150 * 2 * math.pi / 60  # the ramp reference is at 150 rpm, the motor lags
    bus.advance(1.0)
    speed = client.read_holding_registers(0x20AB, count=1, device_id=1).registers[0]
    assert speed == pytest.approx(3000, abs=5)  # 300.0 rpm in 0.1 rpm units


def test_the_comm_loss_watchdog_stops_the_drive(line: tuple[ModbusEmulatedBus, Any]) -> None:
    """2000h = 100 ms, no frame for longer: the drive disables itself — manual 2000h."""
    bus, client = line
    drive = bus.drive(1)
    for address, value in ((0x2000, 100), (0x200D, 3), (0x200E, 0x08), (0x2088, 60)):
        assert not client.write_register(address, value, device_id=1).isError()
    assert drive.enabled
    bus.advance(0.2)  # the emulated clock starts at 0
    assert not drive.enabled
    assert client.read_holding_registers(0x2088, count=1, device_id=1).registers == [0]


def test_a_broadcast_write_is_applied_by_every_drive_and_not_answered(
    rtu: tuple[ModbusEmulatedBus, Any],
) -> None:
    """Unit 0 + 06h/10h: every slave writes, none replies — serial line v1.02 §2.1."""
    _, client = rtu
    assert client.write_register(0x2080, 1234, device_id=0, no_response_expected=True) is None
    assert client.write_registers(0x2082, [50, 60], device_id=0, no_response_expected=True) is None
    for unit in UNITS:
        reply = client.read_holding_registers(0x2080, count=4, device_id=unit)
        assert reply.registers == [1234, 500, 50, 60]


def test_a_broadcast_read_gets_no_reply(rtu: tuple[ModbusEmulatedBus, Any]) -> None:
    """Unit 0 with 03h: broadcast is for writes only, nobody answers — §2.1."""
    _, client = rtu
    with pytest.raises(ModbusIOException):
        client.read_holding_registers(0x200D, count=1, device_id=0)
    assert not client.read_holding_registers(0x200D, count=1, device_id=1).isError()


def test_a_unit_nobody_has_gets_no_reply(line: tuple[ModbusEmulatedBus, Any]) -> None:
    """A frame for unit 7 (not on the line) is ignored by every drive — §2.1, §2.4.1."""
    _, client = line
    with pytest.raises(ModbusIOException):
        client.read_holding_registers(0x200D, count=1, device_id=7)
    with pytest.raises(ModbusIOException):
        client.read_input_registers(0x200D, count=1, device_id=7)


def _crc16(frame: bytes) -> bytes:
    crc = 0xFFFF
    for byte in frame:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return struct.pack("<H", crc)


def test_a_frame_with_a_bad_crc_gets_no_reply(rtu: tuple[ModbusEmulatedBus, Any]) -> None:
    """A corrupted CRC: the slave discards the frame silently — serial line v1.02 §2.5.1.2."""
    _, client = rtu
    frame = bytes([1, 3, 0x20, 0x0D, 0, 1])
    port = client.socket  # pymodbus' own pyserial port
    port.write(frame + bytes(b ^ 0xFF for b in _crc16(frame)))
    port.timeout = TIMEOUT_S
    assert port.read(16) == b""
    port.write(frame + _crc16(frame))
    reply = port.read(7)
    assert reply[:3] == bytes([1, 3, 2])
    assert reply[5:] == _crc16(reply[:5])


def test_modbus_tcp_echoes_the_mbap_header() -> None:
    """MBAP: transaction id echoed, protocol id 0, length = unit + PDU — spec V1.1b3 §4.1."""
    bus = _line("modbus_tcp")
    host, port = bus.bus_config.port.rsplit(":", 1)
    try:
        with socket.create_connection((host, int(port)), timeout=5.0) as conn:
            conn.sendall(struct.pack(">HHHBBHH", 0xBEEF, 0, 6, 2, 3, 0x200D, 2))
            reply = b""
            while len(reply) < 13:
                chunk = conn.recv(64)
                assert chunk
                reply += chunk
        tid, protocol, length, unit, code, count = struct.unpack(">HHHBBB", reply[:9])
        assert (tid, protocol, length, unit, code, count) == (0xBEEF, 0, 7, 2, 3, 4)
    finally:
        bus.close()


def test_modbus_tcp_ignores_a_frame_whose_protocol_id_is_not_modbus() -> None:
    """MBAP protocol id ≠ 0 is not Modbus: dropped, no reply — spec V1.1b3 §4.1."""
    bus = _line("modbus_tcp")
    host, port = bus.bus_config.port.rsplit(":", 1)
    try:
        with socket.create_connection((host, int(port)), timeout=TIMEOUT_S) as conn:
            conn.sendall(struct.pack(">HHHBBHH", 7, 5, 6, 1, 3, 0x200D, 1))
            with pytest.raises(TimeoutError):
                conn.recv(64)
    finally:
        bus.close()


def test_rtu_wire_time_follows_the_character_and_gap_times() -> None:
    """11 bits a character, t3.5 = 1.75 ms above 19200 baud — serial line v1.02 §2.5.1.1."""
    # Read 10 registers at 115200 baud: 8-byte request, 25-byte reply.
    assert rtu_wire_time_s(8, 25, 115200) == pytest.approx(6.651e-3, abs=1e-6)
    # At 9600 baud t3.5 is 3.5 characters: 4.01 ms.
    assert rtu_wire_time_s(8, 25, 9600) == pytest.approx((33 + 7) * 11 / 9600)
    # A broadcast is followed by one gap only.
    assert rtu_wire_time_s(8, 0, 115200) == pytest.approx(8 * 11 / 115200 + 1.75e-3)


def test_with_wire_time_each_rtu_transaction_is_delayed_by_its_frames() -> None:
    """The emulator delays a reply by its request's and reply's wire time at the baud rate."""
    bus = _line("modbus_rtu", wire_time=True)
    client = _client(bus)
    try:
        reply = client.read_holding_registers(0x20A5, count=8, device_id=1)
        assert not reply.isError()
        assert client.write_register(0x2080, 100, device_id=0, no_response_expected=True) is None
        assert not client.read_holding_registers(0x2080, count=1, device_id=1).isError()
    finally:
        client.close()
        bus.close()
    # 8-byte request; reply: address, code, byte count, 16 data bytes, CRC = 21 bytes.
    assert bus.wire_delays_s[0] == pytest.approx(rtu_wire_time_s(8, 21, 115200))
    assert bus.wire_delays_s[1] == pytest.approx(rtu_wire_time_s(8, 0, 115200))
    assert bus.wire_delays_s[2] == pytest.approx(rtu_wire_time_s(8, 7, 115200))
