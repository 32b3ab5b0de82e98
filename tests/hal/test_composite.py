"""The composite plant: several backends behind one spec, state merged, commands split."""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal import SpecError, create_plant
from herdsman.controller.hal.composite import CompositePart, CompositePlant, split_setup, split_spec
from herdsman.controller.hal.types import CommandMode, Health, JointCommands
from tests.contract.specs import grid_setup, mixed_spec


def _composite() -> CompositePlant:
    spec = mixed_spec(3, 2)  # dd-0, pm-0, dd-1, pm-1, dd-2
    setup = grid_setup(spec, spacing_m=3.0)
    parts = []
    for robots in (np.array([0, 2, 4]), np.array([1, 3])):
        part_setup = split_setup(setup, robots, {})
        parts.append(
            CompositePart(
                plant=create_plant("sim", split_spec(spec, robots), part_setup), robots=robots
            )
        )
    return CompositePlant(spec, parts)


def test_state_is_merged_and_commands_are_split_in_the_composite_order() -> None:
    with _composite() as plant:
        plant.configure()
        plant.activate()
        n = plant.spec.n_joints
        value = np.arange(n, dtype=np.float64) * 0.1
        plant.write(
            JointCommands(mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=value)
        )
        for k in range(1, 101):
            plant.advance(0.01 * k)
        state = plant.read()
        assert state.time_s == pytest.approx(1.0)
        # every joint moved at (about) its own commanded velocity, whichever part it is in
        np.testing.assert_allclose(state.joint_velocity, value, atol=0.02)
        plant.inject_fault(3, "broken")  # pm-1, the second part's second robot
        after = plant.read()
        assert after.health[3] == Health.FAULT
        assert after.health_reason[3] == "broken"
        assert [type(reason) for reason in after.health_reason] == [str] * 5
        plant.clear_fault(3)
        assert plant.read().health[3] == Health.OK


def test_parts_must_cover_every_robot_once_in_ascending_order() -> None:
    spec = mixed_spec(1, 1)
    setup = grid_setup(spec)
    robots = np.array([0])
    part = CompositePart(
        plant=create_plant("sim", split_spec(spec, robots), split_setup(setup, robots, {})),
        robots=robots,
    )
    with pytest.raises(SpecError, match="cover every robot exactly once"):
        CompositePlant(spec, [part])
    part.plant.shutdown()
