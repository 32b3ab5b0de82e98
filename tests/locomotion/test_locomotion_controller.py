from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.safety import filter_commands
from herdsman.controller.hal.types import (
    CommandMode,
    JointCommands,
    JointKind,
    JointSpec,
    PlantSpec,
)
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import (
    DIFF_DRIVE,
    DRIVE_X,
    POINT_MASS,
    WHEEL_LEFT,
    WHEEL_RIGHT,
)
from tests.navigation.states import diff_drive_robot, point_mass_robot, spec_of_models, state_for


def test_commands_for_a_mixed_group() -> None:
    spec = spec_of_models([DIFF_DRIVE, POINT_MASS, DIFF_DRIVE])
    controller = LocomotionController(spec, heading_gain_per_s=2.0)
    assert len(controller.parts) == 2
    state = state_for(spec, np.zeros((3, 2)), yaw_rad=np.array([0.0, 0.0, math.pi / 2]))
    desired = DesiredVelocity(np.array([0.0, math.pi / 2, math.pi / 2]), np.array([1.0, 2.0, 0.5]))
    commands = controller.commands(state, desired)
    commands.check(spec)
    np.testing.assert_array_equal(commands.mode, CommandMode.VELOCITY)
    left, right = spec.joint_indices(WHEEL_LEFT), spec.joint_indices(WHEEL_RIGHT)
    np.testing.assert_allclose(commands.value[left[[0, 2]]], [10.0, 5.0])
    np.testing.assert_allclose(commands.value[right[[0, 2]]], [10.0, 5.0])
    np.testing.assert_allclose(commands.value[spec.joint_indices(DRIVE_X)[1]], 0.0, atol=1e-15)
    # What locomotion asks is already safe: the HAL filter changes nothing.
    sent = filter_commands(
        spec, commands, measured_position=np.zeros(spec.n_joints), robot_enabled=np.ones(3, bool)
    )
    np.testing.assert_array_equal(sent.mode, commands.mode)
    np.testing.assert_array_equal(sent.value, commands.value)


def _spec_with_a_tank() -> PlantSpec:
    """A differential drive and a robot of a model no controller knows, with one joint."""
    tank = dataclasses.replace(point_mass_robot("tank-0"), model="tank")
    robots = [diff_drive_robot("dd-0"), tank]
    modes = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})
    joints = [
        JointSpec(
            name=name,
            robot_index=0,
            kind=JointKind.REVOLUTE,
            modes=modes,
            velocity_limit=25.0,
            effort_limit=4.0,
        )
        for name in (WHEEL_LEFT, WHEEL_RIGHT)
    ] + [
        JointSpec(
            name="track",
            robot_index=1,
            kind=JointKind.PRISMATIC,
            modes=modes,
            velocity_limit=1.0,
            effort_limit=100.0,
        )
    ]
    return PlantSpec.build(robots, joints)


def test_robots_of_unknown_models_stay_disabled() -> None:
    spec = _spec_with_a_tank()
    controller = LocomotionController(spec, heading_gain_per_s=2.0)
    state = state_for(spec, np.zeros((2, 2)))
    commands = controller.commands(state, DesiredVelocity(np.zeros(2), np.ones(2)))
    np.testing.assert_array_equal(
        commands.mode, [CommandMode.VELOCITY, CommandMode.VELOCITY, CommandMode.DISABLED]
    )
    assert commands.value[2] == 0.0


def test_non_finite_desired_values_give_zero_goals_for_that_robot_only() -> None:
    spec = spec_of_models([DIFF_DRIVE, POINT_MASS, DIFF_DRIVE])
    controller = LocomotionController(spec, heading_gain_per_s=2.0)
    state = state_for(spec, np.zeros((3, 2)))
    desired = DesiredVelocity(np.array([np.nan, 0.0, 0.0]), np.array([1.0, np.inf, 1.0]))
    commands = controller.commands(state, desired)
    assert np.isfinite(commands.value).all()
    robot_of_joint = spec.joint_robot_index
    np.testing.assert_array_equal(commands.value[robot_of_joint < 2], 0.0)
    np.testing.assert_allclose(commands.value[robot_of_joint == 2], 10.0)


def test_a_spec_without_differential_drives_needs_no_gain_check() -> None:
    spec = spec_of_models([POINT_MASS])
    controller = LocomotionController(spec, heading_gain_per_s=float("nan"))
    assert len(controller.parts) == 1
    with pytest.raises(ValueError, match="heading_gain_per_s"):
        LocomotionController(spec_of_models([DIFF_DRIVE]), heading_gain_per_s=float("nan"))


def test_sizes_must_match_the_spec() -> None:
    spec = spec_of_models([DIFF_DRIVE, POINT_MASS])
    controller = LocomotionController(spec, heading_gain_per_s=2.0)
    state = state_for(spec, np.zeros((2, 2)))
    with pytest.raises(SpecError, match="desired velocities of 3"):
        controller.commands(state, DesiredVelocity(np.zeros(3), np.zeros(3)))


class _JunkNumpy:
    """numpy, but ``empty`` hands out arrays full of junk, as reused memory may be."""

    def __getattr__(self, name: str) -> object:
        return getattr(np, name)

    @staticmethod
    def empty(shape: int, dtype: type = np.float64) -> np.ndarray:
        junk = np.empty(shape, dtype=dtype)
        junk[...] = 77 if np.dtype(dtype).kind == "i" else np.nan
        return junk


@pytest.mark.parametrize(
    "models",
    [
        [DIFF_DRIVE] * 5,  # every joint a wheel: the commands start uninitialised
        [DIFF_DRIVE, POINT_MASS, DIFF_DRIVE],  # others: they start DISABLED, zero
        [POINT_MASS, POINT_MASS],
        ["tank"],  # a joint no part writes
    ],
)
def test_fresh_commands_are_those_of_every_part_writing_into_disabled_ones(
    models: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import herdsman.controller.locomotion as locomotion

    monkeypatch.setattr(locomotion, "np", _JunkNumpy())
    spec = _spec_with_a_tank() if models == ["tank"] else spec_of_models(models)
    controller = LocomotionController(spec, heading_gain_per_s=2.0)
    rng = np.random.default_rng(2)
    n = spec.n_robots
    for _ in range(5):
        state = state_for(spec, rng.normal(size=(n, 2)), yaw_rad=rng.uniform(-4.0, 4.0, n))
        desired = DesiredVelocity(rng.uniform(-4.0, 4.0, n), rng.uniform(-0.5, 3.0, n))
        desired.speed_m_s[0] = np.nan  # a robot held still
        got = controller.commands(state, desired)
        want = JointCommands.disabled(spec)
        for part in controller.parts:
            part.write(state, desired, want)
        np.testing.assert_array_equal(got.mode, want.mode)
        assert got.value.tobytes() == want.value.tobytes()
    assert controller._every_joint_written == (models == [DIFF_DRIVE] * 5)
