"""How fast a lost transport becomes a fault, and how fast control comes back.

For each bus family, over several repetitions, under a running team:

* ``detect``: from the transport killed (device silent) to the robot marked FAULT;
* ``recover``: from the transport restored to control back: the plant's own reconnect
  (exponential back-off), ``clear_fault`` as soon as the bus is connected, and the first
  reading with the robot OK and its wheels turning at least half the commanded speed.

Cases:

* ``dynamixel_tcp_sigkill``: the shipped Dynamixel team against an emulator in a child
  process over TCP (the way ``herdsman emulate`` serves one), killed with SIGKILL and
  started again on the same port. Wall-clock time (the served chain runs on wall time).
* ``canopen_send_error``, ``canopen_bus_off``, ``canopen_shutdown``, ``odrive_error``,
  ``modbus_tcp_server_stopped``: the shipped mixed-bus team under ``--emulate`` (the Modbus
  bus on TCP), one bus's transport killed as in ``tests/drivers/transport_faults.py`` (CAN
  faults on a switched virtual bus: this kernel has no CAN). Emulated plant time (``_ms``)
  and the wall time it took (``_wall_ms``).

Every line is JSON with ``name``, the figures as ``{"min", "median", "max"}`` in ms, the
reconnect attempts seen, and ``machine``. After these cases the telemetry-loss cases of
``benchmarks/telemetry_loss.py`` run, if that file exists (a note line says when not).

Run: ``python benchmarks/faults.py [--repetitions 5] [--cases NAME …]`` (about a minute).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import statistics
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from machine import describe_machine

from herdsman.config import shipped_teams, team_from_dict
from herdsman.controller.hal.types import CommandMode, Health, JointCommands, PlantState
from herdsman.drivers.errors import DriverError
from herdsman.drivers.hardware_plant import HardwarePlant
from herdsman.service.assembly import assemble
from herdsman.sim_backend.devices.dynamixel import EmulatorProcess
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.transport_faults import (
    Switch,
    flaky_can,
    kill_canopen,
    kill_modbus,
    kill_odrive,
)

WHEEL_RAD_S = 3.0
# Give up on one wait after this much plant time, or this much wall time.
_LIMIT_S = 15.0
_WALL_LIMIT_S = 60.0

Plant = HardwarePlant  # the emulated plant is one too
Kill = Callable[[EmulatedHardwarePlant, Switch], Callable[[], None]]

MIXED_CASES: dict[str, tuple[str, Kill]] = {
    "canopen_send_error": ("canopen", lambda _p, s: kill_canopen("error", s)),
    "canopen_bus_off": ("canopen", lambda _p, s: kill_canopen("bus_off", s)),
    "canopen_shutdown": ("canopen", lambda _p, s: kill_canopen("shutdown", s)),
    "odrive_error": ("odrive", lambda p, _s: kill_odrive(p)),
    "modbus_tcp_server_stopped": ("rs485", lambda p, _s: kill_modbus(p)),
}
_MIXED_BUSES = ("servos", "canopen", "odrive", "rs485")  # robot k is on bus k


def _forward(plant: Plant) -> JointCommands:
    n = plant.spec.n_joints
    return JointCommands(
        mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=np.full(n, WHEEL_RAD_S)
    )


def _cycle_until(plant: Plant, done: Callable[[PlantState], bool], period_s: float) -> PlantState:
    """Read, write, advance until ``done``; the state that satisfied it."""
    state = plant.read()
    start_s, wall_deadline = state.time_s, time.monotonic() + _WALL_LIMIT_S
    while not done(state):
        if state.time_s - start_s > _LIMIT_S or time.monotonic() > wall_deadline:
            raise RuntimeError(f"not reached in time: {list(state.health_reason)}")
        plant.write(_forward(plant))
        plant.advance(state.time_s + period_s)
        state = plant.read()
    return state


def _controlled(plant: Plant, robots: list[int]) -> Callable[[PlantState], bool]:
    """Done when every one of ``robots`` is OK and turning its wheels."""
    index = plant.spec.joint_robot_index
    joints = np.flatnonzero(np.isin(index, robots))

    def done(state: PlantState) -> bool:
        healthy = all(state.health[r] == Health.OK for r in robots)
        turning = np.abs(state.joint_velocity[joints]) > 0.5 * WHEEL_RAD_S
        return healthy and bool(turning.all())

    return done


def _recover(plant: Plant, bus: str, robots: list[int], period_s: float) -> PlantState:
    """Wait for the reconnect, re-arm the robots, wait for control."""
    _cycle_until(plant, lambda _s: plant.bus_status()[bus].connected, period_s)
    pending = list(robots)

    def rearmed(state: PlantState) -> bool:
        for robot in list(pending):
            try:
                plant.clear_fault(robot)
                pending.remove(robot)
            except DriverError:
                pass  # devices not ready yet: again next cycle
        return not pending and _controlled(plant, robots)(state)

    return _cycle_until(plant, rearmed, period_s)


def _summary(values: list[float]) -> dict[str, float]:
    return {
        "min": round(min(values), 2),
        "median": round(statistics.median(values), 2),
        "max": round(max(values), 2),
    }


def _mixed_team() -> Any:
    path = shipped_teams()["mixed_buses"]
    data = tomllib.loads(Path(path).read_text())
    for table in data["buses"]:
        if table["name"] == "rs485":
            table["protocol"] = "modbus_tcp"  # a stopped server closes the connection
            table["port"] = "127.0.0.1:15020"
    return assemble(team_from_dict(data, source_path=path)).emulated()


def mixed_case(name: str, repetitions: int) -> dict[str, Any]:
    """One family of the mixed emulated team: kill, detect, restore, recover, repeated."""
    bus, kill = MIXED_CASES[name]
    robot = _MIXED_BUSES.index(bus)
    period_s = 0.01
    figures: dict[str, list[float]] = {k: [] for k in ("detect", "recover")}
    walls: dict[str, list[float]] = {k: [] for k in ("detect", "recover")}
    attempts: list[int] = []
    with flaky_can() as switch:
        team = _mixed_team()
        plant = team.create_plant()
        assert isinstance(plant, EmulatedHardwarePlant)
        with plant:
            plant.configure()
            plant.activate()
            state = _cycle_until(plant, _controlled(plant, [0, 1, 2, 3]), period_s)
            for _ in range(repetitions):
                wall = time.perf_counter()
                restore = kill(plant, switch)
                faulted = _cycle_until(plant, lambda s: s.health[robot] == Health.FAULT, period_s)
                figures["detect"].append(1000.0 * (faulted.time_s - state.time_s))
                walls["detect"].append(1000.0 * (time.perf_counter() - wall))
                held_until_s = faulted.time_s + 0.2
                down = _cycle_until(plant, lambda s, t=held_until_s: s.time_s > t, period_s)
                attempts.append(plant.bus_status()[bus].reconnect_attempts)
                restore()
                wall = time.perf_counter()
                state = _recover(plant, bus, [robot], period_s)
                figures["recover"].append(1000.0 * (state.time_s - down.time_s))
                walls["recover"].append(1000.0 * (time.perf_counter() - wall))
                attempts[-1] = plant.bus_status()[bus].reconnect_attempts
    return {
        "name": name,
        "clock": "emulated plant time",
        "repetitions": repetitions,
        "detect_ms": _summary(figures["detect"]),
        "recover_ms": _summary(figures["recover"]),
        "detect_wall_ms": _summary(walls["detect"]),
        "recover_wall_ms": _summary(walls["recover"]),
        "reconnect_attempts": attempts,
    }


def dynamixel_case(repetitions: int) -> dict[str, Any]:
    """The shipped Dynamixel team on an emulator process killed and restarted."""
    path = shipped_teams()["turtles_dynamixel"]
    data = tomllib.loads(Path(path).read_text())
    period_s = 0.02
    detect: list[float] = []
    recover: list[float] = []
    attempts: list[int] = []
    emulator = EmulatorProcess(ids=range(1, 7), model="XL430-W250", transport="tcp")
    try:
        url = emulator.start()
        data["buses"][0]["port"] = url
        port = int(url.rsplit(":", 1)[1])
        team = assemble(team_from_dict(data, source_path=path))
        plant = team.create_plant()
        assert isinstance(plant, HardwarePlant)
        robots = list(range(plant.spec.n_robots))
        with plant:
            plant.configure()
            plant.activate()
            _cycle_until(plant, _controlled(plant, robots), period_s)
            for _ in range(repetitions):
                pid = emulator.pid
                assert pid is not None
                wall = time.perf_counter()
                os.kill(pid, signal.SIGKILL)
                _cycle_until(plant, lambda s: bool(np.all(s.health == Health.FAULT)), period_s)
                detect.append(1000.0 * (time.perf_counter() - wall))
                emulator.stop()
                emulator = EmulatorProcess(
                    ids=range(1, 7), model="XL430-W250", transport="tcp", tcp_port=port
                )
                emulator.start()  # its start-up is not part of the figure
                wall = time.perf_counter()
                _recover(plant, "chain", robots, period_s)
                recover.append(1000.0 * (time.perf_counter() - wall))
                attempts.append(plant.bus_status()["chain"].reconnect_attempts)
    finally:
        emulator.stop()
    return {
        "name": "dynamixel_tcp_sigkill",
        "clock": "wall time",
        "repetitions": repetitions,
        "detect_ms": _summary(detect),
        "recover_ms": _summary(recover),
        "reconnect_attempts": attempts,
    }


def telemetry_loss_cases() -> None:
    """The telemetry-loss cases of ``benchmarks/telemetry_loss.py``, when that file exists."""
    try:
        from benchmarks.telemetry_loss import main as telemetry_main
    except ImportError:
        note = "benchmarks/telemetry_loss.py not found: telemetry-loss cases skipped"
        print(json.dumps({"name": "telemetry_loss", "note": note}), flush=True)
        return
    argv = sys.argv
    sys.argv = [str(Path(__file__).with_name("telemetry_loss.py"))]
    try:
        telemetry_main()
    finally:
        sys.argv = argv


def main() -> None:
    """Run the cases and print one JSON line each."""
    names = ["dynamixel_tcp_sigkill", *MIXED_CASES]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repetitions", type=int, default=5)
    parser.add_argument("--cases", nargs="+", choices=names, default=names)
    parser.add_argument("--no-telemetry", action="store_true", help="skip telemetry_loss.py")
    args = parser.parse_args()
    # pymodbus narrates every frame of a reconnect at its debug level.
    logging.getLogger("pymodbus").setLevel(logging.ERROR)
    machine = describe_machine()
    for name in args.cases:
        if name == "dynamixel_tcp_sigkill":
            # Each repetition restarts a Python child process: fewer of them.
            row = dynamixel_case(max(1, min(args.repetitions, 3)))
        else:
            row = mixed_case(name, args.repetitions)
        print(json.dumps(row | {"machine": machine}), flush=True)
    if not args.no_telemetry:
        telemetry_loss_cases()


if __name__ == "__main__":
    main()
