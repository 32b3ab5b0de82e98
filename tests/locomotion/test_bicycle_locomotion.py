"""The bicycle locomotion controller on synthetic states: its laws, signs and safety."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    CommandMode,
    Health,
    JointCommands,
    JointKind,
    JointSpec,
    MobilityLimits,
    PlantSpec,
    PlantState,
    RobotSpec,
)
from herdsman.controller.locomotion.bicycle import BicycleGains, BicycleLocomotion, pedal_forces
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.characters.bicycle_parameters import load_bicycle

LIMITS = {"steer": 40.0, "leg_left": 1000.0, "leg_right": 800.0, "lean": 300.0}


def bicycle(name: str) -> RobotSpec:
    return RobotSpec(
        name=name,
        robot_type="bicycle_human",
        model="bicycle",
        group="g",
        backend="mujoco",
        radius_m=1.0,
        limits=MobilityLimits(max_speed_m_s=9.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=0.4),
        mass_kg=90.0,
        drive_effort_limit=40.0,
        joint_effort_limits=dict(LIMITS),
    )


def wheeled(name: str) -> RobotSpec:
    return RobotSpec(
        name=name,
        robot_type="diff_drive",
        model="diff_drive",
        group="g",
        backend="sim",
        radius_m=0.3,
        limits=MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=2.0),
        wheel_radius_m=0.1,
        track_width_m=0.4,
    )


def spec_of(n_bicycles: int, *, with_wheeled: bool = False) -> PlantSpec:
    robots = [bicycle(f"b{i}") for i in range(n_bicycles)]
    if with_wheeled:
        robots.insert(1, wheeled("w"))
    return build_spec(robots)


def state_of(
    spec: PlantSpec,
    *,
    time_s: float = 0.0,
    roll_rad: float = 0.0,
    yaw_rad: float = 0.0,
    speed_m_s: float = 5.0,
    roll_rate_rad_s: float = 0.0,
    joints: dict[str, float] | None = None,
) -> PlantState:
    n, j = spec.n_robots, spec.n_joints
    attitude = np.zeros((n, 3))
    attitude[:, 0] = roll_rad
    attitude[:, 2] = yaw_rad
    velocity = np.zeros((n, 3))
    velocity[:, 0] = speed_m_s * math.cos(yaw_rad)
    velocity[:, 1] = speed_m_s * math.sin(yaw_rad)
    omega = np.zeros((n, 3))
    omega[:, 0] = roll_rate_rad_s * math.cos(yaw_rad)
    omega[:, 1] = roll_rate_rad_s * math.sin(yaw_rad)
    position = np.zeros(j)
    for name, value in (joints or {}).items():
        index = spec.joint_indices(name)
        position[index[index >= 0]] = value
    return PlantState(
        time_s=time_s,
        position_world_m=np.zeros((n, 3)),
        attitude_rpy_rad=attitude,
        velocity_world_m_s=velocity,
        angular_velocity_world_rad_s=omega,
        joint_position=position,
        joint_velocity=np.zeros(j),
        joint_effort=np.zeros(j),
        health=np.full(n, Health.OK, dtype=np.int8),
        health_reason=("",) * n,
        last_good_time_s=np.zeros(n),
    )


def desired_of(
    spec: PlantSpec, *, heading_rad: float = 0.0, speed_m_s: float = 5.0
) -> DesiredVelocity:
    n = spec.n_robots
    return DesiredVelocity(np.full(n, heading_rad), np.full(n, speed_m_s))


def efforts(
    spec: PlantSpec,
    state: PlantState,
    desired: DesiredVelocity,
    controller: BicycleLocomotion | None = None,
) -> tuple[JointCommands, dict[str, np.ndarray]]:
    controller = controller if controller is not None else BicycleLocomotion(spec)
    commands = JointCommands.disabled(spec)
    controller.write(state, desired, commands)
    robots = controller.robot_indices
    by_joint = {name: commands.value[spec.joint_indices(name)[robots]] for name in LIMITS}
    return commands, by_joint


def test_pedal_forces_follow_the_papers_crank_angle_weight() -> None:
    length = 0.17
    limit = np.full(5, 1e6)
    torque = np.full(5, 34.0)
    angle = np.array([0.0, math.pi / 2, math.pi, 3 * math.pi / 2, math.pi / 6])
    left, right = pedal_forces(
        torque, angle, crank_length_m=length, left_limit_n=limit, right_limit_n=limit
    )
    w = (np.sin(angle) + 1.0) / 2.0
    assert left == pytest.approx(w * 34.0 / length)  # f_l = w τ / l
    assert right == pytest.approx((1.0 - w) * 34.0 / length)  # complementary phase
    # Left pedal forward and level: the left leg does all the work.
    assert (left[1], right[1]) == pytest.approx((200.0, 0.0))
    # Too fast: the leg on the rising pedal pushes (brakes the fixed gear).
    left, right = pedal_forces(
        -torque, angle, crank_length_m=length, left_limit_n=limit, right_limit_n=limit
    )
    assert (left[1], right[1]) == pytest.approx((0.0, 200.0))


@settings(max_examples=200, deadline=None)
@given(
    torque=st.floats(-1e4, 1e4),
    angle=st.floats(-100.0, 100.0),
    left_limit=st.floats(0.0, 2000.0),
    right_limit=st.floats(0.0, 2000.0),
)
def test_legs_push_never_pull_and_stay_within_their_limits(
    torque: float, angle: float, left_limit: float, right_limit: float
) -> None:
    left, right = pedal_forces(
        np.array([torque]),
        np.array([angle]),
        crank_length_m=0.17,
        left_limit_n=np.array([left_limit]),
        right_limit_n=np.array([right_limit]),
    )
    assert 0.0 <= left[0] <= left_limit
    assert 0.0 <= right[0] <= right_limit
    if left[0] < left_limit and right[0] < right_limit:
        assert left[0] + right[0] == pytest.approx(abs(torque) / 0.17)


def test_crank_torque_drives_the_speed_toward_the_desired_speed() -> None:
    spec = spec_of(1)
    at_three_oclock = {"crank": math.pi / 2}
    controller = BicycleLocomotion(spec)
    _, slow = efforts(
        spec,
        state_of(spec, speed_m_s=4.0, joints=at_three_oclock),
        desired_of(spec, speed_m_s=5.0),
        controller,
    )
    assert controller.crank_torque_n_m[0] == pytest.approx(60.0)  # k (v_d − v)
    assert slow["leg_left"][0] == pytest.approx(60.0 / 0.17)
    assert slow["leg_right"][0] == 0.0
    controller = BicycleLocomotion(spec)
    _, fast = efforts(
        spec,
        state_of(spec, speed_m_s=6.0, joints=at_three_oclock),
        desired_of(spec, speed_m_s=5.0),
        controller,
    )
    assert controller.crank_torque_n_m[0] == pytest.approx(-60.0)
    assert fast["leg_left"][0] == 0.0
    assert fast["leg_right"][0] == pytest.approx(60.0 / 0.17)


def test_speed_integral_builds_up_and_is_bounded() -> None:
    spec = spec_of(1)
    gains = BicycleGains(
        speed_gain_n_m_s=10.0, speed_integral_gain_n_m=20.0, crank_torque_limit_n_m=50.0
    )
    controller = BicycleLocomotion(spec, gains=gains)
    torques = []
    for step in range(400):
        efforts(
            spec,
            state_of(spec, time_s=0.01 * step, speed_m_s=4.0),
            desired_of(spec, speed_m_s=5.0),
            controller,
        )
        torques.append(float(controller.crank_torque_n_m[0]))
    assert torques[0] == pytest.approx(10.0)  # the first write has no elapsed time
    assert torques[100] == pytest.approx(10.0 + 20.0 * 1.0, rel=0.02)  # 1 s of 1 m/s error
    assert max(torques) == pytest.approx(50.0)
    # No wind-up: once the error reverses, the torque comes down at once.
    efforts(
        spec, state_of(spec, time_s=4.0, speed_m_s=6.0), desired_of(spec, speed_m_s=5.0), controller
    )
    assert controller.crank_torque_n_m[0] < 50.0 - 10.0
    controller.reset()
    efforts(
        spec, state_of(spec, time_s=5.0, speed_m_s=5.0), desired_of(spec, speed_m_s=5.0), controller
    )
    assert controller.crank_torque_n_m[0] == 0.0


def test_falling_right_steers_right() -> None:
    spec = spec_of(1)
    controller = BicycleLocomotion(spec)
    _, out = efforts(spec, state_of(spec, roll_rad=0.1), desired_of(spec), controller)
    assert controller.steer_target_rad[0] < 0.0
    assert out["steer"][0] < 0.0
    controller = BicycleLocomotion(spec)
    _, out = efforts(spec, state_of(spec, roll_rate_rad_s=-0.5), desired_of(spec), controller)
    assert controller.steer_target_rad[0] > 0.0
    assert out["steer"][0] > 0.0


def test_turning_left_leans_left_by_countersteering_right() -> None:
    spec = spec_of(1)
    controller = BicycleLocomotion(spec)
    efforts(spec, state_of(spec), desired_of(spec, heading_rad=1.0), controller)
    # ψ̇_d = clip(1 · 1 rad, ±0.4) → φ_d = −atan(5 · 0.4 / g).
    assert controller.roll_target_rad[0] == pytest.approx(-math.atan(5.0 * 0.4 / 9.81))
    # Upright, it first steers right so that the bicycle falls into the left lean.
    assert controller.steer_target_rad[0] < 0.0
    # Leaning as wanted, it steers left, into the turn.
    controller = BicycleLocomotion(spec)
    efforts(
        spec,
        state_of(spec, roll_rad=-math.atan(5.0 * 0.4 / 9.81)),
        desired_of(spec, heading_rad=1.0),
        controller,
    )
    expected = 1.02 * 0.4 / (5.0 * math.cos(math.pi / 10))
    assert controller.steer_target_rad[0] == pytest.approx(expected)


def test_rider_holds_the_torso_in_line_with_the_frame() -> None:
    spec = spec_of(1)
    _, out = efforts(spec, state_of(spec, joints={"lean": 0.1}), desired_of(spec))
    assert out["lean"][0] == pytest.approx(-60.0)  # −K_l · 0.1


def test_writes_effort_on_its_joints_only_and_within_limits() -> None:
    spec = spec_of(2, with_wheeled=True)
    commands, out = efforts(spec, state_of(spec, roll_rad=0.6, speed_m_s=0.5), desired_of(spec))
    controller = BicycleLocomotion(spec)
    assert controller.robot_indices.tolist() == [0, 2]
    for name, limit in LIMITS.items():
        index = spec.joint_indices(name)[[0, 2]]
        assert np.all(commands.mode[index] == CommandMode.EFFORT)
        assert np.all(np.abs(out[name]) <= limit)
    assert np.all(commands.mode[spec.joint_indices("crank")[[0, 2]]] == CommandMode.DISABLED)
    wheels = [spec.joint_indices("wheel_left")[1], spec.joint_indices("wheel_right")[1]]
    assert np.all(commands.mode[wheels] == CommandMode.DISABLED)


def test_never_nan() -> None:
    spec = spec_of(3)
    state = state_of(spec, roll_rad=0.05)
    state.attitude_rpy_rad[1, 0] = math.nan
    state.joint_position[spec.joint_indices("steer")[2]] = math.inf
    commands, out = efforts(
        spec, state, DesiredVelocity(np.array([math.nan, 0.0, 0.0]), np.array([5.0, math.nan, 5.0]))
    )
    assert np.all(np.isfinite(commands.value))
    for name in LIMITS:
        assert out[name][1] == 0.0  # bad state: released
        assert out[name][2] == 0.0
    assert out["steer"][0] != 0.0  # robot 0 keeps balancing with a NaN heading
    # NaN desired speed: it coasts (no crank torque) but balances.
    spec = spec_of(1)
    controller = BicycleLocomotion(spec)
    _, out = efforts(
        spec, state_of(spec, roll_rad=0.05), desired_of(spec, speed_m_s=math.nan), controller
    )
    assert controller.crank_torque_n_m[0] == 0.0
    assert out["steer"][0] < 0.0


def test_missing_joint_and_bad_gains_are_refused() -> None:
    robot = bicycle("b0")
    joints = [
        JointSpec(
            name=name,
            robot_index=0,
            kind=JointKind.REVOLUTE,
            modes=frozenset({CommandMode.EFFORT}),
            velocity_limit=0.0,
            effort_limit=1.0,
        )
        for name in ("steer", "crank", "leg_left", "leg_right")
    ]
    with pytest.raises(SpecError, match="without a 'lean' joint"):
        BicycleLocomotion(PlantSpec.build([robot], joints))
    with pytest.raises(ValueError, match="roll_gain"):
        BicycleGains(roll_gain=-1.0)
    with pytest.raises(ValueError, match="finite"):
        BicycleGains(speed_gain_n_m_s=math.inf)


def test_geometry_defaults_are_the_road_bicycles() -> None:
    road = load_bicycle("road")
    gains = BicycleGains()
    assert road.mount is not None
    assert gains.crank_length_m == road.mount.crank_length_m
    assert gains.wheelbase_m == road.wheelbase_m
    assert gains.steer_axis_tilt_rad == pytest.approx(road.steer_axis_tilt_rad)


def test_a_reset_bicycle_forgets_its_integral_and_the_others_keep_theirs() -> None:
    spec = spec_of(2, with_wheeled=True)
    gains = BicycleGains(speed_gain_n_m_s=10.0, speed_integral_gain_n_m=20.0)
    controller = BicycleLocomotion(spec, gains=gains)
    for step in range(101):
        efforts(
            spec,
            state_of(spec, time_s=0.01 * step, speed_m_s=4.0),
            desired_of(spec, speed_m_s=5.0),
            controller,
        )
    np.testing.assert_allclose(controller.crank_torque_n_m, 30.0, rtol=0.02)
    controller.reset_robots(np.array([2]))  # the second bicycle (robot 1 is wheeled)
    assert controller.crank_torque_n_m[1] == 0.0
    efforts(
        spec,
        state_of(spec, time_s=1.02, speed_m_s=5.0),
        desired_of(spec, speed_m_s=5.0),
        controller,
    )
    # At zero error only the integral is left: the first bicycle's, not the second's.
    assert controller.crank_torque_n_m[0] == pytest.approx(20.0, rel=0.02)
    assert controller.crank_torque_n_m[1] == 0.0
