"""``herdsman emulate``: many client runs, fixed addresses, CAN over slcan, printed lines."""

from __future__ import annotations

import argparse
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.port import SerialPortHandler
from herdsman.service.emulate import EXIT_BAD_INPUT, EXIT_OK, add_arguments, parse_listen, run

LATENCY_TIMER_MS = 250.0
LINE_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


class Served:
    """A ``herdsman emulate`` child process and the lines it printed so far."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        self.process = process
        self.lines: list[str] = []

    def wait_line(self, pattern: str) -> re.Match[str]:
        """The first printed line (from now or earlier) matching ``pattern``."""
        for line in self.lines:
            if found := re.search(pattern, line):
                return found
        assert self.process.stdout is not None
        deadline = time.monotonic() + LINE_TIMEOUT_S
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                err = self.process.stderr.read() if self.process.stderr else ""
                raise AssertionError(f"emulate ended: {err}")
            self.lines.append(line.rstrip("\n"))
            if found := re.search(pattern, line):
                return found
        raise AssertionError(f"no line matching {pattern!r} in {self.lines}")


@contextmanager
def emulate(*arguments: str) -> Iterator[Served]:
    """Run ``python -m herdsman.service.emulate …``; stopped with SIGINT and reaped."""
    with subprocess.Popen(
        [sys.executable, "-m", "herdsman.service.emulate", *arguments],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as process:
        served = Served(process)
        try:
            yield served
        finally:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def ping(url: str) -> tuple[int, int, int]:
    with SerialPortHandler(url, latency_timer_ms=LATENCY_TIMER_MS) as port:
        assert port.openPort()
        result: tuple[int, int, int] = sdk.PacketHandler(2.0).ping(port, 1)
        return result


@pytest.mark.timeout(90)
def test_two_runs_one_after_another_at_the_port_base_with_connect_and_leave_lines() -> None:
    base = free_port()
    with emulate("turtles_dynamixel", "--port-base", str(base)) as served:
        endpoint = served.wait_line(r"bus 'chain': listening on (\S+)").group(1)
        assert endpoint == f"socket://127.0.0.1:{base}"
        served.wait_line(r"Ctrl-C stops the devices")
        first = ping(endpoint)
        served.wait_line(r"bus 'chain': client 127\.0\.0\.1:\d+ left")
        second = ping(endpoint)
        lines_before = len(served.lines)
        served.lines = served.lines[lines_before:]  # the second client's lines only
        served.wait_line(r"bus 'chain': client 127\.0\.0\.1:\d+ connected")
        served.wait_line(r"bus 'chain': client 127\.0\.0\.1:\d+ left")
    assert first == second == (1060, sdk.COMM_SUCCESS, 0)
    assert served.process.returncode == EXIT_OK


@pytest.mark.timeout(90)
def test_can_buses_are_served_as_slcan_adapters() -> None:
    with emulate("odrive_pair") as served:
        path = served.wait_line(r"bus 'can': listening on (/dev/pts/\d+) \(slcan\)").group(1)
        served.wait_line(r"Ctrl-C stops the devices")
        bus = can.Bus(interface="slcan", channel=path, bitrate=1_000_000, sleep_after_open=0)
        try:
            heartbeat = None
            deadline = time.monotonic() + LINE_TIMEOUT_S
            while heartbeat is None and time.monotonic() < deadline:
                message = bus.recv(0.1)
                if message is not None and message.arbitration_id == (1 << 5 | 0x01):
                    heartbeat = message
        finally:
            bus.shutdown()
        served.wait_line(r"bus 'can': client connected")
        served.wait_line(r"bus 'can': client left")
    assert heartbeat is not None
    assert served.process.returncode == EXIT_OK


def parsed(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_listen_values() -> None:
    assert parse_listen(["chain=7000", "rs485=:7001", "b=0.0.0.0:7002", "c=[::1]:7003"]) == {
        "chain": ("127.0.0.1", 7000),
        "rs485": ("127.0.0.1", 7001),
        "b": ("0.0.0.0", 7002),
        "c": ("::1", 7003),
    }
    for bad in ("chain", "chain=", "=7000", "chain=host:port", "chain=70000"):
        with pytest.raises(ValueError, match="--listen"):
            parse_listen([bad])
    with pytest.raises(ValueError, match="given twice"):
        parse_listen(["chain=1", "chain=2"])


def test_bad_addresses_are_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(parsed("turtles_dynamixel", "--listen", "chain")) == EXIT_BAD_INPUT
    assert "--listen must be BUS=HOST:PORT" in capsys.readouterr().err
    assert run(parsed("turtles_dynamixel", "--port-base", "70000")) == EXIT_BAD_INPUT
    assert "--port-base" in capsys.readouterr().err
    assert run(parsed("turtles_dynamixel", "--listen", "wheels=7000")) == EXIT_BAD_INPUT
    assert "no emulated bus of that name" in capsys.readouterr().err
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        assert run(parsed("turtles_dynamixel", "--listen", f"chain={port}")) == EXIT_BAD_INPUT
    assert "herdsman: error:" in capsys.readouterr().err
