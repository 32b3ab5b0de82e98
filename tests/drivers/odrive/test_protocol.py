"""CAN Simple codecs: ids and payloads round-trip, garbage never crashes or becomes a value."""

from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.drivers.odrive.bus import ODriveCanBus
from herdsman.drivers.odrive.protocol import (
    AXIS_ERRORS,
    MESSAGES,
    Command,
    arbitration_id,
    decode,
    describe_errors,
    encode,
    split_id,
)

_FLOAT32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def test_ids_and_layouts_are_the_documented_ones() -> None:
    # The documentation's example: axis 0x01, command 0x0C → 0x2C.
    assert arbitration_id(0x01, Command.SET_INPUT_POS) == 0x2C
    assert arbitration_id(3, Command.HEARTBEAT) == 0x61
    assert MESSAGES[Command.GET_ENCODER_ESTIMATES].layout == "<ff"
    assert MESSAGES[Command.HEARTBEAT].length == 8
    assert encode(Command.SET_AXIS_STATE, 8) == struct.pack("<I", 8) + bytes(4)
    assert encode(Command.SET_INPUT_VEL, 1.0, 0.0) == struct.pack("<ff", 1.0, 0.0)
    assert describe_errors(0x2000 | 0x100) == "DC bus over-voltage, motor over-temperature"
    assert describe_errors(0x8000_0000) == "unknown error bits 0x80000000"
    with pytest.raises(ValueError, match="node id"):
        arbitration_id(64, Command.HEARTBEAT)


@given(node=st.integers(0, 63), command=st.integers(0, 31))
def test_arbitration_ids_round_trip(node: int, command: int) -> None:
    assert split_id(arbitration_id(node, command)) == (node, command)


@given(st.data())
def test_every_message_round_trips(data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(sorted(MESSAGES)))
    spec = MESSAGES[command]
    values = []
    for code in spec.layout.lstrip("<").replace("x", ""):
        if code == "f":
            values.append(data.draw(_FLOAT32))
        else:
            size = struct.calcsize(code)
            signed = code.islower()
            low, high = (
                (-(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1)
                if signed
                else (0, 2 ** (8 * size) - 1)
            )
            values.append(data.draw(st.integers(low, high)))
    if command is Command.HEARTBEAT:
        values[3] &= 1
    payload = encode(command, *values)
    assert len(payload) == spec.length
    assert decode(command, payload) == tuple(values)


@given(command=st.sampled_from(sorted(MESSAGES)), payload=st.binary(max_size=12))
def test_garbage_payloads_never_raise_and_never_give_nan(command: Command, payload: bytes) -> None:
    values = decode(command, payload)
    if values is not None:
        assert len(payload) == MESSAGES[command].length
        assert all(math.isfinite(v) for v in values)


def _driver() -> ODriveCanBus:
    config = BusConfig(name="can", protocol="odrive_can", port="x", interface="virtual")
    slots = [SlotSpec(device_id=3, mode="velocity", model=None, min_firmware=None, label="axis")]
    return ODriveCanBus(config, slots, settings=HardwareConfig())


@given(
    arbitration=st.integers(0, 0x1FFF_FFFF),
    payload=st.binary(max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
    error=st.booleans(),
)
def test_garbage_frames_never_crash_the_listener_or_become_an_estimate(
    arbitration: int, payload: bytes, extended: bool, remote: bool, error: bool
) -> None:
    driver = _driver()
    if not extended:
        arbitration &= 0x7FF
    message = can.Message(
        arbitration_id=arbitration,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        data=None if remote else payload,
        dlc=len(payload),
    )
    driver._on_message(message)
    sample = driver.read(0.0)
    estimate = decode(Command.GET_ENCODER_ESTIMATES, payload)
    genuine = (
        arbitration == arbitration_id(3, Command.GET_ENCODER_ESTIMATES)
        and not (extended or remote or error)
        and estimate is not None
    )
    assert bool(sample.ok[0]) == genuine
    if genuine:
        assert estimate is not None
        assert sample.position_rad[0] == pytest.approx(estimate[0] * 2 * math.pi)
    assert np.all(np.isfinite(sample.position_rad))


def test_a_nan_estimate_is_dropped_and_the_last_good_one_ages_out() -> None:
    driver = _driver()
    node_id = arbitration_id(3, Command.GET_ENCODER_ESTIMATES)
    good = can.Message(
        arbitration_id=node_id, is_extended_id=False, data=struct.pack("<ff", 1.0, 2.0)
    )
    driver._on_message(good)
    assert driver.read(0.0).ok[0]
    nan = can.Message(
        arbitration_id=node_id, is_extended_id=False, data=struct.pack("<ff", math.nan, 0.0)
    )
    driver._on_message(nan)
    assert driver.garbage_frames == 1
    assert driver.read(0.01).ok[0]  # the good one is 10 ms old: still fresh (timeout 20 ms)
    assert not driver.read(0.05).ok[0]  # 50 ms old: stale, never a value


def test_error_table_covers_the_documented_bits() -> None:
    assert AXIS_ERRORS[0x0100_0000] == "watchdog timer expired"
    assert sum(AXIS_ERRORS) & 0x2000
