"""The multi-rate, phase-locked control loop.

One loop body serves every mode: it reads the plant, runs navigation every
``control_hz / navigation_hz`` cycles, runs locomotion every cycle, writes, and advances the
plant to the next tick. Tick times are computed as ``start + k · period`` from an integer
cycle index, never by adding periods up, so neither plant time nor the wall-clock schedule
drifts however long the run.

* ``pace_to_wall_clock=False`` (dry runs): the loop runs as fast as the machine allows;
  a cycle whose work took longer than its period is counted as an overrun (it could not
  have run in real time).
* ``pace_to_wall_clock=True``: after each cycle the loop waits for the next deadline. A
  cycle that finishes after its deadline is an overrun; whole periods lost to it are
  skipped (counted as missed cycles) so the schedule stays locked to its phase.

A robot's failure never stops the loop: the plant marks it in the robot's health,
navigation treats a faulted robot as inactive, and the per-cycle status counts it.
An observer (telemetry, metrics, progress) that raises is detached and reported; control
goes on.

An emergency stop latched on the plant (from another thread, a signal, an operator) ends
the run cleanly: the loop checks the latch before every write, and a write the plant
refuses because the latch was set meanwhile is not an error. The loop sends nothing more,
reads the state once more to close the run, and reports the stop in
:attr:`LoopResult.emergency_stop` with the plant time it noticed it; the latch itself holds
until whoever owns the plant releases it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from herdsman.controller.hal.errors import LifecycleError
from herdsman.controller.hal.types import BoolArray, Health, JointCommands, PlantState
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.runtime.clock import Clock, WallClock
from herdsman.controller.runtime.status import CycleStatusLog


class Navigator(Protocol):
    """Computes one desired velocity per robot from the group's state."""

    def update(
        self, state: PlantState, *, period_s: float, active: BoolArray | None = None
    ) -> DesiredVelocity:
        """Desired velocities for every robot; inactive robots get speed 0."""
        ...


class Locomotor(Protocol):
    """Turns desired velocities into joint commands for the whole group."""

    def commands(self, state: PlantState, desired: DesiredVelocity) -> JointCommands:
        """Joint commands for every joint of the plant."""
        ...


class LoopPlant(Protocol):
    """The part of :class:`herdsman.controller.hal.Plant` the loop uses."""

    def read(self) -> PlantState:
        """Every robot's state."""
        ...

    def write(self, commands: JointCommands) -> JointCommands:
        """Send commands; returns what was sent."""
        ...

    def advance(self, until_s: float) -> None:
        """Move plant time to ``until_s``."""
        ...

    @property
    def emergency_stop_reason(self) -> str | None:
        """Why an emergency stop is latched, or ``None``."""
        ...


@dataclass(frozen=True)
class CycleRecord:
    """What one control cycle saw and did, handed to every observer.

    Attributes:
        index: Cycle index from 0.
        time_s: Plant time at which the state was read.
        state: The state read this cycle.
        desired: The desired velocities in force (computed this cycle if ``navigated``).
        requested: Commands locomotion asked for.
        sent: Commands the plant really sent (after the safety filter).
        navigated: Whether navigation ran this cycle.
    """

    index: int
    time_s: float
    state: PlantState
    desired: DesiredVelocity
    requested: JointCommands
    sent: JointCommands
    navigated: bool


class CycleObserver(Protocol):
    """Receives every cycle's record (telemetry, metrics, progress)."""

    def on_cycle(self, record: CycleRecord) -> None:
        """Handle one cycle. Must be quick: it runs inside the loop."""
        ...


@dataclass(frozen=True, kw_only=True)
class LoopRates:
    """Rates of the loop.

    Attributes:
        navigation_hz: How often navigation runs.
        control_hz: How often locomotion runs and commands are written.
    """

    navigation_hz: float
    control_hz: float

    def __post_init__(self) -> None:
        if not (self.navigation_hz > 0 and self.control_hz > 0):
            raise ValueError("rates must be positive")
        ratio = self.control_hz / self.navigation_hz
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"control_hz ({self.control_hz}) must be an integer multiple of "
                f"navigation_hz ({self.navigation_hz})"
            )

    @property
    def control_period_s(self) -> float:
        """Period of one control cycle."""
        return 1.0 / self.control_hz

    @property
    def navigation_period_s(self) -> float:
        """Period between navigation updates."""
        return 1.0 / self.navigation_hz

    @property
    def cycles_per_navigation(self) -> int:
        """Control cycles per navigation update."""
        return round(self.control_hz / self.navigation_hz)


@dataclass
class LoopResult:
    """What a run of the loop did.

    Attributes:
        cycles: Control cycles executed.
        navigation_updates: Times navigation ran.
        start_time_s: Plant time at the start.
        end_time_s: Plant time at the end.
        wall_time_s: Elapsed time on the loop's clock.
        overruns: Cycles that took longer than their period.
        missed_cycles: Ticks skipped after overruns (paced runs only).
        status: Per-cycle status log.
        stopped_early: Why the run stopped before its duration, or ``""``.
        observer_errors: Observers detached after raising, with their error.
        emergency_stop: The latched emergency stop's reason that ended the run, or ``""``.
        emergency_stop_time_s: Plant time at which the loop found the latch (``nan`` if
            it never did).
    """

    cycles: int
    navigation_updates: int
    start_time_s: float
    end_time_s: float
    wall_time_s: float
    overruns: int
    missed_cycles: int
    status: CycleStatusLog
    stopped_early: str = ""
    observer_errors: list[str] = field(default_factory=list)
    emergency_stop: str = ""
    emergency_stop_time_s: float = math.nan

    @property
    def simulated_time_s(self) -> float:
        """Plant time covered."""
        return self.end_time_s - self.start_time_s

    @property
    def real_time_factor(self) -> float:
        """Plant seconds per wall second (``inf`` if no wall time elapsed)."""
        if self.wall_time_s <= 0:
            return math.inf
        return self.simulated_time_s / self.wall_time_s


class ControlLoop:
    """Runs navigation and locomotion against a plant at fixed rates.

    Args:
        plant: An active plant.
        navigator: Navigation controller.
        locomotor: Locomotion controller.
        rates: Navigation and control rates.
        clock: Time source for pacing and overrun detection; the wall clock by default.
        observers: Called with every :class:`CycleRecord`.
    """

    def __init__(
        self,
        plant: LoopPlant,
        navigator: Navigator,
        locomotor: Locomotor,
        *,
        rates: LoopRates,
        clock: Clock | None = None,
        observers: Sequence[CycleObserver] = (),
    ) -> None:
        self._plant = plant
        self._navigator = navigator
        self._locomotor = locomotor
        self._rates = rates
        self._clock: Clock = clock if clock is not None else WallClock()
        self._observers = list(observers)
        self._stop = threading.Event()
        self._stop_reason = ""
        self._observer_errors: list[str] = []

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to stop after the current cycle (safe from any thread)."""
        self._stop_reason = reason
        self._stop.set()

    def run(
        self,
        *,
        duration_s: float,
        pace_to_wall_clock: bool = False,
        on_progress: Callable[[float], None] | None = None,
    ) -> LoopResult:
        """Run for ``duration_s`` of plant time.

        Args:
            duration_s: Plant time to cover; rounded to a whole number of control cycles.
            pace_to_wall_clock: Wait for each deadline (real time) instead of free-running.
            on_progress: Called about once per navigation period with plant time covered.

        Returns:
            The run's :class:`LoopResult`.

        Raises:
            ValueError: ``duration_s`` is not positive and finite.
        """
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive and finite, got {duration_s}")
        period_s = self._rates.control_period_s
        every = self._rates.cycles_per_navigation
        n_cycles = max(1, round(duration_s / period_s))
        status = CycleStatusLog(n_cycles)

        state = self._plant.read()
        start_time_s = state.time_s
        wall_start_s = self._clock.now_s()
        desired: DesiredVelocity | None = None
        overruns = missed = navigations = executed = 0
        index = 0
        estop_reason: str | None = None
        estop_time_s = math.nan
        while index < n_cycles:
            if self._stop.is_set():
                break
            cycle_start_s = self._clock.now_s()
            time_s = start_time_s + index * period_s
            state = self._plant.read()
            navigated = desired is None or index % every == 0
            if navigated:
                active = np.asarray(state.health != Health.FAULT, dtype=np.bool_)
                desired = self._navigator.update(
                    state, period_s=self._rates.navigation_period_s, active=active
                )
                navigations += 1
            assert desired is not None
            requested = self._locomotor.commands(state, desired)
            estop_reason = self._plant.emergency_stop_reason
            if estop_reason is None:
                try:
                    sent = self._plant.write(requested)
                except LifecycleError:
                    # Refused because an emergency stop latched between the check and the
                    # write: that is the stop, not a failure. Any other refusal is raised.
                    estop_reason = self._plant.emergency_stop_reason
                    if estop_reason is None:
                        raise
            if estop_reason is not None:
                estop_time_s = state.time_s
                break
            record = CycleRecord(index, time_s, state, desired, requested, sent, navigated)
            self._notify(record)

            next_index = index + 1
            self._plant.advance(start_time_s + next_index * period_s)
            end_s = self._clock.now_s()
            compute_s = end_s - cycle_start_s
            overrun = compute_s > period_s
            skipped = 0
            if pace_to_wall_clock:
                deadline_s = wall_start_s + next_index * period_s
                overrun = end_s > deadline_s
                if overrun:
                    # Drop the ticks already lost, keeping the schedule's phase.
                    skipped = min(int((end_s - deadline_s) / period_s), n_cycles - next_index)
                    if skipped:
                        next_index += skipped
                        self._plant.advance(start_time_s + next_index * period_s)
                else:
                    self._clock.sleep_until(deadline_s)
            overruns += int(overrun)
            missed += skipped
            status.record(
                index,
                time_s=time_s,
                compute_s=compute_s,
                navigated=navigated,
                overrun=overrun,
                skipped=skipped,
                health=state.health,
                filtered=count_filtered(requested, sent),
                contacts=int(state.contact_pairs.shape[0]),
            )
            executed += 1
            if on_progress is not None and navigated:
                on_progress(next_index * period_s)
            index = next_index

        end_state = self._plant.read()
        if on_progress is not None:
            on_progress(end_state.time_s - start_time_s)
        return LoopResult(
            cycles=executed,
            navigation_updates=navigations,
            start_time_s=start_time_s,
            end_time_s=end_state.time_s,
            wall_time_s=self._clock.now_s() - wall_start_s,
            overruns=overruns,
            missed_cycles=missed,
            status=status.trimmed(),
            stopped_early=(
                f"emergency stop: {estop_reason}"
                if estop_reason is not None
                else self._stop_reason
                if self._stop.is_set()
                else ""
            ),
            observer_errors=list(self._observer_errors),
            emergency_stop=estop_reason or "",
            emergency_stop_time_s=estop_time_s,
        )

    def _notify(self, record: CycleRecord) -> None:
        for observer in list(self._observers):
            try:
                observer.on_cycle(record)
            except Exception as err:  # an observer must never stop control
                self._observers.remove(observer)
                self._observer_errors.append(
                    f"{type(observer).__name__} detached at t={record.time_s:.3f} s: {err!r}"
                )


def count_filtered(requested: JointCommands, sent: JointCommands) -> int:
    """Joints whose command the safety filter changed (NaN counts as changed)."""
    changed = (requested.mode != sent.mode) | ~np.equal(requested.value, sent.value)
    return int(np.count_nonzero(changed))
