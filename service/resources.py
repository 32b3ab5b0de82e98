"""Whether a team fits in memory, estimated from its file before anything is built.

A run keeps, besides the process itself (Python, numpy, the plotting and telemetry
libraries), memory proportional to the group (the plant's and the controllers' arrays,
each telemetry tick's message) and history that grows with the run:

* every navigation update: one entry in each of the group's and the formation's series,
  from which ``metrics.json`` is computed (kept whole, so its figures are exact);
* every control cycle: one row of the loop's status log (bounded: rows merge past
  :data:`~herdsman.controller.runtime.status.MAX_STATUS_ROWS`); with hoppers, the body
  height of the first few at every cycle (the hops in the plot);
* every telemetry tick: the tracks of up to 300 robots for the plot (bounded: samples are
  dropped past :data:`~herdsman.service.plot.MAX_TRACK_SAMPLES`), and the lean, cadence or
  height of every bicycle and hopper.

:func:`estimate_memory` adds these up from the team file (robots, rates, duration), and
:func:`check_memory` refuses a team that would not fit in the memory the machine has
available (``MemAvailable`` in ``/proc/meminfo``, of which only
:data:`USABLE_FRACTION` is counted on: the estimate is rough and other programs need memory
too), with the figure and what to change. The per-robot figure was measured with the
reduced-order plant; a physics engine's plant needs more, which the margin covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from herdsman.config import TeamConfig
from herdsman.controller.robot_models import BICYCLE, HOPPER
from herdsman.controller.runtime.status import MAX_STATUS_ROWS, STATUS_ROW_BYTES

PROCESS_BYTES: Final = 300_000_000
"""The process before any robot: the interpreter and the libraries a run loads."""
PER_ROBOT_BYTES: Final = 24_000
"""The plant's, controllers' and metrics' arrays and one telemetry message, per robot."""
SERIES_BYTES_PER_NAVIGATION: Final = 13 * 36
"""Thirteen Python floats (object and list slot) in the metrics' series per update."""
TRACED_HOPPER_BYTES_PER_CYCLE: Final = 180
"""One small array and one float per control cycle when the team has hoppers."""
ARRAY_OVERHEAD_BYTES: Final = 112
"""A numpy array's header, for the small per-sample arrays."""
PLOTTED_ROBOTS: Final = 300
TRACK_SAMPLES: Final = 20_000
USABLE_FRACTION: Final = 0.5
"""The share of the available memory a run may count on."""
_MEMINFO: Final = Path("/proc/meminfo")


class ResourceError(Exception):
    """A team that will not fit; the message gives the figures and what to change."""


@dataclass(frozen=True)
class MemoryEstimate:
    """What a run of a team is expected to hold in memory at its end (its peak).

    Attributes:
        robots: Robots in the team.
        duration_s: Plant time the run covers.
        fixed_bytes: The process and the per-robot arrays.
        history_bytes: What the run's history holds at its end.
    """

    robots: int
    duration_s: float
    fixed_bytes: float
    history_bytes: float

    @property
    def total_bytes(self) -> float:
        """Fixed and history together."""
        return self.fixed_bytes + self.history_bytes

    @property
    def history_bytes_per_s(self) -> float:
        """History kept per second of plant time (its unbounded part)."""
        return self.history_bytes / self.duration_s if self.duration_s > 0 else 0.0


def estimate_memory(config: TeamConfig) -> MemoryEstimate:
    """Estimate a run's peak memory from its team file alone (nothing is built).

    Args:
        config: A validated team file (with any ``--duration`` override applied).

    Returns:
        The estimate.
    """
    robots = config.robot_count
    models = [config.types[group.type].model for group in config.groups]
    counts = [group.count for group in config.groups]
    models += [config.types[robot.type].model for robot in config.robots]
    counts += [1] * len(config.robots)
    bicycles = sum(c for m, c in zip(models, counts, strict=True) if m == BICYCLE)
    hoppers = sum(c for m, c in zip(models, counts, strict=True) if m == HOPPER)
    rates = config.rates
    duration_s = config.duration_s
    navigations = duration_s * rates.navigation_hz
    cycles = duration_s * rates.control_hz
    ticks = duration_s * rates.telemetry_hz
    history = navigations * SERIES_BYTES_PER_NAVIGATION
    history += min(cycles, MAX_STATUS_ROWS) * STATUS_ROW_BYTES
    plotted = min(robots, PLOTTED_ROBOTS)
    history += min(ticks, TRACK_SAMPLES) * (ARRAY_OVERHEAD_BYTES + 16 * plotted)
    if bicycles:
        history += ticks * 2 * (ARRAY_OVERHEAD_BYTES + 8 * bicycles)
    if hoppers:
        history += ticks * (ARRAY_OVERHEAD_BYTES + 8 * hoppers)
        history += cycles * TRACED_HOPPER_BYTES_PER_CYCLE
    fixed = PROCESS_BYTES + robots * PER_ROBOT_BYTES
    return MemoryEstimate(robots, duration_s, float(fixed), float(history))


def available_memory_bytes() -> int | None:
    """``MemAvailable`` from ``/proc/meminfo`` in bytes, or ``None`` where there is none."""
    try:
        text = _MEMINFO.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        name, _, value = line.partition(":")
        if name == "MemAvailable":
            fields = value.split()
            if fields and fields[0].isdigit():
                return int(fields[0]) * 1024
    return None


def check_memory(config: TeamConfig, *, limit_bytes: float | None = None) -> MemoryEstimate:
    """Refuse a team whose run will not fit in memory.

    Args:
        config: A validated team file (with any overrides applied).
        limit_bytes: The most the run may use; by default :data:`USABLE_FRACTION` of the
            available memory (no check when the machine does not say what it has).

    Returns:
        The estimate, when it fits.

    Raises:
        ResourceError: the estimate is above the limit; the message names the file, gives
            both figures and the robots or duration that would fit.
    """
    estimate = estimate_memory(config)
    if limit_bytes is None:
        available = available_memory_bytes()
        if available is None:
            return estimate
        limit_bytes = available * USABLE_FRACTION
        limit_text = f"{format_bytes(limit_bytes)} ({USABLE_FRACTION:.0%} of the available)"
    else:
        limit_text = f"{format_bytes(limit_bytes)} (--memory-limit)"
    if estimate.total_bytes <= limit_bytes:
        return estimate
    source = config.source_path or Path("<team>")
    hints = []
    room_for_robots = limit_bytes - PROCESS_BYTES - estimate.history_bytes
    if room_for_robots > 0 and estimate.robots > 1:
        most = max(1, math.floor(room_for_robots / PER_ROBOT_BYTES))
        if most < estimate.robots:
            hints.append(f"at most {most} robots")
    room_for_history = limit_bytes - estimate.fixed_bytes
    if room_for_history > 0 and estimate.history_bytes_per_s > 0:
        longest_s = room_for_history / estimate.history_bytes_per_s
        if longest_s < estimate.duration_s:
            hints.append(f"duration_s at most {longest_s:.3g}")
    change = " or ".join(hints) if hints else "fewer robots and a shorter duration_s"
    raise ResourceError(
        f"{source}: the run needs about {format_bytes(estimate.total_bytes)} of memory "
        f"({estimate.robots} robots: {format_bytes(estimate.fixed_bytes)}; history of "
        f"{estimate.duration_s:g} s: {format_bytes(estimate.history_bytes)}) but may use "
        f"{limit_text}; use {change}"
    )


def format_bytes(count: float) -> str:
    """``count`` bytes in the largest unit that keeps a number of at least 1 (SI units)."""
    for unit, size in (("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if count >= size:
            return f"{count / size:.3g} {unit}"
    return f"{count / 1e3:.3g} kB" if count >= 1e3 else f"{count:.0f} B"


def parse_bytes(text: str) -> float:
    """A size such as ``512M``, ``4G``, ``2.5GB`` or ``1000000`` in bytes (SI units).

    Raises:
        ValueError: not a positive size.
    """
    cleaned = text.strip().upper().removesuffix("B")
    scale = 1.0
    for suffix, size in (("K", 1e3), ("M", 1e6), ("G", 1e9), ("T", 1e12)):
        if cleaned.endswith(suffix):
            cleaned, scale = cleaned[:-1], size
            break
    try:
        value = float(cleaned) * scale
    except ValueError:
        raise ValueError(f"must be a size such as 512M or 4G; got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"must be a positive size; got {text!r}")
    return value
