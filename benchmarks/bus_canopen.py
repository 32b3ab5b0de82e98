"""Frames, bus load and driver CPU per control cycle of CiA 402 drives on one CAN bus.

:func:`cycle_figures` is what ``benchmarks/buses.py`` reports for this family. Per cycle the
driver sends one SYNC (0 data bytes) and one RPDO per drive (controlword + target: 6 bytes in
velocity or position mode), and every drive answers with two TPDOs (statusword + position,
velocity + torque: 6 bytes each; the four actual values are 12 bytes, more than one classic
frame holds). Heartbeats come at their own rate.

Frame lengths (classic CAN, 11-bit identifier): ``47 + 8 n`` bits for ``n`` data bytes
including the 3-bit interframe space, and worst-case bit stuffing adds one bit per four of
the ``34 + 8 n`` stuffed bits; an 8-byte frame is 111 bits nominal and 135 worst case, as
``../shared/buses.md`` gives. The driver's CPU per cycle is measured against the emulated
drives in this process (:mod:`herdsman.sim_backend.devices.canopen`, imported only here, so the
driver
package itself never depends on the simulator): the process CPU of a whole cycle (write,
emulated time step, read), so the driver's Notifier thread counts whenever it handles a
frame, less the emulator's part: its time step (the control thread's CPU in ``advance``)
and its handling of the driver's frames (it runs inside the driver's ``send``, measured
apart by the emulator).

A second figure, ``driver_cpu_replayed_per_cycle_s``, runs the same driver against a
replaying python-can bus (:mod:`bus_replay`: the emulator's frames recorded once, then
handed back without the emulator or the virtual interface), and ``transport_floor_per_cycle_s``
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
    "frame_bits",
]

FRAME_BITS_NOMINAL: Final = 111
"""Bits of an 8-byte classic standard frame without bit stuffing (incl. interframe space)."""
FRAME_BITS_WORST: Final = 135
"""The same frame with worst-case bit stuffing."""

_SYNC_BYTES: Final = 0
_RPDO_BYTES: Final = 6
_TPDO_BYTES: Final = (6, 6)


def frame_bits(data_bytes: int, *, worst_case: bool = False) -> int:
    """Bits on the wire of one classic standard frame with ``data_bytes`` data bytes.

    Raises:
        ValueError: more than 8 data bytes.
    """
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0-8 bytes, got {data_bytes}")
    bits = 47 + 8 * data_bytes
    if worst_case:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


def cycle_figures(
    n_axes: int,
    *,
    control_hz: float = 100.0,
    heartbeat_timeout_s: float = 0.1,
    bit_rate_bps: int = 1_000_000,
    cycles: int = 300,
) -> dict[str, Any]:
    """Frames per control cycle, the bus time they take, and the driver's CPU per cycle.

    Args:
        n_axes: CiA 402 drives on the bus (node ids 1…n, at most 127).
        control_hz: Control rate; one SYNC, n RPDOs and 2n TPDOs per cycle.
        heartbeat_timeout_s: The bus's heartbeat timeout (drives beat three times per).
        bit_rate_bps: CAN bit rate.
        cycles: Measured control cycles (write, emulated time step, read).

    Returns:
        ``frames_per_cycle`` (SYNC + RPDOs + TPDOs + heartbeats at their rate),
        ``bits_per_cycle`` and ``_worst``, ``bus_time_per_cycle_s`` and ``_worst``,
        ``bus_load`` and ``bus_load_worst`` at ``control_hz``, ``max_rate_hz`` (100 % load,
        nominal), ``driver_cpu_per_cycle_s`` (CPU of the driver's write + read and of any
        receiving thread it has, the emulator's work taken out; the least of three block
        medians), ``process_cpu_per_cycle_s`` (the driver's write + read with the
        emulator's frame handling inside them), and
        ``cpu_to_bus_time`` (driver CPU over nominal bus time: the target is ≤ 0.10);
        ``driver_cpu_replayed_per_cycle_s`` and ``cpu_to_bus_time_replayed`` (the same
        against the replaying bus), ``transport_floor_per_cycle_s`` (python-can alone
        moving the same frames) and ``driver_cpu_to_floor``.

    Raises:
        ValueError: ``n_axes`` outside 1-127.
    """
    if not 1 <= n_axes <= 127:
        raise ValueError(f"n_axes must be 1-127, got {n_axes}")
    period_s = 1.0 / control_hz
    heartbeat_ms = max(1, int(heartbeat_timeout_s * 1000.0 / 3.0))
    heartbeats = n_axes * period_s / (heartbeat_ms / 1000.0)
    frames = 1 + n_axes + len(_TPDO_BYTES) * n_axes + heartbeats
    bits = {}
    for worst in (False, True):
        bits[worst] = (
            frame_bits(_SYNC_BYTES, worst_case=worst)
            + n_axes * frame_bits(_RPDO_BYTES, worst_case=worst)
            + n_axes * sum(frame_bits(size, worst_case=worst) for size in _TPDO_BYTES)
            + heartbeats * frame_bits(1, worst_case=worst)
        )
    bus_time_s = bits[False] / bit_rate_bps
    bus_time_worst_s = bits[True] / bit_rate_bps
    driver_s, process_s = _driver_cpu_per_cycle_s(n_axes, period_s=period_s, cycles=cycles)
    replayed_s, floor_s = _replayed_cpu_per_cycle_s(n_axes, period_s=period_s, cycles=cycles)
    return {
        "protocol": "canopen",
        "n_axes": n_axes,
        "control_hz": control_hz,
        "frames_per_cycle": frames,
        "sync_frames": 1,
        "rpdo_frames": n_axes,
        "tpdo_frames": len(_TPDO_BYTES) * n_axes,
        "heartbeat_frames": heartbeats,
        "bit_rate_bps": bit_rate_bps,
        "bits_per_cycle": bits[False],
        "bits_per_cycle_worst": bits[True],
        "bus_time_per_cycle_s": bus_time_s,
        "bus_time_per_cycle_worst_s": bus_time_worst_s,
        "bus_load": bus_time_s / period_s,
        "bus_load_worst": bus_time_worst_s / period_s,
        "max_rate_hz": 1.0 / bus_time_s,
        "max_rate_worst_hz": 1.0 / bus_time_worst_s,
        "driver_cpu_per_cycle_s": driver_s,
        "process_cpu_per_cycle_s": process_s,
        "cpu_to_bus_time": driver_s / bus_time_s,
        "driver_cpu_replayed_per_cycle_s": replayed_s,
        "cpu_to_bus_time_replayed": replayed_s / bus_time_s,
        "transport_floor_per_cycle_s": floor_s,
        "driver_cpu_to_floor": replayed_s / floor_s,
    }


@contextlib.contextmanager
def driver_and_emulator(
    n_axes: int,
    *,
    wire_time: bool = False,
    bit_rate_bps: int = 1_000_000,
    replay: bool = False,
) -> Iterator[tuple[Any, Any, list[float]]]:
    """The CANopen driver opened and activated on ``n_axes`` emulated drives.

    Yields the driver, the emulator and the emulated clock (a one-element list, seconds);
    stops and closes both at the end. With ``replay`` the driver's bus is a
    :class:`bus_replay.ReplayingCanBus` in front of the emulator's channel (its
    ``_can``), still recording.
    """
    # Imported here only: the benchmark is the one place the driver meets its emulator.
    from herdsman.drivers.canopen.bus import CanOpenBus
    from herdsman.drivers.hardware_plant import SlotSpec
    from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

    robot = SimpleNamespace(motor_time_constant_s=0.05)
    bus = BusConfig(
        name="bench", protocol="canopen", port="bench", interface="virtual", baud_rate=bit_rate_bps
    )
    devices = [
        SimpleNamespace(robot=robot, device=DeviceConfig(bus="bench", id=k))
        for k in range(1, n_axes + 1)
    ]
    clock_s = [0.0]
    emulator = CanOpenEmulatedBus(bus, devices, clock=lambda: clock_s[0], wire_time=wire_time)
    slots = [
        SlotSpec(device_id=k, mode="velocity", model=None, min_firmware=None, label=f"drive {k}")
        for k in range(1, n_axes + 1)
    ]
    port: Any = emulator.port
    endpoint = None
    if replay:
        import can

        ReplayingCanBus = _replay_module().ReplayingCanBus
        from herdsman.drivers.canopen.objects import COB

        endpoint = can.Bus(interface="virtual", channel=emulator.bus_config.port)
        port = ReplayingCanBus(endpoint, trigger_id=COB.SYNC)
    driver = CanOpenBus(emulator.bus_config, slots, settings=HardwareConfig(), port=port)
    try:
        driver.open()
        driver.read(0.0)
        driver.activate(0.0)
        yield driver, emulator, clock_s
    finally:
        driver.stop()
        driver.close()
        if endpoint is not None:
            endpoint.shutdown()
        emulator.close()


def _replayed_cpu_per_cycle_s(n_axes: int, *, period_s: float, cycles: int) -> tuple[float, float]:
    record_then_replay = _replay_module().record_then_replay

    with driver_and_emulator(n_axes, replay=True) as (driver, emulator, clock_s):
        return record_then_replay(
            driver,
            emulator,
            clock_s,
            driver._can,
            n_axes=n_axes,
            period_s=period_s,
            cycles=cycles,
        )


def _driver_cpu_per_cycle_s(n_axes: int, *, period_s: float, cycles: int) -> tuple[float, float]:
    kind = np.full(n_axes, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.full(n_axes, 3.0)
    driver_samples: list[float] = []
    process_samples: list[float] = []
    with driver_and_emulator(n_axes) as (driver, emulator, clock_s):
        for k in range(1, cycles + 1):
            now_s = k * period_s
            handled_before = emulator.handling_cpu_s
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
            # The emulator's handling of the driver's frames (inside write's and read's
            # sends) and its time step (in this thread) are not the driver's; everything
            # else in the process is: these calls and the Notifier thread, whenever it ran.
            emulator_s = emulator.handling_cpu_s - handled_before
            process_samples.append(write_s + end - read_start)
            driver_samples.append(max(0.0, end - start - advance_s - emulator_s))
            if not sample.ok.all():
                raise RuntimeError(f"cycle {k}: drives without fresh TPDOs")
    least = _replay_module().least_block_median
    return least(driver_samples), least(process_samples)


def _replay_module() -> Any:
    # bus_replay sits beside this file: imported as benchmarks.<this> by the tests, or as a
    # top-level module when buses.py runs with benchmarks/ on sys.path.
    return importlib.import_module(f"{__package__}.bus_replay" if __package__ else "bus_replay")
