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
  no mode, disabled, watchdog off, targets zero, encoder counts zero, ramp times back to the
  map's defaults.
- Writes: a register the map marks ``access = "ro"`` (or, without ``access``, one with no
  role a master writes) is refused with exception 2 (illegal data address), as the
  ZLAC8015D does for its status objects; a value outside the register's ``min..max`` with
  exception 3; a write that starts or ends inside a 32-bit value (half of it) with
  exception 2 and changes nothing. A multi-register write is all or nothing.
- Acceleration / deceleration times (``accel_time`` / ``decel_time``, per axis, ms from 0 to
  3000 rpm, ZLAC8015D manual 2080h–2083h): while enabled in velocity mode the speed
  reference ramps towards the target at ``3000 rpm / time`` (the acceleration time when the
  speed's magnitude grows, the deceleration time when it shrinks; 0 = a step), and the motor
  lags the ramped reference. A disabled drive lets its motors coast (no ramp).
- Bus voltage, motor and driver temperatures (read-only): a steady 24.00 V bus (the usual
  AGV battery); temperatures rise from 25 °C ambient with a 600 s thermal lag towards
  ``25 + 15·|ω|/ω_max`` °C (ω_max = the velocity target's range). An injected over-voltage,
  under-voltage or motor over-temperature fault reads as 60 V, 16 V or 95 °C, so the
  measurement agrees with the fault code.

Motor model, per axis (``τ`` = the robot type's motor time constant, ``ω*`` the target
while enabled in velocity mode, 0 otherwise — a freewheeling hub motor coasts down with the
same lag), integrated exactly over each step ``dt``::

    ω ← ω* + (ω − ω*) e^(−dt/τ)
    θ ← θ + ω* dt + (ω − ω*) τ (1 − e^(−dt/τ))

which is the reduced-order plant's first-order velocity lag (and the Dynamixel emulator's),
so a team drives alike on both. While the reference ramps, ``ω*`` over a step is the ramp's
mean over that step (a step is split where the ramp reaches its target), which is exact for
the position and close for the speed over control-period steps.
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
    reference_rad_s: float = 0.0
    temperature_c: float = 25.0

    def step(self, target_rad_s: float, dt_s: float) -> None:
        """Advance ``dt_s`` towards ``target_rad_s`` (exact first-order lag)."""
        if dt_s <= 0:
            return
        decay = math.exp(-dt_s / self.time_constant_s)
        error = self.velocity_rad_s - target_rad_s
        self.position_rad += target_rad_s * dt_s + error * self.time_constant_s * (1 - decay)
        self.velocity_rad_s = target_rad_s + error * decay

    def ramp(self, target_rad_s: float, rates_rad_s2: tuple[float, float], dt_s: float) -> None:
        """Advance ``dt_s`` with the reference ramping towards ``target_rad_s``.

        Args:
            target_rad_s: Where the reference goes.
            rates_rad_s2: (acceleration, deceleration) ramp rates; ``inf`` = a step.
            dt_s: Step length.
        """
        while dt_s > 0:
            reference = self.reference_rad_s
            if target_rad_s * reference < 0:
                # Reversing: slow to rest first, at the deceleration rate.
                span, rate = -reference, rates_rad_s2[1]
            else:
                span = target_rad_s - reference
                rate = rates_rad_s2[0] if abs(target_rad_s) > abs(reference) else rates_rad_s2[1]
            if span == 0 or math.isinf(rate):
                self.reference_rad_s = target_rad_s
                self.step(target_rad_s, dt_s)
                return
            reach_s = abs(span) / rate
            run_s = min(dt_s, reach_s)
            end = self.reference_rad_s + math.copysign(rate * run_s, span)
            if run_s == reach_s:
                end = self.reference_rad_s + span
            self.step(0.5 * (self.reference_rad_s + end), run_s)
            self.reference_rad_s = end
            dt_s -= run_s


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
        registers = self.drive_map.registers
        self.ramp_ms = {
            name: [registers[name].default if name in registers else 0] * axes
            for name in ("accel_time", "decel_time")
        }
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

    def hear(self) -> None:
        """A frame addressed to the drive reached it (feeds the communication watchdog)."""
        with self.lock:
            self._heard()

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
        if name in self.ramp_ms:
            return self.ramp_ms[name][axis]
        if name in ("bus_voltage", "motor_temperature", "driver_temperature"):
            return self._measured(register)
        if any(mode.target is register for mode in drive_map.modes.values()):
            return self.targets_raw[axis]
        if {step.register.name for step in drive_map.enable} == {name}:
            return self.control
        return 0

    def _faulted(self, name: str) -> bool:
        bits = {meaning: bit for bit, meaning in self.drive_map.fault_bits.items()}
        bit = bits.get(name, 0)
        return any(code & bit for code in self.fault_codes)

    def _measured(self, register: Register) -> int:
        """Bus voltage and temperatures (see the module docstring), as raw counts."""
        if register.name == "bus_voltage":
            volts = 24.0
            if self._faulted("over-voltage"):
                volts = 60.0
            elif self._faulted("under-voltage"):
                volts = 16.0
            return round(volts / register.si_per_raw)
        temperatures = [motor.temperature_c for motor in self.motors]
        if self._faulted("motor over-temperature"):
            temperatures = [max(t, 95.0) for t in temperatures]
        if register.name == "driver_temperature":
            return round(max(motor.temperature_c for motor in self.motors) / register.si_per_raw)
        # Packed: one byte per motor, 1 °C, the first axis in the high byte.
        packed = 0
        for value in temperatures[:2]:
            packed = (packed << 8) | max(0, min(255, round(value)))
        return packed

    def _check(self, register: Register, value: int) -> int:
        drive_map = self.drive_map
        writable = {drive_map.mode_register.name}
        writable |= {step.register.name for step in drive_map.enable + drive_map.disable}
        writable |= {mode.target.name for mode in drive_map.modes.values()}
        if drive_map.watchdog is not None:
            writable.add(drive_map.watchdog.name)
        if register.access == "ro" or (register.access is None and register.name not in writable):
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
        elif register.name in self.ramp_ms:
            self.ramp_ms[register.name][axis] = value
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
            target = self._target_rad_s(axis)
            if self._ramping():
                motor.ramp(target, self._ramp_rates(axis), dt_s)
            else:
                # Disabled: the motor coasts, no ramp; the reference restarts from rest.
                motor.reference_rad_s = 0.0
                motor.step(target, dt_s)
            self._heat(motor, dt_s)
        self._time_s = until_s

    def _ramping(self) -> bool:
        velocity = self.drive_map.modes.get("velocity")
        return self.enabled and velocity is not None and self.mode == velocity.value

    def _ramp_rates(self, axis: int) -> tuple[float, float]:
        """(acceleration, deceleration) in rad/s²: 3000 rpm per ramp time; inf for 0 ms."""
        full_rad_s = 3000.0 * 2.0 * math.pi / 60.0
        rates = []
        for name in ("accel_time", "decel_time"):
            time_ms = self.ramp_ms[name][axis]
            rates.append(math.inf if time_ms <= 0 else full_rad_s / (time_ms * 1e-3))
        return rates[0], rates[1]

    def _heat(self, motor: AxisMotor, dt_s: float) -> None:
        velocity = self.drive_map.modes.get("velocity")
        top_rad_s = 1.0
        if velocity is not None:
            target = velocity.target
            top_rad_s = max(abs(target.raw_min), abs(target.raw_max)) * target.si_per_raw
        steady_c = 25.0 + 15.0 * min(1.0, abs(motor.velocity_rad_s) / top_rad_s)
        motor.temperature_c = steady_c + (motor.temperature_c - steady_c) * math.exp(-dt_s / 600.0)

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
