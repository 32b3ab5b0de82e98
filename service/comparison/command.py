"""``herdsman compare``: the command line of the robustness comparison (heavy imports when run)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from herdsman.service.arguments import at_least_one, positive_seconds, seed_number

__all__ = ["add_parser", "run"]

_EXIT_OK = 0
_EXIT_FAILED = 1
_EXIT_BAD_INPUT = 2
_EXIT_INTERRUPTED = 130

# Spelled out so that `herdsman --help` imports no scenario (a test keeps them equal to
# herdsman.service.comparison.scenario's).
_TYPES = ("point_mass", "diff_drive", "hopper", "bicycle")
_DEFAULT_TYPES = ("point_mass", "diff_drive", "hopper", "bicycle")


def _types(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if name not in _TYPES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"must be a comma-separated list of {', '.join(_TYPES)}; got {text!r}"
        )
    return names


def add_parser(commands: Any) -> None:
    """Add the ``compare`` command to the CLI's subparsers."""
    compare = commands.add_parser(
        "compare",
        help="compare how robustly robot types realise the same navigation on one course",
        description="Run point masses, diff drives, hoppers (MuJoCo) and bicyclists (MuJoCo) "
        "with the same navigation on the same course shape, scaled to each type's speed, "
        "and report per type: time outside the course, spacing error over D, the lag of "
        "realised behind requested velocity (hoppers also in hops) and falls. Writes "
        "comparison.json, comparison.md and comparison.png, and one run folder per type.",
    )
    compare.add_argument(
        "--types",
        type=_types,
        default=_DEFAULT_TYPES,
        metavar="A,B,…",
        help=f"types to compare (default: {','.join(_DEFAULT_TYPES)})",
    )
    compare.add_argument(
        "--count", type=at_least_one, default=6, help="robots per type (default 6)"
    )
    compare.add_argument(
        "--duration",
        type=positive_seconds,
        default=40.0,
        metavar="SECONDS",
        help="run length (default 40)",
    )
    compare.add_argument("--seed", type=seed_number, default=1, help="seed of the spawn jitter")
    compare.add_argument("--out", type=Path, help="output folder (default: runs/compare-TIMESTAMP)")
    compare.add_argument(
        "--force", action="store_true", help="replace an earlier comparison's outputs in --out"
    )


def run(args: argparse.Namespace) -> int:
    """Run ``herdsman compare``; returns the exit code."""
    import traceback
    from datetime import datetime

    from herdsman.config import ConfigError
    from herdsman.controller.hal.errors import HalError
    from herdsman.service.assembly import AssemblyError
    from herdsman.service.comparison.report import run_comparison
    from herdsman.service.comparison.scenario import ScenarioSize
    from herdsman.service.run_folder import RunFolderError

    folder = args.out
    if folder is None:
        folder = Path("runs") / f"compare-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    size = ScenarioSize(count=args.count, duration_s=args.duration, seed=args.seed)

    def report(key: str, figures: dict[str, Any]) -> None:
        hops = ""
        if figures.get("heading_lag_hops") is not None:
            hops = f" ({figures['heading_lag_hops']:.2f} hop)"
        lag = figures["heading_lag_s"]
        sys.stderr.write(
            f"{key}: outside {figures['path_outside_fraction'] * 100:.1f}%, spacing error "
            f"{figures['spacing_error_rel']:.2f} D, heading lag "
            f"{'–' if lag is None else f'{lag:.2f} s'}{hops}, falls {figures['falls']} of "
            f"{figures['n_robots']} ({figures['wall_time_s']:g} s)\n"
        )
        sys.stderr.flush()

    try:
        outputs = run_comparison(args.types, folder, size, force=args.force, on_type=report)
    except KeyboardInterrupt:
        sys.stderr.write("herdsman: stopped: interrupted\n")
        return _EXIT_INTERRUPTED
    except (ConfigError, AssemblyError, HalError, RunFolderError) as err:
        sys.stderr.write(f"herdsman: error: {err}\n")
        return _EXIT_BAD_INPUT
    except Exception as err:
        folder.mkdir(parents=True, exist_ok=True)
        log = folder / "error.log"
        log.write_text(traceback.format_exc())
        sys.stderr.write(
            f"herdsman: the comparison failed: {type(err).__name__}: {err}; traceback in {log}\n"
        )
        return _EXIT_FAILED
    sys.stdout.write(outputs.markdown.read_text())
    sys.stdout.write(
        f"\n  json  {outputs.json}\n  table {outputs.markdown}\n  plot  {outputs.plot}\n"
    )
    return _EXIT_OK
