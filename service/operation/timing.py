"""Timing of a loop that runs for as long as the service does, in bounded memory.

The service's control loop runs for days; its figures must not grow with it. A
:class:`LoopTiming` keeps the last :data:`WINDOW_CYCLES` cycles' periods (start to start)
and compute times (start to the end of the cycle's work) in ring buffers for percentiles,
plus whole-run counters and maxima. It is written by the loop's thread and read by any
other (the HTTP API, the benchmark) under one lock.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Final

import numpy as np

__all__ = ["WINDOW_CYCLES", "LoopTiming", "TimingSummary"]

WINDOW_CYCLES: Final = 4096
"""Cycles the percentiles are taken over (4 s at 1 kHz, 41 s at 100 Hz)."""


@dataclass(frozen=True, kw_only=True)
class TimingSummary:
    """The loop's timing as the API reports it (milliseconds where the name says ``_ms``).

    Attributes:
        target_period_ms: The control period the loop is locked to.
        cycles: Cycles run since the loop started.
        window_cycles: Cycles the percentiles are taken over.
        period_p50_ms: Median time from one cycle's start to the next's.
        period_p99_ms: Its 99th percentile.
        period_max_ms: Its largest value since the loop started.
        compute_p50_ms: Median time a cycle's work took (read to advance).
        compute_p99_ms: Its 99th percentile.
        compute_max_ms: Its largest value since the loop started.
        overruns: Cycles that ended after their deadline.
        missed_cycles: Ticks skipped to stay phase-locked after overruns.
    """

    target_period_ms: float
    cycles: int
    window_cycles: int
    period_p50_ms: float
    period_p99_ms: float
    period_max_ms: float
    compute_p50_ms: float
    compute_p99_ms: float
    compute_max_ms: float
    overruns: int
    missed_cycles: int


class LoopTiming:
    """Ring buffers and counters of a running loop's timing.

    Args:
        period_s: The control period the loop is locked to.
        window: Cycles kept for percentiles.

    Raises:
        ValueError: a period that is not positive, or a window below 2.
    """

    def __init__(self, period_s: float, *, window: int = WINDOW_CYCLES) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s}")
        if window < 2:
            raise ValueError(f"window must be at least 2, got {window}")
        self.period_s = period_s
        self._periods_s = np.zeros(window)
        self._computes_s = np.zeros(window)
        self._lock = threading.Lock()
        self._cycles = 0
        self._periods = 0
        self._last_start_s = math.nan
        self._period_max_s = 0.0
        self._compute_max_s = 0.0
        self._overruns = 0
        self._missed = 0

    def record(self, *, start_s: float, compute_s: float, overrun: bool, skipped: int) -> None:
        """One cycle: when it started, how long its work took, whether it overran."""
        with self._lock:
            window = self._computes_s.shape[0]
            self._computes_s[self._cycles % window] = compute_s
            self._compute_max_s = max(self._compute_max_s, compute_s)
            if math.isfinite(self._last_start_s):
                period_s = start_s - self._last_start_s
                self._periods_s[self._periods % window] = period_s
                self._periods += 1
                self._period_max_s = max(self._period_max_s, period_s)
            self._last_start_s = start_s
            self._cycles += 1
            self._overruns += int(overrun)
            self._missed += skipped

    def summary(self) -> TimingSummary:
        """The figures now (percentiles over the last :data:`WINDOW_CYCLES` cycles)."""
        with self._lock:
            window = self._computes_s.shape[0]
            computes = self._computes_s[: min(self._cycles, window)].copy()
            periods = self._periods_s[: min(self._periods, window)].copy()
            cycles, overruns, missed = self._cycles, self._overruns, self._missed
            period_max, compute_max = self._period_max_s, self._compute_max_s

        def percentile_ms(values: np.ndarray, q: float) -> float:
            return float(np.percentile(values, q)) * 1e3 if values.size else 0.0

        return TimingSummary(
            target_period_ms=self.period_s * 1e3,
            cycles=cycles,
            window_cycles=int(max(computes.size, periods.size)),
            period_p50_ms=percentile_ms(periods, 50),
            period_p99_ms=percentile_ms(periods, 99),
            period_max_ms=period_max * 1e3,
            compute_p50_ms=percentile_ms(computes, 50),
            compute_p99_ms=percentile_ms(computes, 99),
            compute_max_ms=compute_max * 1e3,
            overruns=overruns,
            missed_cycles=missed,
        )
