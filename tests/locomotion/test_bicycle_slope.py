"""A bicyclist climbing a constant grade on the MuJoCo height field pedals what the slope costs.

At a steady speed v up a grade θ the legs must deliver the climb and the losses::

    P = (m g sin θ + F_loss) v,   F_loss = b v (1/r_R² + 1/r_F²)

with m the whole robot's mass (bicycle and rider, from the compiled model), b the wheels'
rolling damping (each wheel brakes with b ω, ω = v / r; bicycles.toml
``wheel_damping_n_m_s``), r_R, r_F the wheel radii. MuJoCo adds no air drag, and the tyres'
rolling friction is off (``condim = 3``). The crank turns the rear wheel through the fixed
gear ``rear_wheel = G · crank`` (bicycles.toml ``gear_ratio``), so the crank torque that
delivers it is::

    τ_c = G r_R (m g sin θ + F_loss)

The legs' mean crank torque is measured as their mean power (Σ leg force × leg extension
rate, the slides' efforts and velocities) over the mean crank speed, over the last 15 s of
a 30 s climb (about 14 crank turns), and must be within 10 % of τ_c. (It comes out within
about 1 %; the margin is for the speed's small wander about v_d.)
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from herdsman.controller.hal.plant import PlantSetup, Terrain
from herdsman.controller.hal.types import Health, JointCommands, MobilityLimits, RobotSpec
from herdsman.controller.locomotion.bicycle import BicycleLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import CRANK, LEG_LEFT, LEG_RIGHT, build_spec
from herdsman.sim_backend.articulated import ArticulatedPlant
from herdsman.sim_backend.characters.bicycle_parameters import load_bicycle
from herdsman.sim_backend.terrain import height_grid, start_heights_m

CONTROL_HZ = 100
SPEED_M_S = 5.0
GRADE = 0.05
DURATION_S = 30.0
AVERAGE_FROM_S = 15.0
TOLERANCE = 0.10
START_X_M = 20.0


def rider() -> RobotSpec:
    return RobotSpec(
        name="climber",
        robot_type="bicycle_human",
        model="bicycle",
        group="g",
        backend="mujoco",
        radius_m=1.0,
        limits=MobilityLimits(max_speed_m_s=9.0, max_accel_m_s2=0.8, max_turn_rate_rad_s=0.4),
        mass_kg=90.8,
        drive_effort_limit=40.0,
        joint_effort_limits={"steer": 40.0, "leg_left": 1000.0, "leg_right": 1000.0, "lean": 300.0},
    )


def ramp(grade: float) -> Terrain:
    """A straight road along +x rising at ``grade`` (z = grade · x)."""
    points = np.array([[-50.0, 0.0, -50.0 * grade], [450.0, 0.0, 450.0 * grade]])
    return Terrain(course_points_xyz_m=points, closed=False, half_width_m=5.0)


def climb(grade: float) -> tuple[float, float, float, float]:
    """Ride up ``grade`` at SPEED_M_S: (mass kg, mean speed, leg crank torque N·m, start z m).

    The leg crank torque is the legs' mean power over the mean crank speed in the averaging
    window; the start z is the rear hub's height at configure.
    """
    spec = build_spec([rider()])
    joints = [joint.name for joint in spec.joints]
    left, right, crank = joints.index(LEG_LEFT), joints.index(LEG_RIGHT), joints.index(CRANK)
    setup = PlantSetup(
        initial_position_world_m=np.array([[START_X_M, 0.0, 0.0]]),
        initial_yaw_rad=np.zeros(1),
        seed=3,
        physics_step_s=0.001,
        terrain=ramp(grade),
    )
    controller = BicycleLocomotion(spec)
    power_w, crank_rad_s, speed_m_s = [], [], []
    with ArticulatedPlant(spec, setup) as plant:
        plant.configure()
        start_z_m = float(plant.read().position_world_m[0, 2])
        plant.activate()
        for tick in range(round(DURATION_S * CONTROL_HZ)):
            state = plant.read()
            assert state.health[0] == Health.OK, state.health_reason
            commands = JointCommands.disabled(spec)
            desired = DesiredVelocity(np.zeros(1), np.full(1, SPEED_M_S))
            controller.write(state, desired, commands)
            plant.write(commands)
            plant.advance((tick + 1) / CONTROL_HZ)
            if state.time_s >= AVERAGE_FROM_S:
                after = plant.read()
                effort, rate = after.joint_effort, after.joint_velocity
                power_w.append(effort[left] * rate[left] + effort[right] * rate[right])
                crank_rad_s.append(rate[crank])
                speed_m_s.append(after.speed_m_s[0])
        root = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "r0/root")
        mass_kg = float(plant.model.body_subtreemass[root])
    torque_n_m = float(np.mean(power_w) / np.mean(crank_rad_s))
    return mass_kg, float(np.mean(speed_m_s)), torque_n_m, start_z_m


def test_the_legs_supply_the_crank_torque_the_slope_implies() -> None:
    bicycle = load_bicycle("road")
    assert bicycle.mount is not None
    gear_ratio = bicycle.mount.gear_ratio
    mass_kg, speed_m_s, torque_n_m, start_z_m = climb(GRADE)
    assert speed_m_s == pytest.approx(SPEED_M_S, rel=0.03)
    rear_m, front_m = bicycle.rear_wheel_radius_m, bicycle.front_wheel_radius_m
    loss_n = bicycle.wheel_damping_n_m_s * speed_m_s * (1.0 / rear_m**2 + 1.0 / front_m**2)
    slope_n = mass_kg * 9.81 * GRADE / math.sqrt(1.0 + GRADE**2)
    expected_n_m = gear_ratio * rear_m * (slope_n + loss_n)
    assert torque_n_m == pytest.approx(expected_n_m, rel=TOLERANCE)
    # The slope is most of it: on the level the same ride costs only the losses.
    assert slope_n > 4.0 * loss_n
    # It started on the ground of the slope: the rear hub one wheel radius above the
    # highest ground under its footprint.
    grid = height_grid(ramp(GRADE))
    assert grid is not None
    top_m = start_heights_m(grid, np.array([[START_X_M, 0.0]]), np.array([1.0]))[0]
    assert start_z_m == pytest.approx(top_m + rear_m, abs=1e-9)
