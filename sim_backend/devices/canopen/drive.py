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
as the emulated Dynamixel servos so trajectories agree)::

    profile velocity   ω ← ω* + (ω − ω*) e^(−dt/τ_v),  ω* = target clamped to max profile vel.
    profile position   ω* = clamp(e / τ_p, ± profile velocity), e = target − position; as above
    profile torque     J dω/dt = τ*,  τ* = target torque clamped to max torque
    quick stop         ω* = 0 (the lag stands in for the quick stop ramp)
    power off          ω ← ω e^(−dt/τ_v)   (friction stops the shaft)

Profile position takes a new target on a rising edge of controlword bit 4 (new set-point);
with bit 5 (change set immediately) it replaces the current one at once; statusword bit
12 acknowledges it until bit 4 falls.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from herdsman.drivers.canopen.objects import (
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

    Attributes:
        angle_rad: Output-shaft angle (continuous).
        velocity_rad_s: Output-shaft speed.
        torque_n_m: Torque the motor applies.
        persistent_fault: The cause of the fault is still there: fault reset is refused.
    """

    def __init__(self, parameter: Callable[[int, int], int], *, motor: DriveMotor) -> None:
        self._parameter = parameter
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
        return word

    def _target_reached(self) -> bool:
        if self.mode == OperationMode.PROFILE_POSITION:
            error = self._position_goal_units - self.angle_rad * self.units_per_rad
            return abs(error) < _TARGET_WINDOW_UNITS
        if self.mode == OperationMode.PROFILE_VELOCITY:
            goal = self.target_velocity_units / self.units_per_rad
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
                self.state = DriveState.QUICK_STOP_ACTIVE  # 11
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
        else:
            if self.state is DriveState.OPERATION_ENABLED:
                goal = self._velocity_command()
            elif self.state is DriveState.QUICK_STOP_ACTIVE:
                goal = 0.0
                if self._quick_stop_option() <= 4 and abs(omega) < 1e-3:
                    self.state = DriveState.SWITCH_ON_DISABLED  # 12, automatic
            else:
                goal = 0.0
            new_omega = goal + (omega - goal) * decay
            if self.state in _POWERED:
                self.torque_n_m = self._inertia_kg_m2() * (new_omega - omega) / dt_s
            else:
                self.torque_n_m = 0.0
        self.angle_rad += 0.5 * (omega + new_omega) * dt_s
        self.velocity_rad_s = new_omega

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
