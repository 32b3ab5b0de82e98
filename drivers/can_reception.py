"""The receiving side of a CAN bus driver that takes its frames in its own thread.

python-can hands frames over one at a time (``BusABC.recv``: no batch receive), and a
``can.Notifier`` adds a thread, a lock and a callback to each of them, and a thread
wake-up to each burst. The CAN drivers of the control cycle (CANopen, ODrive) therefore
receive in the control thread: their ``read`` takes every frame that arrived since the
last one in one pass (:meth:`CanReception.receiving`, then ``recv(0)`` until the queue is
empty) and, for CANopen, the answer to its SYNC right after sending it. Frames wait in the
interface's receive queue in between (a SocketCAN socket's buffer, python-can's virtual
queue), as they would for any reader.

One helper thread per bus covers what the control thread cannot do itself:

* **serving** (:meth:`CanReception.serving`): while a library waits in the control thread
  for frames only another thread can hand it (canopen's SDO client blocks on its own
  queue), the thread receives and dispatches every frame as a Notifier would;
* **idle draining**: when nobody has received for ``idle_after_s`` (the loop is not
  running yet, or stalls), the thread empties the receive queue, so frames never pile up
  in an interface whose queue has no bound and the handlers stay current.

Otherwise it sleeps. The control thread and the helper never receive at the same time:
both hold :attr:`CanReception.lock` while they do. A receive error in the helper (the
channel died) is kept in :attr:`CanReception.exception`; the control thread's own
``recv`` raises it directly.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, Final

__all__ = ["CanReception"]

_SERVE_RECV_S: Final = 0.005  # longest a serving receive blocks: how late serving ends
_ERROR_PAUSE_S: Final = 0.05  # after a receive error: a dead channel must not spin a core
_STOP_JOIN_S: Final = 1.0


class CanReception:
    """Who receives from one python-can bus, and when (see the module docstring).

    Args:
        dispatch: Called with every frame the helper thread receives (in that thread,
            with :attr:`lock` held); the control thread dispatches its own frames.
        name: The helper thread's name.
        idle_after_s: How long without a receive before the helper drains the queue.

    Attributes:
        lock: Held by whichever thread receives from the bus.
        exception: The last error the helper's receive raised, or ``None``.
    """

    def __init__(
        self,
        dispatch: Callable[[Any], object],
        *,
        name: str,
        idle_after_s: float = 0.1,
    ) -> None:
        self._dispatch = dispatch
        self._name = name
        self._idle_after_s = idle_after_s
        self.lock = threading.Lock()
        self.exception: BaseException | None = None
        self._bus: Any = None
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._serving = 0
        self._wake = threading.Event()
        self._last_receive_s = time.monotonic()

    @property
    def running(self) -> bool:
        """Whether the helper thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self, bus: Any) -> None:
        """Start the helper thread on ``bus`` (a python-can ``BusABC``)."""
        self.stop()
        self._bus = bus
        self._stopping = False
        self.exception = None
        self._last_receive_s = time.monotonic()
        thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread = thread
        thread.start()

    def stop(self) -> None:
        """Stop the helper thread and wait for it (idempotent)."""
        thread, self._thread = self._thread, None
        self._stopping = True
        self._wake.set()
        if thread is not None and thread is not threading.current_thread():
            thread.join(_STOP_JOIN_S)
        self._bus = None

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """Within: the helper thread receives and dispatches every frame as it comes.

        Nests. Leaving waits for nothing; the helper's receive in progress ends within a
        few milliseconds, and the next :meth:`receiving` waits for it.
        """
        self._serving += 1
        self._wake.set()
        try:
            yield
        finally:
            self._serving -= 1

    @contextlib.contextmanager
    def receiving(self) -> Iterator[None]:
        """Within: the calling thread is the bus's one receiver (:attr:`lock` held)."""
        with self.lock:
            try:
                yield
            finally:
                self._last_receive_s = time.monotonic()

    def check(self) -> None:
        """Raise what ended the helper's receiving, if anything did (then forget it).

        Raises:
            BaseException: the helper's receive error.
        """
        error = self.exception
        if error is not None:
            self.exception = None
            raise error

    # -- the helper thread ------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stopping:
            bus = self._bus
            if bus is None:
                return
            if self._serving:
                with self.lock:
                    self._receive(bus, _SERVE_RECV_S, once=True)
                continue
            self._wake.wait(self._idle_after_s)
            self._wake.clear()
            if self._stopping or self._serving:
                continue
            if time.monotonic() - self._last_receive_s < self._idle_after_s:
                continue
            if self.lock.acquire(blocking=False):
                try:
                    self._receive(bus, 0.0, once=False)
                finally:
                    self._last_receive_s = time.monotonic()
                    self.lock.release()

    def _receive(self, bus: Any, timeout_s: float, *, once: bool) -> None:
        """Receive and dispatch (lock held): one frame, or until the queue is empty."""
        try:
            while not self._stopping:
                message = bus.recv(timeout_s)
                if message is None:
                    return
                self._dispatch(message)
                if once:
                    return
        except Exception as err:  # the helper must outlive a dead channel; the driver sees it
            self.exception = err
            time.sleep(_ERROR_PAUSE_S)
