"""Protocol 2.0 codec: the e-manual's example packets, dynamixel-sdk's own bytes, fuzzing."""

from __future__ import annotations

from typing import Any

import dynamixel_sdk as sdk
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from herdsman.drivers.dynamixel.protocol import (
    ALERT_BIT,
    BROADCAST_ID,
    HEADER,
    BulkReadEntry,
    ErrorCode,
    FastReadEntry,
    Instruction,
    Packet,
    PacketParser,
    bulk_read_parameters,
    crc16,
    encode_fast_read_status,
    encode_fast_read_status_segments,
    encode_instruction,
    encode_status,
    error_number,
    has_alert,
    parse_bulk_read_parameters,
    parse_fast_read_status,
    parse_read_parameters,
    parse_sync_read_parameters,
    parse_sync_write_parameters,
    parse_write_parameters,
    read_parameters,
    stuff,
    sync_read_parameters,
    sync_write_parameters,
    unstuff,
    write_parameters,
)


def hexes(text: str) -> bytes:
    return bytes.fromhex(text)


# Every example packet of the ROBOTIS e-manual, Protocol 2.0 page
# (https://emanual.robotis.com/docs/en/dxl/protocol2/), built by the codec.
EMANUAL_INSTRUCTIONS = [
    ("ping id 1", 1, Instruction.PING, b"", "ff ff fd 00 01 03 00 01 19 4e"),
    ("ping broadcast", 0xFE, Instruction.PING, b"", "ff ff fd 00 fe 03 00 01 31 42"),
    (
        "read present position",
        1,
        Instruction.READ,
        read_parameters(132, 4),
        "ff ff fd 00 01 07 00 02 84 00 04 00 1d 15",
    ),
    (
        "write goal position 512",
        1,
        Instruction.WRITE,
        write_parameters(116, (512).to_bytes(4, "little")),
        "ff ff fd 00 01 09 00 03 74 00 00 02 00 00 ca 89",
    ),
    (
        "reg write goal velocity 200",
        1,
        Instruction.REG_WRITE,
        write_parameters(104, (200).to_bytes(4, "little")),
        "ff ff fd 00 01 09 00 04 68 00 c8 00 00 00 ae 8e",
    ),
    ("action", 1, Instruction.ACTION, b"", "ff ff fd 00 01 03 00 05 02 ce"),
    ("factory reset", 1, Instruction.FACTORY_RESET, b"\x01", "ff ff fd 00 01 04 00 06 01 a1 e6"),
    ("reboot", 1, Instruction.REBOOT, b"", "ff ff fd 00 01 03 00 08 2f 4e"),
    (
        "clear multi-turn",
        1,
        Instruction.CLEAR,
        hexes("01 44 58 4c 22"),
        "ff ff fd 00 01 08 00 10 01 44 58 4c 22 b1 dc",
    ),
    (
        "sync read",
        0xFE,
        Instruction.SYNC_READ,
        sync_read_parameters(132, 4, [1, 2]),
        "ff ff fd 00 fe 09 00 82 84 00 04 00 01 02 ce fa",
    ),
    (
        "sync write",
        0xFE,
        Instruction.SYNC_WRITE,
        sync_write_parameters(116, 4, {1: hexes("96000000"), 2: hexes("aa000000")}),
        "ff ff fd 00 fe 11 00 83 74 00 04 00 01 96 00 00 00 02 aa 00 00 00 82 87",
    ),
    (
        "bulk read",
        0xFE,
        Instruction.BULK_READ,
        bulk_read_parameters([BulkReadEntry(1, 144, 2), BulkReadEntry(2, 146, 1)]),
        "ff ff fd 00 fe 0d 00 92 01 90 00 02 00 02 92 00 01 00 1a 05",
    ),
    (
        "fast sync read",
        0xFE,
        Instruction.FAST_SYNC_READ,
        sync_read_parameters(132, 4, [3, 7, 4]),
        "ff ff fd 00 fe 0a 00 8a 84 00 04 00 03 07 04 20 f2",
    ),
]

EMANUAL_STATUSES = [
    ("ping id 1", 1, 0, hexes("06 04 26"), "ff ff fd 00 01 07 00 55 00 06 04 26 65 5d"),
    ("ping id 2", 2, 0, hexes("06 04 26"), "ff ff fd 00 02 07 00 55 00 06 04 26 6f 6d"),
    ("read 166", 1, 0, hexes("a6 00 00 00"), "ff ff fd 00 01 08 00 55 00 a6 00 00 00 8c c0"),
    ("read 2079", 2, 0, hexes("1f 08 00 00"), "ff ff fd 00 02 08 00 55 00 1f 08 00 00 ba be"),
    ("write ok", 1, 0, b"", "ff ff fd 00 01 04 00 55 00 a1 0c"),
    ("bulk read voltage", 1, 0, hexes("77 00"), "ff ff fd 00 01 06 00 55 00 77 00 c3 69"),
    ("bulk read temperature", 2, 0, hexes("24"), "ff ff fd 00 02 05 00 55 00 24 8b a9"),
]


@pytest.mark.parametrize(
    ("name", "device_id", "instruction", "parameters", "wire"),
    EMANUAL_INSTRUCTIONS,
    ids=[case[0] for case in EMANUAL_INSTRUCTIONS],
)
def test_instruction_packets_match_the_emanual(
    name: str, device_id: int, instruction: Instruction, parameters: bytes, wire: str
) -> None:
    assert encode_instruction(device_id, instruction, parameters) == hexes(wire)
    (packet,) = PacketParser().feed(hexes(wire))
    assert packet == Packet(device_id, instruction, parameters, None)


@pytest.mark.parametrize(
    ("name", "device_id", "error", "parameters", "wire"),
    EMANUAL_STATUSES,
    ids=[case[0] for case in EMANUAL_STATUSES],
)
def test_status_packets_match_the_emanual(
    name: str, device_id: int, error: int, parameters: bytes, wire: str
) -> None:
    assert encode_status(device_id, error, parameters) == hexes(wire)
    (packet,) = PacketParser().feed(hexes(wire))
    assert packet == Packet(device_id, Instruction.STATUS, parameters, error)
    assert packet.is_status
    assert not packet.is_fast_read_status


def test_fast_sync_read_status_matches_the_emanual_segment_by_segment() -> None:
    # e-manual, Fast Sync Read (0x8A) example: XC330-T288 ids 3, 7, 4 at positions 166,
    # 2079 and 1023; each device sends its own segment with a running CRC.
    entries = [
        FastReadEntry(3, 0, (166).to_bytes(4, "little")),
        FastReadEntry(7, 0, (2079).to_bytes(4, "little")),
        FastReadEntry(4, 0, (1023).to_bytes(4, "little")),
    ]
    segments = encode_fast_read_status_segments(entries)
    assert segments == [
        hexes("ff ff fd 00 fe 19 00 55 00 03 a6 00 00 00 84 08"),
        hexes("00 07 1f 08 00 00 16 ca"),
        hexes("00 04 ff 03 00 00 d1 9e"),
    ]
    (packet,) = PacketParser().feed(b"".join(segments))
    assert packet.is_fast_read_status
    assert parse_fast_read_status(packet, [4, 4, 4]) == entries


def test_crc16_is_the_robotis_table() -> None:
    # The first entries of the table ROBOTIS publishes (dynamixel-sdk's updateCRC table).
    assert [crc16(bytes([byte])) for byte in range(8)] == [
        0x0000,
        0x8005,
        0x800F,
        0x000A,
        0x801B,
        0x001E,
        0x0014,
        0x8011,
    ]
    handler = sdk.Protocol2PacketHandler()
    data = bytes(range(256)) * 2
    assert crc16(data) == handler.updateCRC(0, list(data), len(data))
    assert crc16(data[100:], crc16(data[:100])) == crc16(data)


def test_stuffing_inserts_fd_after_every_header_pattern() -> None:
    assert stuff(hexes("03 ff ff fd 01")) == hexes("03 ff ff fd fd 01")
    assert stuff(hexes("ff ff fd fd")) == hexes("ff ff fd fd fd")
    assert stuff(hexes("ff ff fd ff ff fd")) == hexes("ff ff fd fd ff ff fd fd")
    assert stuff(hexes("ff fd ff ff")) == hexes("ff fd ff ff")
    packet = encode_instruction(1, Instruction.WRITE, write_parameters(116, hexes("ff ff fd 00")))
    assert packet[5] == 10  # LEN counts the stuffed byte
    assert HEADER not in packet[4:]
    (decoded,) = PacketParser().feed(packet)
    assert decoded.parameters == write_parameters(116, hexes("ff ff fd 00"))


class CapturePort:
    """Just enough of a PortHandler for the SDK to transmit into a buffer or read from one."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.is_using = False
        self.sent = b""
        self.incoming = bytearray(incoming)
        self.timed_out = False

    def clearPort(self) -> None:  # noqa: N802 - the SDK's names
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.sent += bytes(packet)
        return len(packet)

    def readPort(self, length: int) -> bytes:  # noqa: N802
        chunk = bytes(self.incoming[:length])
        del self.incoming[:length]
        return chunk

    def setPacketTimeout(self, length: int) -> None:  # noqa: N802
        pass

    def isPacketTimeout(self) -> bool:  # noqa: N802
        self.timed_out = not self.incoming
        return self.timed_out


payloads = st.one_of(
    st.binary(max_size=40),
    st.lists(st.sampled_from([0x00, 0xFD, 0xFF, 0x01]), max_size=40).map(bytes),
)


@settings(max_examples=300, deadline=None)
@given(device_id=st.integers(0, 252), address=st.integers(0, 700), data=payloads)
def test_write_packets_equal_the_sdks(device_id: int, address: int, data: bytes) -> None:
    assume(data)
    port: Any = CapturePort()
    sdk.Protocol2PacketHandler().writeTxOnly(port, device_id, address, len(data), list(data))
    parameters = write_parameters(address, data)
    ours = encode_instruction(device_id, Instruction.WRITE, parameters)
    if b"\xff\xff\xfd" not in bytes([Instruction.WRITE]) + parameters:
        assert port.sent == ours
    else:
        # dynamixel-sdk 4.1's addStuffing builds the stuffed packet in a new list that
        # txPacket drops, so the SDK sends FF FF FD unstuffed (with a CRC over that). We
        # stuff per the e-manual, and still decode the SDK's packet as a servo would.
        (decoded,) = PacketParser().feed(port.sent)
        if b"\xff\xff\xfd\xfd" not in parameters:
            assert decoded.parameters == parameters


@settings(max_examples=300, deadline=None)
@given(device_id=st.integers(0, 252), error=st.integers(0, 255), data=payloads)
def test_the_sdk_reads_our_status_packets(device_id: int, error: int, data: bytes) -> None:
    assume(data)
    port: Any = CapturePort(encode_status(device_id, error, data))
    received, result, received_error = sdk.Protocol2PacketHandler().readRx(
        port, device_id, len(data)
    )
    assert result == sdk.COMM_SUCCESS
    assert received_error == error
    if bytes(received) != data:
        # dynamixel-sdk 4.1's removeStuffing shifts the packet in place and then looks back
        # at bytes it has already moved, so some stuffed packets come out wrong (with
        # COMM_SUCCESS: the CRC was checked before). Unstuffed ones are always right.
        assert (
            stuff(bytes([Instruction.STATUS, error]) + data)
            != bytes([Instruction.STATUS, error]) + data
        )


def test_the_sdk_misreads_some_stuffed_status_packets() -> None:
    # A reply a real servo sends (stuffed per the e-manual) that the SDK decodes wrongly:
    # reported here because a driver on GroupSyncRead inherits it.
    data = bytes.fromhex("ff ff fd ff fd fd")
    port: Any = CapturePort(encode_status(1, 0, data))
    received, result, _ = sdk.Protocol2PacketHandler().readRx(port, 1, len(data))
    (ours,) = PacketParser().feed(encode_status(1, 0, data))
    assert ours.parameters == data
    assert result == sdk.COMM_SUCCESS
    assert bytes(received) != data


@st.composite
def packets(draw: st.DrawFn) -> Packet:
    parameters = draw(payloads)
    if draw(st.booleans()):
        device_id = draw(st.one_of(st.integers(0, 252), st.just(BROADCAST_ID)))
        instruction = draw(st.sampled_from([i for i in Instruction if i != Instruction.STATUS]))
        return Packet(device_id, instruction, parameters, None)
    return Packet(
        draw(st.integers(0, 252)), Instruction.STATUS, parameters, draw(st.integers(0, 255))
    )


@settings(max_examples=400, deadline=None)
@given(items=st.lists(packets(), min_size=1, max_size=6), data=st.data())
def test_encode_then_parse_round_trips_in_any_split(
    items: list[Packet], data: st.DataObject
) -> None:
    stream = b"".join(item.encode() for item in items)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    parser = PacketParser()
    out: list[Packet] = []
    start = 0
    for cut in [*cuts, len(stream)]:
        out += parser.feed(stream[start:cut])
        start = cut
    assert out == items
    assert parser.crc_errors == parser.length_errors == parser.skipped_bytes == 0
    assert parser.pending == 0


@settings(max_examples=200, deadline=None)
@given(body=payloads)
def test_unstuff_inverts_stuff_and_stuffed_bodies_hold_no_header(body: bytes) -> None:
    stuffed = stuff(body)
    assert unstuff(stuffed) == body
    assert HEADER not in stuffed


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage=st.binary(max_size=300), cuts=st.lists(st.integers(0, 300), max_size=5))
def test_random_bytes_never_raise_and_yield_only_valid_frames(
    garbage: bytes, cuts: list[int]
) -> None:
    parser = PacketParser()
    out: list[Packet] = []
    start = 0
    for cut in [*sorted(cuts), len(garbage)]:
        out += parser.feed(garbage[start:cut])
        start = max(start, cut)
    for packet in out:
        # A yielded packet is one whose frame is in the input with a matching CRC.
        assert packet.encode() in garbage or packet.is_fast_read_status


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    items=st.lists(packets(), min_size=2, max_size=5),
    position=st.integers(0, 10_000),
    bit=st.integers(0, 7),
    noise=st.binary(max_size=20),
)
def test_a_flipped_bit_loses_at_most_its_packet(
    items: list[Packet], position: int, bit: int, noise: bytes
) -> None:
    frames = [item.encode() for item in items]
    stream = bytearray(noise + b"".join(frames))
    position %= len(stream)
    stream[position] ^= 1 << bit
    parser = PacketParser()
    out = parser.feed(bytes(stream))
    # Later traffic: a LEN corrupted upwards waits for bytes, then fails its CRC.
    out += parser.feed(bytes(1100))
    # Nothing made up: every packet yielded is one that was sent, in order …
    remaining = iter(items)
    assert all(any(packet == sent for sent in remaining) for packet in out)
    # … and exactly the frame holding the flipped bit is lost.
    assert len(out) == len(items) - (position >= len(noise))


@settings(max_examples=100, deadline=None)
@given(items=st.lists(packets(), min_size=1, max_size=4))
def test_truncated_streams_yield_only_the_complete_packets(items: list[Packet]) -> None:
    frames = [item.encode() for item in items]
    stream = b"".join(frames)
    for cut in range(len(stream)):
        complete = 0
        total = 0
        for frame in frames:
            total += len(frame)
            if total <= cut:
                complete += 1
        parser = PacketParser()
        assert parser.feed(stream[:cut]) == items[:complete]
        assert parser.feed(stream[cut:]) == items[complete:]


def test_parser_counts_what_it_drops_and_resynchronises() -> None:
    good = encode_status(1, 0, b"\x01\x02")
    bad = bytearray(good)
    bad[-3] ^= 0xFF
    parser = PacketParser()
    out = parser.feed(b"\x00\xffjunk" + bytes(bad) + good)
    assert out == [Packet(1, Instruction.STATUS, b"\x01\x02", 0)]
    assert parser.crc_errors == 1
    assert parser.skipped_bytes > 0
    impossible = HEADER + bytes([0xFD, 3, 0, 1, 0, 0])  # id 0xFD is never used
    assert parser.feed(impossible + good) == [Packet(1, Instruction.STATUS, b"\x01\x02", 0)]
    assert parser.length_errors == 1
    huge = HEADER + bytes([1, 0xFF, 0xFF, 2])  # LEN beyond the SDK's 1024
    assert parser.feed(huge + good) == [Packet(1, Instruction.STATUS, b"\x01\x02", 0)]


def test_an_unknown_instruction_still_parses_as_its_byte() -> None:
    (packet,) = PacketParser().feed(encode_instruction(5, 0x7E, b"\x01"))
    assert packet.instruction == 0x7E
    assert packet.error is None


def test_a_partial_packet_can_be_reset() -> None:
    parser = PacketParser()
    packet = encode_instruction(1, Instruction.PING)
    assert parser.feed(packet[:6]) == []
    assert parser.pending == 6
    parser.reset()
    assert parser.pending == 0
    assert parser.feed(packet[6:] + packet) == [Packet(1, Instruction.PING, b"", None)]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: encode_instruction(253, Instruction.PING), "device id"),
        (lambda: encode_instruction(-1, Instruction.PING), "device id"),
        (lambda: encode_instruction(1, 256), "instruction"),
        (lambda: encode_status(BROADCAST_ID, 0), "device id"),
        (lambda: encode_status(1, 300), "error"),
        (lambda: read_parameters(70_000, 1), "0–65535"),
        (lambda: sync_write_parameters(116, 4, {1: b"\x00"}), "expected 4"),
        (lambda: parse_read_parameters(b"\x00"), "4 parameter bytes"),
        (lambda: parse_write_parameters(b"\x00\x00"), "address and data"),
        (lambda: parse_sync_read_parameters(b"\x00" * 4), "SYNC_READ"),
        (lambda: parse_sync_write_parameters(b"\x74\x00\x04\x00\x01\x00"), "do not fit"),
        (lambda: parse_bulk_read_parameters(b"\x01\x02"), "5-byte records"),
        (lambda: encode_fast_read_status_segments([]), "at least one"),
    ],
)
def test_bad_arguments_raise_value_errors_that_say_why(call: Any, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()


def test_parameter_layouts_round_trip() -> None:
    assert parse_read_parameters(read_parameters(132, 10)) == (132, 10)
    assert parse_write_parameters(write_parameters(104, b"\x01\x02")) == (104, b"\x01\x02")
    assert parse_sync_read_parameters(sync_read_parameters(126, 10, [1, 5])) == (126, 10, (1, 5))
    data = {1: b"\x01\x00\x00\x00", 9: b"\xff\xff\xff\xff"}
    assert parse_sync_write_parameters(sync_write_parameters(104, 4, data)) == (104, 4, data)
    entries = (BulkReadEntry(1, 132, 4), BulkReadEntry(2, 70, 1))
    assert parse_bulk_read_parameters(bulk_read_parameters(entries)) == entries


@settings(max_examples=200, deadline=None)
@given(
    entries=st.lists(
        st.tuples(st.integers(0, 252), st.integers(0, 255), payloads), min_size=1, max_size=6
    )
)
def test_fast_read_status_round_trips(entries: list[tuple[int, int, bytes]]) -> None:
    records = [FastReadEntry(i, e, d) for i, e, d in entries]
    (packet,) = PacketParser().feed(encode_fast_read_status(records))
    assert parse_fast_read_status(packet, [len(d) for _, _, d in entries]) == records


def test_fast_read_status_checks_its_inner_crcs_and_lengths() -> None:
    records = [FastReadEntry(1, 0, b"\x01\x02"), FastReadEntry(2, 0, b"\x03\x04")]
    (packet,) = PacketParser().feed(encode_fast_read_status(records))
    with pytest.raises(ValueError, match="expected"):
        parse_fast_read_status(packet, [2])
    broken = bytearray(packet.parameters)
    broken[4] ^= 0x01  # the first segment's CRC
    with pytest.raises(ValueError, match="bad CRC in segment 0"):
        parse_fast_read_status(Packet(BROADCAST_ID, Instruction.STATUS, bytes(broken), 0), [2, 2])
    with pytest.raises(ValueError, match="not a fast-read status"):
        parse_fast_read_status(Packet(1, Instruction.STATUS, b"", 0), [2])


def test_error_byte_helpers() -> None:
    assert error_number(ALERT_BIT | ErrorCode.DATA_RANGE) == ErrorCode.DATA_RANGE
    assert has_alert(ALERT_BIT)
    assert not has_alert(ErrorCode.ACCESS)
