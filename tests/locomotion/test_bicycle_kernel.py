"""The compiled bicycle controller against its whole-array numpy formulation.

:class:`herdsman.controller.locomotion.bicycle.BicycleLocomotion` runs its laws as one numba pass
over the bicycles. :class:`NumpyBicycle` below is the same laws written as whole-array
numpy operations (the controller's first implementation, kept as the reference): along
random and adversarial states, over many ticks (the speed integral is memory), both must
write the same commands and report the same targets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.joint import JointGains, pd_efforts
from herdsman.controller.locomotion.bicycle import (
    GRAVITY_M_S2,
    BicycleGains,
    BicycleLocomotion,
    pedal_forces,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import BICYCLE, CRANK, LEAN, LEG_LEFT, LEG_RIGHT, STEER
from tests.locomotion.test_bicycle_locomotion import spec_of

# The laws' results agree to rounding: numpy's vectorised sin/atan and libm's may differ
# in the last bit.
TOLERANCE = 1e-9


class NumpyBicycle:
    """The controller's laws as whole-array numpy operations (the reference)."""

    def __init__(self, spec: PlantSpec, gains: BicycleGains) -> None:
        self.gains = gains
        robots = spec.robots_with_model(BICYCLE)
        self.robots = robots
        self.steer = spec.joint_indices(STEER)[robots]
        self.crank = spec.joint_indices(CRANK)[robots]
        self.left = spec.joint_indices(LEG_LEFT)[robots]
        self.right = spec.joint_indices(LEG_RIGHT)[robots]
        self.lean = spec.joint_indices(LEAN)[robots]
        n = robots.size
        g = gains
        self.pd_gains = JointGains(
            stiffness=np.concatenate(
                [np.full(n, g.steer_stiffness_n_m_rad), np.full(n, g.lean_stiffness_n_m_rad)]
            ),
            damping=np.concatenate(
                [np.full(n, g.steer_damping_n_m_s_rad), np.full(n, g.lean_damping_n_m_s_rad)]
            ),
            effort_limit=spec.joint_effort_limit[np.concatenate([self.steer, self.lean])],
        )
        self.left_limit = spec.joint_effort_limit[self.left]
        self.right_limit = spec.joint_effort_limit[self.right]
        self.turn_rate = spec.max_turn_rate_rad_s[robots]
        self.integral = np.zeros(n)
        self.last_time_s = math.nan
        self.crank_torque = np.zeros(n)
        self.roll_target = np.zeros(n)
        self.steer_target = np.zeros(n)

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        # Huge finite inputs (1e300 m/s) overflow to inf on the way, as in the kernel.
        with np.errstate(all="ignore"):
            self._write(state, desired, commands)

    def _write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        g, robots = self.gains, self.robots
        last, self.last_time_s = self.last_time_s, float(state.time_s)
        step = float(state.time_s) - last
        dt = step if math.isfinite(step) and 0.0 < step <= 1.0 else 0.0
        attitude = state.attitude_rpy_rad[robots]
        roll, yaw = attitude[:, 0], attitude[:, 2]
        cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
        velocity = state.velocity_world_m_s[robots]
        omega = state.angular_velocity_world_rad_s[robots]
        speed = velocity[:, 0] * cos_yaw + velocity[:, 1] * sin_yaw
        roll_rate = omega[:, 0] * cos_yaw + omega[:, 1] * sin_yaw
        q, dq = state.joint_position, state.joint_velocity
        steer, steer_rate = q[self.steer], dq[self.steer]
        lean, lean_rate = q[self.lean], dq[self.lean]
        crank = q[self.crank]
        ok: BoolArray = (
            np.isfinite(roll)
            & np.isfinite(yaw)
            & np.isfinite(speed)
            & np.isfinite(roll_rate)
            & np.isfinite(steer)
            & np.isfinite(steer_rate)
            & np.isfinite(lean)
            & np.isfinite(lean_rate)
            & np.isfinite(crank)
        )
        roll = np.where(ok, roll, 0.0)
        yaw = np.where(ok, yaw, 0.0)
        speed = np.where(ok, speed, 0.0)
        roll_rate = np.where(ok, roll_rate, 0.0)
        crank = np.where(ok, crank, 0.0)
        heading_d = desired.heading_rad[robots]
        heading_d = np.where(np.isfinite(heading_d), heading_d, yaw)
        speed_d = desired.speed_m_s[robots]
        speed_d = np.where(np.isfinite(speed_d), speed_d, speed)
        error = speed_d - speed
        proportional = g.speed_gain_n_m_s * error
        limit = g.crank_torque_limit_n_m
        if g.speed_integral_gain_n_m > 0.0:
            bound = limit / g.speed_integral_gain_n_m
            candidate = np.clip(self.integral + error * dt, -bound, bound)
            unsaturated = np.abs(proportional + g.speed_integral_gain_n_m * candidate) < limit
            self.integral = np.where(ok & unsaturated, candidate, self.integral)
        torque = np.clip(proportional + g.speed_integral_gain_n_m * self.integral, -limit, limit)
        torque = np.where(ok, torque, 0.0)
        left, right = pedal_forces(
            torque,
            crank,
            crank_length_m=g.crank_length_m,
            left_limit_n=self.left_limit,
            right_limit_n=self.right_limit,
        )
        control_speed = np.maximum(speed, g.min_control_speed_m_s)
        heading_error = wrap_angles(wrap_angles(heading_d) - wrap_angles(yaw))
        yaw_rate_d = np.clip(g.heading_gain_per_s * heading_error, -self.turn_rate, self.turn_rate)
        roll_d = np.clip(
            -np.arctan(control_speed * yaw_rate_d / GRAVITY_M_S2), -g.max_roll_rad, g.max_roll_rad
        )
        inverse_speed_squared = 1.0 / (control_speed * control_speed)
        roll_gain = g.roll_gain * GRAVITY_M_S2 * g.wheelbase_m * inverse_speed_squared
        roll_rate_gain = g.roll_rate_gain_m_s * g.wheelbase_m * inverse_speed_squared
        steer_feedforward = (
            g.wheelbase_m * yaw_rate_d / (control_speed * math.cos(g.steer_axis_tilt_rad))
        )
        steer_d = np.clip(
            steer_feedforward - roll_gain * (roll - roll_d) - roll_rate_gain * roll_rate,
            -g.max_steer_rad,
            g.max_steer_rad,
        )
        pd = pd_efforts(
            self.pd_gains,
            target_position=np.concatenate([steer_d, np.zeros_like(lean)]),
            position=np.concatenate([steer, lean]),
            velocity=np.concatenate([steer_rate, lean_rate]),
        )
        n = steer_d.size
        self.crank_torque, self.roll_target, self.steer_target = torque, roll_d, steer_d
        for joints, value in (
            (self.steer, np.where(ok, pd[:n], 0.0)),
            (self.left, np.where(ok, left, 0.0)),
            (self.right, np.where(ok, right, 0.0)),
            (self.lean, np.where(ok, pd[n:], 0.0)),
        ):
            commands.mode[joints] = CommandMode.EFFORT
            commands.value[joints] = value


def random_state(
    spec: PlantSpec, rng: np.random.Generator, time_s: float, *, adversarial: bool
) -> tuple[PlantState, DesiredVelocity]:
    n, j = spec.n_robots, spec.n_joints
    attitude = rng.normal(0.0, 0.3, (n, 3))
    attitude[:, 2] = rng.uniform(-4.0, 4.0, n)  # beyond ±π too: the wrap is exercised
    velocity = rng.normal(0.0, 4.0, (n, 3))
    omega = rng.normal(0.0, 1.0, (n, 3))
    position = rng.normal(0.0, 1.0, j) * 3.0
    joint_velocity = rng.normal(0.0, 2.0, j)
    heading = rng.uniform(-7.0, 7.0, n)
    speed = rng.uniform(-1.0, 12.0, n)
    if adversarial:
        for array in (attitude, velocity, omega, position, joint_velocity, heading, speed):
            flat = array.reshape(-1)
            hit = rng.random(flat.size) < 0.15
            flat[hit] = rng.choice(np.array([np.nan, np.inf, -np.inf, 1e12, -1e300]), hit.sum())
    state = PlantState(
        time_s=time_s,
        position_world_m=np.zeros((n, 3)),
        attitude_rpy_rad=attitude,
        velocity_world_m_s=velocity,
        angular_velocity_world_rad_s=omega,
        joint_position=position,
        joint_velocity=joint_velocity,
        joint_effort=np.zeros(j),
        health=np.full(n, Health.OK, dtype=np.int8),
        health_reason=("",) * n,
        last_good_time_s=np.zeros(n),
    )
    return state, DesiredVelocity(heading, speed)


def assert_same(a: FloatArray, b: FloatArray) -> None:
    np.testing.assert_allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE)


@pytest.mark.parametrize("adversarial", [False, True])
@pytest.mark.parametrize(
    "gains",
    [BicycleGains(), BicycleGains(speed_integral_gain_n_m=0.0, crank_torque_limit_n_m=20.0)],
)
def test_compiled_controller_writes_what_the_numpy_laws_write(
    adversarial: bool, gains: BicycleGains
) -> None:
    spec = spec_of(5, with_wheeled=True)
    compiled = BicycleLocomotion(spec, gains=gains)
    reference = NumpyBicycle(spec, gains)
    rng = np.random.default_rng(7 if adversarial else 3)
    for tick in range(300):
        # Mostly 10 ms ticks, with jumps back and long gaps (the integral's dt is then 0).
        time_s = 0.01 * tick if tick % 50 else -1.0 + 3.0 * tick
        state, desired = random_state(spec, rng, time_s, adversarial=adversarial)
        ours, theirs = JointCommands.disabled(spec), JointCommands.disabled(spec)
        compiled.write(state, desired, ours)
        reference.write(state, desired, theirs)
        np.testing.assert_array_equal(ours.mode, theirs.mode)
        assert_same(ours.value, theirs.value)
        assert np.isfinite(ours.value).all()
        assert_same(compiled.crank_torque_n_m, reference.crank_torque)
        assert_same(compiled.roll_target_rad, reference.roll_target)
        assert_same(compiled.steer_target_rad, reference.steer_target)


def test_state_of_another_spec_is_refused() -> None:
    controller = BicycleLocomotion(spec_of(3))
    other = spec_of(2)
    state, desired = random_state(other, np.random.default_rng(0), 0.0, adversarial=False)
    with pytest.raises(Exception, match="bicycle locomotion needs"):
        controller.write(state, desired, JointCommands.disabled(other))
