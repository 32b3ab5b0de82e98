"""Transports that put an emulated servo chain (:class:`.chain.ServoChain`) on a "wire".

:class:`InProcessSerial` is a pyserial-compatible object for unit tests and in-process HIL:
no threads, no file descriptors. Writing a request runs the chain at once; the reply bytes
are then readable either immediately or, in *wire-time mode*, only after the time a real
bus would take: the request's own transmission, then for each status packet the servo's
Return Delay Time and the packet's transmission at the port's baud rate (8N1, 10 bits a
byte). Consecutive requests queue behind each other on the line, so a SYNC_WRITE followed by
a SYNC_READ costs both transmissions, as on a half-duplex bus. Reads poll (the Dynamixel SDK
busy-waits on ``read``), so a short wait is spent spinning on ``time.perf_counter``.

:func:`schedule_replies` is the timing rule, shared with the served transports of
:mod:`herdsman.sim_backend.devices.dynamixel.servers`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from types import TracebackType

import serial

from herdsman.sim_backend.devices.dynamixel.chain import ReplyChunk, ServoChain, wire_time_s
from herdsman.sim_backend.devices.pacing import wait_until

__all__ = ["InProcessSerial", "schedule_replies", "wait_until"]


def schedule_replies(
    chunks: Sequence[ReplyChunk],
    *,
    start_s: float,
    request_bytes: int,
    baud_rate: int,
    wire_time: bool,
) -> tuple[list[tuple[float, bytes]], float]:
    """When each reply chunk has fully arrived at the bus master.

    Args:
        chunks: The chain's replies, in bus order.
        start_s: When the request starts going out (the line is free).
        request_bytes: Length of the request.
        baud_rate: Line speed.
        wire_time: Model transmission and return delays; otherwise only injected delays.

    Returns:
        ``[(arrival_s, data), …]`` and the time the line is free again.
    """
    now = start_s + (wire_time_s(request_bytes, baud_rate) if wire_time else 0.0)
    out: list[tuple[float, bytes]] = []
    for chunk in chunks:
        now += chunk.extra_delay_s
        if wire_time:
            now += chunk.return_delay_s + wire_time_s(len(chunk.data), baud_rate)
        out.append((now, chunk.data))
    return out, now


class InProcessSerial:
    """A pyserial-like port wired to a servo chain in the same process.

    Implements what dynamixel-sdk's ``PortHandler`` uses: ``port``, ``baudrate``,
    ``timeout``, ``is_open``, ``open``, ``close``, ``write``, ``read``, ``in_waiting``,
    ``reset_input_buffer``, ``reset_output_buffer`` and ``flush``.

    Args:
        chain: The emulated servos.
        port: Name reported as ``port``.
        baudrate: Line speed (wire-time mode, and servos set to another speed do not hear).
        timeout: ``read`` timeout in seconds: 0 returns what has arrived, ``None`` waits for
            ``size`` bytes or the last scheduled reply.
        clock: Time given to the chain (simulated time under HIL; default wall time).
        wire_time: Make replies arrive after their wire time and return delay.
        auto_advance: Advance the chain to ``clock()`` before each request.
        check_baud_rate: Pass ``baudrate`` to the chain (servos at another speed stay deaf).

    Attributes:
        chain: The emulated servos.
        bytes_written: Bytes written since construction.
        bytes_read: Bytes read since construction.
    """

    def __init__(
        self,
        chain: ServoChain,
        *,
        port: str = "emulated://dynamixel",
        baudrate: int = 1_000_000,
        timeout: float | None = 0.0,
        clock: Callable[[], float] = time.monotonic,
        wire_time: bool = False,
        auto_advance: bool = True,
        check_baud_rate: bool = True,
    ) -> None:
        self.chain = chain
        self.port = port
        self.baudrate = baudrate
        self.timeout = timeout
        self.clock = clock
        self.wire_time = wire_time
        self.auto_advance = auto_advance
        self.check_baud_rate = check_baud_rate
        self.is_open = True
        self.bytes_written = 0
        self.bytes_read = 0
        self._scheduled: deque[tuple[float, bytes]] = deque()
        self._received = bytearray()
        self._line_free_s = 0.0
        self._request_sent_s = 0.0

    # --- pyserial surface ----------------------------------------------------------------

    def open(self) -> None:
        """Open the port (a no-op if open)."""
        self.is_open = True

    def close(self) -> None:
        """Close the port; replies still in flight are lost."""
        self.is_open = False
        self._scheduled.clear()
        self._received.clear()

    def write(self, data: bytes | bytearray | Iterable[int]) -> int:
        """Send ``data`` to the chain; its replies are scheduled. Returns ``len(data)``.

        Raises:
            serial.PortNotOpenError: The port is closed.
        """
        self._check_open()
        # The request starts going out now; the emulator's own work is hidden in its wire time.
        written_s = time.perf_counter()
        payload = bytes(data)
        now_s = self.clock()
        if self.auto_advance:
            self.chain.advance(now_s)
        chunks = self.chain.respond(
            payload, now_s=now_s, baud_rate=self.baudrate if self.check_baud_rate else None
        )
        start_s = max(written_s, self._line_free_s)
        arrivals, free_s = schedule_replies(
            chunks,
            start_s=start_s,
            request_bytes=len(payload),
            baud_rate=self.baudrate,
            wire_time=self.wire_time,
        )
        self._request_sent_s = start_s + (
            wire_time_s(len(payload), self.baudrate) if self.wire_time else 0.0
        )
        self._line_free_s = max(free_s, self._request_sent_s)
        self._scheduled.extend(arrivals)
        self.bytes_written += len(payload)
        return len(payload)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes that have arrived, waiting as ``timeout`` says.

        Raises:
            serial.PortNotOpenError: The port is closed.
        """
        self._check_open()
        self._collect()
        if len(self._received) < size and self.timeout != 0:
            deadline = None if self.timeout is None else time.perf_counter() + self.timeout
            while len(self._received) < size and self._scheduled:
                next_s = self._scheduled[0][0]
                if deadline is not None and next_s > deadline:
                    wait_until(deadline)
                    break
                wait_until(next_s)
                self._collect()
        chunk = bytes(self._received[:size])
        del self._received[:size]
        self.bytes_read += len(chunk)
        return chunk

    @property
    def in_waiting(self) -> int:
        """Bytes that have arrived and not been read."""
        self._check_open()
        self._collect()
        return len(self._received)

    def reset_input_buffer(self) -> None:
        """Discard the bytes that have arrived (later replies still arrive, as on a bus)."""
        self._check_open()
        self._collect()
        self._received.clear()

    def reset_output_buffer(self) -> None:
        """Nothing to discard: a write reaches the chain at once."""
        self._check_open()

    def flush(self) -> None:
        """Wait until the last request has left the port (wire-time mode)."""
        self._check_open()
        wait_until(self._request_sent_s)

    def __enter__(self) -> InProcessSerial:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # --- internals -----------------------------------------------------------------------

    def _check_open(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()

    def _collect(self) -> None:
        scheduled = self._scheduled
        if not scheduled:
            return
        now = time.perf_counter()
        while scheduled and scheduled[0][0] <= now:
            self._received += scheduled.popleft()[1]
