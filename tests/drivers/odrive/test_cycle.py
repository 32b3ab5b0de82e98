"""The ODrive driver's cyclic path: prebuilt setpoint frames and what a read takes in.

Setpoints go out in one prebuilt frame per axis whose data is rewritten each cycle; the
payload must be what :func:`~herdsman.drivers.odrive.protocol.encode` gives. Frames received
between two reads leave one entry per axis and kind, the latest, however many came; the
read sees exactly those.
"""

from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.drivers.odrive.bus import ODriveCanBus
from herdsman.drivers.odrive.protocol import Command, arbitration_id, encode

MODES = {3: "velocity", 4: "position", 5: "current"}


def _driver(port: can.BusABC | None = None) -> ODriveCanBus:
    config = BusConfig(name="can", protocol="odrive_can", port="x", interface="virtual")
    slots = [
        SlotSpec(device_id=node, mode=mode, model=None, min_firmware=None, label=f"axis {node}")
        for node, mode in MODES.items()
    ]
    return ODriveCanBus(config, slots, settings=HardwareConfig(), port=port)


def _estimate(node: int, position_turns: float) -> can.Message:
    return can.Message(
        arbitration_id=arbitration_id(node, Command.GET_ENCODER_ESTIMATES),
        is_extended_id=False,
        data=struct.pack("<ff", position_turns, 0.5),
    )


@pytest.mark.parametrize("frames", [1, 3, 2000])
def test_a_read_sees_the_latest_estimate_however_many_came(frames: int) -> None:
    driver = _driver()
    for k in range(frames):
        for node in MODES:
            driver._on_message(_estimate(node, 0.25 * k + node))
    assert len(driver._unseen) == len(MODES)  # one entry per axis and kind, the latest
    sample = driver.read(0.0)
    assert sample.ok.all()
    expected = [(0.25 * (frames - 1) + node) * 2 * math.pi for node in MODES]
    assert sample.position_rad == pytest.approx(expected)
    assert not driver._unseen
    # Nothing new: the estimates age out instead of being seen again.
    assert not driver.read(1.0).ok.any()
    driver._on_message(_estimate(3, 9.0))
    assert driver.read(1.0).ok.tolist() == [True, False, False]


def test_setpoint_frames_carry_what_encode_gives() -> None:
    channel = "herdsman-odrive-cycle-test"
    port = can.Bus(interface="virtual", channel=channel)
    tap = can.Bus(interface="virtual", channel=channel)
    driver = _driver(port)
    driver._can = port  # as open() takes the given bus (the axes it would wait for are absent)
    try:
        cases = [(1.5, None), (-40.0, 2.0), (None, 0.25)]
        for value_velocity, value_position in cases:
            with driver._lock:
                driver._send_goal(0, value_velocity)
                driver._send_goal(1, value_position)
                driver._send_goal(2, value_velocity)
            sent = {}
            while (message := tap.recv(0.0)) is not None:
                sent[message.arbitration_id] = bytes(message.data)
            velocity = 0.0 if value_velocity is None else value_velocity / (2 * math.pi)
            hold = driver._hold_turns[1]
            torque = 0.0 if value_velocity is None else value_velocity
            assert sent == {
                arbitration_id(3, Command.SET_INPUT_VEL): encode(
                    Command.SET_INPUT_VEL, velocity, 0.0
                ),
                arbitration_id(4, Command.SET_INPUT_POS): encode(Command.SET_INPUT_POS, hold, 0, 0),
                arbitration_id(5, Command.SET_INPUT_TORQUE): encode(
                    Command.SET_INPUT_TORQUE, torque
                ),
            }
        assert driver.send_failures == 0
        assert np.isfinite(driver._hold_turns).all()
    finally:
        driver._can = None
        tap.shutdown()
        port.shutdown()
