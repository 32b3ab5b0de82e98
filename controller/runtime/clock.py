"""Clocks that pace the control loop.

The loop asks a clock for the time and, when pacing to the wall clock, to sleep until a
deadline. Tests use :class:`SimulatedClock`, whose time moves only when told, so rates,
drift and overruns are checked exactly, with no dependence on the machine's scheduler.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source the loop can wait on."""

    def now_s(self) -> float:
        """Monotonic time in seconds."""
        ...

    def sleep_until(self, deadline_s: float) -> None:
        """Return once ``now_s() >= deadline_s`` (immediately if it already is)."""
        ...


class WallClock:
    """The machine's monotonic clock.

    ``sleep_until`` sleeps most of the wait and spins the last ``spin_s``: ``time.sleep``
    overshoots by a scheduler tick and more on a loaded host, so a pure sleep would make
    every cycle late.
    """

    def __init__(self, *, spin_s: float = 0.0005) -> None:
        self._spin_s = spin_s

    def now_s(self) -> float:
        """``time.perf_counter()`` in seconds."""
        return time.perf_counter()

    def sleep_until(self, deadline_s: float) -> None:
        """Sleep, then spin, until ``deadline_s``."""
        remaining_s = deadline_s - time.perf_counter()
        if remaining_s > self._spin_s:
            time.sleep(remaining_s - self._spin_s)
        while time.perf_counter() < deadline_s:
            pass


class SimulatedClock:
    """A clock that moves only when :meth:`advance` or :meth:`sleep_until` is called."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self.sleeps = 0

    def now_s(self) -> float:
        """The simulated time."""
        return self._now_s

    def advance(self, duration_s: float) -> None:
        """Let ``duration_s`` pass, as if work took that long."""
        self._now_s += duration_s

    def sleep_until(self, deadline_s: float) -> None:
        """Jump to ``deadline_s`` if it lies ahead."""
        self.sleeps += 1
        self._now_s = max(self._now_s, deadline_s)
