"""``herdsman tune TEAM``: the command line of a tuning run (heavy imports only when run)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from herdsman.service.arguments import at_least_one, positive_seconds, seed_number

__all__ = ["add_parser", "run"]

_EXIT_OK = 0
_EXIT_ERROR = 2
_EXIT_INTERRUPTED = 130


def add_parser(commands: Any) -> None:
    """Add the ``tune`` command to the CLI's subparsers."""
    tune = commands.add_parser(
        "tune",
        help="tune each robot type's gains by simulated annealing on seeded scenarios",
        description="Tune each robot type's navigation and locomotion gains by simulated "
        "annealing over seeded scenarios of the team's scene (run side by side, as one "
        "group), compare with random search on the same budget, and check both on "
        "held-out seeds. Writes gains.toml (for herdsman run TEAM --gains), report.json, "
        "report.png and checkpoint.json (--resume takes it up).",
    )
    tune.add_argument("team", type=Path, help="team file, or the name of a shipped team")
    tune.add_argument("--out", type=Path, help="output folder (default: runs/tune-TEAM)")
    tune.add_argument("--steps", type=at_least_one, default=20, help="annealing steps (default 20)")
    tune.add_argument(
        "--chains", type=at_least_one, default=8, help="candidates a step (default 8)"
    )
    tune.add_argument("--restarts", type=at_least_one, default=1, help="cool-downs (default 1)")
    tune.add_argument(
        "--seeds", type=at_least_one, help="scenarios a candidate (default: [tuning])"
    )
    tune.add_argument("--held-out", type=at_least_one, help="held-out seeds (default: [tuning])")
    tune.add_argument(
        "--duration",
        type=positive_seconds,
        metavar="SECONDS",
        help="scenario length (default: [tuning])",
    )
    tune.add_argument("--seed", type=seed_number, default=0, help="seed of the search's draws")
    tune.add_argument(
        "--executor",
        choices=("process", "ray", "inline"),
        default="process",
        help="where batches run: worker processes (default), a Ray cluster, or this process",
    )
    tune.add_argument(
        "--workers",
        type=at_least_one,
        default=max(1, len(os.sched_getaffinity(0))),
        help="worker processes or Ray tasks a batch is cut into (default: the CPUs)",
    )
    tune.add_argument("--address", help="Ray cluster to join (--executor ray; default: local)")
    tune.add_argument(
        "--resume", action="store_true", help="take up checkpoint.json in the output folder"
    )


def run(args: argparse.Namespace) -> int:
    """Run ``herdsman tune``; returns the exit code."""
    from herdsman.config import ConfigError, load_team
    from herdsman.service.assembly import AssemblyError
    from herdsman.service.cli import _team_path
    from herdsman.service.tuning.evaluation import TuningError, check_tunable
    from herdsman.service.tuning.executors import make_executor
    from herdsman.service.tuning.session import TuningPlan, tune_team

    try:
        config = load_team(_team_path(args.team))
        check_tunable(config)
        tuning = config.tuning
        plan = TuningPlan(
            steps=args.steps,
            chains=args.chains,
            restarts=args.restarts,
            seeds=args.seeds or tuning.seeds,
            held_out_seeds=args.held_out or tuning.held_out_seeds,
            duration_s=args.duration or tuning.duration_s or config.duration_s,
            seed=args.seed,
        )
        executor = make_executor(args.executor, workers=args.workers, address=args.address)
    except (ConfigError, TuningError, ValueError) as err:
        sys.stderr.write(f"herdsman: {err}\n")
        return _EXIT_ERROR
    folder = args.out if args.out is not None else Path("runs") / f"tune-{config.name}"

    def progress(phase: str, done: int, total: int, current: float, best: float) -> None:
        filled = round(20 * done / max(total, 1))
        bar = "#" * filled + "-" * (20 - filled)
        sys.stderr.write(
            f"\r{phase:>7} [{bar}] {done}/{total}  current {current:.4g}  best {best:.4g} "
        )
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    try:
        outcome = tune_team(config, plan, executor, folder, resume=args.resume, on_step=progress)
    except KeyboardInterrupt:
        sys.stderr.write(
            f"\nherdsman: tuning interrupted; --resume takes it up from {folder}/checkpoint.json\n"
        )
        return _EXIT_INTERRUPTED
    except (TuningError, AssemblyError, ConfigError) as err:
        sys.stderr.write(f"\nherdsman: {err}\n")
        return _EXIT_ERROR
    finally:
        executor.close()
    held_out = outcome.held_out
    print(
        f"held-out objective ({plan.held_out_seeds} seeds): team's gains "
        f"{held_out['current']['objective']:.4g}, annealed {held_out['annealed']['objective']:.4g},"
        f" random search {held_out['random']['objective']:.4g} "
        f"({outcome.annealing.evaluations} candidates each)"
    )
    print(f"gains: {folder / 'gains.toml'}  (herdsman run {args.team} --gains …)")
    print(f"report: {folder / 'report.png'}, {folder / 'report.json'}")
    return _EXIT_OK
