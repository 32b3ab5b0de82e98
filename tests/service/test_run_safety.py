"""A run is operable safely: signals stop it, SIGUSR1 and the terminal key e-stop it, its
folder is locked, a closed stdout never stops it, and exit codes say how it ended.

Each test drives a real ``herdsman run`` child process, bounded by timeouts and reaped.
"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import pytest
from mcap.reader import make_reader

from herdsman.service.cli import (
    EXIT_BAD_INPUT,
    EXIT_EMERGENCY_STOP,
    EXIT_FAULTED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    main,
)

START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 90.0


def _command(team: str, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "herdsman.service.cli",
        "run",
        team,
        "--out",
        str(out),
        "--duration",
        "600",
        "--realtime",  # paced, so the run is surely still going when it is signalled
        *extra,
    ]


@contextmanager
def _child(
    command: list[str], *, stdin: int | IO[bytes] | None = subprocess.DEVNULL
) -> Iterator[subprocess.Popen[str]]:
    """A child run, killed and reaped whatever the test does."""
    process = subprocess.Popen(
        command, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=STOP_TIMEOUT_S)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def _wait_until_running(process: subprocess.Popen[str], out: Path) -> None:
    """Wait until the child's loop is writing telemetry."""
    deadline = time.monotonic() + START_TIMEOUT_S
    mcap_path = out / "telemetry.mcap"
    while time.monotonic() < deadline:
        if process.poll() is not None:
            _, stderr = process.communicate(timeout=STOP_TIMEOUT_S)
            pytest.fail(f"the run ended early ({process.returncode}): {stderr}")
        if mcap_path.exists() and mcap_path.stat().st_size > 0:
            time.sleep(1.0)  # a few cycles into the loop
            return
        time.sleep(0.2)
    pytest.fail("the run did not start writing telemetry")


def _assert_outputs_readable(out: Path) -> dict[str, object]:
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "run.png").stat().st_size > 0
    with (out / "telemetry.mcap").open("rb") as stream:
        topics = {channel.topic for _, channel, _ in make_reader(stream).iter_messages()}
    assert "/herdsman/robots" in topics
    assert not (out / "run.lock").exists()
    assert isinstance(metrics, dict)
    return metrics


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("number", "code", "reason"),
    [
        (signal.SIGTERM, 143, "SIGTERM (asked to terminate)"),
        (signal.SIGHUP, 129, "SIGHUP (the terminal hung up)"),
    ],
)
def test_sigterm_and_sighup_stop_the_run_like_ctrl_c(
    tmp_path: Path, number: int, code: int, reason: str
) -> None:
    out = tmp_path / "run"
    with _child(_command("small", out)) as process:
        _wait_until_running(process, out)
        process.send_signal(number)
        _, stderr = process.communicate(timeout=STOP_TIMEOUT_S)
    assert process.returncode == code, stderr
    assert "Traceback" not in stderr
    assert f"herdsman: stopped: {reason}" in stderr
    metrics = _assert_outputs_readable(out)
    assert metrics["stopped_early"] == reason
    assert "emergency_stop" not in metrics
    # It ran (how far depends on how busy the host is) and stopped before its 600 s.
    assert 0.0 < float(metrics["duration_s"]) < 600.0  # type: ignore[arg-type]


@pytest.mark.timeout(300)
def test_a_second_ctrl_c_during_the_stop_emergency_stops(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with _child(_command("small", out)) as process:
        _wait_until_running(process, out)
        process.send_signal(signal.SIGINT)
        assert process.stderr is not None
        deadline = time.monotonic() + STOP_TIMEOUT_S
        seen = ""
        while "herdsman: stopping:" not in seen and time.monotonic() < deadline:
            seen += process.stderr.readline()
        assert "again to emergency-stop" in seen
        process.send_signal(signal.SIGINT)
        _, rest = process.communicate(timeout=STOP_TIMEOUT_S)
    stderr = seen + rest
    assert process.returncode == EXIT_INTERRUPTED, stderr
    assert "Traceback" not in stderr
    assert "EMERGENCY STOP: second signal during stop" in stderr
    assert "herdsman: stopped: interrupted by the user (Ctrl-C)" in stderr
    metrics = _assert_outputs_readable(out)
    assert metrics["stopped_early"] == "interrupted by the user (Ctrl-C)"


@pytest.mark.timeout(300)
def test_sigusr1_emergency_stops_an_emulated_hardware_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with _child(_command("turtles_dynamixel", out, "--emulate")) as process:
        _wait_until_running(process, out)
        process.send_signal(signal.SIGUSR1)
        _, stderr = process.communicate(timeout=STOP_TIMEOUT_S)
    assert process.returncode == EXIT_EMERGENCY_STOP, stderr
    assert "Traceback" not in stderr
    assert "EMERGENCY STOP: SIGUSR1" in stderr
    metrics = _assert_outputs_readable(out)
    estop = metrics["emergency_stop"]
    assert isinstance(estop, dict)
    assert estop["reason"] == "SIGUSR1"
    assert 0.0 < estop["time_s"] < 600.0
    assert metrics["stopped_early"] == "emergency stop: SIGUSR1"


@pytest.mark.timeout(300)
def test_e_then_enter_on_the_terminal_emergency_stops(tmp_path: Path) -> None:
    out = tmp_path / "run"
    controller, terminal = pty.openpty()
    try:
        with _child(_command("turtles_dynamixel", out, "--emulate"), stdin=terminal) as process:
            _wait_until_running(process, out)
            os.write(controller, b"e\n")
            _, stderr = process.communicate(timeout=STOP_TIMEOUT_S)
    finally:
        os.close(terminal)
        os.close(controller)
    assert process.returncode == EXIT_EMERGENCY_STOP, stderr
    assert "e then Enter: emergency stop" in stderr
    assert "EMERGENCY STOP: emergency stop key (terminal)" in stderr
    metrics = _assert_outputs_readable(out)
    estop = metrics["emergency_stop"]
    assert isinstance(estop, dict)
    assert estop["reason"] == "emergency stop key (terminal)"


@pytest.mark.timeout(300)
def test_a_folder_in_use_is_refused_and_a_killed_runs_folder_needs_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    with _child(_command("small", out)) as process:
        _wait_until_running(process, out)
        assert main(["run", "small", "--out", str(out), "--duration", "1"]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert err.strip() == (
            f"herdsman: error: --out {out}: in use by another run (pid {process.pid}); wait "
            "for it to end or choose another folder"
        )
        # --force does not take a folder from a run that is still going.
        args = ["run", "small", "--out", str(out), "--duration", "1", "--force"]
        assert main(args) == EXIT_BAD_INPUT
        assert "in use by another run" in capsys.readouterr().err
        process.send_signal(signal.SIGKILL)  # no cleanup: the lock file stays behind
        process.wait(timeout=STOP_TIMEOUT_S)
    assert (out / "run.lock").exists()
    assert main(["run", "small", "--out", str(out), "--duration", "1"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "already holds a run (telemetry.mcap)" in err
    assert "--force" in err
    assert main(["run", "small", "--out", str(out), "--duration", "1", "--force"]) == EXIT_OK
    metrics = _assert_outputs_readable(out)
    assert metrics["duration_s"] == pytest.approx(1.0)


def test_an_out_that_is_a_file_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "notes.txt"
    taken.write_text("not a folder\n")
    assert main(["run", "small", "--out", str(taken), "--duration", "1"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err == f"herdsman: error: --out {taken}: exists and is not a folder\n"
    inside = taken / "run"
    assert main(["run", "small", "--out", str(inside), "--duration", "1"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith(f"herdsman: error: --out {inside}: cannot create the folder")
    assert err.count("\n") == 1


def test_an_out_that_cannot_be_written_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if os.geteuid() == 0:
        # Permissions do not stop root; sysfs refuses anyone a new folder.
        target = Path("/sys/herdsman-run-folder-test")
        if not Path("/sys").is_dir():
            pytest.skip("no /sys to refuse root a folder")
    else:
        locked = tmp_path / "read-only"
        locked.mkdir()
        locked.chmod(0o555)
        target = locked / "run"
    try:
        assert main(["run", "small", "--out", str(target), "--duration", "1"]) == EXIT_BAD_INPUT
    finally:
        if os.geteuid() != 0:
            (tmp_path / "read-only").chmod(0o755)
    err = capsys.readouterr().err
    assert err.startswith(f"herdsman: error: --out {target}: cannot create the folder: ")
    assert err.count("\n") == 1
    assert not target.exists()


@pytest.mark.timeout(300)
def test_a_closed_stdout_never_stops_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    command = [sys.executable, "-m", "herdsman.service.cli", "run", "small", "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--duration", "3"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert process.stdout is not None
        process.stdout.close()  # as `| head -1` does once it has its line
        _, stderr_bytes = process.communicate(timeout=START_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=STOP_TIMEOUT_S)
    stderr = stderr_bytes.decode()
    assert process.returncode == EXIT_OK, stderr
    assert "BrokenPipe" not in stderr
    assert "Exception ignored" not in stderr
    _assert_outputs_readable(out)


def _huge_team(tmp_path: Path, *, count: int, duration_s: float) -> Path:
    path = tmp_path / "huge.toml"
    path.write_text(
        'name = "huge"\n'
        f"duration_s = {duration_s!r}\n"
        'course = { file = "oval" }\n'
        "[[groups]]\n"
        'name = "many"\n'
        'type = "diff_drive"\n'
        f"count = {count}\n"
    )
    return path


@pytest.mark.parametrize(
    ("count", "duration_s", "hint"),
    [(1_000_000, 10.0, "at most"), (3, 1e12, "duration_s at most")],
)
def test_a_team_that_will_not_fit_is_refused_before_it_allocates(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    count: int,
    duration_s: float,
    hint: str,
) -> None:
    team = _huge_team(tmp_path, count=count, duration_s=duration_s)
    limit = ["--memory-limit", "8G"]  # the same verdict on any machine
    assert main(["check", str(team), *limit]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith(f"herdsman: error: {team}: the run needs about ")
    assert "but may use 8 GB (--memory-limit)" in err
    assert hint in err
    assert err.count("\n") == 1
    out = tmp_path / "run"
    assert main(["run", str(team), "--out", str(out), *limit]) == EXIT_BAD_INPUT
    assert "the run needs about" in capsys.readouterr().err
    assert not out.exists()


def test_a_million_robots_do_not_fit_in_half_of_this_machines_memory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from herdsman.service.resources import available_memory_bytes

    available = available_memory_bytes()
    if available is None:
        pytest.skip("no MemAvailable on this machine")
    if available > 36e9:
        pytest.skip("a million robots may fit in half of this machine's memory")
    team = _huge_team(tmp_path, count=1_000_000, duration_s=10.0)
    assert main(["check", str(team)]) == EXIT_BAD_INPUT
    assert "(50% of the available)" in capsys.readouterr().err


def test_a_run_that_ends_with_a_faulted_robot_exits_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    team = tmp_path / "faulty.toml"
    team.write_text(
        'name = "faulty"\n'
        "duration_s = 2.0\n"
        'course = { file = "oval" }\n'
        "[[groups]]\n"
        'name = "pair"\n'
        'type = "diff_drive"\n'
        "count = 2\n"
        "[[faults]]\n"
        'robot = "pair-01"\n'
        "at_s = 0.5\n"
        'reason = "drive failed"\n'
    )
    out = tmp_path / "run"
    assert main(["run", str(team), "--out", str(out)]) == EXIT_FAULTED
    assert "pair-01: fault: drive failed" in capsys.readouterr().out
    metrics = _assert_outputs_readable(out)
    assert metrics["robots_faulted"] == 1
