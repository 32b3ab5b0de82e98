"""Lost transports on demand, for the tests and the fault benchmark.

This kernel has no CAN at all (no SocketCAN, no vcan), so a CAN controller going bus-off or
failing its sends cannot happen for real: :class:`FlakyVirtualBus` is python-can's virtual
bus with a switch that makes it raise ``CanOperationError`` on send and receive, or report
``BusState.ERROR``, as a real interface does. :func:`flaky_can` makes the CAN buses the
drivers open flaky ones (the emulators' own ends stay plain). The other faults are real: a
virtual bus shut down, a pymodbus server stopped, an emulator process killed.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from typing import Any

import can
import can.interfaces.virtual

from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant

_DRIVER_MODULES = ("herdsman.drivers.canopen.bus", "herdsman.drivers.odrive.bus")


class Switch:
    """How the flaky CAN buses behave now.

    Attributes:
        mode: ``"ok"``, ``"error"`` (send and receive raise) or ``"bus_off"``.
        openable: Whether a driver may open a new bus now.
        made: Every flaky bus opened so far, oldest first.
    """

    def __init__(self) -> None:
        self.mode = "ok"
        self.openable = True
        self.made: list[FlakyVirtualBus] = []


class FlakyVirtualBus(can.interfaces.virtual.VirtualBus):
    """The real virtual bus, failing as its :class:`Switch` says."""

    def __init__(self, switch: Switch, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._switch = switch

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send, or raise as a controller that gets no ACK does."""
        if self._switch.mode == "error":
            raise can.CanOperationError("send failed: no ACK (error frame)")
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._switch.mode == "error":
            raise can.CanOperationError("receive failed: controller error")
        return super()._recv_internal(timeout)

    @property
    def state(self) -> can.BusState:
        """``ERROR`` (bus-off) when the switch says so."""
        return can.BusState.ERROR if self._switch.mode == "bus_off" else can.BusState.ACTIVE


@contextlib.contextmanager
def flaky_can() -> Iterator[Switch]:
    """Within: the virtual CAN buses the drivers open are flaky ones, on one switch."""
    real_bus = can.Bus
    switch = Switch()

    def bus(*args: Any, **kwargs: Any) -> Any:
        caller = sys._getframe(1).f_globals.get("__name__")
        if caller not in _DRIVER_MODULES or kwargs.get("interface") != "virtual":
            return real_bus(*args, **kwargs)
        if switch.mode != "ok" or not switch.openable:
            raise can.CanOperationError("cannot open: controller error")
        kwargs.pop("interface")
        made = FlakyVirtualBus(switch, **kwargs)
        switch.made.append(made)
        return made

    can.Bus = bus  # type: ignore[misc, assignment]
    try:
        yield switch
    finally:
        can.Bus = real_bus  # type: ignore[misc]


def kill_canopen(how: str, switch: Switch) -> Callable[[], None]:
    """Kill the CANopen driver's bus (``"error"``, ``"bus_off"`` or ``"shutdown"``).

    Returns the function that restores it.
    """
    if how == "shutdown":
        switch.made[-1].shutdown()
        switch.openable = False  # and it cannot be opened again until restored
    else:
        switch.mode = how

    def restore() -> None:
        switch.mode = "ok"
        switch.openable = True

    return restore


def kill_odrive(plant: EmulatedHardwarePlant, bus: str = "odrive") -> Callable[[], None]:
    """The ODrive driver's end of its virtual channel fails every send and receive.

    Returns the function that restores it.
    """
    end = plant.emulated_buses[bus].port

    def fail(*_args: Any, **_kwargs: Any) -> Any:
        raise can.CanOperationError("send failed: controller error")

    end.send = fail
    end._recv_internal = fail

    def restore() -> None:
        del end.send
        del end._recv_internal

    return restore


def kill_modbus(plant: EmulatedHardwarePlant, bus: str = "rs485") -> Callable[[], None]:
    """Stop a Modbus TCP emulator's server: its clients' connections close.

    The emulator has no public stop, and starts its server again on the next connection:
    the returned restore does nothing, the plant's reconnect brings it back.
    """
    plant.emulated_buses[bus]._stop_server()
    return lambda: None
