"""Find Modbus drives on a line: which unit ids answer a probe register, and with what.

:func:`scan_modbus` reads one holding register (a register map's probe register, or an
address given outright) from every unit id in a range and reports, per id, the value, the
exception the drive answered with (a drive that is there but refuses the register), or
nothing (silence until the timeout). Each silent id costs ``timeout × (retries + 1)``, so
the range is worth keeping small on RTU.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from herdsman.config.hardware import BusConfig, BusProtocol
from herdsman.drivers.bus import port_lock
from herdsman.drivers.errors import BusOpenError
from herdsman.drivers.modbus.register_map import load_map
from herdsman.drivers.modbus.transactions import (
    ModbusTransactionError,
    check_read_response,
    make_client,
)

__all__ = ["FoundUnit", "format_units", "scan_modbus"]


@dataclass(frozen=True, kw_only=True)
class FoundUnit:
    """A unit id that answered.

    Attributes:
        unit: Its unit id.
        register: The register read.
        value: The register's value, or ``None`` if the unit answered with an exception.
        exception: The exception it answered with (``""`` when it gave a value).
    """

    unit: int
    register: int
    value: int | None
    exception: str


def scan_modbus(
    port: str,
    *,
    protocol: str = "modbus_rtu",
    baud_rate: int = 115_200,
    units: Iterable[int] = range(1, 17),
    register: int | None = None,
    drive_map: str | None = None,
    timeout_s: float = 0.05,
) -> list[FoundUnit]:
    """Probe every unit id in ``units`` on a Modbus line.

    Args:
        port: Serial port (``modbus_rtu``) or ``host:port`` (``modbus_tcp``).
        protocol: ``"modbus_rtu"`` or ``"modbus_tcp"``.
        baud_rate: RTU baud rate.
        units: Unit ids to try (1–247 on RTU).
        register: Holding register to read; default: the probe register of ``drive_map``.
        drive_map: A shipped register map name or a path (default ``"zlac8015d"``).
        timeout_s: Time to wait for each reply (no retries).

    Returns:
        The units that answered, in id order.

    Raises:
        BusOpenError: the port cannot be opened or connected to.
        ValueError: an unknown protocol or a bad register address.
    """
    if protocol not in ("modbus_rtu", "modbus_tcp"):
        raise ValueError(f"protocol must be 'modbus_rtu' or 'modbus_tcp', got {protocol!r}")
    if register is None:
        register = load_map(drive_map or "zlac8015d").probe.addresses[0]
    if not 0 <= register <= 0xFFFF:
        raise ValueError(f"register address must be 0 to 0xFFFF, got {register}")
    config = BusConfig(
        name="scan",
        protocol=BusProtocol(protocol),
        port=port,
        baud_rate=baud_rate,
        timeout_s=timeout_s,
        retries=0,
    )
    client = make_client(config)
    found: list[FoundUnit] = []
    with port_lock(port):
        if not client.connect():
            raise BusOpenError(f"cannot open Modbus {protocol} port {port!r}")
        try:
            for unit in units:
                answer = _probe(client, unit, register)
                if answer is not None:
                    found.append(answer)
        finally:
            with contextlib.suppress(Exception):  # closing a dead line must not hide results
                client.close()
    return found


def _probe(client: Any, unit: int, register: int) -> FoundUnit | None:
    from pymodbus.exceptions import ModbusException

    try:
        response = client.read_holding_registers(register, count=1, device_id=unit)
    except (ModbusException, OSError, ValueError):
        return None  # silent, or a reply too broken to frame: nobody to report
    try:
        (value,) = check_read_response(response, address=register, count=1, unit=unit)
    except ModbusTransactionError as err:
        if err.exception_code is None:
            return None
        return FoundUnit(unit=unit, register=register, value=None, exception=str(err))
    return FoundUnit(unit=unit, register=register, value=value, exception="")


def format_units(port: str, units: Sequence[FoundUnit]) -> str:
    """A table of scan results for the terminal."""
    if not units:
        return f"{port}: no Modbus unit answered"
    lines = [f"{port}: {len(units)} unit(s)", f"{'unit':>4}  {'register':>8}  value"]
    for unit in units:
        shown = str(unit.value) if unit.value is not None else f"— ({unit.exception})"
        lines.append(f"{unit.unit:>4}  0x{unit.register:04X}    {shown}")
    return "\n".join(lines)
