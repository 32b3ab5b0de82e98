"""Real-time factor of the paper's characters on the MuJoCo plant, including navigation.

Each team runs twice in the same process, alternately: as shipped (``parallel_models =
"auto"``: the 105 hoppers and the 6 bicyclists are split into two models stepped side by
side) and in one model (``parallel_models = 1``, the baseline). Prints one JSON object per
line per measured case, each with the machine and the load average:

* ``<case>_loop``: the team through :class:`herdsman.controller.runtime.loop.ControlLoop`
  without telemetry or metrics (read, navigation, locomotion with the joint PD, safety
  filter, write, the physics steps of a tick), timed ``--repeats`` times per variant,
  alternately; the minimum wall time counts. ``physics_wall_s`` is the plant's own count
  of its physics (for the split group, the wall time of the models' steps side by side),
  ``other_wall_s`` the rest. ``single_model_*`` is the one-model run of the same process,
  ``ratio_vs_single_model`` the loop's real-time factor over it.
* ``<case>_physics``: the physics alone on the one-model run's trajectory: the model is
  put back in the state the timed loop started from and stepped with the controls the
  loop sent, tick by tick (``data.ctrl[:] = …`` + ``mj_step(nstep)``); the controls come
  from an untimed run with an observer (runs are deterministic under the team's seed).
  ``<case>_physics_split``: the same for the split run, each model replayed on its own
  thread, side by side (when the run kept its models: a cut anew would change them).
* ``<case>_drift``: how the split changes a run. The split's models solve their robots'
  constraints apart, which moves results at rounding level, and a group's motion then
  drifts as chaotic systems do: the group and formation figures (``herdsman run``'s
  ``metrics.json``) of the two variants over ``--drift-seconds``, side by side, with how
  far the robots ended up from where they are in the one-model run.

Targets: 105 hoppers ≥ 3× real time, 6 bicyclists ≥ 20× real time, on 2 cores. Other
processes slow both variants alike and the split one more (it wants both cores): compare
the same-run figures, and look at the load average printed with them.

Run: ``python benchmarks/characters.py [--seconds 3] [--repeats 5] [--drift-seconds 10]
[--cases hoppers bicycles]``
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import mujoco
import numpy as np
from machine import describe_machine

from herdsman.config.loader import load_team
from herdsman.controller.runtime.loop import ControlLoop, CycleRecord
from herdsman.service.assembly import Team, assemble
from herdsman.service.run import group_metrics
from herdsman.sim_backend.articulated_threads import run_side_by_side

TEAMS = Path(__file__).resolve().parent.parent / "config" / "teams"
_STATE = int(mujoco.mjtState.mjSTATE_INTEGRATION)
_WARM_UP_S = 0.2


def _team(name: str, parallel_models: int | str) -> Team:
    """The shipped team, its MuJoCo groups given ``parallel_models``."""
    config = load_team(TEAMS / f"{name}.toml")
    groups = [
        group.model_copy(update={"options": {**group.options, "parallel_models": parallel_models}})
        if group.backend == "mujoco"
        else group
        for group in config.groups
    ]
    return assemble(config.model_copy(update={"groups": groups}))


class _ControlRecorder:
    """Observer: the controls each of the plant's models is about to step with, every tick."""

    def __init__(self, plant: Any) -> None:
        self._datas = [section.data for section in plant.sections]
        self.controls: list[list[np.ndarray]] = []

    def on_cycle(self, record: CycleRecord) -> None:
        del record  # called after write, before advance: data holds what will be stepped
        self.controls.append([data.ctrl.copy() for data in self._datas])


def _run_loop(team: Team, seconds: float, *, record: bool) -> tuple[dict[str, Any], Any]:
    """One free-running loop of ``seconds`` after a warm-up; its figures (and a replay)."""
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        navigation = team.navigation()
        # Compile (or load) the numba kernels before timing, as `herdsman run` does.
        navigation.update(plant.read(), period_s=team.rates.navigation_period_s)
        loop = ControlLoop(plant, navigation, team.locomotion(), rates=team.rates)
        loop.run(duration_s=_WARM_UP_S)
        sections = plant.sections  # type: ignore[attr-defined]
        starts = []
        for section in sections:
            state = np.empty(mujoco.mj_stateSize(section.model, _STATE))
            mujoco.mj_getState(section.model, section.data, state, _STATE)
            starts.append(state)
        recorder = _ControlRecorder(plant)
        if record:
            loop = ControlLoop(
                plant, navigation, team.locomotion(), rates=team.rates, observers=[recorder]
            )
        rebuilds_before = plant.model_rebuilds  # type: ignore[attr-defined]
        split_before = plant.split_steps  # type: ignore[attr-defined]
        together_before = plant.split_steps_side_by_side  # type: ignore[attr-defined]
        physics_before_s = plant.physics_wall_s  # type: ignore[attr-defined]
        start = time.perf_counter()
        result = loop.run(duration_s=seconds)
        wall_s = time.perf_counter() - start
        physics_s = plant.physics_wall_s - physics_before_s  # type: ignore[attr-defined]
        rebuilds = plant.model_rebuilds - rebuilds_before  # type: ignore[attr-defined]
        split = plant.split_steps - split_before  # type: ignore[attr-defined]
        together = plant.split_steps_side_by_side - together_before  # type: ignore[attr-defined]
        faulted = int((plant.read().health != 0).sum())
        replay = {
            "models": [copy.deepcopy(section.model) for section in sections],
            "starts": starts,
            "controls": recorder.controls,
            "steps_per_tick": round(team.rates.control_period_s / sections[0].model.opt.timestep),
            "rebuilt": rebuilds > 0,
        }
        figures = {
            "simulated_s": result.simulated_time_s,
            "wall_s": round(wall_s, 3),
            "real_time_factor": round(result.simulated_time_s / wall_s, 3),
            "physics_wall_s": round(physics_s, 3),
            "other_wall_s": round(wall_s - physics_s, 3),
            "other_us_per_tick": round((wall_s - physics_s) / result.cycles * 1e6, 1),
            "control_hz": team.rates.control_hz,
            "robots_faulted": faulted,
            "models": [int(section.robots.size) for section in plant.sections],  # type: ignore[attr-defined]
            "model_rebuilds_in_run": rebuilds,
            "side_by_side_share": round(together / split, 3) if split else None,
        }
    return figures, replay


def _replay_one(
    model: mujoco.MjModel, start: np.ndarray, controls: list[np.ndarray], steps: int
) -> float:
    """Step one model through recorded controls (twice; the second pass timed): wall s."""
    data = mujoco.MjData(model)
    wall_s = 0.0
    for _ in range(2):
        mujoco.mj_setState(model, data, start, _STATE)
        begin = time.perf_counter()
        for row in controls:
            data.ctrl[:] = row
            mujoco.mj_step(model, data, nstep=steps)
        wall_s = time.perf_counter() - begin
    return wall_s


def measure_physics(replay: dict[str, Any]) -> dict[str, Any]:
    """The physics alone, replaying a loop's controls from its start state.

    Each model is replayed on its own thread, side by side (one model: on this one). Each
    replay runs twice and its second pass is timed, so that neither pass pays for
    first-touch memory and cold caches alone.
    """
    models, starts = replay["models"], replay["starts"]
    steps = int(replay["steps_per_tick"])
    controls = replay["controls"]
    tasks: list[Callable[[], float]] = [
        lambda k=k: _replay_one(models[k], starts[k], [row[k] for row in controls], steps)
        for k in range(len(models))
    ]
    # The side-by-side wall time of the timed passes: about the slowest model's.
    timed_s = max(run_side_by_side(tasks))
    simulated_s = len(controls) * steps * models[0].opt.timestep
    return {
        "simulated_s": round(simulated_s, 6),
        "wall_s": round(timed_s, 3),
        "real_time_factor": round(simulated_s / timed_s, 3),
        "physics_step_s": models[0].opt.timestep,
        "integrator": mujoco.mjtIntegrator(models[0].opt.integrator).name,
        "models": len(models),
        "nv": [int(model.nv) for model in models],
        "ngeom": [int(model.ngeom) for model in models],
    }


def measure_drift(team_name: str, seconds: float) -> dict[str, Any]:
    """Group and formation figures of the one-model run and the split run, side by side."""
    figures: dict[str, Any] = {}
    ends = {}
    for label, parallel in (("single_model", 1), ("split", "auto")):
        team = _team(team_name, parallel)
        with team.create_plant() as plant:
            plant.configure()
            plant.activate()
            navigation = team.navigation()
            group, formation = group_metrics(team, navigation)
            loop = ControlLoop(
                plant, navigation, team.locomotion(), rates=team.rates, observers=[group, formation]
            )
            loop.run(duration_s=seconds)
            ends[label] = plant.read().position_world_m[:, :2].copy()
            summary = group.summary()
            summary.pop("robots", None)
            figures[label] = {
                **{key: value for key, value in summary.items() if isinstance(value, (int, float))},
                **{
                    key: value
                    for key, value in formation.summary().items()
                    if isinstance(value, (int, float))
                },
                "model_rebuilds": plant.model_rebuilds,  # type: ignore[attr-defined]
            }
    apart_m = np.linalg.norm(ends["split"] - ends["single_model"], axis=1)
    figures["difference"] = {
        key: round(figures["split"][key] - value, 6)
        for key, value in figures["single_model"].items()
        if key in figures["split"] and key != "model_rebuilds"
    }
    figures["end_position_apart_m"] = {
        "mean": round(float(apart_m.mean()), 6),
        "max": round(float(apart_m.max()), 6),
    }
    return {"simulated_s": seconds, **figures}


def run_case(
    name: str, team_name: str, seconds: float, repeats: int, drift_seconds: float, target: float
) -> None:
    """Measure one character team and print its JSON lines."""
    try:
        teams = {"split": _team(team_name, "auto"), "single_model": _team(team_name, 1)}
    except Exception as err:  # the other character may not assemble yet
        print(json.dumps({"case": f"{name}_loop", "team": team_name, "error": repr(err)}))
        return
    machine = describe_machine()
    runs: dict[str, list[dict[str, Any]]] = {"split": [], "single_model": []}
    for _ in range(repeats):
        for label, team in teams.items():
            runs[label].append(_run_loop(team, seconds, record=False)[0])
    best = {label: min(figures, key=lambda f: f["wall_s"]) for label, figures in runs.items()}
    load = [round(value, 2) for value in os.getloadavg()]
    replays = {label: _run_loop(team, seconds, record=True)[1] for label, team in teams.items()}
    physics = measure_physics(replays["single_model"])
    print(
        json.dumps(
            {
                "case": f"{name}_physics",
                "team": team_name,
                **physics,
                "load_average": load,
                "machine": machine,
            }
        )
    )
    if not replays["split"]["rebuilt"] and len(replays["split"]["models"]) > 1:
        split_physics = measure_physics(replays["split"])
        split_physics["ratio_vs_single_model"] = round(
            split_physics["real_time_factor"] / physics["real_time_factor"], 3
        )
        print(
            json.dumps(
                {
                    "case": f"{name}_physics_split",
                    "team": team_name,
                    **split_physics,
                    "load_average": load,
                    "machine": machine,
                }
            )
        )
    loop, single = best["split"], best["single_model"]
    print(
        json.dumps(
            {
                "case": f"{name}_loop",
                "team": team_name,
                "n_robots": teams["split"].spec.n_robots,
                **loop,
                "real_time_factors": [f["real_time_factor"] for f in runs["split"]],
                "single_model_real_time_factor": single["real_time_factor"],
                "single_model_real_time_factors": [
                    f["real_time_factor"] for f in runs["single_model"]
                ],
                "single_model_physics_wall_s": single["physics_wall_s"],
                "single_model_other_us_per_tick": single["other_us_per_tick"],
                "ratio_vs_single_model": round(
                    loop["real_time_factor"] / single["real_time_factor"], 3
                ),
                "target_real_time_factor": target,
                "loop_share_of_physics": round(
                    single["real_time_factor"] / physics["real_time_factor"], 3
                ),
                "repeats": repeats,
                "load_average": load,
                "machine": machine,
            }
        )
    )
    if drift_seconds > 0:
        drift = measure_drift(team_name, drift_seconds)
        print(
            json.dumps(
                {
                    "case": f"{name}_drift",
                    "team": team_name,
                    **drift,
                    "load_average": [round(value, 2) for value in os.getloadavg()],
                }
            )
        )


def main() -> None:
    """Parse arguments and run the cases."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="plant time per timed run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per variant")
    parser.add_argument(
        "--drift-seconds", type=float, default=10.0, help="plant time of the drift runs (0: none)"
    )
    parser.add_argument(
        "--cases", nargs="+", default=["hoppers", "bicycles"], choices=["hoppers", "bicycles"]
    )
    args = parser.parse_args()
    if "hoppers" in args.cases:
        run_case("hoppers", "hopper_herd", args.seconds, args.repeats, args.drift_seconds, 3.0)
    if "bicycles" in args.cases:
        # The bicycle part: the peloton team (6 riders).
        run_case("bicycles", "peloton", args.seconds, args.repeats, args.drift_seconds, 20.0)


if __name__ == "__main__":
    main()
