"""The runtime: clocks, the multi-rate phase-locked control loop, per-cycle status."""

from herdsman.controller.runtime.clock import Clock, SimulatedClock, WallClock
from herdsman.controller.runtime.loop import (
    ControlLoop,
    CycleObserver,
    CycleRecord,
    Locomotor,
    LoopRates,
    LoopResult,
    Navigator,
)
from herdsman.controller.runtime.status import CycleStatusLog

__all__ = [
    "Clock",
    "ControlLoop",
    "CycleObserver",
    "CycleRecord",
    "CycleStatusLog",
    "Locomotor",
    "LoopRates",
    "LoopResult",
    "Navigator",
    "SimulatedClock",
    "WallClock",
]
