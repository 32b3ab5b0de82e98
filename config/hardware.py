"""The hardware part of a team file: buses, the device behind each joint, and safety settings.

A robot driven by real devices is written as a single robot with ``backend = "hardware"``
and one ``[robots.devices.<joint>]`` table per joint, naming the bus and the device id::

    [[buses]]
    name = "chain"
    protocol = "dynamixel"
    port = "/dev/ttyUSB0"        # the only line to change between emulated and real servos
    baud_rate = 1000000

    [[robots]]
    name = "wheelie"
    type = "turtle"
    backend = "hardware"
    [robots.devices.wheel_left]
    bus = "chain"
    id = 1
    model = "XL430-W250"
    mode = "velocity"
    [robots.devices.wheel_right]
    bus = "chain"
    id = 2
    model = "XL430-W250"
    mode = "velocity"
    direction = -1               # mounted mirrored: positive motor turn drives backwards

    [hardware]
    watchdog_s = 0.1             # devices stop by themselves when commands stop this long
    stop = "torque_off"          # what stop and e-stop leave the actuators in

``herdsman run TEAM --emulate`` replaces every bus by emulated devices that speak the same
wire protocol, so the same file runs without hardware.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, Literal

from pydantic import Field, model_validator

from herdsman.config._messages import rule_error
from herdsman.config._model import ConfigModel

__all__ = [
    "CAN_PROTOCOLS",
    "DEVICE_ID_RANGES",
    "DEVICE_MODES",
    "EMCY_ACTIONS",
    "HARDWARE_BACKEND",
    "BusConfig",
    "BusProtocol",
    "DeviceConfig",
    "EmcyAction",
    "HardwareConfig",
    "HardwareLayout",
    "parse_emcy_codes",
]

HARDWARE_BACKEND: Final = "hardware"
"""The backend name of robots driven by real (or emulated) devices."""


class BusProtocol(enum.StrEnum):
    """The wire protocol of a bus: what the ``protocol`` of a ``[[buses]]`` table may name.

    Tables of protocol facts (drivers, emulators, id ranges) are keyed by its members; a
    member is a ``str``, so a plain string equal to its value finds the same entry.
    """

    DYNAMIXEL = "dynamixel"
    """Dynamixel Protocol 2.0 on a serial chain."""
    CANOPEN = "canopen"
    """CiA 402 drives on a CAN bus."""
    ODRIVE_CAN = "odrive_can"
    """ODrive axes on a CAN bus (CAN Simple)."""
    MODBUS_RTU = "modbus_rtu"
    """Modbus on a serial line."""
    MODBUS_TCP = "modbus_tcp"
    """Modbus over TCP."""


CAN_PROTOCOLS: Final = frozenset({BusProtocol.CANOPEN, BusProtocol.ODRIVE_CAN})
"""Protocols on a CAN bus (python-can): they need ``interface`` and take ``port`` as channel."""

DEVICE_ID_RANGES: Final[Mapping[BusProtocol, tuple[int, int]]] = {
    BusProtocol.DYNAMIXEL: (0, 252),
    BusProtocol.CANOPEN: (1, 127),
    BusProtocol.ODRIVE_CAN: (0, 62),
    BusProtocol.MODBUS_RTU: (1, 247),
    BusProtocol.MODBUS_TCP: (0, 255),
}
"""Valid device ids per protocol, both ends included: Dynamixel ids, CANopen node ids, ODrive
axis node ids, Modbus unit ids."""

DEVICE_MODES: Final = ("velocity", "position", "extended_position", "current")
"""How a device is driven: its own velocity, position, multi-turn position or current loop."""

EmcyAction = Literal["fault", "warning", "ignore"]
"""What a CANopen bus's ``emcy`` table may make of an EMCY error code."""
EMCY_ACTIONS: Final[tuple[EmcyAction, ...]] = ("fault", "warning", "ignore")
"""Every :data:`EmcyAction`."""

_EMCY_CODE_MAX: Final = 0xFFFF


def _emcy_code(text: str) -> int:
    """One EMCY error code written as ``0x8120`` (or decimal); raises ``ValueError``."""
    try:
        value = int(text.strip(), 0)
    except ValueError:
        raise ValueError(f"{text.strip()!r} is not a number") from None
    if not 0 <= value <= _EMCY_CODE_MAX:
        raise ValueError(f"{text.strip()} is outside 0x0000-0xFFFF")
    return value


def parse_emcy_codes(key: str) -> tuple[int, int]:
    """The codes an ``emcy`` key names: ``"0x8120"`` → (0x8120, 0x8120), ``"0xFF00-0xFFFF"``.

    Raises:
        ValueError: not a code, not a range of two codes, or a range whose ends are reversed.
    """
    low_text, dash, high_text = key.partition("-")
    low = _emcy_code(low_text)
    high = _emcy_code(high_text) if dash else low
    if high < low:
        raise ValueError(f"range {key} ends below its start")
    return low, high


# Dynamixel's Bus Watchdog counts in 20 ms units, 1 to 127 (ROBOTIS e-manual, X series,
# address 98); other families accept at least this range.
_WATCHDOG_UNIT_S: Final = 0.020
_WATCHDOG_MAX_S: Final = 127 * _WATCHDOG_UNIT_S


ODRIVE_FIRMWARE_HEARTBEAT_S: Final = 0.1
"""ODrive firmware 0.6's default ``axis.config.can.heartbeat_msg_rate_ms``: 100 ms."""
ODRIVE_HEARTBEAT_TIMEOUT_PERIODS: Final = 3.5
"""An ODrive bus's default heartbeat timeout, in heartbeat periods."""


class BusConfig(ConfigModel):
    """One bus: a Dynamixel chain, a CAN bus (CANopen or ODrive) or a Modbus link.

    ``port`` is a serial port for ``dynamixel`` and ``modbus_rtu``, ``host:port`` for
    ``modbus_tcp``, and the python-can channel (``can0``, ``PCAN_USBBUS1``, …) for the CAN
    protocols, which also need ``interface`` (never read from the environment).
    """

    name: str = Field(
        min_length=1, pattern=r"^[A-Za-z0-9_-]+$", description="bus name that devices refer to"
    )
    # Not strict: a TOML string must become the enum member; only the values listed pass.
    protocol: BusProtocol = Field(
        strict=False,
        description="wire protocol on the bus: 'dynamixel' (Protocol 2.0), 'canopen' (CiA 402 "
        "drives), 'odrive_can' (ODrive CAN Simple), 'modbus_rtu' or 'modbus_tcp'",
    )
    port: str = Field(
        min_length=1,
        description="serial port ('/dev/ttyUSB0', 'COM3') or pyserial URL for dynamixel and "
        "modbus_rtu; 'host:port' for modbus_tcp; the CAN channel ('can0') for CAN protocols",
    )
    interface: str | None = Field(
        default=None,
        min_length=1,
        description="python-can interface for CAN protocols ('socketcan', 'pcan', 'kvaser', "
        "'virtual', …); required there, not allowed elsewhere",
    )
    baud_rate: int = Field(
        default=1_000_000,
        ge=9600,
        le=10_500_000,
        description="serial baud rate, or the CAN bit rate, in bit/s",
    )
    timeout_s: float = Field(
        default=0.02,
        gt=0,
        le=5.0,
        description="time to wait for one reply (Modbus transaction, CANopen SDO), in s",
    )
    heartbeat_timeout_s: float = Field(
        default=0.1,
        gt=0,
        le=10.0,
        description="CAN protocols: a node whose heartbeat is older than this is faulted, in s "
        f"(default 0.1; odrive_can: {ODRIVE_HEARTBEAT_TIMEOUT_PERIODS:g} heartbeat periods)",
    )
    heartbeat_period_s: float | None = Field(
        default=None,
        gt=0,
        le=10.0,
        description="CAN protocols: how often the nodes send heartbeats, in s. canopen: "
        "written to each drive's 0x1017 (default: a third of heartbeat_timeout_s); "
        "odrive_can: what the axes' config.can.heartbeat_msg_rate_ms is set to (default "
        f"{ODRIVE_FIRMWARE_HEARTBEAT_S:g}, the firmware's)",
    )
    latency_timer_ms: float = Field(
        default=16.0,
        ge=0,
        le=255,
        description="USB-serial latency timer in ms (FTDI default 16; set the adapter to 1 "
        "for fast cycles and say so here)",
    )
    retries: int = Field(
        default=1, ge=0, le=5, description="retries of a failed configuration transaction"
    )
    fast_sync_read: bool = Field(
        default=True,
        description="use FAST_SYNC_READ when every servo on the bus supports it",
    )
    cycle_overrun_margin_s: float = Field(
        default=0.1,
        gt=0,
        le=10.0,
        description="a control cycle whose transactions on this bus (read and write) take "
        "longer than the control period plus this margin makes the bus's robots stale, "
        "with the measured time as the reason, in s",
    )
    emcy: dict[str, EmcyAction] = Field(
        default_factory=dict,
        description="canopen: what an EMCY error code ('0x8120') or range of codes "
        "('0xFF00-0xFFFF') is: 'fault' (latched: the robot stops until re-armed), 'warning' "
        "(a health event; the robot goes on) or 'ignore'. A code not listed is a fault when "
        "the drive's statusword shows FAULT, else a warning",
    )
    require_boot_up: bool = Field(
        default=False,
        description="canopen: refuse a node that answers SDO but sends no boot-up message "
        "after NMT reset communication (by default it is accepted with a warning)",
    )

    @model_validator(mode="before")
    @classmethod
    def _odrive_heartbeat_timeout(cls, data: Any) -> Any:
        """An ODrive bus's timeout defaults to a few of its axes' heartbeat periods."""
        if (
            isinstance(data, dict)
            and data.get("protocol") == "odrive_can"
            and "heartbeat_timeout_s" not in data
        ):
            period = data.get("heartbeat_period_s")
            if isinstance(period, int | float) and not isinstance(period, bool) and period > 0:
                data = {
                    **data,
                    "heartbeat_timeout_s": round(ODRIVE_HEARTBEAT_TIMEOUT_PERIODS * period, 9),
                }
            elif period is None:
                data = {
                    **data,
                    "heartbeat_timeout_s": round(
                        ODRIVE_HEARTBEAT_TIMEOUT_PERIODS * ODRIVE_FIRMWARE_HEARTBEAT_S, 9
                    ),
                }
        return data

    @property
    def node_heartbeat_period_s(self) -> float:
        """How often the nodes of a CAN bus send heartbeats, in s (the key or its default)."""
        if self.heartbeat_period_s is not None:
            return self.heartbeat_period_s
        if self.protocol == BusProtocol.ODRIVE_CAN:
            return ODRIVE_FIRMWARE_HEARTBEAT_S
        return self.heartbeat_timeout_s / 3.0

    @model_validator(mode="after")
    def _heartbeats_fit_their_timeout(self) -> BusConfig:
        """Only CAN buses have heartbeats; two fit in the timeout, so one lost is no fault."""
        if self.protocol not in CAN_PROTOCOLS:
            if self.heartbeat_period_s is not None:
                raise rule_error(
                    [
                        (
                            ("heartbeat_period_s",),
                            f"only for CAN protocols; a '{self.protocol}' bus has no heartbeats",
                        )
                    ]
                )
            return self
        period = self.node_heartbeat_period_s
        if self.heartbeat_timeout_s < 2.0 * period - 1e-12:
            given = "" if self.heartbeat_period_s is not None else " (the default)"
            raise rule_error(
                [
                    (
                        ("heartbeat_timeout_s",),
                        f"must be at least twice the heartbeat period, {period:g} s{given}: "
                        f"got {self.heartbeat_timeout_s:g}, which would fault healthy nodes "
                        "between two heartbeats; raise it, or set heartbeat_period_s to the "
                        "rate the nodes are configured with",
                    )
                ]
            )
        return self

    @model_validator(mode="after")
    def _interface_matches_protocol(self) -> BusConfig:
        """A CAN bus names its python-can interface; no other bus has one."""
        is_can = self.protocol in CAN_PROTOCOLS
        if is_can and self.interface is None:
            message = (
                f"required for protocol '{self.protocol}': the python-can interface, e.g. "
                "'socketcan', 'pcan' or 'virtual' (it is never read from the environment)"
            )
        elif not is_can and self.interface is not None:
            message = (
                f"only for CAN protocols; a '{self.protocol}' bus has no python-can "
                "interface, so remove this key"
            )
        else:
            return self
        raise rule_error([(("interface",), message)])

    @model_validator(mode="after")
    def _check_canopen_keys(self) -> BusConfig:
        """``emcy`` keys are codes or ranges that do not overlap; both keys only on canopen."""
        problems: list[tuple[tuple[str, ...], str]] = []
        if self.protocol is not BusProtocol.CANOPEN:
            only = f"only for protocol 'canopen', not '{self.protocol}'; remove this "
            if self.emcy:
                problems.append((("emcy",), only + "table"))
            if self.require_boot_up:
                problems.append((("require_boot_up",), only + "key"))
        ranges: list[tuple[int, int, str]] = []
        for key in self.emcy:
            try:
                low, high = parse_emcy_codes(key)
            except ValueError as err:
                problems.append(
                    (
                        ("emcy", key),
                        f"not an EMCY error code or range ({err}); write '0x8120' or "
                        "'0xFF00-0xFFFF'",
                    )
                )
                continue
            if low == high:
                continue  # a single code overrides any range around it
            for other_low, other_high, other in ranges:
                if low <= other_high and other_low <= high:
                    problems.append(
                        (("emcy", key), f"overlaps the range '{other}'; ranges must not overlap")
                    )
            ranges.append((low, high, key))
        if problems:
            raise rule_error(problems)
        return self

    def emcy_table(self) -> tuple[tuple[int, int, EmcyAction], ...]:
        """The ``emcy`` table as ``(low, high, action)``, single codes first (they win)."""
        table = [(*parse_emcy_codes(key), action) for key, action in self.emcy.items()]
        table.sort(key=lambda entry: (entry[0] != entry[1], entry[0]))
        return tuple(table)


class DeviceConfig(ConfigModel):
    """The device that drives one joint, and how its units map onto the joint's."""

    bus: str = Field(min_length=1, description="name of a [[buses]] table")
    id: int = Field(
        ge=0,
        le=255,
        description="device id on its bus: Dynamixel id 0-252, CANopen node 1-127, ODrive "
        "node 0-62, Modbus unit 1-247",
    )
    model: str | None = Field(
        default=None,
        min_length=1,
        description="what the device is: a Dynamixel model ('XL430-W250'), a CANopen EDS "
        "file, or a Modbus register map (shipped name or path); checked when the bus opens",
    )
    channel: int = Field(
        default=0,
        ge=0,
        le=7,
        description="axis of a multi-axis drive (a Modbus dual-motor driver's motor 0 or 1)",
    )
    min_firmware: int | None = Field(
        default=None, ge=0, le=255, description="lowest firmware version accepted"
    )
    mode: Literal["velocity", "position", "extended_position", "current"] = Field(
        default="velocity",
        description="the device's own loop: 'velocity', 'position', 'extended_position' or "
        "'current'",
    )
    direction: Literal[1, -1] = Field(
        default=1, description="1, or -1 when a positive device turn moves the joint backwards"
    )
    zero_offset_rad: float = Field(
        default=0.0, description="device position in rad at which the joint reads 0"
    )
    gear_ratio: float = Field(
        default=1.0, gt=0, description="device turns per joint turn (or per metre for a slider)"
    )


class HardwareConfig(ConfigModel):
    """Safety settings shared by every hardware robot of the team."""

    watchdog_s: float = Field(
        default=0.1,
        ge=0,
        le=_WATCHDOG_MAX_S,
        description=f"device watchdog in seconds (0 = off; up to {_WATCHDOG_MAX_S:.2f}, "
        "rounded up to 20 ms): actuators stop by themselves when commands stop this long",
    )
    stop: Literal["torque_off", "zero_goal"] = Field(
        default="torque_off",
        description="what stop and e-stop leave the actuators in: 'torque_off' or 'zero_goal'",
    )
    missed_reads_to_fault: int = Field(
        default=3,
        ge=1,
        le=1000,
        description="consecutive failed reads after which a robot is faulted (before that "
        "it is stale)",
    )


@dataclass(frozen=True, kw_only=True)
class HardwareLayout:
    """What a hardware plant needs from the team file, after validation.

    Attributes:
        buses: Every ``[[buses]]`` table, in file order.
        devices: For each hardware robot (by name), the device behind each joint.
        pose_sources: For each hardware robot, ``"odometry"`` or ``"external"``.
        settings: The ``[hardware]`` table.
    """

    buses: tuple[BusConfig, ...]
    devices: Mapping[str, Mapping[str, DeviceConfig]]
    pose_sources: Mapping[str, str]
    settings: HardwareConfig

    def bus(self, name: str) -> BusConfig:
        """The bus called ``name``.

        Raises:
            KeyError: no bus has that name (validation rules this out for team files).
        """
        for bus in self.buses:
            if bus.name == name:
                return bus
        raise KeyError(name)
