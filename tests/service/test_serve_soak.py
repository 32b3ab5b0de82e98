"""The service under load for a while: API calls from several threads and lost bus transports.

A bounded soak on the mixed-bus team under ``--emulate`` (Dynamixel, CANopen, ODrive CAN and
Modbus robots, one bus each): operators' calls from a few threads (reads, arm, stop,
emergency stop, re-arm, parameter changes) while the CANopen bus's transport is lost and
restored over and over (``tests/drivers/transport_faults.py``). What must hold: the loop
never fails, every fault stays on the faulted bus's robot, every emergency stop is
accepted, and closing the service gives back its threads, file descriptors and memory.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import http.client
import json
import os
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from fastapi.testclient import TestClient

from herdsman.service.http.app import create_app
from herdsman.service.http.security import AccessPolicy
from herdsman.service.operation.session import ServiceSession
from tests.drivers.transport_faults import Switch, flaky_can, kill_canopen
from tests.service.serve_fixtures import AUTH, TOKEN, served, shipped, wait_for

CANOPEN_ROBOT = "cia402-cart"  # the mixed team's robot on the CANopen bus


def _health(client: TestClient) -> dict[str, str]:
    return {robot["name"]: robot["health"] for robot in client.get("/api/robots").json()}


def _connected(session: ServiceSession, bus: str) -> bool:
    return bool(session.status()["buses"][bus]["connected"])


def test_a_rearm_while_a_bus_is_still_lost_keeps_its_robot_faulted_and_disarms(
    tmp_path: Path,
) -> None:
    with (
        flaky_can() as switch,
        served(shipped("mixed_buses", emulate=True), tmp_path) as (
            session,
            client,
        ),
    ):
        restore = kill_canopen("error", switch)
        wait_for(lambda: _health(client)[CANOPEN_ROBOT] == "fault")
        assert client.post("/api/emergency-stop", json={"reason": "test"}).status_code == 200
        answer = client.post("/api/rearm", headers=AUTH)
        assert answer.status_code == 200, answer.text
        assert answer.json()["mode"] == "disarmed"
        health = _health(client)
        assert health.pop(CANOPEN_ROBOT) == "fault"
        assert set(health.values()) == {"ok"}
        kept = [e["message"] for e in client.get("/api/events").json() if e["kind"] == "rearm"]
        assert any(f"{CANOPEN_ROBOT} stays faulted" in message for message in kept)
        # Once the bus is back, the next re-arm clears it.
        restore()
        wait_for(lambda: _connected(session, "canopen"))
        assert client.post("/api/rearm", headers=AUTH).status_code == 200
        assert set(_health(client).values()) == {"ok"}
        assert session.failure == ""


# --- the soak ---------------------------------------------------------------------------------

SOAK_S = 24.0  # of load and faults; with start, warm-up and teardown the test takes < 60 s
ESTOP_REASON = "soak emergency stop"
_RSS_GROWTH_LIMIT_BYTES = 96 * 2**20  # generous: a leak per request or cycle is far more
_RSS_RUNNING_GROWTH_LIMIT_BYTES = 48 * 2**20


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _os_threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _rss_bytes() -> int:
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE")


@contextlib.contextmanager
def _http_server(session: ServiceSession) -> Iterator[int]:
    """The session's API on a real uvicorn server on a free loopback port (its number)."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(128)
    port = int(listener.getsockname()[1])
    app = create_app(session, AccessPolicy(token=TOKEN, host="127.0.0.1", port=port))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    server.capture_signals = contextlib.nullcontext  # type: ignore[method-assign]
    thread = threading.Thread(
        target=server.run, kwargs={"sockets": [listener]}, name="soak http", daemon=True
    )
    thread.start()
    try:
        wait_for(lambda: server.started)
        yield port
    finally:
        server.should_exit = True
        thread.join(timeout=20.0)
        listener.close()


class _Api:
    """One client connection (keep-alive) that reconnects when the server dropped it."""

    def __init__(self, port: int) -> None:
        self._port = port
        self._connection: http.client.HTTPConnection | None = None

    def call(
        self, method: str, path: str, body: dict[str, Any] | None = None, *, token: bool = False
    ) -> tuple[int, Any]:
        """The answer's status code and JSON body."""
        headers = {"Content-Type": "application/json", **(AUTH if token else {})}
        payload = None if body is None else json.dumps(body)
        for attempt in range(2):
            if self._connection is None:
                self._connection = http.client.HTTPConnection("127.0.0.1", self._port, timeout=30)
            try:
                self._connection.request(method, path, body=payload, headers=headers)
                answer = self._connection.getresponse()
                data = answer.read()
                try:
                    return answer.status, json.loads(data or b"null")
                except ValueError:  # a server error's plain-text body
                    return answer.status, data.decode(errors="replace")
            except (http.client.RemoteDisconnected, ConnectionError):
                self.close()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        """Close the connection (a new one is opened by the next call)."""
        if self._connection is not None:
            self._connection.close()
            self._connection = None


@dataclass
class _Record:
    """What the soak's threads saw."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    problems: list[str] = field(default_factory=list)
    calls: collections.Counter[str] = field(default_factory=collections.Counter)
    estops: int = 0
    bus_losses: int = 0
    # Robot → every fault reason it was seen with.
    fault_reasons: dict[str, set[str]] = field(default_factory=dict)
    # Bus → how often it was seen disconnected.
    disconnected: collections.Counter[str] = field(default_factory=collections.Counter)

    def problem(self, text: str) -> None:
        with self.lock:
            self.problems.append(text)

    def count(self, what: str, status: int) -> None:
        with self.lock:
            self.calls[f"{what} {status}"] += 1


def _reader(port: int, stop: threading.Event, record: _Record) -> None:
    api = _Api(port)
    try:
        while not stop.is_set():
            for path in ("/api/status", "/api/state", "/api/robots", "/api/events"):
                code, body = api.call("GET", path)
                record.count(f"GET {path}", code)
                if code != 200:
                    record.problem(f"GET {path}: {code} {body}")
                    continue
                if path == "/api/robots":
                    with record.lock:
                        for robot in body:
                            if robot["health"] == "fault":
                                reasons = record.fault_reasons.setdefault(robot["name"], set())
                                reasons.add(robot["reason"])
                elif path == "/api/status":
                    if body["failure"]:
                        record.problem(f"the loop failed: {body['failure']}")
                    with record.lock:
                        for bus, status in body["buses"].items():
                            if not status["connected"]:
                                record.disconnected[bus] += 1
    except Exception as err:  # a client that cannot talk to the service is the finding
        record.problem(f"reader: {type(err).__name__}: {err}")
    finally:
        api.close()


def _operator(port: int, stop: threading.Event, record: _Record, seed: int) -> None:
    """Arm, change parameters, stop and re-arm in a random order, as operators might."""
    api = _Api(port)
    rng = random.Random(seed)
    speeds = (0.10, 0.15)
    commands: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", "/api/arm", {"override_gate": True, "operator": "soak"}),
        ("POST", "/api/stop", {"operator": "soak"}),
        ("POST", "/api/rearm", {"operator": "soak"}),
    ]
    try:
        while not stop.is_set():
            if rng.random() < 0.3:
                body = {"navigation": {"nominal_speed_m_s": rng.choice(speeds)}}
                code, answer = api.call("PATCH", "/api/parameters", body, token=True)
                record.count("PATCH /api/parameters", code)
                if code != 200:
                    record.problem(f"PATCH /api/parameters: {code} {answer}")
            else:
                method, path, body = rng.choice(commands)
                code, answer = api.call(method, path, body, token=True)
                record.count(f"{method} {path}", code)
                # Refused (409) is an answer: the team was not in the state the call needs.
                if code not in (200, 409):
                    record.problem(f"{method} {path}: {code} {answer}")
            stop.wait(rng.uniform(0.05, 0.4))
    except Exception as err:
        record.problem(f"operator: {type(err).__name__}: {err}")
    finally:
        api.close()


def _estopper(port: int, stop: threading.Event, record: _Record) -> None:
    api = _Api(port)
    try:
        while not stop.wait(1.1):
            code, answer = api.call("POST", "/api/emergency-stop", {"reason": ESTOP_REASON})
            record.count("POST /api/emergency-stop", code)
            if code != 200 or answer.get("mode") != "emergency_stop":
                record.problem(f"emergency stop not accepted: {code} {answer}")
            with record.lock:
                record.estops += 1
    except Exception as err:
        record.problem(f"emergency stop: {type(err).__name__}: {err}")
    finally:
        api.close()


def _lose_and_restore_canopen(
    session: ServiceSession, switch: Switch, stop: threading.Event, record: _Record
) -> None:
    """Kill the CANopen bus's transport, wait until the plant sees it, restore, repeat."""
    ways = ("error", "bus_off")
    while not stop.is_set():
        restore = kill_canopen(ways[record.bus_losses % len(ways)], switch)
        try:
            wait_for(lambda: not _connected(session, "canopen"))
            stop.wait(0.8)
        finally:
            restore()
        with record.lock:
            record.bus_losses += 1
        wait_for(lambda: _connected(session, "canopen"), timeout_s=30.0)
        stop.wait(1.5)


def _settled(baseline: int, measure: Callable[[], int]) -> bool:
    gc.collect()
    return measure() <= baseline


@pytest.mark.slow
def test_a_soak_of_api_calls_and_lost_buses_leaves_no_crash_no_leak_and_isolated_faults(
    tmp_path: Path,
) -> None:
    # A first session and server, closed: imports, compiled kernels and pools that live for
    # the process are in the baseline, not counted as a leak.
    with flaky_can():
        warm = ServiceSession(shipped("mixed_buses", emulate=True), tmp_path / "warm-up")
        warm.start()
        try:
            with _http_server(warm) as port:
                api = _Api(port)
                assert api.call("GET", "/api/status")[0] == 200
                api.close()
        finally:
            warm.close()
    gc.collect()
    fds, threads, rss = _open_fds(), _os_threads(), _rss_bytes()

    record = _Record()
    with flaky_can() as switch:
        session = ServiceSession(
            shipped("mixed_buses", emulate=True), tmp_path / "soak", gate_duration_s=1.0
        )
        session.start()
        try:
            with _http_server(session) as port:
                stop = threading.Event()
                workers = [
                    threading.Thread(target=_reader, args=(port, stop, record)),
                    threading.Thread(target=_reader, args=(port, stop, record)),
                    threading.Thread(target=_operator, args=(port, stop, record, 1)),
                    threading.Thread(target=_operator, args=(port, stop, record, 2)),
                    threading.Thread(target=_estopper, args=(port, stop, record)),
                ]
                for worker in workers:
                    worker.start()
                faults = threading.Thread(
                    target=_lose_and_restore_canopen, args=(session, switch, stop, record)
                )
                faults.start()
                time.sleep(SOAK_S / 2)
                rss_running = _rss_bytes()
                time.sleep(SOAK_S / 2)
                rss_growth_running = _rss_bytes() - rss_running
                stop.set()
                for worker in [*workers, faults]:
                    worker.join(timeout=40.0)
                    assert not worker.is_alive(), worker.name
                assert session.failure == ""
                assert session.mode != "failed"
                # The last word is the operator's: the e-stop still works after all that.
                api = _Api(port)
                code, answer = api.call("POST", "/api/emergency-stop", {})
                api.close()
                assert code == 200
                assert answer["mode"] == "emergency_stop"
        finally:
            session.close()

    assert record.problems == []
    assert record.estops >= SOAK_S / 3
    assert record.bus_losses >= 3
    assert record.calls["POST /api/arm 200"] > 0
    assert record.calls["POST /api/rearm 200"] > 0
    # Isolation: only the CANopen bus was ever down, and only its robot was faulted for
    # anything but the emergency stop.
    assert set(record.disconnected) == {"canopen"}
    for robot, reasons in record.fault_reasons.items():
        if robot != CANOPEN_ROBOT:
            assert reasons <= {ESTOP_REASON}, (robot, reasons)
    assert any("bus 'canopen'" in reason for reason in record.fault_reasons[CANOPEN_ROBOT])
    # No leak: threads and descriptors back where they were, memory growth bounded.
    wait_for(lambda: _settled(threads, _os_threads), timeout_s=20.0)
    wait_for(lambda: _settled(fds, _open_fds), timeout_s=20.0)
    assert rss_growth_running < _RSS_RUNNING_GROWTH_LIMIT_BYTES
    assert _rss_bytes() - rss < _RSS_GROWTH_LIMIT_BYTES
