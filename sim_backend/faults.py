"""Fault bookkeeping shared by the simulated plants: scheduled faults and checked arguments.

Both sim plants (:mod:`herdsman.sim_backend.reduced_order`, :mod:`herdsman.sim_backend.articulated`)
take the same ``faults`` option and implement the
:class:`~herdsman.controller.hal.capabilities.FaultInjection` capability with the same
argument checks; these are the one copy of both.
"""

from __future__ import annotations

import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import PlantSpec

__all__ = [
    "ScheduledFault",
    "checked_fault_reason",
    "checked_robot_index",
    "parse_scheduled_faults",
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


def parse_scheduled_faults(spec: PlantSpec, raw: object) -> tuple[ScheduledFault, ...]:
    """Validate the ``faults`` option.

    Args:
        spec: The plant's spec (to resolve robot names).
        raw: A sequence of mappings ``{"robot": str, "at_s": float, "reason": str}``;
            ``reason`` is optional.

    Returns:
        The faults, sorted by time (stable for equal times).

    Raises:
        SpecError: not a sequence of mappings, an unknown key or robot, a time that is not
            finite and ≥ 0, or a reason that is not a non-empty string.
    """
    if isinstance(raw, str | bytes) or not isinstance(raw, Sequence):
        raise SpecError(f"option 'faults' must be a list of tables, got {type(raw).__name__}")
    faults: list[ScheduledFault] = []
    for number, entry in enumerate(raw):
        where = f"option 'faults' entry {number}"
        if not isinstance(entry, Mapping):
            raise SpecError(f"{where} must be a table, got {type(entry).__name__}")
        unknown = set(entry) - {"robot", "at_s", "reason"}
        if unknown:
            raise SpecError(f"{where}: unknown keys {sorted(unknown)}; known: robot, at_s, reason")
        if "robot" not in entry or "at_s" not in entry:
            raise SpecError(f"{where} needs 'robot' and 'at_s'")
        robot = entry["robot"]
        if not isinstance(robot, str):
            raise SpecError(f"{where}: 'robot' must be a robot name, got {robot!r}")
        at_s = entry["at_s"]
        if isinstance(at_s, bool) or not isinstance(at_s, int | float) or not 0 <= at_s < np.inf:
            raise SpecError(f"{where} (robot {robot!r}): 'at_s' must be a finite time ≥ 0")
        reason = entry.get("reason", "scheduled fault")
        if not isinstance(reason, str) or not reason:
            raise SpecError(f"{where} (robot {robot!r}): 'reason' must be a non-empty string")
        faults.append(ScheduledFault(spec.robot_index(robot), float(at_s), reason))
    return tuple(sorted(faults, key=lambda fault: fault.at_s))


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
