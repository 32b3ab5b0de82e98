"""Tuning: evaluations per second one at a time against side by side; annealing against random.

Prints one JSON object per line:

* ``evaluation``: candidates × seeds of a team's scene (reduced-order plant), run one
  scenario per plant (``one_at_a_time``) and all side by side in one plant (``batched``),
  on 1 and 2 worker processes; ``ratio`` = batched evaluations per second / one at a
  time's, same run, same scenarios. Target: ≥ 5 on the reduced-order plant.
* ``search``: from the team's hand-set gains (its gains file left out), for a fixed
  budget, the best objective on the tuning seeds against
  candidates evaluated, for simulated annealing and for random search with the same
  batches; ``half_budget_ratio`` = the evaluations annealing needed to reach random
  search's final best, over the budget (target ≤ 0.5), and both bests' objective on
  held-out seeds. One line per search seed, and a summary line.

On the articulated characters (``--character-team peloton``) a scenario's figures change a
little beside others (one MuJoCo model, one contact solver): ``objective_drift_max`` is the
largest relative change of a scenario's objective.

Run: ``python benchmarks/tuning.py [--team wheeled_herd] [--duration 20] [--batch 16]
[--steps 15 --chains 8 --seeds 2 --searches 3] [--character-team peloton]``
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine

from herdsman.config import TeamConfig, TypeGainsConfig, load_team
from herdsman.controller.tuning.objective import ObjectiveWeights
from herdsman.service.cli import _team_path
from herdsman.service.tuning.evaluation import Scenario, ScenarioResult, evaluate_scenarios
from herdsman.service.tuning.executors import InProcessExecutor, ProcessExecutor
from herdsman.service.tuning.session import TuningPlan, tune_team
from herdsman.service.tuning.space import gain_space


def _scenarios(config: TeamConfig, count: int, seed: int) -> list[Scenario]:
    """``count`` random candidates of the team's gain space, one seed each."""
    space = gain_space(config)
    rng = np.random.default_rng(seed)
    low = np.array([p.low for p in space.parameters])
    high = np.array([p.high for p in space.parameters])
    return [
        Scenario(space.gains_of(low + rng.random(low.size) * (high - low)), config.seed + i, i)
        for i in range(count)
    ]


def _one(config: TeamConfig, scenario: Scenario, duration_s: float) -> ScenarioResult:
    return evaluate_scenarios(config, [scenario], duration_s=duration_s)[0]


def _timed_evaluation(
    config: TeamConfig, scenarios: Sequence[Scenario], duration_s: float, workers: int
) -> dict[str, Any]:
    weights = ObjectiveWeights()
    if workers == 1:
        start = time.perf_counter()
        alone = [_one(config, s, duration_s) for s in scenarios]
        one_s = time.perf_counter() - start
        start = time.perf_counter()
        batched = InProcessExecutor().evaluate(
            config, scenarios, duration_s=duration_s, weights=weights
        )
        batch_s = time.perf_counter() - start
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            # Warm each worker (imports, compiled kernels from the cache) off the clock.
            list(pool.map(_one, [config] * workers, scenarios[:workers], [1.0] * workers))
            start = time.perf_counter()
            alone = list(
                pool.map(_one, [config] * len(scenarios), scenarios, [duration_s] * len(scenarios))
            )
            one_s = time.perf_counter() - start
        executor = ProcessExecutor(workers)
        try:
            executor.evaluate(config, scenarios[:workers], duration_s=1.0, weights=weights)
            start = time.perf_counter()
            batched = executor.evaluate(config, scenarios, duration_s=duration_s, weights=weights)
            batch_s = time.perf_counter() - start
        finally:
            executor.close()
    same = all(a.summary == b.summary for a, b in zip(alone, batched, strict=True))
    drift = max(
        abs(b.objective - a.objective) / max(abs(a.objective), 1e-12)
        for a, b in zip(alone, batched, strict=True)
    )
    count = len(scenarios)
    return {
        "workers": workers,
        "scenarios": count,
        "one_at_a_time_evaluations_per_s": round(count / one_s, 3),
        "batched_evaluations_per_s": round(count / batch_s, 3),
        "ratio": round(one_s / batch_s, 2),
        "same_figures": same,
        "objective_drift_max": round(drift, 6),
    }


def _untuned(config: TeamConfig) -> TeamConfig:
    """``config`` without its types' own gains: a search from the hand-set gains."""
    types = {
        name: kind.model_copy(update={"gains": TypeGainsConfig()})
        for name, kind in config.types.items()
    }
    return config.model_copy(update={"types": types})


def _reached_at(history: list[float | None], target: float, chains: int) -> int | None:
    """Evaluations (the start batch included) after which ``history`` is at or below target."""
    for index, value in enumerate(history):
        if value is not None and value <= target + 1e-12:
            return chains * (index + 2)
    return None


def _search(config: TeamConfig, plan: TuningPlan, folder: Path, workers: int) -> dict[str, Any]:
    executor = ProcessExecutor(workers) if workers > 1 else InProcessExecutor()
    try:
        start = time.perf_counter()
        outcome = tune_team(config, plan, executor, folder)
        wall_s = time.perf_counter() - start
    finally:
        executor.close()
    budget = outcome.annealing.evaluations
    random_final = outcome.random_best_value
    history: list[float | None] = list(outcome.annealing.history)
    reached = _reached_at(history, random_final, plan.chains)
    start_value = outcome.annealing.history[0] if outcome.annealing.history else math.nan
    if reached is None and outcome.annealing.best_value <= random_final:
        reached = plan.chains  # the start batch already was as good
    return {
        "search_seed": plan.seed,
        "budget_evaluations": budget,
        "annealing_best": round(outcome.annealing.best_value, 5),
        "random_best": round(random_final, 5),
        "annealing_reached_random_best_at": reached,
        "half_budget_ratio": None if reached is None else round(reached / budget, 3),
        "held_out_current": round(outcome.held_out["current"]["objective"], 5),
        "held_out_annealed": round(outcome.held_out["annealed"]["objective"], 5),
        "held_out_random": round(outcome.held_out["random"]["objective"], 5),
        "first_step_best": round(start_value, 5),
        "wall_s": round(wall_s, 1),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; prints JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--team", default="wheeled_herd")
    parser.add_argument("--duration", type=float, default=20.0, help="scenario length, s")
    parser.add_argument("--batch", type=int, default=16, help="scenarios timed")
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--chains", type=int, default=8)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--searches", type=int, default=3, help="search seeds")
    parser.add_argument("--workers", type=int, default=2, help="workers of the search runs")
    parser.add_argument("--skip-search", action="store_true")
    parser.add_argument("--skip-evaluation", action="store_true")
    parser.add_argument(
        "--character-team",
        help="also time a MuJoCo team's scenarios (e.g. peloton), one worker, --character-batch",
    )
    parser.add_argument("--character-batch", type=int, default=4)
    parser.add_argument("--character-duration", type=float, default=10.0)
    parser.add_argument("--out", type=Path, default=Path("runs/benchmark-tuning"))
    args = parser.parse_args(argv)
    machine = describe_machine()
    config = load_team(_team_path(Path(args.team)))
    scenarios = _scenarios(config, args.batch, seed=7)
    _one(config, scenarios[0], 1.0)  # compile or load the kernels off the clock
    for workers in () if args.skip_evaluation else (1, 2):
        line = _timed_evaluation(config, scenarios, args.duration, workers)
        print(
            json.dumps(
                {
                    "benchmark": "tuning",
                    "case": "evaluation",
                    "team": config.name,
                    "duration_s": args.duration,
                    "machine": machine,
                    **line,
                }
            ),
            flush=True,
        )
    if args.character_team and not args.skip_evaluation:
        characters = load_team(_team_path(Path(args.character_team)))
        batch = _scenarios(characters, args.character_batch, seed=7)
        _one(characters, batch[0], 0.5)
        line = _timed_evaluation(characters, batch, args.character_duration, 1)
        print(
            json.dumps(
                {
                    "benchmark": "tuning",
                    "case": "evaluation",
                    "team": characters.name,
                    "duration_s": args.character_duration,
                    "machine": machine,
                    **line,
                }
            ),
            flush=True,
        )
    if args.skip_search:
        return 0
    lines = []
    for search_seed in range(args.searches):
        plan = TuningPlan(
            steps=args.steps,
            chains=args.chains,
            seeds=args.seeds,
            held_out_seeds=4,
            duration_s=args.duration,
            seed=search_seed,
        )
        # From the team's hand-set gains (a shipped team's tuned ones would be the start).
        line = _search(_untuned(config), plan, args.out / f"search-{search_seed}", args.workers)
        lines.append(line)
        print(
            json.dumps(
                {
                    "benchmark": "tuning",
                    "case": "search",
                    "team": config.name,
                    "machine": machine,
                    **line,
                }
            ),
            flush=True,
        )
    ratios = [line["half_budget_ratio"] for line in lines]
    reached = [r for r in ratios if r is not None]
    print(
        json.dumps(
            {
                "benchmark": "tuning",
                "case": "search_summary",
                "team": config.name,
                "machine": machine,
                "searches": len(lines),
                "half_budget_ratio_median": float(np.median(reached)) if reached else None,
                "searches_reaching_random_best": len(reached),
                "held_out_annealed_mean": round(
                    float(np.mean([x["held_out_annealed"] for x in lines])), 5
                ),
                "held_out_random_mean": round(
                    float(np.mean([x["held_out_random"] for x in lines])), 5
                ),
                "held_out_current": lines[0]["held_out_current"],
            }
        ),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
