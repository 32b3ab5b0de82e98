"""Start and stop a served emulator in a separate process, without leaking it.

Example::

    with EmulatorProcess(ids=[1, 2], model="XM430-W350", transport="pty") as emulator:
        port = dynamixel_sdk.PortHandler(emulator.url)   # /dev/pts/N
        ...

The child runs ``python -m sim_backend.devices.dynamixel … --exit-on-stdin-eof`` with a
pipe on its standard input: if this process dies, the pipe closes and the child exits too.
:meth:`EmulatorProcess.stop` (also run on leaving the ``with`` block) sends SIGTERM, waits,
kills if it must, and closes every pipe.
"""

from __future__ import annotations

import os
import selectors
import subprocess
import sys
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Literal

__all__ = ["EmulatorProcess", "EmulatorStartError"]


class EmulatorStartError(RuntimeError):
    """The emulator process exited or said nothing before it was ready."""


class EmulatorProcess:
    """A served emulator in a child process.

    Args:
        ids: Servo IDs, all of ``model``.
        model: Model name (``"XM430-W350"``).
        transport: ``"pty"`` or ``"tcp"``.
        tcp_port: TCP port (0: any free one).
        servos: Extra ``(id, model)`` servos of other models.
        baud_rate: The servos' baud rate.
        wire_time: Delay replies by wire time and return delay.
        firmware_version: Firmware the servos report (``None``: the model's default).
        return_delay_us: The servos' Return Delay Time.
        seed: Seed of the chain's fault draws.
        startup_timeout_s: How long to wait for the ``listening`` line.

    Attributes:
        url: Where it listens: a pty path (for ``dynamixel_sdk.PortHandler``) or
            ``socket://127.0.0.1:PORT`` (for ``SerialPortHandler``); ``None`` until started.
    """

    def __init__(
        self,
        *,
        ids: Sequence[int] = (),
        model: str = "XM430-W350",
        transport: Literal["pty", "tcp"] = "pty",
        tcp_port: int = 0,
        servos: Sequence[tuple[int, str]] = (),
        baud_rate: int = 1_000_000,
        wire_time: bool = False,
        firmware_version: int | None = None,
        return_delay_us: float = 500.0,
        seed: int = 0,
        startup_timeout_s: float = 20.0,
    ) -> None:
        command = [
            sys.executable,
            "-m",
            "herdsman.sim_backend.devices.dynamixel",
            "--exit-on-stdin-eof",
        ]
        if ids:
            command += ["--ids", *map(str, ids), "--model", model]
        for device_id, servo_model in servos:
            command += ["--servo", f"{device_id}={servo_model}"]
        command += ["--pty"] if transport == "pty" else ["--tcp", str(tcp_port)]
        command += ["--baud", str(baud_rate), "--seed", str(seed)]
        command += ["--return-delay-us", str(return_delay_us)]
        if firmware_version is not None:
            command += ["--firmware", str(firmware_version)]
        if wire_time:
            command.append("--wire-time")
        self.command = command
        self.startup_timeout_s = startup_timeout_s
        self.url: str | None = None
        self._process: subprocess.Popen[bytes] | None = None

    @property
    def running(self) -> bool:
        """Whether the child process is alive."""
        return self._process is not None and self._process.poll() is None

    @property
    def pid(self) -> int | None:
        """The child's process id, or ``None`` when not started."""
        return None if self._process is None else self._process.pid

    def start(self) -> str:
        """Start the child and wait until it listens; returns :attr:`url`.

        Raises:
            EmulatorStartError: It exited, or printed no ``listening`` line in time (its
                standard error in the message).
        """
        if self._process is not None:
            raise EmulatorStartError("emulator process already started")
        self._process = subprocess.Popen(
            self.command,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            close_fds=True,
        )
        try:
            line = self._read_line()
        except EmulatorStartError:
            self.stop()
            raise
        where = line.removeprefix("listening ")
        if where.startswith("pty="):
            self.url = where.removeprefix("pty=")
        elif where.startswith("tcp="):
            self.url = "socket://" + where.removeprefix("tcp=")
        else:
            self.stop()
            raise EmulatorStartError(f"unexpected emulator output: {line!r}")
        return self.url

    def _read_line(self) -> str:
        process = self._process
        if process is None or process.stdout is None:
            raise EmulatorStartError("emulator process not started")
        deadline = time.monotonic() + self.startup_timeout_s
        buffer = b""
        with selectors.DefaultSelector() as selector:
            selector.register(process.stdout, selectors.EVENT_READ)
            while b"\n" not in buffer:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise EmulatorStartError(
                        f"emulator printed no 'listening' line in {self.startup_timeout_s} s"
                    )
                if not selector.select(remaining):
                    continue
                chunk = os.read(process.stdout.fileno(), 4096)
                if not chunk:
                    raise EmulatorStartError(
                        f"emulator exited with {process.wait()}: {self._stderr()}"
                    )
                buffer += chunk
        return buffer.split(b"\n", 1)[0].decode().strip()

    def _stderr(self) -> str:
        process = self._process
        if process is None or process.stderr is None:
            return ""
        try:
            return process.stderr.read().decode(errors="replace").strip()
        except (OSError, ValueError):
            return ""

    def stop(self, *, timeout_s: float = 5.0) -> int | None:
        """Stop the child (SIGTERM, then SIGKILL), close its pipes; its exit code (safe twice)."""
        process = self._process
        if process is None:
            return None
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for pipe in (process.stdin, process.stdout, process.stderr):
            if pipe is not None:
                pipe.close()
        return process.returncode

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()
