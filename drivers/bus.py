"""What the hardware plant needs from one bus of devices, whatever the protocol.

A bus driver (:class:`herdsman.drivers.dynamixel.bus.DynamixelBus`, later CANopen and Modbus) owns
one
port or channel and the devices on it, listed once in a fixed order (*slots*). Every
control cycle the plant calls :meth:`DeviceBus.write` once and :meth:`DeviceBus.read` once
with arrays over the slots, so a bus turns a cycle into as few transactions as its protocol
allows (one SYNC_WRITE and one SYNC_READ for a Dynamixel chain).

Values crossing this interface are SI at the device's shaft (rad, rad/s, N·m), before the
joint's direction, zero offset and gear ratio, which the plant applies. Device units (ticks,
0.229 rev/min, mA) exist only inside the bus drivers.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Protocol

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, Int8Array

__all__ = [
    "MODE_GOAL_KIND",
    "BusSample",
    "DeviceBus",
    "GoalKind",
    "TimeSource",
    "WallTimeSource",
    "port_lock",
]


class GoalKind(enum.IntEnum):
    """What a slot's goal value means this cycle."""

    STOP = 0
    """No goal: the device holds zero velocity (or is torque-off, per the stop setting)."""
    POSITION = 1
    """Goal position, rad at the shaft."""
    VELOCITY = 2
    """Goal velocity, rad/s at the shaft."""
    EFFORT = 3
    """Goal torque, N·m at the shaft (sent as current)."""


MODE_GOAL_KIND: Final[Mapping[str, GoalKind]] = {
    "velocity": GoalKind.VELOCITY,
    "position": GoalKind.POSITION,
    "extended_position": GoalKind.POSITION,
    "current": GoalKind.EFFORT,
}
"""Device mode (``DeviceConfig.mode``) → the goal kind its loop takes. A device runs one
loop; switching to another needs its power stage off, so other goals are stop goals."""

_LOCKS_GUARD = threading.Lock()
_PORT_LOCKS: dict[str, threading.Lock] = {}


def port_lock(port_name: str) -> threading.Lock:
    """The one lock of a serial line, CAN channel or TCP endpoint in this process.

    Every user of the port shares it: a bus driver and ``herdsman scan`` alike.
    """
    with _LOCKS_GUARD:
        return _PORT_LOCKS.setdefault(port_name, threading.Lock())


@dataclass(frozen=True, kw_only=True)
class BusSample:
    """One read of every slot of a bus.

    Attributes:
        position_rad: Shaft position (multi-turn), rad; undefined where ``ok`` is false.
        velocity_rad_s: Shaft velocity, rad/s; undefined where ``ok`` is false.
        effort_n_m: Shaft torque estimated from the current, N·m (0 where the device does
            not report it); undefined where ``ok`` is false.
        ok: The slot answered with a valid reading this cycle.
        fault: Per slot, the latched hardware fault of the device (``""`` if none). A
            faulted device stays faulted until :meth:`DeviceBus.rearm`.
    """

    position_rad: FloatArray
    velocity_rad_s: FloatArray
    effort_n_m: FloatArray
    ok: BoolArray
    fault: tuple[str, ...]


class DeviceBus(Protocol):
    """One bus and its devices, driven a cycle at a time.

    Lifecycle: :meth:`open` (port open, every device found and checked) → :meth:`activate`
    (modes set, watchdog armed, torque on) → cycles of :meth:`write` / :meth:`read` →
    :meth:`stop` → :meth:`close`. :meth:`stop` and :meth:`close` never raise.
    """

    @property
    def name(self) -> str:
        """The bus name from the team file."""
        ...

    @property
    def n_slots(self) -> int:
        """Number of devices on the bus."""
        ...

    def slot_label(self, slot: int) -> str:
        """How errors name a slot, e.g. ``"chain id 3"``."""
        ...

    def open(self) -> None:
        """Open the port and check every device.

        Raises:
            drivers.errors.DriverError: the port cannot be opened, or devices are missing or
                not what the file says (every problem in one message).
        """
        ...

    def activate(self, now_s: float) -> None:
        """Set modes, arm the device watchdog and enable torque.

        Raises:
            drivers.errors.DriverError: a device refused its configuration.
        """
        ...

    def read(self, now_s: float) -> BusSample:
        """Read every slot; a slot that does not answer is marked, never given a value."""
        ...

    def write(self, kind: Int8Array, goal: FloatArray, now_s: float) -> None:
        """Send one goal per slot (``kind`` holds :class:`GoalKind` values).

        Slots whose device is faulted or whose kind does not match the device's mode are
        sent the stop goal. Never raises on a bus error: the next read shows it.
        """
        ...

    def stop(self) -> None:
        """Leave every device stopped (torque off or zero goal, per the team file)."""
        ...

    def stop_slots(self, slots: np.ndarray) -> None:
        """Stop some devices only (a faulted robot's), as :meth:`stop` does."""
        ...

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """Clear latched faults of some devices (reboot if needed) and enable them again.

        Raises:
            drivers.errors.DriverError: a device still reports a fault or does not answer.
        """
        ...

    def close(self) -> None:
        """Release the port (idempotent)."""
        ...


class TimeSource(Protocol):
    """Where the hardware plant's time comes from."""

    def now_s(self) -> float:
        """Seconds since the plant was configured."""
        ...

    def advance(self, until_s: float) -> None:
        """Return when ``now_s()`` has reached ``until_s`` (wall clock: sleep until then)."""
        ...


class WallTimeSource:
    """Real time: ``now_s`` is monotonic wall time since construction; advance sleeps.

    Sleeping is coarse on a loaded machine, so :meth:`advance` sleeps to within 2 ms of the
    target and then yields in short naps; it never returns early.
    """

    def __init__(self) -> None:
        self._start = time.monotonic()

    def now_s(self) -> float:
        """Seconds since construction."""
        return time.monotonic() - self._start

    def advance(self, until_s: float) -> None:
        """Sleep until ``until_s`` seconds after construction (no-op if already past)."""
        while True:
            remaining_s = until_s - self.now_s()
            if remaining_s <= 0:
                return
            time.sleep(remaining_s - 0.002 if remaining_s > 0.004 else 0.0002)
