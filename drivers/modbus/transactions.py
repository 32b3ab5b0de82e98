"""Modbus transactions: the pymodbus client of a bus, and replies checked against requests.

What :class:`~herdsman.drivers.modbus.bus.ModbusBus` and ``herdsman scan`` share: the
synchronous client for ``modbus_rtu`` (RTU framing on a serial line) or ``modbus_tcp``, and
the checks that make a reply a value only when it answers the request (function code,
address, count, register range), with exception responses named per the Modbus Application
Protocol V1.1b3, section 7.

::

    DriverError
    └── ModbusTransactionError   no (valid) reply, or an exception response
"""

from __future__ import annotations

from typing import Any, Final

from herdsman.config.hardware import BusConfig
from herdsman.drivers.errors import BusOpenError, DriverError

__all__ = [
    "EXCEPTION_NAMES",
    "ModbusTransactionError",
    "check_read_response",
    "check_write_response",
    "make_client",
]

EXCEPTION_NAMES: Final = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}
"""Modbus exception codes (Modbus Application Protocol V1.1b3, section 7)."""


class ModbusTransactionError(DriverError):
    """One Modbus transaction failed: no (valid) reply, or an exception response.

    Attributes:
        exception_code: The Modbus exception code, or ``None`` for a timeout or a reply
            that did not fit the request.
    """

    def __init__(self, message: str, exception_code: int | None = None) -> None:
        super().__init__(message)
        self.exception_code = exception_code


def _describe_exception(code: int) -> str:
    return f"{EXCEPTION_NAMES.get(code, 'unknown exception')} (exception {code})"


def check_read_response(response: Any, *, address: int, count: int, unit: int) -> list[int]:
    """The registers of a READ HOLDING REGISTERS reply, checked against its request.

    Raises:
        ModbusTransactionError: an exception response (named), or a reply that is not a
            read reply of ``count`` 16-bit registers. Nothing else ever becomes a value.
    """
    where = f"reading 0x{address:04X}"
    code = _exception_code(response)
    if code is not None:
        raise ModbusTransactionError(f"unit {unit}: {_describe_exception(code)} {where}", code)
    registers = getattr(response, "registers", None)
    if getattr(response, "function_code", None) != 3 or not isinstance(registers, list):
        raise ModbusTransactionError(f"unit {unit}: reply to {where} is not a read reply")
    if len(registers) != count:
        raise ModbusTransactionError(
            f"unit {unit}: {where}: {len(registers)} registers in the reply, asked for {count}"
        )
    for word in registers:
        if not isinstance(word, int) or isinstance(word, bool) or not 0 <= word <= 0xFFFF:
            raise ModbusTransactionError(f"unit {unit}: {where}: register value {word!r}")
    return list(registers)


def check_write_response(
    response: Any, *, address: int, count: int, unit: int, function_code: int = 16
) -> None:
    """Check a WRITE (MULTIPLE) REGISTER(S) reply against its request.

    Raises:
        ModbusTransactionError: an exception response (named) or a reply that does not
            echo the request's address and count.
    """
    where = f"writing 0x{address:04X}"
    code = _exception_code(response)
    if code is not None:
        raise ModbusTransactionError(f"unit {unit}: {_describe_exception(code)} {where}", code)
    if getattr(response, "function_code", None) != function_code:
        raise ModbusTransactionError(f"unit {unit}: reply to {where} is not a write reply")
    if getattr(response, "address", None) != address or (
        function_code == 16 and getattr(response, "count", None) != count
    ):
        raise ModbusTransactionError(f"unit {unit}: reply to {where} does not echo the request")


def _exception_code(response: Any) -> int | None:
    function_code = getattr(response, "function_code", None)
    if isinstance(function_code, int) and function_code & 0x80:
        code = getattr(response, "exception_code", 0)
        return int(code) if isinstance(code, int) else 0
    return None


def make_client(config: BusConfig) -> Any:
    """A pymodbus synchronous client for the bus (not connected yet).

    Raises:
        BusOpenError: ``modbus_tcp`` with a port that is not ``host:port``.
    """
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient
    from pymodbus.framer import FramerType

    if config.protocol == "modbus_tcp":
        host, _, port_text = config.port.rpartition(":")
        if not host or not port_text.isdigit():
            raise BusOpenError(
                f"bus '{config.name}': modbus_tcp port must be 'host:port', got {config.port!r}"
            )
        return ModbusTcpClient(
            host, port=int(port_text), timeout=config.timeout_s, retries=config.retries
        )
    return ModbusSerialClient(
        config.port,
        framer=FramerType.RTU,
        baudrate=config.baud_rate,
        timeout=config.timeout_s,
        retries=config.retries,
    )
