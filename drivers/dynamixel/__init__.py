"""Dynamixel Protocol 2.0: control tables, wire codec and the SDK port adapter.

Modules:
    control_table: X-series control tables as data keyed by :class:`Item` (addresses,
        sizes, access, initial values and units from the ROBOTIS e-manual), the operating
        modes, the hardware-error bits and their description, model lookup.
    protocol: the Protocol 2.0 codec (CRC-16, byte stuffing, instruction and status
        packets, the incremental :class:`PacketParser`, fast-read combined status). No I/O;
        the emulator in :mod:`herdsman.sim_backend.devices.dynamixel` speaks through it too.
    port: :class:`SerialPortHandler`, a ``dynamixel_sdk.PortHandler`` that opens pyserial
        URLs (``socket://`` with TCP_NODELAY) or a given serial-like object, with a
        per-handler latency allowance.

Errors raised here come from :mod:`herdsman.drivers.errors` (``UnknownModelError`` for a model with
no table, ``BusOpenError`` for a port that cannot be opened).
"""

from herdsman.drivers.dynamixel.control_table import (
    BAUD_RATES,
    MODELS,
    Field,
    HardwareError,
    Item,
    ModelInfo,
    OperatingMode,
    baud_rate_index,
    describe,
    model_by_name,
    model_by_number,
)
from herdsman.drivers.dynamixel.port import SerialLike, SerialPortHandler
from herdsman.drivers.dynamixel.protocol import (
    ALERT_BIT,
    BROADCAST_ID,
    ErrorCode,
    FastReadEntry,
    Instruction,
    Packet,
    PacketParser,
    crc16,
    encode_instruction,
    encode_status,
    parse_fast_read_status,
)

__all__ = [
    "ALERT_BIT",
    "BAUD_RATES",
    "BROADCAST_ID",
    "MODELS",
    "ErrorCode",
    "FastReadEntry",
    "Field",
    "HardwareError",
    "Instruction",
    "Item",
    "ModelInfo",
    "OperatingMode",
    "Packet",
    "PacketParser",
    "SerialLike",
    "SerialPortHandler",
    "baud_rate_index",
    "crc16",
    "describe",
    "encode_instruction",
    "encode_status",
    "model_by_name",
    "model_by_number",
    "parse_fast_read_status",
]
