"""Waiting for a moment on the wall clock more precisely than ``time.sleep`` alone.

Emulators that answer at the pace of the real wire (Dynamixel packets, CAN frames) wait for
moments a few hundred microseconds apart. ``time.sleep`` overshoots such short waits by a
scheduler tick, so the last part of a wait is spent spinning on ``time.perf_counter``.
"""

from __future__ import annotations

import time
from typing import Final

__all__ = ["wait_until"]

_SPIN_BELOW_S: Final = 0.002  # closer than this to a deadline, spin instead of sleeping


def wait_until(deadline_s: float) -> None:
    """Return at ``time.perf_counter() >= deadline_s``: sleep while far, spin when close."""
    while True:
        remaining = deadline_s - time.perf_counter()
        if remaining <= 0.0:
            return
        if remaining > _SPIN_BELOW_S:
            time.sleep(remaining - _SPIN_BELOW_S)
