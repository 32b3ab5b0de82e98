"""A dynamixel-sdk ``PortHandler`` that opens pyserial URLs or an already-made serial object.

dynamixel-sdk's ``PortHandler(path)`` opens ``serial.Serial(path)`` only. This subclass
opens any pyserial URL with ``serial.serial_for_url`` (a device path, ``socket://host:port``,
``loop://``, …) or takes a ready serial-like object (the emulator's in-process port), and
otherwise behaves like the SDK's class, so ``PacketHandler``, ``GroupSyncRead`` and
``GroupSyncWrite`` use it unchanged. Differences, all deliberate:

- ``socket://`` connections get ``TCP_NODELAY``: without it Nagle's algorithm holds small
  instruction packets back and sync reads time out.
- The packet timeout is ``bytes × byte time + 2 × latency_timer_ms + 2 ms`` as in the SDK,
  but ``latency_timer_ms`` is per handler (the SDK's module-global 16 ms is the FTDI USB
  latency timer; an emulated or loopback port needs far less, so a missing servo costs
  a few milliseconds of waiting instead of tens).
- Time is measured with ``time.perf_counter`` (monotonic) instead of ``time.time``.
- A port that cannot be opened raises :class:`~herdsman.drivers.errors.BusOpenError` (an
  ``OSError``) naming it, instead of pyserial's exception.

Like the SDK's, the handler is not thread-safe: use one lock per port.

Example::

    port = SerialPortHandler("socket://127.0.0.1:7000", latency_timer_ms=1.0)
    port.openPort()
    port.setBaudRate(1_000_000)
    packet_handler = dynamixel_sdk.PacketHandler(2.0)
    model_number, result, error = packet_handler.ping(port, 1)
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterable
from types import TracebackType
from typing import Any, Protocol

import dynamixel_sdk
import serial

from herdsman.drivers.errors import BusOpenError

__all__ = ["SDK_LATENCY_TIMER_MS", "SerialLike", "SerialPortHandler", "open_port_handler"]

SDK_LATENCY_TIMER_MS = 16.0
"""dynamixel-sdk's default USB latency allowance (``port_handler.LATENCY_TIMER``)."""


class SerialLike(Protocol):
    """What the handler needs of a serial port object (pyserial's ``Serial`` has it all)."""

    baudrate: int
    timeout: float | None
    is_open: bool

    def open(self) -> None:
        """Open the port."""

    def close(self) -> None:
        """Close the port."""

    def write(self, data: bytes | bytearray | Iterable[int], /) -> int | None:
        """Send bytes."""

    def read(self, size: int = 1, /) -> bytes:
        """Bytes received, up to ``size``."""

    @property
    def in_waiting(self) -> int:
        """Bytes received and not read."""

    def reset_input_buffer(self) -> None:
        """Discard received bytes."""


class SerialPortHandler(dynamixel_sdk.PortHandler):  # type: ignore[misc]
    """``dynamixel_sdk.PortHandler`` over a pyserial URL or a given serial-like object.

    Args:
        port: A device path or pyserial URL (``/dev/ttyUSB0``, ``/dev/pts/5``,
            ``socket://127.0.0.1:7000``), or an object with the :class:`SerialLike` surface
            (opened and closed with the handler).
        latency_timer_ms: Allowance added twice to every packet timeout for the adapter's
            latency (16 ms is the SDK's value for FTDI adapters at their default; 1 ms suits
            adapters set to low latency, emulators and loopback).

    Raises:
        ValueError: A negative latency.
    """

    # Attributes the SDK's PortHandler sets (it has no annotations).
    is_open: bool
    baudrate: int
    port_name: str
    packet_start_time: float
    packet_timeout: float
    tx_time_per_byte: float

    def __init__(self, port: str | SerialLike, *, latency_timer_ms: float = SDK_LATENCY_TIMER_MS):
        if latency_timer_ms < 0.0:
            raise ValueError(f"latency_timer_ms must be ≥ 0, got {latency_timer_ms!r}")
        name = port if isinstance(port, str) else str(getattr(port, "port", None) or repr(port))
        super().__init__(name)
        self._given: SerialLike | None = None if isinstance(port, str) else port
        self.latency_timer_ms = float(latency_timer_ms)
        self.ser: Any = None

    # --- opening -------------------------------------------------------------------------

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - the SDK's method name
        """Open (or reopen) the port at ``self.baudrate``; the SDK calls this.

        Raises:
            BusOpenError: The port cannot be opened (its name and the reason in the message).
        """
        if self.is_open:
            self.closePort()
        if self._given is not None:
            port = self._given
            port.baudrate = self.baudrate
            port.timeout = 0
            if not port.is_open:
                port.open()
        else:
            port = self._open_url(self.port_name, self.baudrate)
        self.ser = port
        self.is_open = True
        port.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    @staticmethod
    def _open_url(url: str, baudrate: int) -> Any:
        try:
            port = serial.serial_for_url(
                url, baudrate=baudrate, bytesize=serial.EIGHTBITS, timeout=0
            )
        except (serial.SerialException, OSError, ValueError) as err:
            raise BusOpenError(f"cannot open serial port {url!r}: {err}") from err
        if url.startswith("socket://"):
            sock = getattr(port, "_socket", None)
            if isinstance(sock, socket.socket):
                # Small packets must go out at once, or sync reads time out.
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return port

    def closePort(self) -> None:  # noqa: N802 - the SDK's method name
        """Close the port (safe when already closed), its socket too if the peer reset it."""
        if self.ser is not None:
            sock = getattr(self.ser, "_socket", None)
            self.ser.close()
            # pyserial's socket:// close skips close() when shutdown() fails, which it
            # does on a connection the peer reset: the descriptor would leak.
            if isinstance(sock, socket.socket):
                sock.close()
        self.is_open = False

    # --- timing --------------------------------------------------------------------------

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - the SDK's name
        """Start a timeout for a reply of ``packet_length`` bytes (the SDK's rule, own latency)."""
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0
        )

    def getCurrentTime(self) -> float:  # noqa: N802 - the SDK's method name
        """Milliseconds on a monotonic clock."""
        return time.perf_counter() * 1000.0

    # --- context manager -----------------------------------------------------------------

    def __enter__(self) -> SerialPortHandler:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self.is_open:
            self.closePort()


def open_port_handler(
    port_name: str,
    *,
    baud_rate: int,
    latency_timer_ms: float,
    serial_object: Any = None,
) -> SerialPortHandler:
    """An open SDK port handler on ``port_name`` (or on ``serial_object`` if given).

    Raises:
        BusOpenError: the port cannot be opened, or not at ``baud_rate``.
    """
    handler = SerialPortHandler(
        serial_object if serial_object is not None else port_name,
        latency_timer_ms=latency_timer_ms,
    )
    if not handler.setBaudRate(baud_rate):
        raise BusOpenError(f"serial port {port_name!r} cannot run at {baud_rate} bps")
    return handler
