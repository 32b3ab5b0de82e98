r"""Dynamixel X-series control tables as data, keyed by :class:`Item`.

Every address, size, access right, initial value and unit below is taken from the ROBOTIS
e-manual control-table pages (``https://emanual.robotis.com/docs/en/dxl/x/<model>/``,
sections "Control Table of EEPROM Area" and "Control Table of RAM Area") and the motor
figures (stall torque, no-load speed, stall current at the recommended voltage) from the
same pages' "Specifications" tables:

=============  ======  ============  =====================  ===================================
model          number  effort        stall torque / speed   notes
=============  ======  ============  =====================  ===================================
XL430-W250     1060    load 0.1 %    1.4 N·m, 57 rpm 11.1 V  no current items (addr. 38, 102)
XC430-W150     1070    load 0.1 %    1.6 N·m, 106 rpm 12 V   no current items (addr. 38, 102)
XM430-W350     1020    2.69 mA       4.1 N·m, 46 rpm 12 V
XM540-W270     1120    2.69 mA       10.6 N·m, 30 rpm 12 V
XL330-M288     1200    1 mA          0.52 N·m, 103 rpm 5 V   baud rate index 0..6, Shutdown 53
=============  ======  ============  =====================  ===================================

Common facts (all five): positions are 4096 ticks per turn (``2π/4096`` rad per tick),
velocities are 0.229 rev/min per unit, Hardware Error Status is address 70 with the bits of
:class:`HardwareError`, Bus Watchdog is address 98 in 20 ms units (firmware ≥ 38 on X430/540),
EEPROM items (addresses < 64) can only be written with Torque Enable (64) cleared, Backup
Ready is address 147 and the first indirect block is Indirect Address 1–28 at 168–222 with
Indirect Data 1–28 at 224–251 (XL330: 1–20 at 168–206 and 208–227). FAST SYNC
READ (0x8A) exists on X430/X540 from firmware 45 and on X330 from firmware 46 (e-manual,
Protocol 2.0 page, "Fast Sync Read (0x8A)"); 2XL/2XC dual servos never support it.

The XL430 and XC430 report *load* (per-mille of the maximum torque) at address 126 where the
other models report *current*: both are reachable as :attr:`Item.PRESENT_CURRENT` (and as
:attr:`Item.PRESENT_LOAD` on the two load models); the unit is told by
:attr:`ModelInfo.current_a_per_unit` (``None`` for load) and
:attr:`ModelInfo.load_fraction_per_unit` (``None`` for current).

Example::

    >>> model = model_by_number(1020)
    >>> model.name, model.fields[Item.GOAL_VELOCITY].address
    ('XM430-W350', 104)
    >>> describe(HardwareError.OVERHEATING | HardwareError.OVERLOAD)
    'overheating, overload'
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Literal

from herdsman.drivers.errors import UnknownModelError

__all__ = [
    "BAUD_RATES",
    "MODELS",
    "POSITION_TICKS_PER_TURN",
    "Field",
    "HardwareError",
    "Item",
    "ModelInfo",
    "OperatingMode",
    "baud_rate_index",
    "describe",
    "model_by_name",
    "model_by_number",
]

POSITION_TICKS_PER_TURN: Final = 4096
"""Encoder ticks per output-shaft turn on every model here (12-bit absolute encoder)."""

_RPM_TO_RAD_S: Final = 2.0 * math.pi / 60.0


class Item(enum.StrEnum):
    """A named control-table entry; which address it has depends on the model."""

    MODEL_NUMBER = "model_number"
    MODEL_INFORMATION = "model_information"
    FIRMWARE_VERSION = "firmware_version"
    ID = "id"
    BAUD_RATE = "baud_rate"
    RETURN_DELAY_TIME = "return_delay_time"
    DRIVE_MODE = "drive_mode"
    OPERATING_MODE = "operating_mode"
    SECONDARY_ID = "secondary_id"
    PROTOCOL_TYPE = "protocol_type"
    HOMING_OFFSET = "homing_offset"
    MOVING_THRESHOLD = "moving_threshold"
    TEMPERATURE_LIMIT = "temperature_limit"
    MAX_VOLTAGE_LIMIT = "max_voltage_limit"
    MIN_VOLTAGE_LIMIT = "min_voltage_limit"
    PWM_LIMIT = "pwm_limit"
    CURRENT_LIMIT = "current_limit"
    VELOCITY_LIMIT = "velocity_limit"
    MAX_POSITION_LIMIT = "max_position_limit"
    MIN_POSITION_LIMIT = "min_position_limit"
    STARTUP_CONFIGURATION = "startup_configuration"
    PWM_SLOPE = "pwm_slope"
    SHUTDOWN = "shutdown"
    TORQUE_ENABLE = "torque_enable"
    LED = "led"
    STATUS_RETURN_LEVEL = "status_return_level"
    REGISTERED_INSTRUCTION = "registered_instruction"
    HARDWARE_ERROR_STATUS = "hardware_error_status"
    VELOCITY_I_GAIN = "velocity_i_gain"
    VELOCITY_P_GAIN = "velocity_p_gain"
    POSITION_D_GAIN = "position_d_gain"
    POSITION_I_GAIN = "position_i_gain"
    POSITION_P_GAIN = "position_p_gain"
    FEEDFORWARD_2ND_GAIN = "feedforward_2nd_gain"
    FEEDFORWARD_1ST_GAIN = "feedforward_1st_gain"
    BUS_WATCHDOG = "bus_watchdog"
    GOAL_PWM = "goal_pwm"
    GOAL_CURRENT = "goal_current"
    GOAL_VELOCITY = "goal_velocity"
    PROFILE_ACCELERATION = "profile_acceleration"
    PROFILE_VELOCITY = "profile_velocity"
    GOAL_POSITION = "goal_position"
    REALTIME_TICK = "realtime_tick"
    MOVING = "moving"
    MOVING_STATUS = "moving_status"
    PRESENT_PWM = "present_pwm"
    PRESENT_CURRENT = "present_current"
    PRESENT_LOAD = "present_load"
    PRESENT_VELOCITY = "present_velocity"
    PRESENT_POSITION = "present_position"
    VELOCITY_TRAJECTORY = "velocity_trajectory"
    POSITION_TRAJECTORY = "position_trajectory"
    PRESENT_INPUT_VOLTAGE = "present_input_voltage"
    PRESENT_TEMPERATURE = "present_temperature"


class OperatingMode(enum.IntEnum):
    """Values of Operating Mode (11)."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class HardwareError(enum.IntFlag):
    """Bits of Hardware Error Status (70) and Shutdown (63) on the X series.

    When one of these is detected (and enabled in Shutdown), Torque Enable is cleared, every
    status packet carries the alert bit (0x80), and only REBOOT clears it.
    """

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


_HARDWARE_ERROR_WORDS: Final = {
    HardwareError.INPUT_VOLTAGE: "input voltage",
    HardwareError.OVERHEATING: "overheating",
    HardwareError.MOTOR_ENCODER: "motor encoder",
    HardwareError.ELECTRICAL_SHOCK: "electrical shock",
    HardwareError.OVERLOAD: "overload",
}


def describe(bits: int) -> str:
    """Name the hardware errors set in a Hardware Error Status value.

    Args:
        bits: The byte read at address 70 (only the low 8 bits are looked at).

    Returns:
        The error names in bit order joined by ", " (``"overheating, overload"``),
        ``"unknown bit 0x02"`` style words for bits the X series does not define, or
        ``"none"`` when no bit is set.
    """
    words: list[str] = []
    for bit in range(8):
        mask = 1 << bit
        if bits & mask:
            try:
                words.append(_HARDWARE_ERROR_WORDS[HardwareError(mask)])
            except (ValueError, KeyError):
                words.append(f"unknown bit 0x{mask:02X}")
    return ", ".join(words) if words else "none"


@dataclass(frozen=True)
class Field:
    """Where an item lives in one model's control table.

    Attributes:
        address: Byte address.
        size: Width in bytes (1, 2 or 4); values are little-endian.
        signed: Whether the value is two's complement.
        access: ``"R"`` (read only) or ``"RW"``.
        eeprom: In the EEPROM area (address < 64): writable only with torque off.
    """

    address: int
    size: int
    signed: bool
    access: Literal["R", "RW"]
    eeprom: bool

    @property
    def end(self) -> int:
        """One past the last byte of the field."""
        return self.address + self.size

    def decode(self, data: bytes | bytearray, offset: int = 0) -> int:
        """The integer stored at ``data[offset : offset + size]`` (little-endian)."""
        return int.from_bytes(data[offset : offset + self.size], "little", signed=self.signed)

    def encode(self, value: int) -> bytes:
        """``value`` as the field's bytes; out-of-width values wrap like the device's register.

        Raises:
            TypeError: ``value`` is not an ``int``.
        """
        if not isinstance(value, int):
            raise TypeError(f"control-table values are integers, got {type(value).__name__}")
        return (value % (1 << (8 * self.size))).to_bytes(self.size, "little")


@dataclass(frozen=True)
class ModelInfo:
    """One servo model: its control table, units and the figures an emulator needs.

    Attributes:
        name: e-manual name, e.g. ``"XM430-W350"``.
        model_number: Value of Model Number (0).
        fields: Item → :class:`Field` for every item the model has.
        defaults: Item → initial value after power-on / factory reset (items absent here
            start at 0; the present-state items are computed by the device).
        ranges: Item → inclusive (low, high) range the device accepts on write (outside →
            data range error). Goals are bounded by the limit registers instead.
        operating_modes: Operating modes the model implements.
        position_rad_per_tick: Output-shaft angle per position tick (2π/4096).
        velocity_rad_s_per_unit: Output-shaft speed per velocity unit (0.229 rev/min).
        current_a_per_unit: Amperes per current unit, or ``None`` when address 126 is load.
        load_fraction_per_unit: Fraction of maximum torque per load unit (0.001), or ``None``.
        pwm_fraction_per_unit: Duty cycle per PWM unit (0.113 %, 885 = 100 %).
        voltage_v_per_unit: Volts per Present Input Voltage unit (0.1 V).
        profile_acceleration_rad_s2_per_unit: 214.577 rev/min² per Profile Acceleration unit.
        max_position_ticks: Largest Present Position in Position Control Mode (4095).
        extended_position_limit_ticks: Goal Position bound in Extended Position Mode.
        nominal_voltage_v: Recommended supply voltage the motor figures are given at.
        stall_torque_n_m: Output-shaft stall torque at the nominal voltage.
        stall_current_a: Current at stall at the nominal voltage.
        no_load_speed_rad_s: Output-shaft no-load speed at the nominal voltage.
        default_firmware_version: Firmware the emulator reports unless told otherwise.
        supports_fast_sync_read: Whether the model implements FAST SYNC READ at all.
        fast_sync_read_min_firmware: Oldest firmware that implements it.
        watchdog_min_firmware: Oldest firmware with the Bus Watchdog (98).
        backup_ready_address: Backup Ready (read only, 1 byte: 1 when a Control Table
            Backup is stored), after the present-state items.
        indirect_count: Indirect Address / Indirect Data pairs of the first indirect block.
        indirect_address_start: Indirect Address 1 (2 bytes each; initial value of
            Indirect Address ``n`` is the address of Indirect Data ``n``).
        indirect_data_start: Indirect Data 1 (1 byte each).
        indirect_address_max: Largest address an Indirect Address accepts (the device's
            last indirect data address); they accept 64 (the RAM area) upwards.
    """

    name: str
    model_number: int
    fields: Mapping[Item, Field]
    defaults: Mapping[Item, int]
    ranges: Mapping[Item, tuple[int, int]]
    operating_modes: frozenset[OperatingMode]
    current_a_per_unit: float | None
    load_fraction_per_unit: float | None
    nominal_voltage_v: float
    stall_torque_n_m: float
    stall_current_a: float
    no_load_speed_rad_s: float
    default_firmware_version: int
    supports_fast_sync_read: bool
    fast_sync_read_min_firmware: int
    watchdog_min_firmware: int = 38
    backup_ready_address: int = 147
    indirect_count: int = 28
    indirect_address_start: int = 168
    indirect_data_start: int = 224
    indirect_address_max: int = 661
    position_rad_per_tick: float = 2.0 * math.pi / POSITION_TICKS_PER_TURN
    velocity_rad_s_per_unit: float = 0.229 * _RPM_TO_RAD_S
    pwm_fraction_per_unit: float = 1.0 / 885.0
    voltage_v_per_unit: float = 0.1
    profile_acceleration_rad_s2_per_unit: float = 214.577 * _RPM_TO_RAD_S / 60.0
    max_position_ticks: int = POSITION_TICKS_PER_TURN - 1
    extended_position_limit_ticks: int = 1_048_575

    def field(self, item: Item) -> Field:
        """The field of ``item``.

        Raises:
            KeyError: The model has no such item (e.g. ``GOAL_CURRENT`` on the XL430), with
                the model named in the message.
        """
        try:
            return self.fields[item]
        except KeyError:
            raise KeyError(f"{self.name} has no control-table item {item.name}") from None

    def has(self, item: Item) -> bool:
        """Whether the model has ``item``."""
        return item in self.fields

    def fast_sync_read_available(self, firmware_version: int) -> bool:
        """Whether a servo of this model running ``firmware_version`` answers FAST SYNC READ."""
        return self.supports_fast_sync_read and firmware_version >= self.fast_sync_read_min_firmware

    @property
    def table_size(self) -> int:
        """Bytes from address 0 to the end of the last item described here."""
        return max(field.end for field in self.fields.values())

    @property
    def device_table_size(self) -> int:
        """Bytes from address 0 to the end of the first indirect block (what a device holds)."""
        return max(self.table_size, self.indirect_data_start + self.indirect_count)

    @property
    def torque_n_m_per_a(self) -> float:
        """Torque constant at the output shaft, stall torque over stall current."""
        return self.stall_torque_n_m / self.stall_current_a


def _rw(address: int, size: int, *, signed: bool = False) -> Field:
    return Field(address, size, signed, "RW", address < 64)


def _r(address: int, size: int, *, signed: bool = False) -> Field:
    return Field(address, size, signed, "R", address < 64)


# Items every X model here shares, at the same address (e-manual tables of the five models).
_COMMON_FIELDS: Final[dict[Item, Field]] = {
    Item.MODEL_NUMBER: _r(0, 2),
    Item.MODEL_INFORMATION: _r(2, 4),
    Item.FIRMWARE_VERSION: _r(6, 1),
    Item.ID: _rw(7, 1),
    Item.BAUD_RATE: _rw(8, 1),
    Item.RETURN_DELAY_TIME: _rw(9, 1),
    Item.DRIVE_MODE: _rw(10, 1),
    Item.OPERATING_MODE: _rw(11, 1),
    Item.SECONDARY_ID: _rw(12, 1),
    Item.PROTOCOL_TYPE: _rw(13, 1),
    Item.HOMING_OFFSET: _rw(20, 4, signed=True),
    Item.MOVING_THRESHOLD: _rw(24, 4),
    Item.TEMPERATURE_LIMIT: _rw(31, 1),
    Item.MAX_VOLTAGE_LIMIT: _rw(32, 2),
    Item.MIN_VOLTAGE_LIMIT: _rw(34, 2),
    Item.PWM_LIMIT: _rw(36, 2),
    Item.VELOCITY_LIMIT: _rw(44, 4),
    Item.MAX_POSITION_LIMIT: _rw(48, 4),
    Item.MIN_POSITION_LIMIT: _rw(52, 4),
    Item.SHUTDOWN: _rw(63, 1),
    Item.TORQUE_ENABLE: _rw(64, 1),
    Item.LED: _rw(65, 1),
    Item.STATUS_RETURN_LEVEL: _rw(68, 1),
    Item.REGISTERED_INSTRUCTION: _r(69, 1),
    Item.HARDWARE_ERROR_STATUS: _r(70, 1),
    Item.VELOCITY_I_GAIN: _rw(76, 2),
    Item.VELOCITY_P_GAIN: _rw(78, 2),
    Item.POSITION_D_GAIN: _rw(80, 2),
    Item.POSITION_I_GAIN: _rw(82, 2),
    Item.POSITION_P_GAIN: _rw(84, 2),
    Item.FEEDFORWARD_2ND_GAIN: _rw(88, 2),
    Item.FEEDFORWARD_1ST_GAIN: _rw(90, 2),
    # Bus Watchdog reads -1 after it trips: a signed byte.
    Item.BUS_WATCHDOG: _rw(98, 1, signed=True),
    Item.GOAL_PWM: _rw(100, 2, signed=True),
    Item.GOAL_VELOCITY: _rw(104, 4, signed=True),
    Item.PROFILE_ACCELERATION: _rw(108, 4),
    Item.PROFILE_VELOCITY: _rw(112, 4),
    # Signed: Extended Position Mode accepts negative goals.
    Item.GOAL_POSITION: _rw(116, 4, signed=True),
    Item.REALTIME_TICK: _r(120, 2),
    Item.MOVING: _r(122, 1),
    Item.MOVING_STATUS: _r(123, 1),
    Item.PRESENT_PWM: _r(124, 2, signed=True),
    Item.PRESENT_CURRENT: _r(126, 2, signed=True),
    Item.PRESENT_VELOCITY: _r(128, 4, signed=True),
    Item.PRESENT_POSITION: _r(132, 4, signed=True),
    Item.VELOCITY_TRAJECTORY: _r(136, 4, signed=True),
    Item.POSITION_TRAJECTORY: _r(140, 4, signed=True),
    Item.PRESENT_INPUT_VOLTAGE: _r(144, 2),
    Item.PRESENT_TEMPERATURE: _r(146, 1),
}

_CURRENT_FIELDS: Final = {
    Item.CURRENT_LIMIT: _rw(38, 2),
    Item.GOAL_CURRENT: _rw(102, 2, signed=True),
}
_LOAD_FIELDS: Final = {Item.PRESENT_LOAD: _COMMON_FIELDS[Item.PRESENT_CURRENT]}
_STARTUP_FIELDS: Final = {Item.STARTUP_CONFIGURATION: _rw(60, 1)}

# Initial values shared by the five models (e-manual "Initial Value" columns).
_COMMON_DEFAULTS: Final[dict[Item, int]] = {
    Item.ID: 1,
    Item.BAUD_RATE: 1,  # 57,600 bps
    Item.RETURN_DELAY_TIME: 250,  # 500 µs
    Item.DRIVE_MODE: 0,
    Item.OPERATING_MODE: int(OperatingMode.POSITION),
    Item.SECONDARY_ID: 255,
    Item.PROTOCOL_TYPE: 2,
    Item.HOMING_OFFSET: 0,
    Item.MOVING_THRESHOLD: 10,
    Item.PWM_LIMIT: 885,
    Item.MAX_POSITION_LIMIT: 4095,
    Item.MIN_POSITION_LIMIT: 0,
    Item.SHUTDOWN: 52,  # overheating, electrical shock, overload
    Item.TORQUE_ENABLE: 0,
    Item.LED: 0,
    Item.STATUS_RETURN_LEVEL: 2,
    Item.VELOCITY_I_GAIN: 1920,
    Item.VELOCITY_P_GAIN: 100,
    Item.POSITION_D_GAIN: 0,
    Item.POSITION_I_GAIN: 0,
    Item.POSITION_P_GAIN: 800,
    Item.BUS_WATCHDOG: 0,
}

_COMMON_RANGES: Final[dict[Item, tuple[int, int]]] = {
    Item.ID: (0, 252),
    Item.BAUD_RATE: (0, 7),
    Item.RETURN_DELAY_TIME: (0, 254),
    Item.SECONDARY_ID: (0, 255),
    # Protocol 1.0 is not emulated or driven here; only 2 is accepted.
    Item.PROTOCOL_TYPE: (2, 2),
    Item.HOMING_OFFSET: (-1_044_479, 1_044_479),
    Item.MOVING_THRESHOLD: (0, 1023),
    Item.TEMPERATURE_LIMIT: (0, 100),
    Item.PWM_LIMIT: (0, 885),
    Item.VELOCITY_LIMIT: (0, 1023),
    Item.MAX_POSITION_LIMIT: (0, 4095),
    Item.MIN_POSITION_LIMIT: (0, 4095),
    Item.TORQUE_ENABLE: (0, 1),
    Item.LED: (0, 1),
    Item.STATUS_RETURN_LEVEL: (0, 2),
    Item.VELOCITY_I_GAIN: (0, 16383),
    Item.VELOCITY_P_GAIN: (0, 16383),
    Item.POSITION_D_GAIN: (0, 16383),
    Item.POSITION_I_GAIN: (0, 16383),
    Item.POSITION_P_GAIN: (0, 16383),
    Item.FEEDFORWARD_2ND_GAIN: (0, 16383),
    Item.FEEDFORWARD_1ST_GAIN: (0, 16383),
    # -1 is the tripped state, readable but not writable.
    Item.BUS_WATCHDOG: (0, 127),
    Item.PROFILE_ACCELERATION: (0, 32767),
    Item.PROFILE_VELOCITY: (0, 32767),
}

_ALL_MODES: Final = frozenset(OperatingMode)
_NO_CURRENT_MODES: Final = frozenset(
    {
        OperatingMode.VELOCITY,
        OperatingMode.POSITION,
        OperatingMode.EXTENDED_POSITION,
        OperatingMode.PWM,
    }
)


def _model(
    *,
    name: str,
    model_number: int,
    extra_fields: Mapping[Item, Field],
    defaults: Mapping[Item, int],
    ranges: Mapping[Item, tuple[int, int]],
    operating_modes: frozenset[OperatingMode],
    current_a_per_unit: float | None,
    nominal_voltage_v: float,
    stall_torque_n_m: float,
    stall_current_a: float,
    no_load_speed_rpm: float,
    default_firmware_version: int,
    fast_sync_read_min_firmware: int,
    indirect: tuple[int, int, int, int] = (28, 168, 224, 661),
) -> ModelInfo:
    fields = {**_COMMON_FIELDS, **extra_fields}
    if Item.CURRENT_LIMIT not in fields:
        # The load models report per-mille of maximum torque at 126, not current.
        fields.update(_LOAD_FIELDS)
    return ModelInfo(
        name=name,
        model_number=model_number,
        fields=MappingProxyType(dict(sorted(fields.items(), key=lambda kv: kv[1].address))),
        defaults=MappingProxyType(
            {**_COMMON_DEFAULTS, Item.MODEL_NUMBER: model_number, **defaults}
        ),
        ranges=MappingProxyType({**_COMMON_RANGES, **ranges}),
        operating_modes=operating_modes,
        current_a_per_unit=current_a_per_unit,
        load_fraction_per_unit=None if current_a_per_unit is not None else 0.001,
        nominal_voltage_v=nominal_voltage_v,
        stall_torque_n_m=stall_torque_n_m,
        stall_current_a=stall_current_a,
        no_load_speed_rad_s=no_load_speed_rpm * _RPM_TO_RAD_S,
        default_firmware_version=default_firmware_version,
        supports_fast_sync_read=True,
        fast_sync_read_min_firmware=fast_sync_read_min_firmware,
        indirect_count=indirect[0],
        indirect_address_start=indirect[1],
        indirect_data_start=indirect[2],
        indirect_address_max=indirect[3],
    )


_XL430_W250: Final = _model(
    # https://emanual.robotis.com/docs/en/dxl/x/xl430-w250/
    name="XL430-W250",
    model_number=1060,
    extra_fields=_STARTUP_FIELDS,
    defaults={
        Item.TEMPERATURE_LIMIT: 72,
        Item.MAX_VOLTAGE_LIMIT: 140,
        Item.MIN_VOLTAGE_LIMIT: 60,
        Item.VELOCITY_LIMIT: 265,
        Item.VELOCITY_I_GAIN: 1000,
        Item.POSITION_D_GAIN: 4000,
        Item.POSITION_P_GAIN: 640,
    },
    ranges={Item.MAX_VOLTAGE_LIMIT: (60, 140), Item.MIN_VOLTAGE_LIMIT: (60, 140)},
    operating_modes=_NO_CURRENT_MODES,
    current_a_per_unit=None,
    nominal_voltage_v=11.1,
    stall_torque_n_m=1.4,
    stall_current_a=1.3,
    no_load_speed_rpm=57.0,
    default_firmware_version=46,
    fast_sync_read_min_firmware=45,
)

_XC430_W150: Final = _model(
    # https://emanual.robotis.com/docs/en/dxl/x/xc430-w150/
    name="XC430-W150",
    model_number=1070,
    extra_fields=_STARTUP_FIELDS,
    defaults={
        Item.MOVING_THRESHOLD: 20,
        Item.TEMPERATURE_LIMIT: 80,
        Item.MAX_VOLTAGE_LIMIT: 160,
        Item.MIN_VOLTAGE_LIMIT: 60,
        Item.VELOCITY_LIMIT: 460,
        Item.POSITION_P_GAIN: 460,
    },
    ranges={Item.MAX_VOLTAGE_LIMIT: (60, 160), Item.MIN_VOLTAGE_LIMIT: (60, 160)},
    operating_modes=_NO_CURRENT_MODES,
    current_a_per_unit=None,
    nominal_voltage_v=12.0,
    stall_torque_n_m=1.6,
    stall_current_a=1.4,
    no_load_speed_rpm=106.0,
    default_firmware_version=46,
    fast_sync_read_min_firmware=45,
)

_XM430_W350: Final = _model(
    # https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/
    name="XM430-W350",
    model_number=1020,
    extra_fields=_CURRENT_FIELDS,
    defaults={
        Item.TEMPERATURE_LIMIT: 80,
        Item.MAX_VOLTAGE_LIMIT: 160,
        Item.MIN_VOLTAGE_LIMIT: 95,
        Item.CURRENT_LIMIT: 1193,
        Item.VELOCITY_LIMIT: 200,
    },
    ranges={
        Item.MAX_VOLTAGE_LIMIT: (95, 160),
        Item.MIN_VOLTAGE_LIMIT: (95, 160),
        Item.CURRENT_LIMIT: (0, 1193),
    },
    operating_modes=_ALL_MODES,
    current_a_per_unit=0.00269,
    nominal_voltage_v=12.0,
    stall_torque_n_m=4.1,
    stall_current_a=2.3,
    no_load_speed_rpm=46.0,
    default_firmware_version=46,
    fast_sync_read_min_firmware=45,
)

_XM540_W270: Final = _model(
    # https://emanual.robotis.com/docs/en/dxl/x/xm540-w270/
    name="XM540-W270",
    model_number=1120,
    extra_fields={**_CURRENT_FIELDS, **_STARTUP_FIELDS},
    defaults={
        Item.TEMPERATURE_LIMIT: 80,
        Item.MAX_VOLTAGE_LIMIT: 160,
        Item.MIN_VOLTAGE_LIMIT: 95,
        Item.CURRENT_LIMIT: 2047,
        Item.VELOCITY_LIMIT: 128,
    },
    ranges={
        Item.MAX_VOLTAGE_LIMIT: (95, 160),
        Item.MIN_VOLTAGE_LIMIT: (95, 160),
        Item.CURRENT_LIMIT: (0, 2047),
    },
    operating_modes=_ALL_MODES,
    current_a_per_unit=0.00269,
    nominal_voltage_v=12.0,
    stall_torque_n_m=10.6,
    stall_current_a=4.4,
    no_load_speed_rpm=30.0,
    default_firmware_version=46,
    fast_sync_read_min_firmware=45,
)

_XL330_M288: Final = _model(
    # https://emanual.robotis.com/docs/en/dxl/x/xl330-m288/
    name="XL330-M288",
    model_number=1200,
    extra_fields={**_CURRENT_FIELDS, **_STARTUP_FIELDS, Item.PWM_SLOPE: _rw(62, 1)},
    defaults={
        Item.TEMPERATURE_LIMIT: 70,
        Item.MAX_VOLTAGE_LIMIT: 70,
        Item.MIN_VOLTAGE_LIMIT: 35,
        Item.CURRENT_LIMIT: 1750,
        Item.VELOCITY_LIMIT: 445,
        Item.PWM_SLOPE: 140,
        Item.SHUTDOWN: 53,  # also input voltage
        Item.VELOCITY_I_GAIN: 1600,
        Item.VELOCITY_P_GAIN: 180,
        Item.POSITION_P_GAIN: 400,
    },
    ranges={
        Item.BAUD_RATE: (0, 6),
        Item.MAX_VOLTAGE_LIMIT: (31, 70),
        Item.MIN_VOLTAGE_LIMIT: (31, 70),
        Item.CURRENT_LIMIT: (0, 1750),
        Item.VELOCITY_LIMIT: (0, 2047),
        Item.PWM_SLOPE: (1, 255),
    },
    operating_modes=_ALL_MODES,
    current_a_per_unit=0.001,
    nominal_voltage_v=5.0,
    stall_torque_n_m=0.52,
    stall_current_a=1.47,
    no_load_speed_rpm=103.0,
    default_firmware_version=47,
    fast_sync_read_min_firmware=46,
    # Indirect Address 1–20 at 168–206, Indirect Data 1–20 at 208–227.
    indirect=(20, 168, 208, 227),
)

MODELS: Final[Mapping[int, ModelInfo]] = MappingProxyType(
    {
        model.model_number: model
        for model in (_XL430_W250, _XC430_W150, _XM430_W350, _XM540_W270, _XL330_M288)
    }
)
"""Model number → :class:`ModelInfo` of every model with a shipped control table."""

BAUD_RATES: Final[Mapping[int, int]] = MappingProxyType(
    # Baud Rate (8) index → bits per second (e-manual, X series; X330 stops at index 6).
    {
        0: 9_600,
        1: 57_600,
        2: 115_200,
        3: 1_000_000,
        4: 2_000_000,
        5: 3_000_000,
        6: 4_000_000,
        7: 4_500_000,
    }
)
"""Baud Rate (8) register value → bits per second."""


def baud_rate_index(baud_rate_bps: int) -> int:
    """The Baud Rate (8) register value for a speed in bits per second.

    Raises:
        ValueError: No X-series register value gives that speed (the allowed ones named).
    """
    for index, bps in BAUD_RATES.items():
        if bps == baud_rate_bps:
            return index
    allowed = ", ".join(str(bps) for bps in BAUD_RATES.values())
    raise ValueError(f"no Dynamixel baud rate {baud_rate_bps} bps; allowed: {allowed}")


def model_by_number(model_number: int) -> ModelInfo:
    """The model whose Model Number (0) is ``model_number``.

    Raises:
        UnknownModelError: No shipped control table has that number (the known ones named).
    """
    try:
        return MODELS[model_number]
    except KeyError:
        known = ", ".join(f"{m.name} ({m.model_number})" for m in MODELS.values())
        raise UnknownModelError(
            f"no Dynamixel control table for model number {model_number}; known: {known}"
        ) from None


def model_by_name(name: str) -> ModelInfo:
    """The model called ``name`` (case-insensitive, a trailing ``-T``/``-R`` is ignored).

    Raises:
        UnknownModelError: No shipped control table has that name (the known ones named).
    """
    wanted = name.strip().upper()
    for suffix in ("-T", "-R"):
        if wanted.endswith(suffix) and wanted.count("-") == 2:
            wanted = wanted[: -len(suffix)]
    for model in MODELS.values():
        if model.name == wanted:
            return model
    known = ", ".join(m.name for m in MODELS.values())
    raise UnknownModelError(f"no Dynamixel control table for model {name!r}; known: {known}")
