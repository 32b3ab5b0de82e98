"""Telemetry survives a crash: a run killed mid-way leaves a readable MCAP prefix."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from herdsman.config import shipped_teams


def _messages_before_truncation(path: Path) -> dict[str, list[bytes]]:
    """Every complete message of a possibly truncated MCAP file, by topic."""
    topics: dict[int, str] = {}
    out: dict[str, list[bytes]] = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    out.setdefault(topics[record.channel_id], []).append(record.data)
        except Exception:  # the cut-off record at the end of a killed run
            pass
    return out


@pytest.mark.timeout(180)
def test_a_killed_run_keeps_the_telemetry_written_before_the_kill(tmp_path: Path) -> None:
    out = tmp_path / "run"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "herdsman.service.cli",
            "run",
            str(shipped_teams()["corridor"]),
            "--out",
            str(out),
            "--duration",
            "600",
            "--realtime",  # paced, so the run is surely still going when it is killed
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        # Wait until the run has been going for a few seconds of telemetry.
        deadline = time.monotonic() + 120
        mcap_path = out / "telemetry.mcap"
        while time.monotonic() < deadline:
            if process.poll() is not None:
                pytest.fail(f"run ended early: {process.stderr.read().decode()}")  # type: ignore[union-attr]
            if mcap_path.exists() and mcap_path.stat().st_size > 64 * 1024:
                break
            time.sleep(0.2)
        time.sleep(2.0)
        os.kill(process.pid, signal.SIGKILL)  # no cleanup, no footer: a crash
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
        if process.stderr is not None:
            process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    messages = _messages_before_truncation(out / "telemetry.mcap")
    assert len(messages.get("/herdsman/team", [])) == 1
    robots = messages.get("/herdsman/robots", [])
    assert len(robots) >= 5  # at 10 Hz, several seconds survived the kill
    last = json.loads(robots[-1])
    assert len(last["x_m"]) == 200
    assert last["time_s"] > 1.0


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
