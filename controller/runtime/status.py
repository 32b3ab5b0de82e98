"""Per-cycle status of the control loop, kept in arrays of bounded size.

One row per control cycle: plant time, compute time, whether navigation ran, overrun and
skipped ticks, how many robots were OK / stale / faulted, how many joint commands the
safety filter changed, and how many robot pairs were in contact.

A run of any length keeps bounded memory: once the log holds :data:`MAX_STATUS_ROWS` rows,
every two neighbouring rows are merged into one and each row from then on summarises
twice as many cycles (:attr:`CycleStatusLog.cycles_per_row`). A merged row keeps the
first cycle's time, the largest compute time, whether any cycle navigated or overran, the
skipped ticks summed, and the largest of each count, so the worst cycles stay visible in
the run's plot. A run shorter than the bound keeps one row per cycle, exactly.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health, Int8Array

MAX_STATUS_ROWS: Final = 1 << 19
"""Rows a log holds before it merges neighbouring rows (about 22 MB of arrays)."""

STATUS_ROW_BYTES: Final = 8 + 8 + 1 + 1 + 6 * 4
"""Bytes one row takes in the log's arrays."""

_FIELDS: Final = (
    "time_s",
    "compute_s",
    "navigated",
    "overrun",
    "skipped",
    "n_ok",
    "n_stale",
    "n_fault",
    "filtered",
    "contacts",
)
_COUNTS: Final = ("n_ok", "n_stale", "n_fault", "filtered", "contacts")


class CycleStatusLog:
    """Log of per-cycle status, one row per cycle up to a bound, merged rows beyond it.

    Args:
        capacity: Cycles the log expects (rows are allocated for at most ``max_rows`` of
            them up front; the arrays grow, up to ``max_rows``, if more come).
        max_rows: Most rows kept; beyond them neighbouring rows merge (see the module).
    """

    def __init__(self, capacity: int, *, max_rows: int = MAX_STATUS_ROWS) -> None:
        if max_rows < 2:
            raise ValueError(f"max_rows must be at least 2; got {max_rows}")
        self._max_rows = max_rows
        self._allocate(max(0, min(capacity, max_rows)))
        self._rows = 0
        self._shift = 0  # each row summarises 2**shift cycles
        self._last_slot = -1

    def _allocate(self, rows: int) -> None:
        self.time_s: FloatArray = np.zeros(rows)
        self.compute_s: FloatArray = np.zeros(rows)
        self.navigated = np.zeros(rows, dtype=np.bool_)
        self.overrun = np.zeros(rows, dtype=np.bool_)
        self.skipped = np.zeros(rows, dtype=np.int32)
        self.n_ok = np.zeros(rows, dtype=np.int32)
        self.n_stale = np.zeros(rows, dtype=np.int32)
        self.n_fault = np.zeros(rows, dtype=np.int32)
        self.filtered = np.zeros(rows, dtype=np.int32)
        self.contacts = np.zeros(rows, dtype=np.int32)

    def __len__(self) -> int:
        return self._rows

    @property
    def cycles_per_row(self) -> int:
        """Control cycles each row summarises (1 until the log reached its bound)."""
        return 1 << self._shift

    def record(
        self,
        row: int,
        *,
        time_s: float,
        compute_s: float,
        navigated: bool,
        overrun: bool,
        skipped: int,
        health: Int8Array,
        filtered: int,
        contacts: int,
    ) -> None:
        """Store cycle ``row``'s status (rows skipped after overruns stay zero)."""
        slot = row >> self._shift
        while slot >= len(self.time_s):
            self._make_room()
            slot = row >> self._shift
        counts = np.bincount(health.astype(np.intp), minlength=len(Health))
        values = {
            "n_ok": int(counts[Health.OK]),
            "n_stale": int(counts[Health.STALE]),
            "n_fault": int(counts[Health.FAULT]),
            "filtered": filtered,
            "contacts": contacts,
        }
        if slot == self._last_slot:  # a later cycle of a merged row
            self.compute_s[slot] = max(self.compute_s[slot], compute_s)
            self.navigated[slot] |= navigated
            self.overrun[slot] |= overrun
            self.skipped[slot] += skipped
            for name, value in values.items():
                column = getattr(self, name)
                column[slot] = max(int(column[slot]), value)
        else:
            self.time_s[slot] = time_s
            self.compute_s[slot] = compute_s
            self.navigated[slot] = navigated
            self.overrun[slot] = overrun
            self.skipped[slot] = skipped
            for name, value in values.items():
                getattr(self, name)[slot] = value
        self._last_slot = slot
        self._rows = max(self._rows, slot + 1)

    def _make_room(self) -> None:
        size = len(self.time_s)
        if size < self._max_rows:
            old = {name: getattr(self, name) for name in _FIELDS}
            self._allocate(min(self._max_rows, max(2 * size, 1024)))
            for name, column in old.items():
                getattr(self, name)[:size] = column
            return
        # Full: merge rows pairwise, halving the rows used; later rows span twice the cycles.
        half = size // 2
        pairs = slice(0, 2 * half)
        self.time_s[:half] = self.time_s[pairs][::2]
        self.compute_s[:half] = self.compute_s[pairs].reshape(half, 2).max(axis=1)
        self.navigated[:half] = self.navigated[pairs].reshape(half, 2).any(axis=1)
        self.overrun[:half] = self.overrun[pairs].reshape(half, 2).any(axis=1)
        self.skipped[:half] = self.skipped[pairs].reshape(half, 2).sum(axis=1)
        for name in _COUNTS:
            column = getattr(self, name)
            column[:half] = column[pairs].reshape(half, 2).max(axis=1)
        for name in _FIELDS:
            getattr(self, name)[half:] = 0
        self._shift += 1
        self._rows = (self._rows + 1) // 2
        self._last_slot = -1 if self._last_slot < 0 else self._last_slot // 2

    def trimmed(self) -> CycleStatusLog:
        """A copy holding only the rows written so far."""
        out = CycleStatusLog(self._rows, max_rows=max(self._max_rows, 2))
        for name in _FIELDS:
            getattr(out, name)[:] = getattr(self, name)[: self._rows]
        out._rows = self._rows
        out._shift = self._shift
        out._last_slot = self._last_slot
        return out
