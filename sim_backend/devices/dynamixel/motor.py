"""The motor of an emulated Dynamixel servo: its time step and its closed-form catch-up.

:class:`ServoMotorModel` integrates the shaft of an
:class:`~herdsman.sim_backend.devices.dynamixel.servo.EmulatedServo` (see that module's
docstring for the equations per operating mode): :meth:`ServoMotorModel.step` one sub-step
at a time, :meth:`ServoMotorModel.fast_forward` many, jumping over the ones where the
recurrence is linear (:mod:`~herdsman.sim_backend.devices.dynamixel.catch_up`). It reads
the goals, limits and modes from the servo's control table through the few methods the
servo implements (:meth:`ServoMotorModel._get` and the ones marked abstract); the servo
keeps the memory and the rules of the instructions.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Final

from herdsman.drivers.dynamixel.control_table import (
    POSITION_TICKS_PER_TURN,
    Item,
    ModelInfo,
    OperatingMode,
)
from herdsman.sim_backend.devices.dynamixel.catch_up import (
    affine_velocity_jump,
    position_loop,
    prefix_length,
    ramp_velocity_jump,
)

__all__ = ["BUS_WATCHDOG_UNIT_S", "MotorParameters", "ServoMotorModel"]

BUS_WATCHDOG_UNIT_S: Final = 0.020
"""Bus Watchdog (98) unit: 20 ms."""

_STEPS_BETWEEN_JUMP_TRIES: Final = 16
_WATCHDOG_MARGIN_STEPS: Final = 2
_SAFETY: Final = 1.0 - 1e-9  # margin on the bounds that keep a closed form valid


@dataclass(frozen=True, kw_only=True)
class MotorParameters:
    """The emulated motor behind a servo.

    Attributes:
        velocity_time_constant_s: First-order lag of the velocity loop (and the decay of a
            freewheeling shaft).
        position_time_constant_s: Position error over commanded speed in the position modes
            (``2 × velocity_time_constant_s`` gives a damping ratio of about 0.7).
        inertia_kg_m2: Output-shaft inertia; ``None`` derives it from
            ``mechanical_time_constant_s`` as ``τ_m τ_s / ω₀``.
        mechanical_time_constant_s: Used only when ``inertia_kg_m2`` is ``None``.
        damping_n_m_s_per_rad: Viscous friction beyond the motor's own back-EMF line.
        temperature_c: Reported internal temperature (until an overheating fault).
        input_voltage_v: Reported supply voltage; ``None`` is the model's nominal voltage.
        reboot_s: How long a rebooting servo stays silent.
    """

    velocity_time_constant_s: float = 0.05
    position_time_constant_s: float = 0.1
    inertia_kg_m2: float | None = None
    mechanical_time_constant_s: float = 0.05
    damping_n_m_s_per_rad: float = 0.0
    temperature_c: float = 30.0
    input_voltage_v: float | None = None
    reboot_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "velocity_time_constant_s",
            "position_time_constant_s",
            "mechanical_time_constant_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.inertia_kg_m2 is not None and not self.inertia_kg_m2 > 0.0:
            raise ValueError(f"inertia_kg_m2 must be positive, got {self.inertia_kg_m2!r}")
        if not self.damping_n_m_s_per_rad >= 0.0 or not self.reboot_s >= 0.0:
            raise ValueError("damping_n_m_s_per_rad and reboot_s must be non-negative")


class ServoMotorModel(abc.ABC):
    """The shaft of one emulated servo, advanced in time from its control table's goals.

    Attributes:
        model: The model (stall torque, no-load speed, unit conversions).
        motor: Motor parameters.
        external_torque_n_m: Torque the load applies to the shaft.
        stuck: The shaft is jammed (fault injection): it does not turn.
        last_instruction_s: Time of the last instruction that reached the servo, or
            ``None``; the Bus Watchdog counts from it.
        integrated_steps: Sub-steps integrated one at a time by :meth:`step`.
    """

    model: ModelInfo
    motor: MotorParameters
    external_torque_n_m: float
    stuck: bool
    last_instruction_s: float | None
    integrated_steps: int
    _angle_rad: float
    _velocity_rad_s: float
    _torque_n_m: float
    _duty: float
    _commanded_velocity_rad_s: float
    _time_s: float
    _inertia_kg_m2: float

    @property
    @abc.abstractmethod
    def torque_enabled(self) -> bool:
        """Torque Enable (64) is set."""

    @property
    @abc.abstractmethod
    def operating_mode(self) -> int:
        """Operating Mode (11)."""

    @abc.abstractmethod
    def check_watchdog(self, now_s: float) -> bool:
        """Trip the Bus Watchdog if it expired by ``now_s``; whether it is tripped now."""

    @abc.abstractmethod
    def _get(self, item: Item) -> int:
        """An item's value from the control table."""

    @abc.abstractmethod
    def _direction(self) -> int:
        """+1, or -1 when Drive Mode's reverse bit is set."""

    @abc.abstractmethod
    def _present_position_ticks(self) -> float:
        """The shaft position in ticks as Present Position reports it (before wrapping)."""

    # --- time ----------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance the motor by ``dt_s`` (the chain calls this in sub-steps of ≤ 1 ms)."""
        if dt_s <= 0.0:
            return
        self.integrated_steps += 1
        self.check_watchdog(self._time_s + dt_s)
        self._time_s += dt_s
        if self.stuck:
            self._step_stuck()
            return
        omega = self._velocity_rad_s
        if not self.torque_enabled:
            if omega == 0.0 and self.external_torque_n_m == 0.0:
                self._torque_n_m = self._duty = 0.0
                return
            omega = omega * math.exp(-dt_s / self.motor.velocity_time_constant_s)
            omega += dt_s * self.external_torque_n_m / self._inertia_kg_m2
            self._torque_n_m = self._duty = 0.0
            self._commanded_velocity_rad_s = 0.0
        else:
            mode = self.operating_mode
            if mode in (OperatingMode.CURRENT, OperatingMode.PWM):
                omega = self._step_effort(dt_s, mode)
            else:
                omega = self._step_kinematic(dt_s, mode)
        self._velocity_rad_s = omega
        self._angle_rad += omega * dt_s

    def fast_forward(self, n_steps: int, dt_s: float) -> None:
        """Advance by ``n_steps`` sub-steps of ``dt_s``, as many :meth:`step` calls would.

        The goals cannot change in between, so wherever the motor's recurrence is linear
        (see :mod:`~herdsman.sim_backend.devices.dynamixel.catch_up`) the sub-steps are
        jumped over in closed form; the last sub-step, the ones around a Bus Watchdog
        deadline and the few where the position loop leaves its speed limit are integrated
        one by one. The cost therefore does not grow with the length of a quiet period.
        """
        remaining = n_steps
        while remaining > 0:
            jumpable = min(remaining - 1, self._steps_before_watchdog(dt_s))
            done = self._jump(jumpable, dt_s) if jumpable > 0 else 0
            if done:
                remaining -= done
                continue
            for _ in range(min(remaining, _STEPS_BETWEEN_JUMP_TRIES)):
                self.step(dt_s)
                remaining -= 1

    # --- internals: motor ----------------------------------------------------------------

    def _step_stuck(self) -> None:
        self._velocity_rad_s = 0.0
        model = self.model
        command = 0.0
        if self.torque_enabled:
            mode = self.operating_mode
            if mode == OperatingMode.CURRENT and model.current_a_per_unit is not None:
                command = self._get(Item.GOAL_CURRENT) * model.current_a_per_unit
                command *= model.torque_n_m_per_a / model.stall_torque_n_m
            elif mode == OperatingMode.PWM:
                command = self._get(Item.GOAL_PWM) * model.pwm_fraction_per_unit
            else:
                command = self._velocity_command(mode) / model.no_load_speed_rad_s
                command = math.copysign(1.0, command) if command else 0.0
        share = max(-1.0, min(1.0, command))
        self._torque_n_m = share * model.stall_torque_n_m
        self._duty = share

    def _steps_before_watchdog(self, dt_s: float) -> int:
        """How many sub-steps certainly pass before the Bus Watchdog could trip."""
        limit = self._get(Item.BUS_WATCHDOG)
        if limit <= 0 or not self.torque_enabled or self.last_instruction_s is None:
            return 1 << 62
        deadline_s = self.last_instruction_s + limit * BUS_WATCHDOG_UNIT_S
        return max(0, math.floor((deadline_s - self._time_s) / dt_s) - _WATCHDOG_MARGIN_STEPS)

    def _jump(self, n_steps: int, dt_s: float) -> int:
        """Advance up to ``n_steps`` sub-steps in closed form; how many (0: none fits).

        Only the state the next sub-step reads is moved (shaft angle, speed, clock): the
        torque, duty and commanded speed are those of the last sub-step, which the caller
        integrates with :meth:`step`.
        """
        omega = self._velocity_rad_s
        decay = math.exp(-dt_s / self.motor.velocity_time_constant_s)
        done = n_steps
        if self.stuck:
            self._velocity_rad_s = 0.0
        elif not self.torque_enabled:
            if omega != 0.0 or self.external_torque_n_m != 0.0:
                # ω ← a ω + c with c = dt τ_ext / J: the fixed point is c / (1 − a).
                fixed = dt_s * self.external_torque_n_m / self._inertia_kg_m2 / (1.0 - decay)
                self._move(*affine_velocity_jump(omega, fixed, decay, n_steps, dt_s))
        elif self.operating_mode == OperatingMode.VELOCITY:
            target = self._velocity_command(OperatingMode.VELOCITY)
            if self._within_acceleration_limit(target, decay, dt_s):
                self._move(*affine_velocity_jump(omega, target, decay, n_steps, dt_s))
            else:
                done = self._jump_ramp(n_steps, dt_s, decay, target)
        elif self.operating_mode in (OperatingMode.CURRENT, OperatingMode.PWM):
            done = self._jump_effort(n_steps, dt_s)
        else:
            done = self._jump_position(n_steps, dt_s, decay)
        self._time_s += done * dt_s
        return done

    def _within_acceleration_limit(self, target_rad_s: float, decay: float, dt_s: float) -> bool:
        """Whether no sub-step towards a constant ``target_rad_s`` meets Profile Acceleration.

        The speed change of a sub-step only shrinks from here: if the first is within the
        limit, every later one is.
        """
        limit = self._acceleration_limit()
        change = (1.0 - decay) * abs(target_rad_s - self._velocity_rad_s)
        return limit <= 0.0 or change <= limit * dt_s * _SAFETY

    def _jump_ramp(self, n_steps: int, dt_s: float, decay: float, target_rad_s: float) -> int:
        """A linear ramp towards ``target_rad_s`` under Profile Acceleration; its sub-steps.

        The acceleration limit holds the speed change to ``a·dt`` a sub-step until the lag's
        own change is smaller.
        """
        omega = self._velocity_rad_s
        rate = math.copysign(self._acceleration_limit(), target_rad_s - omega)
        step = abs(rate) * dt_s

        def ramping_before(k: int) -> bool:
            speed = omega + k * rate * dt_s
            ahead = (target_rad_s - speed) * math.copysign(1.0, rate)
            return (1.0 - decay) * ahead > step / _SAFETY

        done = prefix_length(n_steps, ramping_before)
        if done:
            self._move(*ramp_velocity_jump(omega, rate, done, dt_s))
        return done

    def _move(self, omega_rad_s: float, travelled_rad: float) -> None:
        self._velocity_rad_s = omega_rad_s
        self._angle_rad += travelled_rad

    def _jump_effort(self, n_steps: int, dt_s: float) -> int:
        """Current and PWM control; the sub-steps jumped.

        ``J dω/dt = τ − b ω + τ_ext`` is linear between the duty clamps: the jump ends before
        the duty reaches or leaves a clamp.
        """
        model = self.model
        omega = self._velocity_rad_s
        stall, no_load = model.stall_torque_n_m, model.no_load_speed_rad_s
        inertia, damping = self._inertia_kg_m2, self.motor.damping_n_m_s_per_rad
        duty_max = self._get(Item.PWM_LIMIT) * model.pwm_fraction_per_unit
        direction = self._direction()
        external = self.external_torque_n_m
        if self.operating_mode == OperatingMode.PWM:
            duty = direction * self._get(Item.GOAL_PWM) * model.pwm_fraction_per_unit
            share, back_emf = max(-duty_max, min(duty_max, duty)), False
        else:
            unit = model.current_a_per_unit or 0.0
            limit = self._get(Item.CURRENT_LIMIT) * unit
            current = max(-limit, min(limit, self._get(Item.GOAL_CURRENT) * unit))
            share, back_emf = direction * current * model.torque_n_m_per_a / stall, True

        def duty_of(speed: float) -> float:
            return share + speed / no_load if back_emf else share

        raw = duty_of(omega)
        if not back_emf or abs(raw) <= duty_max * _SAFETY:
            clamp = 0.0
        elif abs(raw) * _SAFETY > duty_max:
            clamp = math.copysign(duty_max, raw)
        else:
            return 0  # on a clamp's edge: integrate until clearly on one side
        if clamp or not back_emf:
            # τ = τ_s (d − ω/ω₀) with a constant duty d: drag τ_s/ω₀ + b.
            drag = stall / no_load + damping
            decay = 1.0 - dt_s * drag / inertia
            drive = stall * (clamp or share) + external
        else:
            # Unclamped, the duty cancels the back-EMF: the torque τ_s·share is constant.
            drag = damping
            decay = 1.0 - dt_s * damping / inertia
            drive = stall * share + external
        if not 0.0 <= decay <= 1.0:
            return 0

        def motion(k: int) -> tuple[float, float]:
            if decay == 1.0:
                return ramp_velocity_jump(omega, drive / inertia, k, dt_s)
            return affine_velocity_jump(omega, drive / drag, decay, k, dt_s)

        def same_regime_before(k: int) -> bool:
            value = duty_of(motion(k)[0])
            if not clamp:
                return abs(value) <= duty_max * _SAFETY
            return value * clamp > duty_max * duty_max / _SAFETY

        # ω moves monotonically, so the duty leaves its regime once at most.
        done = n_steps if not back_emf else prefix_length(n_steps, same_regime_before)
        if done:
            self._move(*motion(done))
        return done

    def _jump_position(self, n_steps: int, dt_s: float, decay: float) -> int:
        """The position modes: sub-steps jumped while the loop is linear; how many."""
        model = self.model
        tau_p = self.motor.position_time_constant_s
        v_max = self._speed_limit()
        goal_ticks = self._get(Item.GOAL_POSITION)
        # y = θ − θ_goal in the physical frame: direction · error · rad per tick = −y.
        error_ticks = goal_ticks - self._present_position_ticks()
        y = -self._direction() * error_ticks * model.position_rad_per_tick
        omega = self._velocity_rad_s
        if abs(y) / tau_p > v_max:
            return self._jump_cruise(n_steps, dt_s, decay, y, v_max)
        loop = position_loop(dt_s, self.motor.velocity_time_constant_s, tau_p)
        if loop is None:
            return 0
        z = loop.coefficients(y, omega)
        reach_rad = loop.bound(z, 1.0, 0.0)
        if reach_rad / tau_p > v_max * _SAFETY:
            return 0  # the speed command could saturate on the way
        acceleration_limit = self._acceleration_limit()
        if acceleration_limit > 0.0:
            # |Δω| of a sub-step is (1 − d)·|ω* − ω| with ω* = −y/τ_p.
            change = (1.0 - loop.decay) * loop.bound(z, -1.0 / tau_p, -1.0)
            if change > acceleration_limit * dt_s * _SAFETY:
                return 0
        if not self._stays_in_turn(reach_rad, goal_ticks):
            return 0
        y_end, omega_end = loop.after(z, n_steps)
        self._velocity_rad_s = omega_end
        self._angle_rad += y_end - y
        return n_steps

    def _jump_cruise(self, n_steps: int, dt_s: float, decay: float, y: float, v_max: float) -> int:
        """A saturated position loop: ``ω`` lags towards ``±v_max`` until the goal is near.

        Only while already heading for the goal (``|y|`` then shrinks every sub-step, so the
        saturated sub-steps are a prefix).
        """
        target = -math.copysign(v_max, y)
        omega = self._velocity_rad_s
        # Heading for the goal, the shaft moves monotonically from the present position to
        # the goal: inside the present turn in Position Control Mode too.
        if omega * target < 0.0:
            return 0
        if not self._within_acceleration_limit(target, decay, dt_s):
            return 0
        tau_p = self.motor.position_time_constant_s

        def saturated_before(k: int) -> bool:
            """Whether the command is saturated before sub-step ``k`` (0-based)."""
            travelled = affine_velocity_jump(omega, target, decay, k, dt_s)[1]
            return (y + travelled) * math.copysign(1.0, y) / tau_p > v_max / _SAFETY

        low = prefix_length(n_steps, saturated_before)
        self._move(*affine_velocity_jump(omega, target, decay, low, dt_s))
        return low

    def _stays_in_turn(self, reach_rad: float, goal_ticks: int) -> bool:
        """Position Control Mode wraps at one turn: whether ``goal ± reach`` stays inside it."""
        if self.operating_mode != OperatingMode.POSITION:
            return True
        reach_ticks = reach_rad / self.model.position_rad_per_tick
        return reach_ticks <= goal_ticks and reach_ticks < POSITION_TICKS_PER_TURN - goal_ticks

    def _speed_limit(self) -> float:
        """The position loop's speed limit: Profile Velocity if set, else Velocity Limit."""
        model = self.model
        unit = model.velocity_rad_s_per_unit
        profile = self._get(Item.PROFILE_VELOCITY) * unit
        if profile > 0.0:
            return profile
        limit = self._get(Item.VELOCITY_LIMIT) * unit
        return limit if limit > 0.0 else model.no_load_speed_rad_s

    def _acceleration_limit(self) -> float:
        """Profile Acceleration in rad/s² (0: none)."""
        units = self._get(Item.PROFILE_ACCELERATION)
        return units * self.model.profile_acceleration_rad_s2_per_unit

    def _velocity_command(self, mode: int) -> float:
        """Commanded shaft speed of the velocity and position loops (rad/s, physical)."""
        model = self.model
        direction = self._direction()
        unit = model.velocity_rad_s_per_unit
        limit = self._get(Item.VELOCITY_LIMIT) * unit
        if mode == OperatingMode.VELOCITY:
            goal = self._get(Item.GOAL_VELOCITY) * unit
            return direction * max(-limit, min(limit, goal))
        v_max = self._speed_limit()
        error_ticks = self._get(Item.GOAL_POSITION) - self._present_position_ticks()
        speed = error_ticks * model.position_rad_per_tick / self.motor.position_time_constant_s
        return direction * max(-v_max, min(v_max, speed))

    def _step_kinematic(self, dt_s: float, mode: int) -> float:
        omega_old = self._velocity_rad_s
        target = self._velocity_command(mode)
        self._commanded_velocity_rad_s = target
        decay = math.exp(-dt_s / self.motor.velocity_time_constant_s)
        omega = target + (omega_old - target) * decay
        acceleration_limit = self._acceleration_limit()
        if acceleration_limit > 0.0:
            step = acceleration_limit * dt_s
            omega = max(omega_old - step, min(omega_old + step, omega))
        model = self.model
        torque = (
            self._inertia_kg_m2 * (omega - omega_old) / dt_s
            + self.motor.damping_n_m_s_per_rad * omega
            - self.external_torque_n_m
        )
        stall = model.stall_torque_n_m
        self._torque_n_m = max(-stall, min(stall, torque))
        duty = self._torque_n_m / stall + omega / model.no_load_speed_rad_s
        self._duty = max(-1.0, min(1.0, duty))
        return omega

    def _step_effort(self, dt_s: float, mode: int) -> float:
        model = self.model
        omega = self._velocity_rad_s
        stall, no_load = model.stall_torque_n_m, model.no_load_speed_rad_s
        duty_max = self._get(Item.PWM_LIMIT) * model.pwm_fraction_per_unit
        direction = self._direction()
        if mode == OperatingMode.CURRENT:
            unit = model.current_a_per_unit or 0.0
            limit = self._get(Item.CURRENT_LIMIT) * unit
            current = max(-limit, min(limit, self._get(Item.GOAL_CURRENT) * unit))
            duty = direction * current * model.torque_n_m_per_a / stall + omega / no_load
        else:
            duty = direction * self._get(Item.GOAL_PWM) * model.pwm_fraction_per_unit
        duty = max(-duty_max, min(duty_max, duty))
        torque = stall * (duty - omega / no_load)
        self._duty = duty
        self._torque_n_m = torque
        self._commanded_velocity_rad_s = 0.0
        acceleration = (
            torque - self.motor.damping_n_m_s_per_rad * omega + self.external_torque_n_m
        ) / self._inertia_kg_m2
        return omega + acceleration * dt_s
