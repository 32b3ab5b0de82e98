"""The loop and a latched emergency stop; the status log's bounded memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.hal import Health, JointCommands, PlantState
from herdsman.controller.hal.errors import LifecycleError
from herdsman.controller.hal.plant import Plant
from herdsman.controller.runtime import ControlLoop, CycleRecord, LoopRates, SimulatedClock
from herdsman.controller.runtime.status import CycleStatusLog
from tests.runtime.test_loop import CountingNavigator, Recorder, WheelLocomotor, _plant

RATES = LoopRates(navigation_hz=10.0, control_hz=100.0)


class StopAt:
    """Observer that emergency-stops the plant at one cycle (as another thread would)."""

    def __init__(self, plant: Plant, cycle: int) -> None:
        self._plant = plant
        self._cycle = cycle

    def on_cycle(self, record: CycleRecord) -> None:
        if record.index == self._cycle:
            self._plant.emergency_stop("stop button")


def test_a_latched_emergency_stop_ends_the_run_cleanly_and_sends_nothing_more() -> None:
    _, plant = _plant()
    recorder = Recorder()
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            WheelLocomotor(0.1),
            rates=RATES,
            clock=SimulatedClock(),
            observers=[StopAt(plant, 49), recorder],
        )
        result = loop.run(duration_s=3.0)
        assert plant.emergency_stop_reason == "stop button"
    assert result.cycles == 50  # cycle 50 found the latch before writing
    assert len(recorder.records) == 50
    assert result.emergency_stop == "stop button"
    assert result.stopped_early == "emergency stop: stop button"
    assert result.emergency_stop_time_s == pytest.approx(0.5)
    assert result.end_time_s == pytest.approx(0.5)


class LatchDuringWrite:
    """A plant whose emergency stop latches just as the loop writes (the race)."""

    def __init__(self, plant: Plant, cycle: int) -> None:
        self._plant = plant
        self._cycle = cycle
        self._writes = 0

    @property
    def emergency_stop_reason(self) -> str | None:
        return self._plant.emergency_stop_reason

    def read(self) -> PlantState:
        return self._plant.read()

    def write(self, commands: JointCommands) -> JointCommands:
        if self._writes == self._cycle:
            self._plant.emergency_stop("pressed mid-cycle")
        self._writes += 1
        return self._plant.write(commands)

    def advance(self, until_s: float) -> None:
        self._plant.advance(until_s)


def test_a_write_refused_because_the_latch_just_set_is_the_stop_not_an_error() -> None:
    _, plant = _plant()
    with plant:
        loop = ControlLoop(
            LatchDuringWrite(plant, 10),
            CountingNavigator(),
            WheelLocomotor(0.1),
            rates=RATES,
            clock=SimulatedClock(),
        )
        result = loop.run(duration_s=1.0)
    assert result.cycles == 10
    assert result.emergency_stop == "pressed mid-cycle"


def test_a_write_refused_for_another_reason_is_still_raised() -> None:
    _, plant = _plant()
    with plant:
        plant.deactivate()
        loop = ControlLoop(
            plant, CountingNavigator(), WheelLocomotor(0.1), rates=RATES, clock=SimulatedClock()
        )
        with pytest.raises(LifecycleError, match="write"):
            loop.run(duration_s=1.0)


def test_a_run_without_emergency_stop_reports_none() -> None:
    _, plant = _plant()
    with plant:
        loop = ControlLoop(
            plant, CountingNavigator(), WheelLocomotor(0.1), rates=RATES, clock=SimulatedClock()
        )
        result = loop.run(duration_s=0.2)
    assert result.emergency_stop == ""
    assert math.isnan(result.emergency_stop_time_s)
    assert result.stopped_early == ""


def _record(
    log: CycleStatusLog, row: int, *, compute_s: float = 0.001, overrun: bool = False
) -> None:
    log.record(
        row,
        time_s=row * 0.01,
        compute_s=compute_s,
        navigated=row % 10 == 0,
        overrun=overrun,
        skipped=0,
        health=np.array([Health.OK, Health.OK, Health.FAULT], dtype=np.int8),
        filtered=row % 3,
        contacts=0,
    )


def test_the_status_log_keeps_every_cycle_below_its_bound() -> None:
    log = CycleStatusLog(100, max_rows=128)
    for row in range(100):
        _record(log, row)
    assert len(log) == 100
    assert log.cycles_per_row == 1
    assert np.allclose(log.time_s[:100], np.arange(100) * 0.01)
    assert np.array_equal(log.filtered[:100], np.arange(100) % 3)


def test_the_status_log_merges_rows_past_its_bound_and_keeps_the_worst_cycles() -> None:
    log = CycleStatusLog(10, max_rows=16)
    for row in range(1000):
        _record(log, row, compute_s=0.5 if row == 777 else 0.001, overrun=row == 777)
    assert len(log) <= 16
    assert log.cycles_per_row == 64  # 1000 cycles in at most 16 rows
    trimmed = log.trimmed()
    assert len(trimmed) == len(log) == math.ceil(1000 / 64)
    assert trimmed.cycles_per_row == 64
    # each row starts at its first cycle's time; the slow cycle is still the worst row
    assert np.allclose(trimmed.time_s, np.arange(len(trimmed)) * 64 * 0.01)
    worst = int(np.argmax(trimmed.compute_s))
    assert worst == 777 // 64
    assert trimmed.compute_s[worst] == 0.5
    assert np.flatnonzero(trimmed.overrun).tolist() == [777 // 64]
    assert np.all(trimmed.n_fault == 1)
    assert trimmed.navigated.all()


def test_the_status_log_grows_from_a_small_guess_up_to_its_bound() -> None:
    log = CycleStatusLog(0, max_rows=1 << 12)
    for row in range(3000):
        _record(log, row)
    assert len(log) == 3000
    assert log.cycles_per_row == 1
    assert np.allclose(log.time_s[:3000], np.arange(3000) * 0.01)
