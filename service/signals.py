"""How a running team answers signals and the operator's emergency-stop key.

==========================  ======================================================
event                       what the run does
==========================  ======================================================
SIGINT (Ctrl-C), SIGTERM,   a controlled stop: the loop ends after its cycle, the
SIGHUP                      plant is stopped safely, every output is written, one
                            line says why; the exit code is 128 + the signal number
a second of those while     ``plant.emergency_stop("second signal during stop")``
the run is stopping
SIGUSR1                     ``plant.emergency_stop("SIGUSR1")``
``e`` then Enter on the     ``plant.emergency_stop("emergency stop key (terminal)")``
terminal (stdin a tty)
==========================  ======================================================

An emergency stop is latched on the plant; the control loop sees the latch, sends nothing
more and ends the run, whose outputs are written as after any stop.

Handlers run in the main thread between two Python operations, possibly while the main
thread holds a bus's port lock in the middle of a transaction; so the emergency stop is
sent from a thread of its own, which takes each port lock right after the transaction in
flight. The run waits for that thread before it deactivates the plant.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Final, Protocol, Self, TextIO

STOP_REASONS: Final[dict[int, str]] = {
    signal.SIGINT: "interrupted by the user (Ctrl-C)",
    signal.SIGTERM: "SIGTERM (asked to terminate)",
    signal.SIGHUP: "SIGHUP (the terminal hung up)",
}
"""The controlled-stop signals and the reason each gives the run."""

ESTOP_SIGNAL: Final = signal.SIGUSR1
SECOND_SIGNAL_REASON: Final = "second signal during stop"
TERMINAL_KEY: Final = "e"
TERMINAL_KEY_REASON: Final = "emergency stop key (terminal)"

_ESTOP_JOIN_TIMEOUT_S: Final = 30.0
_KEY_POLL_S: Final = 0.2


class EmergencyStoppable(Protocol):
    """The part of a plant the handlers use."""

    def emergency_stop(self, reason: str) -> None:
        """Stop every actuator now and latch; never raises."""
        ...


class StoppableLoop(Protocol):
    """The part of the control loop the handlers use."""

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to stop after its current cycle."""
        ...


class RunSignals:
    """Signal handlers (and the terminal's e-stop key) for one run, as a context manager.

    Entering installs the handlers for SIGINT, SIGTERM, SIGHUP and SIGUSR1 (and, with a
    ``terminal``, starts the thread that watches it for the e-stop key); leaving puts the
    previous handlers back, waits for an emergency stop in flight and stops the watcher.
    Only the main thread may enter (Python delivers signals there).

    Args:
        terminal: A terminal to watch for ``e`` then Enter, or ``None``.
        on_emergency_stop: Called (from the e-stop thread) with the reason, once the plant's
            first emergency stop has returned; e.g. to print a line.
        notice_fd: File descriptor the first stop signal's "stopping" line goes to, or
            ``None`` for none.
    """

    def __init__(
        self,
        *,
        terminal: TextIO | None = None,
        on_emergency_stop: Callable[[str], None] | None = None,
        notice_fd: int | None = None,
    ) -> None:
        self._terminal = terminal
        self._notice_fd = notice_fd
        self._on_emergency_stop = on_emergency_stop
        self._lock = threading.Lock()
        self._plant: EmergencyStoppable | None = None
        self._loop: StoppableLoop | None = None
        self._stop_signal: int | None = None
        self._estop_reason: str | None = None
        self._estop_threads: list[threading.Thread] = []
        self._previous: dict[int, Callable[[int, FrameType | None], object] | int | None] = {}
        self._closing = threading.Event()
        self._watcher: threading.Thread | None = None

    @property
    def stop_signal(self) -> int | None:
        """The first controlled-stop signal received, or ``None``."""
        return self._stop_signal

    @property
    def stop_reason(self) -> str | None:
        """The reason the first controlled-stop signal gave, or ``None``."""
        return None if self._stop_signal is None else STOP_REASONS[self._stop_signal]

    @property
    def emergency_stop_reason(self) -> str | None:
        """The reason of the first emergency stop these handlers sent, or ``None``."""
        return self._estop_reason

    def attach_plant(self, plant: EmergencyStoppable) -> None:
        """Send emergency stops to ``plant`` from now on (and one requested before it)."""
        with self._lock:
            self._plant = plant
            pending = self._estop_reason
        if pending is not None:
            self._send_emergency_stop(pending)

    def attach_loop(self, loop: StoppableLoop) -> None:
        """Send stop requests to ``loop`` from now on (and one requested before it)."""
        self._loop = loop
        if self._stop_signal is not None:
            loop.request_stop(STOP_REASONS[self._stop_signal])

    def wait_for_emergency_stop(self) -> None:
        """Wait until an emergency stop in flight has returned (bounded)."""
        for thread in list(self._estop_threads):
            thread.join(_ESTOP_JOIN_TIMEOUT_S)

    def emergency_stop(self, reason: str) -> None:
        """Emergency-stop the attached plant (later, once attached, if none is yet)."""
        with self._lock:
            if self._estop_reason is None:
                self._estop_reason = reason
            plant = self._plant
        if plant is not None:
            self._send_emergency_stop(reason)

    def __enter__(self) -> Self:
        for number in (*STOP_REASONS, ESTOP_SIGNAL):
            self._previous[number] = signal.signal(number, self._on_signal)
        if self._terminal is not None:
            self._watcher = threading.Thread(
                target=self._watch_terminal, name="herdsman-estop-key", daemon=True
            )
            self._watcher.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.wait_for_emergency_stop()
        self._closing.set()
        if self._watcher is not None:
            self._watcher.join(_KEY_POLL_S * 10)
        for number, previous in self._previous.items():
            signal.signal(number, previous)
        self._previous.clear()

    def _on_signal(self, number: int, frame: FrameType | None) -> None:
        if number == ESTOP_SIGNAL:
            self.emergency_stop("SIGUSR1")
            return
        if self._stop_signal is not None:
            self.emergency_stop(SECOND_SIGNAL_REASON)
            if self._plant is None:
                # Nothing to stop yet: a second signal during setup means "now".
                raise KeyboardInterrupt(SECOND_SIGNAL_REASON)
            return
        self._stop_signal = number
        if self._loop is not None:
            self._loop.request_stop(STOP_REASONS[number])
        if self._notice_fd is not None:
            # os.write, not the buffered stream: the main thread may be inside a write to
            # that stream, and a buffered write re-entered from a handler raises.
            notice = f"herdsman: stopping: {STOP_REASONS[number]}; again to emergency-stop\n"
            with contextlib.suppress(OSError):  # a closed stderr must not stop the stop
                os.write(self._notice_fd, notice.encode())

    def _send_emergency_stop(self, reason: str) -> None:
        plant = self._plant
        assert plant is not None

        announce = not self._estop_threads
        callback = self._on_emergency_stop

        def stop() -> None:
            plant.emergency_stop(reason)
            if announce and callback is not None:
                callback(reason)

        thread = threading.Thread(target=stop, name="herdsman-estop", daemon=True)
        self._estop_threads.append(thread)
        thread.start()

    def _watch_terminal(self) -> None:
        terminal = self._terminal
        assert terminal is not None
        while not self._closing.is_set():
            try:
                ready, _, _ = select.select([terminal], [], [], _KEY_POLL_S)
                if not ready:
                    continue
                line = terminal.readline()
            except (OSError, ValueError):  # the terminal went away or was closed
                return
            if not line:  # end of input
                return
            if line.strip().lower() == TERMINAL_KEY:
                self.emergency_stop(TERMINAL_KEY_REASON)


def stdin_terminal() -> TextIO | None:
    """Standard input when it is a terminal (the e-stop key's source), else ``None``."""
    stdin = sys.stdin
    try:
        return stdin if stdin is not None and stdin.isatty() else None
    except ValueError:  # closed
        return None
