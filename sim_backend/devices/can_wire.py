"""The time CAN frames take on the wire, for emulators that answer at the real bus's pace.

A classic CAN bus carries one frame at a time. :class:`CanWire` keeps when the wire is next
free, so frames sent back to back (a SYNC and the TPDOs it triggers, an SDO request and its
response, many RPDOs in one cycle) arrive one after another, each after its
:func:`frame_time_s`. An emulator with wire time holds its answer until the moment the
last frame of it has arrived.
"""

from __future__ import annotations

import threading
import time

__all__ = ["CanWire", "frame_time_s"]


def frame_time_s(data_bytes: int, bit_rate: int) -> float:
    """Worst-case time of one standard (11-bit id) CAN data or remote frame on the wire.

    Bits: 47 + 8·n for ``n`` data bytes (SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8·n,
    CRC 15, CRC delimiter 1, ACK 2, EOF 7, interframe space 3), plus the worst-case stuff
    bits ``floor((34 + 8·n − 1) / 4)`` over the 34 + 8·n bits from SOF to the CRC, where a
    stuff bit can follow every 4 bits after the first 5 (ISO 11898-1, bit stuffing). A
    remote frame has ``n = 0``. Eight data bytes: 135 bits, 135 µs at 1 Mbit/s.
    """
    stuffed = 34 + 8 * data_bytes
    return (47 + 8 * data_bytes + (stuffed - 1) // 4) / bit_rate


class CanWire:
    """When one CAN bus is next free, on ``time.perf_counter``'s clock.

    Args:
        bit_rate: The bus's bit rate in bit/s.

    Attributes:
        busy_s: Total time frames have held the wire, in s.
        frames: Frames put on the wire.

    Raises:
        ValueError: a bit rate that is not positive.
    """

    def __init__(self, bit_rate: int) -> None:
        if bit_rate <= 0:
            raise ValueError(f"bit rate must be positive, got {bit_rate}")
        self.bit_rate = bit_rate
        self._free_at_s = 0.0
        self.busy_s = 0.0
        self.frames = 0
        self._lock = threading.Lock()

    def transmit(self, data_bytes: int, *, not_before_s: float | None = None) -> float:
        """Put one frame on the wire; the moment its last bit has arrived.

        The frame starts when the wire is free, and not before ``not_before_s`` (default:
        now): a reply cannot start before the request that caused it has arrived.
        """
        earliest_s = time.perf_counter() if not_before_s is None else not_before_s
        with self._lock:
            start_s = max(self._free_at_s, earliest_s)
            duration_s = frame_time_s(data_bytes, self.bit_rate)
            self._free_at_s = start_s + duration_s
            self.busy_s += duration_s
            self.frames += 1
            return self._free_at_s
