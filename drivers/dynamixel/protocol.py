r"""Dynamixel Protocol 2.0 wire codec: framing, byte stuffing, CRC-16 and packet parsing.

Pure functions and one incremental parser; no I/O. Layout (ROBOTIS e-manual, Protocol 2.0,
https://emanual.robotis.com/docs/en/dxl/protocol2/)::

    instruction  FF FF FD 00 | ID | LEN_L LEN_H | INST        | PARAM … | CRC_L CRC_H
    status       FF FF FD 00 | ID | LEN_L LEN_H | 0x55 | ERR  | PARAM … | CRC_L CRC_H

``LEN`` counts everything after itself (instruction, error, parameters, CRC) *after* byte
stuffing: wherever ``FF FF FD`` appears from the instruction byte to the last parameter,
one ``FD`` is inserted, so a packet body never contains a header. The CRC is CRC-16 with
polynomial 0x8005, initial value 0, no reflection (the "CRC-16/BUYPASS" parameters; ROBOTIS
publishes it as a 256-entry table), computed over the stuffed packet from the first header
byte to the last parameter.

FAST SYNC READ (0x8A) and FAST BULK READ (0x9A) are answered by *one* status packet with
ID 0xFE built by all servos in turn, never byte-stuffed::

    FF FF FD 00 FE LEN_L LEN_H 55 | ERR₁ ID₁ DATA₁ CRC₁ | ERR₂ ID₂ DATA₂ CRC₂ | …

where each ``CRCₖ`` is the CRC of the packet so far (so the last one is the packet's CRC).
:func:`encode_fast_read_status` builds it, :func:`parse_fast_read_status` splits it.

Example::

    >>> encode_instruction(1, Instruction.PING, b"").hex(" ")
    'ff ff fd 00 01 03 00 01 19 4e'
    >>> parser = PacketParser()
    >>> parser.feed(bytes.fromhex("ff ff fd 00 01 07 00 55 00 06 04 26 65 5d"))
    [Packet(device_id=1, instruction=<Instruction.STATUS: 85>, parameters=b'\x06\x04&', error=0)]
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Final

__all__ = [
    "ALERT_BIT",
    "BROADCAST_ID",
    "HEADER",
    "MAX_DEVICE_ID",
    "MAX_LENGTH",
    "BulkReadEntry",
    "ErrorCode",
    "FastReadEntry",
    "Instruction",
    "Packet",
    "PacketParser",
    "bulk_read_parameters",
    "crc16",
    "encode_fast_read_status",
    "encode_fast_read_status_segments",
    "encode_instruction",
    "encode_status",
    "error_number",
    "has_alert",
    "parse_bulk_read_parameters",
    "parse_fast_read_status",
    "parse_read_parameters",
    "parse_sync_read_parameters",
    "parse_sync_write_parameters",
    "parse_write_parameters",
    "read_parameters",
    "stuff",
    "sync_read_parameters",
    "sync_write_parameters",
    "unstuff",
    "write_parameters",
]

HEADER: Final = b"\xff\xff\xfd\x00"
"""The three header bytes and the reserved byte that start every packet."""

BROADCAST_ID: Final = 0xFE
"""Packet ID that addresses every device (and the ID of a fast-read combined status)."""

MAX_DEVICE_ID: Final = 0xFC
"""Largest ID a device can have (252)."""

MAX_LENGTH: Final = 1024
"""Largest LEN field the parser accepts (dynamixel-sdk's RXPACKET_MAX_LEN)."""

ALERT_BIT: Final = 0x80
"""Bit of a status packet's error byte set while the device has a hardware error."""

_STUFFING_PATTERN: Final = b"\xff\xff\xfd"
_MIN_INSTRUCTION_LENGTH: Final = 3  # instruction + CRC
_MIN_STATUS_LENGTH: Final = 4  # 0x55 + error + CRC


class Instruction(enum.IntEnum):
    """Instruction byte values."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class ErrorCode(enum.IntEnum):
    """Error numbers of a status packet's error byte (bits 0–6; bit 7 is the alert)."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


def error_number(error: int) -> int:
    """The error number of a status error byte, without the alert bit."""
    return error & ~ALERT_BIT & 0xFF


def has_alert(error: int) -> bool:
    """Whether a status error byte has the alert (hardware error) bit."""
    return bool(error & ALERT_BIT)


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE: Final = _make_crc_table()
_STATUS: Final = int(Instruction.STATUS)
_INSTRUCTIONS: Final[dict[int, Instruction]] = {int(i): i for i in Instruction}


def _make_crc_table_16(table: tuple[int, ...]) -> tuple[int, ...]:
    # The register is 16 bits wide, so two bytes shift it out completely: the CRC after
    # bytes (a, b) from register r is T16[r ^ (a << 8 | b)], T16[x] being the CRC of x's two
    # bytes from 0. Half the Python-level steps of the byte table; 65,536 entries.
    out = []
    for x in range(1 << 16):
        crc = ((x >> 8) << 8) & 0xFFFF
        crc = table[(crc >> 8) & 0xFF]
        crc = ((crc << 8) ^ table[((crc >> 8) ^ (x & 0xFF)) & 0xFF]) & 0xFFFF
        out.append(crc)
    return tuple(out)


_CRC_TABLE_16: Final = _make_crc_table_16(_CRC_TABLE)


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16 of ``data`` as Protocol 2.0 defines it (poly 0x8005, init 0, MSB first).

    Args:
        data: The bytes to checksum.
        crc: A running CRC to continue from (0 starts a new one).

    Returns:
        The 16-bit CRC; the packet carries it little-endian.
    """
    size = len(data)
    pairs = size // 2
    if pairs:
        table16 = _CRC_TABLE_16
        for word in struct.unpack_from(f">{pairs}H", data):
            crc = table16[crc ^ word]
    if size % 2:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ data[size - 1]) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Insert one 0xFD after every ``FF FF FD`` in ``body`` (instruction through parameters).

    The pattern is matched in the *unstuffed* input, so ``FF FF FD FD`` becomes
    ``FF FF FD FD FD`` and :func:`unstuff` restores it.
    """
    if _STUFFING_PATTERN not in body:
        return bytes(body)
    out = bytearray()
    for index, byte in enumerate(body):
        out.append(byte)
        if byte == 0xFD and index >= 2 and body[index - 1] == 0xFF and body[index - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Remove the stuffing :func:`stuff` inserted: drop the 0xFD after each ``FF FF FD``."""
    if _STUFFING_PATTERN not in body:
        return bytes(body)
    out = bytearray()
    index = 0
    size = len(body)
    while index < size:
        byte = body[index]
        out.append(byte)
        index += 1
        if (
            byte == 0xFD
            and index < size
            and body[index] == 0xFD
            and len(out) >= 3
            and out[-2] == 0xFF
            and out[-3] == 0xFF
        ):
            index += 1  # the stuffed byte
    return bytes(out)


def _frame(device_id: int, body: bytes) -> bytes:
    length = len(body) + 2
    if length > 0xFFFF:
        raise ValueError(f"packet too long: LEN would be {length} (max 65535)")
    head = HEADER + bytes((device_id, length & 0xFF, length >> 8))
    crc = crc16(body, crc16(head))
    return head + body + crc.to_bytes(2, "little")


def _check_id(device_id: int, *, broadcast: bool) -> None:
    if not isinstance(device_id, int) or not (
        0 <= device_id <= MAX_DEVICE_ID or (broadcast and device_id == BROADCAST_ID)
    ):
        allowed = "0–252 or 254 (broadcast)" if broadcast else "0–252"
        raise ValueError(f"device id must be {allowed}, got {device_id!r}")


def _check_byte(name: str, value: int) -> None:
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ValueError(f"{name} must be a byte 0–255, got {value!r}")


def encode_instruction(
    device_id: int, instruction: int, parameters: bytes | bytearray | Iterable[int] = b""
) -> bytes:
    """A complete, stuffed instruction packet.

    Args:
        device_id: 0–252, or :data:`BROADCAST_ID`.
        instruction: An :class:`Instruction` (any byte is accepted, to test devices).
        parameters: Parameter bytes before stuffing.

    Returns:
        The packet bytes, header to CRC.

    Raises:
        ValueError: Invalid id, instruction byte or a packet longer than LEN can express.
    """
    _check_id(device_id, broadcast=True)
    _check_byte("instruction", instruction)
    return _frame(device_id, stuff(bytes((instruction,)) + bytes(parameters)))


def encode_status(
    device_id: int, error: int, parameters: bytes | bytearray | Iterable[int] = b""
) -> bytes:
    """A complete, stuffed status packet (instruction 0x55) from one device.

    Args:
        device_id: 0–252.
        error: Error byte: an :class:`ErrorCode`, ORed with :data:`ALERT_BIT` when the
            device has a hardware error.
        parameters: Parameter bytes before stuffing.

    Raises:
        ValueError: Invalid id or error byte.
    """
    _check_id(device_id, broadcast=False)
    _check_byte("error", error)
    return _frame(device_id, stuff(bytes((Instruction.STATUS, error)) + bytes(parameters)))


@dataclass(frozen=True)
class Packet:
    """One decoded packet, stuffing removed.

    Attributes:
        device_id: Packet ID (0–252, or 254 for broadcast instructions and fast-read status).
        instruction: Instruction byte (an :class:`Instruction` value when known; 0x55 for a
            status packet).
        parameters: Parameter bytes after unstuffing (for a fast-read status, the raw
            segments ``ERR ID DATA CRC …`` without the first error byte, as sent).
        error: The status error byte, or ``None`` for an instruction packet.
    """

    device_id: int
    instruction: int
    parameters: bytes
    error: int | None

    @property
    def is_status(self) -> bool:
        """Whether this is a status (reply) packet."""
        return self.instruction == _STATUS

    @property
    def is_fast_read_status(self) -> bool:
        """Whether this is the combined status of a FAST SYNC/BULK READ (ID 0xFE, unstuffed)."""
        return self.is_status and self.device_id == BROADCAST_ID

    def encode(self) -> bytes:
        """The packet's wire bytes (re-stuffed; a fast-read status is framed unstuffed)."""
        if self.is_fast_read_status:
            body = bytes((Instruction.STATUS, self.error or 0)) + self.parameters
            return _frame(BROADCAST_ID, body)
        if self.error is not None:
            return encode_status(self.device_id, self.error, self.parameters)
        return encode_instruction(self.device_id, self.instruction, self.parameters)


class PacketParser:
    """Incremental Protocol 2.0 parser that survives any input.

    Bytes may arrive in any split; :meth:`feed` returns the packets completed by them.
    Bytes before a header are skipped; a header whose ID or LEN is impossible, or a frame
    whose CRC does not match, is dropped by skipping its first byte and searching again, so a
    genuine packet swallowed by a corrupted length is still found. A yielded packet always
    had a matching CRC; :meth:`feed` never raises.

    Attributes:
        packets: Packets yielded so far.
        crc_errors: Frames dropped for a CRC mismatch.
        length_errors: Headers dropped for an impossible ID or LEN.
        skipped_bytes: Bytes discarded while searching for a header.
        max_length: Largest LEN accepted.
    """

    def __init__(self, *, max_length: int = MAX_LENGTH) -> None:
        self.max_length = max_length
        self._buffer = bytearray()
        self.packets = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.skipped_bytes = 0

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a packet."""
        return len(self._buffer)

    def reset(self) -> None:
        """Discard a partial packet (counted as skipped bytes)."""
        self.skipped_bytes += len(self._buffer)
        self._buffer.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Packet]:
        """Add received bytes; return every packet they complete, in order."""
        buffer = self._buffer
        buffer += data
        out: list[Packet] = []
        while True:
            start = buffer.find(HEADER)
            if start < 0:
                # Keep a possible header prefix (up to 3 bytes) for the next feed.
                keep = 0
                for size in (3, 2, 1):
                    if len(buffer) >= size and buffer.endswith(HEADER[:size]):
                        keep = size
                        break
                drop = len(buffer) - keep
                if drop:
                    self.skipped_bytes += drop
                    del buffer[:drop]
                return out
            if start:
                self.skipped_bytes += start
                del buffer[:start]
            if len(buffer) < 8:
                return out
            device_id = buffer[4]
            length = buffer[5] | (buffer[6] << 8)
            instruction = buffer[7]
            minimum = _MIN_STATUS_LENGTH if instruction == _STATUS else 3
            if (
                device_id > MAX_DEVICE_ID and device_id != BROADCAST_ID
            ) or not minimum <= length <= self.max_length:
                self.length_errors += 1
                self.skipped_bytes += 1
                del buffer[:1]
                continue
            total = 7 + length
            if len(buffer) < total:
                return out
            crc = buffer[total - 2] | (buffer[total - 1] << 8)
            if crc16(memoryview(buffer)[: total - 2]) != crc:
                self.crc_errors += 1
                self.skipped_bytes += 1
                del buffer[:1]
                continue
            body = bytes(buffer[7 : total - 2])
            del buffer[:total]
            out.append(self._decode(device_id, body))
            self.packets += 1

    @staticmethod
    def _decode(device_id: int, body: bytes) -> Packet:
        instruction = body[0]
        if instruction == _STATUS:
            if device_id != BROADCAST_ID:
                body = unstuff(body)
            return Packet(device_id, _known(instruction), body[2:], body[1])
        body = unstuff(body)
        return Packet(device_id, _known(instruction), body[1:], None)


def _known(instruction: int) -> int:
    return _INSTRUCTIONS.get(instruction, instruction)


# --- instruction parameter layouts -------------------------------------------------------


def _u16(value: int) -> bytes:
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"address and length are 0–65535, got {value}")
    return value.to_bytes(2, "little")


def read_parameters(address: int, length: int) -> bytes:
    """Parameters of READ: address and length, little-endian."""
    return _u16(address) + _u16(length)


def write_parameters(address: int, data: bytes | bytearray) -> bytes:
    """Parameters of WRITE and REG_WRITE: address then the data bytes."""
    return _u16(address) + bytes(data)


def sync_read_parameters(address: int, length: int, device_ids: Iterable[int]) -> bytes:
    """Parameters of SYNC_READ and FAST_SYNC_READ: address, length, then one id per device."""
    ids = bytes(device_ids)
    return _u16(address) + _u16(length) + ids


def sync_write_parameters(address: int, length: int, data: Mapping[int, bytes]) -> bytes:
    """Parameters of SYNC_WRITE: address, length, then ``id + length data bytes`` per device.

    Raises:
        ValueError: A device's data is not exactly ``length`` bytes.
    """
    out = bytearray(_u16(address) + _u16(length))
    for device_id, chunk in data.items():
        if len(chunk) != length:
            raise ValueError(f"device {device_id}: {len(chunk)} data bytes, expected {length}")
        out.append(device_id)
        out += chunk
    return bytes(out)


@dataclass(frozen=True)
class BulkReadEntry:
    """One device's part of a BULK_READ / FAST_BULK_READ instruction."""

    device_id: int
    address: int
    length: int


def bulk_read_parameters(entries: Iterable[BulkReadEntry]) -> bytes:
    """Parameters of BULK_READ and FAST_BULK_READ: ``id, address, length`` per device."""
    out = bytearray()
    for entry in entries:
        out.append(entry.device_id)
        out += _u16(entry.address) + _u16(entry.length)
    return bytes(out)


def parse_read_parameters(parameters: bytes) -> tuple[int, int]:
    """``(address, length)`` of a READ.

    Raises:
        ValueError: Not exactly 4 parameter bytes.
    """
    if len(parameters) != 4:
        raise ValueError(f"READ takes 4 parameter bytes, got {len(parameters)}")
    return int.from_bytes(parameters[:2], "little"), int.from_bytes(parameters[2:], "little")


def parse_write_parameters(parameters: bytes) -> tuple[int, bytes]:
    """``(address, data)`` of a WRITE or REG_WRITE.

    Raises:
        ValueError: Fewer than 3 parameter bytes (an address and at least one data byte).
    """
    if len(parameters) < 3:
        raise ValueError(f"WRITE takes an address and data, got {len(parameters)} bytes")
    return int.from_bytes(parameters[:2], "little"), parameters[2:]


def parse_sync_read_parameters(parameters: bytes) -> tuple[int, int, tuple[int, ...]]:
    """``(address, length, device_ids)`` of a SYNC_READ or FAST_SYNC_READ.

    Raises:
        ValueError: Fewer than 5 parameter bytes.
    """
    if len(parameters) < 5:
        raise ValueError(f"SYNC_READ takes address, length and ids, got {len(parameters)} bytes")
    address = int.from_bytes(parameters[:2], "little")
    length = int.from_bytes(parameters[2:4], "little")
    return address, length, tuple(parameters[4:])


def parse_sync_write_parameters(parameters: bytes) -> tuple[int, int, dict[int, bytes]]:
    """``(address, length, {device_id: data})`` of a SYNC_WRITE.

    Raises:
        ValueError: The parameters do not split into whole ``id + length`` records, or
            ``length`` is 0.
    """
    if len(parameters) < 4:
        raise ValueError(f"SYNC_WRITE takes address and length, got {len(parameters)} bytes")
    address = int.from_bytes(parameters[:2], "little")
    length = int.from_bytes(parameters[2:4], "little")
    records = parameters[4:]
    if length == 0 or len(records) % (length + 1):
        raise ValueError(f"SYNC_WRITE records of {length} bytes do not fit {len(records)} bytes")
    data = {records[i]: records[i + 1 : i + 1 + length] for i in range(0, len(records), length + 1)}
    return address, length, data


def parse_bulk_read_parameters(parameters: bytes) -> tuple[BulkReadEntry, ...]:
    """The entries of a BULK_READ or FAST_BULK_READ.

    Raises:
        ValueError: The parameters are not whole 5-byte records.
    """
    if not parameters or len(parameters) % 5:
        raise ValueError(f"BULK_READ takes 5-byte records, got {len(parameters)} bytes")
    return tuple(
        BulkReadEntry(
            parameters[i],
            int.from_bytes(parameters[i + 1 : i + 3], "little"),
            int.from_bytes(parameters[i + 3 : i + 5], "little"),
        )
        for i in range(0, len(parameters), 5)
    )


# --- fast sync / bulk read combined status ------------------------------------------------


@dataclass(frozen=True)
class FastReadEntry:
    """One device's segment of a FAST SYNC/BULK READ combined status."""

    device_id: int
    error: int
    data: bytes


def encode_fast_read_status_segments(entries: Sequence[FastReadEntry]) -> list[bytes]:
    """The combined status split into what each device sends, in order.

    The first segment carries the header (its LEN covers every device's segment); segment
    ``k`` is ``ERRₖ IDₖ DATAₖ CRCₖ`` with ``CRCₖ`` the CRC of the packet up to ``DATAₖ``.
    Joined, they form one valid packet; cut after any segment, a truncated one.

    Raises:
        ValueError: No entries, a bad id or error byte, or too long for LEN.
    """
    if not entries:
        raise ValueError("a fast-read status needs at least one device")
    length = 1 + sum(len(entry.data) + 4 for entry in entries)
    if length > 0xFFFF:
        raise ValueError(f"fast-read status too long: LEN would be {length}")
    segments: list[bytes] = []
    head = HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, Instruction.STATUS))
    crc = crc16(head)
    for index, entry in enumerate(entries):
        _check_id(entry.device_id, broadcast=False)
        _check_byte("error", entry.error)
        body = bytes((entry.error, entry.device_id)) + bytes(entry.data)
        crc = crc16(body, crc)
        segment = body + crc.to_bytes(2, "little")
        crc = crc16(crc.to_bytes(2, "little"), crc)
        segments.append(head + segment if index == 0 else segment)
    return segments


def encode_fast_read_status(entries: Sequence[FastReadEntry]) -> bytes:
    """The whole FAST SYNC/BULK READ combined status packet (see the module docstring)."""
    return b"".join(encode_fast_read_status_segments(entries))


def parse_fast_read_status(
    packet: Packet, data_lengths: Sequence[int], *, check_segment_crcs: bool = True
) -> list[FastReadEntry]:
    """Split a combined fast-read status into per-device entries.

    Args:
        packet: A packet with :attr:`Packet.is_fast_read_status`.
        data_lengths: Data bytes expected from each device in order (the same length
            repeated for FAST SYNC READ, each device's own for FAST BULK READ).
        check_segment_crcs: Also check each segment's own CRC. A packet from
            :class:`PacketParser` has passed its final CRC, which covers every byte
            including the segment CRCs, so a caller on the hot path may skip this.

    Returns:
        One entry per device.

    Raises:
        ValueError: Not a fast-read status, a length that does not match, or a bad inner CRC.
    """
    if not packet.is_fast_read_status or packet.error is None:
        raise ValueError("not a fast-read status packet (ID 0xFE, instruction 0x55)")
    # The parser strips the packet CRC, which is the last segment's CRC.
    expected = sum(n + 4 for n in data_lengths) - 3
    raw = packet.parameters
    if not data_lengths or len(raw) != expected:
        raise ValueError(f"fast-read status has {len(raw)} parameter bytes, expected {expected}")
    stream = bytes((packet.error,)) + raw
    length = len(stream) + 3  # instruction + CRC
    crc = crc16(HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, Instruction.STATUS)))
    entries: list[FastReadEntry] = []
    offset = 0
    for index, size in enumerate(data_lengths):
        segment = stream[offset : offset + size + 2]
        entries.append(FastReadEntry(segment[1], segment[0], segment[2:]))
        if index == len(data_lengths) - 1:
            break
        if not check_segment_crcs:
            offset += size + 4
            continue
        crc = crc16(segment, crc)
        carried = stream[offset + size + 2 : offset + size + 4]
        if int.from_bytes(carried, "little") != crc:
            raise ValueError(f"fast-read status: bad CRC in segment {index}")
        crc = crc16(carried, crc)
        offset += size + 4
    return entries
