"""Per-robot health bookkeeping of a plant: codes, reasons, times and the changes between them.

Every backend reports, per robot, a :class:`~herdsman.controller.hal.types.Health` code, why
the robot is not OK and when it last gave a good reading (:class:`PlantState`'s ``health``,
``health_reason`` and ``last_good_time_s``). :class:`RobotHealth` keeps those three and
applies the rules every backend shares:

* a fault is latched: a robot already in FAULT keeps its first reason and fault time (the
  informative ones) until :meth:`RobotHealth.clear`;
* only a robot that is not faulted can be marked OK or STALE;
* the last good time moves only with a good reading (:meth:`RobotHealth.mark_ok`), or, for
  plants whose state is exact up to the fault (simulated ones), at the fault itself
  (``last_good_at_fault=True``);
* each change of code is recorded as a :class:`HealthEvent` (a bounded log, drained with
  :meth:`RobotHealth.drain_events`), so telemetry and logs see transitions, not every tick;
* a warning (:meth:`RobotHealth.warn`: a device reports something worth knowing but keeps
  working) is an event too, marked ``warning``, that changes neither the code nor the
  reason.

The code array is public and writable in place, because compiled passes of the simulated
plants mark falls directly in it; such writes bypass the event log and the fault count, so
the plant calls :meth:`RobotHealth.fault` for the robots such a pass reports.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, Health, Int8Array

__all__ = ["HealthEvent", "HealthSnapshot", "RobotHealth"]

_OK: Final = int(Health.OK)
_STALE: Final = int(Health.STALE)
_FAULT: Final = int(Health.FAULT)
_EVENT_LOG_LENGTH: Final = 1024


@dataclass(frozen=True, kw_only=True)
class HealthEvent:
    """One robot's health code changed.

    Attributes:
        robot_index: Which robot.
        health: Its new code.
        reason: Why (empty when it became OK); for a warning, what the device reported.
        time_s: Plant time of the change.
        warning: A warning: ``health`` is the robot's code, which did not change.
    """

    robot_index: int
    health: Health
    reason: str
    time_s: float
    warning: bool = False


@dataclass(frozen=True, kw_only=True)
class HealthSnapshot:
    """Copies of the health arrays for one :class:`PlantState`.

    Attributes:
        health: (N,) codes.
        health_reason: (N,) reasons (``""`` for an OK robot).
        last_good_time_s: (N,) plant time of each robot's last good reading.
    """

    health: Int8Array
    health_reason: tuple[str, ...]
    last_good_time_s: FloatArray


class RobotHealth:
    """Health codes, reasons, last-good and fault times of a plant's robots.

    Args:
        n_robots: How many robots.
        last_good_at_fault: A fault also stamps the robot's last good time with the fault
            time (a simulated plant's state is exact until the fault); otherwise the last
            good time stays at the last :meth:`mark_ok` (hardware: the last good reading).

    Attributes:
        codes: (N,) :class:`Health` codes, writable in place (see the module docstring).
        last_good_s: (N,) plant time of each robot's last good reading, s.
        fault_time_s: (N,) plant time each robot's current fault was latched, s (0 if none).
    """

    def __init__(self, n_robots: int, *, last_good_at_fault: bool = False) -> None:
        if n_robots < 0:
            raise ValueError(f"n_robots must not be negative, got {n_robots}")
        self.codes: Int8Array = np.full(n_robots, _OK, dtype=np.int8)
        self.last_good_s: FloatArray = np.zeros(n_robots)
        self.fault_time_s: FloatArray = np.zeros(n_robots)
        self._last_good_at_fault = last_good_at_fault
        self._reasons = [""] * n_robots
        self._reasons_tuple: tuple[str, ...] = tuple(self._reasons)
        self._n_faulted = 0
        self._events: deque[HealthEvent] = deque(maxlen=_EVENT_LOG_LENGTH)
        self._warnings: deque[HealthEvent] = deque(maxlen=_EVENT_LOG_LENGTH)

    def __len__(self) -> int:
        return int(self.codes.size)

    @property
    def reasons(self) -> tuple[str, ...]:
        """Each robot's reason (``""`` for an OK robot); the same tuple until one changes."""
        return self._reasons_tuple

    @property
    def n_faulted(self) -> int:
        """How many robots are in FAULT (as set through :meth:`fault`)."""
        return self._n_faulted

    @property
    def faulted(self) -> BoolArray:
        """(N,) which robots are in FAULT."""
        faulted: BoolArray = self.codes == _FAULT
        return faulted

    def is_faulted(self, index: int) -> bool:
        """Whether robot ``index`` is in FAULT."""
        return bool(self.codes[index] == _FAULT)

    def fault(self, index: int, reason: str, now_s: float) -> bool:
        """Latch a fault; returns whether it is new (a faulted robot keeps its first one).

        Raises:
            ValueError: an empty reason.
        """
        if not reason:
            raise ValueError("a fault needs a non-empty reason")
        if self.codes[index] == _FAULT:
            return False
        self.codes[index] = _FAULT
        self.fault_time_s[index] = now_s
        if self._last_good_at_fault:
            self.last_good_s[index] = now_s
        self._n_faulted += 1
        self._set_reason(index, reason)
        self._events.append(
            HealthEvent(robot_index=index, health=Health.FAULT, reason=reason, time_s=now_s)
        )
        return True

    def clear(self, index: int, now_s: float) -> bool:
        """Clear a fault (the robot is OK again); returns whether it was faulted."""
        if self.codes[index] != _FAULT:
            return False
        self.codes[index] = _OK
        self._n_faulted -= 1
        self._set_reason(index, "")
        self._events.append(
            HealthEvent(robot_index=index, health=Health.OK, reason="", time_s=now_s)
        )
        return True

    def mark_ok(self, robots: BoolArray, now_s: float) -> None:
        """Robots (a mask) that gave a good reading now: OK, no reason, last good time now.

        Faulted robots in the mask stay faulted and keep their last good time.
        """
        good = robots & (self.codes != _FAULT)
        changed = np.flatnonzero(good & (self.codes != _OK))
        self.codes[good] = _OK
        self.last_good_s[good] = now_s
        for robot in changed.tolist():
            self._set_reason(robot, "")
            self._events.append(
                HealthEvent(robot_index=robot, health=Health.OK, reason="", time_s=now_s)
            )

    def mark_stale(self, index: int, reason: str, now_s: float) -> None:
        """A robot whose reading is not fresh: STALE with ``reason`` (unless faulted)."""
        code = self.codes[index]
        if code == _FAULT:
            return
        self.codes[index] = _STALE
        if self._reasons[index] != reason:
            self._set_reason(index, reason)
        if code != _STALE:
            self._events.append(
                HealthEvent(robot_index=index, health=Health.STALE, reason=reason, time_s=now_s)
            )

    def warn(self, index: int, reason: str, now_s: float) -> None:
        """Record a warning for a robot; its code, reason and last good time stay as they are.

        Raises:
            ValueError: an empty reason.
        """
        if not reason:
            raise ValueError("a warning needs a non-empty reason")
        event = HealthEvent(
            robot_index=index,
            health=Health(int(self.codes[index])),
            reason=reason,
            time_s=now_s,
            warning=True,
        )
        self._events.append(event)
        self._warnings.append(event)

    def snapshot(self) -> HealthSnapshot:
        """Copies of the arrays, for a :class:`PlantState`."""
        return HealthSnapshot(
            health=self.codes.copy(),
            health_reason=self._reasons_tuple,
            last_good_time_s=self.last_good_s.copy(),
        )

    def drain_warnings(self) -> list[HealthEvent]:
        """The warnings recorded since the last call, oldest first.

        Kept apart from :meth:`drain_events`, so a consumer of warnings and one of every
        event do not take each other's.
        """
        warnings = list(self._warnings)
        self._warnings.clear()
        return warnings

    def drain_events(self) -> list[HealthEvent]:
        """The changes since the last drain, oldest first (at most the newest 1024)."""
        events = list(self._events)
        self._events.clear()
        return events

    def _set_reason(self, index: int, reason: str) -> None:
        self._reasons[index] = reason
        self._reasons_tuple = tuple(self._reasons)
