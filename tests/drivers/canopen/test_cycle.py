"""The CANopen driver's cyclic path: RPDO payloads, goal conversion and TPDO decoding.

The cycle rewrites one prebuilt frame per drive and converts goals in one Python loop; these
tests pin both to the reference: ``PdoLayout.pack`` of the CiA 402 controlword and the
target numpy computes (``clip(rint(goal × units per goal))``, the stop goal where the kind
is wrong or the goal is not finite). A cycle's TPDOs are decoded at once (one ``struct`` for
the whole bus) when all are there and well formed, else drive by drive: both give each
drive's ``PdoLayout.unpack``, and a missing or malformed TPDO is never a value.
"""

from __future__ import annotations

from collections.abc import Iterator
from types import SimpleNamespace

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind
from herdsman.drivers.canopen.bus import CanOpenBus
from herdsman.drivers.canopen.objects import (
    COB,
    CONTROL_CHANGE_SET_IMMEDIATELY,
    CONTROL_NEW_SET_POINT,
    Command,
)
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

MODES = ("velocity", "position", "current", "velocity")


@pytest.fixture(scope="module")
def opened() -> Iterator[tuple[CanOpenBus, CanOpenEmulatedBus, can.BusABC]]:
    """A driver with one drive per mode, open against the emulator, and a listening tap."""
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    config = BusConfig(name="cycle", protocol="canopen", port="cycle", interface="virtual")
    ids = range(1, len(MODES) + 1)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="cycle", id=k)) for k in ids]
    clock_s = [0.0]
    emulator = CanOpenEmulatedBus(config, devices, clock=lambda: clock_s[0])
    slots = [
        SlotSpec(device_id=k, mode=mode, model=None, min_firmware=None, label=f"drive {k}")
        for k, mode in zip(ids, MODES, strict=True)
    ]
    driver = CanOpenBus(emulator.bus_config, slots, settings=HardwareConfig(), port=None)
    tap = can.Bus(interface="virtual", channel=emulator.bus_config.port)
    try:
        driver.open()
        driver.read(0.0)
        driver.activate(0.0)
        yield driver, emulator, tap
    finally:
        driver.stop()
        driver.close()
        tap.shutdown()
        emulator.close()


def _reference_units(driver: CanOpenBus, kind: np.ndarray, goal: np.ndarray) -> list[int]:
    # The vectorised conversion the cyclic loop replaces.
    pdos = driver._pdos
    take = (kind == pdos.goal_kind) & np.isfinite(goal)
    target = np.where(take, goal, 0.0)
    last = np.array(pdos.last_position_rad)
    target = np.where(pdos.is_position & ~take, last, target)
    with np.errstate(over="ignore"):  # a huge goal overflows to inf, which the clip bounds
        scaled = target * pdos.units_per_goal
    units = np.clip(np.rint(scaled), pdos.goal_low, pdos.goal_high)
    return [int(u) for u in units]


_goal = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-50.0, 50.0),
    st.sampled_from([0.0, 0.5, -0.5, 1e300, -1e300]),
)


@settings(max_examples=300, deadline=None)
@given(
    kinds=st.lists(st.sampled_from(list(GoalKind)), min_size=4, max_size=4),
    goals=st.lists(_goal, min_size=4, max_size=4),
)
def test_goal_units_are_the_vectorised_reference(
    opened: tuple[CanOpenBus, CanOpenEmulatedBus, can.BusABC],
    kinds: list[GoalKind],
    goals: list[float],
) -> None:
    driver = opened[0]
    kind = np.array(kinds, dtype=np.int8)
    goal = np.array(goals)
    assert driver._goal_units(kind, goal) == _reference_units(driver, kind, goal)


def _drain(tap: can.BusABC) -> list[can.Message]:
    frames = []
    while (message := tap.recv(0.0)) is not None:
        frames.append(message)
    return frames


def test_each_cycle_sends_the_reference_rpdo_of_every_drive(
    opened: tuple[CanOpenBus, CanOpenEmulatedBus, can.BusABC],
) -> None:
    driver, _emulator, tap = opened
    kind = np.array(
        [GoalKind.VELOCITY, GoalKind.POSITION, GoalKind.EFFORT, GoalKind.POSITION],
        dtype=np.int8,
    )
    enable = int(Command.ENABLE_OPERATION)
    for cycle in range(1, 5):
        goal = np.array([0.5 * cycle, 0.1 * cycle, -0.2 * cycle, np.nan])
        expected_units = _reference_units(driver, kind, goal)
        _drain(tap)
        driver.write(kind, goal, cycle * 0.01)
        sent = {m.arbitration_id: bytes(m.data) for m in _drain(tap)}
        # Profile position takes its set-point on a rising edge of bit 4: every 2nd cycle.
        edge = CONTROL_NEW_SET_POINT if driver._set_point_toggle else 0
        for slot, mode in enumerate(MODES):
            word = enable | (CONTROL_CHANGE_SET_IMMEDIATELY | edge if mode == "position" else 0)
            reference = driver._pdos.rpdo[slot].pack((word, expected_units[slot]))
            assert sent[COB.RPDO1 + slot + 1] == reference
        sample = driver.read(cycle * 0.01)
        assert sample.ok.all()
    # A stopped drive gets the stop command of [hardware] stop, with the stop goal.
    driver.stop_slots(np.array([0]))
    _drain(tap)
    driver.write(kind, np.zeros(4), 0.05)
    sent = {m.arbitration_id: bytes(m.data) for m in _drain(tap)}
    stop_word = int(
        Command.SHUTDOWN if driver._settings.stop == "torque_off" else Command.QUICK_STOP
    )
    assert sent[COB.RPDO1 + 1] == driver._pdos.rpdo[0].pack((stop_word, 0))


_word = st.integers(0, 0xFFFF)
_int32 = st.integers(-(2**31), 2**31 - 1)
_int16 = st.integers(-(2**15), 2**15 - 1)


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.tuples(_word, _int32, _int32, _int16), min_size=4, max_size=4),
    broken=st.sets(st.integers(0, 7), max_size=3),
    missing=st.sets(st.integers(0, 7), max_size=2),
)
def test_a_cycles_tpdos_decode_at_once_as_drive_by_drive_and_broken_ones_are_never_values(
    opened: tuple[CanOpenBus, CanOpenEmulatedBus, can.BusABC],
    values: list[tuple[int, int, int, int]],
    broken: set[int],
    missing: set[int],
) -> None:
    pdos = opened[0]._pdos
    frames: list[bytes | None] = []
    for slot, (word, position, velocity, torque) in enumerate(values):
        first, second = pdos.tpdo_layouts[slot]
        frames.append(first.pack((word, position)))
        frames.append(second.pack((velocity, torque)))
    for index in broken:
        data = frames[index]
        assert data is not None
        frames[index] = data[:-1]  # a wrong length (DLC): another mapping, or corruption
    for index in missing:
        frames[index] = None
    bad_before = pdos.bad_frames
    ok, words, positions, velocities, torques = pdos.decode(frames, [True] * 4)
    spoilt = {index // 2 for index in broken | missing}
    for slot, (word, position, velocity, torque) in enumerate(values):
        if slot in spoilt:
            assert not ok[slot]
            assert (words[slot], positions[slot], velocities[slot], torques[slot]) == (
                None,
                0,
                0,
                0,
            )
        else:
            assert ok[slot]
            assert (words[slot], positions[slot], velocities[slot], torques[slot]) == (
                word,
                position,
                velocity,
                torque,
            )
    only_broken = {index // 2 for index in broken} - {index // 2 for index in missing}
    assert pdos.bad_frames - bad_before == len(only_broken)
