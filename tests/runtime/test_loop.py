"""The control loop: rates, phase lock without drift, overruns, isolation of a failed robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.hal import CommandMode, Health, JointCommands, PlantSetup, PlantState
from herdsman.controller.hal.registry import create_plant
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime import ControlLoop, CycleRecord, LoopRates, SimulatedClock
from tests.contract.specs import diff_drive_robot


class CountingNavigator:
    """Straight ahead at 1 m/s; records when it ran; can make the simulated clock pass."""

    def __init__(self, clock: SimulatedClock | None = None, work_s: float = 0.0) -> None:
        self.times_s: list[float] = []
        self._clock = clock
        self._work_s = work_s

    def update(
        self, state: PlantState, *, period_s: float, active: np.ndarray | None = None
    ) -> DesiredVelocity:
        self.times_s.append(state.time_s)
        if self._clock is not None:
            self._clock.advance(self._work_s)
        speed = np.where(active if active is not None else True, 1.0, 0.0)
        return DesiredVelocity(heading_rad=state.yaw_rad.copy(), speed_m_s=speed)


class WheelLocomotor:
    """Both wheels at the speed that gives the desired forward speed."""

    def __init__(self, wheel_radius_m: float, clock: SimulatedClock | None = None) -> None:
        self._radius_m = wheel_radius_m
        self._clock = clock
        self.work_s: list[float] = []

    def commands(self, state: PlantState, desired: DesiredVelocity) -> JointCommands:
        if self._clock is not None and self.work_s:
            self._clock.advance(self.work_s.pop(0))
        n_joints = 2 * state.n_robots
        value = np.repeat(desired.speed_m_s / self._radius_m, 2)
        return JointCommands(np.full(n_joints, CommandMode.VELOCITY, dtype=np.int8), value)


def _plant(n_robots: int = 3, *, physics_step_s: float = 0.001):
    spec = build_spec([diff_drive_robot(f"r{i}") for i in range(n_robots)])
    position = np.zeros((n_robots, 3))
    position[:, 1] = np.arange(n_robots) * 2.0
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.zeros(n_robots),
        seed=1,
        physics_step_s=physics_step_s,
    )
    plant = create_plant("sim", spec, setup)
    plant.configure()
    plant.activate()
    return spec, plant


class Recorder:
    def __init__(self) -> None:
        self.records: list[CycleRecord] = []

    def on_cycle(self, record: CycleRecord) -> None:
        self.records.append(record)


def test_rates_navigation_every_kth_cycle_and_plant_time_exact() -> None:
    _, plant = _plant()
    navigator = CountingNavigator()
    recorder = Recorder()
    with plant:
        loop = ControlLoop(
            plant,
            navigator,
            WheelLocomotor(0.1),
            rates=LoopRates(navigation_hz=10.0, control_hz=100.0),
            clock=SimulatedClock(),
            observers=[recorder],
        )
        result = loop.run(duration_s=2.0)
    assert result.cycles == 200
    assert result.navigation_updates == 20
    assert navigator.times_s == pytest.approx([0.1 * k for k in range(20)], abs=1e-12)
    assert [r.navigated for r in recorder.records[:11]] == [True] + [False] * 9 + [True]
    assert result.end_time_s == pytest.approx(2.0, abs=1e-12)
    assert len(result.status) == 200


def test_no_drift_over_many_cycles_on_a_simulated_clock() -> None:
    # 1 kHz for 20 s = 20,000 cycles; a period of 0.001 s is not exact in binary, so an
    # accumulating loop would drift. Each cycle "takes" a different time below the period.
    _, plant = _plant(1, physics_step_s=0.001)
    clock = SimulatedClock(start_s=1000.0)
    locomotor = WheelLocomotor(0.1, clock)
    rng = np.random.default_rng(3)
    locomotor.work_s = list(rng.uniform(0.0, 0.0009, size=20_000))
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            locomotor,
            rates=LoopRates(navigation_hz=100.0, control_hz=1000.0),
            clock=clock,
        )
        result = loop.run(duration_s=20.0, pace_to_wall_clock=True)
    assert result.cycles == 20_000
    assert result.overruns == 0
    assert result.missed_cycles == 0
    assert clock.now_s() == 1000.0 + 20_000 * 0.001  # deadlines computed, not accumulated
    assert result.end_time_s == pytest.approx(20.0, abs=1e-9)
    # every cycle's time is exactly index × period, not a running sum
    assert np.array_equal(result.status.time_s, np.arange(20_000) * 0.001)


def test_overruns_counted_and_missed_ticks_skipped_in_phase() -> None:
    _, plant = _plant(1)
    clock = SimulatedClock()
    locomotor = WheelLocomotor(0.1, clock)
    period_s = 0.01
    # cycle 3 takes 1.5 periods (one overrun, no whole tick lost),
    # cycle 6 takes 3.5 periods (overrun, two ticks lost and skipped).
    locomotor.work_s = [0.001] * 3 + [0.015] + [0.001] * 2 + [0.035] + [0.001] * 200
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            locomotor,
            rates=LoopRates(navigation_hz=100.0, control_hz=100.0),
            clock=clock,
        )
        result = loop.run(duration_s=0.5, pace_to_wall_clock=True)
    assert result.overruns == 2
    assert result.missed_cycles == 2
    assert result.cycles == 50 - 2
    assert result.end_time_s == pytest.approx(0.5, abs=1e-12)
    # after the overruns the schedule is back on its phase: the run ends on a deadline
    assert clock.now_s() == pytest.approx(50 * period_s, abs=1e-12)
    assert int(result.status.overrun.sum()) == 2


def test_free_running_counts_cycles_slower_than_their_period() -> None:
    _, plant = _plant(1)
    clock = SimulatedClock()
    locomotor = WheelLocomotor(0.1, clock)
    locomotor.work_s = [0.002, 0.02, 0.002, 0.02] + [0.0] * 100
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            locomotor,
            rates=LoopRates(navigation_hz=100.0, control_hz=100.0),
            clock=clock,
        )
        result = loop.run(duration_s=0.1)
    assert result.overruns == 2
    assert result.missed_cycles == 0
    assert clock.sleeps == 0


def test_a_failed_robot_is_isolated_and_the_others_keep_going() -> None:
    _, plant = _plant(3)
    recorder = Recorder()

    class Breaker:
        def on_cycle(self, record: CycleRecord) -> None:
            if record.index == 50:
                plant.inject_fault(1, "motor driver overheated")  # type: ignore[attr-defined]

    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            WheelLocomotor(0.1),
            rates=LoopRates(navigation_hz=10.0, control_hz=100.0),
            clock=SimulatedClock(),
            observers=[Breaker(), recorder],
        )
        result = loop.run(duration_s=3.0)
        final = plant.read()
    assert result.cycles == 300
    assert final.health[1] == Health.FAULT
    assert final.health_reason[1] == "motor driver overheated"
    assert list(final.health[[0, 2]]) == [Health.OK, Health.OK]
    # the healthy robots drove ~3 m; the faulted one stopped soon after 0.5 s
    assert final.position_world_m[0, 0] > 2.0
    assert final.position_world_m[2, 0] > 2.0
    assert final.position_world_m[1, 0] < 1.0
    assert result.status.n_fault[-1] == 1
    assert result.status.n_ok[-1] == 2
    # its joints were disabled in what was sent, the others' were not
    last = recorder.records[-1]
    assert np.all(last.sent.mode[2:4] == CommandMode.DISABLED)
    assert np.all(last.sent.mode[[0, 1, 4, 5]] == CommandMode.VELOCITY)


def test_an_observer_that_raises_is_detached_and_control_continues() -> None:
    _, plant = _plant(1)

    class Broken:
        def on_cycle(self, record: CycleRecord) -> None:
            if record.index == 5:
                raise OSError("disk full")

    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            WheelLocomotor(0.1),
            rates=LoopRates(navigation_hz=10.0, control_hz=100.0),
            clock=SimulatedClock(),
            observers=[Broken()],
        )
        result = loop.run(duration_s=1.0)
    assert result.cycles == 100
    assert len(result.observer_errors) == 1
    assert "disk full" in result.observer_errors[0]


def test_stop_request_ends_the_run_early_with_a_reason() -> None:
    _, plant = _plant(1)
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            WheelLocomotor(0.1),
            rates=LoopRates(navigation_hz=10.0, control_hz=100.0),
            clock=SimulatedClock(),
        )

        class Stopper:
            def on_cycle(self, record: CycleRecord) -> None:
                if record.index == 9:
                    loop.request_stop("operator stop")

        loop._observers.append(Stopper())
        result = loop.run(duration_s=10.0)
    assert result.cycles == 10
    assert result.stopped_early == "operator stop"
    assert result.end_time_s == pytest.approx(0.1, abs=1e-12)


def test_nan_from_a_controller_never_reaches_the_plant() -> None:
    _, plant = _plant(2)

    class NanLocomotor(WheelLocomotor):
        def commands(self, state: PlantState, desired: DesiredVelocity) -> JointCommands:
            out = super().commands(state, desired)
            out.value[0] = math.nan
            return out

    recorder = Recorder()
    with plant:
        loop = ControlLoop(
            plant,
            CountingNavigator(),
            NanLocomotor(0.1),
            rates=LoopRates(navigation_hz=10.0, control_hz=100.0),
            clock=SimulatedClock(),
            observers=[recorder],
        )
        result = loop.run(duration_s=0.5)
        state = plant.read()
    assert all(np.all(np.isfinite(r.sent.value)) for r in recorder.records)
    assert np.all(result.status.filtered == 1)
    assert np.all(np.isfinite(state.position_world_m))


@pytest.mark.parametrize(("navigation_hz", "control_hz"), [(0.0, 100.0), (30.0, 100.0)])
def test_bad_rates_are_refused(navigation_hz: float, control_hz: float) -> None:
    with pytest.raises(ValueError, match="must be"):
        LoopRates(navigation_hz=navigation_hz, control_hz=control_hz)
