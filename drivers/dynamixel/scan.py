"""Find Dynamixel servos on a port: what people otherwise open the vendor's desktop tool for.

:func:`scan_port` tries each baud rate, broadcasts a PING (every servo answers in id order
with its model number and firmware), then reads the settings that matter for herdsman from
each servo it found: operating mode, return delay time, Bus Watchdog, Hardware Error Status
and the velocity limit.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Final

from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from herdsman.drivers.bus import port_lock
from herdsman.drivers.dynamixel.bus import open_port_handler
from herdsman.drivers.dynamixel.control_table import (
    BAUD_RATES,
    MODELS,
    Item,
    ModelInfo,
    OperatingMode,
    describe,
)

__all__ = ["DEFAULT_SCAN_BAUD_RATES", "FoundServo", "format_servos", "scan_port"]

DEFAULT_SCAN_BAUD_RATES: Final = (
    57_600,
    1_000_000,
    115_200,
    2_000_000,
    3_000_000,
    4_000_000,
    9_600,
)
"""Baud rates tried by default, the factory setting (57,600) and the usual fast one first."""


@dataclass(frozen=True, kw_only=True)
class FoundServo:
    """One servo that answered a scan.

    Attributes:
        baud_rate: The baud rate it answered at, bit/s.
        device_id: Its id.
        model_number: Model Number (0).
        model_name: Its model's name, or ``"unknown (N)"`` without a shipped table.
        firmware_version: Firmware Version (6).
        operating_mode: Operating Mode (11) name, or ``None`` if it could not be read.
        return_delay_time_us: Return Delay Time (9) × 2 µs, or ``None``.
        bus_watchdog_ms: Bus Watchdog (98) × 20 ms (0 = off, -20 = tripped), or ``None``.
        hardware_error: Hardware Error Status (70) in words (``"none"``), or ``None``.
        torque_enabled: Torque Enable (64), or ``None``.
    """

    baud_rate: int
    device_id: int
    model_number: int
    model_name: str
    firmware_version: int
    operating_mode: str | None
    return_delay_time_us: int | None
    bus_watchdog_ms: int | None
    hardware_error: str | None
    torque_enabled: bool | None


def _read(handler: Any, port: Any, device_id: int, address: int, length: int) -> bytes | None:
    data, result, _ = handler.readTxRx(port, device_id, address, length)
    if result != COMM_SUCCESS or len(data) != length:
        return None
    return bytes(data)


def _details(handler: Any, port: Any, device_id: int, model: ModelInfo | None) -> dict[str, Any]:
    """The settings of one servo; an item that cannot be read is ``None``, never 0."""
    details: dict[str, Any] = {
        "operating_mode": None,
        "return_delay_time_us": None,
        "bus_watchdog_ms": None,
        "hardware_error": None,
        "torque_enabled": None,
    }
    if model is None:
        return details
    table = model.fields
    eeprom = _read(handler, port, device_id, 9, 3)
    if eeprom is not None:
        details["return_delay_time_us"] = 2 * eeprom[0]
        mode = eeprom[2]
        try:
            details["operating_mode"] = OperatingMode(mode).name.lower()
        except ValueError:
            details["operating_mode"] = f"unknown ({mode})"
    ram = _read(handler, port, device_id, 64, 7)
    if ram is not None:
        details["torque_enabled"] = bool(ram[0])
        details["hardware_error"] = describe(ram[70 - 64])
    watchdog = _read(handler, port, device_id, 98, 1)
    if watchdog is not None:
        details["bus_watchdog_ms"] = 20 * table[Item.BUS_WATCHDOG].decode(watchdog)
    return details


def scan_port(
    port_name: str,
    *,
    baud_rates: Iterable[int] = DEFAULT_SCAN_BAUD_RATES,
    latency_timer_ms: float = 16.0,
    serial_object: Any = None,
) -> list[FoundServo]:
    """Every servo that answers a broadcast PING on ``port_name``, at each baud rate.

    Args:
        port_name: Serial port or pyserial URL.
        baud_rates: Rates to try, in order; a servo found at one rate is not looked for
            again at the next.
        latency_timer_ms: The USB adapter's latency timer (the SDK's timeouts include it).
        serial_object: An open serial-like object to use instead of opening the port.

    Returns:
        The servos found, in baud-rate order, then id order.

    Raises:
        BusOpenError: the port cannot be opened.
        ValueError: a baud rate no Dynamixel X servo supports.
    """
    rates = list(baud_rates)
    supported = set(BAUD_RATES.values())
    for rate in rates:
        if rate not in supported:
            raise ValueError(
                f"{rate} bps is not a Dynamixel baud rate; choose from "
                + ", ".join(str(r) for r in sorted(supported))
            )
    found: list[FoundServo] = []
    seen: set[int] = set()
    with port_lock(port_name):
        for rate in rates:
            port = open_port_handler(
                port_name,
                baud_rate=rate,
                latency_timer_ms=latency_timer_ms,
                serial_object=serial_object,
            )
            try:
                handler = PacketHandler(2.0)
                answers, result = handler.broadcastPing(port)
                if result != COMM_SUCCESS and not answers:
                    continue
                for device_id in sorted(answers):
                    if device_id in seen:
                        continue
                    seen.add(device_id)
                    model_number, firmware = (int(v) for v in answers[device_id])
                    model = MODELS.get(model_number)
                    found.append(
                        FoundServo(
                            baud_rate=rate,
                            device_id=device_id,
                            model_number=model_number,
                            model_name=model.name if model else f"unknown ({model_number})",
                            firmware_version=firmware,
                            **_details(handler, port, device_id, model),
                        )
                    )
            finally:
                if serial_object is None:
                    port.closePort()
    return found


def format_servos(port_name: str, servos: Sequence[FoundServo]) -> str:
    """A table of scan results for the terminal."""
    if not servos:
        return f"{port_name}: no Dynamixel servo answered"
    header = (
        f"{'baud':>9}  {'id':>3}  {'model':<12} {'fw':>3}  {'mode':<24} {'rdt µs':>6}  "
        f"{'watchdog':>8}  {'torque':<6} hardware error"
    )
    lines = [f"{port_name}: {len(servos)} servo(s)", header]
    for servo in servos:
        watchdog = (
            "—"
            if servo.bus_watchdog_ms is None
            else (
                "tripped"
                if servo.bus_watchdog_ms < 0
                else ("off" if servo.bus_watchdog_ms == 0 else f"{servo.bus_watchdog_ms} ms")
            )
        )
        torque = "—" if servo.torque_enabled is None else ("on" if servo.torque_enabled else "off")
        lines.append(
            f"{servo.baud_rate:>9}  {servo.device_id:>3}  {servo.model_name:<12} "
            f"{servo.firmware_version:>3}  {servo.operating_mode or '—':<24} "
            f"{'—' if servo.return_delay_time_us is None else servo.return_delay_time_us:>6}  "
            f"{watchdog:>8}  {torque:<6} {servo.hardware_error or '—'}"
        )
    return "\n".join(lines)
