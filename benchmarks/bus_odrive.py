"""Frames, bus load and driver CPU per control cycle of ODrive axes on one CAN bus.

:func:`cycle_figures` is what ``benchmarks/buses.py`` reports for this family. The bus
figures are arithmetic on the protocol: per cycle, one setpoint frame per axis (8 data
bytes) and one cyclic encoder estimate per axis (8 bytes), plus heartbeats at their rate.
A classic CAN standard frame with 8 data bytes is 111 bits without stuffing and 135 bits
with worst-case stuffing (``../shared/buses.md``). The driver's CPU per cycle is measured
against the emulated axes in this process (:mod:`herdsman.sim_backend.devices.odrive`, imported
only here, so the driver package itself never depends on the simulator): the process CPU
of a whole cycle (write, emulated time step, read), so the driver's Notifier thread counts
when it handles the axes' cyclic frames (during the time step), less the emulator's part:
its time step (the control thread's CPU in ``advance``) and its handling of the driver's
frames, which runs inside the driver's ``send`` (the emulator's endpoint calls it after
each send; it is timed here).

A second figure, ``driver_cpu_replayed_per_cycle_s``, runs the same driver against a
replaying python-can bus (:mod:`bus_replay`: the axes' frames recorded once, then handed
back without the emulator or the virtual interface), and ``transport_floor_per_cycle_s``
is the same run's baseline: the same frames through the same bus with no driver.
"""

from __future__ import annotations

import contextlib
import importlib
import time
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any, Final

import numpy as np

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind

__all__ = [
    "FRAME_BITS_NOMINAL",
    "FRAME_BITS_WORST",
    "cycle_figures",
    "driver_and_emulator",
]

FRAME_BITS_NOMINAL: Final = 111
"""Bits of an 8-byte classic standard frame without bit stuffing (incl. interframe space)."""
FRAME_BITS_WORST: Final = 135
"""The same frame with worst-case bit stuffing."""


def cycle_figures(
    n_axes: int,
    *,
    control_hz: float = 100.0,
    heartbeat_period_s: float = 0.1,
    bit_rate_bps: int = 1_000_000,
    cycles: int = 300,
) -> dict[str, Any]:
    """Frames per control cycle, the bus time they take, and the driver's CPU per cycle.

    Args:
        n_axes: ODrive axes on the bus (node ids 1…n, must be ≤ 62).
        control_hz: Control rate; one setpoint and one estimate per axis per cycle.
        heartbeat_period_s: Each axis's heartbeat period (firmware default 100 ms).
        bit_rate_bps: CAN bit rate.
        cycles: Measured control cycles (write, emulated time step, read).

    Returns:
        ``frames_per_cycle`` (setpoints + estimates + heartbeats at their rate),
        ``bus_time_per_cycle_s`` and ``bus_load`` (nominal and ``_worst`` with stuffing),
        ``max_rate_hz`` (100 % load, nominal), ``driver_cpu_per_cycle_s`` (CPU of the
        driver's write + read and of any receiving thread it has, the emulator's work
        taken out; the least of three block medians), ``process_cpu_per_cycle_s`` (the
        driver's write + read with the emulator's frame handling inside them),
        ``cpu_to_bus_time`` (driver CPU over the nominal bus time: the target is ≤ 0.10),
        ``driver_cpu_replayed_per_cycle_s`` and ``cpu_to_bus_time_replayed`` (the same
        against the replaying bus), ``transport_floor_per_cycle_s`` (python-can alone
        moving the same frames) and ``driver_cpu_to_floor``.

    Raises:
        ValueError: ``n_axes`` outside 1–62.
    """
    if not 1 <= n_axes <= 62:
        raise ValueError(f"n_axes must be 1-62, got {n_axes}")
    period_s = 1.0 / control_hz
    heartbeats = n_axes * period_s / heartbeat_period_s
    frames = 2 * n_axes + heartbeats
    bus_time_s = frames * FRAME_BITS_NOMINAL / bit_rate_bps
    bus_time_worst_s = frames * FRAME_BITS_WORST / bit_rate_bps
    cpu_s, process_s = _driver_cpu_per_cycle_s(n_axes, period_s=period_s, cycles=cycles)
    replayed_s, floor_s = _replayed_cpu_per_cycle_s(n_axes, period_s=period_s, cycles=cycles)
    return {
        "protocol": "odrive_can",
        "n_axes": n_axes,
        "control_hz": control_hz,
        "frames_per_cycle": frames,
        "setpoint_frames": n_axes,
        "estimate_frames": n_axes,
        "heartbeat_frames": heartbeats,
        "bit_rate_bps": bit_rate_bps,
        "bus_time_per_cycle_s": bus_time_s,
        "bus_time_per_cycle_worst_s": bus_time_worst_s,
        "bus_load": bus_time_s / period_s,
        "bus_load_worst": bus_time_worst_s / period_s,
        "max_rate_hz": 1.0 / bus_time_s,
        "driver_cpu_per_cycle_s": cpu_s,
        "process_cpu_per_cycle_s": process_s,
        "cpu_to_bus_time": cpu_s / bus_time_s,
        "driver_cpu_replayed_per_cycle_s": replayed_s,
        "cpu_to_bus_time_replayed": replayed_s / bus_time_s,
        "transport_floor_per_cycle_s": floor_s,
        "driver_cpu_to_floor": replayed_s / floor_s,
    }


@contextlib.contextmanager
def driver_and_emulator(
    n_axes: int, *, wire_time: bool = False, bit_rate_bps: int = 1_000_000
) -> Iterator[tuple[Any, Any, list[float]]]:
    """The ODrive driver opened and activated on ``n_axes`` emulated axes.

    Yields the driver, the emulator and the emulated clock (a one-element list, seconds);
    stops and closes both at the end.
    """
    with _emulator(n_axes, wire_time=wire_time, bit_rate_bps=bit_rate_bps) as (emulator, clock_s):
        driver = _driver(emulator, n_axes)
        try:
            driver.open()
            driver.read(0.0)
            driver.activate(0.0)
            yield driver, emulator, clock_s
        finally:
            driver.stop()
            driver.close()


@contextlib.contextmanager
def _emulator(
    n_axes: int, *, wire_time: bool, bit_rate_bps: int
) -> Iterator[tuple[Any, list[float]]]:
    # Imported here only: the benchmark is the one place the driver meets its emulator.
    from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus

    robot = SimpleNamespace(motor_time_constant_s=0.05)
    bus = BusConfig(
        name="bench",
        protocol="odrive_can",
        port="bench",
        interface="virtual",
        baud_rate=bit_rate_bps,
    )
    devices = [
        SimpleNamespace(robot=robot, device=DeviceConfig(bus="bench", id=k))
        for k in range(1, n_axes + 1)
    ]
    clock_s = [0.0]
    emulator = ODriveEmulatedBus(bus, devices, clock=lambda: clock_s[0], wire_time=wire_time)
    try:
        yield emulator, clock_s
    finally:
        emulator.close()


def _driver(emulator: Any, n_axes: int) -> Any:
    from herdsman.drivers.odrive.bus import ODriveCanBus

    return ODriveCanBus(
        emulator.bus_config, _slots(n_axes), settings=HardwareConfig(), port=emulator.port
    )


def _replayed_cpu_per_cycle_s(n_axes: int, *, period_s: float, cycles: int) -> tuple[float, float]:
    replay_module = _replay_module()
    ReplayingCanBus, record_then_replay = (
        replay_module.ReplayingCanBus,
        replay_module.record_then_replay,
    )

    with _emulator(n_axes, wire_time=False, bit_rate_bps=1_000_000) as (emulator, clock_s):
        replay = ReplayingCanBus(emulator.port, trigger_id=None)
        slots = _slots(n_axes)
        from herdsman.drivers.odrive.bus import ODriveCanBus

        driver = ODriveCanBus(emulator.bus_config, slots, settings=HardwareConfig(), port=replay)
        try:
            driver.open()
            emulator.advance(0.0)
            driver.read(0.0)
            driver.activate(0.0)
            return record_then_replay(
                driver,
                emulator,
                clock_s,
                replay,
                n_axes=n_axes,
                period_s=period_s,
                cycles=cycles,
            )
        finally:
            driver.stop()
            driver.close()
            replay.shutdown()


def _slots(n_axes: int) -> list[Any]:
    from herdsman.drivers.hardware_plant import SlotSpec

    return [
        SlotSpec(device_id=k, mode="velocity", model=None, min_firmware=None, label=f"axis {k}")
        for k in range(1, n_axes + 1)
    ]


def _driver_cpu_per_cycle_s(n_axes: int, *, period_s: float, cycles: int) -> tuple[float, float]:
    with _emulator(n_axes, wire_time=False, bit_rate_bps=1_000_000) as (emulator, clock_s):
        return _driver_cpu_against(emulator, clock_s, n_axes, period_s=period_s, cycles=cycles)


def _driver_cpu_against(
    emulator: Any, clock_s: list[float], n_axes: int, *, period_s: float, cycles: int
) -> tuple[float, float]:
    # The emulated axes handle each frame the driver sends inside its send (the endpoint's
    # after-send hook); time that hook so it is taken out of the driver's figure. (Should
    # the emulator count it itself, as the CANopen one does, this wrapping can go.)
    handling_s = [0.0]
    port = emulator.port
    handle = getattr(port, "_after_send", None)
    if handle is not None:

        def timed_handle() -> None:
            start = time.thread_time()
            try:
                handle()
            finally:
                handling_s[0] += time.thread_time() - start

        port._after_send = timed_handle
    driver = _driver(emulator, n_axes)
    kind = np.full(n_axes, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.full(n_axes, 3.0)
    driver_samples: list[float] = []
    process_samples: list[float] = []
    try:
        driver.open()
        driver.read(0.0)
        driver.activate(0.0)
        for k in range(1, cycles + 1):
            now_s = k * period_s
            handled_before = handling_s[0]
            start = time.process_time()
            driver.write(kind, goal, now_s)
            write_s = time.process_time() - start
            clock_s[0] = now_s
            advance_start = time.thread_time()
            emulator.advance(now_s)
            advance_s = time.thread_time() - advance_start
            read_start = time.process_time()
            sample = driver.read(now_s)
            end = time.process_time()
            # Not the driver's: the axes' handling of its frames and the time step (in this
            # thread). The driver's: these calls, and its Notifier thread handling the axes'
            # cyclic frames while advance() waits for it.
            emulator_s = handling_s[0] - handled_before
            process_samples.append(write_s + end - read_start)
            driver_samples.append(max(0.0, end - start - advance_s - emulator_s))
            if not sample.ok.all():
                raise RuntimeError(f"cycle {k}: axes without a fresh estimate")
    finally:
        driver.stop()
        driver.close()
    least = _replay_module().least_block_median
    return least(driver_samples), least(process_samples)


def _replay_module() -> Any:
    # bus_replay sits beside this file: imported as benchmarks.<this> by the tests, or as a
    # top-level module when buses.py runs with benchmarks/ on sys.path.
    return importlib.import_module(f"{__package__}.bus_replay" if __package__ else "bus_replay")
