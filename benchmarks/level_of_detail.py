"""Simulation level of detail: the speed-up, and the metrics' drift against all-articulated.

Each case runs a shipped team twice through ``herdsman run``'s own path
(:func:`herdsman.service.run.run_team`: navigation, locomotion, metrics and telemetry), once
with every robot on the MuJoCo plant (backend ``mujoco``) and once with simulation level
of detail (backend ``mujoco_lod``: a few robots articulated, the rest as stand-ins), and
prints one JSON object per line:

* ``level_of_detail``, per case, over ``--seeds`` seeds: both kinds of run's loop wall
  time and real-time factor, their ratio (``speed_up``, same run), the robots
  articulated at once, how many times the articulated model was compiled and its share
  of the wall time, and for each group figure of ``metrics.json`` every run's value, the
  ``drift`` (mean under level of detail less mean all-articulated) and the
  ``seed_spread`` (standard deviation all-articulated from seed to seed: a drift within
  it is within what another seed would change);
* ``level_of_detail_crowd``: the 2,000-rider ``peloton_crowd`` team with level of detail
  (its real-time factor), and a short all-articulated run of the same 2,000 riders for the
  same-run speed-up (``--crowd-articulated-seconds``; 0 to skip it).

Cases: ``peloton_<n>`` (the bicyclists, ``--riders`` of them: a field that rides without
falls on the all-articulated plant, for the drift, and a crowded one, where articulated
riders collide and fall), ``hopper_herd`` (105 hoppers).
Both runs of a case start the same robots from the same poses under the same seed; the
articulated ones are those nearest the group's centre.

Run: ``python benchmarks/level_of_detail.py [--cases peloton hopper_herd crowd]
[--seconds 30] [--riders 12 36] [--articulated 6] [--crowd-seconds 20]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from machine import describe_machine, rounded

from herdsman.config.loader import read_toml, team_from_dict
from herdsman.service.assembly import assemble
from herdsman.service.run import run_team
from herdsman.sim_backend.level_of_detail import LevelOfDetailPlant

TEAMS = Path(__file__).resolve().parent.parent / "config" / "teams"

# The group figures of metrics.json compared between the two runs.
FIGURES = (
    "speed_mean_m_s",
    "speed_error_mean_m_s",
    "nominal_speed_error_mean_m_s",
    "spacing_error_mean_m",
    "nearest_neighbour_mean_m",
    "path_outside_fraction",
    "heading_error_mean_rad",
    "distance_mean_m",
    "collisions",
    "robots_faulted",
)


def _rounded(value: Any) -> Any:
    """``rounded`` through nested tables and lists."""
    if isinstance(value, dict):
        return {key: _rounded(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_rounded(item) for item in value]
    return rounded(value)


def _line(record: dict[str, Any]) -> None:
    print(json.dumps(_rounded(record)), flush=True)


def _team_data(
    name: str, *, backend: str, lod: dict[str, Any], counts: dict[str, int] | None
) -> dict[str, Any]:
    """A shipped team's file as data, every group on ``backend``.

    On ``mujoco_lod`` the groups take the ``lod`` options over their own; on ``mujoco``
    they lose their level-of-detail options.
    """
    data = read_toml(TEAMS / f"{name}.toml")
    for group in data["groups"]:
        group["backend"] = backend
        own = dict(group.get("options", {}))
        if backend == "mujoco_lod":
            group["options"] = {**own, **lod}
        else:
            group["options"] = {key: value for key, value in own.items() if key not in _LOD_KEYS}
        if counts is not None and group["name"] in counts:
            group["count"] = counts[group["name"]]
    return data


_LOD_KEYS = frozenset(
    {
        "articulated_robots",
        "articulated_radius_m",
        "hysteresis_m",
        "review_period_s",
        "point_of_interest_xy_m",
    }
)


def _run(
    name: str,
    *,
    backend: str,
    seconds: float,
    lod: dict[str, Any],
    counts: dict[str, int] | None = None,
    seed: int | None = None,
) -> dict[str, Any]:
    """One run of the team; its metrics and the level-of-detail plant's counters."""
    data = _team_data(name, backend=backend, lod=lod, counts=counts)
    data["duration_s"] = seconds
    if seed is not None:
        data["seed"] = seed
    config = team_from_dict(data, source_path=TEAMS / f"{name}.toml")
    team = assemble(config)
    plants: list[Any] = []
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        outputs = run_team(team, Path(folder) / "run", on_plant=plants.append)
        total_s = time.perf_counter() - started
    summary = dict(outputs.summary)
    summary["total_wall_s"] = total_s
    plant = plants[0] if plants else None
    if isinstance(plant, LevelOfDetailPlant):
        summary["builds"] = plant.builds
        summary["switches"] = plant.switches
        summary["build_wall_s"] = plant.build_wall_s
    return summary


def _compare(
    case: str,
    name: str,
    *,
    seconds: float,
    lod: dict[str, Any],
    seeds: int,
    counts: dict[str, int] | None = None,
) -> None:
    """Both runs under ``seeds`` seeds: the speed-up, and each figure's drift (the mean
    under level of detail less the mean all-articulated) beside its spread from seed to
    seed all-articulated (the standard deviation), which is what a drift compares with."""
    first = int(read_toml(TEAMS / f"{name}.toml").get("seed", 0))
    full, detail = [], []
    for seed in range(first, first + seeds):
        full.append(
            _run(name, backend="mujoco", seconds=seconds, lod=lod, counts=counts, seed=seed)
        )
        detail.append(
            _run(name, backend="mujoco_lod", seconds=seconds, lod=lod, counts=counts, seed=seed)
        )
    full_wall = sum(run["wall_time_s"] for run in full)
    detail_wall = sum(run["wall_time_s"] for run in detail)
    record: dict[str, Any] = {
        "name": "level_of_detail",
        "case": case,
        "team": name,
        "n_robots": full[0]["n_robots"],
        "articulated_robots": lod["articulated_robots"],
        "hysteresis_m": lod["hysteresis_m"],
        "simulated_s": seconds,
        "seeds": seeds,
        "all_articulated_wall_s": full_wall,
        "all_articulated_real_time_factor": seeds * seconds / full_wall,
        "level_of_detail_wall_s": detail_wall,
        "level_of_detail_real_time_factor": seeds * seconds / detail_wall,
        "speed_up": full_wall / detail_wall,
        "builds": sum(run.get("builds", 0) for run in detail),
        "switches": sum(run.get("switches", 0) for run in detail),
        "build_share_of_wall": sum(run.get("build_wall_s", 0.0) for run in detail) / detail_wall,
    }
    for figure in FIGURES:
        if figure in full[0] and figure in detail[0]:
            articulated = np.array([run[figure] for run in full], dtype=float)
            reduced = np.array([run[figure] for run in detail], dtype=float)
            record[figure] = {
                "all_articulated": articulated.tolist(),
                "level_of_detail": reduced.tolist(),
                "drift": float(reduced.mean() - articulated.mean()),
                "seed_spread": float(articulated.std(ddof=1)) if seeds > 1 else None,
            }
    record["machine"] = describe_machine()
    _line(record)


def _crowd(seconds: float, articulated_seconds: float) -> None:
    options = read_toml(TEAMS / "peloton_crowd.toml")["groups"][0]["options"]
    detail = _run("peloton_crowd", backend="mujoco_lod", seconds=seconds, lod={})
    record: dict[str, Any] = {
        "name": "level_of_detail_crowd",
        "team": "peloton_crowd",
        "n_robots": detail["n_robots"],
        "articulated_robots": options["articulated_robots"],
        "simulated_s": seconds,
        "level_of_detail_wall_s": detail["wall_time_s"],
        "level_of_detail_real_time_factor": detail["real_time_factor"],
        "builds": detail.get("builds"),
        "switches": detail.get("switches"),
        "robots_faulted": detail["robots_faulted"],
    }
    if articulated_seconds > 0.0:
        full = _run("peloton_crowd", backend="mujoco", seconds=articulated_seconds, lod={})
        record["all_articulated_simulated_s"] = articulated_seconds
        record["all_articulated_real_time_factor"] = full["real_time_factor"]
        record["all_articulated_setup_wall_s"] = full["total_wall_s"] - full["wall_time_s"]
        record["speed_up"] = detail["real_time_factor"] / full["real_time_factor"]
    record["machine"] = describe_machine()
    _line(record)


def main() -> None:
    """Run the cases and print their JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cases",
        nargs="+",
        default=["peloton", "hopper_herd", "crowd"],
        choices=["peloton", "hopper_herd", "crowd"],
    )
    parser.add_argument("--seconds", type=float, default=30.0, help="plant time per run")
    parser.add_argument(
        "--riders", type=int, nargs="+", default=[12, 36], help="riders of the peloton cases"
    )
    parser.add_argument("--articulated", type=int, default=6, help="articulated robots")
    parser.add_argument(
        "--hysteresis", type=float, default=8.0, help="hysteresis_m of the compared runs"
    )
    parser.add_argument("--seeds", type=int, default=3, help="seeds per compared case")
    parser.add_argument("--crowd-seconds", type=float, default=20.0)
    parser.add_argument("--crowd-articulated-seconds", type=float, default=1.0)
    args = parser.parse_args()
    lod = {
        "articulated_robots": args.articulated,
        "articulated_radius_m": 1.0e4,
        "hysteresis_m": args.hysteresis,
    }
    if "peloton" in args.cases:
        for riders in args.riders:
            half = riders // 2
            _compare(
                f"peloton_{riders}",
                "peloton",
                seconds=args.seconds,
                lod=lod,
                seeds=args.seeds,
                counts={"humans": riders - half, "aliens": half},
            )
    if "hopper_herd" in args.cases:
        _compare("hopper_herd", "hopper_herd", seconds=args.seconds, lod=lod, seeds=args.seeds)
    if "crowd" in args.cases:
        _crowd(args.crowd_seconds, args.crowd_articulated_seconds)


if __name__ == "__main__":
    main()
