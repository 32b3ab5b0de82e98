"""The service fails safe: the pre-deployment gate, the e-stop reaching devices, a dead loop."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from herdsman.controller.hal.types import PlantState
from herdsman.service.assembly import Team
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.service.serve_fixtures import AUTH, served, shipped, wait_for


def _crowded(team: Team) -> Team:
    """The team with its second robot started 5 cm from its first (their footprints overlap)."""
    position = team.setup.initial_position_world_m.copy()
    position[1] = position[0] + np.array([0.05, 0.0, 0.0])
    return dataclasses.replace(
        team, setup=dataclasses.replace(team.setup, initial_position_world_m=position)
    )


def test_the_gate_refuses_to_arm_robots_that_would_collide_and_an_override_is_logged(
    tmp_path: Path,
) -> None:
    team = _crowded(shipped("turtles_dynamixel", emulate=True))
    with served(team, tmp_path) as (session, client):
        refused = client.post("/api/arm", headers=AUTH, json={"operator": "ana"})
        assert refused.status_code == 409
        body = refused.json()
        names = team.spec.robot_names
        contact = [f for f in body["gate"]["findings"] if f["kind"] == "contact"]
        assert contact[0]["robots"] == [names[0], names[1]]
        assert contact[0]["time_s"] == 0.0
        assert f"contact: '{names[0]}' and '{names[1]}' at t=0.00 s" in body["detail"]
        assert session.mode == "disarmed"
        armed = client.post(
            "/api/arm", headers=AUTH, json={"override_gate": True, "operator": "ana"}
        )
        assert armed.status_code == 200
        assert armed.json()["mode"] == "armed"
        messages = [e["message"] for e in client.get("/api/events").json() if e["kind"] == "gate"]
        assert messages[0].startswith("arming refused")
        assert messages[1].startswith("gate overridden by ana")


def test_a_team_that_passes_the_gate_is_armed_with_its_report(tmp_path: Path) -> None:
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (_, client):
        armed = client.post("/api/arm", headers=AUTH).json()
        assert armed["mode"] == "armed"
        assert armed["gate"]["passed"] is True
        assert armed["gate"]["duration_s"] == pytest.approx(2.0)


def test_the_emergency_stop_has_every_servo_torque_off_when_it_returns(tmp_path: Path) -> None:
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (session, client):
        client.post("/api/arm", headers=AUTH)
        plant = session.plant
        assert isinstance(plant, EmulatedHardwarePlant)
        servos = plant.chains["chain"].servos
        wait_for(lambda: all(servo.torque_enabled for servo in servos))
        wait_for(lambda: max(client.get("/api/state").json()["speed_m_s"]) > 0.05)
        assert client.post("/api/emergency-stop", json={"reason": "test"}).status_code == 200
        assert not any(servo.torque_enabled for servo in servos)
        assert client.get("/api/status").json()["mode"] == "emergency_stop"
        assert client.post("/api/arm", headers=AUTH).status_code == 409


class _FailingNavigation:
    """A navigation controller whose update raises, as a bug in a controller would."""

    def update(self, state: PlantState, **kwargs: object) -> None:
        raise RuntimeError("navigation bug")


def test_a_failed_control_loop_emergency_stops_the_plant_and_the_api_keeps_answering(
    tmp_path: Path,
) -> None:
    with served(shipped("turtles_dynamixel", emulate=True), tmp_path) as (session, client):
        client.post("/api/arm", headers=AUTH)
        # The next navigation update raises inside the loop's thread.
        session._navigation = _FailingNavigation()  # type: ignore[assignment]
        status = wait_for(lambda: (s := client.get("/api/status").json())["mode"] == "failed" and s)
        assert status["failure"] == "RuntimeError: navigation bug"
        assert status["emergency_stop"] == "control loop failed: RuntimeError: navigation bug"
        plant = session.plant
        assert isinstance(plant, EmulatedHardwarePlant)
        assert not any(servo.torque_enabled for servo in plant.chains["chain"].servos)
        refused = client.post("/api/rearm", headers=AUTH)
        assert refused.status_code == 409
