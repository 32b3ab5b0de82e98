"""Per-cycle status of the control loop, kept in preallocated arrays.

One row per control cycle: plant time, compute time, whether navigation ran, overrun and
skipped ticks, how many robots were OK / stale / faulted, how many joint commands the
safety filter changed, and how many robot pairs were in contact.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health, Int8Array


class CycleStatusLog:
    """Fixed-capacity log of per-cycle status, one row per cycle.

    Args:
        capacity: Most cycles the log will hold.
    """

    def __init__(self, capacity: int) -> None:
        self.time_s: FloatArray = np.zeros(capacity)
        self.compute_s: FloatArray = np.zeros(capacity)
        self.navigated = np.zeros(capacity, dtype=np.bool_)
        self.overrun = np.zeros(capacity, dtype=np.bool_)
        self.skipped = np.zeros(capacity, dtype=np.int32)
        self.n_ok = np.zeros(capacity, dtype=np.int32)
        self.n_stale = np.zeros(capacity, dtype=np.int32)
        self.n_fault = np.zeros(capacity, dtype=np.int32)
        self.filtered = np.zeros(capacity, dtype=np.int32)
        self.contacts = np.zeros(capacity, dtype=np.int32)
        self._rows = 0

    def __len__(self) -> int:
        return self._rows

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
        """Store one cycle's status in row ``row`` (rows skipped after overruns stay zero)."""
        self.time_s[row] = time_s
        self.compute_s[row] = compute_s
        self.navigated[row] = navigated
        self.overrun[row] = overrun
        self.skipped[row] = skipped
        counts = np.bincount(health.astype(np.intp), minlength=len(Health))
        self.n_ok[row] = counts[Health.OK]
        self.n_stale[row] = counts[Health.STALE]
        self.n_fault[row] = counts[Health.FAULT]
        self.filtered[row] = filtered
        self.contacts[row] = contacts
        self._rows = max(self._rows, row + 1)

    def trimmed(self) -> CycleStatusLog:
        """A copy holding only the rows written so far."""
        out = CycleStatusLog(self._rows)
        for name in (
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
        ):
            getattr(out, name)[:] = getattr(self, name)[: self._rows]
        out._rows = self._rows
        return out
