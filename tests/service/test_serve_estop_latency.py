"""The emergency stop reaches every emulated device, also while the loop hangs on a bus.

Asserted on the devices' own state (the emulators' objects, :mod:`emulated_safety`), never
on how fast this host is: when ``POST /api/emergency-stop`` has answered, every servo has
its torque off and every drive is out of its driving state. A bus transaction that hangs
(a read that does not come back) keeps the loop's thread inside it; the stop is still
latched and reported at once, and goes out to the devices as soon as the transaction in
flight ends (the bus's port lock, see ``drivers/hardware_plant.py``).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from herdsman.service.operation.session import ServiceSession
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.transport_faults import flaky_can, kill_canopen
from tests.service.emulated_safety import device_states, unsafe_devices
from tests.service.serve_fixtures import AUTH, served, shipped, wait_for

_STALL_LIMIT_S = 20.0  # a stalled read gives up by itself after this, should a test fail


class StalledRead:
    """The next ``read`` on a serial-like port hangs until :meth:`release`.

    As a transport that stops answering mid-transaction does, the thread that reads (the
    control loop) stays inside the transaction, holding the bus's port lock.

    Attributes:
        inside: Set once a read is hanging.
        returned: Set once it has come back.
    """

    def __init__(self, port: Any) -> None:
        self.inside = threading.Event()
        self.returned = threading.Event()
        self._release = threading.Event()
        self._port = port
        original = port.read

        def read(size: int = 1) -> bytes:
            if not self.inside.is_set():
                self.inside.set()
                self._release.wait(_STALL_LIMIT_S)
                self.returned.set()
            data: bytes = original(size)
            return data

        port.read = read

    def release(self) -> None:
        """Let the hanging read come back (what it then reads is whatever has arrived)."""
        self._release.set()

    def remove(self) -> None:
        """Release it and give the port its own ``read`` again."""
        self.release()
        with contextlib.suppress(AttributeError):
            del self._port.read


@contextlib.contextmanager
def stalled_chain(plant: EmulatedHardwarePlant, bus: str) -> Iterator[StalledRead]:
    """The next read on Dynamixel bus ``bus``'s emulated port hangs, within the block."""
    stall = StalledRead(plant.emulated_buses[bus].port)
    try:
        yield stall
    finally:
        stall.remove()


def _emulated_plant(session: ServiceSession) -> EmulatedHardwarePlant:
    plant = session.plant
    assert isinstance(plant, EmulatedHardwarePlant)
    return plant


def _armed(session: ServiceSession, client: TestClient) -> EmulatedHardwarePlant:
    """Arm the team and wait until every emulated device drives."""
    answer = client.post("/api/arm", headers=AUTH)
    assert answer.status_code == 200, answer.text
    plant = _emulated_plant(session)
    wait_for(lambda: not any(device_states(plant).values()))
    return plant


@contextlib.contextmanager
def _posted_in_background(
    client: TestClient, path: str, body: dict[str, Any], *, token: bool = False
) -> Iterator[dict[str, Any]]:
    """POST from another thread; the dict holds ``"answer"`` once it came back."""
    result: dict[str, Any] = {}
    headers = AUTH if token else {}
    thread = threading.Thread(
        target=lambda: result.update(answer=client.post(path, json=body, headers=headers)),
        daemon=True,
    )
    thread.start()
    try:
        yield result
    finally:
        thread.join(timeout=_STALL_LIMIT_S * 2)


@pytest.mark.parametrize("team_name", ["turtles_dynamixel", "canopen_pair", "mixed_buses"])
def test_every_device_is_safe_when_the_emergency_stop_answers(
    tmp_path: Path, team_name: str
) -> None:
    with served(shipped(team_name, emulate=True), tmp_path) as (session, client):
        plant = _armed(session, client)
        answer = client.post("/api/emergency-stop", json={"reason": "test"})
        assert answer.status_code == 200
        # No waiting: the stop went out on the request's thread before it answered.
        assert unsafe_devices(plant) == []
        assert answer.json() == {"mode": "emergency_stop", "emergency_stop": "test"}
        # Latched: the loop drives nothing until re-armed and armed again.
        assert client.post("/api/arm", headers=AUTH).status_code == 409
        assert unsafe_devices(plant) == []
        assert session.failure == ""


def test_a_rearmed_team_is_stopped_again_by_the_next_emergency_stop(tmp_path: Path) -> None:
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (session, client):
        plant = _armed(session, client)
        for round_index in range(3):
            assert client.post("/api/emergency-stop", json={}).status_code == 200
            assert unsafe_devices(plant) == [], round_index
            assert client.post("/api/rearm", headers=AUTH).status_code == 200
            assert unsafe_devices(plant) == []  # a reset never restarts motion
            _armed(session, client)
        assert client.post("/api/emergency-stop", json={}).status_code == 200
        assert unsafe_devices(plant) == []


def test_the_emergency_stop_is_latched_while_the_loop_hangs_in_a_transaction(
    tmp_path: Path,
) -> None:
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (session, client):
        plant = _armed(session, client)
        with stalled_chain(plant, "chain") as stall:
            assert stall.inside.wait(20.0), "the loop never read the chain"
            cycles = session.timing_summary().cycles
            with _posted_in_background(
                client, "/api/emergency-stop", {"reason": "stuck bus"}
            ) as posted:
                # Latched and reported while the loop is still inside the transaction.
                status = wait_for(
                    lambda: (s := client.get("/api/status").json())["emergency_stop"] and s
                )
                assert status["emergency_stop"] == "stuck bus"
                assert status["mode"] == "emergency_stop"
                assert not stall.returned.is_set()
                assert session.timing_summary().cycles == cycles  # the loop is stuck
                stall.release()
            answer = posted["answer"]
        assert answer.status_code == 200
        assert unsafe_devices(plant) == []
        # The loop comes out of the transaction and goes on, stopped.
        wait_for(lambda: session.timing_summary().cycles > cycles + 5)
        assert unsafe_devices(plant) == []
        assert session.failure == ""
        assert client.get("/api/status").json()["mode"] == "emergency_stop"


def test_every_bus_is_stopped_after_a_transaction_hangs_on_one_of_them(tmp_path: Path) -> None:
    with served(shipped("mixed_buses", emulate=True), tmp_path) as (session, client):
        plant = _armed(session, client)
        with stalled_chain(plant, "servos") as stall:
            assert stall.inside.wait(20.0), "the loop never read the servos' bus"
            with _posted_in_background(client, "/api/emergency-stop", {}) as posted:
                wait_for(lambda: session.emergency_stop_reason is not None)
                stall.release()
            assert posted["answer"].status_code == 200
        assert unsafe_devices(plant) == []
        assert session.failure == ""


def test_the_other_buses_are_stopped_while_a_transaction_hangs_on_one(tmp_path: Path) -> None:
    with served(shipped("mixed_buses", emulate=True), tmp_path) as (session, client):
        plant = _armed(session, client)
        with stalled_chain(plant, "servos") as stall:
            assert stall.inside.wait(20.0), "the loop never read the servos' bus"
            with _posted_in_background(client, "/api/emergency-stop", {}):
                wait_for(lambda: session.emergency_stop_reason is not None)
                try:
                    others = [d for d in device_states(plant) if not d.startswith("bus 'servos'")]
                    wait_for(lambda: not set(unsafe_devices(plant)) & set(others), timeout_s=3.0)
                finally:
                    stall.release()


def test_an_emergency_stop_while_the_team_is_arming_leaves_every_device_safe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Activation is held up on the loop's thread after its latch check, before it enables
    # any device; the operator's stop lands in that window.
    import herdsman.controller.hal.plant as plant_module

    holding, go_on = threading.Event(), threading.Event()
    warm = plant_module.warm_kernels

    def held_warm_kernels() -> None:
        # The gate's dry run activates a simulated plant too, on the caller's thread.
        if threading.current_thread().name == "herdsman control loop":
            holding.set()
            go_on.wait(_STALL_LIMIT_S)
        warm()

    monkeypatch.setattr(plant_module, "warm_kernels", held_warm_kernels)
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (session, client):
        plant = _emulated_plant(session)
        with _posted_in_background(client, "/api/arm", {}, token=True) as arming:
            assert holding.wait(20.0), "arming never reached the plant's activation"
            stopped = client.post("/api/emergency-stop", json={"reason": "while arming"})
            assert stopped.status_code == 200
            assert client.get("/api/status").json()["mode"] == "emergency_stop"
            go_on.set()
        assert arming["answer"].status_code == 409
        assert "emergency stop" in arming["answer"].json()["detail"]
        assert unsafe_devices(plant) == []
        wait_for(lambda: session.timing_summary().cycles > 10)
        assert unsafe_devices(plant) == []
        assert client.get("/api/status").json()["mode"] == "emergency_stop"
        # Re-arming and arming again work as after any stop.
        assert client.post("/api/rearm", headers=AUTH).status_code == 200
        _armed(session, client)
        assert session.failure == ""


def _held_activation(monkeypatch: pytest.MonkeyPatch) -> tuple[threading.Event, threading.Event]:
    """Hold the loop's thread inside the plant's activation until the second event is set."""
    import herdsman.controller.hal.plant as plant_module

    holding, go_on = threading.Event(), threading.Event()
    warm = plant_module.warm_kernels

    def held_warm_kernels() -> None:
        if threading.current_thread().name == "herdsman control loop":
            holding.set()
            go_on.wait(_STALL_LIMIT_S)
        warm()

    monkeypatch.setattr(plant_module, "warm_kernels", held_warm_kernels)
    return holding, go_on


def test_an_arming_that_fails_part_way_leaves_every_device_safe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A CiA 402 drive faults (persistently) while the loop is held in the plant's
    # activation, before the driver could hear its EMCY: the servos' bus is enabled, then
    # the drive refuses to be enabled.
    holding, go_on = _held_activation(monkeypatch)
    with served(shipped("mixed_buses", emulate=True), tmp_path) as (session, client):
        plant = _emulated_plant(session)
        drives = plant.emulated_buses["canopen"]
        with _posted_in_background(client, "/api/arm", {}, token=True) as arming:
            assert holding.wait(20.0), "arming never reached the plant's activation"
            drives.emcy(next(iter(drives.nodes)), 0x4310, persistent=True)  # type: ignore[attr-defined]
            go_on.set()
        answer = arming["answer"]
        assert answer.status_code == 409, answer.text
        assert "arming failed" in answer.json()["detail"]
        assert unsafe_devices(plant) == []
        assert session.failure == ""
        assert client.get("/api/status").json()["mode"] == "emergency_stop"


def test_a_bus_lost_while_arming_faults_its_robots_and_arms_the_others(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    holding, go_on = _held_activation(monkeypatch)
    with (
        flaky_can() as switch,
        served(shipped("mixed_buses", emulate=True), tmp_path) as (session, client),
    ):
        plant = _emulated_plant(session)
        with _posted_in_background(client, "/api/arm", {}, token=True) as arming:
            assert holding.wait(20.0), "arming never reached the plant's activation"
            restore = kill_canopen("error", switch)
            go_on.set()
        assert arming["answer"].status_code == 200, arming["answer"].text
        assert client.get("/api/status").json()["mode"] == "armed"
        robots = {robot["name"]: robot for robot in client.get("/api/robots").json()}
        cart = robots.pop("cia402-cart")
        assert cart["health"] == "fault"
        assert cart["reason"].startswith("bus 'canopen': connection lost")
        assert {robot["health"] for robot in robots.values()} == {"ok"}
        lost_bus = [name for name in device_states(plant) if name.startswith("bus 'canopen'")]
        assert lost_bus
        assert not set(lost_bus) & set(unsafe_devices(plant))  # never enabled
        assert session.failure == ""
        restore()
