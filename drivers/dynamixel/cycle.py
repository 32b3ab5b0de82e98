"""The Dynamixel cycle's packets and units: goals into SYNC_WRITE packets, replies into SI.

What :class:`~herdsman.drivers.dynamixel.bus.DynamixelBus` does every control cycle, built
once per set of servos so that a cycle only packs values and checks what came back:

* :class:`SyncWritePlan`: one SYNC_WRITE of one goal register, framed once (header, length,
  the CRC of everything before the values); a cycle packs the values with one ``struct``
  and continues the CRC over them;
* :class:`ReadPlan`: the cycle's read request, its reply budget, and the ``struct`` that
  unpacks a whole FAST_SYNC_READ status (error, id, current, velocity, position, CRC per
  servo) in one call;
* :class:`ServoUnits`: register units ↔ SI per servo, and goals → clamped register values.

The cycle works on Python lists: at 6-24 servos one numpy call (about a microsecond of
fixed cost) costs more than the arithmetic it would vectorise, and a cycle used dozens.
The values are the same: ints converted to floats and multiplied by the same float64
factors, goals clamped to whole-number limits and rounded half to even (as ``np.rint``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import MODE_GOAL_KIND
from herdsman.drivers.dynamixel.control_table import ModelInfo
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    HEADER,
    Instruction,
    crc16,
    encode_instruction,
)

__all__ = [
    "FAST_RECORD",
    "READ_LENGTH",
    "READ_START",
    "ReadPlan",
    "ServoUnits",
    "SyncWritePlan",
    "fast_records",
]

# Present Current (126, 2) + Present Velocity (128, 4) + Present Position (132, 4): the same
# addresses on every X-series model (e-manual RAM tables); checked per model at open.
READ_START: Final = 126
"""First address of the cycle's read."""
READ_LENGTH: Final = 10
"""Bytes per servo of the cycle's read."""
FAST_RECORD: Final = np.dtype(
    [
        ("error", "u1"),
        ("id", "u1"),
        ("current", "<i2"),
        ("velocity", "<i4"),
        ("position", "<i4"),
        ("crc", "<u2"),
    ]
)
"""A FAST_SYNC_READ combined status from its first error byte on, one record per servo
(e-manual, Fast Sync Read): error, id, the 10-byte block, the segment's CRC."""
_RECORD_FORMAT: Final = "BBhiiH"  # FAST_RECORD as a struct format (little-endian, packed)
_SYNC_HEADER: Final = struct.Struct("<HH")  # SYNC_WRITE: start address, data length
_STUFFING_PATTERN: Final = b"\xff\xff\xfd"


class SyncWritePlan:
    """One SYNC_WRITE of a cycle's goals, framed once: only the goal values change.

    Args:
        ids: Every slot's servo id.
        slots: The slots whose goals it carries, in packet order.
        address: The goal register's address.
        size: Its size in bytes (2 or 4).

    Attributes:
        slots: The slots, in packet order.
        instruction_and_header: Instruction byte, start address and data length: the first
            bytes of the body, before the records.
        head: Header, broadcast id and LEN of the packet without byte stuffing.
        head_crc: CRC-16 of ``head`` followed by ``instruction_and_header``.
    """

    def __init__(self, ids: Sequence[int], slots: Sequence[int], address: int, size: int) -> None:
        self.slots = tuple(slots)
        self.instruction_and_header = bytes((Instruction.SYNC_WRITE,)) + _SYNC_HEADER.pack(
            address, size
        )
        # The records: id (U8) then the value, little-endian, per slot, back to back.
        self._records = struct.Struct("<" + ("Bi" if size == 4 else "Bh") * len(self.slots))
        self._arguments: list[int] = [0] * (2 * len(self.slots))
        self._arguments[0::2] = [ids[slot] for slot in self.slots]
        length = len(self.instruction_and_header) + self._records.size + 2  # + CRC
        self.head = HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8))
        self.head_crc = crc16(self.instruction_and_header, crc16(self.head))

    def packet(self, units: Sequence[int]) -> bytes:
        """The stuffed, CRC'd packet with these goals (register values, per slot).

        The same bytes :func:`~herdsman.drivers.dynamixel.protocol.encode_instruction` gives:
        a body that needs byte stuffing (rare: ``FF FF FD`` among the values) is encoded by
        it; any other is the precomputed head, the records and the CRC continued from
        :attr:`head_crc`.

        Raises:
            struct.error: a value that does not fit the register.
        """
        arguments = self._arguments
        arguments[1::2] = [units[slot] for slot in self.slots]
        values = self._records.pack(*arguments)
        body = self.instruction_and_header + values
        if _STUFFING_PATTERN in body:
            return encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, body[1:])
        return self.head + body + crc16(values, self.head_crc).to_bytes(2, "little")


@dataclass(frozen=True, eq=False)
class ReadPlan:
    """The cycle's read of some slots, built once: its packet, reply budget and ids.

    Attributes:
        slots: The slots read, in request order.
        index: The same as an index array.
        request: The whole instruction packet (FAST_SYNC_READ or SYNC_READ).
        budget_ms: How long to wait for the replies.
        ids: The servos' ids in request order, as bytes (a fast-read status lists them so).
        records: Unpacks a whole fast-read status of these slots (see :func:`fast_records`)
            into error, id, current, velocity, position, CRC per servo, flat.
    """

    slots: tuple[int, ...]
    index: np.ndarray
    request: bytes
    budget_ms: float
    ids: bytes
    records: struct.Struct

    @staticmethod
    def records_struct(count: int) -> struct.Struct:
        """The ``struct`` of a fast-read status of ``count`` servos."""
        return struct.Struct("<" + _RECORD_FORMAT * count)


def fast_records(error: int | None, parameters: bytes, count: int) -> bytes | None:
    """The per-servo records of a combined fast-read status, or ``None`` if it is not ``count``.

    ``error`` and ``parameters`` are the parsed packet's (its first error byte, then the
    rest). The parser strips the packet's CRC (the last record's) and has checked it: it
    covers every byte, the records' own CRCs included, so they are not checked again (two
    zero bytes stand in for the last one).
    """
    if error is None or len(parameters) != FAST_RECORD.itemsize * count - 3:
        return None
    return bytes((error,)) + parameters + b"\x00\x00"


class ServoUnits:
    """Register units ↔ SI per slot, and the goal limits, from the servos' models.

    Args:
        models: Each slot's control table.
        modes: Each slot's mode (``"velocity"``, ``"position"``, ``"extended_position"``,
            ``"current"``).
        limits: Each slot's goal range in register units, ``(low, high)``, whole numbers.

    Attributes:
        velocity_rad_s_per_unit: Per slot (list).
        position_rad_per_tick: Per slot (list).
        effort_n_m_per_unit: Per slot: current (or load) units → N·m (list).
        is_velocity: Per slot, velocity mode (list).
        is_position: Per slot, a position mode (list).
        goal_kind: Per slot, the goal kind its mode takes (int8 array).
        velocity_slots: ``(slot, rad/s per unit)`` of each velocity-mode slot.
    """

    def __init__(
        self,
        models: Sequence[ModelInfo],
        modes: Sequence[str],
        limits: Sequence[tuple[int, int]],
    ) -> None:
        self.velocity_rad_s_per_unit = [m.velocity_rad_s_per_unit for m in models]
        self.position_rad_per_tick = [m.position_rad_per_tick for m in models]
        self.effort_n_m_per_unit = [
            m.current_a_per_unit * m.torque_n_m_per_a
            if m.current_a_per_unit is not None
            else (m.load_fraction_per_unit or 0.0) * m.stall_torque_n_m
            for m in models
        ]
        # Current goals are in current units: N·m → A → units (0 where the model has none).
        current_units_per_n_m = [
            1.0 / (m.torque_n_m_per_a * m.current_a_per_unit)
            if m.current_a_per_unit is not None
            else 0.0
            for m in models
        ]
        self.is_velocity = [mode == "velocity" for mode in modes]
        self.is_position = [mode.endswith("position") for mode in modes]
        self.goal_kind = np.array([MODE_GOAL_KIND[mode] for mode in modes], dtype=np.int8)
        self._goal_kind_list: list[int] = self.goal_kind.tolist()
        # Register units per SI unit of each slot's goal (velocity, position or torque), as
        # numpy computes it (1.0 / x in float64, the same in Python).
        self._units_per_si = [
            1.0 / velocity if is_velocity else 1.0 / tick if is_position else current
            for velocity, tick, current, is_velocity, is_position in zip(
                self.velocity_rad_s_per_unit,
                self.position_rad_per_tick,
                current_units_per_n_m,
                self.is_velocity,
                self.is_position,
                strict=True,
            )
        ]
        # Per slot: the goal kind it takes, whether a stop holds the last position, units
        # per SI unit, and the limits (floats, as numpy clips with them).
        self._goal_rules = [
            (want, position, scale, float(low), float(high))
            for want, position, scale, (low, high) in zip(
                self._goal_kind_list, self.is_position, self._units_per_si, limits, strict=True
            )
        ]
        self.velocity_slots = [
            (slot, scale)
            for slot, (velocity, scale) in enumerate(
                zip(self.is_velocity, self.velocity_rad_s_per_unit, strict=True)
            )
            if velocity
        ]

    def goal_units(
        self, kind: Int8Array, goal: FloatArray, last_position_rad: Sequence[float]
    ) -> list[int]:
        """SI goals at the shaft → register values, clamped to each servo's limits.

        A goal whose kind is not the one its servo's mode takes, or that is not finite, is
        the stop goal: zero velocity or current, or the last measured position. Clamped
        first, so rounding never sees an overflow; the limits are whole numbers, so
        clamp-then-round equals round-then-clamp, and ``round`` rounds half to even.
        """
        isfinite = math.isfinite
        units: list[int] = []
        append = units.append
        for k, g, last, (want, position, scale, low, high) in zip(
            np.asarray(kind).tolist(),
            np.asarray(goal, dtype=float).tolist(),
            last_position_rad,
            self._goal_rules,
            strict=True,
        ):
            if k == want and isfinite(g):
                target = g
            elif position:
                target = last
            else:
                target = 0.0
            append(round(min(max(target * scale, low), high)))
        return units
