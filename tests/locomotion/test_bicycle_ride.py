"""Bicyclists ride on the MuJoCo plant under the bicycle locomotion controller.

One human and one alien rider on the articulated plant (1 ms physics, control at 100 Hz):
60 s at the nominal speed with a 90° turn, without falling; and the same seed gives the
same ride.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.plant import PlantSetup
from herdsman.controller.hal.types import (
    FloatArray,
    Health,
    JointCommands,
    MobilityLimits,
    RobotSpec,
)
from herdsman.controller.locomotion.bicycle import BicycleLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.articulated import ArticulatedPlant

CONTROL_HZ = 100
NOMINAL_SPEED_M_S = 6.0
TURN_AT_S = 20.0
ROLL_BOUND_RAD = 0.45  # the 90° turn at 0.4 rad/s and 6 m/s leans ~0.24 rad


def bicycle(name: str, robot_type: str) -> RobotSpec:
    return RobotSpec(
        name=name,
        robot_type=robot_type,
        model="bicycle",
        group="g",
        backend="mujoco",
        radius_m=1.0,
        limits=MobilityLimits(max_speed_m_s=9.0, max_accel_m_s2=0.8, max_turn_rate_rad_s=0.4),
        mass_kg=95.0,
        drive_effort_limit=40.0,
        joint_effort_limits={"steer": 40.0, "leg_left": 800.0, "leg_right": 800.0, "lean": 300.0},
    )


@dataclass
class Ride:
    time_s: FloatArray
    roll_rad: FloatArray
    yaw_rad: FloatArray
    speed_m_s: FloatArray
    position_m: FloatArray
    health: FloatArray


def ride(
    duration_s: float,
    *,
    seed: int,
    turn_at_s: float | None,
    speed_m_s: float = NOMINAL_SPEED_M_S,
) -> Ride:
    spec = build_spec([bicycle("human", "bicycle_human"), bicycle("alien", "bicycle_alien")])
    setup = PlantSetup(
        initial_position_world_m=np.array([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]]),
        initial_yaw_rad=np.zeros(2),
        seed=seed,
        physics_step_s=0.001,
    )
    controller = BicycleLocomotion(spec)
    log: dict[str, list[FloatArray]] = {key: [] for key in Ride.__dataclass_fields__}
    with ArticulatedPlant(spec, setup) as plant:
        plant.configure()
        plant.activate()
        for tick in range(round(duration_s * CONTROL_HZ)):
            state = plant.read()
            turned = turn_at_s is not None and state.time_s >= turn_at_s
            heading = np.full(2, math.pi / 2 if turned else 0.0)
            commands = JointCommands.disabled(spec)
            controller.write(state, DesiredVelocity(heading, np.full(2, speed_m_s)), commands)
            plant.write(commands)
            plant.advance((tick + 1) / CONTROL_HZ)
            if tick % 10 == 0:
                log["time_s"].append(np.array(state.time_s))
                log["roll_rad"].append(state.attitude_rpy_rad[:, 0].copy())
                log["yaw_rad"].append(state.yaw_rad.copy())
                log["speed_m_s"].append(state.speed_m_s.copy())
                log["position_m"].append(state.position_world_m.copy())
                log["health"].append(state.health.astype(float))
    return Ride(**{key: np.array(values) for key, values in log.items()})


def test_rides_60_s_and_through_a_90_degree_turn_without_falling() -> None:
    result = ride(60.0, seed=4, turn_at_s=TURN_AT_S)
    assert np.all(result.health == Health.OK)
    assert np.abs(result.roll_rad).max() < ROLL_BOUND_RAD
    before, after = result.time_s < TURN_AT_S, result.time_s > TURN_AT_S + 20.0
    # Straight: heading held; after the turn: on the new heading, upright again.
    assert np.abs(result.yaw_rad[before]).max() < 0.1
    assert np.abs(wrap_angles(result.yaw_rad[after] - math.pi / 2)).max() < 0.1
    assert np.abs(result.roll_rad[after]).max() < 0.05
    # Speed within 10 % of nominal once settled (the start and the turn itself excluded).
    settled = ((result.time_s > 10.0) & before) | after
    error = np.abs(result.speed_m_s[settled] - NOMINAL_SPEED_M_S) / NOMINAL_SPEED_M_S
    assert error.max() < 0.10
    # It really went round the corner: ~120 m east, then north.
    final = result.position_m[-1]
    assert np.all(final[:, 0] > 100.0)
    assert np.all(final[:, 1] > 200.0)


def test_ride_is_deterministic_under_a_seed() -> None:
    first = ride(4.0, seed=7, turn_at_s=1.0)
    second = ride(4.0, seed=7, turn_at_s=1.0)
    other = ride(4.0, seed=8, turn_at_s=1.0)
    assert np.array_equal(first.position_m, second.position_m)
    assert np.array_equal(first.roll_rad, second.roll_rad)
    # Another seed draws other crank phases, so another (equally upright) ride.
    assert not np.array_equal(first.position_m, other.position_m)


@pytest.mark.parametrize("speed_m_s", [3.5, 8.5])
def test_balances_across_the_speed_range(speed_m_s: float) -> None:
    result = ride(15.0, seed=1, turn_at_s=5.0, speed_m_s=speed_m_s)
    assert np.all(result.health == Health.OK)
    assert np.abs(result.roll_rad).max() < ROLL_BOUND_RAD
    assert np.all(np.abs(result.speed_m_s[-1] - speed_m_s) < 0.1 * speed_m_s)
