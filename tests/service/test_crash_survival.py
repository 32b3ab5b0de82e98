"""Telemetry survives a crash: real ``herdsman run`` processes killed at random moments.

After ``kill -9`` the standard MCAP reader, ``make_reader(f).iter_messages()``, must read
the file (no footer, no summary: the reader falls back to reading it from the start) with
every message up to about a second before the kill, each one intact. After a normal stop
the file is complete and indexed.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from random import Random
from typing import IO

import pytest
from mcap.reader import make_reader

from herdsman.config import load_team, shipped_teams

# Telemetry committed at least this long (wall time) before a kill must be in the file:
# a commit every half second, a telemetry tick, and room for a busy host.
LOST_AT_MOST_S = 1.5


def _run(team: str, out: Path, *extra: str, realtime: bool = True) -> subprocess.Popen[bytes]:
    command = [sys.executable, "-m", "herdsman", "run", str(shipped_teams()[team])]
    command += ["--out", str(out), *extra]
    if realtime:
        command.append("--realtime")  # paced, so plant time follows the wall clock
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _reap(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.kill()
    process.wait(timeout=30)
    if process.stderr is not None:
        process.stderr.close()


def _stderr(process: subprocess.Popen[bytes]) -> str:
    stderr: IO[bytes] | None = process.stderr
    return stderr.read().decode(errors="replace") if stderr is not None else ""


def _messages(path: Path) -> list[tuple[str, bytes]]:
    """Every message the standard (seeking) reader yields, as (topic, data)."""
    with path.open("rb") as stream:
        return [(c.topic, m.data) for _, c, m in make_reader(stream).iter_messages()]


def _robot_times_s(messages: list[tuple[str, bytes]]) -> list[float]:
    return [json.loads(data)["time_s"] for topic, data in messages if topic == "/herdsman/robots"]


def _wait_for_telemetry(process: subprocess.Popen[bytes], path: Path) -> float:
    """Wait until the run's file holds robot samples; returns the last sample's plant time."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"run ended early: {_stderr(process)}")
        if path.exists():
            try:
                times = _robot_times_s(_messages(path))
            except Exception:  # read while a commit moves the file's end
                times = []
            if times:
                return times[-1]
        time.sleep(0.1)
    pytest.fail("no telemetry within 90 s")


def _protobuf_fields(data: bytes) -> list[tuple[int, bytes | int]]:
    """Top-level fields of a protobuf message; raises ValueError if it does not parse whole."""
    fields: list[tuple[int, bytes | int]] = []
    offset = 0

    def varint() -> int:
        nonlocal offset
        value = shift = 0
        while True:
            if offset >= len(data):
                raise ValueError("varint cut off")
            byte = data[offset]
            offset += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if not byte & 0x80:
                return value

    while offset < len(data):
        key = varint()
        number, wire_type = key >> 3, key & 7
        if wire_type == 0:
            fields.append((number, varint()))
            continue
        size = {1: 8, 5: 4}.get(wire_type)
        if wire_type == 2:
            size = varint()
        if size is None or offset + size > len(data):
            raise ValueError(f"field {number} of wire type {wire_type} does not fit")
        fields.append((number, data[offset : offset + size]))
        offset += size
    return fields


def _check_intact(messages: list[tuple[str, bytes]], n_robots: int, telemetry_hz: float) -> None:
    """Every message decodes; robot samples follow the schedule, in order."""
    assert [topic for topic, _ in messages].count("/herdsman/team") == 1
    for topic, data in messages:
        if topic == "/herdsman/poses":
            fields = _protobuf_fields(data)
            assert (2, b"world") in fields  # frame_id
            assert sum(1 for number, _ in fields if number == 3) == min(n_robots, 1000)
        else:
            sample = json.loads(data)
            if topic == "/herdsman/robots":
                assert len(sample["x_m"]) == n_robots
    times = _robot_times_s(messages)
    # Samples follow the control schedule: one per telemetry period, or a whole number of
    # periods where a paced loop that overran dropped the ticks already lost (a busy
    # host). Never a sample out of order or off the schedule.
    periods = [(later - earlier) * telemetry_hz for earlier, later in itertools.pairwise(times)]
    assert all(round(count) >= 1 and abs(count - round(count)) < 1e-6 for count in periods), (
        "a sample is off the schedule"
    )


@pytest.mark.timeout(120)
def test_runs_killed_at_random_moments_keep_all_but_the_last_second(tmp_path: Path) -> None:
    team = load_team(shipped_teams()["small"])
    random = Random(20261225)
    for kill in range(4):
        out = tmp_path / f"run{kill}"
        path = out / "telemetry.mcap"
        process = _run("small", out, "--duration", "600")
        try:
            ready_s = _wait_for_telemetry(process, path)
            ready_wall_s = time.monotonic()
            time.sleep(random.uniform(0.2, 3.0))
            running_s = time.monotonic() - ready_wall_s
            os.kill(process.pid, signal.SIGKILL)  # no cleanup, no footer: a crash
            process.wait(timeout=30)
        finally:
            _reap(process)
        assert process.returncode == -signal.SIGKILL
        messages = _messages(path)
        times = _robot_times_s(messages)
        n_robots = len(json.loads(next(d for t, d in messages if t == "/herdsman/robots"))["x_m"])
        _check_intact(messages, n_robots, team.rates.telemetry_hz)
        # Plant time follows the wall clock (allow a quarter slower on a busy host).
        expected_s = ready_s + 0.75 * running_s - LOST_AT_MOST_S
        assert times[-1] >= expected_s, (kill, times[-1], ready_s, running_s)
        assert len(times) >= expected_s * team.rates.telemetry_hz


@pytest.mark.timeout(120)
def test_a_run_killed_while_writing_fast_keeps_a_readable_file(tmp_path: Path) -> None:
    # As fast as possible with 200 robots: commits and file growth all the time.
    team = load_team(shipped_teams()["corridor"])
    out = tmp_path / "run"
    path = out / "telemetry.mcap"
    process = _run("corridor", out, "--duration", "600", realtime=False)
    try:
        _wait_for_telemetry(process, path)
        seen = len(_messages(path))
        time.sleep(Random(7).uniform(1.0, 2.5))
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        _reap(process)
    messages = _messages(path)
    assert len(messages) > seen  # what was committed before stays, more came after
    _check_intact(messages, 200, team.rates.telemetry_hz)


@pytest.mark.timeout(120)
def test_a_finished_run_leaves_a_complete_indexed_file(tmp_path: Path) -> None:
    team = load_team(shipped_teams()["small"])
    out = tmp_path / "run"
    process = _run("small", out, "--duration", "3", realtime=False)
    try:
        assert process.wait(timeout=90) == 0, _stderr(process)
    finally:
        _reap(process)
    path = out / "telemetry.mcap"
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.chunk_indexes
        messages = [(c.topic, m.data) for _, c, m in reader.iter_messages()]
    assert summary.statistics.message_count == len(messages)
    assert {c.topic for c in summary.channels.values()} >= {
        "/herdsman/team",
        "/herdsman/robots",
        "/herdsman/poses",
        "/herdsman/cycle",
        "/herdsman/events",
    }
    n_robots = len(json.loads(next(d for t, d in messages if t == "/herdsman/robots"))["x_m"])
    _check_intact(messages, n_robots, team.rates.telemetry_hz)
    assert len(_robot_times_s(messages)) == round(3 * team.rates.telemetry_hz)


@pytest.mark.timeout(120)
def test_sigterm_stops_the_run_like_ctrl_c_and_finishes_the_telemetry(tmp_path: Path) -> None:
    out = tmp_path / "run"
    path = out / "telemetry.mcap"
    process = _run("small", out, "--duration", "600")
    try:
        _wait_for_telemetry(process, path)
        time.sleep(1.0)
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=60)
    finally:
        _reap(process)
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        count = sum(1 for _ in reader.iter_messages())
    assert count > 1  # readable in any case
    assert summary is not None, "SIGTERM ended the run without finishing its telemetry"


@pytest.mark.timeout(180)
def test_ctrl_c_stops_the_run_safely_and_still_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "herdsman.service.cli",
            "run",
            str(shipped_teams()["small"]),
            "--out",
            str(out),
            "--duration",
            "600",
            "--realtime",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (out / "telemetry.mcap").exists():
            time.sleep(0.2)
        time.sleep(2.0)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=30)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped_early"] == "interrupted by the user (Ctrl-C)"
    assert 1.0 < metrics["duration_s"] < 600.0
    assert (out / "run.png").stat().st_size > 0
    assert "metrics" in stdout
