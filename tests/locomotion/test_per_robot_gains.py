"""Locomotion gains per robot: one set for all, or one per robot of the spec.

Same gains given per robot must give the bits of one set given once; different gains
must act on their own robot only, each by its own law.
"""

from __future__ import annotations

import dataclasses
import math
from typing import cast

import numpy as np
import pytest

from herdsman.controller.hal.types import (
    CommandMode,
    Health,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.locomotion import (
    BicycleGains,
    BicycleLocomotion,
    DiffDriveLocomotion,
    HopperGains,
    HopperLocomotion,
    LocomotionController,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import (
    BICYCLE,
    DIFF_DRIVE,
    HOPPER,
    LEG,
    WHEEL_LEFT,
    WHEEL_RIGHT,
    YAW_WHEEL,
    build_spec,
)
from tests.locomotion.hopper_sim import hopper_robot
from tests.locomotion.test_bicycle_locomotion import (
    bicycle,
    desired_of,
    efforts,
    spec_of,
    state_of,
    wheeled,
)

CONTROL_PERIOD_S = 0.002


def mixed_spec() -> PlantSpec:
    """Two each of bicycles, hoppers and differential drives, interleaved."""
    return build_spec(
        [
            bicycle("b0"),
            hopper_robot("h0"),
            wheeled("w0"),
            bicycle("b1"),
            wheeled("w1"),
            hopper_robot("h1"),
        ]
    )


def random_states(spec: PlantSpec, ticks: int, seed: int) -> list[PlantState]:
    """``ticks`` states 2 ms apart with random poses, velocities and joint states.

    Small attitudes and joint angles (the bicycles balance, the hoppers' legs cross the
    stance and flight thresholds), so that every branch of the laws is taken.
    """
    rng = np.random.default_rng(seed)
    n, j = spec.n_robots, spec.n_joints
    legs = spec.joint_indices(LEG)
    legs = legs[legs >= 0]
    states = []
    for k in range(ticks):
        joint_position = rng.uniform(-0.3, 0.3, j)
        # Compressed by 0–8 mm: on both sides of the touchdown and lift-off thresholds.
        joint_position[legs] = spec.joint_position_max[legs] - rng.uniform(0.0, 0.008, legs.size)
        attitude = rng.uniform(-0.2, 0.2, (n, 3))
        attitude[:, 2] = rng.uniform(-math.pi, math.pi, n)
        position = np.zeros((n, 3))
        position[:, 2] = rng.uniform(0.5, 0.9, n)
        states.append(
            PlantState(
                time_s=k * CONTROL_PERIOD_S,
                position_world_m=position,
                attitude_rpy_rad=attitude,
                velocity_world_m_s=rng.uniform(-1.0, 6.0, (n, 3)),
                angular_velocity_world_rad_s=rng.uniform(-0.5, 0.5, (n, 3)),
                joint_position=joint_position,
                joint_velocity=rng.uniform(-1.0, 1.0, j),
                joint_effort=np.zeros(j),
                health=np.full(n, Health.OK, dtype=np.int8),
                health_reason=("",) * n,
                last_good_time_s=np.zeros(n),
            )
        )
    return states


def random_desired(spec: PlantSpec, ticks: int, seed: int) -> list[DesiredVelocity]:
    """``ticks`` random desired headings and speeds."""
    rng = np.random.default_rng(seed)
    n = spec.n_robots
    return [
        DesiredVelocity(rng.uniform(-math.pi, math.pi, n), rng.uniform(0.0, 6.0, n))
        for _ in range(ticks)
    ]


def run_commands(controller: LocomotionController, seed: int = 7) -> list[JointCommands]:
    """The controller's commands along 30 ticks of random states."""
    spec = controller.spec
    states, desired = random_states(spec, 30, seed), random_desired(spec, 30, seed + 1)
    return [controller.commands(s, d) for s, d in zip(states, desired, strict=True)]


def test_the_same_gains_per_robot_give_the_bits_of_one_set() -> None:
    spec = mixed_spec()
    n = spec.n_robots
    once = LocomotionController(spec, heading_gain_per_s=2.0)
    explicit = LocomotionController(
        spec, heading_gain_per_s=2.0, bicycle_gains=BicycleGains(), hopper_gains=HopperGains()
    )
    per_robot = LocomotionController(
        spec,
        heading_gain_per_s=np.full(n, 2.0),
        bicycle_gains=[BicycleGains()] * n,
        hopper_gains=[HopperGains()] * n,
    )
    reference = run_commands(once)
    for other in (explicit, per_robot):
        for expected, actual in zip(reference, run_commands(other), strict=True):
            np.testing.assert_array_equal(actual.mode, expected.mode)
            np.testing.assert_array_equal(actual.value, expected.value)
    # The run reached the interesting parts: efforts on every articulated robot, hoppers in
    # both phases.
    effort_values = np.array([c.value[c.mode == CommandMode.EFFORT] for c in reference])
    assert np.count_nonzero(effort_values) > effort_values.size // 2
    hoppers = next(p for p in per_robot.parts if isinstance(p, HopperLocomotion))
    assert hoppers.robot_indices.tolist() == [1, 5]


def test_a_bicycle_with_double_speed_gain_asks_double_the_crank_torque() -> None:
    spec = spec_of(2)
    eager = dataclasses.replace(BicycleGains(), speed_gain_n_m_s=120.0)
    controller = BicycleLocomotion(spec, gains=[BicycleGains(), eager])
    state = state_of(spec, speed_m_s=4.0, joints={"crank": math.pi / 2})
    _, out = efforts(spec, state, desired_of(spec, speed_m_s=5.0), controller)
    # First tick: no integral yet, so τ_c = k (v_d − v) with each rider's own k.
    assert controller.crank_torque_n_m.tolist() == pytest.approx([60.0, 120.0])
    assert out["leg_left"] == pytest.approx([60.0 / 0.17, 120.0 / 0.17])
    assert controller.robot_gains == (BicycleGains(), eager)
    with pytest.raises(ValueError, match="different gains"):
        _ = controller.gains
    # The first rider's commands are those it gets with the defaults alone.
    _, alone = efforts(spec, state, desired_of(spec, speed_m_s=5.0), BicycleLocomotion(spec))
    for name, values in out.items():
        assert values[0] == alone[name][0], name


def test_bicycles_of_a_mixed_group_take_their_own_entries() -> None:
    spec = spec_of(2, with_wheeled=True)  # b0, w, b1
    slow_heading = dataclasses.replace(BicycleGains(), heading_gain_per_s=0.1)
    controller = LocomotionController(
        spec,
        heading_gain_per_s=np.array([math.nan, 2.0, -1.0]),  # the bicycles' entries unread
        bicycle_gains=[BicycleGains(), BicycleGains(), slow_heading],
    )
    bicycles = next(p for p in controller.parts if isinstance(p, BicycleLocomotion))
    assert bicycles.robot_gains == (BicycleGains(), slow_heading)
    controller.commands(state_of(spec), desired_of(spec, heading_rad=0.2))
    # ψ̇_d = k_ψ · 0.2 rad (within the 0.4 rad/s limit), then φ_d = −atan(v ψ̇_d / g).
    expected = [-math.atan(5.0 * gain * 0.2 / 9.81) for gain in (1.5, 0.1)]
    assert bicycles.roll_target_rad.tolist() == pytest.approx(expected)


@pytest.mark.parametrize("with_bicycle", [False, True], ids=["wheel-pairs", "mixed"])
def test_a_differential_drive_with_double_heading_gain_turns_twice_as_fast(
    with_bicycle: bool,
) -> None:
    # Alone, the wheels are consecutive joint pairs (the kernel's fused store); with a
    # bicycle between them they are scattered.
    robots = (
        [wheeled("w0"), bicycle("b"), wheeled("w1")]
        if with_bicycle
        else [
            wheeled("w0"),
            wheeled("w1"),
        ]
    )
    spec = build_spec(robots)
    wheels = spec.robots_with_model(DIFF_DRIVE)
    gains = np.full(spec.n_robots, math.nan)
    gains[wheels] = [1.0, 2.0]
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=gains)
    assert locomotion.heading_gain_per_s.tolist() == [1.0, 2.0]
    state = state_of(spec, speed_m_s=0.0)
    # A heading error of 0.3 rad on the spot: ω = k · 0.3 (within the 2 rad/s limit), the
    # wheels turn at ∓ω · track / 2 / radius = ∓ω · 2 rad/s per rad/s.
    desired = DesiredVelocity(np.full(spec.n_robots, 0.3), np.zeros(spec.n_robots))
    commands = JointCommands.disabled(spec)
    locomotion.write(state, desired, commands)
    left, right = spec.joint_indices(WHEEL_LEFT)[wheels], spec.joint_indices(WHEEL_RIGHT)[wheels]
    assert commands.value[right].tolist() == pytest.approx([0.3 * 2.0, 0.6 * 2.0])
    assert commands.value[left].tolist() == pytest.approx([-0.3 * 2.0, -0.6 * 2.0])
    wheel_left, wheel_right = locomotion.wheel_speeds(np.zeros(2), np.full(2, 0.3), np.zeros(2))
    np.testing.assert_array_equal(wheel_left, commands.value[left])
    np.testing.assert_array_equal(wheel_right, commands.value[right])


def test_a_hopper_with_double_yaw_stiffness_turns_its_wheel_twice_as_hard() -> None:
    spec = build_spec([hopper_robot("h0"), hopper_robot("h1")])
    stiff = dataclasses.replace(HopperGains(), yaw_stiffness_n_m_rad=6.0)
    locomotion = HopperLocomotion(spec, gains=[HopperGains(), stiff])
    state = state_of(spec, speed_m_s=0.0)
    commands = JointCommands.disabled(spec)
    locomotion.write(state, DesiredVelocity(np.full(2, 0.5), np.zeros(2)), commands)
    # At rest: τ_body = k_ψ · 0.5 rad, and the wheel gets −τ_body (within its 5 N·m).
    wheel = commands.value[spec.joint_indices(YAW_WHEEL)]
    assert wheel.tolist() == pytest.approx([-3.0 * 0.5, -6.0 * 0.5])


def test_hoppers_start_from_their_own_stance_time_and_thrust() -> None:
    spec = build_spec([hopper_robot("h0"), wheeled("w"), hopper_robot("h1")])
    other = dataclasses.replace(HopperGains(), stance_time_s=0.3, thrust_initial_n=50.0)
    controller = LocomotionController(
        spec, heading_gain_per_s=1.0, hopper_gains=[HopperGains(), HopperGains(), other]
    )
    hoppers = next(p for p in controller.parts if isinstance(p, HopperLocomotion))
    assert hoppers.stance_time_s.tolist() == [0.2, 0.3]
    assert hoppers.thrust_n.tolist() == [30.0, 50.0]


def test_per_robot_gains_of_the_wrong_length_or_type_are_refused() -> None:
    spec = mixed_spec()
    with pytest.raises(ValueError, match=r"heading_gain_per_s.*\(6\)"):
        LocomotionController(spec, heading_gain_per_s=[2.0, 2.0])
    with pytest.raises(ValueError, match=r"heading_gain_per_s.*\(6\)"):
        LocomotionController(spec, heading_gain_per_s=np.full((6, 1), 2.0))
    with pytest.raises(ValueError, match=r"bicycle_gains.*\(6\), got 2"):
        LocomotionController(spec, heading_gain_per_s=2.0, bicycle_gains=[BicycleGains()] * 2)
    with pytest.raises(ValueError, match=r"hopper_gains.*\(6\), got 7"):
        LocomotionController(spec, heading_gain_per_s=2.0, hopper_gains=[HopperGains()] * 7)
    with pytest.raises(ValueError, match=r"gains.*\(6\), got 5"):
        BicycleLocomotion(spec, gains=[BicycleGains()] * 5)
    with pytest.raises(ValueError, match=r"gains.*\(6\), got 1"):
        HopperLocomotion(spec, gains=[HopperGains()])
    with pytest.raises(ValueError, match=r"heading_gain_per_s.*\(6\)"):
        DiffDriveLocomotion(spec, heading_gain_per_s=np.ones(5))
    # Robot 1 is a hopper: its entry must be hopper gains.
    wrong = cast("list[HopperGains]", [HopperGains(), BicycleGains(), *[HopperGains()] * 4])
    with pytest.raises(TypeError, match="robot 'h0'"):
        HopperLocomotion(spec, gains=wrong)
    # A length check does not need robots of that model.
    with pytest.raises(ValueError, match="bicycle_gains"):
        LocomotionController(
            build_spec([wheeled("w")]), heading_gain_per_s=1.0, bicycle_gains=[BicycleGains()] * 2
        )


def test_a_bad_gain_is_refused_for_its_own_model_only() -> None:
    spec = mixed_spec()  # differential drives at 2 and 4
    gains = np.full(6, 2.0)
    gains[4] = 0.0
    with pytest.raises(ValueError, match=r"heading_gain_per_s\[4\] \(robot 'w1'\)"):
        LocomotionController(spec, heading_gain_per_s=gains)
    gains[4] = math.inf
    with pytest.raises(ValueError, match="positive and finite"):
        DiffDriveLocomotion(spec, heading_gain_per_s=gains)
    gains[4], gains[0] = 2.0, -1.0  # robot 0 is a bicycle
    controller = LocomotionController(spec, heading_gain_per_s=gains)
    wheels = next(p for p in controller.parts if isinstance(p, DiffDriveLocomotion))
    assert wheels.heading_gain_per_s.tolist() == [2.0, 2.0]
    assert {BICYCLE, DIFF_DRIVE, HOPPER} == {r.model for r in spec.robots}
    # Gains themselves are checked where they are built, whatever robot they are for.
    with pytest.raises(ValueError, match="speed_gain_n_m_s"):
        dataclasses.replace(BicycleGains(), speed_gain_n_m_s=-1.0)
    with pytest.raises(ValueError, match="yaw_stiffness_n_m_rad"):
        dataclasses.replace(HopperGains(), yaw_stiffness_n_m_rad=math.nan)
