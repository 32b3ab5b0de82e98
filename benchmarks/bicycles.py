"""Real-time factor of 6 bicyclists on the MuJoCo plant, navigation and control included.

The shipped ``peloton`` team (3 human and 3 alien riders, 1 kHz physics, control at 100 Hz,
herding navigation at 10 Hz) riding its course under
:class:`herdsman.controller.locomotion.bicycle.BicycleLocomotion`, free-running. Prints one JSON
object per line per case, each with the machine:

* ``bicycles_loop``: the team as shipped (the plant's own settings for a model with
  equality constraints: Newton without constraint islands and without warm start, and
  semi-implicit Euler with explicit damping, which the bicycle character allows);
* ``bicycles_loop_islands``: the same with the settings the plant used before, set on the
  compiled model before the run (constraint islands and the solver's warm start on,
  ``implicitfast``): the A/B of those settings in one process;
* ``bicycles_loop_2ms`` / ``bicycles_loop_2ms_islands``: the same with a 2 ms physics
  step (the plant's longest).

The baseline is measured inside the same loop: ``advance_real_time_factor`` is simulated
seconds over the wall time spent in ``plant.advance`` alone (the MuJoCo steps and the
plant's per-step checks), i.e. what the riders' physics allows with no control at all.
(Stepping the model without control is no baseline for a bicycle: it falls over, and a
fallen rider's contacts change the cost.)

Each case runs ``--repeats`` times; its line gives the best ``real_time_factor`` (simulated /
wall seconds: the run least disturbed by other work on the machine), every run's figure in
``real_time_factor_runs``, and for the best loop run where the wall time
went (``share``: plant advance, read, write, locomotion, navigation), measured in this
process against the same loop, so the ratios hold on a loaded machine even when the
absolute figures do not. Target: ≥ 20× real time at 1 kHz physics.

Run: ``python benchmarks/bicycles.py [--seconds 10] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import mujoco
from machine import describe_machine

from herdsman.config.loader import load_team
from herdsman.controller.hal.types import Health, JointCommands
from herdsman.controller.locomotion.bicycle import BicycleLocomotion
from herdsman.service.assembly import Team, assemble

TEAM_FILE = Path(__file__).resolve().parent.parent / "config" / "teams" / "peloton.toml"
TARGET_REAL_TIME_FACTOR = 20.0
WARM_UP_S = 1.0


def use_islands(model: mujoco.MjModel) -> None:
    """The plant's earlier settings: constraint islands, warm start, ``implicitfast``."""
    model.opt.disableflags &= ~int(
        mujoco.mjtDisableBit.mjDSBL_ISLAND
        | mujoco.mjtDisableBit.mjDSBL_WARMSTART
        | mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    )
    model.opt.integrator = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)


def ride(team: Team, seconds: float, *, islands: bool) -> dict[str, Any]:
    """Ride ``seconds`` of plant time after a warm-up; time every part of the loop."""
    spent = dict.fromkeys(("advance", "read", "write", "locomotion", "navigation"), 0.0)
    with team.create_plant() as plant:
        plant.configure()
        if islands:
            use_islands(plant.model)  # type: ignore[attr-defined]
        plant.activate()
        navigation = team.navigation()
        locomotion = BicycleLocomotion(team.spec)
        control_hz = team.rates.control_hz
        every = round(control_hz / team.rates.navigation_hz)
        state = plant.read()
        desired = navigation.update(state, period_s=every / control_hz)  # compiles kernels
        warm_ticks = round(WARM_UP_S * control_hz)
        ticks = round(seconds * control_hz)
        start = 0.0
        for tick in range(warm_ticks + ticks):
            if tick == warm_ticks:
                spent = dict.fromkeys(spent, 0.0)
                start = time.perf_counter()
            t0 = time.perf_counter()
            state = plant.read()
            t1 = time.perf_counter()
            if tick % every == 0:
                desired = navigation.update(state, period_s=every / control_hz)
            t2 = time.perf_counter()
            commands = JointCommands.disabled(team.spec)
            locomotion.write(state, desired, commands)
            t3 = time.perf_counter()
            plant.write(commands)
            t4 = time.perf_counter()
            plant.advance((tick + 1) / control_hz)
            t5 = time.perf_counter()
            spent["read"] += t1 - t0
            spent["navigation"] += t2 - t1
            spent["locomotion"] += t3 - t2
            spent["write"] += t4 - t3
            spent["advance"] += t5 - t4
        wall_s = time.perf_counter() - start
        final = plant.read()
        physics_step_s = float(plant.model.opt.timestep)  # type: ignore[attr-defined]
    return {
        "simulated_s": seconds,
        "wall_s": round(wall_s, 3),
        "real_time_factor": round(seconds / wall_s, 2),
        "target_real_time_factor": TARGET_REAL_TIME_FACTOR,
        "physics_step_s": physics_step_s,
        "control_hz": control_hz,
        "n_robots": team.spec.n_robots,
        "robots_faulted": int((final.health != Health.OK).sum()),
        "advance_real_time_factor": round(seconds / spent["advance"], 2),
        "share": {key: round(value / wall_s, 3) for key, value in spent.items()},
    }


def best_of(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the highest real-time factor, with every run's factor added."""
    best = dict(max(runs, key=lambda run: float(run["real_time_factor"])))
    best["real_time_factor_runs"] = [run["real_time_factor"] for run in runs]
    return best


def main() -> None:
    """Parse arguments and print one JSON line per case."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="plant time per case")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (best counts)")
    args = parser.parse_args()
    team = assemble(load_team(TEAM_FILE))
    two_ms = dataclasses.replace(team, setup=dataclasses.replace(team.setup, physics_step_s=0.002))
    machine = describe_machine()
    for suffix, which in (("", team), ("_2ms", two_ms)):
        for settings, islands in (("", False), ("_islands", True)):
            result = best_of(
                [ride(which, args.seconds, islands=islands) for _ in range(args.repeats)]
            )
            case = f"bicycles_loop{suffix}{settings}"
            print(json.dumps({"case": case, "team": "peloton", **result, "machine": machine}))


if __name__ == "__main__":
    main()
