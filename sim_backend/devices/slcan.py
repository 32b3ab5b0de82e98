r"""A serial-line CAN adapter (slcan, the Lawicel ASCII protocol) on a pseudo-terminal.

:class:`SlcanBridge` makes an in-process CAN bus — the python-can virtual channel that
emulated CANopen drives or ODrive axes sit on — look like a USB-CAN adapter to another
process: it opens a pseudo-terminal, and a master there opens it like any slcan adapter::

    bus = can.Bus(interface="slcan", channel="/dev/pts/5", sleep_after_open=0)

Frames the master sends go onto the CAN bus; frames on the CAN bus go to the master while
the channel is open. One thread serves the terminal; :meth:`SlcanBridge.close` stops it and
releases the terminal (the CAN bus itself belongs to the caller).

Commands answered (CR-terminated; ``\r`` is OK, BELL ``\a`` is an error, as the Lawicel
CANUSB manual has it):

========================  ===========================================================
``O`` / ``L``             open the channel (``L``: listen only, frames sent are refused)
``C``                     close the channel (OK even when closed: python-can sends
                          ``C`` before it sets the bit rate)
``S0`` … ``S8``           bit rate 10 k … 1 Mbit/s (only while closed); ``sxxyy`` BTR
``tIIIL…`` / ``TIIIIIIIIL…``  a standard / extended data frame; answered ``z\r`` / ``Z\r``
``rIIIL`` / ``RIIIIIIIIL``    a remote frame; answered ``z\r`` / ``Z\r``
``V`` / ``v`` / ``N``     hardware+software version ``V1013``, ``v1013``, serial ``NHERD``
``F``                     status flags ``Fxx`` (bit 0 receive FIFO full: frames were
                          dropped because the master did not read; cleared when read)
``Z0`` / ``Z1``           timestamps off / on (a 4-hex-digit millisecond stamp, mod 60 s)
``M…`` / ``m…``           acceptance code / mask: accepted, every frame still passes
(empty)                   OK
========================  ===========================================================

Anything else, a malformed frame, or a frame while closed is answered with BELL. CAN FD
(``d``/``D``/``b``/``B``, ``Y2``/``Y5``) is not supported: BELL.

The terminal stays open on this side too, so the bridge never reads end of file between
masters; a master that opens (``O``) is announced with ``on_open``, its ``C`` with
``on_close``. When nobody reads, frames for the master are dropped (as an adapter's full
receive FIFO drops them) rather than blocking the bridge.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from types import TracebackType
from typing import Final

import can

__all__ = ["BITRATES_BPS", "SlcanBridge"]

BITRATES_BPS: Final = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
"""slcan bit-rate command → bit rate (bit/s)."""

_OK: Final = b"\r"
_BELL: Final = b"\a"
_VERSION: Final = "1013"  # hardware 1.0, software 1.3
_SERIAL: Final = "HERD"
_MAX_LINE: Final = 64  # longer than any classic-CAN command: garbage, dropped
_READ_SIZE: Final = 4096
_FLAG_RX_FIFO_FULL: Final = 0x01
_HEX: Final = frozenset("0123456789abcdefABCDEF")


def _is_hex(text: str) -> bool:
    return bool(text) and all(char in _HEX for char in text)


def _parse_frame(line: str) -> can.Message | None:
    """The CAN frame of a ``t``/``T``/``r``/``R`` command, or ``None`` if malformed."""
    kind = line[0]
    extended = kind in "TR"
    id_digits = 8 if extended else 3
    header = line[1 : 1 + id_digits]
    dlc_text = line[1 + id_digits : 2 + id_digits]
    if len(header) != id_digits or not _is_hex(header) or not dlc_text.isdigit():
        return None
    arbitration_id = int(header, 16)
    dlc = int(dlc_text)
    if arbitration_id > (0x1FFFFFFF if extended else 0x7FF) or dlc > 8:
        return None
    payload = line[2 + id_digits :]
    if kind in "rR":
        if payload:
            return None
        return can.Message(
            arbitration_id=arbitration_id, is_extended_id=extended, is_remote_frame=True, dlc=dlc
        )
    if len(payload) != 2 * dlc or (payload and not _is_hex(payload)):
        return None
    return can.Message(
        arbitration_id=arbitration_id, is_extended_id=extended, data=bytes.fromhex(payload)
    )


def _format_frame(message: can.Message, *, timestamp_ms: int | None) -> bytes | None:
    """The slcan line of a received frame (``None`` for frames slcan cannot carry)."""
    if message.is_error_frame or message.is_fd:
        return None
    if message.is_extended_id:
        head = f"{'R' if message.is_remote_frame else 'T'}{message.arbitration_id:08X}"
    else:
        head = f"{'r' if message.is_remote_frame else 't'}{message.arbitration_id:03X}"
    body = "" if message.is_remote_frame else bytes(message.data).hex().upper()
    stamp = "" if timestamp_ms is None else f"{timestamp_ms % 60_000:04X}"
    return f"{head}{message.dlc:d}{body}{stamp}\r".encode()


class SlcanBridge:
    """A CAN bus served as an slcan adapter on a pseudo-terminal; see the module docstring.

    Args:
        bus: The CAN bus to bridge to (an endpoint of the emulated drives' virtual channel);
            not closed by the bridge.
        name: Names the thread and the messages.
        on_open: Called with :attr:`path` when a master opens the channel (``O``/``L``).
        on_close: Called with :attr:`path` when an open channel is closed (``C``).
        poll_s: How long the thread waits on the terminal before it looks at the CAN bus
            again (python-can's virtual bus has no file descriptor to wait on).

    Attributes:
        path: The terminal a master opens (``/dev/pts/N``).
        bitrate_bps: The bit rate last set (``S0``–``S8``); the virtual bus ignores it.
        is_open: Whether the channel is open.
        frames_to_bus: Frames the master sent onto the bus.
        frames_to_master: Frames passed to the master.
        frames_dropped: Frames for the master dropped because it did not read.

    Raises:
        OSError: No pseudo-terminal could be made.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        name: str = "slcan",
        on_open: Callable[[str], None] | None = None,
        on_close: Callable[[str], None] | None = None,
        poll_s: float = 0.002,
    ) -> None:
        self._bus = bus
        self._on_open = on_open
        self._on_close = on_close
        self._poll_s = poll_s
        self._master, self._slave = os.openpty()
        # Raw mode: CR must reach the bridge as CR (a master sets it again when it opens).
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._stop_read, self._stop_write = os.pipe()
        self._line = bytearray()
        self._listen_only = False
        self._timestamps = False
        self._flags = 0
        self._started_s = time.monotonic()
        self._closed = False
        self.bitrate_bps = 1_000_000
        self.is_open = False
        self.frames_to_bus = 0
        self.frames_to_master = 0
        self.frames_dropped = 0
        self._thread = threading.Thread(target=self._serve, name=f"slcan {name}", daemon=True)
        self._thread.start()

    # --- the thread ----------------------------------------------------------------------

    def _serve(self) -> None:
        while True:
            ready, _, _ = select.select([self._master, self._stop_read], [], [], self._poll_s)
            if self._stop_read in ready:
                return
            # Frames first: what reached the bus before a command (e.g. before ``O``) is
            # handled in the state the channel was in then.
            self._drain_bus()
            if self._master in ready:
                try:
                    data = os.read(self._master, _READ_SIZE)
                except BlockingIOError:
                    data = b""
                except OSError:
                    return  # the terminal is gone: nothing left to serve
                self._feed(data)

    def _drain_bus(self) -> None:
        while True:
            try:
                message = self._bus.recv(timeout=0.0)
            except can.CanError:
                return
            if message is None:
                return
            if not self.is_open:
                continue  # a closed adapter does not report frames
            stamp = self._stamp_ms() if self._timestamps else None
            line = _format_frame(message, timestamp_ms=stamp)
            if line is None:
                continue
            # Counted before the write: a master that has read the line sees it counted.
            self.frames_to_master += 1
            if not self._write(line):
                self.frames_to_master -= 1
                self.frames_dropped += 1
                self._flags |= _FLAG_RX_FIFO_FULL

    def _stamp_ms(self) -> int:
        return int((time.monotonic() - self._started_s) * 1000.0)

    def _write(self, data: bytes) -> bool:
        """Write all of ``data`` to the master, or nothing if the terminal is full."""
        try:
            written = os.write(self._master, data)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EIO):
                return False
            raise
        view = memoryview(data)[written:]
        # A partial write leaves a torn line: finish it, waiting briefly for room.
        deadline_s = time.monotonic() + 0.5
        while view and time.monotonic() < deadline_s:
            with contextlib.suppress(BlockingIOError):
                view = view[os.write(self._master, view) :]
            if view:
                select.select([], [self._master], [], 0.01)
        return True

    def _feed(self, data: bytes) -> None:
        for byte in data:
            if byte == 0x0D:
                self._command(self._line.decode("ascii", errors="replace"))
                self._line.clear()
            elif byte == 0x0A:
                continue  # some terminals add LF after CR
            elif len(self._line) >= _MAX_LINE:
                self._line.clear()
                self._write(_BELL)
            else:
                self._line.append(byte)

    # --- commands ------------------------------------------------------------------------

    def _command(self, line: str) -> None:
        self._write(self._answer(line))

    def _answer(self, line: str) -> bytes:
        if not line:
            return _OK
        kind = line[0]
        if kind in "tTrR":
            return self._send_frame(line)
        if line in ("O", "L"):
            if self.is_open:
                return _BELL
            self.is_open = True
            self._listen_only = line == "L"
            if self._on_open is not None:
                self._on_open(self.path)
            return _OK
        if line == "C":
            if self.is_open:
                self.is_open = False
                if self._on_close is not None:
                    self._on_close(self.path)
            return _OK
        if line in BITRATES_BPS:
            if self.is_open:
                return _BELL
            self.bitrate_bps = BITRATES_BPS[line]
            return _OK
        if kind == "s" and len(line) == 5 and _is_hex(line[1:]):
            return _BELL if self.is_open else _OK
        if line in ("V", "v"):
            return f"{kind}{_VERSION}\r".encode()
        if line == "N":
            return f"N{_SERIAL}\r".encode()
        if line == "F":
            flags, self._flags = self._flags, 0
            return f"F{flags:02X}\r".encode()
        if line in ("Z0", "Z1"):
            self._timestamps = line == "Z1"
            return _OK
        if kind in "Mm" and len(line) == 9 and _is_hex(line[1:]):
            return _OK
        return _BELL

    def _send_frame(self, line: str) -> bytes:
        message = _parse_frame(line)
        if message is None or not self.is_open or self._listen_only:
            return _BELL
        try:
            self._bus.send(message)
        except can.CanError:
            return _BELL
        self.frames_to_bus += 1
        return b"Z\r" if message.is_extended_id else b"z\r"

    # --- closing -------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the thread and release the terminal (safe twice)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):
            os.write(self._stop_write, b"x")
        self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave, self._stop_read, self._stop_write):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> SlcanBridge:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
