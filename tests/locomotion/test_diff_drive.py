from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    CommandMode,
    JointCommands,
    JointKind,
    JointSpec,
    PlantSpec,
)
from herdsman.controller.locomotion.diff_drive import DiffDriveLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS, WHEEL_LEFT, WHEEL_RIGHT
from tests.navigation.states import diff_drive_robot, spec_of_models, state_for

GAIN_PER_S = 2.0
WHEEL_RADIUS_M = 0.1
HALF_TRACK_M = 0.2
WHEEL_LIMIT_RAD_S = (2.0 + 2.5 * HALF_TRACK_M) / WHEEL_RADIUS_M  # full speed while turning fully


def _wheels(yaw_rad: float, heading_rad: float, speed_m_s: float) -> tuple[float, float]:
    locomotion = DiffDriveLocomotion(spec_of_models([DIFF_DRIVE]), heading_gain_per_s=GAIN_PER_S)
    left, right = locomotion.wheel_speeds(
        np.array([yaw_rad]), np.array([heading_rad]), np.array([speed_m_s])
    )
    return float(left[0]), float(right[0])


def test_straight_driving_turns_both_wheels_alike() -> None:
    left, right = _wheels(0.3, 0.3, 1.0)
    assert left == pytest.approx(10.0)
    assert right == pytest.approx(10.0)


def test_turning_on_the_spot_when_facing_sideways() -> None:
    # e = 90°: no forward speed; yaw rate 2 × π/2 = 3.14 rad/s clipped to 2.5 rad/s.
    left, right = _wheels(0.0, math.pi / 2, 1.5)
    assert left == pytest.approx(-2.5 * HALF_TRACK_M / WHEEL_RADIUS_M)
    assert right == pytest.approx(2.5 * HALF_TRACK_M / WHEEL_RADIUS_M)
    # Facing away: still no driving off the wrong way, and the turn is the short way round.
    left, right = _wheels(0.0, -2.5, 1.5)
    assert left == pytest.approx(5.0)
    assert right == pytest.approx(-5.0)


def test_a_turn_while_driving() -> None:
    # e = 0.3 rad: ω = 0.6 rad/s, v = cos(0.3) m/s.
    left, right = _wheels(0.1, 0.4, 1.0)
    v, omega = math.cos(0.3), 0.6
    assert left == pytest.approx((v - omega * HALF_TRACK_M) / WHEEL_RADIUS_M)
    assert right == pytest.approx((v + omega * HALF_TRACK_M) / WHEEL_RADIUS_M)
    assert right > left  # turning left


def test_heading_error_is_wrapped() -> None:
    left, right = _wheels(3.1, -3.1, 1.0)  # 0.083 rad to the left, across ±π
    assert right > left > 0.0


def test_speed_is_limited_to_the_robots_speed_limit_and_never_reverses() -> None:
    assert _wheels(0.0, 0.0, 50.0) == (pytest.approx(20.0), pytest.approx(20.0))
    assert _wheels(0.0, 0.0, -1.0) == (0.0, 0.0)


def _spec_with_slow_wheels(limit_rad_s: float) -> PlantSpec:
    robot = diff_drive_robot("slow")
    modes = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})
    joints = [
        JointSpec(
            name=name,
            robot_index=0,
            kind=JointKind.REVOLUTE,
            modes=modes,
            velocity_limit=limit_rad_s,
            effort_limit=4.0,
        )
        for name in (WHEEL_LEFT, WHEEL_RIGHT)
    ]
    return PlantSpec.build([robot], joints)


def test_saturation_scales_both_wheels_and_keeps_their_ratio() -> None:
    free = DiffDriveLocomotion(spec_of_models([DIFF_DRIVE]), heading_gain_per_s=GAIN_PER_S)
    slow = DiffDriveLocomotion(_spec_with_slow_wheels(6.0), heading_gain_per_s=GAIN_PER_S)
    args = (np.array([0.0]), np.array([0.4]), np.array([2.0]))
    free_left, free_right = free.wheel_speeds(*args)
    left, right = slow.wheel_speeds(*args)
    assert max(abs(left[0]), abs(right[0])) == pytest.approx(6.0)
    assert left[0] / right[0] == pytest.approx(free_left[0] / free_right[0])


@settings(max_examples=50, deadline=None)
@given(
    hnp.arrays(np.float64, 5, elements=st.floats(allow_nan=False, allow_infinity=False)),
    hnp.arrays(np.float64, 5, elements=st.floats(allow_nan=False, allow_infinity=False)),
    hnp.arrays(np.float64, 5, elements=st.floats(-100.0, 100.0)),
    st.sampled_from([2.0, 6.0, 30.0]),
)
def test_commands_are_finite_and_within_the_joint_limits(
    yaw: np.ndarray, heading: np.ndarray, speed: np.ndarray, limit_rad_s: float
) -> None:
    spec = _spec_with_slow_wheels(limit_rad_s)
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    for k in range(5):
        left, right = locomotion.wheel_speeds(yaw[k : k + 1], heading[k : k + 1], speed[k : k + 1])
        assert np.isfinite(left).all()
        assert np.isfinite(right).all()
        assert abs(left[0]) <= limit_rad_s * (1 + 1e-12)
        assert abs(right[0]) <= limit_rad_s * (1 + 1e-12)


def test_non_finite_desired_velocities_give_zero_goals() -> None:
    spec = spec_of_models([DIFF_DRIVE] * 4)
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    state = state_for(spec, np.zeros((4, 2)), yaw_rad=np.array([0.0, 0.0, 0.0, np.nan]))
    desired = DesiredVelocity(
        np.array([np.nan, 0.0, np.inf, 0.0]), np.array([1.0, np.nan, 1.0, 1.0])
    )
    commands = JointCommands.disabled(spec)
    locomotion.write(state, desired, commands)
    np.testing.assert_array_equal(commands.mode, CommandMode.VELOCITY)
    np.testing.assert_array_equal(commands.value, 0.0)


def test_writes_only_its_own_robots_wheels() -> None:
    spec = spec_of_models([POINT_MASS, DIFF_DRIVE, POINT_MASS, DIFF_DRIVE])
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    np.testing.assert_array_equal(locomotion.robot_indices, [1, 3])
    state = state_for(spec, np.zeros((4, 2)))
    desired = DesiredVelocity(np.zeros(4), np.array([0.0, 1.0, 0.0, 0.5]))
    commands = JointCommands.disabled(spec)
    locomotion.write(state, desired, commands)
    left = spec.joint_indices(WHEEL_LEFT)[[1, 3]]
    right = spec.joint_indices(WHEEL_RIGHT)[[1, 3]]
    np.testing.assert_allclose(commands.value[left], [10.0, 5.0])
    np.testing.assert_allclose(commands.value[right], [10.0, 5.0])
    untouched = np.setdiff1d(np.arange(spec.n_joints), np.concatenate([left, right]))
    np.testing.assert_array_equal(commands.mode[untouched], CommandMode.DISABLED)


def test_bad_gain_or_geometry_is_refused() -> None:
    with pytest.raises(ValueError, match="heading_gain_per_s"):
        DiffDriveLocomotion(spec_of_models([DIFF_DRIVE]), heading_gain_per_s=0.0)
    robot = diff_drive_robot("flat")
    joints = _spec_with_slow_wheels(5.0).joints
    with pytest.raises(SpecError, match="'flat': wheel_radius_m must be positive"):
        dataclasses.replace(robot, wheel_radius_m=0.0)
    with pytest.raises(SpecError, match="wheel velocity limits"):
        DiffDriveLocomotion(_spec_with_slow_wheels(0.0), heading_gain_per_s=GAIN_PER_S)
    one_wheel = PlantSpec.build([robot], joints[:1])
    with pytest.raises(SpecError, match="wheel_right"):
        DiffDriveLocomotion(one_wheel, heading_gain_per_s=GAIN_PER_S)
