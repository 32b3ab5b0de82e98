"""One ``herdsman tune`` run: anneal, compare with random search, check on held-out seeds.

1. **Anneal** the team's gain space (:mod:`herdsman.service.tuning.space`) with
   :class:`~herdsman.controller.tuning.BatchAnnealer`: each step proposes one candidate per
   chain and every candidate runs under every tuning seed, all as one batch; a candidate's
   value is its mean objective over the seeds. One chain starts at the team's gains, the
   others spread over the bounds; temperatures are fractions of the start's objective;
   after each step the chains are resampled by their Boltzmann weights (population
   annealing), which on the shipped teams reached random search's final objective in
   fewer evaluations than independent chains did. The annealer's state is checkpointed after
   every step, so an interrupted run resumes where it stopped.
2. **Random search** spends the same number of evaluations on candidates drawn uniformly
   within the bounds (same batches, its own seeded draws): the baseline the paper's method
   has to beat.
3. **Held-out seeds** (never seen while tuning) judge the team's current gains, the
   annealed best and the random-search best side by side.

Outputs, in the output folder: ``gains.toml`` (the annealed best, for ``herdsman run TEAM
--gains gains.toml``), ``report.json`` and ``report.png``, ``checkpoint.json``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from herdsman.config import TeamConfig, TypeGainsConfig
from herdsman.controller.hal.types import FloatArray
from herdsman.controller.tuning.annealing import AnnealingResult, AnnealingSchedule, BatchAnnealer
from herdsman.controller.tuning.objective import ObjectiveWeights
from herdsman.service.tuning.evaluation import (
    Scenario,
    ScenarioResult,
    TuningError,
    check_tunable,
)
from herdsman.service.tuning.executors import Executor
from herdsman.service.tuning.report import plot_report
from herdsman.service.tuning.space import GainSpace, gain_space

__all__ = ["TuningOutcome", "TuningPlan", "gains_toml", "make_annealer", "tune_team"]

GAINS_FILE: Final = "gains.toml"
REPORT_JSON: Final = "report.json"
REPORT_PNG: Final = "report.png"
CHECKPOINT_FILE: Final = "checkpoint.json"

_HELD_OUT_SEED_BASE: Final = 1_000_000
"""Held-out seeds start here, far from the tuning seeds (the team's seed onward)."""

_REPORTED: Final = (
    "spacing_error_mean_m",
    "path_outside_fraction",
    "collisions",
    "obstacle_penetrations",
    "speed_error_mean_m_s",
    "nominal_speed_error_mean_m_s",
    "heading_oscillation_rad_s",
    "settle_time_s",
    "robots_faulted",
    "distance_mean_m",
)


@dataclass(frozen=True)
class TuningPlan:
    """How much tuning to do.

    Attributes:
        steps: Annealing steps (over all restarts).
        chains: Chains, i.e. candidates per step.
        seeds: Seeded scenarios each candidate runs.
        held_out_seeds: Seeds of the final comparison.
        duration_s: Plant time of each scenario.
        restarts: Times the chains cool down (steps are split evenly).
        seed: Seed of the annealer's and random search's draws.
        initial_temperature: Temperature at each restart, as a fraction of the start's
            objective (a candidate that much worse is taken with probability 1/e).
        final_temperature: Temperature at the end of each restart, likewise.
        weights: Objective weights.

    Raises:
        ValueError: counts below 1, fewer than 2 steps per restart, or a duration not
            positive.
    """

    steps: int = 20
    chains: int = 8
    seeds: int = 3
    held_out_seeds: int = 4
    duration_s: float = 30.0
    restarts: int = 1
    seed: int = 0
    initial_temperature: float = 0.02
    final_temperature: float = 0.0002
    weights: ObjectiveWeights = field(default_factory=ObjectiveWeights)

    def __post_init__(self) -> None:
        if min(self.chains, self.seeds, self.held_out_seeds, self.restarts) < 1:
            raise ValueError("chains, seeds, held_out_seeds and restarts must be ≥ 1")
        if self.steps < 2 * self.restarts:
            raise ValueError("steps must be at least 2 per restart")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s must be positive, got {self.duration_s}")

    @property
    def schedule(self) -> AnnealingSchedule:
        """The annealing schedule of the plan."""
        return AnnealingSchedule(
            initial_temperature=self.initial_temperature,
            final_temperature=self.final_temperature,
            steps_per_restart=self.steps // self.restarts,
            restarts=self.restarts,
        )


@dataclass
class TuningOutcome:
    """What a tuning run found.

    Attributes:
        space: What was tuned.
        annealing: The annealer's final result.
        random_best: The random search's best point, by parameter name.
        random_best_value: Its mean objective over the tuning seeds.
        random_history: Random search's best value after each batch.
        held_out: For ``"current"``, ``"annealed"`` and ``"random"``: the mean objective
            and figures on the held-out seeds.
        gains: The annealed best as gains tables, by type.
        folder: Where the outputs are.
    """

    space: GainSpace
    annealing: AnnealingResult
    random_best: dict[str, float]
    random_best_value: float
    random_history: list[float]
    held_out: dict[str, dict[str, Any]]
    gains: dict[str, TypeGainsConfig]
    folder: Path


class _CandidateObjective:
    """(B, P) candidates → (B,) mean objective over the tuning seeds, one batch per call."""

    def __init__(
        self,
        base: TeamConfig,
        space: GainSpace,
        seeds: Sequence[int],
        plan: TuningPlan,
        executor: Executor,
    ) -> None:
        self._base = base
        self._space = space
        self._seeds = list(seeds)
        self._plan = plan
        self._executor = executor
        self.calls = 0

    def results(self, candidates: FloatArray, seeds: Sequence[int]) -> list[list[ScenarioResult]]:
        scenarios = [
            Scenario(self._space.gains_of(point), seed, slot=b * len(seeds) + i)
            for b, point in enumerate(candidates)
            for i, seed in enumerate(seeds)
        ]
        flat = self._executor.evaluate(
            self._base, scenarios, duration_s=self._plan.duration_s, weights=self._plan.weights
        )
        count = len(seeds)
        return [flat[b * count : (b + 1) * count] for b in range(len(candidates))]

    def __call__(self, candidates: FloatArray) -> FloatArray:
        self.calls += 1
        grouped = self.results(candidates, self._seeds)
        return np.array([np.mean([r.objective for r in group]) for group in grouped])


def _random_search(
    objective: Callable[[FloatArray], FloatArray], space: GainSpace, budget: int, plan: TuningPlan
) -> tuple[FloatArray, float, list[float]]:
    low = np.array([p.low for p in space.parameters])
    high = np.array([p.high for p in space.parameters])
    rng = np.random.default_rng([plan.seed, 1])
    best_x, best_f = space.start, math.inf
    history: list[float] = []
    done = 0
    while done < budget:
        count = min(plan.chains, budget - done)
        candidates = low + rng.random((count, low.size)) * (high - low)
        values = objective(candidates)
        values = np.where(np.isfinite(values), values, np.inf)
        index = int(np.argmin(values))
        if values[index] < best_f:
            best_x, best_f = candidates[index].copy(), float(values[index])
        history.append(best_f)
        done += count
    return best_x, best_f, history


def _held_out(
    objective: _CandidateObjective, points: Mapping[str, FloatArray], seeds: Sequence[int]
) -> dict[str, dict[str, Any]]:
    names = list(points)
    grouped = objective.results(np.stack([points[name] for name in names]), seeds)
    report: dict[str, dict[str, Any]] = {}
    for name, group in zip(names, grouped, strict=True):
        figures: dict[str, Any] = {"objective": float(np.mean([r.objective for r in group]))}
        for key in _REPORTED:
            values = [r.summary.get(key) for r in group]
            finite = [float(v) for v in values if isinstance(v, int | float)]
            figures[key] = float(np.mean(finite)) if finite else None
        figures["per_seed_objective"] = [r.objective for r in group]
        report[name] = figures
    return report


def gains_toml(team_name: str, gains: Mapping[str, TypeGainsConfig], comment: str) -> str:
    """A gains file (``[types.<name>.gains]`` tables) for ``herdsman run --gains``."""
    lines = [f"# Gains tuned by `herdsman tune {team_name}`. {comment}", ""]
    for name, table in gains.items():
        values = table.model_dump(exclude_none=True)
        locomotion = values.pop("locomotion", {})
        lines.append(f"[types.{name}.gains]")
        lines.extend(f"{key} = {float(value)!r}" for key, value in values.items())
        if locomotion:
            inner = ", ".join(f"{key} = {float(value)!r}" for key, value in locomotion.items())
            lines.append(f"locomotion = {{ {inner} }}")
        lines.append("")
    return "\n".join(lines)


def make_annealer(
    space: GainSpace, objective: Callable[[FloatArray], FloatArray], plan: TuningPlan
) -> BatchAnnealer:
    """The annealer of a tuning run (the settings of the module docstring's step 1)."""
    return BatchAnnealer(
        space.parameters,
        objective,
        schedule=plan.schedule,
        chains=plan.chains,
        seed=plan.seed,
        relative_temperature=True,
        spread_starts=True,
        resample=True,
    )


def tune_team(
    config: TeamConfig,
    plan: TuningPlan,
    executor: Executor,
    folder: Path,
    *,
    resume: bool = False,
    on_step: Callable[[str, int, int, float, float], None] | None = None,
) -> TuningOutcome:
    """Tune ``config``'s gains as the module docstring says and write the outputs.

    Args:
        config: The team file.
        plan: Budget and schedule.
        executor: Where batches run.
        folder: Output folder (created).
        resume: Take up ``checkpoint.json`` in ``folder`` if there is one.
        on_step: Called with ``(phase, done, total, current, best)`` after each batch:
            a progress bar.

    Raises:
        TuningError: the team cannot be tuned as asked.
    """
    check_tunable(config)
    tuning = config.tuning
    space = gain_space(
        config, types=tuning.types or None, keys=tuning.keys or None, bounds=tuning.bounds or None
    )
    seeds = [config.seed + i for i in range(plan.seeds)]
    folder.mkdir(parents=True, exist_ok=True)
    objective = _CandidateObjective(config, space, seeds, plan, executor)
    checkpoint = folder / CHECKPOINT_FILE
    annealer = make_annealer(space, objective, plan)
    if resume and checkpoint.exists():
        try:
            annealer.resume(checkpoint)
        except (ValueError, KeyError) as err:
            raise TuningError(f"cannot resume: {err}") from err
    total = plan.schedule.total_steps

    def stepped(result: AnnealingResult, temperature: float) -> None:
        if on_step is not None:
            current = min(result.current, default=result.best_value)
            on_step("anneal", result.step, total, current, result.best_value)

    annealing = annealer.run(checkpoint=checkpoint, on_step=stepped)
    budget = annealing.evaluations
    random_x, random_f, random_history = _random_search(
        _Progress(objective, on_step, budget, plan.chains), space, budget, plan
    )
    best_point = np.array([annealing.best[name] for name in space.names])
    held_out_seeds = [_HELD_OUT_SEED_BASE + config.seed + i for i in range(plan.held_out_seeds)]
    held_out = _held_out(
        objective,
        {"current": space.start, "annealed": best_point, "random": random_x},
        held_out_seeds,
    )
    gains = space.gains_of(best_point)
    outcome = TuningOutcome(
        space=space,
        annealing=annealing,
        random_best={name: float(v) for name, v in zip(space.names, random_x, strict=True)},
        random_best_value=random_f,
        random_history=random_history,
        held_out=held_out,
        gains=gains,
        folder=folder,
    )
    _write_outputs(config, plan, outcome, held_out_seeds)
    return outcome


class _Progress:
    """Wraps the objective to report random search's progress as batches finish."""

    def __init__(
        self,
        objective: _CandidateObjective,
        on_step: Callable[[str, int, int, float, float], None] | None,
        budget: int,
        chains: int,
    ) -> None:
        self._objective = objective
        self._on_step = on_step
        self._total = max(1, math.ceil(budget / chains))
        self._done = 0
        self._best = math.inf

    def __call__(self, candidates: FloatArray) -> FloatArray:
        values = self._objective(candidates)
        self._done += 1
        current = float(np.min(values))
        self._best = min(self._best, current)
        if self._on_step is not None:
            self._on_step("random", self._done, self._total, current, self._best)
        return values


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _write_outputs(
    config: TeamConfig, plan: TuningPlan, outcome: TuningOutcome, held_out_seeds: list[int]
) -> None:
    folder = outcome.folder
    annealing = outcome.annealing
    current = outcome.held_out["current"]["objective"]
    annealed = outcome.held_out["annealed"]["objective"]
    comment = (
        f"Held-out objective {annealed:.4g} (the team's own gains: {current:.4g}); see report.json."
    )
    (folder / GAINS_FILE).write_text(gains_toml(config.name, outcome.gains, comment))
    report = {
        "team": config.name,
        "plan": {
            "steps": plan.steps,
            "chains": plan.chains,
            "seeds": plan.seeds,
            "held_out_seeds": held_out_seeds,
            "duration_s": plan.duration_s,
            "restarts": plan.restarts,
            "seed": plan.seed,
            "initial_temperature": plan.initial_temperature,
            "final_temperature": plan.final_temperature,
            "temperatures": "fractions of the start's objective",
            "starts": "the team's gains and uniform draws within the bounds",
            "population_resampling": True,
        },
        "parameters": [
            {"name": p.name, "low": p.low, "high": p.high, "start": p.initial}
            for p in outcome.space.parameters
        ],
        "evaluations": annealing.evaluations,
        "annealing": {
            "best": annealing.best,
            "best_value": _finite(annealing.best_value),
            "history": [_finite(v) for v in annealing.history],
        },
        "random_search": {
            "best": outcome.random_best,
            "best_value": _finite(outcome.random_best_value),
            "history": [_finite(v) for v in outcome.random_history],
        },
        "held_out": outcome.held_out,
    }
    (folder / REPORT_JSON).write_text(json.dumps(report, indent=2) + "\n")
    plot_report(report, folder / REPORT_PNG)
