"""The pursuing herder: Strömbom's collect-or-drive choice, its stand-off, its motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.navigation.pursuit import (
    PursuingHerder,
    PursuitMode,
    PursuitParameters,
    pursuit_aim,
)

GOAL = (50.0, 0.0)


def _block(n_side: int, spacing_m: float, centre: tuple[float, float]) -> np.ndarray:
    grid = (np.arange(n_side) - (n_side - 1) / 2.0) * spacing_m
    x, y = np.meshgrid(grid, grid)
    return np.column_stack([x.ravel() + centre[0], y.ravel() + centre[1]])


def test_a_cohesive_group_is_driven_from_behind_opposite_the_goal() -> None:
    robots = _block(3, 1.0, (10.0, 0.0))  # N = 9: f(N) = 9^(2/3) ≈ 4.3 m, furthest 1.41 m
    aim = pursuit_aim(robots, PursuitParameters(goal_xy_m=GOAL, interaction_distance_m=1.0))
    assert aim.mode is PursuitMode.DRIVE
    np.testing.assert_allclose(aim.centre_xy_m, [10.0, 0.0], atol=1e-12)
    # r_a·√N = 3 m behind the centre, on the far side from the goal.
    np.testing.assert_allclose(aim.target_xy_m, [7.0, 0.0], atol=1e-12)


def test_a_straggler_beyond_f_of_n_is_collected_from_behind() -> None:
    robots = np.vstack([_block(3, 1.0, (10.0, 0.0)), [[10.0, 8.0]]])  # N = 10, f ≈ 4.64 m
    parameters = PursuitParameters(goal_xy_m=GOAL, interaction_distance_m=1.0)
    aim = pursuit_aim(robots, parameters)
    assert aim.mode is PursuitMode.COLLECT
    assert aim.furthest == 9
    centre = robots.mean(axis=0)
    out = (robots[9] - centre) / np.hypot(*(robots[9] - centre))
    np.testing.assert_allclose(aim.target_xy_m, robots[9] + out * 1.0, atol=1e-12)
    # The same straggler with a wider cohesion radius: the group counts as together.
    together = PursuitParameters(goal_xy_m=GOAL, interaction_distance_m=1.0, cohesion_radius_m=9)
    assert pursuit_aim(robots, together).mode is PursuitMode.DRIVE


def test_the_choice_follows_f_of_n_as_the_group_grows() -> None:
    # One robot 6 m from the others' centre: collected among few robots, not among many,
    # since f(N) = r_a·N^(2/3) grows with N (2.9 m for 5 robots, 4.6 m for 10, 11 m for 37).
    parameters = PursuitParameters(goal_xy_m=GOAL, interaction_distance_m=1.0)
    modes = []
    for n_side in (2, 3, 6):
        block = _block(n_side, 0.5, (10.0, 0.0))
        robots = np.vstack([block, [[10.0, 6.0 + block[:, 1].mean()]]])
        modes.append(pursuit_aim(robots, parameters).mode)
    assert modes == [PursuitMode.COLLECT, PursuitMode.COLLECT, PursuitMode.DRIVE]


def test_at_the_goal_or_without_robots_it_holds() -> None:
    parameters = PursuitParameters(goal_xy_m=GOAL, goal_radius_m=2.0)
    assert pursuit_aim(_block(3, 1.0, (49.0, 0.5)), parameters).mode is PursuitMode.HOLD
    assert pursuit_aim(np.zeros((0, 2)), parameters).mode is PursuitMode.HOLD
    assert pursuit_aim([[np.nan, 0.0]], parameters).mode is PursuitMode.HOLD


def _dog(start: tuple[float, float] = (0.0, 0.0), **parameters: float) -> PursuingHerder:
    return PursuingHerder(
        start,
        radius_m=0.5,
        speed_m_s=1.0,
        parameters=PursuitParameters(goal_xy_m=GOAL, **parameters),
        name="dog",
    )


def test_between_updates_it_moves_at_the_velocity_chosen() -> None:
    dog = _dog(stand_off_m=0.0)
    assert dog.position_at(5.0).tolist() == [0.0, 0.0]  # before any update: at its start
    robots = _block(3, 1.0, (10.0, 0.0))
    dog.observe(robots, np.ones(9, dtype=bool), 1.0, 0.1)
    assert dog.mode is PursuitMode.DRIVE
    assert dog.velocity_at(1.0).tolist() == pytest.approx([1.0, 0.0])
    assert dog.position_at(3.0).tolist() == pytest.approx([2.0, 0.0])
    assert dog.position_at(0.5).tolist() == pytest.approx([0.0, 0.0])
    # Near its target it slows so as not to overshoot within one update.
    near = _dog((6.95, 0.0), stand_off_m=0.0)
    near.observe(robots, np.ones(9, dtype=bool), 0.0, 0.1)
    assert near.velocity_at(0.0).tolist() == pytest.approx([0.5, 0.0])
    # A plant time before the latest update is a new run: from the start again.
    dog.observe(robots, np.ones(9, dtype=bool), 0.0, 0.1)
    assert dog.position_at(0.0).tolist() == [0.0, 0.0]


def test_it_never_closes_in_on_a_robot_beyond_the_stand_off() -> None:
    # A straggler sits between the herder and its collect point.
    robots = np.array([[0.0, 0.0], [0.5, 0.0], [12.0, 0.0]])
    dog = _dog((14.0, 0.0), stand_off_m=1.0, interaction_distance_m=1.0)
    active = np.ones(3, dtype=bool)
    time_s = 0.0
    for _ in range(200):
        dog.observe(robots, active, time_s, 0.1)
        time_s += 0.1
        gap = np.hypot(*(robots - dog.position_at(time_s)).T) - dog.radius_m
        assert gap.min() >= 1.0 - 1e-9


def test_inactive_and_missing_robots_are_not_herded() -> None:
    dog = _dog(stand_off_m=0.0)
    robots = np.array([[10.0, 0.0], [10.0, 1.0], [np.nan, np.nan], [40.0, 30.0]])
    dog.observe(robots, np.array([True, True, True, False]), 0.0, 0.1)
    assert dog.mode is PursuitMode.DRIVE
    assert np.isfinite(dog.velocity_at(0.0)).all()
    dog.observe(robots, np.zeros(4, dtype=bool), 1.0, 0.1)
    assert dog.mode is PursuitMode.HOLD
    assert dog.velocity_at(1.0).tolist() == [0.0, 0.0]


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="interaction_distance_m"):
        PursuitParameters(goal_xy_m=GOAL, interaction_distance_m=0.0)
    with pytest.raises(ValueError, match="goal_xy_m"):
        PursuitParameters(goal_xy_m=(math.nan, 0.0))
    with pytest.raises(ValueError, match="stand_off_m"):
        PursuitParameters(goal_xy_m=GOAL, stand_off_m=-1.0)
    with pytest.raises(ValueError, match="speed_m_s"):
        PursuingHerder(
            (0, 0), radius_m=0.5, speed_m_s=0.0, parameters=PursuitParameters(goal_xy_m=GOAL)
        )
