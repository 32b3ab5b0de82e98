"""The Dynamixel driver's operating modes, against emulated servos, bus by bus."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind, SlotSpec
from herdsman.drivers.dynamixel.bus import DynamixelBus
from herdsman.drivers.dynamixel.control_table import Item, model_by_name
from herdsman.drivers.errors import DeviceMismatchError, DeviceMissingError
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo
from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial

_RIGS: list[Rig] = []


@pytest.fixture(autouse=True)
def _close_rigs() -> Iterator[None]:
    """Every rig's bus is closed after its test, whatever the test left open."""
    yield
    while _RIGS:
        _RIGS.pop().bus.close()


class Rig:
    """Emulated servos, an emulated clock, and the real driver on them."""

    def __init__(self, modes: list[str], *, model: str = "XM430-W350", expect: str | None = None):
        info = model_by_name(model)
        self.time_s = 0.0
        self.chain = ServoChain([EmulatedServo(i + 1, info) for i in range(len(modes))])
        self.serial = InProcessSerial(self.chain, clock=lambda: self.time_s)
        slots = [
            SlotSpec(device_id=i + 1, mode=mode, model=expect, min_firmware=None, label=f"j{i}")
            for i, mode in enumerate(modes)
        ]
        config = BusConfig(
            name="rig", protocol="dynamixel", port="emulated://rig", latency_timer_ms=1.0
        )
        self.bus = DynamixelBus(config, slots, settings=HardwareConfig(), port=self.serial)
        _RIGS.append(self)

    def run(self, kind: list[GoalKind], goal: list[float], seconds: float) -> np.ndarray:
        sample = None
        for _ in range(round(seconds / 0.01)):
            self.bus.write(np.array(kind, dtype=np.int8), np.array(goal), self.time_s)
            self.time_s += 0.01
            self.chain.advance(self.time_s)
            sample = self.bus.read(self.time_s)
        assert sample is not None
        assert sample.ok.all()
        return np.stack([sample.position_rad, sample.velocity_rad_s, sample.effort_n_m])


def test_each_mode_drives_its_goal() -> None:
    rig = Rig(["velocity", "position", "extended_position", "current"])
    rig.bus.open()
    rig.bus.activate(0.0)
    modes = [rig.chain.servo(i).operating_mode for i in range(1, 5)]
    assert modes == [1, 3, 4, 0]
    # the current-mode servo works against a load that matches its torque, so it stands
    rig.chain.servo(4).external_torque_n_m = -0.5
    kinds = [GoalKind.VELOCITY, GoalKind.POSITION, GoalKind.POSITION, GoalKind.EFFORT]
    position, velocity, effort = rig.run(kinds, [2.0, 1.0, 9.0, 0.5], 2.0)
    assert velocity[0] == pytest.approx(2.0, abs=0.03)
    assert position[1] == pytest.approx(1.0, abs=0.01)
    assert position[2] == pytest.approx(9.0, abs=0.02)  # more than a turn: multi-turn mode
    assert effort[3] == pytest.approx(0.5, rel=0.05)  # current → torque through the Kt
    assert abs(velocity[3]) < 0.2  # the goal current is quantised (2.69 mA): a slow creep
    goal_current = rig.chain.servo(4).value(Item.GOAL_CURRENT)
    kt = model_by_name("XM430-W350").torque_n_m_per_a
    assert goal_current == round(0.5 / kt / 0.00269)


def test_a_position_goal_beyond_the_limits_is_clamped_to_them() -> None:
    rig = Rig(["position"])
    rig.bus.open()
    rig.bus.activate(0.0)
    rig.run([GoalKind.POSITION], [100.0], 0.05)
    assert rig.chain.servo(1).value(Item.GOAL_POSITION) == 4095
    rig.run([GoalKind.POSITION], [math.nan], 0.05)
    # a non-finite goal holds the measured position instead
    assert rig.chain.servo(1).value(Item.GOAL_POSITION) <= 4095


def test_activation_starts_position_servos_where_they_are() -> None:
    rig = Rig(["position"])
    rig.chain.servo(1).set_shaft_state(position_rad=2.0)
    rig.bus.open()
    rig.bus.activate(0.0)
    assert rig.chain.servo(1).value(Item.GOAL_POSITION) == round(2.0 / (2 * math.pi / 4096))
    position, _, _ = rig.run([GoalKind.STOP], [0.0], 0.2)
    assert position[0] == pytest.approx(2.0, abs=0.005)


def test_the_wrong_model_and_a_missing_mode_are_refused_at_open() -> None:
    rig = Rig(["velocity"], expect="XL430-W250")
    with pytest.raises(DeviceMismatchError, match="is a XM430-W350, the team file says XL430-W250"):
        rig.bus.open()
    rig = Rig(["current"], model="XL430-W250")
    with pytest.raises(DeviceMismatchError, match="XL430-W250 has no current mode"):
        rig.bus.open()


def test_a_missing_servo_is_named_at_open() -> None:
    rig = Rig(["velocity", "velocity"])
    rig.chain.faults.mute(2)
    with pytest.raises(DeviceMissingError, match="j1: no reply to PING"):
        rig.bus.open()
