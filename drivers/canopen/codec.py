"""CANopen frame codecs: PDO layouts, EMCY, heartbeat, NMT, SYNC and expedited SDO.

No I/O here: every function turns values into the data bytes of one classic CAN frame
(at most 8 bytes) or back. Decoders check lengths and fields and raise
:class:`FrameError` on anything a conforming device would not send, so a garbage frame can
never become a value. The emulator in :mod:`herdsman.sim_backend.devices.canopen` builds its TPDOs
and EMCYs with the same layouts.

::

    DriverError
    └── FrameError (DriverError, ValueError)   data bytes that are not a valid frame

Layouts (CiA 301): a PDO mapping entry is ``index << 16 | subindex << 8 | bit length``;
PDO data is the mapped objects little-endian, back to back. EMCY is 8 bytes: error code
(U16), error register (U8), 5 manufacturer bytes. A heartbeat is one byte, the NMT state.
An NMT command is (command specifier, node id; 0 = all). An expedited SDO carries the
command byte, index (U16), subindex and 4 data bytes.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from herdsman.drivers.errors import DriverError

__all__ = [
    "EmcyMessage",
    "FrameError",
    "PdoEntry",
    "PdoLayout",
    "SdoFrame",
    "SdoKind",
    "decode_emcy",
    "decode_heartbeat",
    "decode_nmt",
    "decode_sdo",
    "decode_sync",
    "encode_emcy",
    "encode_heartbeat",
    "encode_nmt",
    "encode_sdo",
    "encode_sync",
]

MAX_DATA_BYTES: Final = 8
"""Classic CAN: at most 8 data bytes per frame."""

_FORMATS: Final = {
    (8, False): "B",
    (8, True): "b",
    (16, False): "H",
    (16, True): "h",
    (32, False): "I",
    (32, True): "i",
}


class FrameError(DriverError, ValueError):
    """Data bytes that are not a valid frame of the expected kind."""


@dataclass(frozen=True)
class PdoEntry:
    """One object mapped into a PDO.

    Attributes:
        index: Object index (0x1000-0xFFFF).
        subindex: Sub-index (0-255).
        bits: Length in bits (8, 16 or 32 here).
        signed: Whether the object is a signed integer (INTEGERn).
    """

    index: int
    subindex: int
    bits: int
    signed: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.index <= 0xFFFF or not 0 <= self.subindex <= 0xFF:
            raise ValueError(f"PDO entry 0x{self.index:X}:{self.subindex} out of range")
        if (self.bits, self.signed) not in _FORMATS:
            raise ValueError(f"PDO entry 0x{self.index:04X}: {self.bits} bits not supported")

    @property
    def mapping_value(self) -> int:
        """The U32 written to a mapping parameter sub-index (0x1600/0x1A00:n)."""
        return self.index << 16 | self.subindex << 8 | self.bits

    @classmethod
    def from_mapping_value(cls, value: int, *, signed: bool = False) -> PdoEntry:
        """The entry a mapping parameter value describes.

        Raises:
            FrameError: a length this codec does not map (not 8, 16 or 32 bits).
        """
        bits = value & 0xFF
        if (bits, signed) not in _FORMATS:
            raise FrameError(f"mapping value 0x{value:08X}: {bits} bits is not mappable here")
        return cls(value >> 16 & 0xFFFF, value >> 8 & 0xFF, bits, signed)


class PdoLayout:
    """The data layout of one PDO: its mapped objects in order.

    Args:
        entries: The mapped objects (at most 64 bits in all).

    Raises:
        ValueError: more than 8 bytes, or no entries.

    Example::

        >>> layout = PdoLayout([PdoEntry(0x6040, 0, 16), PdoEntry(0x60FF, 0, 32, True)])
        >>> layout.unpack(layout.pack((0x0F, -1000)))
        (15, -1000)
    """

    def __init__(self, entries: Sequence[PdoEntry]) -> None:
        self.entries = tuple(entries)
        if not self.entries:
            raise ValueError("a PDO layout needs at least one entry")
        self._struct = struct.Struct(
            "<" + "".join(_FORMATS[(entry.bits, entry.signed)] for entry in self.entries)
        )
        if self._struct.size > MAX_DATA_BYTES:
            raise ValueError(f"PDO layout of {self._struct.size} bytes exceeds 8")

    @property
    def size(self) -> int:
        """Data bytes of the PDO."""
        return self._struct.size

    @property
    def format(self) -> str:
        """The ``struct`` format of the PDO data (little-endian, e.g. ``"<Hi"``)."""
        return self._struct.format

    def pack(self, values: Sequence[int]) -> bytes:
        """The PDO data for ``values`` (one integer per entry).

        Raises:
            FrameError: a value that does not fit its entry.
        """
        try:
            return self._struct.pack(*(int(v) for v in values))
        except struct.error as err:
            raise FrameError(f"PDO values {tuple(values)} do not fit the layout: {err}") from err

    def pack_into(self, buffer: bytearray, values: Sequence[int]) -> None:
        """Write the PDO data for ``values`` into the first :attr:`size` bytes of ``buffer``.

        The cyclic path's :meth:`pack`: it rewrites a prebuilt frame's data in place.

        Raises:
            FrameError: a value that does not fit its entry, or a buffer too short.
        """
        try:
            self._struct.pack_into(buffer, 0, *values)
        except struct.error as err:
            raise FrameError(f"PDO values {tuple(values)} do not fit the layout: {err}") from err

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        """The values in PDO data.

        Raises:
            FrameError: the data is not exactly :attr:`size` bytes (a PDO of another
                mapping, or a corrupted frame).
        """
        if len(data) != self._struct.size:
            raise FrameError(f"PDO of {len(data)} bytes, expected {self._struct.size}")
        values: tuple[int, ...] = self._struct.unpack(data)
        return values

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PdoLayout) and other.entries == self.entries

    def __hash__(self) -> int:
        return hash(self.entries)

    def __repr__(self) -> str:
        items = ", ".join(f"0x{e.index:04X}:{e.subindex}/{e.bits}" for e in self.entries)
        return f"PdoLayout({items})"


# --- EMCY ------------------------------------------------------------------------------

_EMCY: Final = struct.Struct("<HB5s")


@dataclass(frozen=True)
class EmcyMessage:
    """An emergency message.

    Attributes:
        code: Emergency error code (U16); 0x0000 = error reset / no error.
        register: Error register 0x1001 (bit 0 generic, 1 current, 2 voltage, 3
            temperature, 4 communication, 5 profile, 7 manufacturer).
        manufacturer: 5 manufacturer-specific bytes.
    """

    code: int
    register: int
    manufacturer: bytes = bytes(5)


def encode_emcy(message: EmcyMessage) -> bytes:
    """The 8 data bytes of an EMCY.

    Raises:
        FrameError: a field out of range.
    """
    if len(message.manufacturer) != 5:
        raise FrameError("EMCY manufacturer field must be 5 bytes")
    try:
        return _EMCY.pack(message.code, message.register, message.manufacturer)
    except struct.error as err:
        raise FrameError(f"EMCY {message} out of range: {err}") from err


def decode_emcy(data: bytes | bytearray) -> EmcyMessage:
    """The EMCY in 8 data bytes.

    Raises:
        FrameError: not 8 bytes.
    """
    if len(data) != _EMCY.size:
        raise FrameError(f"EMCY of {len(data)} bytes, expected 8")
    code, register, manufacturer = _EMCY.unpack(bytes(data))
    return EmcyMessage(int(code), int(register), bytes(manufacturer))


# --- heartbeat, NMT, SYNC ---------------------------------------------------------------

_NMT_STATES: Final = frozenset({0x00, 0x04, 0x05, 0x7F})
_NMT_COMMANDS: Final = frozenset({0x01, 0x02, 0x80, 0x81, 0x82})


def encode_heartbeat(state: int) -> bytes:
    """The one data byte of a heartbeat (or boot-up, state 0).

    Raises:
        FrameError: not an NMT state (0, 4, 5, 127).
    """
    if state not in _NMT_STATES:
        raise FrameError(f"0x{state:X} is not an NMT state")
    return bytes((state,))


def decode_heartbeat(data: bytes | bytearray) -> int:
    """The NMT state in a heartbeat; bit 7 (the node-guarding toggle) is ignored.

    Raises:
        FrameError: not one byte, or not an NMT state.
    """
    if len(data) != 1:
        raise FrameError(f"heartbeat of {len(data)} bytes, expected 1")
    state = data[0] & 0x7F
    if state not in _NMT_STATES:
        raise FrameError(f"heartbeat state 0x{state:02X} is not an NMT state")
    return state


def encode_nmt(command: int, node_id: int) -> bytes:
    """The two data bytes of an NMT command (node id 0 addresses every node).

    Raises:
        FrameError: an unknown command or a node id outside 0-127.
    """
    if command not in _NMT_COMMANDS or not 0 <= node_id <= 127:
        raise FrameError(f"NMT command 0x{command:X} to node {node_id} is not valid")
    return bytes((command, node_id))


def decode_nmt(data: bytes | bytearray) -> tuple[int, int]:
    """``(command, node id)`` of an NMT command frame.

    Raises:
        FrameError: not two bytes, an unknown command or a node id above 127.
    """
    if len(data) != 2:
        raise FrameError(f"NMT command of {len(data)} bytes, expected 2")
    command, node_id = data[0], data[1]
    if command not in _NMT_COMMANDS or node_id > 127:
        raise FrameError(f"NMT command 0x{command:02X} to node {node_id} is not valid")
    return command, node_id


def encode_sync(counter: int | None = None) -> bytes:
    """SYNC data: empty, or the 1-byte counter (1-240) when counters are on.

    Raises:
        FrameError: a counter outside 1-240.
    """
    if counter is None:
        return b""
    if not 1 <= counter <= 240:
        raise FrameError(f"SYNC counter {counter} outside 1-240")
    return bytes((counter,))


def decode_sync(data: bytes | bytearray) -> int | None:
    """The counter of a SYNC, or ``None`` for a SYNC without one.

    Raises:
        FrameError: more than one byte, or a counter outside 1-240.
    """
    if not data:
        return None
    if len(data) != 1 or not 1 <= data[0] <= 240:
        raise FrameError(f"SYNC data {bytes(data).hex()} is not valid")
    return int(data[0])


# --- expedited SDO ----------------------------------------------------------------------


class SdoKind(enum.Enum):
    """The expedited SDO frames this codec knows (CiA 301 7.2.4.3)."""

    UPLOAD_REQUEST = "upload request"
    UPLOAD_RESPONSE = "upload response"
    DOWNLOAD_REQUEST = "download request"
    DOWNLOAD_RESPONSE = "download response"
    ABORT = "abort"


@dataclass(frozen=True)
class SdoFrame:
    """One expedited SDO frame.

    Attributes:
        kind: Which frame.
        index: Object index.
        subindex: Sub-index.
        data: 1-4 data bytes of an expedited download request or upload response (empty
            otherwise).
        abort_code: The abort code of an abort frame (0 otherwise).
    """

    kind: SdoKind
    index: int
    subindex: int
    data: bytes = b""
    abort_code: int = 0


_SDO: Final = struct.Struct("<BHB4s")
# Command specifiers (bits 5-7) and the expedited / size-indicated bits.
_CCS_DOWNLOAD: Final = 1 << 5
_CCS_UPLOAD: Final = 2 << 5
_SCS_UPLOAD: Final = 2 << 5
_SCS_DOWNLOAD: Final = 3 << 5
_CS_ABORT: Final = 4 << 5
_EXPEDITED: Final = 0x02
_SIZE_INDICATED: Final = 0x01


def _expedited(specifier: int, data: bytes) -> int:
    if not 1 <= len(data) <= 4:
        raise FrameError(f"an expedited SDO carries 1-4 bytes, got {len(data)}")
    return specifier | (4 - len(data)) << 2 | _EXPEDITED | _SIZE_INDICATED


def encode_sdo(frame: SdoFrame, *, from_server: bool) -> bytes:
    """The 8 data bytes of an expedited SDO frame.

    Args:
        frame: The frame.
        from_server: Whether the server (device) sends it: responses and server aborts.

    Raises:
        FrameError: a request sent by a server or a response by a client, a field out of
            range, or a data length an expedited frame cannot carry.
    """
    if not 0 <= frame.index <= 0xFFFF or not 0 <= frame.subindex <= 0xFF:
        raise FrameError(f"SDO object 0x{frame.index:X}:{frame.subindex} out of range")
    kind = frame.kind
    server_kinds = (SdoKind.UPLOAD_RESPONSE, SdoKind.DOWNLOAD_RESPONSE)
    client_kinds = (SdoKind.UPLOAD_REQUEST, SdoKind.DOWNLOAD_REQUEST)
    if (kind in server_kinds and not from_server) or (kind in client_kinds and from_server):
        raise FrameError(f"a {'server' if from_server else 'client'} does not send {kind.value}")
    payload = b"\x00" * 4
    if kind is SdoKind.UPLOAD_REQUEST:
        command = _CCS_UPLOAD
    elif kind is SdoKind.DOWNLOAD_RESPONSE:
        command = _SCS_DOWNLOAD
    elif kind is SdoKind.DOWNLOAD_REQUEST:
        command = _expedited(_CCS_DOWNLOAD, frame.data)
        payload = frame.data.ljust(4, b"\x00")
    elif kind is SdoKind.UPLOAD_RESPONSE:
        command = _expedited(_SCS_UPLOAD, frame.data)
        payload = frame.data.ljust(4, b"\x00")
    else:
        if not 0 <= frame.abort_code <= 0xFFFFFFFF:
            raise FrameError(f"abort code {frame.abort_code} out of range")
        command = _CS_ABORT
        payload = frame.abort_code.to_bytes(4, "little")
    return _SDO.pack(command, frame.index, frame.subindex, payload)


def decode_sdo(data: bytes | bytearray, *, from_server: bool) -> SdoFrame:
    """The expedited SDO frame in 8 data bytes.

    Args:
        data: The frame's data.
        from_server: Whether it came from the server (COB-ID 0x580 + node).

    Raises:
        FrameError: not 8 bytes, a command this codec does not handle (segmented or
            block transfers), or an inconsistent size field.
    """
    if len(data) != _SDO.size:
        raise FrameError(f"SDO frame of {len(data)} bytes, expected 8")
    command, index, subindex, payload = _SDO.unpack(bytes(data))
    specifier = command & 0xE0
    if specifier == _CS_ABORT:
        return SdoFrame(
            SdoKind.ABORT, index, subindex, abort_code=int.from_bytes(payload, "little")
        )
    if from_server:
        if specifier == _SCS_DOWNLOAD and command == _SCS_DOWNLOAD:
            return SdoFrame(SdoKind.DOWNLOAD_RESPONSE, index, subindex)
        if specifier == _SCS_UPLOAD:
            return SdoFrame(SdoKind.UPLOAD_RESPONSE, index, subindex, _payload(command, payload))
    else:
        if specifier == _CCS_UPLOAD and command == _CCS_UPLOAD:
            return SdoFrame(SdoKind.UPLOAD_REQUEST, index, subindex)
        if specifier == _CCS_DOWNLOAD:
            return SdoFrame(SdoKind.DOWNLOAD_REQUEST, index, subindex, _payload(command, payload))
    raise FrameError(f"SDO command byte 0x{command:02X} is not an expedited frame")


def _payload(command: int, payload: bytes) -> bytes:
    if command & 0x1C != (command & 0x0C) or not command & _EXPEDITED:
        raise FrameError(f"SDO command byte 0x{command:02X} is not an expedited transfer")
    if not command & _SIZE_INDICATED:
        return payload  # expedited without size: all 4 bytes (CiA 301 allows it)
    return payload[: 4 - (command >> 2 & 0x03)]
