from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from herdsman.controller.hal.types import CommandMode, JointCommands
from herdsman.controller.locomotion.point_mass import PointMassLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import DRIVE_X, DRIVE_Y, POINT_MASS
from tests.navigation.states import POINT_MASS_LIMITS, spec_of_models, state_for


def _locomotion(n: int = 1) -> PointMassLocomotion:
    return PointMassLocomotion(spec_of_models([POINT_MASS] * n))


def test_desired_velocity_is_the_drive_command() -> None:
    vx, vy = _locomotion(2).drive_velocities(np.array([0.0, math.pi / 3]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(vx, [1.0, 1.0])
    np.testing.assert_allclose(vy, [0.0, math.sqrt(3.0)])


def test_magnitude_is_clipped_and_direction_kept() -> None:
    vx, vy = _locomotion().drive_velocities(np.array([math.pi / 4]), np.array([10.0]))
    assert math.hypot(vx[0], vy[0]) == pytest.approx(POINT_MASS_LIMITS.max_speed_m_s)
    assert vx[0] == pytest.approx(vy[0])
    vx, vy = _locomotion().drive_velocities(np.array([1.0]), np.array([-3.0]))
    assert (vx[0], vy[0]) == (0.0, 0.0)


@settings(max_examples=50, deadline=None)
@given(
    hnp.arrays(np.float64, 4, elements=st.floats(allow_nan=True, allow_infinity=True)),
    hnp.arrays(np.float64, 4, elements=st.floats(allow_nan=True, allow_infinity=True)),
)
def test_commands_are_finite_and_within_the_speed_limit(
    heading: np.ndarray, speed: np.ndarray
) -> None:
    vx, vy = _locomotion(4).drive_velocities(heading, speed)
    assert np.isfinite(vx).all()
    assert np.isfinite(vy).all()
    assert (np.hypot(vx, vy) <= POINT_MASS_LIMITS.max_speed_m_s * (1 + 1e-12)).all()
    unusable = ~(np.isfinite(heading) & np.isfinite(speed))
    assert (vx[unusable] == 0.0).all()
    assert (vy[unusable] == 0.0).all()


def test_writes_velocity_commands_on_the_drive_joints() -> None:
    spec = spec_of_models([POINT_MASS, POINT_MASS])
    commands = JointCommands.disabled(spec)
    state = state_for(spec, np.zeros((2, 2)))
    _ = PointMassLocomotion(spec).write(
        state, DesiredVelocity(np.array([math.pi / 2, 0.0]), np.array([1.0, 0.5])), commands
    )
    np.testing.assert_array_equal(commands.mode, CommandMode.VELOCITY)
    x, y = spec.joint_indices(DRIVE_X), spec.joint_indices(DRIVE_Y)
    np.testing.assert_allclose(commands.value[x], [0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(commands.value[y], [1.0, 0.0], atol=1e-15)
