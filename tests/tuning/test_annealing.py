"""Simulated annealing over a batch of chains: finds minima, stays in bounds, resumes exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.tuning import AnnealingSchedule, BatchAnnealer, TunedParameter

PARAMETERS = (
    TunedParameter("kp_per_s", 0.0, 10.0, scale=0.2),
    TunedParameter("kd", -5.0, 5.0, scale=0.2),
    TunedParameter("lookahead_s", 0.1, 3.0, scale=0.2),
)
MINIMUM = np.array([7.5, -2.0, 0.4])


def bowl(candidates: FloatArray) -> FloatArray:
    """A shifted quadratic with a ripple (local minima), minimum 0 at MINIMUM."""
    offset = (candidates - MINIMUM) / np.array([10.0, 10.0, 2.9])
    return np.sum(offset**2, axis=1) + 0.02 * np.sum(np.sin(40.0 * offset) ** 2, axis=1)


def test_it_finds_the_minimum_of_a_rippled_bowl() -> None:
    schedule = AnnealingSchedule(
        initial_temperature=0.5, final_temperature=1e-4, steps_per_restart=150, restarts=2
    )
    result = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=16, seed=3).run()
    found = np.array([result.best[p.name] for p in PARAMETERS])
    assert np.abs((found - MINIMUM) / np.array([10.0, 10.0, 2.9])).max() < 0.03
    assert result.best_value < 1e-3
    assert result.step == schedule.total_steps
    assert result.evaluations == 16 * (schedule.total_steps + 1)
    assert all(b >= a for a, b in zip(result.history[1:], result.history, strict=False))


def test_every_candidate_is_inside_the_bounds() -> None:
    seen: list[FloatArray] = []

    def recording(candidates: FloatArray) -> FloatArray:
        seen.append(candidates)
        return bowl(candidates)

    schedule = AnnealingSchedule(
        initial_temperature=5.0, final_temperature=1.0, steps_per_restart=40
    )
    tight = [TunedParameter(p.name, p.low, p.high, scale=1.0, start=p.high) for p in PARAMETERS]
    BatchAnnealer(tight, recording, schedule=schedule, chains=8, seed=1).run()
    every = np.concatenate(seen)
    assert (every >= [p.low for p in PARAMETERS]).all()
    assert (every <= [p.high for p in PARAMETERS]).all()


def test_the_same_seed_gives_the_same_run_and_another_seed_another() -> None:
    schedule = AnnealingSchedule(steps_per_restart=30)
    first = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=4, seed=7).run()
    again = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=4, seed=7).run()
    other = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=4, seed=8).run()
    assert first == again
    assert first.history != other.history


def test_a_run_resumed_from_its_checkpoint_ends_as_the_uninterrupted_one(tmp_path: Path) -> None:
    schedule = AnnealingSchedule(steps_per_restart=20, restarts=3)
    straight = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=6, seed=11).run()
    checkpoint = tmp_path / "tune.json"
    cut = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=6, seed=11)
    assert cut.run(checkpoint=checkpoint, max_steps=27).step == 27  # cut in the second restart
    resumed = BatchAnnealer(PARAMETERS, bowl, schedule=schedule, chains=6, seed=999)
    resumed.resume(checkpoint)
    end = resumed.run(checkpoint=checkpoint)
    assert end.best == straight.best
    assert end.best_value == straight.best_value
    assert end.history == straight.history
    other = BatchAnnealer(PARAMETERS[:2], lambda c: np.zeros(len(c)), schedule=schedule, chains=6)
    with pytest.raises(ValueError, match="other parameters"):
        other.resume(checkpoint)


def test_a_failed_evaluation_is_never_the_best() -> None:
    def failing(candidates: FloatArray) -> FloatArray:
        values = bowl(candidates)
        values[candidates[:, 0] > 5.0] = np.nan  # a robot fell: no figure
        return values

    schedule = AnnealingSchedule(steps_per_restart=60)
    result = BatchAnnealer(PARAMETERS, failing, schedule=schedule, chains=8, seed=2).run()
    assert np.isfinite(result.best_value)
    assert result.best["kp_per_s"] <= 5.0


def test_the_temperature_falls_geometrically_and_restarts_hot() -> None:
    schedule = AnnealingSchedule(
        initial_temperature=2.0, final_temperature=0.02, steps_per_restart=3, restarts=2
    )
    assert [round(schedule.temperature(k), 6) for k in range(6)] == [2.0, 0.2, 0.02, 2.0, 0.2, 0.02]


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="low < high"):
        TunedParameter("x", 1.0, 1.0)
    with pytest.raises(ValueError, match="outside"):
        TunedParameter("x", 0.0, 1.0, start=2.0)
    with pytest.raises(ValueError, match="0 < final < initial"):
        AnnealingSchedule(initial_temperature=1.0, final_temperature=2.0)
    with pytest.raises(ValueError, match="unique"):
        BatchAnnealer([PARAMETERS[0], PARAMETERS[0]], bowl, schedule=AnnealingSchedule())
    with pytest.raises(ValueError, match="shape"):
        BatchAnnealer(PARAMETERS, lambda c: np.zeros(1), schedule=AnnealingSchedule(), chains=3)


def test_spread_starts_put_one_chain_at_the_start_and_the_others_across_the_bounds() -> None:
    seen: list[np.ndarray] = []

    def objective(candidates: np.ndarray) -> np.ndarray:
        seen.append(candidates.copy())
        return np.zeros(candidates.shape[0])

    parameters = [TunedParameter("a", 0.0, 10.0, start=1.0), TunedParameter("b", -1.0, 1.0)]
    BatchAnnealer(
        parameters, objective, schedule=AnnealingSchedule(), chains=50, spread_starts=True
    )
    starts = seen[0]
    assert starts[0].tolist() == [1.0, 0.0]
    assert starts[1:, 0].min() < 2.0 < 8.0 < starts[1:, 0].max()
    assert ((starts[:, 1] >= -1.0) & (starts[:, 1] <= 1.0)).all()


def test_resampling_concentrates_the_chains_on_the_better_ones() -> None:
    parameters = [TunedParameter("x", -1.0, 1.0, start=0.9)]
    values = iter([np.array([5.0, 0.0, 5.0, 5.0])])

    def objective(candidates: np.ndarray) -> np.ndarray:
        try:
            return next(values)
        except StopIteration:
            return np.full(candidates.shape[0], 100.0)  # every proposal worse: rejected

    annealer = BatchAnnealer(
        parameters,
        objective,
        schedule=AnnealingSchedule(initial_temperature=0.01, final_temperature=0.001),
        chains=4,
        spread_starts=True,
        resample=True,
    )
    annealer.run(max_steps=1)
    assert annealer.result().current == [0.0, 0.0, 0.0, 0.0]
