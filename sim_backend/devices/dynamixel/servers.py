"""Served emulators: a servo chain behind a pseudo-terminal or a TCP port.

Meant to run in their own process (``python -m sim_backend.devices.dynamixel``, see
:mod:`herdsman.sim_backend.devices.dynamixel.process`): dynamixel-sdk busy-waits with the GIL held,
so an emulator thread in the driver's process slows both down. In served mode the chain
advances itself on the wall clock before each request.

- :class:`PtyServer`: ``os.openpty``; the slave path (``/dev/pts/N``) works with
  ``dynamixel_sdk.PortHandler(path)``. The server keeps the slave open (so the master never
  reads EIO between clients) and reads the speed the client set on it, so servos set to
  another baud rate stay deaf as on a real bus.
- :class:`TcpServer`: a listening socket (127.0.0.1 unless told otherwise); clients use
  ``socket://host:port`` through :class:`herdsman.drivers.dynamixel.port.SerialPortHandler`. Each
  connection has its own parser; TCP_NODELAY is set. A client that leaves does not end the
  server: the next connection is served (``on_connect`` / ``on_leave`` hear of both), and
  the chain's state (positions, RAM items written) carries over, as on a powered bus.

Both stop when :meth:`stop` is called (from a signal handler or another thread), or when a
watched file descriptor (the parent's pipe on stdin) reaches end of file.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import termios
import time
import tty
from collections.abc import Callable
from types import TracebackType
from typing import Final

from herdsman.drivers.dynamixel.control_table import BAUD_RATES
from herdsman.drivers.dynamixel.protocol import PacketParser
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain, wire_time_s
from herdsman.sim_backend.devices.dynamixel.transports import schedule_replies, wait_until

__all__ = ["PtyServer", "TcpServer", "serve_pty", "serve_tcp"]

_READ_SIZE: Final = 4096
_TERMIOS_SPEEDS: Final = {
    getattr(termios, f"B{bps}"): bps for bps in BAUD_RATES.values() if hasattr(termios, f"B{bps}")
}


class _Server:
    """What both servers share: the chain, the wall clock, reply timing and stopping."""

    def __init__(self, chain: ServoChain, *, wire_time: bool, clock: Callable[[], float]) -> None:
        self.chain = chain
        self.wire_time = wire_time
        self.clock = clock
        self.requests = 0
        self._stop_read, self._stop_write = os.pipe()
        self._line_free_s = 0.0
        self._closed = False

    def stop(self) -> None:
        """Make :meth:`serve_forever` return (safe from a signal handler or a thread)."""
        # Closed already means the server has stopped: nothing to wake.
        with contextlib.suppress(OSError):
            os.write(self._stop_write, b"x")

    def _reply(
        self,
        data: bytes,
        send: Callable[[bytes], None],
        *,
        baud_rate: int | None,
        parser: PacketParser | None = None,
    ) -> None:
        received_s = time.perf_counter()
        now_s = self.clock()
        self.chain.advance(now_s)
        chunks = self.chain.respond(data, now_s=now_s, baud_rate=baud_rate, parser=parser)
        self.requests += 1
        if not chunks:
            if self.wire_time:
                # A request without a reply (a SYNC_WRITE) still holds the half-duplex line
                # while it is sent: the next request's reply queues behind it.
                self._line_free_s = max(received_s, self._line_free_s) + wire_time_s(
                    len(data), baud_rate or 1_000_000
                )
            return
        arrivals, free_s = schedule_replies(
            chunks,
            start_s=max(received_s, self._line_free_s),
            request_bytes=len(data),
            baud_rate=baud_rate or 1_000_000,
            wire_time=self.wire_time,
        )
        self._line_free_s = free_s
        if not self.wire_time and not any(chunk.extra_delay_s for chunk in chunks):
            send(b"".join(chunk.data for chunk in chunks))
            return
        for arrival_s, payload in arrivals:
            wait_until(arrival_s)
            send(payload)

    def _close_pipes(self) -> None:
        for fd in (self._stop_read, self._stop_write):
            with contextlib.suppress(OSError):  # closed twice: nothing left to release
                os.close(fd)


class PtyServer(_Server):
    """A servo chain behind a pseudo-terminal.

    Args:
        chain: The emulated servos.
        wire_time: Delay replies by their wire time and return delays.
        clock: Time given to the chain (wall time).

    Attributes:
        path: The slave device path to open (``/dev/pts/N``).
    """

    def __init__(
        self,
        chain: ServoChain,
        *,
        wire_time: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(chain, wire_time=wire_time, clock=clock)
        self._master, self._slave = os.openpty()
        # Raw mode: no echo and no newline translation, every byte passes unchanged.
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)

    def baud_rate(self) -> int | None:
        """The speed the client set on the terminal, or ``None`` if it is not a known one."""
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return None
        return _TERMIOS_SPEEDS.get(speed)

    def serve_forever(self, *, watch_fd: int | None = None) -> None:
        """Answer requests until :meth:`stop`, or until ``watch_fd`` reaches end of file."""
        watched = [self._master, self._stop_read] + ([watch_fd] if watch_fd is not None else [])
        while True:
            ready, _, _ = select.select(watched, [], [])
            if self._stop_read in ready:
                return
            if watch_fd is not None and watch_fd in ready and not os.read(watch_fd, _READ_SIZE):
                return
            if self._master in ready:
                data = os.read(self._master, _READ_SIZE)
                if data:
                    self._reply(data, self._send, baud_rate=self.baud_rate())

    def _send(self, payload: bytes) -> None:
        view = memoryview(payload)
        while view:
            view = view[os.write(self._master, view) :]

    def close(self) -> None:
        """Release the terminal and the stop pipe (safe twice)."""
        if self._closed:
            return
        self._closed = True
        for fd in (self._master, self._slave):
            os.close(fd)
        self._close_pipes()

    def __enter__(self) -> PtyServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


class TcpServer(_Server):
    """A servo chain behind a TCP port.

    Args:
        chain: The emulated servos.
        host: Address to listen on (loopback unless told otherwise).
        port: Port, or 0 for a free one.
        wire_time: Delay replies by their wire time at ``baud_rate`` and return delays.
        baud_rate: Line speed assumed for wire time (TCP carries none).
        clock: Time given to the chain (wall time).
        on_connect: Called with the peer (``host:port``) when a client connects, before
            its first request is served (it may replace :attr:`chain`).
        on_leave: Called with the peer when a client has left.

    Attributes:
        host: The address listened on.
        port: The port listened on.

    Raises:
        OSError: The address cannot be bound (e.g. the port is in use).
    """

    def __init__(
        self,
        chain: ServoChain,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        wire_time: bool = False,
        baud_rate: int = 1_000_000,
        clock: Callable[[], float] = time.monotonic,
        on_connect: Callable[[str], None] | None = None,
        on_leave: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__(chain, wire_time=wire_time, clock=clock)
        try:
            self._listener = socket.create_server((host, port))
        except OSError:
            self._close_pipes()
            raise
        self.host, self.port = self._listener.getsockname()[:2]
        self.baud_rate = baud_rate
        self._on_connect = on_connect
        self._on_leave = on_leave
        self._clients: dict[socket.socket, PacketParser] = {}
        self._peers: dict[socket.socket, str] = {}

    @property
    def url(self) -> str:
        """The pyserial URL of the server, ``socket://host:port``."""
        return f"socket://{self.host}:{self.port}"

    def serve_forever(self, *, watch_fd: int | None = None) -> None:
        """Answer requests until :meth:`stop`, or until ``watch_fd`` reaches end of file."""
        while True:
            watched: list[int | socket.socket] = [self._listener, self._stop_read, *self._clients]
            if watch_fd is not None:
                watched.append(watch_fd)
            ready, _, _ = select.select(watched, [], [])
            if self._stop_read in ready:
                return
            if watch_fd is not None and watch_fd in ready and not os.read(watch_fd, _READ_SIZE):
                return
            if self._listener in ready:
                self._accept()
            for client in [c for c in self._clients if c in ready]:
                self._serve_client(client)

    def _accept(self) -> None:
        try:
            client, address = self._listener.accept()
        except OSError:
            return  # the peer gave up between select and accept
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{address[0]}:{address[1]}"
        self._clients[client] = PacketParser()
        self._peers[client] = peer
        if self._on_connect is not None:
            self._on_connect(peer)

    def _drop(self, client: socket.socket) -> None:
        self._clients.pop(client, None)
        peer = self._peers.pop(client, "?")
        client.close()
        if self._on_leave is not None:
            self._on_leave(peer)

    def _serve_client(self, client: socket.socket) -> None:
        try:
            data = client.recv(_READ_SIZE)
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        try:
            parser = self._clients[client]
            self._reply(data, client.sendall, baud_rate=self.baud_rate, parser=parser)
        except OSError:
            self._drop(client)

    def close(self) -> None:
        """Close the listener, every client and the stop pipe (safe twice)."""
        if self._closed:
            return
        self._closed = True
        for client in self._clients:
            client.close()
        self._clients.clear()
        self._peers.clear()
        self._listener.close()
        self._close_pipes()

    def __enter__(self) -> TcpServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def serve_pty(
    chain: ServoChain,
    *,
    wire_time: bool = False,
    announce: Callable[[str], None] = print,
    watch_fd: int | None = None,
    on_start: Callable[[PtyServer], None] | None = None,
) -> None:
    """Serve ``chain`` on a new pseudo-terminal until stopped.

    Announces ``listening pty=/dev/pts/N`` through ``announce`` once the terminal exists;
    ``on_start`` receives the server (to install a signal handler that calls ``stop``).
    """
    with PtyServer(chain, wire_time=wire_time) as server:
        if on_start is not None:
            on_start(server)
        announce(f"listening pty={server.path}")
        server.serve_forever(watch_fd=watch_fd)


def serve_tcp(
    chain: ServoChain,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    wire_time: bool = False,
    baud_rate: int = 1_000_000,
    announce: Callable[[str], None] = print,
    watch_fd: int | None = None,
    on_start: Callable[[TcpServer], None] | None = None,
) -> None:
    """Serve ``chain`` on a TCP port until stopped.

    Announces ``listening tcp=HOST:PORT`` through ``announce`` once the port listens;
    ``on_start`` receives the server (to install a signal handler that calls ``stop``).
    """
    with TcpServer(chain, host, port, wire_time=wire_time, baud_rate=baud_rate) as server:
        if on_start is not None:
            on_start(server)
        announce(f"listening tcp={server.host}:{server.port}")
        server.serve_forever(watch_fd=watch_fd)
