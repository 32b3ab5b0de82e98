"""The hardware commands end to end: run --emulate, scan, emulate + run --port."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from herdsman.config import shipped_teams
from herdsman.service.cli import EXIT_BAD_INPUT, EXIT_OK, main
from herdsman.sim_backend.devices.dynamixel.process import EmulatorProcess

TEAM = shipped_teams()["turtles_dynamixel"]


def test_run_emulate_drives_the_shipped_dynamixel_team(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["run", "turtles_dynamixel", "--emulate", "--duration", "3", "--out", str(out)])
    assert code == EXIT_OK, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["backend"] == "emulated"
    assert metrics["robots_faulted"] == 0
    assert metrics["speed_mean_m_s"] > 0.05


def test_without_emulate_a_missing_port_is_a_clear_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = main(
        [
            "run",
            "turtles_dynamixel",
            "--port",
            "chain=/dev/herdsman-no-such-port",
            "--duration",
            "1",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "/dev/herdsman-no-such-port" in err
    assert "Traceback" not in err


def test_a_port_override_must_name_a_bus(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "turtles_dynamixel", "--port", "chian=/dev/ttyUSB1"]) == EXIT_BAD_INPUT
    assert "has no bus 'chian'; buses: chain" in capsys.readouterr().err


def test_scan_finds_the_servos_of_an_emulated_chain(capsys: pytest.CaptureFixture[str]) -> None:
    # The emulator is another process, which a busy machine may not schedule at once: a
    # latency allowance far beyond a USB adapter's keeps every reply inside its timeout.
    generous = ["--latency-ms", "250"]
    with EmulatorProcess(servos=[(1, "XL430-W250"), (7, "XM430-W350")], baud_rate=57_600) as emu:
        assert emu.url is not None
        code = main(["scan", "--port", emu.url, "--baud", "1000000", "--baud", "57600", *generous])
    out = capsys.readouterr().out
    assert code == EXIT_OK
    assert "2 servo(s)" in out
    rows = [line for line in out.splitlines() if re.match(r"\s+57600\s+\d+", line)]
    assert len(rows) == 2
    assert "XL430-W250" in rows[0]
    assert "XM430-W350" in rows[1]
    assert "position" in rows[0]  # the factory operating mode
    assert " 500 " in rows[0]  # return delay time, µs


def test_scan_of_a_port_that_does_not_exist_is_a_clear_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["scan", "--port", "/dev/herdsman-no-such-port"]) == EXIT_BAD_INPUT
    assert "cannot open serial port '/dev/herdsman-no-such-port'" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_emulate_serves_the_team_and_run_connects_through_the_port_override(
    tmp_path: Path,
) -> None:
    with subprocess.Popen(
        [sys.executable, "-m", "herdsman.service.cli", "emulate", str(TEAM)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as server:
        try:
            out = _run_against(server, tmp_path)
        finally:
            server.send_signal(signal.SIGINT)
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
    assert server.returncode == EXIT_OK
    assert os.path.exists(out / "telemetry.mcap")


def _run_against(
    server: subprocess.Popen[str],
    tmp_path: Path,
    *,
    team: Path = TEAM,
    bus: str = "chain",
    endpoint_pattern: str = r"socket://\S+",
) -> Path:
    """Wait for the served endpoint, run the team against it; the run folder."""
    assert server.stdout is not None
    endpoint = None
    deadline = time.monotonic() + 30
    while endpoint is None and time.monotonic() < deadline:
        line = server.stdout.readline()
        found = re.search(rf"bus '{bus}': listening on ({endpoint_pattern})", line)
        if found:
            endpoint = found.group(1)
        assert line or server.poll() is None, server.stderr.read() if server.stderr else ""
    assert endpoint is not None
    out = tmp_path / "run"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "herdsman.service.cli",
            "run",
            str(team),
            "--port",
            f"{bus}={endpoint}",
            "--duration",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=45,
        check=False,
    )
    assert done.returncode == EXIT_OK, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["backend"] == "hardware"
    assert metrics["robots_faulted"] == 0
    return out


@pytest.mark.timeout(60)
def test_emulate_serves_modbus_rtu_drives_on_a_pseudo_terminal(tmp_path: Path) -> None:
    team = shipped_teams()["modbus_agv"]
    with subprocess.Popen(
        [sys.executable, "-m", "herdsman.service.cli", "emulate", str(team)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as server:
        try:
            _run_against(server, tmp_path, team=team, bus="rs485", endpoint_pattern=r"/dev/pts/\d+")
        finally:
            server.send_signal(signal.SIGINT)
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
    assert server.returncode == EXIT_OK
