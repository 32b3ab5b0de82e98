"""Real-time factor of the paper's characters on the MuJoCo plant, including navigation.

Prints one JSON object per line per measured case, with the machine:

* ``hoppers_loop``: the shipped ``hopper_herd`` team (105 hoppers, 1 kHz physics, control
  at 500 Hz, navigation at 10 Hz) through :class:`herdsman.controller.runtime.loop.ControlLoop`
  without telemetry or metrics: read, navigation, hopper locomotion with the joint PD,
  safety filter, write, two physics steps per tick. ``physics_wall_s`` is the part of the
  wall time spent inside MuJoCo's step (the plant's own count), ``other_wall_s`` the rest:
  the controllers, the plant's reads, writes and checks, and the loop.
* ``hoppers_physics``: the physics alone on the same trajectory: the model is put back in
  the state the timed loop started from and stepped with the controls the loop sent, tick
  by tick (``data.ctrl[:] = …`` + ``mj_step(nstep)``); ``loop_share_of_physics`` = loop
  RTF / physics RTF. The controls come from a second, untimed run of the same team (runs
  are deterministic under the team's seed), so the timed loop has no observer at all.
  Applied forces are replayed as they stood at the start (none in the shipped teams).
* ``bicycles_loop`` / ``bicycles_physics``: the same for the 6-bicyclist ``peloton`` team,
  when that team assembles.

Targets: 105 hoppers ≥ 3× real time, 6 bicyclists ≥ 20× real time, on 2 cores.
Other processes on the machine slow both cases alike: compare the two, or runs made with
the machine otherwise idle.

Run: ``python benchmarks/characters.py [--seconds 5] [--cases hoppers bicycles]``
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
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

TEAMS = Path(__file__).resolve().parent.parent / "config" / "teams"


def _team(name: str) -> Team:
    return assemble(load_team(TEAMS / f"{name}.toml"))


_STATE = int(mujoco.mjtState.mjSTATE_INTEGRATION)


class _ControlRecorder:
    """Observer: the controls the plant is about to step with, every tick."""

    def __init__(self, plant: Any) -> None:
        self._data = plant.data
        self.controls: list[np.ndarray] = []

    def on_cycle(self, record: CycleRecord) -> None:
        del record  # called after write, before advance: data holds what will be stepped
        self.controls.append(self._data.ctrl.copy())


def _run_loop(
    team: Team, seconds: float, *, record: bool
) -> tuple[dict[str, Any], dict[str, Any]]:
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        navigation = team.navigation()
        # Compile (or load) the numba kernels before timing, as `herdsman run` does.
        navigation.update(plant.read(), period_s=team.rates.navigation_period_s)
        recorder = _ControlRecorder(plant)
        loop = ControlLoop(
            plant,
            navigation,
            team.locomotion(),
            rates=team.rates,
            observers=[recorder] if record else [],
        )
        warm = loop.run(duration_s=0.2)
        del warm
        model, data = plant.model, plant.data  # type: ignore[attr-defined]
        start_state = np.empty(mujoco.mj_stateSize(model, _STATE))
        mujoco.mj_getState(model, data, start_state, _STATE)
        recorder.controls.clear()
        physics_before_s = plant.physics_wall_s  # type: ignore[attr-defined]
        start = time.perf_counter()
        result = loop.run(duration_s=seconds)
        wall_s = time.perf_counter() - start
        physics_s = plant.physics_wall_s - physics_before_s  # type: ignore[attr-defined]
        faulted = int((plant.read().health != 0).sum())
        replay = {
            "model": copy.deepcopy(model),
            "start_state": start_state,
            "controls": recorder.controls,
            "steps_per_tick": round(team.rates.control_period_s / model.opt.timestep),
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
    }
    return figures, replay


def measure_loop(team: Team, seconds: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The whole control loop, free-running, for ``seconds`` of plant time.

    The timed run has no observer. A second, untimed run of the same (deterministic) team
    records the controls it sends, for :func:`measure_physics` to replay.

    Returns:
        The timed run's figures, and the replay (start state, controls, steps per tick).
    """
    figures, _ = _run_loop(team, seconds, record=False)
    _, replay = _run_loop(team, seconds, record=True)
    return figures, replay


def measure_physics(replay: dict[str, Any]) -> dict[str, Any]:
    """The physics alone, replaying the timed loop's controls from its start state.

    The replay runs twice on the same data and the second pass is timed, so that neither
    pass pays for first-touch memory and cold caches alone.
    """
    model = replay["model"]
    data = mujoco.MjData(model)
    steps = int(replay["steps_per_tick"])
    controls = replay["controls"]
    wall_s = 0.0
    for _ in range(2):
        mujoco.mj_setState(model, data, replay["start_state"], _STATE)
        start = time.perf_counter()
        for row in controls:
            data.ctrl[:] = row
            mujoco.mj_step(model, data, nstep=steps)
        wall_s = time.perf_counter() - start
    simulated_s = len(controls) * steps * model.opt.timestep
    return {
        "simulated_s": round(simulated_s, 6),
        "wall_s": round(wall_s, 3),
        "real_time_factor": round(simulated_s / wall_s, 3),
        "physics_step_s": model.opt.timestep,
        "integrator": mujoco.mjtIntegrator(model.opt.integrator).name,
        "nv": model.nv,
        "ngeom": model.ngeom,
    }


def run_case(name: str, team_name: str, seconds: float, target: float) -> None:
    """Measure one character team and print its two JSON lines."""
    try:
        team = _team(team_name)
    except Exception as err:  # the other character may not assemble yet
        print(json.dumps({"case": f"{name}_loop", "team": team_name, "error": repr(err)}))
        return
    machine = describe_machine()
    loop, replay = measure_loop(team, seconds)
    physics = measure_physics(replay)
    print(json.dumps({"case": f"{name}_physics", "team": team_name, **physics, "machine": machine}))
    print(
        json.dumps(
            {
                "case": f"{name}_loop",
                "team": team_name,
                "n_robots": team.spec.n_robots,
                **loop,
                "target_real_time_factor": target,
                "loop_share_of_physics": round(
                    loop["real_time_factor"] / physics["real_time_factor"], 3
                ),
                "machine": machine,
            }
        )
    )


def main() -> None:
    """Parse arguments and run the cases."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="plant time per case")
    parser.add_argument(
        "--cases", nargs="+", default=["hoppers", "bicycles"], choices=["hoppers", "bicycles"]
    )
    args = parser.parse_args()
    if "hoppers" in args.cases:
        run_case("hoppers", "hopper_herd", args.seconds, target=3.0)
    if "bicycles" in args.cases:
        # The bicycle part: the peloton team (6 riders).
        run_case("bicycles", "peloton", args.seconds, target=20.0)


if __name__ == "__main__":
    main()
