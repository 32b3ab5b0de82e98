"""The paper's robustness comparison: point masses, diff drives, hoppers and bicyclists.

Runs :func:`herdsman.service.comparison.report.run_comparison` (what ``herdsman compare``
runs: the same navigation on the same course shape, scaled to each type's speed) and
prints one JSON object per line:

* ``comparison``, one line per type: its figures (``path_outside_fraction``,
  ``spacing_error_rel``, ``heading_lag_s``, ``speed_lag_s``, for hoppers
  ``hop_period_s`` and the lags in hops, ``velocity_error_rel``, ``falls``, the run's
  ``real_time_factor``) and the machine;
* ``comparison_ordering``: for each figure, the paper's three types ranked (most robust
  first) and whether its order (point mass, hopper, bicycle) holds; the whole
  comparison's wall time.

The outputs (``comparison.json``, ``comparison.md``, ``comparison.png`` and a run folder
per type) go to ``--out`` (default: a temporary folder, removed afterwards).

Run: ``python benchmarks/comparison.py [--types point_mass,hopper,bicycle] [--count 6]
[--duration 40] [--seed 1] [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine, rounded

from herdsman.service.comparison.report import run_comparison
from herdsman.service.comparison.scenario import DEFAULT_TYPES, ScenarioSize


def _line(record: dict[str, Any]) -> None:
    print(json.dumps({key: rounded(value) for key, value in record.items()}), flush=True)


def main() -> None:
    """Run the comparison and print its JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--types", default=",".join(DEFAULT_TYPES))
    parser.add_argument("--count", type=int, default=6)
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    types = [name.strip() for name in args.types.split(",") if name.strip()]
    size = ScenarioSize(count=args.count, duration_s=args.duration, seed=args.seed)
    machine = describe_machine()

    def on_type(key: str, figures: dict[str, Any]) -> None:
        del key  # the figures name their type
        _line({"name": "comparison", **figures, "machine": machine})

    with tempfile.TemporaryDirectory(prefix="herdsman-comparison-") as scratch:
        folder = args.out if args.out is not None else Path(scratch)
        outputs = run_comparison(types, folder, size, force=True, on_type=on_type)
    _line(
        {
            "name": "comparison_ordering",
            "n_robots": args.count * len(types),
            "paper_ordering": outputs.report["paper_ordering"],
            "wall_time_s": outputs.report["wall_time_s"],
            "machine": machine,
        }
    )


if __name__ == "__main__":
    main()
