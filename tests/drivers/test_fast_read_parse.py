"""The driver's fast-read path skips the segment CRCs the final CRC already covers."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.drivers.dynamixel.protocol import (
    FastReadEntry,
    PacketParser,
    encode_fast_read_status,
    parse_fast_read_status,
)

entries = st.lists(
    st.builds(
        FastReadEntry,
        st.integers(0, 252),
        st.integers(0, 255),
        st.binary(min_size=10, max_size=10),
    ),
    min_size=1,
    max_size=8,
)


@settings(max_examples=200, deadline=None)
@given(entries)
def test_skipping_segment_crcs_gives_the_same_entries(given_entries: list[FastReadEntry]) -> None:
    packets = PacketParser().feed(encode_fast_read_status(given_entries))
    assert len(packets) == 1
    lengths = [10] * len(given_entries)
    checked = parse_fast_read_status(packets[0], lengths)
    unchecked = parse_fast_read_status(packets[0], lengths, check_segment_crcs=False)
    assert unchecked == checked == given_entries


@settings(max_examples=200, deadline=None)
@given(entries, st.data())
def test_a_flipped_bit_never_reaches_the_unchecked_split(
    given_entries: list[FastReadEntry], data: st.DataObject
) -> None:
    wire = bytearray(encode_fast_read_status(given_entries))
    index = data.draw(st.integers(7, len(wire) - 1))
    wire[index] ^= 1 << data.draw(st.integers(0, 7))
    for packet in PacketParser().feed(bytes(wire)):
        # whatever survives the final CRC is exactly what was sent
        if packet.is_fast_read_status and len(given_entries) > 0:
            lengths = [10] * len(given_entries)
            try:
                split = parse_fast_read_status(packet, lengths, check_segment_crcs=False)
            except ValueError:
                continue
            assert split == given_entries
