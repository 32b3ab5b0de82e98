"""One emulated ODrive axis: its state machine, its controller settings, its motor.

What it models (ODrive firmware 0.6.x behaviour as documented; see
:mod:`herdsman.drivers.odrive.protocol`):

* States IDLE and CLOSED_LOOP_CONTROL. A request for closed loop with active errors is
  refused (the axis stays IDLE, procedure result DISARMED); any other requested state is
  refused with INVALID_STATE. An error disarms the axis (IDLE) and stays active until
  Clear_Errors — unless it is *persistent* (the cause is still there), then Clear_Errors
  cannot clear it.
* Control modes velocity / position / torque with passthrough input; entering closed loop
  sets the position input to the present position (as the firmware does, so arming never
  jumps).
* The watchdog (``config.watchdog_timeout`` with ``enable_watchdog``): any frame addressed
  to the axis feeds it; in closed loop, a gap longer than the timeout disarms the axis with
  WATCHDOG_TIMER_EXPIRED. Off by default, as on a new ODrive.
* Reboot: the axis is silent for ``reboot_s``, then comes back IDLE without errors, with its
  saved configuration (position control, passthrough, saved limits) and its incremental
  encoder count restarted at 0; the shaft keeps its physical angle.
* The motor, like the emulated Dynamixel servo's: the velocity loop is a first-order lag
  with the robot type's ``motor_time_constant_s``; the position loop commands speed
  ``error / (2 τ)``; torque control accelerates an inertia; an IDLE shaft coasts down with
  the same time constant. Velocity is clamped to ``vel_limit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from herdsman.drivers.odrive.protocol import AxisState, ControlMode, InputMode, ProcedureResult

__all__ = ["DC_BUS_OVER_VOLTAGE", "MOTOR_OVER_TEMP", "AxisSettings", "EmulatedAxis"]

MOTOR_OVER_TEMP = 0x0000_2000
"""``ODrive.Error.MOTOR_OVER_TEMP``."""
DC_BUS_OVER_VOLTAGE = 0x0000_0100
"""``ODrive.Error.DC_BUS_OVER_VOLTAGE``."""
WATCHDOG_TIMER_EXPIRED = 0x0100_0000
ESTOP_REQUESTED = 0x0200_0000


@dataclass(frozen=True, kw_only=True)
class AxisSettings:
    """An axis's saved configuration (what survives a reboot).

    Attributes:
        velocity_time_constant_s: First-order lag of the velocity loop.
        inertia_kg_m2: Rotor and load inertia seen in torque control.
        velocity_limit_turns_s: ``controller.config.vel_limit``.
        current_limit_a: ``motor.config.current_lim``.
        torque_constant_n_m_per_a: ``motor.config.torque_constant``.
        watchdog_timeout_s: ``config.watchdog_timeout`` (0 = ``enable_watchdog`` off).
        reboot_s: How long a rebooting axis is silent.
    """

    velocity_time_constant_s: float = 0.05
    inertia_kg_m2: float = 2e-3
    velocity_limit_turns_s: float = 50.0
    current_limit_a: float = 20.0
    torque_constant_n_m_per_a: float = 0.083
    watchdog_timeout_s: float = 0.0
    reboot_s: float = 0.05


class EmulatedAxis:
    """One axis; the emulated bus calls its handlers and :meth:`step` under its lock.

    Args:
        node_id: Its CAN node id.
        settings: Its saved configuration.
    """

    def __init__(self, node_id: int, settings: AxisSettings) -> None:
        self.node_id = node_id
        self.settings = settings
        self.time_s = 0.0
        self.shaft_angle_rad = 0.0
        self.shaft_velocity_rad_s = 0.0
        self.torque_n_m = 0.0
        self._encoder_offset_rad = 0.0
        self.active_errors = 0
        self.disarm_reason = 0
        self.persistent_errors = 0
        self.silent_until_s = -math.inf
        self._last_fed_s = 0.0
        self._boot()

    def _boot(self) -> None:
        settings = self.settings
        self.state = AxisState.IDLE
        self.procedure_result = ProcedureResult.SUCCESS
        self.control_mode = ControlMode.POSITION_CONTROL  # the firmware's default
        self.input_mode = InputMode.PASSTHROUGH
        self.input_pos_turns = 0.0
        self.input_vel_turns_s = 0.0
        self.input_torque_n_m = 0.0
        self.velocity_limit_turns_s = settings.velocity_limit_turns_s
        self.current_limit_a = settings.current_limit_a
        self.watchdog_timeout_s = settings.watchdog_timeout_s

    # -- what the wire sees ---------------------------------------------------------------

    @property
    def pos_estimate_turns(self) -> float:
        """Encoder position (restarts at 0 after a reboot), turns."""
        return (self.shaft_angle_rad - self._encoder_offset_rad) / (2.0 * math.pi)

    @property
    def vel_estimate_turns_s(self) -> float:
        """Encoder velocity, turns/s."""
        return self.shaft_velocity_rad_s / (2.0 * math.pi)

    @property
    def iq_measured_a(self) -> float:
        """Measured q-axis current, A."""
        return self.torque_n_m / self.settings.torque_constant_n_m_per_a

    @property
    def silent(self) -> bool:
        """Rebooting: it sends nothing and hears nothing."""
        return self.time_s < self.silent_until_s

    # -- commands ---------------------------------------------------------------------------

    def feed_watchdog(self) -> None:
        """Any frame addressed to the axis feeds its watchdog."""
        self._last_fed_s = self.time_s

    def request_state(self, requested: int) -> None:
        """Set_Axis_State."""
        if requested == AxisState.IDLE:
            self.state = AxisState.IDLE
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors:
                self.procedure_result = ProcedureResult.DISARMED
                return
            if self.state != AxisState.CLOSED_LOOP_CONTROL:
                self.input_pos_turns = self.pos_estimate_turns
                self._last_fed_s = self.time_s
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = ProcedureResult.SUCCESS
        else:
            self.procedure_result = ProcedureResult.INVALID_STATE

    def set_controller_mode(self, control_mode: int, input_mode: int) -> None:
        """Set_Controller_Mode (unknown values are ignored, as a bad config would be)."""
        try:
            self.control_mode = ControlMode(control_mode)
            self.input_mode = InputMode(input_mode)
        except ValueError:
            return

    def clear_errors(self) -> None:
        """Clear_Errors: active errors go unless their cause persists."""
        self.active_errors = self.persistent_errors
        self.disarm_reason = 0
        self.procedure_result = ProcedureResult.SUCCESS

    def raise_error(self, bits: int, *, persistent: bool = False) -> None:
        """An error occurs: it becomes active and disarms the axis."""
        self.active_errors |= bits
        if persistent:
            self.persistent_errors |= bits
        if self.state == AxisState.CLOSED_LOOP_CONTROL:
            self.disarm_reason = bits
            self.procedure_result = ProcedureResult.DISARMED
        self.state = AxisState.IDLE

    def reboot(self) -> None:
        """Reboot now: silent for ``reboot_s``, then IDLE with the saved configuration."""
        self.silent_until_s = self.time_s + self.settings.reboot_s
        self.active_errors = self.persistent_errors
        self.disarm_reason = 0
        self._encoder_offset_rad = self.shaft_angle_rad
        self._boot()

    # -- physics ----------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance the motor by ``dt_s`` (called in sub-steps of at most 1 ms)."""
        if dt_s <= 0.0:
            return
        self.time_s += dt_s
        if (
            self.state == AxisState.CLOSED_LOOP_CONTROL
            and self.watchdog_timeout_s > 0
            and self.time_s - self._last_fed_s > self.watchdog_timeout_s
        ):
            self.raise_error(WATCHDOG_TIMER_EXPIRED)
        tau = self.settings.velocity_time_constant_s
        omega_old = self.shaft_velocity_rad_s
        decay = math.exp(-dt_s / tau)
        limit_rad_s = self.velocity_limit_turns_s * 2.0 * math.pi
        torque_limit = self.current_limit_a * self.settings.torque_constant_n_m_per_a
        inertia = self.settings.inertia_kg_m2
        if self.state != AxisState.CLOSED_LOOP_CONTROL:
            omega = omega_old * decay
            torque = 0.0
        elif self.control_mode == ControlMode.TORQUE_CONTROL:
            torque = max(-torque_limit, min(torque_limit, self.input_torque_n_m))
            omega = omega_old + dt_s * torque / inertia
            omega = max(-limit_rad_s, min(limit_rad_s, omega))
        else:
            if self.control_mode == ControlMode.VELOCITY_CONTROL:
                target = self.input_vel_turns_s * 2.0 * math.pi
            else:
                error_rad = (self.input_pos_turns - self.pos_estimate_turns) * 2.0 * math.pi
                target = error_rad / (2.0 * tau)
            target = max(-limit_rad_s, min(limit_rad_s, target))
            omega = target + (omega_old - target) * decay
            torque = max(-torque_limit, min(torque_limit, inertia * (omega - omega_old) / dt_s))
        self.shaft_velocity_rad_s = omega
        self.torque_n_m = torque
        self.shaft_angle_rad += omega * dt_s
