"""One emulated ODrive axis: its state machine, its controller settings, its motor.

What it models (ODrive firmware 0.6.x behaviour as documented; the CAN side and the table
of what is modelled are in :mod:`herdsman.sim_backend.devices.odrive.emulated`):

* States IDLE, CLOSED_LOOP_CONTROL and FULL_CALIBRATION_SEQUENCE (BUSY for
  ``calibration_s``, then IDLE, calibrated). Closed loop is refused with active errors
  (the axis stays IDLE, procedure result DISARMED) and on an uncalibrated axis
  (NOT_CALIBRATED); any other requested state is refused with INVALID_STATE. An error
  disarms the axis (IDLE) and stays active until Clear_Errors — unless it is
  *persistent* (the cause is still there), then Clear_Errors cannot clear it.
* Control modes velocity / position / torque; input modes PASSTHROUGH, VEL_RAMP,
  TORQUE_RAMP and TRAP_TRAJ (a trapezoidal move with the trajectory's velocity,
  acceleration and deceleration limits; the heartbeat's trajectory-done flag is clear
  while it runs). Entering closed loop sets the position input to the present position
  (as the firmware does, so arming never jumps).
* The watchdog (``config.watchdog_timeout`` with ``enable_watchdog``): any frame addressed
  to the axis feeds it; in closed loop, a gap longer than the timeout disarms the axis with
  WATCHDOG_TIMER_EXPIRED. Off by default, as on a new ODrive.
* Reboot: the axis is silent for ``reboot_s``, then comes back IDLE without errors, with its
  saved configuration (position control, passthrough, saved limits) and its incremental
  encoder count restarted at 0; the shaft keeps its physical angle.
* The motor, like the emulated Dynamixel servo's: the velocity loop is a first-order lag
  with the robot type's ``motor_time_constant_s``; the position loop commands speed
  ``vel_ff + error / (2 τ)``; torque control accelerates an inertia; an IDLE shaft coasts
  down with the same time constant. Velocity is clamped to ``vel_limit``, torque to
  ``current_lim`` × torque constant; a torque feed-forward adds to the loop's torque.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Final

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
        calibrated: Motor and encoder ready (``motor.config.pre_calibrated`` with an
            absolute encoder, as a commissioned axis is); otherwise closed loop is refused
            until a calibration sequence has run.
        calibration_s: How long FULL_CALIBRATION_SEQUENCE runs (BUSY in the heartbeat).
        vel_ramp_rate_turns_s2: ``controller.config.vel_ramp_rate`` (input mode VEL_RAMP).
        torque_ramp_rate_n_m_s: ``controller.config.torque_ramp_rate`` (TORQUE_RAMP).
        traj_vel_limit_turns_s: ``trap_traj.config.vel_limit`` (TRAP_TRAJ).
        traj_accel_limit_turns_s2: ``trap_traj.config.accel_limit``.
        traj_decel_limit_turns_s2: ``trap_traj.config.decel_limit``.
        heartbeat_period_s: ``config.can.heartbeat_msg_rate_ms`` (0 = off).
        encoder_period_s: ``config.can.encoder_msg_rate_ms`` (0 = off).
        torques_period_s: ``config.can.torques_msg_rate_ms`` (0 = off).
    """

    velocity_time_constant_s: float = 0.05
    inertia_kg_m2: float = 2e-3
    velocity_limit_turns_s: float = 50.0
    current_limit_a: float = 20.0
    torque_constant_n_m_per_a: float = 0.083
    watchdog_timeout_s: float = 0.0
    reboot_s: float = 0.05
    calibrated: bool = True
    calibration_s: float = 0.5
    vel_ramp_rate_turns_s2: float = 1.0
    torque_ramp_rate_n_m_s: float = 0.01
    traj_vel_limit_turns_s: float = 2.0
    traj_accel_limit_turns_s2: float = 0.5
    traj_decel_limit_turns_s2: float = 0.5
    heartbeat_period_s: float = 0.100
    encoder_period_s: float = 0.010
    torques_period_s: float = 0.0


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
        self.in_dfu = False
        self._last_fed_s = 0.0
        self.calibrated = settings.calibrated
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
        self.vel_ff_turns_s = 0.0
        self.torque_ff_n_m = 0.0
        self.velocity_limit_turns_s = settings.velocity_limit_turns_s
        self.current_limit_a = settings.current_limit_a
        self.watchdog_timeout_s = settings.watchdog_timeout_s
        self.traj_vel_limit_turns_s = settings.traj_vel_limit_turns_s
        self.traj_accel_limit_turns_s2 = settings.traj_accel_limit_turns_s2
        self.traj_decel_limit_turns_s2 = settings.traj_decel_limit_turns_s2
        self.traj_inertia = 0.0
        self.pos_gain = 20.0
        self.vel_gain = 0.16
        self.vel_integrator_gain = 0.32
        # What the controller follows: the inputs after the input filter (ramps, trajectory).
        self.vel_setpoint_turns_s = 0.0
        self.torque_setpoint_n_m = 0.0
        self.pos_setpoint_turns = 0.0
        self.trajectory_done = True
        self._calibration_ends_s = math.inf
        self._traj_vel_turns_s = 0.0
        self._torque_command_n_m = 0.0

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
    def torque_target_n_m(self) -> float:
        """The torque the controller asks of the motor (Get_Torques Torque_Target), N·m."""
        return self._torque_command_n_m

    @property
    def iq_setpoint_a(self) -> float:
        """The q-axis current the controller asks for, A."""
        return self._torque_command_n_m / self.settings.torque_constant_n_m_per_a

    @property
    def mechanical_power_w(self) -> float:
        """Shaft power, W (the model has no losses: electrical power is the same)."""
        return self.torque_n_m * self.shaft_velocity_rad_s

    @property
    def silent(self) -> bool:
        """Rebooting or in DFU mode: it sends nothing and hears nothing."""
        return self.in_dfu or self.time_s < self.silent_until_s

    # -- commands ---------------------------------------------------------------------------

    def feed_watchdog(self) -> None:
        """Any frame addressed to the axis feeds its watchdog."""
        self._last_fed_s = self.time_s

    def request_state(self, requested: int) -> None:
        """Set_Axis_State: IDLE, CLOSED_LOOP_CONTROL and FULL_CALIBRATION_SEQUENCE."""
        if requested == AxisState.IDLE:
            self.state = AxisState.IDLE
            self.procedure_result = (
                ProcedureResult.CANCELLED
                if self.procedure_result == ProcedureResult.BUSY
                else ProcedureResult.SUCCESS
            )
            self._calibration_ends_s = math.inf
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors:
                self.procedure_result = ProcedureResult.DISARMED
                return
            if not self.calibrated:
                self.procedure_result = ProcedureResult.NOT_CALIBRATED
                return
            if self.state != AxisState.CLOSED_LOOP_CONTROL:
                # Arming never jumps: the inputs start from where the shaft is.
                self.input_pos_turns = self.pos_estimate_turns
                self.pos_setpoint_turns = self.input_pos_turns
                self.vel_setpoint_turns_s = 0.0
                self.torque_setpoint_n_m = 0.0
                self.trajectory_done = True
                self._last_fed_s = self.time_s
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = ProcedureResult.SUCCESS
        elif requested == AxisState.FULL_CALIBRATION_SEQUENCE and self.state == AxisState.IDLE:
            if self.active_errors:
                self.procedure_result = ProcedureResult.DISARMED
                return
            self.state = AxisState.FULL_CALIBRATION_SEQUENCE
            self.procedure_result = ProcedureResult.BUSY
            self._calibration_ends_s = self.time_s + self.settings.calibration_s
        else:
            self.procedure_result = ProcedureResult.INVALID_STATE

    def set_controller_mode(self, control_mode: int, input_mode: int) -> None:
        """Set_Controller_Mode; values the emulator does not model are ignored."""
        try:
            control = ControlMode(control_mode)
            mode = InputMode(input_mode)
        except ValueError:
            return
        if control not in _MODELLED_CONTROL or mode not in _MODELLED_INPUT:
            return
        self.control_mode = control
        self.input_mode = mode
        self.pos_setpoint_turns = self.pos_estimate_turns
        self.trajectory_done = True

    def set_input_pos(self, turns: float, vel_ff_turns_s: float, torque_ff_n_m: float) -> None:
        """Set_Input_Pos (with its feed-forwards); in TRAP_TRAJ it starts a move."""
        self.input_pos_turns = turns
        self.vel_ff_turns_s = vel_ff_turns_s
        self.torque_ff_n_m = torque_ff_n_m
        if self.input_mode == InputMode.TRAP_TRAJ:
            self.trajectory_done = False

    def set_input_vel(self, turns_s: float, torque_ff_n_m: float) -> None:
        """Set_Input_Vel (with its torque feed-forward)."""
        self.input_vel_turns_s = turns_s
        self.torque_ff_n_m = torque_ff_n_m

    def set_absolute_position(self, turns: float) -> None:
        """Set_Absolute_Position: the encoder now reads ``turns`` (setpoints follow)."""
        self._encoder_offset_rad = self.shaft_angle_rad - turns * 2.0 * math.pi
        self.input_pos_turns = turns
        self.pos_setpoint_turns = turns
        self.trajectory_done = True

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
        if self.state != AxisState.IDLE:
            self.disarm_reason = bits
            self.procedure_result = ProcedureResult.DISARMED
        self.state = AxisState.IDLE
        self._calibration_ends_s = math.inf

    def reboot(self) -> None:
        """Reboot now: silent for ``reboot_s``, then IDLE with the saved configuration."""
        self.silent_until_s = self.time_s + self.settings.reboot_s
        self.in_dfu = False
        self.active_errors = self.persistent_errors
        self.disarm_reason = 0
        self._encoder_offset_rad = self.shaft_angle_rad
        self.calibrated = self.settings.calibrated
        self._boot()

    def save_configuration(self) -> None:
        """Save the present limits, modes and trajectory settings (then reboot)."""
        self.settings = dataclasses.replace(
            self.settings,
            velocity_limit_turns_s=self.velocity_limit_turns_s,
            current_limit_a=self.current_limit_a,
            traj_vel_limit_turns_s=self.traj_vel_limit_turns_s,
            traj_accel_limit_turns_s2=self.traj_accel_limit_turns_s2,
            traj_decel_limit_turns_s2=self.traj_decel_limit_turns_s2,
            calibrated=self.calibrated,
        )
        self.reboot()

    def erase_configuration(self) -> None:
        """Back to factory settings (not calibrated, CAN rates at their defaults), reboot."""
        self.settings = AxisSettings(
            velocity_time_constant_s=self.settings.velocity_time_constant_s,
            inertia_kg_m2=self.settings.inertia_kg_m2,
            torque_constant_n_m_per_a=self.settings.torque_constant_n_m_per_a,
            reboot_s=self.settings.reboot_s,
            calibration_s=self.settings.calibration_s,
            calibrated=False,
        )
        self.reboot()

    # -- physics ----------------------------------------------------------------------------

    def _filter_inputs(self, dt_s: float) -> None:
        """The input modes: what the controller follows this step."""
        mode = self.input_mode
        if mode == InputMode.VEL_RAMP:
            step = self.settings.vel_ramp_rate_turns_s2 * dt_s
            delta = self.input_vel_turns_s - self.vel_setpoint_turns_s
            self.vel_setpoint_turns_s += max(-step, min(step, delta))
        else:
            self.vel_setpoint_turns_s = self.input_vel_turns_s
        if mode == InputMode.TORQUE_RAMP:
            step = self.settings.torque_ramp_rate_n_m_s * dt_s
            delta = self.input_torque_n_m - self.torque_setpoint_n_m
            self.torque_setpoint_n_m += max(-step, min(step, delta))
        else:
            self.torque_setpoint_n_m = self.input_torque_n_m
        if mode == InputMode.TRAP_TRAJ and self.control_mode == ControlMode.POSITION_CONTROL:
            self._trajectory_step(dt_s)
        else:
            self.pos_setpoint_turns = self.input_pos_turns

    def _trajectory_step(self, dt_s: float) -> None:
        """A trapezoidal move to ``input_pos_turns`` (cruise, accel and decel limits)."""
        if self.trajectory_done:
            self.pos_setpoint_turns = self.input_pos_turns
            self._traj_vel_turns_s = 0.0
            return
        vel = self._traj_vel_turns_s
        remaining = self.input_pos_turns - self.pos_setpoint_turns
        decel = max(self.traj_decel_limit_turns_s2, 1e-9)
        accel = max(self.traj_accel_limit_turns_s2, 1e-9)
        direction = 1.0 if remaining >= 0 else -1.0
        # Fastest speed from which the decel limit still stops at the goal.
        stop_speed = math.sqrt(2.0 * decel * abs(remaining))
        wanted = direction * min(self.traj_vel_limit_turns_s, stop_speed)
        rate = accel if abs(wanted) > abs(vel) and wanted * vel >= 0 else decel
        vel += max(-rate * dt_s, min(rate * dt_s, wanted - vel))
        self.pos_setpoint_turns += vel * dt_s
        self._traj_vel_turns_s = vel
        if abs(remaining) <= abs(vel * dt_s) or (abs(remaining) < 1e-6 and abs(vel) < 1e-3):
            self.pos_setpoint_turns = self.input_pos_turns
            self._traj_vel_turns_s = 0.0
            self.trajectory_done = True

    def step(self, dt_s: float) -> None:
        """Advance the motor by ``dt_s`` (called in sub-steps of at most 1 ms)."""
        if dt_s <= 0.0:
            return
        self.time_s += dt_s
        if self.state == AxisState.FULL_CALIBRATION_SEQUENCE and (
            self.time_s >= self._calibration_ends_s
        ):
            self.calibrated = True
            self.state = AxisState.IDLE
            self.procedure_result = ProcedureResult.SUCCESS
            self._calibration_ends_s = math.inf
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
            command = 0.0
        else:
            self._filter_inputs(dt_s)
            if self.control_mode == ControlMode.TORQUE_CONTROL:
                command = self.torque_setpoint_n_m
                torque = max(-torque_limit, min(torque_limit, command))
                omega = omega_old + dt_s * torque / inertia
                omega = max(-limit_rad_s, min(limit_rad_s, omega))
            else:
                if self.control_mode == ControlMode.VELOCITY_CONTROL:
                    target = self.vel_setpoint_turns_s * 2.0 * math.pi
                else:
                    error_rad = (self.pos_setpoint_turns - self.pos_estimate_turns) * 2.0 * math.pi
                    feed_forward = (
                        self._traj_vel_turns_s
                        if self.input_mode == InputMode.TRAP_TRAJ
                        else self.vel_ff_turns_s
                    )
                    target = feed_forward * 2.0 * math.pi + error_rad / (2.0 * tau)
                target = max(-limit_rad_s, min(limit_rad_s, target))
                omega = target + (omega_old - target) * decay
                # The loop's torque: what the acceleration takes, plus the feed-forward that
                # the load it compensates takes (the model has no load, so it does not move).
                command = inertia * (omega - omega_old) / dt_s + self.torque_ff_n_m
                torque = max(-torque_limit, min(torque_limit, command))
        self._torque_command_n_m = command
        self.shaft_velocity_rad_s = omega
        self.torque_n_m = torque
        self.shaft_angle_rad += omega * dt_s


_MODELLED_CONTROL: Final = frozenset(
    {ControlMode.TORQUE_CONTROL, ControlMode.VELOCITY_CONTROL, ControlMode.POSITION_CONTROL}
)
_MODELLED_INPUT: Final = frozenset(
    {
        InputMode.PASSTHROUGH,
        InputMode.VEL_RAMP,
        InputMode.TRAP_TRAJ,
        InputMode.TORQUE_RAMP,
    }
)
