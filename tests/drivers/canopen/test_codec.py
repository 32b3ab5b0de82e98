"""CANopen frame codecs: every frame round-trips, and garbage never crashes a decoder."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from herdsman.drivers.canopen.codec import (
    EmcyMessage,
    FrameError,
    PdoEntry,
    PdoLayout,
    SdoFrame,
    SdoKind,
    decode_emcy,
    decode_heartbeat,
    decode_nmt,
    decode_sdo,
    decode_sync,
    encode_emcy,
    encode_heartbeat,
    encode_nmt,
    encode_sdo,
    encode_sync,
)
from herdsman.drivers.canopen.objects import (
    STATUSWORD_BITS,
    Command,
    DriveState,
    decode_command,
    describe_emcy,
    drive_state,
)

_garbage = st.binary(min_size=0, max_size=12)
_entry = st.builds(
    PdoEntry,
    index=st.integers(0x1000, 0xFFFF),
    subindex=st.integers(0, 255),
    bits=st.sampled_from([8, 16, 32]),
    signed=st.booleans(),
)


@st.composite
def _layout_and_values(draw: st.DrawFn) -> tuple[PdoLayout, tuple[int, ...]]:
    entries = []
    size = 0
    for entry in draw(st.lists(_entry, min_size=1, max_size=8)):
        if size + entry.bits // 8 > 8:
            break
        entries.append(entry)
        size += entry.bits // 8
    values = []
    for entry in entries:
        low = -(2 ** (entry.bits - 1)) if entry.signed else 0
        high = 2 ** (entry.bits - 1) - 1 if entry.signed else 2**entry.bits - 1
        values.append(draw(st.integers(low, high)))
    return PdoLayout(entries), tuple(values)


@given(_layout_and_values())
def test_pdo_data_round_trips(case: tuple[PdoLayout, tuple[int, ...]]) -> None:
    layout, values = case
    data = layout.pack(values)
    assert len(data) == layout.size <= 8
    assert layout.unpack(data) == values


@given(_layout_and_values(), st.binary(min_size=8, max_size=8))
def test_pack_into_writes_what_pack_gives_and_leaves_the_rest(
    case: tuple[PdoLayout, tuple[int, ...]], before: bytes
) -> None:
    layout, values = case
    buffer = bytearray(before)
    layout.pack_into(buffer, values)
    assert bytes(buffer[: layout.size]) == layout.pack(values)
    assert buffer[layout.size :] == before[layout.size :]


def test_pack_into_refuses_values_that_do_not_fit() -> None:
    layout = PdoLayout([PdoEntry(0x6040, 0, 16), PdoEntry(0x60FF, 0, 32, True)])
    with pytest.raises(FrameError):
        layout.pack_into(bytearray(6), (0x1_0000, 0))
    with pytest.raises(FrameError):
        layout.pack_into(bytearray(3), (0, 0))


def test_drive_state_is_the_first_cia_402_pattern_that_matches_for_every_word() -> None:
    patterns = [
        (0x4F, 0x00),
        (0x4F, 0x40),
        (0x6F, 0x21),
        (0x6F, 0x23),
        (0x6F, 0x27),
        (0x6F, 0x07),
        (0x4F, 0x0F),
        (0x4F, 0x08),
    ]
    states = [
        DriveState.NOT_READY_TO_SWITCH_ON,
        DriveState.SWITCH_ON_DISABLED,
        DriveState.READY_TO_SWITCH_ON,
        DriveState.SWITCHED_ON,
        DriveState.OPERATION_ENABLED,
        DriveState.QUICK_STOP_ACTIVE,
        DriveState.FAULT_REACTION_ACTIVE,
        DriveState.FAULT,
    ]
    for word in range(0x10000):
        expected = next(
            (
                state
                for (mask, value), state in zip(patterns, states, strict=True)
                if word & mask == value
            ),
            None,
        )
        assert drive_state(word) is expected


@given(_entry)
def test_pdo_mapping_values_round_trip(entry: PdoEntry) -> None:
    assert PdoEntry.from_mapping_value(entry.mapping_value, signed=entry.signed) == entry


@given(_layout_and_values(), _garbage)
def test_a_pdo_of_another_length_is_refused_never_a_value(
    case: tuple[PdoLayout, tuple[int, ...]], data: bytes
) -> None:
    layout, _ = case
    if len(data) == layout.size:
        assert len(layout.unpack(data)) == len(layout.entries)
    else:
        with pytest.raises(FrameError):
            layout.unpack(data)


def test_a_value_that_does_not_fit_its_entry_is_refused() -> None:
    layout = PdoLayout([PdoEntry(0x6040, 0, 16), PdoEntry(0x6071, 0, 16, signed=True)])
    with pytest.raises(FrameError):
        layout.pack((0x0F, 40000))
    with pytest.raises(ValueError, match="exceeds 8"):
        PdoLayout([PdoEntry(0x6064, 0, 32, True)] * 3)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.binary(min_size=5, max_size=5))
def test_emcy_round_trips(code: int, register: int, manufacturer: bytes) -> None:
    message = EmcyMessage(code, register, manufacturer)
    assert decode_emcy(encode_emcy(message)) == message
    assert describe_emcy(code)  # every code has a meaning or a class


def test_emcy_codes_have_their_cia_meanings() -> None:
    assert describe_emcy(0x4310) == "excess temperature, drive"
    assert describe_emcy(0x8250) == "RPDO timeout"
    assert describe_emcy(0x2399) == "current, device output side"
    assert describe_emcy(0xFF42) == "device specific"


@given(st.sampled_from([0x00, 0x04, 0x05, 0x7F]))
def test_heartbeats_round_trip(state: int) -> None:
    assert decode_heartbeat(encode_heartbeat(state)) == state


@given(st.sampled_from([0x01, 0x02, 0x80, 0x81, 0x82]), st.integers(0, 127))
def test_nmt_commands_round_trip(command: int, node_id: int) -> None:
    assert decode_nmt(encode_nmt(command, node_id)) == (command, node_id)


@given(st.none() | st.integers(1, 240))
def test_sync_round_trips(counter: int | None) -> None:
    assert decode_sync(encode_sync(counter)) == counter


_sdo_frames = st.one_of(
    st.builds(
        SdoFrame,
        kind=st.sampled_from([SdoKind.UPLOAD_REQUEST, SdoKind.DOWNLOAD_RESPONSE]),
        index=st.integers(0, 0xFFFF),
        subindex=st.integers(0, 255),
    ),
    st.builds(
        SdoFrame,
        kind=st.sampled_from([SdoKind.DOWNLOAD_REQUEST, SdoKind.UPLOAD_RESPONSE]),
        index=st.integers(0, 0xFFFF),
        subindex=st.integers(0, 255),
        data=st.binary(min_size=1, max_size=4),
    ),
    st.builds(
        SdoFrame,
        kind=st.just(SdoKind.ABORT),
        index=st.integers(0, 0xFFFF),
        subindex=st.integers(0, 255),
        abort_code=st.integers(0, 0xFFFFFFFF),
    ),
)


@given(_sdo_frames)
def test_expedited_sdo_frames_round_trip(frame: SdoFrame) -> None:
    from_server = frame.kind in (SdoKind.UPLOAD_RESPONSE, SdoKind.DOWNLOAD_RESPONSE)
    data = encode_sdo(frame, from_server=from_server)
    assert len(data) == 8
    assert decode_sdo(data, from_server=from_server) == frame


def test_a_request_from_a_server_is_refused() -> None:
    with pytest.raises(FrameError):
        encode_sdo(SdoFrame(SdoKind.UPLOAD_REQUEST, 0x1000, 0), from_server=True)


@given(_garbage, st.booleans())
def test_garbage_never_crashes_a_decoder(data: bytes, from_server: bool) -> None:
    decoders = [
        decode_emcy,
        decode_heartbeat,
        decode_nmt,
        decode_sync,
        lambda d: decode_sdo(d, from_server=from_server),
    ]
    for decode in decoders:
        with contextlib.suppress(FrameError):
            decode(data)


@given(st.integers(0, 0xFFFF))
def test_every_statusword_decodes_to_a_state_or_none_and_commands_to_a_command(
    word: int,
) -> None:
    state = drive_state(word)
    assert state is None or isinstance(state, DriveState)
    assert isinstance(decode_command(word), Command)


def test_state_patterns_and_commands_are_the_cia_402_ones() -> None:
    for state, bits in STATUSWORD_BITS.items():
        assert drive_state(bits | 0x0200 | 0x0400) is state  # remote, target reached
    assert decode_command(0x06) is Command.SHUTDOWN
    assert decode_command(0x07) is Command.SWITCH_ON
    assert decode_command(0x0F) is Command.ENABLE_OPERATION
    assert decode_command(0x02) is Command.QUICK_STOP
    assert decode_command(0x0B) is Command.QUICK_STOP
    assert decode_command(0x00) is Command.DISABLE_VOLTAGE
    assert decode_command(0x8D) is Command.DISABLE_VOLTAGE
