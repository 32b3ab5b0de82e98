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

import abc
import contextlib
import enum
import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, ClassVar, Final, Protocol, Self

import numpy as np

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import BoolArray, FloatArray, Int8Array
from herdsman.drivers.errors import BusLostError, DriverError

__all__ = [
    "MODE_GOAL_KIND",
    "BusBase",
    "BusSample",
    "CycleBudget",
    "DeviceBus",
    "GoalKind",
    "ReceiveListener",
    "SlotSpec",
    "StopFailures",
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
class SlotSpec:
    """One device on a bus, as a bus driver receives it from the hardware plant.

    The joint's direction, zero offset and gear ratio stay with the plant (bus values are at
    the device's shaft), so a slot holds only what the driver needs to find, check and drive
    the device.

    Attributes:
        device_id: Id on the bus (Dynamixel id, CANopen or ODrive node id, Modbus unit id).
        mode: The device's loop, a key of :data:`MODE_GOAL_KIND`: ``"velocity"``,
            ``"position"``, ``"extended_position"`` or ``"current"``.
        model: Expected model name, or ``None`` to accept any model the driver knows.
        min_firmware: Lowest accepted firmware version, or ``None``.
        label: How messages name the device: ``"robot 'a' joint 'wheel_left' (chain id 1)"``.
        channel: Axis of a multi-axis device (0 for single-axis devices).

    Raises:
        ValueError: an unknown mode, or a negative id or channel.
    """

    device_id: int
    mode: str
    model: str | None
    min_firmware: int | None
    label: str
    channel: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODE_GOAL_KIND:
            known = ", ".join(MODE_GOAL_KIND)
            raise ValueError(f"{self.label}: unknown mode {self.mode!r}; known: {known}")
        if self.device_id < 0 or self.channel < 0:
            raise ValueError(f"{self.label}: device id and channel must not be negative")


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


StopFailures = dict[int, str]
"""What a stop could not do, per slot: ``{slot: "target write: unit 2: illegal data value
(exception 3) writing 0x2088; disable: …"}``. Empty when every step went out."""


class CycleBudget:
    """Wall time one bus spends on its transactions in a control cycle, against the period.

    The plant times each bus's :meth:`DeviceBus.write` and :meth:`DeviceBus.read` on the
    wall clock (the devices answer in real time even when the plant's clock is emulated)
    and asks, after each read, whether the write of the last cycle plus this read took
    longer than the control period plus ``margin_s`` (the bus table's
    ``cycle_overrun_margin_s``). Such a bus delivers goals and readings later than the
    loop believes: its robots are STALE with :meth:`overrun_reason` as the reason, even
    though every device answered.

    Args:
        bus_name: The bus, for the reason.
        margin_s: How much longer than the period a cycle may take, s (> 0).

    Raises:
        ValueError: a margin that is not positive and finite.
    """

    def __init__(self, bus_name: str, *, margin_s: float) -> None:
        if not (margin_s > 0 and np.isfinite(margin_s)):
            raise ValueError(f"bus '{bus_name}': cycle overrun margin must be > 0, got {margin_s}")
        self.bus_name = bus_name
        self.margin_s = margin_s
        self.write_s = 0.0
        """Wall time of the bus's last write, s (0 once a read has counted it)."""
        self.last_cycle_s = 0.0
        """Wall time of the last complete cycle (last write + the read after it), s."""

    def add_write(self, elapsed_s: float) -> None:
        """The bus's write of this cycle took ``elapsed_s`` (wall clock)."""
        self.write_s += elapsed_s

    def close_cycle(self, read_s: float, period_s: float) -> str:
        """Count the read that ends a cycle; the overrun reason, or ``""`` if within budget.

        Args:
            read_s: Wall time of the read, s.
            period_s: The control period, s (``nan`` while unknown: never an overrun).
        """
        cycle_s = self.write_s + read_s
        self.write_s = 0.0
        self.last_cycle_s = cycle_s
        if not np.isfinite(period_s) or cycle_s <= period_s + self.margin_s:
            return ""
        return self.overrun_reason(cycle_s, period_s)

    def overrun_reason(self, cycle_s: float, period_s: float) -> str:
        """``"bus 'line': cycle took 342 ms, period 50 ms"``."""
        return (
            f"bus '{self.bus_name}': cycle took {1000.0 * cycle_s:.0f} ms, "
            f"period {1000.0 * period_s:.0f} ms"
        )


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
        """Read every slot; a slot that does not answer is marked, never given a value.

        Raises:
            drivers.errors.BusLostError: the transport is gone (port, socket, bus-off).
        """
        ...

    def write(self, kind: Int8Array, goal: FloatArray, now_s: float) -> None:
        """Send one goal per slot (``kind`` holds :class:`GoalKind` values).

        Slots whose device is faulted or whose kind does not match the device's mode are
        sent the stop goal. Never raises on a device error: the next read shows it.

        Raises:
            drivers.errors.BusLostError: the transport is gone (port, socket, bus-off).
        """
        ...

    def stop(self) -> StopFailures | None:
        """Leave every device stopped (torque off or zero goal, per the team file).

        Every step of the stop is attempted for every device, whatever fails before it.

        Returns:
            What could not be done, per slot (empty or ``None``: everything went out).
        """
        ...

    def stop_slots(self, slots: np.ndarray) -> StopFailures | None:
        """Stop some devices only (a faulted robot's), as :meth:`stop` does."""
        ...

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """Clear latched faults of some devices (reboot if needed) and enable them again.

        Raises:
            drivers.errors.DriverError: a device still reports a fault or does not answer.
        """
        ...

    def drain_warnings(self) -> list[tuple[int, str]]:
        """Warnings the devices gave since the last call, oldest first: ``(slot, text)``.

        A warning is reported while the device goes on working; the plant records it as a
        health event of the slot's robot and never latches it.
        """
        ...

    def close(self) -> None:
        """Release the port (idempotent)."""
        ...


class BusBase(abc.ABC):
    """What every bus driver shares: its table, its slots, open/close bookkeeping and stop.

    A driver implements :meth:`_open` (port open, devices checked), :meth:`_release` (give
    the port back; idempotent, may raise: :meth:`close` swallows it) and :meth:`stop_slots`;
    the base gives it :meth:`open`, :meth:`close`, :meth:`stop`, the context manager
    (``with bus:`` opens, then stops and closes) and a :class:`ResourceWarning` when an open
    bus is garbage-collected without :meth:`close`, as python-can's ``BusABC`` does: a
    forgotten port stays locked for every other user until the process ends.

    Args:
        config: The bus from the team file.
        slots: The devices on it, in slot order.
        settings: The team's ``[hardware]`` table (watchdog, stop behaviour).
        lock: The lock every transaction holds; by default the port's one lock in this
            process (:func:`port_lock`).

    Transport loss: a driver's ``read``/``write`` turn the errors of a dead transport
    (:attr:`transport_errors`, never a :class:`DriverError`) into
    :class:`~herdsman.drivers.errors.BusLostError` with :meth:`_lost_error`; the plant then
    closes the bus and opens it again later (:meth:`close` then :meth:`open`), so ``_open``
    must work on a bus that was opened and closed before.

    Attributes:
        failed_stops: Stop requests that could not be sent (the device watchdog backs
            them up).
    """

    transport_errors: ClassVar[tuple[type[BaseException], ...]] = (OSError,)
    """Exceptions that mean the port, socket or channel is gone (pyserial's
    ``SerialException`` is an ``OSError``); drivers add their library's own."""

    def __init__(
        self,
        config: BusConfig,
        slots: Sequence[SlotSpec],
        *,
        settings: HardwareConfig,
        lock: contextlib.AbstractContextManager[Any] | None = None,
    ) -> None:
        self._config = config
        self._slots: tuple[SlotSpec, ...] = tuple(slots)
        self._settings = settings
        self._lock: contextlib.AbstractContextManager[Any] = (
            lock if lock is not None else port_lock(config.port)
        )
        self._is_open = False
        self.failed_stops = 0

    @property
    def name(self) -> str:
        """The bus name from the team file."""
        return self._config.name

    @property
    def n_slots(self) -> int:
        """Number of devices on the bus."""
        return len(self._slots)

    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` was called and :meth:`close` not since."""
        return self._is_open

    @abc.abstractmethod
    def slot_label(self, slot: int) -> str:
        """How errors name a slot, e.g. ``"chain id 3"``."""

    def open(self) -> None:
        """Open the port and check every device (see the driver's ``_open``).

        Raises:
            drivers.errors.DriverError: the port cannot be opened, or devices are missing or
                not what the file says (every problem in one message). :meth:`close` still
                has to be called: part of the port may be open.
        """
        self._is_open = True
        self._open()

    @abc.abstractmethod
    def _open(self) -> None:
        """Open the port and check every device."""

    def close(self) -> None:
        """Release the port (idempotent; never raises)."""
        self._is_open = False
        # Closing must not raise: the port is gone either way.
        with contextlib.suppress(Exception):
            self._release()

    @abc.abstractmethod
    def _release(self) -> None:
        """Give the port back; called by every :meth:`close`, so it must be idempotent."""

    def stop(self) -> StopFailures | None:
        """Leave every device stopped (torque off or zero goal, per ``[hardware] stop``).

        Returns:
            What could not be done, per slot (see :meth:`DeviceBus.stop`).
        """
        return self.stop_slots(np.arange(self.n_slots))

    @abc.abstractmethod
    def stop_slots(self, slots: np.ndarray) -> StopFailures | None:
        """Stop some devices only (a faulted robot's); never raises."""

    def drain_warnings(self) -> list[tuple[int, str]]:
        """Warnings since the last call (see :meth:`DeviceBus.drain_warnings`): none here.

        A family whose devices report warnings (CANopen EMCYs a drive goes on after)
        overrides this.
        """
        return []

    def is_transport_error(self, err: BaseException) -> bool:
        """Whether ``err`` says the transport is gone (not a device or driver problem)."""
        return isinstance(err, self.transport_errors) and not isinstance(err, DriverError)

    def _lost_error(self, cause: BaseException | str) -> BusLostError:
        """The :class:`BusLostError` for this bus, naming ``cause``."""
        text = cause if isinstance(cause, str) else (str(cause) or type(cause).__name__)
        return BusLostError(f"bus '{self.name}': connection lost ({text})", cause=text)

    def _bus_error(
        self, cls: type[DriverError], problems: Sequence[str], where: str = ""
    ) -> DriverError:
        """One error naming the bus (and ``where``, e.g. its port) and every problem."""
        place = f" ({where})" if where else ""
        return cls(f"bus '{self.name}'{place}: " + "; ".join(problems))

    def __enter__(self) -> Self:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_is_open", False):
            try:
                warnings.warn(
                    f"{type(self).__name__} '{self.name}' was not closed",
                    ResourceWarning,
                    stacklevel=2,
                    source=self,
                )
            finally:
                self.close()


class ReceiveListener:
    """A python-can Notifier listener that survives a dead channel.

    Frames go to ``on_frame``. When the channel's ``recv`` raises (bus closed, bus-off,
    adapter unplugged), the Notifier records the error in its ``exception`` (where the bus
    driver finds it) and asks its listeners' ``on_error``: handling it here keeps the
    Notifier's thread from ending with a traceback, and the pause keeps a channel that
    raises at once on every ``recv`` from spinning a core until the driver closes it.

    Args:
        on_frame: Called with every received frame, in the Notifier's thread.
        pause_s: Sleep after each receive error, s.
    """

    def __init__(self, on_frame: Callable[[Any], object], *, pause_s: float = 0.05) -> None:
        self._on_frame = on_frame
        self._pause_s = pause_s

    def __call__(self, message: Any) -> None:
        """Hand one frame on."""
        self._on_frame(message)

    def on_error(self, exc: Exception) -> None:
        """Wait a little after a receive error; the driver reads it from the Notifier."""
        del exc
        time.sleep(self._pause_s)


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
