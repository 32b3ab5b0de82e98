r"""One emulated Dynamixel X-series servo: control-table memory, rules and motor.

The control table is a little-endian ``bytearray`` laid out by the model's
:class:`~herdsman.drivers.dynamixel.control_table.ModelInfo`; the present-state items (position,
velocity, current, PWM, moving, tick, voltage, temperature) are recomputed from the motor
state before every read. The rules a driver relies on (ROBOTIS e-manual, X series):

- EEPROM items (address < 64) are writable only with Torque Enable (64) = 0, otherwise the
  write is refused with an access error; read-only items, undefined addresses inside a
  write and writes that cover only part of an item are refused too (access / data length
  error). A refused write changes nothing (it is all or nothing).
- Values outside an item's range are refused with a data range error; goals beyond their
  limit register (Goal Velocity beyond ±Velocity Limit (44), Goal Current beyond ±Current
  Limit (38), Goal PWM beyond ±PWM Limit (36), Goal Position outside the position limits in
  Position Control Mode) with a data limit error.
- Goals written with torque off are stored; the motor follows them only with torque on.
- Bus Watchdog (98), in 20 ms units: armed (1–127) while torque is on, if no instruction
  reaches the servo for that long it stops (goal velocity, current and PWM become 0, goal
  position becomes the present position, the shaft stops), the item reads −1, and every
  goal write is refused with a data range error until 0 is written to it (a non-zero write
  while tripped is refused too).
- A hardware error (Hardware Error Status (70), see
  :class:`~herdsman.drivers.dynamixel.control_table.HardwareError`) clears Torque Enable when its
  bit is enabled in Shutdown (63), sets the alert bit of every status packet, and refuses
  Torque Enable = 1 (result fail) until REBOOT. The servo detects the errors its limit
  items call for, if Shutdown enables them: Present Temperature above Temperature Limit
  (31) is overheating, Present Input Voltage outside Min/Max Voltage Limit (34/32) an
  input voltage error (checked after every write and at power-on / REBOOT, so a limit
  still violated after REBOOT latches again).
- REBOOT restores every RAM item to its initial value (torque off, watchdog 0, status
  return level 2, goal position = present position, Indirect Address n = Indirect Data
  n), clears hardware errors and the multi-turn count; EEPROM items are kept.
- Indirect Address n (168 + 2n, 2 bytes) names the byte Indirect Data n (224 + n; 208 + n
  on the XL330) reads and writes; a write through Indirect Data is checked by the rules of
  the items it lands on (whole items, ranges, torque, watchdog).
- Present Position (132) is one turn (0–4095) only in Position Control Mode with the
  torque on; with the torque off it is the multi-turn value in every mode, and turning
  the torque on in Position Control Mode brings it back inside one turn.
- CONTROL TABLE BACKUP (0x20, option 1 store / 2 restore, key ``CTRL``) keeps a copy of
  the EEPROM area that survives REBOOT and sets Backup Ready (147).

Wire time (served chains and :class:`~.transports.InProcessSerial` with ``wire_time``): a
status arrives ``10·(request bytes)/baud`` after the request started, plus, per answering
servo in turn, its Return Delay Time (9) and ``10·(status bytes)/baud``. PING at 1 Mbps
with the initial 500 µs return delay: ``10·(10 + 14)/10⁶ + 500 µs``; a SYNC READ of 4 bytes
from N servos: ``10·(14 + N)/10⁶ + N·(500 µs + 10·15/10⁶)``.

What is modelled (e-manual sections of the X-series control-table pages and Protocol 2.0):

=============================================  ===========================================
feature                                        here
=============================================  ===========================================
PING, READ, WRITE, REG_WRITE / ACTION          modelled
SYNC / BULK READ and WRITE, FAST SYNC / BULK   modelled (fast reads from firmware 45/46)
REBOOT, FACTORY RESET 0x01 / 0x02 / 0xFF       modelled; broadcast 0xFF refused (no status)
CLEAR option 1 (multi-turn)                    modelled; result fail while moving
CONTROL TABLE BACKUP store / restore           modelled (EEPROM area only)
Status Return Level (68) 0 / 1 / 2             modelled
EEPROM writes with torque on                   refused like the device (access error)
read-only items, undefined addresses           refused like the device (access error)
part of an item written                        refused like the device (data length)
values outside an item's range                 refused like the device (data range)
goals beyond their limit registers             refused like the device (data limit)
Torque Enable = 1 with a hardware error        refused (result fail)
Bus Watchdog (98) trip, goal writes refused    modelled (the shaft stops at once, profile
                                               items 108 / 112 set to 0)
Shutdown (63) / Hardware Error Status (70)     modelled: overheating, input voltage from
                                               the limits; others by fault injection
Indirect Address / Data, first block           modelled
Indirect Address / Data 29–56 (578–661)        not modelled (refused as out of range)
Present Position one turn / multi-turn         modelled
Homing Offset, Drive Mode direction bit        modelled
Drive Mode profile bit (time-based profile)    not modelled (velocity-based only)
Profile Velocity / Acceleration                modelled as speed and acceleration bounds
PID gains, feed-forward gains, PWM Slope       stored, not used by the motor model
Secondary ID (12), Protocol Type (13)          stored; not answered as an ID, no Protocol 1
LED, Startup Configuration (60)                stored; startup options not applied
Realtime Tick, Moving, Moving Status           modelled (Moving Status: in-position bit,
                                               profile-ongoing bit = moving)
temperature rising with load                   not modelled (constant unless injected)
=============================================  ===========================================

Motor model (output shaft; ``ω`` speed, ``τ_v`` = ``velocity_time_constant_s``, ``τ_p`` =
``position_time_constant_s``, ``τ_s`` stall torque, ``ω₀`` no-load speed, ``J`` inertia,
``b`` viscous damping, ``τ_ext`` external torque; 1 ms sub-steps ``dt`` from the chain)::

    VELOCITY            ω ← ω* + (ω − ω*) e^(−dt/τ_v),  ω* = goal velocity clamped to the limit
    POSITION, EXTENDED, ω* = clamp(e / τ_p, ±v_max), e = goal − present position,
    CURRENT_BASED_POS.  v_max = Profile Velocity if set, else Velocity Limit; then as above
    (Profile Acceleration, when set, bounds |Δω| ≤ a·dt in these modes)
    CURRENT             τ = k_t·i*, clamped to the motor line τ_s(±d_max − ω/ω₀)
    PWM                 τ = τ_s (d* − ω/ω₀)
                        J dω/dt = τ − b ω + τ_ext           (semi-implicit Euler)
    torque off          ω ← ω e^(−dt/τ_v) + dt τ_ext/J      (friction stops the shaft)
    stuck (fault)       ω = 0, the shaft does not turn; the current is the stall current

``k_t = τ_s / i_stall`` and ``d_max`` is PWM Limit / 885. The velocity-loop modes are
kinematic (the first-order lag the reduced-order plant uses too); their current is the torque
their motion needs, ``J·Δω/dt + b ω − τ_ext``, divided by ``k_t``. Position Control Mode
reports 0–4095 and wraps while the torque is on; Extended Position (and every mode with the
torque off) counts turns from the position at power-on, reboot, CLEAR or the last mode
change. Drive Mode bit 0 reverses the direction of every goal and
present value; Homing Offset (20) is added to the present position.

Example::

    >>> from herdsman.drivers.dynamixel.control_table import Item, model_by_name
    >>> servo = EmulatedServo(1, model_by_name("XM430-W350"))
    >>> servo.write(64, b"\x01")  # torque on
    0
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Final

from herdsman.drivers.dynamixel.control_table import (
    BAUD_RATES,
    POSITION_TICKS_PER_TURN,
    Field,
    HardwareError,
    Item,
    ModelInfo,
    OperatingMode,
    baud_rate_index,
)
from herdsman.drivers.dynamixel.protocol import ALERT_BIT, ErrorCode
from herdsman.sim_backend.devices.dynamixel.motor import (
    BUS_WATCHDOG_UNIT_S,
    MotorParameters,
    ServoMotorModel,
)

__all__ = ["BUS_WATCHDOG_UNIT_S", "RETURN_DELAY_UNIT_S", "EmulatedServo", "MotorParameters"]

RETURN_DELAY_UNIT_S: Final = 2e-6
"""Return Delay Time (9) unit: 2 µs."""

_GOAL_ITEMS: Final = (Item.GOAL_PWM, Item.GOAL_CURRENT, Item.GOAL_VELOCITY, Item.GOAL_POSITION)
_POSITION_MODES: Final = frozenset(
    {OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION, OperatingMode.CURRENT_BASED_POSITION}
)
_PRESENT_ITEMS_START: Final = 120  # Realtime Tick: the first item computed by the device
_IN_POSITION_TICKS: Final = 2.0
_PRESENT_LAYOUT: Final = struct.Struct("<HBBhhiiiiHB")
_PRESENT_ITEMS: Final = (
    (Item.REALTIME_TICK, 120, 2),
    (Item.MOVING, 122, 1),
    (Item.MOVING_STATUS, 123, 1),
    (Item.PRESENT_PWM, 124, 2),
    (Item.PRESENT_CURRENT, 126, 2),
    (Item.PRESENT_VELOCITY, 128, 4),
    (Item.PRESENT_POSITION, 132, 4),
    (Item.VELOCITY_TRAJECTORY, 136, 4),
    (Item.POSITION_TRAJECTORY, 140, 4),
    (Item.PRESENT_INPUT_VOLTAGE, 144, 2),
    (Item.PRESENT_TEMPERATURE, 146, 1),
)
_CLEAR_MULTI_TURN: Final = b"\x01\x44\x58\x4c\x22"  # CLEAR option 1 and its fixed key
_BACKUP_KEY: Final = b"CTRL"  # Control Table Backup's fixed key after its option byte
_BACKUP_STORE: Final = 0x01
_BACKUP_RESTORE: Final = 0x02
_EEPROM_END: Final = 64


class EmulatedServo(ServoMotorModel):
    """A Dynamixel servo's control table and motor, driven by instructions and time.

    Instructions arrive through :class:`~herdsman.sim_backend.devices.dynamixel.chain.ServoChain`,
    which calls :meth:`read`, :meth:`write`, :meth:`ping`, :meth:`reboot` … and advances
    time with :meth:`step`. Every method returns a protocol error number (0 = success)
    instead of raising, the way the device answers.

    Args:
        device_id: Initial ID (0–252).
        model: The control table and motor figures.
        motor: Motor parameters (defaults: 50 ms velocity lag).
        firmware_version: Reported firmware; ``None`` is the model's default.
        baud_rate_bps: Initial Baud Rate (8) as a speed (the e-manual default is 57,600;
            emulated chains start at 1 Mbps, the rate most drivers use).
        return_delay_time_s: Initial Return Delay Time (9) in seconds (2 µs steps; the
            e-manual default is 500 µs).
        initial_position_rad: Starting shaft angle.

    Attributes:
        model: The model.
        motor: Motor parameters.
        external_torque_n_m: Torque the load applies to the shaft (acts in current and PWM
            modes and while the torque is off).
        stuck: The shaft is jammed (fault injection): it does not turn.
        last_instruction_s: Time of the last instruction that reached this servo, or
            ``None``; the Bus Watchdog counts from it.
        integrated_steps: Sub-steps integrated one at a time by :meth:`step` since
            construction (the sub-steps :meth:`fast_forward` jumps over are not counted).

    Raises:
        ValueError: An id, baud rate or return delay the device cannot have, or a model
            whose present-state items (120–146) are not where the X series has them.
    """

    def __init__(
        self,
        device_id: int,
        model: ModelInfo,
        *,
        motor: MotorParameters | None = None,
        firmware_version: int | None = None,
        baud_rate_bps: int = 1_000_000,
        return_delay_time_s: float = 500e-6,
        initial_position_rad: float = 0.0,
    ) -> None:
        if not 0 <= device_id <= 252:
            raise ValueError(f"device id must be 0–252, got {device_id}")
        delay_units = round(return_delay_time_s / RETURN_DELAY_UNIT_S)
        if not 0 <= delay_units <= 254:
            raise ValueError(f"return delay must be 0–508 µs, got {return_delay_time_s!r} s")
        self.model = model
        self.motor = motor if motor is not None else MotorParameters()
        self._firmware = (
            model.default_firmware_version if firmware_version is None else firmware_version
        )
        self._fields: Mapping[Item, Field] = model.fields
        # Byte → the field that owns it, to check writes without scanning every field.
        self._owner: list[Field | None] = [None] * model.device_table_size
        for field in model.fields.values():
            for address in range(field.address, field.end):
                self._owner[address] = field
        self._owner[model.backup_ready_address] = Field(
            model.backup_ready_address, 1, False, "R", False
        )
        # Indirect Address n (2 bytes) → its initial value, the address of Indirect Data n.
        self._indirect_defaults: dict[int, int] = {}
        for n in range(model.indirect_count):
            address_field = Field(model.indirect_address_start + 2 * n, 2, False, "RW", False)
            data_address = model.indirect_data_start + n
            self._owner[address_field.address] = self._owner[address_field.address + 1] = (
                address_field
            )
            self._owner[data_address] = Field(data_address, 1, False, "RW", False)
            self._indirect_defaults[address_field.address] = data_address
        self._backup: bytes | None = None
        for item, address, size in _PRESENT_ITEMS:
            field = model.field(item)
            if (field.address, field.size) != (address, size):
                raise ValueError(f"{model.name}: {item.name} is not at {address} ({size} bytes)")
        self._memory = bytearray(model.device_table_size)
        self._item_of: dict[int, Item] = {}
        for item, field in model.fields.items():
            self._item_of.setdefault(field.address, item)
        self._inertia_kg_m2 = (
            self.motor.inertia_kg_m2
            if self.motor.inertia_kg_m2 is not None
            else self.motor.mechanical_time_constant_s
            * model.stall_torque_n_m
            / model.no_load_speed_rad_s
        )
        self.external_torque_n_m = 0.0
        self.stuck = False
        self.last_instruction_s: float | None = None
        self.integrated_steps = 0
        self._angle_rad = float(initial_position_rad)
        self._velocity_rad_s = 0.0
        self._torque_n_m = 0.0
        self._duty = 0.0
        self._commanded_velocity_rad_s = 0.0
        self._time_s = 0.0
        self._boot_s = 0.0
        self._silent_until_s = -math.inf
        self._origin_ticks = 0
        self._registered: tuple[int, bytes] | None = None
        self._temperature_c = self.motor.temperature_c
        self._factory_defaults(keep_id=False, keep_baud=False)
        self._set(Item.ID, device_id)
        self._set(Item.BAUD_RATE, baud_rate_index(baud_rate_bps))
        self._set(Item.RETURN_DELAY_TIME, delay_units)
        self._power_on(0.0)

    # --- identity and state --------------------------------------------------------------

    @property
    def device_id(self) -> int:
        """Present ID (7); it changes when an ID write succeeds."""
        return self._memory[7]

    @property
    def firmware_version(self) -> int:
        """Reported firmware version (6)."""
        return self._firmware

    @property
    def baud_rate_bps(self) -> int:
        """Speed set by Baud Rate (8)."""
        return BAUD_RATES.get(self._memory[8], 0)

    @property
    def return_delay_s(self) -> float:
        """Return Delay Time (9) in seconds."""
        return self._memory[9] * RETURN_DELAY_UNIT_S

    @property
    def status_return_level(self) -> int:
        """Status Return Level (68): 0 ping only, 1 ping and reads, 2 all."""
        return self._memory[68]

    @property
    def torque_enabled(self) -> bool:
        """Torque Enable (64)."""
        return self._memory[64] == 1

    @property
    def hardware_error(self) -> int:
        """Hardware Error Status (70) bits."""
        return self._memory[70]

    @property
    def operating_mode(self) -> int:
        """Operating Mode (11) value."""
        return self._memory[11]

    @property
    def watchdog_tripped(self) -> bool:
        """Whether the Bus Watchdog has tripped (the item reads −1)."""
        return self._get(Item.BUS_WATCHDOG) < 0

    @property
    def shaft_position_rad(self) -> float:
        """Physical output-shaft angle (continuous; direction and offsets not applied)."""
        return self._angle_rad

    @property
    def shaft_velocity_rad_s(self) -> float:
        """Physical output-shaft speed."""
        return self._velocity_rad_s

    @property
    def shaft_torque_n_m(self) -> float:
        """Torque the motor applies to the shaft."""
        return self._torque_n_m

    @property
    def time_s(self) -> float:
        """The servo's clock (moved by :meth:`step`)."""
        return self._time_s

    def is_silent(self, now_s: float) -> bool:
        """Whether the servo is still rebooting at ``now_s`` (it hears nothing then)."""
        return now_s < self._silent_until_s

    def value(self, item: Item) -> int:
        """The decoded value of ``item``, present-state items recomputed first.

        Raises:
            KeyError: The model has no such item.
        """
        field = self.model.field(item)
        if field.address >= _PRESENT_ITEMS_START:
            self._refresh_present()
        return field.decode(self._memory, field.address)

    def set_value(self, item: Item, value: int) -> None:
        """Store a value directly, bypassing every rule (to set up a test or a fault).

        Raises:
            KeyError: The model has no such item.
        """
        self._set(item, value)

    def status_error(self, error: int) -> int:
        """The error byte of a status packet: ``error`` with the alert bit when faulted."""
        return error | ALERT_BIT if self._memory[70] else error

    def start_clock(self, now_s: float) -> None:
        """Set the servo's clock without integrating (the chain does this on its first time)."""
        self._time_s = now_s
        self._boot_s = now_s

    def set_shaft_state(self, *, position_rad: float, velocity_rad_s: float = 0.0) -> None:
        """Move the shaft (for a plant that drives the servo's motion itself)."""
        self._angle_rad = float(position_rad)
        self._velocity_rad_s = float(velocity_rad_s)

    # --- instructions --------------------------------------------------------------------

    def note_instruction(self, now_s: float) -> None:
        """Record that an instruction reached the servo (feeds the Bus Watchdog).

        Call :meth:`check_watchdog` first, so a watchdog that expired before this
        instruction trips.
        """
        self.last_instruction_s = now_s

    def ping(self) -> bytes:
        """PING reply parameters: model number (little-endian) and firmware version."""
        return self.model.model_number.to_bytes(2, "little") + bytes((self._firmware,))

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """READ: ``(error, data)``; data is empty unless the error is 0.

        Any span inside the table may be read, gaps included (they read 0).
        """
        if length <= 0:
            return ErrorCode.DATA_LENGTH, b""
        end = address + length
        if address < 0 or end > len(self._memory):
            return ErrorCode.ACCESS, b""
        mapped = {a: self._indirect_target(a) for a in self._indirect_data_in(address, end)}
        if end > _PRESENT_ITEMS_START or any(
            _PRESENT_ITEMS_START <= target < self.model.table_size for target in mapped.values()
        ):
            self._refresh_present()
        data = bytearray(self._memory[address:end])
        # Indirect Data n reads the byte Indirect Address n names (e-manual, Indirect Address).
        for source, target in mapped.items():
            data[source - address] = self._memory[target]
        return ErrorCode.NONE, bytes(data)

    def check_write(self, address: int, data: bytes) -> int:
        """The error a WRITE of ``data`` at ``address`` would get (0 if it would succeed)."""
        return self._plan_write(address, data)[0]

    def _plan_write(self, address: int, data: bytes) -> tuple[int, list[tuple[int, bytes]]]:
        """The error of a WRITE and, if none, the direct writes it makes, in order.

        Bytes written to Indirect Data go to the address their Indirect Address names;
        consecutive targets form one write, which must obey every rule of a direct write.
        """
        if not data:
            return ErrorCode.DATA_LENGTH, []
        end = address + len(data)
        if address < 0 or end > len(self._memory):
            return ErrorCode.ACCESS, []
        indirect = set(self._indirect_data_in(address, end))
        runs: list[tuple[int, bytearray]] = []
        for offset, byte in enumerate(data):
            source = address + offset
            target = self._indirect_target(source) if source in indirect else source
            if runs and runs[-1][0] + len(runs[-1][1]) == target:
                runs[-1][1].append(byte)
            else:
                runs.append((target, bytearray((byte,))))
        plan = [(start, bytes(run)) for start, run in runs]
        for start, run in plan:
            error = self._check_direct_write(start, run)
            if error:
                return error, []
        return ErrorCode.NONE, plan

    def _indirect_data_in(self, address: int, end: int) -> range:
        """The Indirect Data addresses inside ``[address, end)``."""
        first = self.model.indirect_data_start
        last = first + self.model.indirect_count
        return range(max(address, first), min(end, last))

    def _indirect_target(self, data_address: int) -> int:
        """The address Indirect Data at ``data_address`` stands for."""
        n = data_address - self.model.indirect_data_start
        start = self.model.indirect_address_start + 2 * n
        return int.from_bytes(self._memory[start : start + 2], "little")

    def _check_direct_write(self, address: int, data: bytes) -> int:
        """The error of a write that goes to ``address`` itself (no indirection)."""
        end = address + len(data)
        if address < 0 or end > len(self._memory):
            return ErrorCode.ACCESS
        fields: list[Field] = []
        index = address
        while index < end:
            field = self._owner[index]
            if field is None or field.access != "RW":
                return ErrorCode.ACCESS
            if field.address < address or field.end > end:
                return ErrorCode.DATA_LENGTH
            fields.append(field)
            index = field.end
        if self.torque_enabled and any(field.eeprom for field in fields):
            return ErrorCode.ACCESS
        for field in fields:
            value = field.decode(data, field.address - address)
            error: int
            if field.address in self._indirect_defaults:
                # Indirect Address: the RAM area up to the last indirect data address.
                top = min(self.model.indirect_address_max, len(self._memory) - 1)
                error = ErrorCode.NONE if 64 <= value <= top else ErrorCode.DATA_RANGE
            elif field.address in self._item_of:
                error = self._check_value(self._item_at(field), value)
            else:
                error = ErrorCode.NONE  # Indirect Data standing for itself
            if error:
                return error
        return ErrorCode.NONE

    def write(self, address: int, data: bytes) -> int:
        """WRITE: store ``data`` at ``address`` if every rule allows it; the error number."""
        error, plan = self._plan_write(address, data)
        if error:
            return error
        for start, run in plan:
            self._apply_write(start, run)
        self._detect_limit_errors()
        return ErrorCode.NONE

    def reg_write(self, address: int, data: bytes) -> int:
        """REG_WRITE: check and hold a write until ACTION; the error number."""
        error = self.check_write(address, data)
        if error:
            return error
        self._registered = (address, bytes(data))
        self._memory[69] = 1
        return ErrorCode.NONE

    def action(self) -> int:
        """ACTION: apply the registered write (instruction error if there is none)."""
        if self._registered is None:
            return ErrorCode.INSTRUCTION
        address, data = self._registered
        self._registered = None
        self._memory[69] = 0
        return self.write(address, data)

    def reboot(self, *, now_s: float) -> int:
        """REBOOT: RAM to initial values, hardware errors cleared, silent for ``reboot_s``."""
        self._power_on(now_s)
        self._silent_until_s = now_s + self.motor.reboot_s
        return ErrorCode.NONE

    def factory_reset(self, option: int, *, now_s: float) -> int:
        """FACTORY_RESET: 0xFF everything, 0x01 all but ID, 0x02 all but ID and baud rate."""
        if option not in (0x01, 0x02, 0xFF):
            return ErrorCode.DATA_RANGE
        if self.torque_enabled:
            return ErrorCode.ACCESS
        self._factory_defaults(keep_id=option in (0x01, 0x02), keep_baud=option == 0x02)
        return self.reboot(now_s=now_s)

    def clear(self, parameters: bytes) -> int:
        """CLEAR option 1: restart the multi-turn count (result fail while moving)."""
        if parameters != _CLEAR_MULTI_TURN:
            return ErrorCode.DATA_RANGE
        if abs(self._velocity_rad_s) > self.model.velocity_rad_s_per_unit:
            return ErrorCode.RESULT_FAIL
        self._reset_origin()
        return ErrorCode.NONE

    def backup(self, parameters: bytes) -> int:
        """CONTROL TABLE BACKUP (0x20): option 1 stores, option 2 restores, key ``CTRL``.

        The stored copy is the EEPROM area (0–63); it survives REBOOT and FACTORY RESET and
        sets Backup Ready (147) to 1. Refused with an access error while the torque is on
        (the EEPROM is write-protected then), result fail when restoring without a backup.
        """
        if len(parameters) != 5 or parameters[1:] != _BACKUP_KEY:
            return ErrorCode.DATA_RANGE
        if parameters[0] not in (_BACKUP_STORE, _BACKUP_RESTORE):
            return ErrorCode.DATA_RANGE
        if self.torque_enabled:
            return ErrorCode.ACCESS
        if parameters[0] == _BACKUP_STORE:
            self._backup = bytes(self._memory[:_EEPROM_END])
            self._memory[self.model.backup_ready_address] = 1
            return ErrorCode.NONE
        if self._backup is None:
            return ErrorCode.RESULT_FAIL
        for field in self.model.fields.values():
            if field.eeprom and field.access == "RW":
                self._apply_write(field.address, self._backup[field.address : field.end])
        return ErrorCode.NONE

    def inject_hardware_error(self, bits: int) -> None:
        """Raise hardware error ``bits``; torque goes off if Shutdown (63) enables one of them."""
        self._memory[70] |= bits & 0xFF
        if bits & HardwareError.OVERHEATING:
            limit_c = float(self._get(Item.TEMPERATURE_LIMIT) + 1)
            self._temperature_c = max(self._temperature_c, limit_c)
        if bits & self._memory[63]:
            self._memory[64] = 0

    # --- time ----------------------------------------------------------------------------

    def check_watchdog(self, now_s: float) -> bool:
        """Trip the Bus Watchdog if it expired by ``now_s``; whether it is tripped now."""
        limit = self._get(Item.BUS_WATCHDOG)
        if limit < 0:
            return True
        if (
            limit > 0
            and self.torque_enabled
            and self.last_instruction_s is not None
            and now_s - self.last_instruction_s >= limit * BUS_WATCHDOG_UNIT_S
        ):
            self._trip_watchdog()
            return True
        return False

    # --- internals: memory ---------------------------------------------------------------

    def _get(self, item: Item) -> int:
        field = self._fields[item]
        return field.decode(self._memory, field.address)

    def _set(self, item: Item, value: int) -> None:
        field = self.model.field(item)
        self._memory[field.address : field.end] = field.encode(int(value))

    def _item_at(self, field: Field) -> Item:
        return self._item_of[field.address]

    def _factory_defaults(self, *, keep_id: bool, keep_baud: bool) -> None:
        device_id, baud = self._memory[7], self._memory[8]
        self._memory[:] = bytes(len(self._memory))
        for item, value in self.model.defaults.items():
            if item in self._fields:
                self._set(item, value)
        self._set(Item.FIRMWARE_VERSION, self._firmware)
        if keep_id:
            self._memory[7] = device_id
        if keep_baud:
            self._memory[8] = baud

    def _power_on(self, now_s: float) -> None:
        """Power-on / REBOOT: RAM items to their initial values, errors and turns cleared."""
        ram_start = 64
        self._memory[ram_start:] = bytes(len(self._memory) - ram_start)
        for item, value in self.model.defaults.items():
            field = self._fields.get(item)
            if field is not None and field.address >= ram_start:
                self._set(item, value)
        self._registered = None
        self._torque_n_m = self._duty = 0.0
        self._commanded_velocity_rad_s = 0.0
        self._temperature_c = self.motor.temperature_c
        self._boot_s = now_s
        self.last_instruction_s = None
        for address, value in self._indirect_defaults.items():
            self._memory[address : address + 2] = value.to_bytes(2, "little")
        self._memory[self.model.backup_ready_address] = int(self._backup is not None)
        self._reset_origin()
        self._set(Item.GOAL_POSITION, self._present_position_register())
        self._detect_limit_errors()

    def _detect_limit_errors(self) -> None:
        """Latch the hardware errors the limit items and the present state call for.

        Present Temperature above Temperature Limit (31) is an overheating error, Present
        Input Voltage outside Min/Max Voltage Limit (34/32) an input voltage error; a servo
        detects only the errors Shutdown (63) enables (e-manual, Shutdown).
        """
        detected = 0
        if round(self._temperature_c) > self._get(Item.TEMPERATURE_LIMIT):
            detected |= HardwareError.OVERHEATING
        volts = self.motor.input_voltage_v or self.model.nominal_voltage_v
        units = round(volts / self.model.voltage_v_per_unit)
        if not self._get(Item.MIN_VOLTAGE_LIMIT) <= units <= self._get(Item.MAX_VOLTAGE_LIMIT):
            detected |= HardwareError.INPUT_VOLTAGE
        detected &= self._memory[63]
        if detected & ~self._memory[70]:
            self.inject_hardware_error(detected)

    def _reset_origin(self) -> None:
        raw = self._direction() * self._angle_rad / self.model.position_rad_per_tick
        self._origin_ticks = POSITION_TICKS_PER_TURN * math.floor(raw / POSITION_TICKS_PER_TURN)

    def _direction(self) -> int:
        return -1 if self._memory[10] & 0x01 else 1

    def _present_position_ticks(self) -> float:
        raw = self._direction() * self._angle_rad / self.model.position_rad_per_tick
        ticks = raw - self._origin_ticks + self._get(Item.HOMING_OFFSET)
        if self._single_turn():
            return ticks % POSITION_TICKS_PER_TURN
        return ticks

    def _present_position_register(self) -> int:
        ticks = round(self._present_position_ticks())
        if self._single_turn():
            return ticks % POSITION_TICKS_PER_TURN
        return ticks

    def _single_turn(self) -> bool:
        """Present Position is one turn (0–4095) only in Position Control Mode, torque on.

        With the torque off it is the multi-turn value in every mode (e-manual, Present
        Position (132)).
        """
        return self._memory[11] == OperatingMode.POSITION and self._memory[64] == 1

    def _refresh_present(self) -> None:
        """Recompute the present-state items (120–146) from the motor, in one pack."""
        model = self.model
        direction = self._direction()
        elapsed_ms = (self._time_s - self._boot_s) * 1000.0
        velocity_units = round(direction * self._velocity_rad_s / model.velocity_rad_s_per_unit)
        if model.current_a_per_unit is not None:
            current_a = self._torque_n_m / model.torque_n_m_per_a
            effort = direction * current_a / model.current_a_per_unit
        else:
            fraction = model.load_fraction_per_unit or 0.001
            effort = direction * self._torque_n_m / model.stall_torque_n_m / fraction
        memory = self._memory
        position = self._present_position_ticks()
        goal_position = int.from_bytes(memory[116:120], "little", signed=True)
        moving = abs(velocity_units) > int.from_bytes(memory[24:28], "little")
        in_position = (
            memory[11] in _POSITION_MODES and abs(goal_position - position) <= _IN_POSITION_TICKS
        )
        voltage = self.motor.input_voltage_v or model.nominal_voltage_v
        trajectory = direction * self._commanded_velocity_rad_s / model.velocity_rad_s_per_unit
        _PRESENT_LAYOUT.pack_into(
            memory,
            _PRESENT_ITEMS_START,
            int(elapsed_ms) % 32768,
            int(moving),
            int(in_position) | (int(moving) << 1),
            _clamp16(round(direction * self._duty / model.pwm_fraction_per_unit)),
            _clamp16(round(effort)),
            _clamp32(velocity_units),
            _clamp32(self._present_position_register()),
            _clamp32(round(trajectory)),
            goal_position,
            min(0xFFFF, max(0, round(voltage / model.voltage_v_per_unit))),
            min(0xFF, max(0, round(self._temperature_c))),
        )

    def _check_value(self, item: Item, value: int) -> int:
        bounds = self.model.ranges.get(item)
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            return ErrorCode.DATA_RANGE
        if item == Item.OPERATING_MODE and value not in self.model.operating_modes:
            return ErrorCode.DATA_RANGE
        if item == Item.TORQUE_ENABLE and value == 1 and self._memory[70]:
            return ErrorCode.RESULT_FAIL
        if item == Item.BUS_WATCHDOG and value != 0 and self.watchdog_tripped:
            return ErrorCode.DATA_RANGE
        if item in _GOAL_ITEMS:
            if self.watchdog_tripped:
                return ErrorCode.DATA_RANGE
            return self._check_goal(item, value)
        return ErrorCode.NONE

    def _check_goal(self, item: Item, value: int) -> int:
        if item == Item.GOAL_VELOCITY:
            limit = self._get(Item.VELOCITY_LIMIT)
        elif item == Item.GOAL_CURRENT:
            limit = self._get(Item.CURRENT_LIMIT)
        elif item == Item.GOAL_PWM:
            limit = self._get(Item.PWM_LIMIT)
        elif self.operating_mode == OperatingMode.POSITION:
            low, high = self._get(Item.MIN_POSITION_LIMIT), self._get(Item.MAX_POSITION_LIMIT)
            return ErrorCode.NONE if low <= value <= high else ErrorCode.DATA_LIMIT
        else:
            bound = self.model.extended_position_limit_ticks
            return ErrorCode.NONE if -bound <= value <= bound else ErrorCode.DATA_RANGE
        return ErrorCode.NONE if -limit <= value <= limit else ErrorCode.DATA_LIMIT

    def _apply_write(self, address: int, data: bytes) -> None:
        end = address + len(data)
        mode_before = self.operating_mode
        drive_before = self._memory[10]
        torque_before = self._memory[64]
        self._memory[address:end] = data
        if (
            address <= 64 < end
            and torque_before == 0
            and self._memory[64] == 1
            and self.operating_mode == OperatingMode.POSITION
        ):
            # Torque on in Position Control Mode brings Present Position back inside one turn.
            self._reset_origin()
        if address <= 11 < end and self.operating_mode != mode_before:
            self._reset_origin()
        if address <= 10 < end and self._memory[10] != drive_before:
            self._reset_origin()

    def _trip_watchdog(self) -> None:
        self._set(Item.BUS_WATCHDOG, -1)
        # The e-manual's Bus Watchdog example: the servo stops with Profile Acceleration
        # (108) and Profile Velocity (112) applied as 0, and they read 0 afterwards.
        for item in (
            Item.GOAL_PWM,
            Item.GOAL_CURRENT,
            Item.GOAL_VELOCITY,
            Item.PROFILE_ACCELERATION,
            Item.PROFILE_VELOCITY,
        ):
            if item in self._fields:
                self._set(item, 0)
        self._velocity_rad_s = 0.0
        self._commanded_velocity_rad_s = 0.0
        self._set(Item.GOAL_POSITION, self._present_position_register())


def _clamp16(value: int) -> int:
    return max(-0x8000, min(0x7FFF, value))


def _clamp32(value: int) -> int:
    return max(-0x8000_0000, min(0x7FFF_FFFF, value))
