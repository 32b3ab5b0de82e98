"""Fixed driver scenarios whose wire bytes and returned values are pinned as golden data.

Each scenario runs one bus driver against its emulator on an emulated clock and records, in
order, every packet or frame the driver put on the wire and every value its ``read``
returned. ``tests/drivers/data/golden_*.json`` holds what the drivers gave when the files
were made; :mod:`tests.drivers.test_wire_golden` checks that the drivers still give exactly
that, so a faster encoder or decoder cannot change a byte or a value unnoticed.

Regenerate (only for a deliberate change of wire format or values, and say why in the
commit): ``python -m tests.drivers.golden_wire``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import numpy as np

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.drivers.bus import BusSample, GoalKind
from herdsman.drivers.hardware_plant import SlotSpec

DATA_DIR = Path(__file__).resolve().parent / "data"

_V, _P, _E, _S = GoalKind.VELOCITY, GoalKind.POSITION, GoalKind.EFFORT, GoalKind.STOP


def _sample(sample: BusSample) -> dict[str, Any]:
    # repr of a float round-trips exactly through JSON; NaN cannot appear (ok = False is 0).
    return {
        "position_rad": [float(x) for x in sample.position_rad],
        "velocity_rad_s": [float(x) for x in sample.velocity_rad_s],
        "effort_n_m": [float(x) for x in sample.effort_n_m],
        "ok": [bool(x) for x in sample.ok],
        "fault": list(sample.fault),
    }


def _goals(step: int, kinds: list[GoalKind], scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Goals that sweep both signs, with a non-finite and a wrong-kind goal now and then."""
    n = len(kinds)
    kind = np.array(kinds, dtype=np.int8)
    goal = np.array([scale * math.sin(0.37 * step + 0.9 * k) for k in range(n)])
    if step % 7 == 3:
        goal[0] = math.nan
    if step % 11 == 5:
        kind[n - 1] = _S
    if step % 13 == 6:
        goal[1 % n] = 1e6  # far past every limit: clamped
    return kind, goal


# --- Dynamixel ---------------------------------------------------------------------------------

_DXL_SERVOS = (
    (1, "XM430-W350", "velocity"),
    (2, "XM430-W350", "position"),
    (3, "XM430-W350", "current"),
    (4, "XM430-W350", "extended_position"),
    (5, "XM430-W350", "velocity"),
    (6, "XM430-W350", "velocity"),
)
_DXL_KINDS = [_V, _P, _E, _P, _V, _V]


def dynamixel_scenario(*, fast_sync_read: bool, mixed_models: bool = False) -> dict[str, Any]:
    """Open, activate and cycle a six-servo chain; a mute servo, corruption and a stall on the way.

    Returns ``{"writes": [hex of every packet the driver wrote], "reads": [sample, …]}``.
    """
    from herdsman.drivers.dynamixel.bus import DynamixelBus
    from herdsman.drivers.dynamixel.control_table import model_by_name
    from herdsman.sim_backend.devices.dynamixel.chain import ServoChain
    from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo
    from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial

    servos_spec = list(_DXL_SERVOS)
    kinds = list(_DXL_KINDS)
    if mixed_models:
        # An XL430 reports load, not current, and has no current mode.
        servos_spec[4] = (5, "XL430-W250", "velocity")
    clock_s = [0.0]
    servos = [
        EmulatedServo(device_id, model_by_name(model), return_delay_time_s=0.0)
        for device_id, model, _ in servos_spec
    ]
    chain = ServoChain(servos, seed=7)
    serial = InProcessSerial(chain, clock=lambda: clock_s[0])
    writes: list[str] = []
    write = serial.write

    def recording_write(data: Any) -> int:
        writes.append(bytes(data).hex())
        return write(data)

    serial.write = recording_write  # type: ignore[method-assign]
    config = BusConfig(
        name="golden",
        protocol="dynamixel",
        port="emulated://golden",
        baud_rate=1_000_000,
        latency_timer_ms=0.0,
        fast_sync_read=fast_sync_read,
    )
    slots = [
        SlotSpec(device_id=i, mode=mode, model=None, min_firmware=None, label=f"id {i}")
        for i, _, mode in servos_spec
    ]
    bus = DynamixelBus(config, slots, settings=HardwareConfig(watchdog_s=0.1), port=serial)
    reads: list[dict[str, Any]] = []
    bus.open()
    try:
        bus.activate(0.0)
        now_s = 0.0
        for step in range(60):
            now_s += 1.0 if step == 30 else 0.01  # one stall: the watchdogs are re-armed
            clock_s[0] = now_s
            if step == 12:
                chain.faults.mute_ids.add(3)
            if step == 16:
                chain.faults.mute_ids.clear()
            if step == 20:
                chain.faults.corrupt_probability = 0.5
            if step == 24:
                chain.faults.corrupt_probability = 0.0
            if step == 40:
                bus.stop_slots(np.array([1]))
            if step == 45:
                chain.faults.overheat(6)
            kind, goal = _goals(step, kinds, 2.0)
            bus.write(kind, goal, now_s)
            reads.append(_sample(bus.read(now_s)))
        writes.append("rearm")
        bus.rearm(np.array([0, 2, 5]), now_s)
        for step in range(60, 66):
            now_s += 0.01
            clock_s[0] = now_s
            kind, goal = _goals(step, kinds, 2.0)
            bus.write(kind, goal, now_s)
            reads.append(_sample(bus.read(now_s)))
    finally:
        bus.close()
    return {"writes": writes, "reads": reads}


# --- CAN (CANopen CiA 402 and ODrive) ----------------------------------------------------------


def _can_record(port: Any) -> list[str]:
    frames: list[str] = []
    send = port.send
    own = threading.get_ident()

    def recording_send(message: Any, timeout: float | None = None) -> None:
        # Only the control thread's frames: canopen's SDO client sends from it too, and
        # nothing else in these scenarios sends on the driver's endpoint.
        if threading.get_ident() == own:
            kind = "r" if message.is_remote_frame else "d"
            frames.append(f"{message.arbitration_id:03x}{kind}{bytes(message.data).hex()}")
        send(message, timeout)

    port.send = recording_send
    return frames


def _can_cycles(
    driver: Any,
    emulator: Any,
    clock_s: list[float],
    frames: list[str],
    kinds: list[GoalKind],
    *,
    scale: float,
    between: Callable[[int, float], None] | None = None,
) -> list[dict[str, Any]]:
    reads: list[dict[str, Any]] = []
    now_s = clock_s[0]
    for step in range(40):
        now_s += 0.01
        if between is not None:
            between(step, now_s)
        kind, goal = _goals(step, kinds, scale)
        frames.append(f"cycle {step}")
        driver.write(kind, goal, now_s)
        clock_s[0] = now_s
        emulator.advance(now_s)
        reads.append(_sample(driver.read(now_s)))
    return reads


_CAN_MODES = ("velocity", "position", "current", "velocity")
_CAN_KINDS = [_V, _P, _E, _V]


def canopen_scenario() -> dict[str, Any]:
    """Boot, configure and cycle four CiA 402 drives (one per mode, a stop on the way)."""
    from herdsman.drivers.canopen.bus import CanOpenBus
    from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

    robot = SimpleNamespace(motor_time_constant_s=0.05)
    config = BusConfig(name="golden", protocol="canopen", port="golden", interface="virtual")
    ids = range(1, len(_CAN_MODES) + 1)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="golden", id=k)) for k in ids]
    clock_s = [0.0]
    emulator = CanOpenEmulatedBus(config, devices, clock=lambda: clock_s[0])
    slots = [
        SlotSpec(device_id=k, mode=mode, model=None, min_firmware=None, label=f"drive {k}")
        for k, mode in zip(ids, _CAN_MODES, strict=True)
    ]
    # The emulator hands out no endpoint (a driver opens the virtual channel by name): open
    # one here, so its sends can be recorded from the first NMT on.
    port = can.Bus(interface="virtual", channel=emulator.bus_config.port)
    frames = _can_record(port)
    driver = CanOpenBus(emulator.bus_config, slots, settings=HardwareConfig(), port=port)

    def between(step: int, now_s: float) -> None:
        if step == 25:
            frames.append("stop")
            driver.stop_slots(np.array([3]))

    try:
        driver.open()
        driver.read(0.0)
        driver.activate(0.0)
        reads = _can_cycles(
            driver, emulator, clock_s, frames, _CAN_KINDS, scale=3.0, between=between
        )
    finally:
        driver.stop()
        driver.close()
        port.shutdown()
        emulator.close()
    return {"writes": frames, "reads": reads}


def odrive_scenario() -> dict[str, Any]:
    """Arm and cycle four ODrive axes (velocity, position, torque, velocity; a stop on the way)."""
    from herdsman.drivers.odrive.bus import ODriveCanBus
    from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus

    robot = SimpleNamespace(motor_time_constant_s=0.05)
    config = BusConfig(name="golden", protocol="odrive_can", port="golden", interface="virtual")
    ids = range(1, len(_CAN_MODES) + 1)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="golden", id=k)) for k in ids]
    clock_s = [0.0]
    emulator = ODriveEmulatedBus(config, devices, clock=lambda: clock_s[0])
    slots = [
        SlotSpec(device_id=k, mode=mode, model=None, min_firmware=None, label=f"axis {k}")
        for k, mode in zip(ids, _CAN_MODES, strict=True)
    ]
    port = emulator.port
    frames = _can_record(port)
    driver = ODriveCanBus(emulator.bus_config, slots, settings=HardwareConfig(), port=port)

    def between(step: int, now_s: float) -> None:
        if step == 25:
            frames.append("stop")
            driver.stop_slots(np.array([0]))

    try:
        driver.open()
        # The axes' first heartbeats and estimates, on the emulated clock.
        emulator.advance(0.0)
        _wait_for(lambda: _all_seen(driver))
        driver.read(0.0)
        driver.activate(0.0)
        reads = _can_cycles(
            driver, emulator, clock_s, frames, _CAN_KINDS, scale=3.0, between=between
        )
    finally:
        driver.stop()
        driver.close()
        emulator.close()
    return {"writes": frames, "reads": reads}


def _all_seen(driver: Any) -> bool:
    return bool(driver.read(0.0).ok.all())


def _wait_for(predicate: Callable[[], bool], budget_s: float = 5.0) -> None:
    deadline = time.monotonic() + budget_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.001)


SCENARIOS: dict[str, Callable[[], dict[str, Any]]] = {
    "dynamixel_fast_sync_read": lambda: dynamixel_scenario(fast_sync_read=True),
    "dynamixel_sync_read": lambda: dynamixel_scenario(fast_sync_read=False),
    "dynamixel_mixed_models": lambda: dynamixel_scenario(fast_sync_read=True, mixed_models=True),
    "canopen": canopen_scenario,
    "odrive": odrive_scenario,
}
"""Scenario name → the function that runs it; its golden file is ``data/golden_<name>.json``."""


def golden_path(name: str) -> Path:
    """Where the golden record of scenario ``name`` lives."""
    return DATA_DIR / f"golden_{name}.json"


def main() -> None:
    """Run every scenario and write its golden file."""
    DATA_DIR.mkdir(exist_ok=True)
    for name, scenario in SCENARIOS.items():
        golden_path(name).write_text(json.dumps(scenario(), indent=0) + "\n")


if __name__ == "__main__":
    main()
