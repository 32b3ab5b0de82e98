"""One emulated CiA 402 drive: the power drive state machine, its modes and its motor.

No bus here: :class:`Cia402Drive` takes controlwords, targets and time, and reports a
statusword and actual values in device units. :mod:`herdsman.sim_backend.devices.canopen.emulated`
wires it to a canopen ``LocalNode`` on python-can's virtual bus.

State machine (CiA 402, transitions numbered as in the standard)::

    SWITCH ON DISABLED --2 shutdown--> READY TO SWITCH ON --3 switch on--> SWITCHED ON
    SWITCHED ON --4 enable operation--> OPERATION ENABLED      (0x0F from READY: 3 + 4)
    OPERATION ENABLED --5 disable operation--> SWITCHED ON
    SWITCHED ON / OPERATION ENABLED --6 / 8 shutdown--> READY TO SWITCH ON
    READY / SWITCHED ON / OPERATION ENABLED --7 / 10 / 9 disable voltage--> SWITCH ON DISABLED
    READY / SWITCHED ON --7 / 10 quick stop--> SWITCH ON DISABLED
    OPERATION ENABLED --11 quick stop--> QUICK STOP ACTIVE
    QUICK STOP ACTIVE --12 disable voltage (option codes 1-4: once stopped)--> SWITCH ON DISABLED
    QUICK STOP ACTIVE --16 enable operation (option codes 5-8)--> OPERATION ENABLED
    any --13 fault--> FAULT REACTION ACTIVE --14--> FAULT
    FAULT --15 fault reset (bit 7 rising edge)--> SWITCH ON DISABLED

Only OPERATION ENABLED drives the motor from the targets; QUICK STOP ACTIVE brakes it to
zero and (option codes 5-8) holds it there energised; every other state leaves the power
stage off and the shaft coasts to rest. A fault that is still present refuses fault reset.

Motor (output shaft; ``τ_v`` = ``velocity_time_constant_s``, ``τ_p = 2 τ_v``, the same model
as the emulated Dynamixel servos so trajectories agree). The profile generator ramps the
velocity demand ``d`` towards the set-point ``ω*`` (CiA 402 §12, profile velocity mode:
profile acceleration 0x6083 while ``|d|`` grows, profile deceleration 0x6084 while it
shrinks, quick stop deceleration 0x6085 on a quick stop; units/s² in the drive's units),
and the velocity loop follows the demand with its lag::

    profile velocity   ω* = target 0x60FF clamped to max profile velocity 0x607F
    profile position   ω* = clamp(e / τ_p, ± profile velocity 0x6081), e = target − position
    velocity loop      ω ← d + (ω − d) e^(−dt/τ_v)
    profile torque     J dω/dt = τ*,  τ* = target torque clamped to max torque
    halt (bit 8)       ω* = 0 on the profile deceleration (quick stop deceleration if 0x6084
                       is 0); the state stays OPERATION ENABLED
    quick stop         d → 0 on 0x6085 (option codes 2, 6), on 0x6084 (1, 5), at once
                       (3, 4, 7, 8: current / voltage limit, the lag brakes); option 0
                       switches the power stage off at once (SWITCH ON DISABLED)
    power off          ω ← ω e^(−dt/τ_v)   (friction stops the shaft)

The EDS defaults (0x6083/0x6084 = 500 rev/s², 0x6085 = 1000 rev/s²) ramp within one
emulation step at ordinary wheel speeds, so the trajectory is that of the lag alone.

Profile position takes a new target on a rising edge of controlword bit 4 (new set-point);
with bit 5 (change set immediately) it replaces the current one at once; statusword bit
12 acknowledges it until bit 4 falls.

Statusword (CiA 402 §6.2, 0x6041): state bits 0-3, 5, 6; bit 4 voltage enabled (from READY
TO SWITCH ON up to QUICK STOP ACTIVE; the bus voltage is always present); bit 7 warning is
never set (no warning condition is modelled); bit 9 remote (the controlword is always in
control); bit 10 target reached (profile position within the window, profile velocity at
the target; with halt or in QUICK STOP ACTIVE: the shaft stopped); bit 11 internal limit
active (a target clamped by 0x607F or 0x6072); bit 12 set-point acknowledge (profile
position).

A fault reset (transition 15) calls ``error_reset``: the bus side sends the EMCY "error
reset or no error" (CiA 301 §7.2.7).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from herdsman.drivers.canopen.objects import (
    CONTROL_HALT,
    CONTROL_NEW_SET_POINT,
    STATUS_REMOTE,
    STATUS_SET_POINT_ACKNOWLEDGE,
    STATUS_TARGET_REACHED,
    STATUS_VOLTAGE_ENABLED,
    STATUSWORD_BITS,
    Command,
    DriveState,
    Obj,
    OperationMode,
    decode_command,
)

__all__ = ["Cia402Drive", "DriveMotor"]

_TAU: Final = 2.0 * math.pi
_POWERED: Final = frozenset({DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE})
_TARGET_WINDOW_UNITS: Final = 20.0
_STATUS_INTERNAL_LIMIT: Final = 0x0800
_STOPPED_RAD_S: Final = 1e-3


@dataclass(frozen=True, kw_only=True)
class DriveMotor:
    """The emulated motor behind a drive.

    Attributes:
        velocity_time_constant_s: First-order lag of the velocity loop (the robot type's
            ``motor_time_constant_s``).
        mechanical_time_constant_s: Sets the rotor inertia ``J = τ_m τ_rated / ω_max``
            used in profile torque mode.
    """

    velocity_time_constant_s: float = 0.05
    mechanical_time_constant_s: float = 0.05

    def __post_init__(self) -> None:
        if not (self.velocity_time_constant_s > 0 and self.mechanical_time_constant_s > 0):
            raise ValueError("motor time constants must be positive")


class Cia402Drive:
    """A CiA 402 drive's state machine, modes and motor (see the module docstring).

    Args:
        parameter: Reads a parameter object (index, subindex) as the drive holds it now
            (profile velocity, quick stop option code, units, …), in device units.
        motor: The motor model.
        error_reset: Called after a fault reset (transition 15) cleared the error.

    Attributes:
        angle_rad: Output-shaft angle (continuous).
        velocity_rad_s: Output-shaft speed.
        torque_n_m: Torque the motor applies.
        persistent_fault: The cause of the fault is still there: fault reset is refused.
    """

    def __init__(
        self,
        parameter: Callable[[int, int], int],
        *,
        motor: DriveMotor,
        error_reset: Callable[[], None] | None = None,
    ) -> None:
        self._parameter = parameter
        self._error_reset = error_reset
        self._demand_rad_s = 0.0
        self.motor = motor
        self.angle_rad = 0.0
        self.velocity_rad_s = 0.0
        self.torque_n_m = 0.0
        self.persistent_fault = False
        self.state = DriveState.SWITCH_ON_DISABLED
        self.error_code = 0
        self.error_register = 0
        self.mode = 0
        self.controlword = 0
        self.target_velocity_units = 0
        self.target_position_units = 0
        self.target_torque_permille = 0
        self._position_goal_units = 0.0
        self._set_point_ack = False

    # --- units ---------------------------------------------------------------------------

    @property
    def units_per_rad(self) -> float:
        """Position units per radian of the output shaft (from the feed constant 0x6092)."""
        feed = self._parameter(Obj.FEED_CONSTANT, 1)
        shaft = self._parameter(Obj.FEED_CONSTANT, 2) or 1
        return feed / shaft / _TAU

    @property
    def rated_torque_n_m(self) -> float:
        """Motor rated torque 0x6076 in N·m."""
        return self._parameter(Obj.RATED_TORQUE, 0) / 1000.0

    @property
    def position_units(self) -> int:
        """Position actual value 0x6064 (INT32, wraps as the object does)."""
        return _wrap32(round(self.angle_rad * self.units_per_rad))

    @property
    def velocity_units(self) -> int:
        """Velocity actual value 0x606C (position units per second)."""
        return _wrap32(round(self.velocity_rad_s * self.units_per_rad))

    @property
    def torque_permille(self) -> int:
        """Torque actual value 0x6077 (per thousand of rated torque, INT16)."""
        rated = self.rated_torque_n_m
        value = round(1000.0 * self.torque_n_m / rated) if rated > 0 else 0
        return max(-32768, min(32767, value))

    # --- state machine -------------------------------------------------------------------

    @property
    def statusword(self) -> int:
        """Statusword 0x6041: state bits, voltage enabled, remote, target reached, ack."""
        word = STATUSWORD_BITS[self.state] | STATUS_REMOTE
        if self.state in _POWERED or self.state in (
            DriveState.READY_TO_SWITCH_ON,
            DriveState.SWITCHED_ON,
        ):
            word |= STATUS_VOLTAGE_ENABLED
        if self._target_reached():
            word |= STATUS_TARGET_REACHED
        if self._set_point_ack:
            word |= STATUS_SET_POINT_ACKNOWLEDGE
        if self.state is DriveState.OPERATION_ENABLED and self._internal_limit():
            word |= _STATUS_INTERNAL_LIMIT
        return word

    def _internal_limit(self) -> bool:
        if self.mode == OperationMode.PROFILE_VELOCITY:
            limit = self._parameter(Obj.MAX_PROFILE_VELOCITY, 0)
            return abs(self.target_velocity_units) > limit
        if self.mode == OperationMode.PROFILE_TORQUE:
            return abs(self.target_torque_permille) > self._parameter(Obj.MAX_TORQUE, 0)
        return False

    def _target_reached(self) -> bool:
        stopping = self.state is DriveState.QUICK_STOP_ACTIVE or (
            self.state is DriveState.OPERATION_ENABLED and self.controlword & CONTROL_HALT
        )
        if stopping:
            return abs(self.velocity_rad_s) < _STOPPED_RAD_S
        if self.mode == OperationMode.PROFILE_POSITION:
            error = self._position_goal_units - self.angle_rad * self.units_per_rad
            return abs(error) < _TARGET_WINDOW_UNITS
        if self.mode == OperationMode.PROFILE_VELOCITY:
            limit = self._parameter(Obj.MAX_PROFILE_VELOCITY, 0)
            target = max(-limit, min(limit, self.target_velocity_units))
            goal = target / self.units_per_rad
            return abs(self.velocity_rad_s - goal) < 0.01 * max(1.0, abs(goal))
        return True

    def write_controlword(self, controlword: int) -> None:
        """Apply a controlword: a state transition, the fault-reset edge, set-points."""
        previous, self.controlword = self.controlword, controlword & 0xFFFF
        if self.state is DriveState.FAULT:
            rising = controlword & Command.FAULT_RESET and not previous & Command.FAULT_RESET
            if rising and not self.persistent_fault:
                self.state = DriveState.SWITCH_ON_DISABLED  # 15
                self.error_code = 0
                self.error_register = 0
                if self._error_reset is not None:
                    self._error_reset()
            return
        if self.state is DriveState.FAULT_REACTION_ACTIVE:
            return
        self._transition(decode_command(controlword))
        self._set_point_edge(previous, controlword)

    def _transition(self, command: Command) -> None:
        state = self.state
        if command is Command.DISABLE_VOLTAGE:
            self.state = DriveState.SWITCH_ON_DISABLED  # 7, 9, 10, 12
        elif command is Command.QUICK_STOP:
            if state is DriveState.OPERATION_ENABLED:
                # 11; option code 0 disables the drive function at once (11 + 12).
                option = self._quick_stop_option()
                self.state = (
                    DriveState.QUICK_STOP_ACTIVE if option else DriveState.SWITCH_ON_DISABLED
                )
            elif state in (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON):
                self.state = DriveState.SWITCH_ON_DISABLED  # 7, 10
        elif command is Command.SHUTDOWN:
            if state in (
                DriveState.SWITCH_ON_DISABLED,
                DriveState.SWITCHED_ON,
                DriveState.OPERATION_ENABLED,
            ):
                self.state = DriveState.READY_TO_SWITCH_ON  # 2, 6, 8
            elif state is DriveState.QUICK_STOP_ACTIVE:
                self.state = DriveState.SWITCH_ON_DISABLED  # leaves quick stop powerless
        elif command is Command.SWITCH_ON:
            if state in (DriveState.READY_TO_SWITCH_ON, DriveState.OPERATION_ENABLED):
                self.state = DriveState.SWITCHED_ON  # 3, 5
        elif command is Command.ENABLE_OPERATION:
            if state in (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON):
                self._enable()  # 3 + 4, 4
            elif state is DriveState.QUICK_STOP_ACTIVE and 5 <= self._quick_stop_option() <= 8:
                self._enable()  # 16

    def _enable(self) -> None:
        if self.state is not DriveState.QUICK_STOP_ACTIVE:
            self._demand_rad_s = self.velocity_rad_s
        self.state = DriveState.OPERATION_ENABLED
        # A drive starts a profile position move from where it is, not from a stale target.
        self._position_goal_units = self.angle_rad * self.units_per_rad

    def _quick_stop_option(self) -> int:
        return self._parameter(Obj.QUICK_STOP_OPTION, 0)

    def _set_point_edge(self, previous: int, controlword: int) -> None:
        rising = controlword & CONTROL_NEW_SET_POINT and not previous & CONTROL_NEW_SET_POINT
        if not controlword & CONTROL_NEW_SET_POINT:
            self._set_point_ack = False
        elif (
            rising
            and self.state is DriveState.OPERATION_ENABLED
            and self.mode == OperationMode.PROFILE_POSITION
        ):
            self._position_goal_units = float(self.target_position_units)
            self._set_point_ack = True

    def fault(self, code: int, *, register: int, persistent: bool) -> None:
        """Enter FAULT (through FAULT REACTION ACTIVE) with an EMCY error code."""
        self.state = DriveState.FAULT  # 13 + 14: the reaction (power off) is immediate here
        self.error_code = code
        self.error_register = register
        self.persistent_fault = persistent

    def reset(self) -> None:
        """Power-on state (a drive that restarts): SWITCH ON DISABLED, no mode, targets 0."""
        self.state = DriveState.SWITCH_ON_DISABLED
        self.error_code = 0
        self.error_register = 0
        self.persistent_fault = False
        self.mode = 0
        self.controlword = 0
        self.target_velocity_units = 0
        self.target_position_units = 0
        self.target_torque_permille = 0
        self._set_point_ack = False
        self._demand_rad_s = 0.0

    # --- motor ---------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Integrate the motor over ``dt_s``."""
        if dt_s <= 0:
            return
        tau_v = self.motor.velocity_time_constant_s
        decay = math.exp(-dt_s / tau_v)
        omega = self.velocity_rad_s
        if self.state is DriveState.OPERATION_ENABLED and self.mode == (
            OperationMode.PROFILE_TORQUE
        ):
            torque = self._torque_command()
            inertia = self._inertia_kg_m2()
            new_omega = omega + dt_s * torque / inertia
            self.torque_n_m = torque
            self._demand_rad_s = new_omega
        else:
            if self.state is DriveState.OPERATION_ENABLED:
                if self.controlword & CONTROL_HALT:
                    goal = self._ramp(0.0, dt_s, self._halt_deceleration())
                else:
                    goal = self._ramp(self._velocity_command(), dt_s, None)
            elif self.state is DriveState.QUICK_STOP_ACTIVE:
                goal = self._ramp(0.0, dt_s, self._quick_stop_deceleration())
                if self._quick_stop_option() <= 4 and abs(omega) < _STOPPED_RAD_S:
                    self.state = DriveState.SWITCH_ON_DISABLED  # 12, automatic
            else:
                goal = 0.0
                self._demand_rad_s = omega
            new_omega = goal + (omega - goal) * decay
            if self.state in _POWERED:
                self.torque_n_m = self._inertia_kg_m2() * (new_omega - omega) / dt_s
            else:
                self.torque_n_m = 0.0
        self.angle_rad += 0.5 * (omega + new_omega) * dt_s
        self.velocity_rad_s = new_omega

    def _rad_s2(self, index: int) -> float:
        """An acceleration object in rad/s² (0: no limit)."""
        return self._parameter(index, 0) / self.units_per_rad

    def _halt_deceleration(self) -> float:
        return self._rad_s2(Obj.PROFILE_DECELERATION) or self._rad_s2(Obj.QUICK_STOP_DECELERATION)

    def _quick_stop_deceleration(self) -> float:
        option = self._quick_stop_option()
        if option in (1, 5):
            return self._rad_s2(Obj.PROFILE_DECELERATION)
        if option in (2, 6):
            return self._rad_s2(Obj.QUICK_STOP_DECELERATION)
        return 0.0  # current or voltage limit: as hard as the velocity loop brakes

    def _ramp(self, goal_rad_s: float, dt_s: float, deceleration: float | None) -> float:
        """Move the velocity demand towards ``goal_rad_s`` on the profile ramps.

        Args:
            goal_rad_s: The set-point.
            dt_s: The step.
            deceleration: rad/s² for a stop (quick stop, halt); ``None``: profile
                acceleration while ``|demand|`` grows, profile deceleration while it
                shrinks. 0 means no limit.
        """
        demand = self._demand_rad_s
        if deceleration is None:
            speeding_up = abs(goal_rad_s) > abs(demand) and goal_rad_s * demand >= 0
            index = Obj.PROFILE_ACCELERATION if speeding_up else Obj.PROFILE_DECELERATION
            rate = self._rad_s2(index)
        else:
            rate = deceleration
        if rate <= 0:
            demand = goal_rad_s
        else:
            change = rate * dt_s
            demand = max(demand - change, min(demand + change, goal_rad_s))
        self._demand_rad_s = demand
        return demand

    def _velocity_command(self) -> float:
        per_rad = self.units_per_rad
        if self.mode == OperationMode.PROFILE_VELOCITY:
            limit = self._parameter(Obj.MAX_PROFILE_VELOCITY, 0) / per_rad
            return max(-limit, min(limit, self.target_velocity_units / per_rad))
        if self.mode == OperationMode.PROFILE_POSITION:
            limit = self._parameter(Obj.PROFILE_VELOCITY, 0) / per_rad
            error_rad = self._position_goal_units / per_rad - self.angle_rad
            tau_p = 2.0 * self.motor.velocity_time_constant_s
            return max(-limit, min(limit, error_rad / tau_p))
        return 0.0

    def _torque_command(self) -> float:
        limit = self._parameter(Obj.MAX_TORQUE, 0)
        permille = max(-limit, min(limit, self.target_torque_permille))
        return permille / 1000.0 * self.rated_torque_n_m

    def _inertia_kg_m2(self) -> float:
        max_rad_s = self._parameter(Obj.MAX_PROFILE_VELOCITY, 0) / self.units_per_rad
        rated = max(self.rated_torque_n_m, 1e-6)
        return self.motor.mechanical_time_constant_s * rated / max(max_rad_s, 1e-6)


def _wrap32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31
