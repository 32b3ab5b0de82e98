"""One emulated Modbus motor drive: registers per its map, motors, watchdog and faults.

The drive follows its register map (:class:`herdsman.drivers.modbus.register_map.DriveMap`, e.g.
the ZLAC8015D's) the way the real one behaves as far as a driver can tell:

- The operating mode register powers up as 0 (no mode); writing a mode the map names
  selects it. The control word takes the map's sequences: enable, disable (the motors
  freewheel to a stop), fault reset, emergency stop. Other values are refused with
  exception 3 (illegal data value), as are targets outside the register's range.
- Targets written while disabled are stored; the motors follow them only while enabled.
- A fault (:meth:`EmulatedDrive.inject_fault`) sets its bit in the axis's fault register
  and disables the drive. A fault reset clears it unless the condition persists.
- Communication-loss watchdog: with a non-zero timeout, if no frame reaches the drive for
  that long (emulated time) while it is enabled, it stops itself: disabled, targets zero.
- A restart (:meth:`EmulatedDrive.restart`) resets every register to its power-on value:
  no mode, disabled, watchdog off, targets zero, encoder counts zero.

Motor model, per axis (``τ`` = the robot type's motor time constant, ``ω*`` the target
while enabled in velocity mode, 0 otherwise — a freewheeling hub motor coasts down with the
same lag), integrated exactly over each step ``dt``::

    ω ← ω* + (ω − ω*) e^(−dt/τ)
    θ ← θ + ω* dt + (ω − ω*) τ (1 − e^(−dt/τ))

which is the reduced-order plant's first-order velocity lag (and the Dynamixel emulator's),
so a team drives alike on both.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from herdsman.drivers.modbus.register_map import DriveMap, Register, decode_value, encode_value

__all__ = ["AxisMotor", "EmulatedDrive", "Injection"]


@dataclass
class AxisMotor:
    """One motor of a drive (output shaft).

    Attributes:
        time_constant_s: First-order lag of the velocity loop.
        velocity_rad_s: Shaft speed.
        position_rad: Shaft angle (multi-turn).
    """

    time_constant_s: float
    velocity_rad_s: float = 0.0
    position_rad: float = 0.0

    def step(self, target_rad_s: float, dt_s: float) -> None:
        """Advance ``dt_s`` towards ``target_rad_s`` (exact first-order lag)."""
        if dt_s <= 0:
            return
        decay = math.exp(-dt_s / self.time_constant_s)
        error = self.velocity_rad_s - target_rad_s
        self.position_rad += target_rad_s * dt_s + error * self.time_constant_s * (1 - decay)
        self.velocity_rad_s = target_rad_s + error * decay


@dataclass
class Injection:
    """Faults of the link to one drive (set by tests; read by the server).

    Attributes:
        silent: The drive answers nothing (a dead drive or a cut wire: a real timeout).
        delay_s: Wall-clock delay before every answer (longer than the timeout: timeouts).
        register_exceptions: Address → Modbus exception code answered to any request that
            touches it.
    """

    silent: bool = False
    delay_s: float = 0.0
    register_exceptions: dict[int, int] = field(default_factory=dict)


class EmulatedDrive:
    """A Modbus drive's registers and motors, driven by requests and time.

    Thread-safe: the Modbus server thread calls :meth:`read` / :meth:`write`, the plant's
    time source calls :meth:`advance`.

    Args:
        unit_id: Its Modbus unit id.
        drive_map: Its register map.
        time_constants_s: Velocity lag of each axis's motor (one per axis of the map).

    Attributes:
        unit_id: Unit id.
        drive_map: Register map.
        motors: One per axis.
        injection: Link faults.
        fault_persists: A fault reset does not clear the fault (its cause is still there).
        watchdog_trips: Times the communication-loss watchdog stopped the drive.
        restarts: Times the drive restarted.
        requests: Requests that reached it.
    """

    def __init__(
        self, unit_id: int, drive_map: DriveMap, time_constants_s: Sequence[float]
    ) -> None:
        if len(time_constants_s) != drive_map.axes:
            raise ValueError(f"{drive_map.name} has {drive_map.axes} axes")
        self.unit_id = unit_id
        self.drive_map = drive_map
        self.motors = [AxisMotor(time_constant_s=float(tau)) for tau in time_constants_s]
        self.injection = Injection()
        self.fault_persists = False
        self.watchdog_trips = 0
        self.restarts = 0
        self.requests = 0
        self.lock = threading.RLock()
        self._time_s = 0.0
        self._last_comm_s = 0.0
        self._power_on()
        self._control_values = {
            "enable": {step.value for step in drive_map.enable},
            "disable": {step.value for step in drive_map.disable},
            "fault_reset": {step.value for step in drive_map.fault_reset},
            "emergency_stop": {step.value for step in drive_map.emergency_stop},
        }

    def _power_on(self) -> None:
        axes = self.drive_map.axes
        self.mode = 0
        self.control = 0
        self.enabled = False
        self.comm_timeout_raw = 0
        self.targets_raw = [0] * axes
        self.fault_codes = [0] * axes
        # The encoder counts from zero at power-on.
        self._count_offset_rad = [motor.position_rad for motor in self.motors]

    # -- registers ----------------------------------------------------------------------

    def layout(self) -> list[tuple[Register, int]]:
        """Every (register, axis) the drive implements (axis 0 for unit-wide registers)."""
        items = []
        for register in self.drive_map.registers.values():
            for axis in range(self.drive_map.axes if register.per_axis else 1):
                items.append((register, axis))
        return items

    def read(self, address: int, count: int) -> list[int] | int:
        """Registers ``address … address + count − 1``, or a Modbus exception code."""
        with self.lock:
            self._heard()
            code = self._injected(address, count)
            if code:
                return code
            words = self._words()
            if any(a not in words for a in range(address, address + count)):
                return 2
            return [words[a] for a in range(address, address + count)]

    def write(self, address: int, values: Sequence[int]) -> int:
        """Write registers; 0 on success or a Modbus exception code (nothing changes then)."""
        with self.lock:
            self._heard()
            code = self._injected(address, len(values))
            if code:
                return code
            layout = {
                register.address(axis) + k: (register, axis, k)
                for register, axis in self.layout()
                for k in range(register.words)
            }
            changes: list[tuple[Register, int, int]] = []
            offset = 0
            while offset < len(values):
                item = layout.get(address + offset)
                if item is None or item[2] != 0:
                    return 2
                register, axis, _ = item
                words = list(values[offset : offset + register.words])
                if len(words) != register.words:
                    return 2  # half of a 32-bit value
                value = decode_value(words, register.kind, self.drive_map.word_order)
                refused = self._check(register, value)
                if refused:
                    return refused
                changes.append((register, axis, value))
                offset += register.words
            for register, axis, value in changes:
                self._apply(register, axis, value)
            return 0

    def _heard(self) -> None:
        self.requests += 1
        self._check_watchdog(self._time_s)
        self._last_comm_s = self._time_s

    def _injected(self, address: int, count: int) -> int:
        for target, code in self.injection.register_exceptions.items():
            if address <= target < address + count:
                return code
        return 0

    def _words(self) -> dict[int, int]:
        drive_map = self.drive_map
        words: dict[int, int] = {}
        for register, axis in self.layout():
            raw = self._value(register, axis)
            raw = max(register.raw_min, min(register.raw_max, raw))
            encoded = encode_value(raw, register.kind, drive_map.word_order)
            for k, word in enumerate(encoded):
                words[register.address(axis) + k] = word
        return words

    def _value(self, register: Register, axis: int) -> int:
        drive_map = self.drive_map
        name = register.name
        if register is drive_map.mode_register:
            return self.mode
        if register is drive_map.watchdog:
            return self.comm_timeout_raw
        if register is drive_map.fault_register:
            return self.fault_codes[axis]
        if name == "actual_position":
            angle = self.motors[axis].position_rad - self._count_offset_rad[axis]
            raw = round(angle / register.si_per_raw)
            bits = 16 * register.words
            # The counter wraps like the drive's.
            raw = (raw + (1 << (bits - 1))) % (1 << bits) - (1 << (bits - 1))
            return raw
        if name == "actual_velocity":
            return round(self.motors[axis].velocity_rad_s / register.si_per_raw)
        if any(mode.target is register for mode in drive_map.modes.values()):
            return self.targets_raw[axis]
        if {step.register.name for step in drive_map.enable} == {name}:
            return self.control
        return 0

    def _check(self, register: Register, value: int) -> int:
        drive_map = self.drive_map
        writable = {drive_map.mode_register.name}
        writable |= {step.register.name for step in drive_map.enable + drive_map.disable}
        writable |= {mode.target.name for mode in drive_map.modes.values()}
        if drive_map.watchdog is not None:
            writable.add(drive_map.watchdog.name)
        if register.name not in writable:
            return 2  # read-only: the drive answers illegal data address
        if not register.raw_min <= value <= register.raw_max:
            return 3
        if register is drive_map.mode_register:
            allowed = {mode.value for mode in drive_map.modes.values()} | drive_map.probe_values
            return 0 if value in allowed else 3
        if register.name in {step.register.name for step in drive_map.enable}:
            known = set().union(*self._control_values.values())
            return 0 if value in known else 3
        return 0

    def _apply(self, register: Register, axis: int, value: int) -> None:
        drive_map = self.drive_map
        if register is drive_map.mode_register:
            self.mode = value
        elif drive_map.watchdog is not None and register is drive_map.watchdog:
            self.comm_timeout_raw = value
        elif register.name in {step.register.name for step in drive_map.enable}:
            self.control = value
            if value in self._control_values["fault_reset"]:
                if not self.fault_persists:
                    self.fault_codes = [0] * drive_map.axes
            elif value in self._control_values["enable"]:
                self.enabled = not any(self.fault_codes)
            else:  # disable, emergency stop
                self.enabled = False
        else:
            self.targets_raw[axis] = value

    # -- time ---------------------------------------------------------------------------

    def advance(self, until_s: float) -> None:
        """Integrate the motors to ``until_s``, tripping the watchdog on the way if due."""
        with self.lock:
            trip_s = self._trip_time_s()
            if trip_s is not None and self._time_s < trip_s <= until_s:
                self._step(trip_s)
                self._check_watchdog(trip_s)
            self._step(until_s)

    def _trip_time_s(self) -> float | None:
        if not self.enabled or self.comm_timeout_raw == 0 or self.drive_map.watchdog is None:
            return None
        return self._last_comm_s + self.comm_timeout_raw * self.drive_map.watchdog_unit_s

    def _check_watchdog(self, now_s: float) -> None:
        trip_s = self._trip_time_s()
        if trip_s is not None and now_s >= trip_s:
            self.enabled = False
            self.control = 0
            self.targets_raw = [0] * self.drive_map.axes
            self.watchdog_trips += 1

    def _step(self, until_s: float) -> None:
        dt_s = until_s - self._time_s
        if dt_s <= 0:
            return
        for axis, motor in enumerate(self.motors):
            motor.step(self._target_rad_s(axis), dt_s)
        self._time_s = until_s

    def _target_rad_s(self, axis: int) -> float:
        velocity = self.drive_map.modes.get("velocity")
        if not self.enabled or velocity is None or self.mode != velocity.value:
            return 0.0
        return self.targets_raw[axis] * velocity.target.si_per_raw

    # -- fault injection ----------------------------------------------------------------

    def inject_fault(self, axis: int, name: str) -> None:
        """Raise the map's fault ``name`` on ``axis``: its bit is set, the drive disables.

        Raises:
            KeyError: the map has no such fault.
        """
        bit = self.drive_map.fault_bit(name)
        with self.lock:
            self.fault_codes[axis] |= bit
            self.enabled = False

    def restart(self) -> None:
        """The drive restarts (power dip): every register back to its power-on value."""
        with self.lock:
            self._power_on()
            self.restarts += 1

    @property
    def comm_timeout_s(self) -> float:
        """The communication-loss timeout now set, in s (0 = off)."""
        return self.comm_timeout_raw * self.drive_map.watchdog_unit_s
