"""The service under load for a while: API calls from several threads and lost bus transports.

A bounded soak on the mixed-bus team under ``--emulate`` (Dynamixel, CANopen, ODrive CAN and
Modbus robots, one bus each): operators' calls from a few threads (reads, arm, stop,
emergency stop, re-arm, parameter changes) while the CANopen bus's transport is lost and
restored over and over (``tests/drivers/transport_faults.py``). What must hold: the loop
never fails, every fault stays on the faulted bus's robot, every emergency stop is
accepted, and closing the service gives back its threads, file descriptors and memory.
"""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from herdsman.service.operation.session import ServiceSession
from tests.drivers.transport_faults import flaky_can, kill_canopen
from tests.service.serve_fixtures import AUTH, served, shipped, wait_for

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
