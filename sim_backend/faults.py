"""Fault bookkeeping shared by the simulated plants: each robot's health, scheduled faults.

Both sim plants (:mod:`herdsman.sim_backend.reduced_order`,
:mod:`herdsman.sim_backend.articulated`) keep each robot's health the same way, take the
same scheduled faults and offer the
:class:`~herdsman.controller.hal.capabilities.FaultInjection` capability with the same
checks: :class:`FaultingPlant` and :func:`resolve_scheduled_faults` are the one copy of both.
"""

from __future__ import annotations

import abc
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from herdsman.config.backends import ScheduledFault as ScheduledFaultConfig
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.health import RobotHealth
from herdsman.controller.hal.plant import LifecyclePlant, LifecycleState
from herdsman.controller.hal.types import FloatArray, Health, PlantSpec

__all__ = [
    "FaultingPlant",
    "ScheduledFault",
    "checked_fault_reason",
    "checked_robot_index",
    "resolve_scheduled_faults",
]


@dataclass(frozen=True)
class ScheduledFault:
    """A fault that fires when plant time reaches ``at_s``.

    Attributes:
        robot_index: Index of the robot that fails.
        at_s: Plant time (s) at which it fails.
        reason: What the robot's health reason will say.
    """

    robot_index: int
    at_s: float
    reason: str


def resolve_scheduled_faults(
    spec: PlantSpec, faults: Sequence[ScheduledFaultConfig]
) -> tuple[ScheduledFault, ...]:
    """The setup's scheduled faults with each robot's index, sorted by time.

    Args:
        spec: The plant's spec (to resolve robot names).
        faults: ``PlantSetup.scheduled_faults``.

    Returns:
        The faults, sorted by time (stable for equal times).

    Raises:
        SpecError: a fault names a robot that is not in the spec.
    """
    resolved = [
        ScheduledFault(spec.robot_index(fault.robot), fault.at_s, fault.reason) for fault in faults
    ]
    return tuple(sorted(resolved, key=lambda fault: fault.at_s))


def checked_robot_index(spec: PlantSpec, robot_index: int) -> int:
    """The index of one of the spec's robots, as a plain int.

    Args:
        spec: The plant's spec.
        robot_index: An integer (anything ``operator.index`` accepts).

    Returns:
        ``robot_index`` as an int.

    Raises:
        SpecError: not an integer, or no such robot.
    """
    try:
        index = operator.index(robot_index)
    except TypeError:
        raise SpecError(f"robot index must be an integer, got {robot_index!r}") from None
    if not 0 <= index < spec.n_robots:
        raise SpecError(f"no robot {index}: the plant has {spec.n_robots} robots")
    return index


def checked_fault_reason(reason: object) -> str:
    """The reason of an injected fault, which must be a non-empty string.

    Raises:
        SpecError: not a string, or empty.
    """
    if not isinstance(reason, str) or not reason:
        raise SpecError("a fault needs a non-empty reason")
    return reason


class FaultingPlant(LifecyclePlant):
    """A simulated plant's lifecycle plus each robot's health and fault injection.

    Each robot's health code, fault time and reason are kept by the one bookkeeping
    component every plant uses (:class:`~herdsman.controller.hal.health.RobotHealth`): a
    fault is recorded once, and a robot already faulted keeps its first reason and time.
    Subclasses stop and re-arm a robot's actuators in :meth:`_on_health_changed` and tell
    the plant time a fault injected now gets in :meth:`_fault_time_now_s`.

    Args:
        spec: The plant's spec.
    """

    def __init__(self, spec: PlantSpec) -> None:
        super().__init__(spec)
        # A simulated robot's state is exact up to its fault: that is its last good time.
        self._robot_health = RobotHealth(spec.n_robots, last_good_at_fault=True)
        # The same arrays, by the names the compiled passes are given them.
        self._health = self._robot_health.codes
        self._fault_time_s = self._robot_health.fault_time_s

    @property
    def _reasons_tuple(self) -> tuple[str, ...]:
        return self._robot_health.reasons

    @property
    def _n_faulted(self) -> int:
        return self._robot_health.n_faulted

    def inject_fault(self, robot_index: int, reason: str) -> None:
        """Make one robot fail now, as a broken motor driver would.

        The robot's health becomes FAULT with ``reason``; its ``last_good_time_s`` stays at
        the current plant time; its actuators get no drive (how they stop is the plant's:
        see :meth:`_on_health_changed`) and its commands are disabled in what ``write``
        returns. A robot that is already faulted keeps its first reason and time.

        Args:
            robot_index: Index of the robot.
            reason: Why it failed; shown in ``health_reason``.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot, or an empty reason.
        """
        self._require("inject_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = checked_robot_index(self.spec, robot_index)
        self._set_fault(index, checked_fault_reason(reason), self._fault_time_now_s())

    def clear_fault(self, robot_index: int) -> None:
        """Re-arm a faulted robot: health OK again, starting from its measured state.

        Its joints hold zero goals (they are disabled) until the next ``write``, so the
        robot never jumps to a target written before the fault. A robot whose cause is
        still there (an articulated robot still lying on the ground) faults again at the
        next physics step. Does nothing to a robot that is not faulted.

        Args:
            robot_index: Index of the robot.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot.
        """
        self._require("clear_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = checked_robot_index(self.spec, robot_index)
        if self._robot_health.clear(index, self._fault_time_now_s()):
            self._on_health_changed(index)

    def _last_good_times_s(self, time_s: float) -> FloatArray:
        """(N,) each robot's ``last_good_time_s`` at plant time ``time_s`` (a fresh array).

        Now for a robot that is not faulted, its fault time for one that is.
        """
        if self._n_faulted:
            return np.where(self._health == Health.OK, time_s, self._fault_time_s)
        last_good = np.empty(self.spec.n_robots)
        last_good.fill(time_s)
        return last_good

    def _set_fault(self, robot_index: int, reason: str, time_s: float) -> None:
        """Record that a robot failed at plant time ``time_s`` (once), and stop it."""
        # A faulted robot keeps its first reason and time, the informative ones.
        if self._robot_health.fault(robot_index, reason, time_s):
            self._on_health_changed(robot_index)

    @abc.abstractmethod
    def _fault_time_now_s(self) -> float:
        """The plant time a fault injected now is recorded at (s)."""

    @abc.abstractmethod
    def _on_health_changed(self, robot_index: int) -> None:
        """A robot faulted or was re-armed: disable its joints (zero goals, no drive)."""
