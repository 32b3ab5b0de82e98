"""The service's HTTP API: every endpoint, bad bodies, the token, the Origin check, the stream."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from starlette.websockets import WebSocketDisconnect

from herdsman.config.loader import read_toml, shipped_teams, team_from_dict
from herdsman.service.assembly import Team, assemble
from herdsman.service.cli import main
from herdsman.service.http.security import MAX_BODY_BYTES
from herdsman.service.operation.session import ServiceSession
from tests.service.serve_fixtures import AUTH, HOST, PORT, TOKEN, served, shipped, wait_for

OWN_ORIGIN = f"http://{HOST}:{PORT}"


@pytest.fixture
def small(tmp_path: Path) -> Iterator[tuple[ServiceSession, TestClient]]:
    """The shipped three-robot team on the simulated plant, served."""
    with served(shipped("small"), tmp_path) as pair:
        yield pair


def test_reads_describe_the_team_disarmed(small: tuple[ServiceSession, TestClient]) -> None:
    _, client = small
    status = client.get("/api/status").json()
    assert status["mode"] == "disarmed"
    assert status["team"] == "small"
    assert status["robots"] == {"ok": 3, "stale": 0, "fault": 0}
    assert status["loop"]["target_period_ms"] > 0
    robots = client.get("/api/robots").json()
    assert [robot["health"] for robot in robots] == ["ok"] * 3
    course = client.get("/api/course").json()
    assert len(course["centre_m"]) > 10
    assert len(course["robots"]) == 3
    state = wait_for(lambda: client.get("/api/state").json().get("x_m"))
    assert len(state) == 3
    assert client.get("/api/events").json()[0]["message"] == "started, disarmed"
    schema = client.get("/openapi.json").json()
    assert {"/api/arm", "/api/emergency-stop", "/api/parameters", "/api/status"} <= set(
        schema["paths"]
    )


def test_state_changes_need_the_token_but_the_emergency_stop_does_not(
    small: tuple[ServiceSession, TestClient],
) -> None:
    session, client = small
    for path in ("/api/arm", "/api/stop", "/api/rearm"):
        answer = client.post(path, json={})
        assert answer.status_code == 401, path
        assert answer.headers["www-authenticate"] == "Bearer"
    assert client.post("/api/arm", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert client.post("/api/arm", headers={"Authorization": TOKEN}).status_code == 401
    assert client.patch("/api/parameters", json={}).status_code == 401
    assert session.mode == "disarmed"
    answer = client.post("/api/emergency-stop", json={"reason": "test"})
    assert answer.status_code == 200
    assert answer.json() == {"mode": "emergency_stop", "emergency_stop": "test"}


def test_a_cross_origin_request_is_refused(small: tuple[ServiceSession, TestClient]) -> None:
    session, client = small
    evil = {**AUTH, "Origin": "http://evil.example"}
    assert client.post("/api/arm", headers=evil).status_code == 403
    assert client.post("/api/emergency-stop", headers=evil).status_code == 403
    assert client.get("/api/status", headers={"Origin": "http://127.0.0.1:9999"}).status_code == 403
    assert session.mode == "disarmed"
    own = client.get("/api/status", headers={"Origin": OWN_ORIGIN})
    assert own.status_code == 200
    # Another loopback name of the same service is the same origin.
    assert (
        client.get("/api/status", headers={"Origin": f"http://localhost:{PORT}"}).status_code == 200
    )
    with (
        pytest.raises(WebSocketDisconnect) as closed,
        client.websocket_connect("/api/stream", headers={"Origin": "http://evil.example"}) as ws,
    ):
        ws.receive_json()
    assert closed.value.code == 1008


def test_bad_bodies_are_rejected_with_what_is_wrong(
    small: tuple[ServiceSession, TestClient],
) -> None:
    _, client = small
    unknown = client.post("/api/arm", headers=AUTH, json={"overide_gate": True})
    assert unknown.status_code == 422
    assert "overide_gate" in unknown.text
    typed = client.patch(
        "/api/parameters", headers=AUTH, json={"navigation": {"nominal_speed_m_s": "fast"}}
    )
    assert typed.status_code == 422
    not_finite = client.patch(
        "/api/parameters",
        headers={**AUTH, "Content-Type": "application/json"},
        content=b'{"navigation": {"nominal_speed_m_s": NaN}}',
    )
    assert not_finite.status_code == 422
    broken = client.post(
        "/api/arm", headers={**AUTH, "Content-Type": "application/json"}, content=b"{not json"
    )
    assert broken.status_code == 422
    rule = client.patch(
        "/api/parameters", headers=AUTH, json={"navigation": {"herding": {"spacing_m": -1.0}}}
    )
    assert rule.status_code == 422
    assert rule.json()["problems"][0]["key"] == "navigation.herding.spacing_m"
    course = client.patch("/api/parameters", headers=AUTH, json={"course": "no_such_course"})
    assert course.status_code == 422
    assert "no shipped course 'no_such_course'" in course.json()["detail"]


def test_a_body_over_the_limit_is_refused_before_it_is_read(
    small: tuple[ServiceSession, TestClient],
) -> None:
    _, client = small
    big = b'{"operator": "' + b"x" * MAX_BODY_BYTES + b'"}'
    answer = client.post(
        "/api/arm", headers={**AUTH, "Content-Type": "application/json"}, content=big
    )
    assert answer.status_code == 413


def test_arm_stop_emergency_stop_rearm(small: tuple[ServiceSession, TestClient]) -> None:
    _session, client = small
    assert client.post("/api/arm", headers=AUTH, json={"operator": "test"}).json() == {
        "mode": "armed",
        "gate": None,  # no robots on devices: no dry run
    }
    assert client.post("/api/arm", headers=AUTH).status_code == 409
    moving = wait_for(lambda: max(client.get("/api/state").json()["speed_m_s"]) > 0.3)
    assert moving
    assert client.post("/api/stop", headers=AUTH).json()["mode"] in ("stopping", "disarmed")
    wait_for(lambda: client.get("/api/status").json()["mode"] == "disarmed")
    assert max(client.get("/api/state").json()["speed_m_s"]) < 0.05
    assert client.post("/api/stop", headers=AUTH).status_code == 409
    assert client.post("/api/arm", headers=AUTH).status_code == 200
    assert client.post("/api/emergency-stop").json()["mode"] == "emergency_stop"
    refused = client.post("/api/arm", headers=AUTH)
    assert refused.status_code == 409
    assert "emergency stop latched" in refused.json()["detail"]
    assert client.post("/api/rearm", headers=AUTH).json() == {"mode": "disarmed"}
    assert client.get("/api/status").json()["emergency_stop"] is None
    assert client.post("/api/arm", headers=AUTH).json()["mode"] == "armed"
    kinds = [event["kind"] for event in client.get("/api/events").json()]
    assert kinds.count("arm") == 3
    assert "emergency_stop" in kinds
    assert "rearm" in kinds


def test_parameters_change_while_running_and_are_clamped_to_the_types(
    small: tuple[ServiceSession, TestClient],
) -> None:
    _session, client = small
    client.post("/api/arm", headers=AUTH)
    answer = client.patch(
        "/api/parameters",
        headers=AUTH,
        json={"navigation": {"nominal_speed_m_s": 0.4, "herding": {"spacing_m": 2.5}}},
    )
    assert answer.status_code == 200
    assert answer.json()["navigation"]["nominal_speed_m_s"] == 0.4
    assert answer.json()["navigation"]["herding"]["spacing_m"] == 2.5
    assert answer.json()["clamped"] == []
    wait_for(lambda: abs(np.mean(client.get("/api/state").json()["speed_m_s"]) - 0.4) < 0.05)
    fast = client.patch(
        "/api/parameters", headers=AUTH, json={"navigation": {"nominal_speed_m_s": 99.0}}
    )
    top = max(robot["max_speed_m_s"] for robot in client.get("/api/robots").json())
    assert fast.json()["navigation"]["nominal_speed_m_s"] == top
    assert "lowered to" in fast.json()["clamped"][0]
    assert client.get("/api/status").json()["navigation"]["nominal_speed_m_s"] == top


def test_the_stream_sends_the_group_state_as_it_changes(
    small: tuple[ServiceSession, TestClient],
) -> None:
    _, client = small
    with client.websocket_connect("/api/stream", headers={"Origin": OWN_ORIGIN}) as ws:
        first = ws.receive_json()
        second = ws.receive_json()
    assert second["version"] > first["version"]
    assert len(first["x_m"]) == 3
    assert first["mode"] == "disarmed"


def test_a_service_beyond_loopback_needs_the_token_for_reads_too(tmp_path: Path) -> None:
    with served(shipped("small"), tmp_path, host="0.0.0.0") as (_, client):
        assert client.get("/api/status").status_code == 401
        assert client.get("/api/status", headers=AUTH).status_code == 200
        assert client.post("/api/emergency-stop").status_code == 200
        with pytest.raises(WebSocketDisconnect), client.websocket_connect("/api/stream") as ws:
            ws.receive_json()
        with client.websocket_connect(f"/api/stream?token={TOKEN}") as ws:
            assert "x_m" in ws.receive_json()


def test_the_console_page_and_its_files_are_served(
    small: tuple[ServiceSession, TestClient],
) -> None:
    _, client = small
    page = client.get("/")
    assert page.status_code == 200
    assert "EMERGENCY STOP" in page.text
    assert client.get("/console/console.js").headers["content-type"].startswith("text/javascript")
    assert client.get("/console/../app.py").status_code == 404
    assert client.get("/console/secret.txt").status_code == 404


def test_an_operator_drives_the_herder_and_the_group_keeps_clear_of_it(tmp_path: Path) -> None:
    with served(shipped("small"), tmp_path, herder=True) as (_, client):
        listed = client.get("/api/characters").json()
        assert [c["name"] for c in listed] == ["herder"]
        assert listed[0]["operated"] is False
        assert client.post("/api/characters/herder", json={}).status_code == 401
        both = {"velocity_xy_m_s": [1, 0], "target_xy_m": [0, 0]}
        assert client.post("/api/characters/herder", headers=AUTH, json=both).status_code == 422
        assert client.post("/api/characters/nobody", headers=AUTH, json=both).status_code == 404
        state = wait_for(lambda: (s := client.get("/api/state").json())["x_m"] and s)
        # Into the group's way, while it waits: 3 m ahead of the middle robot.
        yaw = state["yaw_rad"][1]
        ahead = [state["x_m"][1] + 3.0 * np.cos(yaw), state["y_m"][1] + 3.0 * np.sin(yaw)]
        moved = client.post("/api/characters/herder", headers=AUTH, json={"target_xy_m": ahead})
        assert moved.status_code == 200
        assert client.get("/api/characters").json()[0]["operated"] is True

        def herder_at_target() -> bool:
            herder = client.get("/api/state").json()["characters"][0]
            return bool(np.hypot(herder["x_m"] - ahead[0], herder["y_m"] - ahead[1]) < 2e-3)

        wait_for(herder_at_target)
        client.post("/api/arm", headers=AUTH)
        radius = [robot["radius_m"] for robot in client.get("/api/course").json()["robots"]]
        clearance = np.add(radius, listed[0]["radius_m"])
        closest = np.inf
        for _ in range(120):  # six seconds: the group reaches the herder and goes round it
            now = client.get("/api/state").json()
            herder = now["characters"][0]
            gaps = np.hypot(
                np.subtract(now["x_m"], herder["x_m"]), np.subtract(now["y_m"], herder["y_m"])
            )
            assert (gaps > clearance).all(), gaps
            closest = min(closest, float(gaps.min()))
            time.sleep(0.05)
        assert closest < 3.0  # the group did come to the herder
        messages = [
            e["message"] for e in client.get("/api/events").json() if e["kind"] == "character"
        ]
        assert messages == ["herder taken over by an operator"]


def test_a_course_change_is_logged_and_replay_says_it_measures_the_first(tmp_path: Path) -> None:
    with served(shipped("small"), tmp_path) as (_, client):
        narrow = client.patch("/api/parameters", headers=AUTH, json={"course": "lab_loop"})
        assert narrow.status_code == 422  # the oval's edge margin does not fit the lab loop
        assert narrow.json()["problems"][0]["key"] == "navigation.edge_margin_m"
        changed = client.patch(
            "/api/parameters",
            headers=AUTH,
            json={"course": "lab_loop", "navigation": {"edge_margin_m": 0.3}},
        )
        assert changed.json()["course"] == "lab_loop"
        assert client.get("/api/course").json()["name"] == "lab_loop"
    with (tmp_path / "telemetry.mcap").open("rb") as stream:
        courses = [
            json.loads(message.data)["course"]["name"]
            for _, channel, message in make_reader(stream).iter_messages()
            if channel.topic == "/herdsman/team"
        ]
    assert courses == ["oval", "lab_loop"]
    assert main(["replay", str(tmp_path / "telemetry.mcap"), "--out", str(tmp_path / "r")]) == 0
    notes = json.loads((tmp_path / "r" / "metrics.json").read_text())["replay"]["notes"]
    assert any("the course changed to 'lab_loop'" in note for note in notes), notes


def _hopper_lod_team(count: int) -> Team:
    data = read_toml(shipped_teams()["hopper_herd"])
    data["groups"][0].update(
        count=count,
        backend="mujoco_lod",
        options={"articulated_robots": 2, "review_period_s": 0.1, "articulated_radius_m": 50.0},
    )
    return assemble(team_from_dict(data, source_path=shipped_teams()["hopper_herd"]))


def test_an_operator_moves_the_point_of_interest_of_a_level_of_detail_team(
    tmp_path: Path,
) -> None:
    with served(_hopper_lod_team(6), tmp_path) as (session, client):
        state = wait_for(lambda: (s := client.get("/api/state").json())["x_m"] and s)
        first = {"x_m": state["x_m"][0], "y_m": state["y_m"][0], "operator": "test"}
        last = {"x_m": state["x_m"][-1], "y_m": state["y_m"][-1], "operator": "test"}
        assert client.post("/api/point-of-interest", json=first).status_code == 401

        def articulated(body: dict[str, object]) -> set[str]:
            answer = client.post("/api/point-of-interest", headers=AUTH, json=body)
            assert answer.status_code == 200
            return set(answer.json()["articulated"])

        # The two robots nearest each point run articulated after the plant's next review.
        near_first = wait_for(lambda: len(articulated(first)) == 2 and articulated(first))
        near_last = wait_for(lambda: (now := articulated(last)) != near_first and now)
        assert len(near_last) == 2
        assert session.emergency_stop_reason is None
    with served(shipped("small"), tmp_path / "small") as (_, client):
        refused = client.post("/api/point-of-interest", headers=AUTH, json={"x_m": 0, "y_m": 0})
        assert refused.status_code == 409
        assert "level of detail" in refused.json()["detail"]
