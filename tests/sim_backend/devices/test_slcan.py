"""The slcan bridge byte by byte: commands, answers, frames both ways, garbage."""

from __future__ import annotations

import os
import select
import time
import tty
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from herdsman.sim_backend.devices.slcan import SlcanBridge, _format_frame, _parse_frame

TIMEOUT_S = 10.0


@dataclass
class Wire:
    """The master's end of the bridge's terminal, and the CAN bus beyond it."""

    fd: int
    bridge: SlcanBridge
    peer: can.BusABC
    events: list[str]

    def send(self, text: str) -> None:
        os.write(self.fd, text.encode())

    def answer(self) -> bytes:
        """Bytes up to and including the next CR or BELL."""
        out = bytearray()
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.fd], [], [], 0.05)
            if ready:
                out += os.read(self.fd, 1)
                if out[-1:] in (b"\r", b"\a"):
                    return bytes(out)
        raise AssertionError(f"no answer; got {bytes(out)!r}")

    def ask(self, text: str) -> bytes:
        self.send(text + "\r")
        return self.answer()


@pytest.fixture
def wire() -> Iterator[Wire]:
    channel = f"slcan-test-{id(object())}"
    bridge_end = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    events: list[str] = []
    bridge = SlcanBridge(
        bridge_end,
        on_open=lambda path: events.append(f"open {path}"),
        on_close=lambda path: events.append(f"close {path}"),
    )
    fd = os.open(bridge.path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    try:
        yield Wire(fd, bridge, peer, events)
    finally:
        os.close(fd)
        bridge.close()
        bridge.close()  # twice is fine
        peer.shutdown()
        bridge_end.shutdown()


def test_open_set_bitrate_and_identify(wire: Wire) -> None:
    assert wire.ask("C") == b"\r"  # closed already: still OK (python-can sends it first)
    assert wire.ask("S6") == b"\r"
    assert wire.bridge.bitrate_bps == 500_000
    assert wire.ask("") == b"\r"
    assert wire.ask("V") == b"V1013\r"
    assert wire.ask("N") == b"NHERD\r"
    assert wire.ask("F") == b"F00\r"
    assert wire.ask("O") == b"\r"
    assert wire.bridge.is_open
    assert wire.ask("O") == b"\a"  # already open
    assert wire.ask("S8") == b"\a"  # no bit rate change while open
    assert wire.ask("C") == b"\r"
    assert wire.events == [f"open {wire.bridge.path}", f"close {wire.bridge.path}"]


def test_frames_cross_both_ways_only_while_open(wire: Wire) -> None:
    assert wire.ask("t1232AB01") == b"\a"  # closed: refused
    wire.peer.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
    assert wire.ask("O") == b"\r"
    assert wire.ask("t1232AB01") == b"z\r"
    received = wire.peer.recv(TIMEOUT_S)
    assert received is not None
    assert (received.arbitration_id, bytes(received.data), received.is_extended_id) == (
        0x123,
        b"\xab\x01",
        False,
    )
    assert wire.ask("T1ABCDEF00") == b"Z\r"
    received = wire.peer.recv(TIMEOUT_S)
    assert received is not None
    assert (received.arbitration_id, received.dlc, received.is_extended_id) == (
        0x1ABCDEF0,
        0,
        True,
    )
    assert wire.ask("r7FF8") == b"z\r"
    received = wire.peer.recv(TIMEOUT_S)
    assert received is not None
    assert received.is_remote_frame
    assert received.dlc == 8
    wire.peer.send(can.Message(arbitration_id=0x581, data=b"\x43\x00\x10", is_extended_id=False))
    # The frame sent while closed was not reported; this one is.
    assert wire.answer() == b"t5813430010\r"
    assert wire.bridge.frames_to_bus == 3
    assert wire.bridge.frames_to_master == 1


def test_timestamps_and_listen_only(wire: Wire) -> None:
    assert wire.ask("Z1") == b"\r"
    assert wire.ask("L") == b"\r"
    assert wire.ask("t0010") == b"\a"  # listen only: nothing may be sent
    wire.peer.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
    line = wire.answer()
    assert line.startswith(b"t701105")
    assert len(line) == len(b"t701105") + 4 + 1  # four hex digits of milliseconds, CR


@pytest.mark.parametrize(
    "command",
    ["t12", "t1234", "t123901", "t8001", "t12320A", "t1231ZZ", "T2000000000", "x", "Y2", "d1231"],
)
def test_malformed_or_unsupported_commands_ring_the_bell(wire: Wire, command: str) -> None:
    assert wire.ask("O") == b"\r"
    assert wire.ask(command) == b"\a"
    assert wire.ask("V") == b"V1013\r"  # and the bridge goes on


def test_a_line_without_end_is_dropped(wire: Wire) -> None:
    wire.send("t" * 70)
    assert wire.answer() == b"\a"
    wire.send("\r")
    assert wire.answer() in (b"\a", b"\r")
    assert wire.ask("V") == b"V1013\r"


frames = st.builds(
    lambda extended, arbitration_id, data, remote: can.Message(
        arbitration_id=arbitration_id & (0x1FFFFFFF if extended else 0x7FF),
        is_extended_id=extended,
        is_remote_frame=remote,
        data=b"" if remote else data,
        dlc=len(data),
    ),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.booleans(),
)


@given(frames)
def test_format_then_parse_is_the_same_frame(message: can.Message) -> None:
    line = _format_frame(message, timestamp_ms=None)
    assert line is not None
    parsed = _parse_frame(line.decode().rstrip("\r"))
    assert parsed is not None
    assert parsed.equals(message, timestamp_delta=None)


@given(st.text(min_size=1, max_size=30))
def test_garbage_never_crashes_the_parser(text: str) -> None:
    if text[0] in "tTrR":
        _parse_frame(text)
