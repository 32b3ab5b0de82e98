"""The served team: loop jitter under API load, emergency-stop latency, API throughput.

``herdsman serve TEAM --emulate`` as it runs: a :class:`ServiceSession` on the team's
emulated devices (the real drivers on top), its API on a real uvicorn server on a free
loopback port in this process, started as ``service/serve.py`` does. The load comes from
a child process (so its Python work does not share this process's interpreter lock, as an
operator's browser or script would not): HTTP client threads, each on one keep-alive
connection, asking ``GET /api/status`` and ``GET /api/state`` in turn as fast as the
answers come, and WebSocket clients on ``/api/stream`` (the ``websockets`` package).

Lines (JSON), after a first one with the machine:

* ``service.jitter``: the loop's period p50 / p99 / max, compute p99, overruns and missed
  cycles (``session.timing_summary()`` over the measured window, the team armed and
  driving) at 100 Hz and at 1 kHz control rate (the team file with ``rates.control_hz``
  changed, validated like the file), with no load, HTTP load, WebSocket load and both;
  ``ratio`` is the period p99 over the same rate's unloaded p99 in this run (the baseline,
  measured first); ``http_rps`` and ``ws_messages_per_s`` what the clients got meanwhile.
* ``service.estop``: per team (``turtles_dynamixel``, ``canopen_pair``; their own rates),
  over ``--trials`` stops of the armed, driving team: from the moment the client sends
  ``POST /api/emergency-stop`` to the moment every emulated device is in its safe state
  (servo torque off; CiA 402 drive out of OPERATION ENABLED and QUICK STOP ACTIVE), taken
  on the emulators' side right after the frame that made the last device safe, p50 / p99 /
  max; ``response_ms`` until the answer arrived; ``target_ms`` one control period plus one
  bus cycle (the protocol arithmetic of the frames one cycle puts on the wire: Dynamixel
  SYNC_WRITE + FAST_SYNC_READ with the servos' Return Delay Time, ``benchmarks/dynamixel.py``;
  CANopen SYNC + one RPDO and two TPDOs per drive, worst-case bit stuffing,
  ``benchmarks/bus_canopen.py``) and ``ratio`` = p99 / target. With no load and with HTTP
  load (``ratio_to_unloaded`` = p99 over the unloaded p99). Each stop lands at a random
  phase of the control period.
* ``service.throughput``: requests per second with 1, 2, 4, 8 HTTP client threads while the
  loop runs at 100 Hz, with the loop's p99 period and overruns over the same window;
  ``ratio`` = p99 over the unloaded p99 of that session, ``held_period`` = fewer than 1 % of
  the cycles overran.

Every line has ``load_average`` (1 min): on this 2-core machine other processes change the
figures. The emulated devices answer at once (no wire time), so the bus part of each cycle
is the drivers' and emulators' CPU, not the wire.

Run: ``python benchmarks/service.py [--team turtles_dynamixel] [--seconds 6] [--trials 50]
[--http-clients 4] [--ws-clients 4] [--cases jitter estop throughput]`` (about 5 minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import logging
import multiprocessing
import os
import random
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from bus_canopen import frame_bits
from dynamixel import wire_time_s as dynamixel_wire_time_s
from machine import describe_machine

from herdsman.config import load_team, shipped_teams
from herdsman.config.schema.team import validate_team
from herdsman.service.assembly import Team, assemble
from herdsman.service.operation.session import Mode, ServiceSession
from herdsman.service.operation.timing import LoopTiming, TimingSummary
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus
from herdsman.sim_backend.emulated_hardware import DynamixelEmulatedBus, EmulatedHardwarePlant
from tests.service.emulated_safety import device_states, unsafe_devices

TOKEN = "benchmark-token-0123456789"
RATES_HZ = (100.0, 1000.0)
ESTOP_TEAMS = ("turtles_dynamixel", "canopen_pair")
THROUGHPUT_CLIENTS = (1, 2, 4, 8)
SETTLE_S = 2.0  # after arming and after the load starts, before a window is measured
GATE_S = 0.5  # plant time of the dry run before each arming
HELD_OVERRUN_FRACTION = 0.01
# CANopen frames of one cycle (benchmarks/bus_canopen.py): SYNC, and per drive one RPDO
# (controlword + target) and two TPDOs (statusword + position, velocity + torque).
_SYNC_BYTES, _RPDO_BYTES, _TPDO_BYTES = 0, 6, (6, 6)
_READ_PATHS = ("/api/status", "/api/state")


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _ms(value_s: float) -> float:
    return round(value_s * 1e3, 3)


def team_at(name: str, control_hz: float | None = None) -> Team:
    """A shipped team on ``--emulate``, at ``control_hz`` if given (validated like the file)."""
    config = load_team(shipped_teams()[name])
    if control_hz is not None:
        data: dict[str, Any] = {
            field: getattr(config, field) for field in type(config).model_fields
        }
        rates = config.rates.model_dump()
        rates["control_hz"] = control_hz
        rates["physics_step_s"] = min(rates["physics_step_s"], 1.0 / control_hz)
        data["rates"] = rates
        path = config.source_path if config.source_path is not None else Path(f"<{name}>")
        config = validate_team(data, path=path, source_path=config.source_path)
    team = assemble(config)
    return team.emulated() if team.has_hardware else team


@contextlib.contextmanager
def serving(session: ServiceSession) -> Iterator[int]:
    """The session's API on uvicorn on a free loopback port, as ``herdsman serve`` starts it."""
    import uvicorn

    from herdsman.service.http.app import create_app
    from herdsman.service.http.listener import listening_socket
    from herdsman.service.http.security import AccessPolicy

    listener = listening_socket("127.0.0.1", 0)
    port = int(listener.getsockname()[1])
    app = create_app(session, AccessPolicy(token=TOKEN, host="127.0.0.1", port=port))
    server = uvicorn.Server(
        uvicorn.Config(app, log_level="warning", lifespan="off", ws_max_size=64 * 1024)
    )
    server.capture_signals = contextlib.nullcontext  # type: ignore[method-assign]
    thread = threading.Thread(
        target=server.run, kwargs={"sockets": [listener]}, name="http", daemon=True
    )
    thread.start()
    deadline = time.monotonic() + 30.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the HTTP server did not start")
        time.sleep(0.01)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(timeout=20.0)
        listener.close()


@contextlib.contextmanager
def running(team: Team, folder: Path, *, armed: bool = True) -> Iterator[ServiceSession]:
    """The team's session, started (and armed, driving), closed at the end."""
    session = ServiceSession(team, folder, gate_duration_s=GATE_S)
    session.start()
    try:
        if armed:
            session.arm(override_gate=True, operator="benchmark")
        yield session
    finally:
        session.close()


# --- the load, in a child process -------------------------------------------------------------


def _http_client(port: int, stop: Any, done_s: list[float], took_s: list[float]) -> None:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    index = 0
    try:
        while not stop.is_set():
            start = time.perf_counter()
            connection.request("GET", _READ_PATHS[index % len(_READ_PATHS)])
            answer = connection.getresponse()
            answer.read()
            end = time.perf_counter()
            if answer.status == 200:
                done_s.append(end)
                took_s.append(end - start)
            index += 1
    finally:
        connection.close()


def _ws_client(port: int, stop: Any, received_s: list[float]) -> None:
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}/api/stream", max_size=None) as websocket:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                websocket.recv(timeout=0.5)
                received_s.append(time.perf_counter())


def load_clients(
    port: int, http_clients: int, ws_clients: int, ready: Any, stop: Any, results: Any
) -> None:
    """The child process: clients until ``stop``; their completion times go to ``results``.

    ``time.perf_counter`` is the system's monotonic clock, the same in both processes.
    """
    done_s: list[float] = []
    took_s: list[float] = []
    received_s: list[float] = []
    errors: list[str] = []

    def guarded(run: Callable[[], None]) -> Callable[[], None]:
        def call() -> None:
            try:
                run()
            except Exception as err:  # reported to the parent, which prints it
                errors.append(f"{type(err).__name__}: {err}")

        return call

    threads = [
        threading.Thread(target=guarded(lambda: _http_client(port, stop, done_s, took_s)))
        for _ in range(http_clients)
    ] + [
        threading.Thread(target=guarded(lambda: _ws_client(port, stop, received_s)))
        for _ in range(ws_clients)
    ]
    for thread in threads:
        thread.start()
    ready.set()
    for thread in threads:
        thread.join()
    results.put({"done_s": done_s, "took_s": took_s, "received_s": received_s, "errors": errors})


@contextlib.contextmanager
def loaded(port: int, http_clients: int, ws_clients: int) -> Iterator[Callable[[], dict[str, Any]]]:
    """Load from a child process within the block; call the yielded function after it."""
    if http_clients == 0 and ws_clients == 0:
        yield dict
        return
    context = multiprocessing.get_context("spawn")
    ready, stop, results = context.Event(), context.Event(), context.Queue()
    child = context.Process(
        target=load_clients, args=(port, http_clients, ws_clients, ready, stop, results)
    )
    child.start()
    if not ready.wait(60.0):
        child.kill()
        raise RuntimeError("the load process did not start")
    outcome: dict[str, Any] = {}
    try:
        yield lambda: outcome
    finally:
        stop.set()
        outcome.update(results.get(timeout=60.0))
        child.join(timeout=30.0)


def _window(session: ServiceSession, seconds: float) -> tuple[TimingSummary, float, float]:
    """The loop's figures over the next ``seconds`` (a fresh timing window), start and end."""
    hz = 1.0 / session.team.rates.control_period_s
    session.timing = LoopTiming(
        session.team.rates.control_period_s, window=max(64, int(seconds * hz * 1.5))
    )
    start = time.perf_counter()
    time.sleep(seconds)
    summary = session.timing_summary()
    return summary, start, time.perf_counter()


def _timing_fields(summary: TimingSummary) -> dict[str, Any]:
    fields = {
        key: round(value, 3) if isinstance(value, float) else value
        for key, value in asdict(summary).items()
    }
    fields["overrun_fraction"] = round(summary.overruns / max(1, summary.cycles), 4)
    return fields


def _rates(outcome: dict[str, Any], start: float, end: float) -> dict[str, Any]:
    span = end - start
    done = [t for t in outcome.get("done_s", []) if start <= t <= end]
    received = [t for t in outcome.get("received_s", []) if start <= t <= end]
    took = np.asarray(outcome.get("took_s", []), dtype=float) * 1e3
    row: dict[str, Any] = {
        "http_rps": round(len(done) / span, 1),
        "ws_messages_per_s": round(len(received) / span, 1),
    }
    if took.size:
        row["http_p50_ms"] = round(float(np.percentile(took, 50)), 2)
        row["http_p99_ms"] = round(float(np.percentile(took, 99)), 2)
    if outcome.get("errors"):
        row["client_errors"] = sorted(set(outcome["errors"]))[:5]
    return row


# --- cases ------------------------------------------------------------------------------------


def jitter_case(
    name: str, seconds: float, http_clients: int, ws_clients: int
) -> list[dict[str, Any]]:
    """The loop at 100 Hz and 1 kHz, unloaded first (the baseline), then under each load."""
    rows = []
    loads = {
        "none": (0, 0),
        "http": (http_clients, 0),
        "websocket": (0, ws_clients),
        "http+websocket": (http_clients, ws_clients),
    }
    for rate_hz in RATES_HZ:
        with (
            tempfile.TemporaryDirectory() as folder,
            running(team_at(name, rate_hz), Path(folder)) as session,
            serving(session) as port,
        ):
            time.sleep(SETTLE_S)
            baseline_p99_ms = None
            for load, (n_http, n_ws) in loads.items():
                with loaded(port, n_http, n_ws) as outcome:
                    time.sleep(SETTLE_S if n_http or n_ws else 0.0)
                    summary, start, end = _window(session, seconds)
                if baseline_p99_ms is None:
                    baseline_p99_ms = summary.period_p99_ms
                row = {
                    "name": "service.jitter",
                    "team": name,
                    "n_robots": session.team.spec.n_robots,
                    "rate_hz": rate_hz,
                    "load": load,
                    "http_clients": n_http,
                    "ws_clients": n_ws,
                    "seconds": seconds,
                    **_timing_fields(summary),
                    **_rates(outcome(), start, end),
                    "baseline_period_p99_ms": round(baseline_p99_ms, 3),
                    "ratio": round(summary.period_p99_ms / baseline_p99_ms, 3),
                    "mode": str(session.mode),
                    "load_average": _load(),
                }
                rows.append(row)
                print(json.dumps(row | {"machine": MACHINE}), flush=True)
    return rows


class SafeStateClock:
    """When every emulated device of a plant became safe, seen from the devices' side.

    Wraps the entry point through which each emulated bus hands the driver's frames to its
    devices (a Dynamixel chain's in-process serial ``write``; a CiA 402 drive's
    ``write_controlword``); after each, while :meth:`watch` is on, checks every device.

    Raises:
        TypeError: an emulated bus of another family (nothing to time there).
    """

    def __init__(self, plant: EmulatedHardwarePlant) -> None:
        self._plant = plant
        self._watching = False
        self.safe_at_s: float | None = None
        for name, bus in plant.emulated_buses.items():
            if isinstance(bus, DynamixelEmulatedBus):
                self._after(bus.port, "write")
            elif isinstance(bus, CanOpenEmulatedBus):
                for node in bus.nodes.values():
                    self._after(node.drive, "write_controlword")
            else:
                raise TypeError(f"bus {name!r}: {type(bus).__name__} is not timed")

    def _after(self, owner: Any, method: str) -> None:
        original = getattr(owner, method)

        def wrapped(*args: Any, **kwargs: Any) -> Any:
            result = original(*args, **kwargs)
            if self._watching and not unsafe_devices(self._plant):
                self.safe_at_s = time.perf_counter()
                self._watching = False
            return result

        setattr(owner, method, wrapped)

    def watch(self) -> None:
        """From now on, note the first moment every device is safe."""
        self.safe_at_s = None
        self._watching = True


def bus_cycle_s(plant: EmulatedHardwarePlant) -> float:
    """The wire time of one control cycle on the plant's slowest bus (protocol arithmetic)."""
    cycles = []
    for bus in plant.emulated_buses.values():
        config = bus.bus_config
        if isinstance(bus, DynamixelEmulatedBus):
            servos = bus.chain.servos
            rdt_us = max(servo.return_delay_s for servo in servos) * 1e6
            cycles.append(
                dynamixel_wire_time_s(
                    len(servos), config.baud_rate, rdt_us, fast=config.fast_sync_read
                )
            )
        elif isinstance(bus, CanOpenEmulatedBus):
            n = len(bus.nodes)
            bits = (
                frame_bits(_SYNC_BYTES, worst_case=True)
                + n * frame_bits(_RPDO_BYTES, worst_case=True)
                + n * sum(frame_bits(size, worst_case=True) for size in _TPDO_BYTES)
            )
            cycles.append(bits / config.baud_rate)
    return max(cycles)


def _summary_ms(values_s: list[float]) -> dict[str, float]:
    values = np.asarray(values_s) * 1e3
    return {
        "p50": round(float(np.percentile(values, 50)), 3),
        "p99": round(float(np.percentile(values, 99)), 3),
        "max": round(float(values.max()), 3),
    }


def estop_case(name: str, trials: int, http_clients: int) -> list[dict[str, Any]]:
    """Emergency stops of the armed, driving team, unloaded and under HTTP load."""
    rows: list[dict[str, Any]] = []
    rng = random.Random(0)
    with (
        tempfile.TemporaryDirectory() as folder,
        running(team_at(name), Path(folder)) as session,
        serving(session) as port,
    ):
        plant = session.plant
        assert isinstance(plant, EmulatedHardwarePlant)
        clock = SafeStateClock(plant)
        n_devices = len(device_states(plant))
        period_s = session.team.rates.control_period_s
        target_s = period_s + bus_cycle_s(plant)
        unloaded_p99_ms = None
        for n_http in (0, http_clients):
            latencies: list[float] = []
            answers: list[float] = []
            not_safe_at_answer = 0
            connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            with loaded(port, n_http, 0) as outcome:
                trials_start = time.perf_counter()
                for _ in range(trials):
                    if session.mode is not Mode.ARMED:
                        session.rearm(operator="benchmark")
                        session.arm(override_gate=True, operator="benchmark")
                    deadline = time.monotonic() + 20.0
                    while len(unsafe_devices(plant)) < n_devices:
                        if time.monotonic() > deadline:
                            raise RuntimeError(f"{name}: the devices were not enabled")
                        time.sleep(0.005)
                    time.sleep(0.1 + rng.uniform(0.0, period_s))  # driving, at a random phase
                    body = json.dumps({"reason": "benchmark"})
                    clock.watch()
                    sent = time.perf_counter()
                    connection.request(
                        "POST",
                        "/api/emergency-stop",
                        body=body,
                        headers={"Content-Type": "application/json"},
                    )
                    answer = connection.getresponse()
                    answer.read()
                    answered = time.perf_counter()
                    if answer.status != 200:
                        raise RuntimeError(f"{name}: the emergency stop answered {answer.status}")
                    safe_at = clock.safe_at_s
                    if safe_at is None:
                        not_safe_at_answer += 1
                        continue
                    latencies.append(safe_at - sent)
                    answers.append(answered - sent)
                trials_end = time.perf_counter()
            connection.close()
            figures = _summary_ms(latencies)
            if unloaded_p99_ms is None:
                unloaded_p99_ms = figures["p99"]
            row = {
                "name": "service.estop",
                "team": name,
                "n_robots": session.team.spec.n_robots,
                "n_devices": n_devices,
                "rate_hz": round(1.0 / period_s, 3),
                "load": "http" if n_http else "none",
                "http_clients": n_http,
                "trials": trials,
                "to_safe_ms": figures,
                "response_ms": _summary_ms(answers),
                "not_safe_when_answered": not_safe_at_answer,
                "control_period_ms": _ms(period_s),
                "bus_cycle_ms": _ms(target_s - period_s),
                "target_ms": _ms(target_s),
                "ratio": round(figures["p99"] / (target_s * 1e3), 4),
                "ratio_to_unloaded": round(figures["p99"] / unloaded_p99_ms, 3),
                **(_rates(outcome(), trials_start, trials_end) if n_http else {}),
                "load_average": _load(),
            }
            rows.append(row)
            print(json.dumps(row | {"machine": MACHINE}), flush=True)
    return rows


def throughput_case(name: str, seconds: float) -> list[dict[str, Any]]:
    """Requests per second from 1-8 client threads with the loop at 100 Hz, and its period."""
    rows = []
    with (
        tempfile.TemporaryDirectory() as folder,
        running(team_at(name, 100.0), Path(folder)) as session,
        serving(session) as port,
    ):
        time.sleep(SETTLE_S)
        baseline, _, _ = _window(session, seconds)
        for n_http in THROUGHPUT_CLIENTS:
            with loaded(port, n_http, 0) as outcome:
                time.sleep(SETTLE_S)
                summary, start, end = _window(session, seconds)
            fields = _timing_fields(summary)
            row = {
                "name": "service.throughput",
                "team": name,
                "n_robots": session.team.spec.n_robots,
                "rate_hz": 100.0,
                "http_clients": n_http,
                "seconds": seconds,
                **_rates(outcome(), start, end),
                "period_p50_ms": fields["period_p50_ms"],
                "period_p99_ms": fields["period_p99_ms"],
                "period_max_ms": fields["period_max_ms"],
                "overrun_fraction": fields["overrun_fraction"],
                "missed_cycles": summary.missed_cycles,
                "held_period": fields["overrun_fraction"] < HELD_OVERRUN_FRACTION,
                "baseline_period_p99_ms": round(baseline.period_p99_ms, 3),
                "ratio": round(summary.period_p99_ms / baseline.period_p99_ms, 3),
                "load_average": _load(),
            }
            rows.append(row)
            print(json.dumps(row | {"machine": MACHINE}), flush=True)
    return rows


MACHINE: dict[str, Any] = {}


def main() -> None:
    """Print the machine, then one JSON line per case."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--team", default="turtles_dynamixel", help="for jitter and throughput")
    parser.add_argument("--seconds", type=float, default=6.0, help="measured window per line")
    parser.add_argument("--trials", type=int, default=50, help="emergency stops per line")
    parser.add_argument("--http-clients", type=int, default=4)
    parser.add_argument("--ws-clients", type=int, default=4)
    parser.add_argument(
        "--cases",
        nargs="+",
        choices=("jitter", "estop", "throughput"),
        default=["jitter", "estop", "throughput"],
    )
    args = parser.parse_args()
    # The lost-bus and reconnect narration of the drivers is not what is measured here.
    logging.getLogger("herdsman").setLevel(logging.ERROR)
    logging.getLogger("pymodbus").setLevel(logging.ERROR)
    MACHINE.update(describe_machine())
    print(json.dumps({"machine": MACHINE}), flush=True)
    if "jitter" in args.cases:
        jitter_case(args.team, args.seconds, args.http_clients, args.ws_clients)
    if "estop" in args.cases:
        for name in ESTOP_TEAMS:
            estop_case(name, args.trials, args.http_clients)
    if "throughput" in args.cases:
        throughput_case(args.team, args.seconds)


if __name__ == "__main__":
    main()
