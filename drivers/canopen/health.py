"""The health of the drives on one CANopen bus, as the driver's reads show it.

Per drive, what :class:`~herdsman.drivers.canopen.bus.CanOpenBus` latches (a fault, until
re-arm) and what it only reports (a warning), from the EMCYs, heartbeats, boot-ups and
statuswords each read collected; see the bus module's docstring for the rules and
:mod:`~herdsman.drivers.canopen.supervision` for the EMCY classification and the RPDO
gaps that tell a stall of the driver from a fault of the drive. No I/O here.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from typing import Final

from herdsman.drivers.canopen.objects import (
    NMT_STATE_NAMES,
    STATUS_WARNING,
    DriveState,
    describe_emcy,
    drive_state,
)
from herdsman.drivers.canopen.supervision import RPDO_TIMEOUT, EmcyPolicy, RpdoGapMonitor

__all__ = ["ENABLE_GRACE_READS", "OPERATIONAL", "DriveHealth"]

_LOG = logging.getLogger(__name__)

OPERATIONAL: Final = 0x05
"""NMT state OPERATIONAL in a heartbeat."""
ENABLE_GRACE_READS: Final = 3
"""Reads a drive may take to show OPERATION ENABLED after it was enabled."""
# Statuswords showing OPERATION ENABLED without the warning bit: the state is in the low
# byte (drive_state looks at no other bits), the high byte is free.
_ENABLED_WORDS: Final = frozenset(
    high << 8 | low
    for low in range(256)
    if drive_state(low) is DriveState.OPERATION_ENABLED and not low & STATUS_WARNING
    for high in range(256)
)


class DriveHealth:
    """Latched faults, warnings and the consumer timers of the drives, one per slot.

    Args:
        labels: How log lines name each slot's drive.
        emcy_policy: The bus's ``emcy`` table.
        gaps: The monitor of the driver's own RPDO stream (stall or fault?).
        heartbeat_timeout_s: The heartbeat consumer's timeout.
        missed_reads_to_fault: Reads an unclassified EMCY may wait for a statusword.

    Attributes:
        fault: Per slot, the latched reason, or ``""``.
        stopped: Per slot, whether the drive gets the stop command.
        configured: Per slot, whether the drive holds this driver's configuration (a
            boot-up message clears it).
        grace: Per slot, reads left for an enabled drive to show OPERATION ENABLED.
        held: Per slot, a reason only a stall of the driver would explain, held until the
            next write tells whether there was one (``""`` if none).
        heartbeat_s: Per slot, the plant time of the last new heartbeat (NaN: none yet).
        seen_heartbeats: Per slot, the heartbeat count at that time.
        seen_bootups: Per slot, the boot-up count the configuration saw.
    """

    def __init__(
        self,
        labels: Sequence[str],
        *,
        emcy_policy: EmcyPolicy,
        gaps: RpdoGapMonitor,
        heartbeat_timeout_s: float,
        missed_reads_to_fault: int,
    ) -> None:
        n = len(labels)
        self._labels = tuple(labels)
        self._emcy_policy = emcy_policy
        self._gaps = gaps
        self._heartbeat_timeout_s = heartbeat_timeout_s
        self._missed_reads_to_fault = missed_reads_to_fault
        # Plain lists: the cycle visits the drives one by one, and at 6-24 drives list
        # indexing is cheaper than numpy's per-element access.
        self.fault = [""] * n
        self.stopped = [True] * n
        self.configured = [False] * n
        self.grace = [0] * n
        self.held = [""] * n
        self.heartbeat_s = [math.nan] * n
        self.seen_heartbeats = [0] * n
        self.seen_bootups = [0] * n
        # EMCYs the bus table does not classify, waiting for a statusword to tell whether
        # the drive stopped: (code, register, reads waited).
        self.undecided: list[list[tuple[int, int, int]]] = [[] for _ in range(n)]
        self._warning_bit = [False] * n
        self._warnings: list[tuple[int, str]] = []
        self._warnings_lock = threading.Lock()

    # -- latching and warnings ---------------------------------------------------------------

    def latch(self, slot: int, reason: str) -> None:
        """Latch a fault (the first reason is kept) and stop the drive."""
        if not self.fault[slot]:
            self.fault[slot] = reason
            self.stopped[slot] = True

    def warn(self, slot: int, text: str) -> None:
        """Log a warning and keep it for :meth:`drain_warnings`."""
        _LOG.warning("%s: %s", self._labels[slot], text)
        with self._warnings_lock:
            self._warnings.append((slot, text))

    def drain_warnings(self) -> list[tuple[int, str]]:
        """Warnings since the last drain, oldest first: ``(slot, text)``."""
        with self._warnings_lock:
            warnings, self._warnings = self._warnings, []
        return warnings

    def forget(self, slot: int) -> None:
        """A re-armed drive: no latched fault, nothing held or waiting."""
        self.fault[slot] = ""
        self.held[slot] = ""
        self.undecided[slot] = []

    # -- what a read saw -----------------------------------------------------------------------

    def check_emcys(
        self,
        slot: int,
        emcys: Sequence[tuple[int, int]],
        statusword: int | None,
        stalled: bool,
    ) -> None:
        """Classify one drive's EMCYs (see :mod:`~herdsman.drivers.canopen.supervision`).

        An EMCY the bus table does not classify waits for a statusword: FAULT makes it a
        fault, a drive still working makes it a warning once a second statusword (sampled
        surely after the EMCY) agrees.
        """
        undecided = self.undecided[slot]
        if not emcys and not undecided:
            return
        in_fault = statusword is not None and drive_state(statusword) in (
            DriveState.FAULT,
            DriveState.FAULT_REACTION_ACTIVE,
        )
        policy = self._emcy_policy
        limit = self._missed_reads_to_fault
        waiting: list[tuple[int, int, int]] = []
        for code, register, waited in [*undecided, *((c, r, 0) for c, r in emcys)]:
            action = policy.configured(code)
            if action is None:
                if code == 0:
                    continue
                if in_fault:
                    action = "fault"
                elif (statusword is None or waited == 0) and waited < limit:
                    waiting.append((code, register, waited + 1))
                    continue
                else:
                    action = "warning"
            text = f"EMCY 0x{code:04X} ({describe_emcy(code)}), error register 0x{register:02X}"
            if action == "fault":
                self.latch(slot, text)
            elif action == "warning":
                if code == RPDO_TIMEOUT:
                    text += self._rpdo_timeout_cause(stalled)
                self.warn(slot, text)
        self.undecided[slot] = waiting

    def _rpdo_timeout_cause(self, stalled: bool) -> str:
        if stalled:
            return (
                f": this driver sent no command for {self._gaps.last_gap_s:.2f} s; the drive "
                "quick-stopped and the next RPDO re-enabled it"
            )
        return ": the drive missed RPDOs this driver sent (lost on the bus?)"

    def check_heartbeat(
        self,
        slot: int,
        now_s: float,
        heartbeats: int,
        bootups: int,
        nmt_state: int,
        stalled: bool,
    ) -> None:
        """One drive's boot-ups and heartbeat (counts and state as the read took them).

        Right after a stall of this driver its clock samples say nothing about when the
        heartbeats came: the consumer timer starts again at ``now_s``.
        """
        if not self.configured[slot]:
            return
        if bootups != self.seen_bootups[slot]:
            self.configured[slot] = False
            self.latch(
                slot,
                "drive restarted (boot-up message): its PDO mapping and mode are lost; "
                "re-arm re-configures it",
            )
            return
        if heartbeats != self.seen_heartbeats[slot] or math.isnan(self.heartbeat_s[slot]):
            self.seen_heartbeats[slot] = heartbeats
            self.heartbeat_s[slot] = now_s
            if nmt_state not in (-1, OPERATIONAL):
                name = NMT_STATE_NAMES.get(nmt_state, f"0x{nmt_state:02X}")
                self.latch(slot, f"NMT state {name}, expected OPERATIONAL")
            return
        if stalled:
            self.heartbeat_s[slot] = now_s
            return
        age_s = now_s - float(self.heartbeat_s[slot])
        if age_s > self._heartbeat_timeout_s:
            self.latch(slot, f"no heartbeat for {age_s:.2f} s")

    def check_cycle(
        self,
        now_s: float,
        statuswords: Sequence[int | None],
        emcys: Sequence[Sequence[tuple[int, int]]],
        heartbeats: Sequence[int],
        bootups: Sequence[int],
        nmt_state: Sequence[int],
        stalled: bool,
    ) -> None:
        """Everything one read saw, for every drive, in the order the rules need.

        EMCYs and heartbeats first (an EMCY names the cause of the FAULT a statusword
        shows), then the statuswords. The usual drive (no EMCY, a heartbeat counted or not
        yet due, OPERATION ENABLED without a warning) takes the short way through each
        check, with the same outcome as :meth:`check_emcys`, :meth:`check_heartbeat` and
        :meth:`check_statusword`.
        """
        undecided = self.undecided
        configured, seen_bootups = self.configured, self.seen_bootups
        seen_heartbeats, heartbeat_s = self.seen_heartbeats, self.heartbeat_s
        timeout_s = self._heartbeat_timeout_s
        for slot in range(len(statuswords)):
            if emcys[slot] or undecided[slot]:
                self.check_emcys(slot, emcys[slot], statuswords[slot], stalled)
            if not configured[slot]:
                continue
            if (
                stalled
                or bootups[slot] != seen_bootups[slot]
                or heartbeats[slot] != seen_heartbeats[slot]
                or heartbeat_s[slot] != heartbeat_s[slot]  # NaN: no heartbeat seen yet
                or now_s - heartbeat_s[slot] > timeout_s
            ):
                self.check_heartbeat(
                    slot, now_s, heartbeats[slot], bootups[slot], nmt_state[slot], stalled
                )
        enabled_words = _ENABLED_WORDS
        warning_bit, stopped, grace = self._warning_bit, self.stopped, self.grace
        for slot, word in enumerate(statuswords):
            if word is None:
                continue
            if word in enabled_words:
                # OPERATION ENABLED, no warning: what check_statusword does with it.
                warning_bit[slot] = False
                if not stopped[slot]:
                    grace[slot] = 0
            else:
                self.check_statusword(slot, word, stalled)

    def check_statusword(self, slot: int, statusword: int, stalled: bool) -> None:
        """One drive's statusword: FAULT latches, a drive that left OPERATION ENABLED too."""
        state = drive_state(statusword)
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            self.latch(slot, f"drive in {state.value} (statusword 0x{statusword:04X})")
            return
        warning = bool(statusword & STATUS_WARNING)
        if warning and not self._warning_bit[slot]:
            self.warn(slot, f"drive warning (statusword 0x{statusword:04X}, bit 7)")
        self._warning_bit[slot] = warning
        if self.stopped[slot]:
            return
        if state is DriveState.OPERATION_ENABLED:
            self.grace[slot] = 0
            return
        if state is DriveState.QUICK_STOP_ACTIVE and stalled:
            return  # the command watchdog stopped it; the next RPDO re-enables it
        if self.grace[slot] > 0:
            self.grace[slot] -= 1
            return
        shown = state.value if state is not None else "an undefined state"
        reason = f"drive left OPERATION ENABLED: {shown} (statusword 0x{statusword:04X})"
        if state is DriveState.QUICK_STOP_ACTIVE:
            # The deadline monitor's reaction: a stall inside this very read would explain
            # it, and only the next write's clock sample can tell.
            if not self.held[slot]:
                self.held[slot] = reason
            return
        self.latch(slot, reason)
