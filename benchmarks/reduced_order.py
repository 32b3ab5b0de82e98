"""Reduced-order plant plus the control loop, 100 → 100,000 robots at 100 Hz.

Prints one JSON object per line per measured case:

* ``loop``: the whole loop body (read, navigation at 10 Hz, locomotion, safety filter,
  write, plant advance with one 10 ms physics step, contact detection), free-running;
* ``plant``: read + write + advance alone;
* ``plant_vs_python``: the vectorised plant against a per-robot Python loop of the same
  unicycle update run in this process (``ratio`` = vectorised speed / loop speed), for the
  sizes where the Python loop finishes in reasonable time.

Run: ``python benchmarks/reduced_order.py [--sizes 100 1000 10000 100000] [--seconds 2]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine

from herdsman.controller.hal import (
    CommandMode,
    JointCommands,
    MobilityLimits,
    Plant,
    PlantSetup,
    PlantSpec,
    RobotSpec,
    create_plant,
)
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.navigation.controller import (
    NavigationController,
    NavigationParameters,
)
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.terms import NavigationTerm
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime import ControlLoop, LoopRates

CONTROL_HZ = 100.0
NAVIGATION_HZ = 10.0
SPACING_M = 2.0
HALF_WIDTH_M = 25.0


def _robot(index: int) -> RobotSpec:
    return RobotSpec(
        name=f"r{index}",
        robot_type="diff_drive",
        model="diff_drive",
        group="bench",
        backend="sim",
        radius_m=0.3,
        limits=MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=1.5, max_turn_rate_rad_s=2.5),
        wheel_radius_m=0.1,
        track_width_m=0.4,
        motor_time_constant_s=0.05,
        mass_kg=10.0,
        drive_effort_limit=4.0,
    )


def _scene(n: int) -> tuple[CatmullRomPath, np.ndarray, np.ndarray]:
    """A circular course long enough to hold n robots in lanes SPACING_M apart."""
    lanes = int(2 * (HALF_WIDTH_M - 1.0) // SPACING_M) + 1
    rows = math.ceil(n / lanes)
    radius_m = max(60.0, rows * SPACING_M / (2 * math.pi))
    angles = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
    path = CatmullRomPath(
        np.stack([radius_m * np.cos(angles), radius_m * np.sin(angles)], axis=1),
        closed=True,
        half_width_m=HALF_WIDTH_M,
    )
    k = np.arange(n)
    row, lane = np.divmod(k, lanes)
    s = path.wrap_s(row * SPACING_M)
    centre = path.point_at(s)
    tangent = path.tangent_at(s)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    lateral = (lane - (lanes - 1) / 2) * SPACING_M
    position = np.zeros((n, 3))
    position[:, :2] = centre[:, :2] + normal * lateral[:, None]
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
    return path, position, yaw


def build_scene(
    n: int,
    *,
    control_hz: float = CONTROL_HZ,
    terms: Sequence[NavigationTerm] = (),
) -> tuple[PlantSpec, Plant, NavigationController, LocomotionController]:
    """n diff-drive robots in lanes on a circular course: active plant and controllers."""
    spec = build_spec([_robot(i) for i in range(n)])
    path, position, yaw = _scene(n)
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=yaw,
        seed=1,
        physics_step_s=1.0 / control_hz,
    )
    plant = create_plant("sim", spec, setup)
    plant.configure()
    plant.activate()
    navigation = NavigationController(
        path,
        max_speed_m_s=spec.max_speed_m_s,
        max_accel_m_s2=spec.max_accel_m_s2,
        max_turn_rate_rad_s=spec.max_turn_rate_rad_s,
        parameters=NavigationParameters(nominal_speed_m_s=1.2, lookahead_s=2.0, edge_margin_m=1.0),
        terms=terms,
    )
    locomotion = LocomotionController(spec, heading_gain_per_s=2.0)
    return spec, plant, navigation, locomotion


def _cycles_for(n: int, seconds: float) -> int:
    # Enough cycles to cover about `seconds` of wall time at the expected speed.
    return max(20, min(2000, int(seconds * 2e6 / max(n, 1))))


def bench_loop(n: int, seconds: float, machine: dict) -> dict:
    _, plant, navigation, locomotion = build_scene(n)
    with plant:
        loop = ControlLoop(
            plant,
            navigation,
            locomotion,
            rates=LoopRates(navigation_hz=NAVIGATION_HZ, control_hz=CONTROL_HZ),
        )
        loop.run(duration_s=10 / CONTROL_HZ)  # warm up caches and trees
        cycles = _cycles_for(n, seconds)
        result = loop.run(duration_s=cycles / CONTROL_HZ)
    per_cycle_s = result.wall_time_s / result.cycles
    return {
        "name": "reduced_order.loop",
        "n_robots": n,
        "rate_hz": CONTROL_HZ,
        "navigation_hz": NAVIGATION_HZ,
        "cycles": result.cycles,
        "cycle_ms": round(per_cycle_s * 1e3, 4),
        "cycle_p95_ms": round(float(np.percentile(result.status.compute_s, 95)) * 1e3, 4),
        "robot_steps_per_s": round(n / per_cycle_s),
        "real_time_factor": round(result.real_time_factor, 3),
        "machine": machine,
    }


def bench_plant(n: int, seconds: float, machine: dict) -> dict:
    spec, plant, _, _ = build_scene(n)
    commands = JointCommands(
        np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8),
        np.tile([8.0, 10.0], n).astype(np.float64),
    )
    period_s = 1.0 / CONTROL_HZ
    cycles = _cycles_for(n, seconds) * 2
    with plant:
        t = plant.read().time_s
        start = time.perf_counter()
        for _ in range(cycles):
            plant.read()
            plant.write(commands)
            t += period_s
            plant.advance(t)
        elapsed = time.perf_counter() - start
    per_cycle_s = elapsed / cycles
    return {
        "name": "reduced_order.plant",
        "n_robots": n,
        "rate_hz": CONTROL_HZ,
        "cycles": cycles,
        "cycle_ms": round(per_cycle_s * 1e3, 4),
        "robot_steps_per_s": round(n / per_cycle_s),
        "real_time_factor": round(period_s / per_cycle_s, 3),
        "machine": machine,
    }


def _python_unicycle_step(state: list[list[float]], wheels: list[tuple[float, float]], dt: float):
    """Per-robot reference of the same update: lag, limits, unicycle integration."""
    radius, track, lag, vmax, amax, wmax = 0.1, 0.4, 0.05, 2.0, 1.5, 2.5
    alpha = 1.0 - math.exp(-dt / lag)
    for robot, (goal_left, goal_right) in zip(state, wheels, strict=True):
        x, y, yaw, _, _, v = robot
        v_goal = radius * (goal_left + goal_right) / 2
        w_goal = radius * (goal_right - goal_left) / track
        v_goal = max(-vmax, min(vmax, v_goal))
        w_goal = max(-wmax, min(wmax, w_goal))
        v_lag = v + alpha * (v_goal - v)
        v_new = max(v - amax * dt, min(v + amax * dt, v_lag))
        w_new = w_goal
        heading = yaw + w_new * dt / 2
        robot[0] = x + v_new * math.cos(heading) * dt
        robot[1] = y + v_new * math.sin(heading) * dt
        robot[2] = (yaw + w_new * dt + math.pi) % (2 * math.pi) - math.pi
        robot[3] = (v_new - w_new * track / 2) / radius
        robot[4] = (v_new + w_new * track / 2) / radius
        robot[5] = v_new


def bench_plant_vs_python(n: int, seconds: float, machine: dict) -> dict:
    vectorised = bench_plant(n, seconds / 2, machine)
    state = [[0.0, float(i), 0.0, 0.0, 0.0, 0.0] for i in range(n)]
    wheels = [(8.0, 10.0)] * n
    cycles = max(5, min(200, int(seconds * 2e5 / n)))
    start = time.perf_counter()
    for _ in range(cycles):
        _python_unicycle_step(state, wheels, 1.0 / CONTROL_HZ)
    python_rate = n * cycles / (time.perf_counter() - start)
    return {
        "name": "reduced_order.plant_vs_python_loop",
        "n_robots": n,
        "rate_hz": CONTROL_HZ,
        "ratio": round(vectorised["robot_steps_per_s"] / python_rate, 2),
        "vectorised_robot_steps_per_s": vectorised["robot_steps_per_s"],
        "python_loop_robot_steps_per_s": round(python_rate),
        "note": "python loop integrates only (no read/write/filter/contacts): the ratio is a floor",
        "machine": machine,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10_000, 100_000])
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per case")
    args = parser.parse_args()
    machine = describe_machine()
    for n in args.sizes:
        print(json.dumps(bench_loop(n, args.seconds, machine)), flush=True)
        print(json.dumps(bench_plant(n, args.seconds, machine)), flush=True)
        if n <= 10_000:
            print(json.dumps(bench_plant_vs_python(n, args.seconds, machine)), flush=True)


if __name__ == "__main__":
    main()
