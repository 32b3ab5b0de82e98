"""Which driver code serves each bus protocol: one table per kind, keyed by protocol.

The hardware plant opens a bus through :data:`BUS_DRIVERS` and ``herdsman scan`` looks for
devices through :data:`SCANNERS`; both import the named module only when it is needed, so
a team that uses one protocol never loads the others' libraries (python-can, pymodbus,
dynamixel-sdk). Entries are ``"module:attribute"`` paths.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Final

from herdsman.config.hardware import BusProtocol
from herdsman.controller.hal.errors import SpecError

__all__ = ["BUS_DRIVERS", "SCANNERS", "load"]

BUS_DRIVERS: Final[Mapping[BusProtocol, str]] = MappingProxyType(
    {
        BusProtocol.DYNAMIXEL: "herdsman.drivers.dynamixel.bus:DynamixelBus",
        BusProtocol.CANOPEN: "herdsman.drivers.canopen.bus:CanOpenBus",
        BusProtocol.ODRIVE_CAN: "herdsman.drivers.odrive.bus:ODriveCanBus",
        BusProtocol.MODBUS_RTU: "herdsman.drivers.modbus.bus:ModbusBus",
        BusProtocol.MODBUS_TCP: "herdsman.drivers.modbus.bus:ModbusBus",
    }
)
"""Bus protocol → ``module:Class`` of its :class:`~herdsman.drivers.bus.DeviceBus`."""

SCANNERS: Final[Mapping[BusProtocol, str]] = MappingProxyType(
    {
        BusProtocol.DYNAMIXEL: "herdsman.drivers.dynamixel.scan:scan_port",
        BusProtocol.CANOPEN: "herdsman.drivers.can_scan:scan_can",
        BusProtocol.ODRIVE_CAN: "herdsman.drivers.can_scan:scan_can",
        BusProtocol.MODBUS_RTU: "herdsman.drivers.modbus.scan:scan_modbus",
        BusProtocol.MODBUS_TCP: "herdsman.drivers.modbus.scan:scan_modbus",
    }
)
"""Bus protocol → ``module:function`` that lists the devices answering on such a bus."""


def load(table: Mapping[BusProtocol, str], protocol: str) -> Any:
    """Import and return the entry of ``protocol`` in ``table``.

    Raises:
        SpecError: a protocol the table does not have (the known ones named).
    """
    try:
        target = table[BusProtocol(protocol)]
    except (KeyError, ValueError):
        known = ", ".join(sorted(str(key) for key in table))
        raise SpecError(f"unknown bus protocol {protocol!r}; known: {known}") from None
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)
