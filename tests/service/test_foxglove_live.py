"""The live Foxglove server: a WebSocket client connects, is advertised and receives the group.

The client is the ``websockets`` package speaking the Foxglove WebSocket protocol as its
specification (foxglove/ws-protocol, ``docs/spec.md``) describes it: JSON ``serverInfo``
and ``advertise`` messages, a JSON ``subscribe`` request, and binary *message data* frames
(opcode 0x01, the subscription id as a little-endian uint32, the log time as a uint64, the
payload). The foxglove-sdk's server speaks it under the subprotocol ``foxglove.sdk.v1``.

The SDK starts one process-wide runtime (its epoll and socket descriptors stay open for the
life of the process) with the first server: the session and the server are a module
fixture, started before any test counts descriptors.
"""

from __future__ import annotations

import asyncio
import json
import re
import signal
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import websockets

from herdsman.config import load_team, shipped_teams
from herdsman.service.assembly import assemble
from herdsman.service.cli import EXIT_BAD_INPUT, main
from herdsman.service.foxglove_live import FoxgloveLive
from herdsman.service.operation.session import ServiceSession

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_DATA_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
TOPICS = {"/herdsman/poses", "/herdsman/scene", "/herdsman/group", "/herdsman/status"}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServiceSession, int]]:
    """A served small team (disarmed, its loop running) and its Foxglove server's port."""
    team = assemble(load_team(shipped_teams()["small"]))
    session = ServiceSession(team, tmp_path_factory.mktemp("foxglove"))
    session.start()
    try:
        with FoxgloveLive(session, host="127.0.0.1", port=0, rate_hz=10.0) as server:
            yield session, server.port
    finally:
        session.close()


async def _advertised(connection: Any) -> tuple[dict[str, Any], dict[int, dict[str, Any]]]:
    """The server's info and its channels by id, as the first messages announce them."""
    info: dict[str, Any] = {}
    channels: dict[int, dict[str, Any]] = {}
    while not info or {c["topic"] for c in channels.values()} < TOPICS:
        message = json.loads(await asyncio.wait_for(connection.recv(), timeout=10))
        if message["op"] == "serverInfo":
            info = message
        elif message["op"] == "advertise":
            channels.update({channel["id"]: channel for channel in message["channels"]})
    return info, channels


async def _subscribe_and_collect(
    port: int, *, until: Any, timeout_s: float = 15.0
) -> tuple[dict[str, Any], dict[int, dict[str, Any]], dict[str, list[bytes]], list[dict[str, Any]]]:
    """Connect, subscribe to every channel, keep payloads by topic until ``until(payloads)``.

    Also returns the JSON messages the server sent after subscribing (status messages).
    """
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info, channels = await _advertised(ws)
        by_subscription = {index: channels[cid]["topic"] for index, cid in enumerate(channels)}
        subscriptions = [{"id": index, "channelId": cid} for index, cid in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        payloads: dict[str, list[bytes]] = {topic: [] for topic in TOPICS}
        texts: list[dict[str, Any]] = []

        async def collect() -> None:
            while not until(payloads):
                frame = await ws.recv()
                if isinstance(frame, str):
                    texts.append(json.loads(frame))
                    continue
                opcode, subscription, _ = _DATA_HEADER.unpack_from(frame)
                assert opcode == MESSAGE_DATA
                payloads[by_subscription[subscription]].append(frame[_DATA_HEADER.size :])

        await asyncio.wait_for(collect(), timeout=timeout_s)
    return info, channels, payloads, texts


def test_the_server_is_read_only_and_advertises_the_groups_channels(
    live: tuple[ServiceSession, int],
) -> None:
    _, port = live

    async def connect() -> tuple[dict[str, Any], dict[int, dict[str, Any]]]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
            return await _advertised(ws)

    info, channels = asyncio.run(connect())
    assert info["capabilities"] == []  # no clientPublish, services, parameters
    by_topic = {channel["topic"]: channel for channel in channels.values()}
    assert by_topic["/herdsman/poses"]["schemaName"] == "foxglove.PosesInFrame"
    assert by_topic["/herdsman/poses"]["encoding"] == "protobuf"
    assert by_topic["/herdsman/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic["/herdsman/group"]["encoding"] == "json"
    assert by_topic["/herdsman/status"]["encoding"] == "json"


def test_a_subscriber_receives_poses_the_scene_with_the_course_and_the_status(
    live: tuple[ServiceSession, int],
) -> None:
    session, port = live

    def enough(payloads: dict[str, list[bytes]]) -> bool:
        course_seen = any(b"course" in payload for payload in payloads["/herdsman/scene"])
        return course_seen and all(len(payloads[topic]) >= 2 for topic in TOPICS)

    _, _, payloads, _ = asyncio.run(_subscribe_and_collect(port, until=enough))
    n_robots = session.team.spec.n_robots
    group = json.loads(payloads["/herdsman/group"][-1])
    assert group["mode"] == "disarmed"
    assert len(group["x_m"]) == n_robots
    assert group["health"] == ["ok"] * n_robots
    status = json.loads(payloads["/herdsman/status"][-1])
    assert status["team"] == "small"
    assert status["robots"] == {"ok": n_robots, "stale": 0, "fault": 0}
    # Protobuf: frame_id is field 2 of PosesInFrame, a length-delimited "world".
    assert b"\x12\x05world" in payloads["/herdsman/poses"][-1]
    assert any(b"robots" in payload for payload in payloads["/herdsman/scene"])
    # A state is published once: the plant times of the group messages never repeat.
    times = [json.loads(payload)["time_s"] for payload in payloads["/herdsman/group"]]
    assert len(set(times)) == len(times)


def test_a_client_that_tries_to_publish_is_refused(live: tuple[ServiceSession, int]) -> None:
    _, port = live

    async def publish() -> list[dict[str, Any]]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
            await _advertised(ws)
            channel = {"id": 1, "topic": "/cmd_vel", "encoding": "json", "schemaName": "x"}
            await ws.send(json.dumps({"op": "advertise", "channels": [channel]}))
            answers: list[dict[str, Any]] = []
            while not any(a.get("op") == "status" for a in answers):
                frame = await asyncio.wait_for(ws.recv(), timeout=10)
                if isinstance(frame, str):
                    answers.append(json.loads(frame))
            return answers

    status = next(a for a in asyncio.run(publish()) if a["op"] == "status")
    assert status["level"] == 2  # error
    assert "clientPublish" in status["message"]


def test_a_bad_foxglove_port_is_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "small", "--foxglove-port", "70000"]) == EXIT_BAD_INPUT
    assert "--foxglove-port must be 0-65535" in capsys.readouterr().err


def test_herdsman_serve_prints_the_foxglove_address_and_serves_it(tmp_path: Path) -> None:
    process = subprocess.Popen(
        [
            *(sys.executable, "-m", "herdsman", "serve", "small", "--out", str(tmp_path / "s")),
            *("--http-port", "0", "--foxglove-port", "0"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        port = 0
        for line in process.stdout:
            found = re.search(r"foxglove\s+ws://127\.0\.0\.1:(\d+)\s+\(read-only", line)
            if found:
                port = int(found.group(1))
                break
        assert port, process.stderr.read() if process.stderr else "no foxglove line"
        _, _, payloads, _ = asyncio.run(
            _subscribe_and_collect(port, until=lambda p: bool(p["/herdsman/group"]))
        )
        assert json.loads(payloads["/herdsman/group"][0])["mode"] == "disarmed"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()
