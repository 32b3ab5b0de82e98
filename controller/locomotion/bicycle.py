r"""Bicycle: desired heading and speed → steer torque, pedal forces and rider lean torque.

For every bicycle robot at once (EFFORT mode on ``steer``, ``leg_left``, ``leg_right`` and
``lean``; the ``crank`` is sensed only). Inputs read from the plant's state: roll φ and
heading ψ of the rear frame (``attitude_rpy_rad``), its forward speed
v = v_world · (cos ψ, sin ψ, 0) (``velocity_world_m_s``), its roll rate φ̇ = ω_world ·
(cos ψ, sin ψ, 0), and the positions and velocities of the ``steer``, ``crank`` and ``lean``
joints. Angles follow :mod:`herdsman.sim_backend.characters.bicycle`: a positive roll leans right, a
positive steer angle turns left, the crank angle θ_c is 0 with the left pedal at top dead
centre and grows pedalling forward.

Speed: crank torque and pedal forces (the paper's law)
------------------------------------------------------

* Crank torque ``τ_c = k (v_d − v) + k_i ∫(v_d − v) dt``, clipped to ±τ_max. The paper
  prints τ = k (v − v_d); a positive crank torque drives the bicycle forward, so the sign
  here is the one that drives v toward v_d (a bicycle slower than desired pedals harder).
  The integral term is an addition to the paper's proportional law: a fixed-gear bicycle
  needs a steady torque against rolling resistance, air drag and hills, and the integral
  supplies it without a steady speed error. It is frozen while τ_c is saturated (no wind-up)
  and its contribution is bounded by τ_max.
* Crank-angle weight ``w = (sin θ_c + 1) / 2 ∈ [0, 1]``: 1 with the left pedal forward and
  level (θ_c = π/2), where a downward push makes the most torque, 0 half a turn later.
* Pedal forces (legs push, never pull: each is clipped to [0, limit]): for τ_c ≥ 0 the
  left leg pushes ``f_l = w τ_c / l`` and the right leg the complementary phase
  ``f_r = (1 − w) τ_c / l`` (l the crank length); for τ_c < 0 (too fast) the weights swap,
  so the leg on the *rising* pedal pushes and brakes the fixed gear: ``f_l = (1 − w)|τ_c|/l``,
  ``f_r = w |τ_c| / l``. Averaged over a crank turn the pushes make about τ_c / 2 of crank
  torque (a leg's force along the leg is only partly tangential); the speed loop closes
  around that.

Heading and balance: steer torque
---------------------------------

A bicycle turns by leaning, and leans by steering (it steers "into the fall"):

1. yaw-rate demand ``ψ̇_d = clip(k_ψ · wrap_angle(ψ_d − ψ), ±max_turn_rate)`` (the robot's limit;
   a proportional loop lags a steadily turning course by ψ̇/k_ψ, so k_ψ = 1.5/s keeps a
   rider within about a metre of its lane through the course's bends at 6 m/s);
2. roll for that turn in steady state ``φ_d = clip(−atan(v ψ̇_d / g), ±φ_max)`` (a left turn,
   ψ̇_d > 0, needs a left lean, φ < 0);
3. steer angle that balances it: the kinematic steer of the turn plus roll feedback,
   ``δ_d = clip(w_b ψ̇_d / (v cos λ) − k_φ (φ − φ_d) − k_φ̇ φ̇, ±δ_max)``, with gains
   scheduled on speed as the roll dynamics are, ``k_φ = c_φ g w_b / v²`` and
   ``k_φ̇ = c_φ̇ w_b / v²`` (w_b the wheelbase, λ the steer-axis tilt; c_φ > 1 is how many
   times stronger than the bare capsize-balancing gain the roll loop is). Falling right
   (φ > φ_d) steers right, which brings the wheels back under the rider;
4. steer torque from the joint PD (:func:`herdsman.controller.joint.pd_efforts`):
   ``τ_s = K_s (δ_d − δ) − B_s δ̇``, clipped to the steer's effort limit.

Speeds below ``min_control_speed_m_s`` are taken as that speed in these formulas (the
gains would grow without bound; a bicycle that slow cannot be balanced by steering anyway).

Rider lean
----------

The rider holds the torso in line with the frame: ``τ_lean = K_l (0 − lean) − B_l leaṅ``
(joint PD), so the rider is a rigid load on the frame, as the Whipple model assumes.

Never NaN
---------

A robot whose state (roll, heading, speed, roll rate or a joint) is not finite gets zero
efforts on all its joints. A desired heading that is not finite is replaced by the current
heading and a desired speed that is not finite by the current speed: the bicycle keeps
balancing and coasts straight (stopping a bicycle is falling over).

Cost
----

Each bicycle may have its own gains (:class:`BicycleLocomotion` takes one set for all or
one per robot): they are packed once into a table the compiled pass reads row by row.

The laws run as one compiled pass over the bicycles per tick (numba, the PD law of
:func:`herdsman.controller.joint.pd_efforts` inlined): for a handful of riders the same laws
as whole-array numpy operations cost many times as much, a noticeable part of the whole
loop at 1 kHz physics (``benchmarks/bicycles.py`` measures it).
``tests/locomotion/test_bicycle_kernel.py`` keeps that numpy formulation and checks that
both agree.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.compiled import compiled, wrap_angle
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    CommandMode,
    FloatArray,
    Int8Array,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.locomotion._indexing import gain_table, model_joints, robot_gains
from herdsman.controller.locomotion._scalar import clip, pd_effort
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import BICYCLE, CRANK, LEAN, LEG_LEFT, LEG_RIGHT, STEER

__all__ = ["BicycleGains", "BicycleLocomotion", "pedal_forces"]

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, kw_only=True)
class BicycleGains:
    """Gains and geometry of the bicycle controller (module docstring gives the laws).

    The geometry defaults are those of the ``road`` bicycle of ``config/data/bicycles.toml``
    (the benchmark's wheelbase and steer-axis tilt, a 170 mm crank); a test keeps them equal.

    Attributes:
        speed_gain_n_m_s: k, crank torque per m/s of speed error (N·m·s/m).
        speed_integral_gain_n_m: k_i, crank torque per metre of integrated speed error (N·m/m).
        crank_torque_limit_n_m: τ_max, largest crank torque asked of the legs (N·m).
        heading_gain_per_s: k_ψ, yaw-rate demand per rad of heading error (1/s).
        max_roll_rad: φ_max, largest roll the turn demand may ask for (rad).
        roll_gain: c_φ, roll-loop strength as a multiple of the capsize-balancing gain (–).
        roll_rate_gain_m_s: c_φ̇, roll-rate gain, k_φ̇ = c_φ̇ w_b / v² (m/s).
        max_steer_rad: δ_max, largest steer angle the balance loop asks for (rad).
        min_control_speed_m_s: Speed floor of the speed-scheduled formulas (m/s).
        steer_stiffness_n_m_rad: K_s (N·m/rad).
        steer_damping_n_m_s_rad: B_s (N·m·s/rad).
        lean_stiffness_n_m_rad: K_l (N·m/rad).
        lean_damping_n_m_s_rad: B_l (N·m·s/rad).
        crank_length_m: l (m).
        wheelbase_m: w_b (m).
        steer_axis_tilt_rad: λ (rad).

    Raises:
        ValueError: a value that is not finite, or not positive where it must be.
    """

    speed_gain_n_m_s: float = 60.0
    speed_integral_gain_n_m: float = 30.0
    crank_torque_limit_n_m: float = 200.0
    heading_gain_per_s: float = 1.5
    max_roll_rad: float = 0.4
    roll_gain: float = 3.0
    roll_rate_gain_m_s: float = 6.0
    max_steer_rad: float = 0.5
    min_control_speed_m_s: float = 2.0
    steer_stiffness_n_m_rad: float = 40.0
    steer_damping_n_m_s_rad: float = 3.0
    lean_stiffness_n_m_rad: float = 600.0
    lean_damping_n_m_s_rad: float = 80.0
    crank_length_m: float = 0.17
    wheelbase_m: float = 1.02
    steer_axis_tilt_rad: float = math.pi / 10.0

    def __post_init__(self) -> None:
        non_negative = ("speed_integral_gain_n_m", "roll_rate_gain_m_s", "steer_axis_tilt_rad")
        for name, value in vars(self).items():
            if not math.isfinite(value):
                raise ValueError(f"BicycleGains.{name} must be finite, got {value}")
            if name in non_negative:
                if value < 0.0:
                    raise ValueError(f"BicycleGains.{name} must be ≥ 0, got {value}")
            elif value <= 0.0:
                raise ValueError(f"BicycleGains.{name} must be > 0, got {value}")
        if self.steer_axis_tilt_rad >= math.pi / 2.0:
            raise ValueError("BicycleGains.steer_axis_tilt_rad must be below π/2")


def pedal_forces(
    crank_torque_n_m: FloatArray,
    crank_angle_rad: FloatArray,
    *,
    crank_length_m: float,
    left_limit_n: FloatArray,
    right_limit_n: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The paper's crank-angle-weighted pedal forces for a desired crank torque.

    Args:
        crank_torque_n_m: (R,) desired crank torque τ_c (N·m); positive drives forward.
        crank_angle_rad: (R,) crank angle θ_c from the left pedal's top dead centre (rad).
        crank_length_m: Crank arm length l (m).
        left_limit_n: (R,) largest push of each left leg (N).
        right_limit_n: (R,) largest push of each right leg (N).

    Returns:
        ``(f_left, f_right)``, (R,) each in [0, limit] (N): legs push, never pull.
    """
    weight = 0.5 * (np.sin(crank_angle_rad) + 1.0)
    forward = crank_torque_n_m >= 0.0
    left_share = np.where(forward, weight, 1.0 - weight)
    magnitude = np.abs(crank_torque_n_m) / crank_length_m
    left = np.clip(left_share * magnitude, 0.0, left_limit_n)
    right = np.clip((1.0 - left_share) * magnitude, 0.0, right_limit_n)
    return left, right


# Rows of the kernel's index table, per-bicycle parameter table and memory table.
_I_ROBOT, _I_STEER, _I_CRANK, _I_LEFT, _I_RIGHT, _I_LEAN = range(6)
_N_INDEX: Final = 6
_P_LEFT_LIMIT, _P_RIGHT_LIMIT, _P_TURN_RATE, _P_STEER_LIMIT, _P_LEAN_LIMIT = range(5)
_N_PARAMETERS: Final = 5
_M_INTEGRAL, _M_CRANK_TORQUE, _M_ROLL_TARGET, _M_STEER_TARGET = range(4)
_N_MEMORY: Final = 4
# Gains, in this order, in each row of the kernel's (R, G) gain table.
_GAIN_FIELDS: Final = (
    "speed_gain_n_m_s",
    "speed_integral_gain_n_m",
    "crank_torque_limit_n_m",
    "heading_gain_per_s",
    "max_roll_rad",
    "roll_gain",
    "roll_rate_gain_m_s",
    "max_steer_rad",
    "min_control_speed_m_s",
    "steer_stiffness_n_m_rad",
    "steer_damping_n_m_s_rad",
    "lean_stiffness_n_m_rad",
    "lean_damping_n_m_s_rad",
    "crank_length_m",
    "wheelbase_m",
    "steer_axis_tilt_rad",
)
_EFFORT: Final = int(CommandMode.EFFORT)


@compiled
def _bicycle_kernel(
    dt_s: float,
    attitude_rpy_rad: FloatArray,
    velocity_world_m_s: FloatArray,
    angular_velocity_world_rad_s: FloatArray,
    joint_position: FloatArray,
    joint_velocity: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    index: IntArray,
    gains: FloatArray,
    parameters: FloatArray,
    memory: FloatArray,
    mode: Int8Array,
    value: FloatArray,
) -> None:
    """The module docstring's laws for every bicycle; writes ``mode``/``value`` in place.

    ``gains`` is (R, G): row r holds bicycle r's gains, in the order of ``_GAIN_FIELDS``.
    """
    for r in range(index.shape[1]):
        speed_gain, integral_gain, torque_limit = gains[r, 0], gains[r, 1], gains[r, 2]
        heading_gain, max_roll, roll_gain_factor, roll_rate_factor = (
            gains[r, 3],
            gains[r, 4],
            gains[r, 5],
            gains[r, 6],
        )
        max_steer, min_speed = gains[r, 7], gains[r, 8]
        steer_k, steer_b, lean_k, lean_b = gains[r, 9], gains[r, 10], gains[r, 11], gains[r, 12]
        crank_length, wheelbase, tilt = gains[r, 13], gains[r, 14], gains[r, 15]
        cos_tilt = math.cos(tilt)
        robot = index[_I_ROBOT, r]
        steer_joint, crank_joint = index[_I_STEER, r], index[_I_CRANK, r]
        left_joint, right_joint, lean_joint = (
            index[_I_LEFT, r],
            index[_I_RIGHT, r],
            index[_I_LEAN, r],
        )
        roll = attitude_rpy_rad[robot, 0]
        yaw = attitude_rpy_rad[robot, 2]
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        speed = velocity_world_m_s[robot, 0] * cos_yaw + velocity_world_m_s[robot, 1] * sin_yaw
        roll_rate = (
            angular_velocity_world_rad_s[robot, 0] * cos_yaw
            + angular_velocity_world_rad_s[robot, 1] * sin_yaw
        )
        steer, steer_rate = joint_position[steer_joint], joint_velocity[steer_joint]
        lean, lean_rate = joint_position[lean_joint], joint_velocity[lean_joint]
        crank = joint_position[crank_joint]
        ok = (
            math.isfinite(roll)
            and math.isfinite(yaw)
            and math.isfinite(speed)
            and math.isfinite(roll_rate)
            and math.isfinite(steer)
            and math.isfinite(steer_rate)
            and math.isfinite(lean)
            and math.isfinite(lean_rate)
            and math.isfinite(crank)
        )
        if not ok:
            # Sanitised: the formulas stay finite; the efforts are zeroed at the end.
            roll, yaw, speed, roll_rate, crank = 0.0, 0.0, 0.0, 0.0, 0.0
        heading_d = heading_rad[robot]
        if not math.isfinite(heading_d):
            heading_d = yaw
        speed_d = speed_m_s[robot]
        if not math.isfinite(speed_d):
            speed_d = speed

        # Speed: crank torque with a bounded, non-winding integral; then the leg pushes.
        error = speed_d - speed
        proportional = speed_gain * error
        if integral_gain > 0.0:
            bound = torque_limit / integral_gain
            candidate = clip(memory[_M_INTEGRAL, r] + error * dt_s, -bound, bound)
            if ok and abs(proportional + integral_gain * candidate) < torque_limit:
                memory[_M_INTEGRAL, r] = candidate
        torque = clip(
            proportional + integral_gain * memory[_M_INTEGRAL, r], -torque_limit, torque_limit
        )
        if not ok:
            torque = 0.0
        weight = 0.5 * (math.sin(crank) + 1.0)
        left_share = weight if torque >= 0.0 else 1.0 - weight
        magnitude = abs(torque) / crank_length
        left = clip(left_share * magnitude, 0.0, parameters[_P_LEFT_LIMIT, r])
        right = clip((1.0 - left_share) * magnitude, 0.0, parameters[_P_RIGHT_LIMIT, r])

        # Heading → yaw rate → roll for the turn → steer angle that balances it.
        control_speed = speed if speed >= min_speed else min_speed
        heading_error = wrap_angle(wrap_angle(heading_d) - wrap_angle(yaw))
        turn_rate = parameters[_P_TURN_RATE, r]
        yaw_rate_d = clip(heading_gain * heading_error, -turn_rate, turn_rate)
        roll_d = clip(-math.atan(control_speed * yaw_rate_d / GRAVITY_M_S2), -max_roll, max_roll)
        inverse_speed_squared = 1.0 / (control_speed * control_speed)
        roll_gain = roll_gain_factor * GRAVITY_M_S2 * wheelbase * inverse_speed_squared
        roll_rate_gain = roll_rate_factor * wheelbase * inverse_speed_squared
        steer_feedforward = wheelbase * yaw_rate_d / (control_speed * cos_tilt)
        steer_d = clip(
            steer_feedforward - roll_gain * (roll - roll_d) - roll_rate_gain * roll_rate,
            -max_steer,
            max_steer,
        )
        steer_torque = pd_effort(
            steer_k, steer_b, parameters[_P_STEER_LIMIT, r], steer_d, steer, steer_rate, 0.0
        )
        lean_torque = pd_effort(
            lean_k, lean_b, parameters[_P_LEAN_LIMIT, r], 0.0, lean, lean_rate, 0.0
        )
        memory[_M_CRANK_TORQUE, r] = torque
        memory[_M_ROLL_TARGET, r] = roll_d
        memory[_M_STEER_TARGET, r] = steer_d
        if not ok:
            steer_torque, left, right, lean_torque = 0.0, 0.0, 0.0, 0.0
        for joint, effort in (
            (steer_joint, steer_torque),
            (left_joint, left),
            (right_joint, right),
            (lean_joint, lean_torque),
        ):
            mode[joint] = _EFFORT
            value[joint] = effort


@functools.cache
def _warm_kernel() -> None:
    """Load the kernel once per process, with a tick's argument types and no bicycles."""
    no_robots, no_joints = np.zeros((0, 3)), np.zeros(0)
    _bicycle_kernel(
        0.0,
        no_robots,
        no_robots,
        no_robots,
        no_joints,
        no_joints,
        no_joints,
        no_joints,
        np.zeros((_N_INDEX, 0), dtype=np.intp),
        np.zeros((0, len(_GAIN_FIELDS))),
        np.zeros((_N_PARAMETERS, 0)),
        np.zeros((_N_MEMORY, 0)),
        np.zeros(0, dtype=np.int8),
        no_joints,
    )


class BicycleLocomotion:
    """Steer, pedal and lean efforts for the bicycle robots of a spec.

    One compiled pass over the bicycles per tick (numba; the first use after installing
    or editing this module compiles it, later processes load it from ``__pycache__``).

    Args:
        spec: The plant's spec; its ``bicycle`` robots are driven.
        gains: Gains and geometry: None for the defaults (the ``road`` bicycle's), one set
            for every bicycle, or a sequence with one set per robot of the spec (N entries;
            those of robots that are not bicycles are not read), so that riders of one
            group can have different gains.

    Raises:
        SpecError: a bicycle robot without one of the joints ``steer``, ``crank``,
            ``leg_left``, ``leg_right``, ``lean``.
        ValueError: a sequence of gains without one entry per robot of the spec.
        TypeError: a bicycle's entry of the sequence is not a :class:`BicycleGains`.
    """

    def __init__(
        self,
        spec: PlantSpec,
        *,
        gains: BicycleGains | Sequence[BicycleGains] | None = None,
    ) -> None:
        self._spec = spec
        robots = spec.robots_with_model(BICYCLE)
        self._robots = robots
        self._robot_gains = robot_gains(spec, robots, gains, BicycleGains(), "gains")
        steer = model_joints(spec, robots, STEER, BICYCLE)
        crank = model_joints(spec, robots, CRANK, BICYCLE)
        left = model_joints(spec, robots, LEG_LEFT, BICYCLE)
        right = model_joints(spec, robots, LEG_RIGHT, BICYCLE)
        lean = model_joints(spec, robots, LEAN, BICYCLE)
        n = robots.size
        self._index = np.ascontiguousarray(
            np.stack((robots, steer, crank, left, right, lean)), np.intp
        )
        self._gain_table = gain_table(self._robot_gains, _GAIN_FIELDS)
        parameters = np.empty((_N_PARAMETERS, n))
        parameters[_P_LEFT_LIMIT] = spec.joint_effort_limit[left]
        parameters[_P_RIGHT_LIMIT] = spec.joint_effort_limit[right]
        parameters[_P_TURN_RATE] = spec.max_turn_rate_rad_s[robots]
        parameters[_P_STEER_LIMIT] = spec.joint_effort_limit[steer]
        parameters[_P_LEAN_LIMIT] = spec.joint_effort_limit[lean]
        self._parameters = parameters
        self._memory = np.zeros((_N_MEMORY, n))
        self._last_time_s = math.nan
        _warm_kernel()

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots this controller drives."""
        return self._robots

    @property
    def gains(self) -> BicycleGains:
        """The gains every bicycle uses (the defaults when the spec has no bicycles).

        Raises:
            ValueError: the bicycles have different gains (see :attr:`robot_gains`).
        """
        if not self._robot_gains:
            return BicycleGains()
        first = self._robot_gains[0]
        if any(entry != first for entry in self._robot_gains):
            raise ValueError("the bicycles have different gains; see robot_gains")
        return first

    @property
    def robot_gains(self) -> tuple[BicycleGains, ...]:
        """(R,) gains of each bicycle, in the order of :attr:`robot_indices`."""
        return self._robot_gains

    @property
    def crank_torque_n_m(self) -> FloatArray:
        """(R,) crank torque τ_c asked for at the last :meth:`write` (N·m), a copy."""
        row: FloatArray = self._memory[_M_CRANK_TORQUE].copy()
        return row

    @property
    def roll_target_rad(self) -> FloatArray:
        """(R,) roll φ_d asked for at the last :meth:`write` (rad), a copy."""
        row: FloatArray = self._memory[_M_ROLL_TARGET].copy()
        return row

    @property
    def steer_target_rad(self) -> FloatArray:
        """(R,) steer angle δ_d asked for at the last :meth:`write` (rad), a copy."""
        row: FloatArray = self._memory[_M_STEER_TARGET].copy()
        return row

    def reset(self) -> None:
        """Forget the speed integrals (e.g. after the plant is reactivated)."""
        self._memory[_M_INTEGRAL] = 0.0
        self._last_time_s = math.nan

    def reset_robots(self, robot_indices: IntArray) -> None:
        """Forget the speed integrals and last targets of some bicycles.

        For a bicycle the plant just set rolling upright (a simulation that switched it
        to its articulated model): its controller starts as a new one's.

        Args:
            robot_indices: Indices, in the spec, of robots to reset; those that are not
                bicycles are ignored.
        """
        rows = np.flatnonzero(np.isin(self._robots, robot_indices))
        self._memory[:, rows] = 0.0

    def _step_s(self, time_s: float) -> float:
        """Time since the last write; 0 on the first, after a jump back or a long gap."""
        last, self._last_time_s = self._last_time_s, time_s
        step = time_s - last
        return step if math.isfinite(step) and 0.0 < step <= 1.0 else 0.0

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write EFFORT commands for this controller's joints into ``commands``.

        Args:
            state: State of the whole group.
            desired: Desired velocity of every robot of the spec.
            commands: Commands of the whole plant, (J,), modified in place. The crank
                joints are left as they are (they take no command).

        Raises:
            SpecError: ``state``, ``desired`` or ``commands`` do not have the spec's
                robots and joints (the compiled pass does not check bounds).
        """
        n, j = self._spec.n_robots, self._spec.n_joints
        robot_shape = (n, 3)
        if (
            state.attitude_rpy_rad.shape != robot_shape
            or state.velocity_world_m_s.shape != robot_shape
            or state.angular_velocity_world_rad_s.shape != robot_shape
            or state.joint_position.shape != (j,)
            or state.joint_velocity.shape != (j,)
            or desired.heading_rad.shape != (n,)
            or desired.speed_m_s.shape != (n,)
            or commands.mode.shape != (j,)
            or commands.value.shape != (j,)
        ):
            raise SpecError(
                f"bicycle locomotion needs the state, desired velocities and commands of "
                f"{n} robots and {j} joints"
            )
        dt = self._step_s(float(state.time_s))
        if self._robots.size == 0:
            return
        _bicycle_kernel(
            dt,
            state.attitude_rpy_rad,
            state.velocity_world_m_s,
            state.angular_velocity_world_rad_s,
            state.joint_position,
            state.joint_velocity,
            desired.heading_rad,
            desired.speed_m_s,
            self._index,
            self._gain_table,
            self._parameters,
            self._memory,
            commands.mode,
            commands.value,
        )
