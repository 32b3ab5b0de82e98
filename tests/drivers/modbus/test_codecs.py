"""Register codecs and reply checks: round trips, and garbage never becomes a value."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymodbus.pdu import ExceptionResponse
from pymodbus.pdu.register_message import (
    ReadHoldingRegistersResponse,
    WriteMultipleRegistersResponse,
)

from herdsman.drivers.errors import UnknownModelError
from herdsman.drivers.modbus.bus import (
    ModbusTransactionError,
    check_read_response,
    check_write_response,
)
from herdsman.drivers.modbus.register_map import (
    decode_value,
    describe_fault,
    encode_value,
    load_map,
    parse_map,
)

RANGES = {
    "u16": (0, 0xFFFF),
    "i16": (-0x8000, 0x7FFF),
    "u32": (0, 0xFFFFFFFF),
    "i32": (-0x80000000, 0x7FFFFFFF),
}


@given(st.sampled_from(sorted(RANGES)), st.sampled_from(["big", "little"]), st.data())
def test_integers_round_trip_through_registers(kind: str, order: str, data: st.DataObject) -> None:
    low, high = RANGES[kind]
    value = data.draw(st.integers(low, high))
    words = encode_value(value, kind, order)
    assert all(0 <= w <= 0xFFFF for w in words)
    assert decode_value(words, kind, order) == value


def test_word_order_puts_the_high_word_first_for_big() -> None:
    assert encode_value(0x12345678, "u32", "big") == [0x1234, 0x5678]
    assert encode_value(0x12345678, "u32", "little") == [0x5678, 0x1234]
    assert decode_value([0xFFFF, 0xFFFE], "i32", "big") == -2


@given(st.lists(st.integers(-(1 << 20), 1 << 20), max_size=4), st.sampled_from(sorted(RANGES)))
def test_garbage_registers_raise_or_decode_in_range(words: list[int], kind: str) -> None:
    try:
        value = decode_value(words, kind)
    except ValueError:
        return
    low, high = RANGES[kind]
    assert low <= value <= high


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_si_targets_scale_round_and_clamp_and_never_send_nan(speed_rad_s: float) -> None:
    zlac = load_map("ZLAC8015D")
    target = zlac.modes["velocity"].target
    raw = zlac.to_raw(target, speed_rad_s)
    assert -3000 <= raw <= 3000
    if not math.isfinite(speed_rad_s):
        assert raw == 0
    elif abs(speed_rad_s) < 300:
        # 1 rpm steps: the error is at most half a step
        assert abs(zlac.to_si(target, raw) - speed_rad_s) <= 0.5 * 2 * math.pi / 60 + 1e-9


def test_the_zlac_map_scales_velocity_and_counts_to_si() -> None:
    zlac = load_map("zlac8015d")
    assert zlac.to_si(zlac.registers["actual_velocity"], 600) == pytest.approx(2 * math.pi)
    assert zlac.to_si(zlac.registers["actual_position"], 16384) == pytest.approx(2 * math.pi)
    assert describe_fault(zlac, 0x0404) == (
        "over-current, motor over-temperature (fault code 0x0404)"
    )
    assert "unknown fault bits 0x8000" in describe_fault(zlac, 0x8000)


@given(
    st.one_of(
        st.none(),
        st.integers(),
        st.builds(ExceptionResponse, st.integers(1, 127), st.integers(0, 255)),
        st.builds(
            lambda regs: ReadHoldingRegistersResponse(registers=regs),
            st.lists(st.integers(-5, 70000), max_size=12),
        ),
        st.builds(
            lambda a, c: WriteMultipleRegistersResponse(address=a, count=c),
            st.integers(0, 0xFFFF),
            st.integers(0, 10),
        ),
    )
)
def test_odd_replies_never_crash_and_never_produce_a_value(response: object) -> None:
    try:
        words = check_read_response(response, address=0x20A5, count=8, unit=1)
    except ModbusTransactionError:
        pass
    else:
        assert len(words) == 8
        assert all(0 <= w <= 0xFFFF for w in words)
    try:
        check_write_response(response, address=0x2088, count=2, unit=1)
    except ModbusTransactionError:
        pass
    else:
        assert getattr(response, "address", None) == 0x2088


def test_exception_replies_name_the_unit_function_and_register() -> None:
    expected = r"^unit 2: illegal data address \(exception 2\) reading 0x20AB$"
    with pytest.raises(ModbusTransactionError, match=expected):
        check_read_response(ExceptionResponse(3, 2), address=0x20AB, count=1, unit=2)


def test_a_broken_map_names_the_key() -> None:
    with pytest.raises(UnknownModelError, match=r"registers\.fault: missing key 'type'"):
        parse_map(
            {"axes": 1, "counts_per_turn": 4096, "registers": {"fault": {"address": [1]}}},
            source="mine.toml",
        )
    with pytest.raises(UnknownModelError, match=r"no Modbus register map 'nope\.toml'"):
        load_map("nope.toml")


def test_register_access_and_power_on_default_are_checked() -> None:
    base = {"address": [1], "type": "u16"}
    for extra, message in (
        ({"access": "wo"}, r"registers\.fault\.access: must be 'ro' or 'rw'"),
        ({"default": 70000}, r"registers\.fault\.default: must be an integer"),
    ):
        with pytest.raises(UnknownModelError, match=message):
            parse_map(
                {"axes": 1, "counts_per_turn": 4096, "registers": {"fault": base | extra}},
                source="mine.toml",
            )
    zlac = load_map("ZLAC8015D")
    assert zlac.registers["actual_velocity"].access == "ro"
    assert zlac.registers["accel_time"].default == 500
    assert zlac.registers["bus_voltage"].si_per_raw == pytest.approx(0.01)
