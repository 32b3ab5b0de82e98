"""What the CANopen driver makes of EMCYs and of gaps in its own RPDO stream.

Two jobs of :class:`~herdsman.drivers.canopen.bus.CanOpenBus` that need no I/O:

EMCY classification (:class:`EmcyPolicy`). CiA 301 v4.2 §7.2.7 gives an EMCY an error code
(table 21: its class in the high byte, 0x00xx reset or no error, 0x10xx generic, 0x2xxx
current, 0x3xxx voltage, 0x4xxx temperature, 0x5xxx device hardware, 0x6xxx software,
0x7xxx additional modules, 0x8xxx monitoring with 0x81xx communication and 0x82xx protocol
errors, 0x9xxx external, 0xF0xx additional functions, 0xFFxx device specific) but does not
say whether the device stopped: that is the drive's state. CiA 402 shows it in the
statusword: bit 3 (FAULT, FAULT REACTION ACTIVE) when the drive had to stop, bit 7
(warning) when it goes on. So an EMCY is

* what the bus's ``emcy`` table says for its code (a single code before a range):
  ``"fault"`` (latched), ``"warning"`` (a health event, the robot goes on) or ``"ignore"``;
* else a **fault** when the drive's statusword shows FAULT or FAULT REACTION ACTIVE (the
  one that answers the same SYNC, or the next one: an EMCY may overtake the TPDO that shows
  the fault), and a **warning** when it shows a drive still working (a warning on a noisy
  bus such as 0x8120 "CAN in error passive mode", or a manufacturer code 0xFFxx);
* 0x0000 (error reset or no error) is never either.

RPDO gaps (:class:`RpdoGapMonitor`). The drives' deadline monitor (RPDO1's event timer =
``watchdog_s``) quick-stops a drive whose RPDOs stop and sends EMCY 0x8250. Whether the
driver itself stalled is known only from its own clock samples: each ``read``/``write``
gets the plant time ``now_s`` when it starts, and the RPDOs of a write go out somewhere
between that write's ``now_s`` and the next call's. A gap of 0.8 × ``watchdog_s`` is a
stall of the driver (the margin covers the drive's timer running a little fast):

* seen by a read (``now_s`` − last write): a stall in ``advance`` or before the read;
* seen by a write (``now_s`` − previous write): a stall in the compute phase, or inside
  the previous read after its ``now_s`` was taken; the reads right after that write still
  see the drive's reaction (its EMCY and QUICK STOP ACTIVE), so the stall counts for them.

What a read sees that only a stall would explain, but no clock sample shows one yet (a
stall inside the read itself), is held until the next write tells whether there was a gap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from herdsman.config.hardware import BusConfig, EmcyAction

__all__ = ["RPDO_TIMEOUT", "STALL_FRACTION", "EmcyAction", "EmcyPolicy", "RpdoGapMonitor"]

RPDO_TIMEOUT: Final = 0x8250
"""EMCY code of the RPDO deadline monitor (CiA 301 table 21: protocol error, RPDO timeout)."""
STALL_FRACTION: Final = 0.8
"""A gap of this fraction of ``watchdog_s`` in the driver's writes is a stall of its own."""
_STALL_READS: Final = 2  # reads after a gap-ending write that still see the drive's reaction
_ERROR_RESET: Final = 0x0000


@dataclass(frozen=True)
class EmcyPolicy:
    """The ``emcy`` table of one bus: error code → action.

    Attributes:
        table: ``(low, high, action)`` entries, single codes first (they win over a range).
    """

    table: tuple[tuple[int, int, EmcyAction], ...] = ()

    @classmethod
    def from_config(cls, config: BusConfig) -> EmcyPolicy:
        """The policy of a bus table's ``emcy`` keys (validated by the config schema)."""
        return cls(config.emcy_table())

    def configured(self, code: int) -> EmcyAction | None:
        """The action the table gives ``code``, or ``None`` when it does not list it."""
        for low, high, action in self.table:
            if low <= code <= high:
                return action
        return None

    def action(self, code: int, *, drive_in_fault: bool) -> EmcyAction:
        """What an EMCY is, given whether the drive shows FAULT (see the module docstring)."""
        if code == _ERROR_RESET:
            return "ignore"
        configured = self.configured(code)
        if configured is not None:
            return configured
        return "fault" if drive_in_fault else "warning"


class RpdoGapMonitor:
    """Gaps in a driver's RPDO stream, on the plant clock (see the module docstring).

    Args:
        watchdog_s: The drives' RPDO deadline, s (0 = no deadline monitoring: no stalls).
    """

    def __init__(self, watchdog_s: float) -> None:
        self._threshold_s = STALL_FRACTION * watchdog_s
        self._last_write_s: float | None = None
        self._reads_since_gap = _STALL_READS
        self.last_gap_s = 0.0
        """Length of the last stall seen, s."""

    def reset(self, now_s: float) -> None:
        """The RPDOs start (again) now, e.g. after the drives were enabled."""
        self._last_write_s = now_s

    def forget(self) -> None:
        """No RPDOs yet (a closed bus): no gap until the first write."""
        self._last_write_s = None
        self._reads_since_gap = _STALL_READS

    def ongoing(self, now_s: float) -> bool:
        """Whether no write came for a stall's length up to ``now_s``."""
        last = self._last_write_s
        if self._threshold_s <= 0 or last is None or now_s - last < self._threshold_s:
            return False
        self.last_gap_s = now_s - last
        return True

    def on_write(self, now_s: float) -> bool:
        """A write at ``now_s``; returns whether it ends a stall."""
        ended = self.ongoing(now_s)
        if ended:
            self._reads_since_gap = 0
        self._last_write_s = now_s
        return ended

    def on_read(self, now_s: float) -> bool:
        """A read at ``now_s``; returns whether a stall explains what the drives show now."""
        recent = self._reads_since_gap < _STALL_READS
        self._reads_since_gap += 1
        return self.ongoing(now_s) or recent
