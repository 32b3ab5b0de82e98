"""Courses with elevation as ground: the height grid, a ball on the MuJoCo height field, the
reduced-order plant on a slope, and flat courses left exactly as they were.

The ball is a test-only MJCF: the plant's own ground (:func:`ground_mjcf`, the heights
loaded by :func:`load_heights`) with one free sphere of known mass on it.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from herdsman.controller.hal import CommandMode, JointCommands, MobilityLimits, PlantSetup
from herdsman.controller.hal.plant import Terrain
from herdsman.controller.hal.types import FloatArray, RobotSpec
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.sim_backend.articulated import ArticulatedPlant
from herdsman.sim_backend.articulated_mjcf import (
    GROUND_FRICTION,
    PhysicsOptions,
    group_mjcf,
)
from herdsman.sim_backend.characters.base import COLLISION_GROUND, COLLISION_ROBOT
from herdsman.sim_backend.reduced_order import ROLLING_DAMPING_1_S, ReducedOrderPlant
from herdsman.sim_backend.reduced_order.options import GRAVITY_M_S2
from herdsman.sim_backend.terrain import (
    MAX_CELL_M,
    HeightGrid,
    ground_mjcf,
    height_grid,
    load_heights,
)
from tests.contract.specs import diff_drive_robot, point_mass_robot, spec_of

GRADE = 0.05
"""Rise over run of the test ramps (5 %)."""
FAST = MobilityLimits(max_speed_m_s=5.0, max_accel_m_s2=1000.0, max_turn_rate_rad_s=50.0)
"""Limits so loose that they never bind here."""


def ramp(grade: float = GRADE, *, start_x_m: float = -50.0, end_x_m: float = 450.0) -> Terrain:
    """A straight road along +x rising at a constant ``grade`` (z = grade · x)."""
    points = np.array([[start_x_m, 0.0, grade * start_x_m], [end_x_m, 0.0, grade * end_x_m]])
    return Terrain(course_points_xyz_m=points, closed=False, half_width_m=5.0)


def plateau() -> Terrain:
    """A road along +x: level at 0 m, a climb, then level at 12 m (from x = 240 m)."""
    points = np.array(
        [[0.0, 0.0, 0.0], [60.0, 0.0, 0.0], [120.0, 0.0, 0.0], [240.0, 0.0, 12.0],
         [300.0, 0.0, 12.0], [360.0, 0.0, 12.0]]
    )  # fmt: skip
    return Terrain(course_points_xyz_m=points, closed=False, half_width_m=5.0)


def hilly_bend() -> Terrain:
    """A bending road over a hill, to check the surface against the course's own profile."""
    points = np.array(
        [[0.0, 0.0, 0.0], [80.0, 10.0, 3.0], [150.0, 60.0, 6.0], [190.0, 140.0, 2.0],
         [260.0, 180.0, -1.0]]
    )  # fmt: skip
    return Terrain(course_points_xyz_m=points, closed=False, half_width_m=6.0)


def grid_of(terrain: Terrain) -> HeightGrid:
    grid = height_grid(terrain)
    assert grid is not None
    return grid


# ---- the grid -----------------------------------------------------------------------------


def test_the_road_follows_the_course_profile_and_is_level_across() -> None:
    terrain = hilly_bend()
    grid = grid_of(terrain)
    assert grid.cell_m == MAX_CELL_M
    path = CatmullRomPath(terrain.course_points_xyz_m, closed=False, half_width_m=6.0)
    s = np.linspace(5.0, path.length_m - 5.0, 400)
    centre, tangent = path.point_at(s), path.tangent_at(s)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    for lateral_m in (-6.0, -3.0, 0.0, 3.0, 6.0):
        xy = centre[:, :2] + lateral_m * left
        # Bilinear between 2 m nodes of the exact profile: within h²κ/8 of it, 2 mm on
        # this hill's crest (a vertical curvature of about 4e-3 1/m, four Atlanta hills').
        np.testing.assert_allclose(grid.height_at(xy[:, 0], xy[:, 1]), centre[:, 2], atol=2e-3)
    # The slope along the road is the profile's grade, across it nothing.
    dh_dx, dh_dy = grid.slope_at(centre[:, 0], centre[:, 1])
    along = dh_dx * tangent[:, 0] + dh_dy * tangent[:, 1]
    across = dh_dx * left[:, 0] + dh_dy * left[:, 1]
    grade = np.gradient(centre[:, 2], s)
    np.testing.assert_allclose(along, grade, atol=2e-3)
    assert np.abs(across).max() < 2e-3


def test_a_constant_grade_is_exact_and_beyond_the_grid_is_its_border() -> None:
    grid = grid_of(ramp())
    x = np.array([0.0, 100.0, 333.3, 440.0])
    for y in (-5.0, 0.0, 4.0):
        np.testing.assert_allclose(grid.height_at(x, np.full(4, y)), GRADE * x, atol=1e-9)
        np.testing.assert_allclose(grid.slope_at(x, np.full(4, y))[0], GRADE, atol=1e-9)
    # Just beyond the road's end the ground is level (the nearest course point is the end).
    assert grid.height_at(np.array([454.0]), np.array([0.0]))[0] == pytest.approx(22.5, abs=1e-6)
    far = grid.height_at(np.array([1.0e4]), np.array([1.0e4]))
    assert far[0] == pytest.approx(grid.heights_m[-1, -1])


def test_the_surroundings_blend_without_steps() -> None:
    grid = grid_of(hilly_bend())
    # The largest height difference between neighbouring nodes, as a grade.
    steepest = max(
        float(np.abs(np.diff(grid.heights_m, axis=axis)).max()) / grid.cell_m for axis in (0, 1)
    )
    assert steepest < 0.25


def test_copies_each_carry_the_ground() -> None:
    grid = grid_of(ramp()).with_copies(np.array([[0.0, 0.0], [2000.0, 0.0], [0.0, 3000.0]]))
    x = np.array([100.0, 2100.0, 100.0])
    y = np.array([0.0, 0.0, 3000.0])
    np.testing.assert_allclose(grid.height_at(x, y), GRADE * 100.0, atol=1e-9)
    _, ground = ground_mjcf(grid, friction="1 0.005 0.0001", contype=1, conaffinity=3)
    assert ground.count('type="hfield"') == 3


def test_level_courses_have_no_grid_and_keep_the_plane() -> None:
    flat = Terrain(
        course_points_xyz_m=np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]]),
        closed=True,
        half_width_m=2.0,
    )
    assert flat.level_height_m == 0.0
    assert height_grid(flat) is None
    assert height_grid(None) is None
    xml = group_mjcf([], PhysicsOptions(timestep_s=0.001), terrain=height_grid(flat))
    assert "hfield" not in xml
    assert '<geom name="ground" type="plane" size="0 0 1"' in xml


# ---- a ball on the MuJoCo height field ------------------------------------------------------

BALL_RADIUS_M = 0.1
BALL_MASS_KG = 2.0


def ball_model(grid: HeightGrid, start_m: FloatArray) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The plant's ground for ``grid`` and one free solid sphere at ``start_m``."""
    friction = " ".join(repr(value) for value in GROUND_FRICTION)
    asset, ground = ground_mjcf(
        grid,
        friction=friction,
        contype=COLLISION_GROUND,
        conaffinity=COLLISION_GROUND | COLLISION_ROBOT,
    )
    x, y, z = (float(value) for value in start_m)
    xml = (
        '<mujoco><option timestep="0.001" cone="elliptic"/>'
        f"<asset>{asset}</asset><worldbody>{ground}"
        f'<body name="ball" pos="{x!r} {y!r} {z!r}"><freejoint/>'
        f'<geom type="sphere" size="{BALL_RADIUS_M}" mass="{BALL_MASS_KG}" condim="3" '
        f'contype="{COLLISION_GROUND}" conaffinity="{COLLISION_GROUND}"/></body>'
        "</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    load_heights(model, grid)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def contact_normal_force_n(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    total = 0.0
    wrench = np.zeros(6)
    for index in range(data.ncon):
        mujoco.mj_contactForce(model, data, index, wrench)
        total += wrench[0]
    return total


@pytest.mark.parametrize("at_x_m", [30.0, 330.0])
def test_a_ball_rests_on_a_level_part_at_the_height_the_field_says(at_x_m: float) -> None:
    grid = grid_of(plateau())
    ground_m = float(grid.height_at(np.array([at_x_m]), np.array([1.3]))[0])
    assert ground_m == pytest.approx(0.0 if at_x_m < 100 else 12.0, abs=1e-6)
    model, data = ball_model(grid, np.array([at_x_m, 1.3, ground_m + BALL_RADIUS_M + 0.05]))
    mujoco.mj_step(model, data, nstep=2000)
    # At rest on the ground, within the field's float32 resolution and the soft contact's
    # millimetres of penetration.
    assert data.qpos[2] - BALL_RADIUS_M == pytest.approx(ground_m, abs=5e-3)
    assert np.abs(data.qvel[:3]).max() < 1e-3
    assert contact_normal_force_n(model, data) == pytest.approx(BALL_MASS_KG * 9.81, rel=0.02)


def test_a_ball_rolls_down_a_slope_at_five_sevenths_of_g_sin_theta() -> None:
    grade = 0.1
    grid = grid_of(ramp(grade))
    theta = math.atan(grade)
    start_x_m = 200.0
    ground_m = grade * start_x_m
    # Touching the slope: the centre one radius off the surface, along its normal.
    start = np.array(
        [
            start_x_m - BALL_RADIUS_M * math.sin(theta),
            0.0,
            ground_m + BALL_RADIUS_M * math.cos(theta),
        ]
    )
    model, data = ball_model(grid, start)
    duration_s = 2.0
    mujoco.mj_step(model, data, nstep=round(duration_s / model.opt.timestep))
    moved = data.qpos[:3] - start
    assert moved[0] < 0.0  # downhill, in −x
    assert moved[2] < 0.0
    assert abs(moved[1]) < 1e-3
    along_m = math.hypot(moved[0], moved[2])
    accel_m_s2 = 2.0 * along_m / duration_s**2
    # Rolling without slipping: a solid sphere accelerates at (5/7) g sin θ.
    assert accel_m_s2 == pytest.approx(5.0 / 7.0 * 9.81 * math.sin(theta), rel=0.05)
    # and it stays on the surface
    assert data.qpos[2] - BALL_RADIUS_M / math.cos(theta) == pytest.approx(
        grade * data.qpos[0], abs=5e-3
    )


def test_the_mujoco_plant_puts_robots_on_the_ground_at_their_start() -> None:
    robot = diff_drive_robot("a", backend="mujoco", limits=FAST)
    spec = spec_of([robot])
    setup = PlantSetup(
        initial_position_world_m=np.array([[100.0, 0.0, 0.0]]),
        initial_yaw_rad=np.zeros(1),
        physics_step_s=0.001,
        terrain=ramp(),
    )
    flat = dataclasses.replace(setup, terrain=None)
    with ArticulatedPlant(spec, setup) as plant, ArticulatedPlant(spec, flat) as level:
        plant.configure()
        level.configure()
        # The same stance, lifted to the highest ground under the footprint.
        top_m = GRADE * (100.0 + robot.radius_m)
        lift_m = plant.read().position_world_m[0, 2] - level.read().position_world_m[0, 2]
        assert lift_m == pytest.approx(top_m, abs=1e-9)
        plant.activate()
        plant.advance(1.0)
        state = plant.read()
        # It settled onto the slope (dropping the lift's few centimetres) and stands.
        assert state.position_world_m[0, 2] - level.read().position_world_m[0, 2] == (
            pytest.approx(GRADE * state.position_world_m[0, 0], abs=0.02)
        )
        assert state.attitude_rpy_rad[0, 1] == pytest.approx(-math.atan(GRADE), abs=0.01)


# ---- the reduced-order plant on a slope -----------------------------------------------------


def sim_on(
    terrain: Terrain | None, robots: list[RobotSpec], *, yaw_rad: float = 0.0
) -> ReducedOrderPlant:
    """A configured, active sim plant with the robots side by side at x = 100 m."""
    spec = spec_of(robots)
    n = spec.n_robots
    position = np.zeros((n, 3))
    position[:, 0] = 100.0
    position[:, 1] = np.arange(n) * 1.0 - 1.0
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.full(n, yaw_rad),
        physics_step_s=0.005,
        terrain=terrain,
    )
    plant = ReducedOrderPlant(spec, setup)
    plant.configure()
    plant.activate()
    return plant


def hold(plant: ReducedOrderPlant, commands: JointCommands, duration_s: float) -> None:
    start_s = plant.read().time_s
    for k in range(1, round(duration_s / 0.01) + 1):
        plant.read()
        plant.write(commands)
        plant.advance(start_s + k * 0.01)


def test_a_diff_drive_uphill_at_constant_torque_loses_what_gravity_takes() -> None:
    mass_kg, wheel_radius_m, torque_n_m = 10.0, 0.1, 0.5
    robots = [diff_drive_robot("a", mass_kg=mass_kg, limits=FAST)]
    commands = JointCommands(np.full(2, CommandMode.EFFORT, np.int8), np.full(2, torque_n_m))
    climbing, level = sim_on(ramp(), robots), sim_on(None, robots)
    with climbing, level:
        hold(climbing, commands, 2.0)
        hold(level, commands, 2.0)
        c = ROLLING_DAMPING_1_S
        drive_m_s2 = 2.0 * torque_n_m / wheel_radius_m / mass_kg
        sin_theta = GRADE / math.sqrt(1.0 + GRADE**2)
        # dv/dt = F/m − c v − g sin θ  →  v(t) = (F/m − g sin θ)(1 − e^(−ct)) / c
        gain = (1.0 - math.exp(-2.0 * c)) / c
        state, flat = climbing.read(), level.read()
        assert state.speed_m_s[0] == pytest.approx(
            (drive_m_s2 - GRAVITY_M_S2 * sin_theta) * gain, rel=2e-3
        )
        assert flat.speed_m_s[0] == pytest.approx(drive_m_s2 * gain, rel=2e-3)
        # z is the ground's height under it; the flat plant's stays where it started
        assert state.position_world_m[0, 2] == pytest.approx(
            GRADE * state.position_world_m[0, 0], abs=1e-9
        )
        assert flat.position_world_m[0, 2] == 0.0
    # Downhill (heading −x) the same torque gains what gravity gives.
    with sim_on(ramp(), robots, yaw_rad=math.pi) as descending:
        hold(descending, commands, 2.0)
        assert descending.read().speed_m_s[0] == pytest.approx(
            (drive_m_s2 + GRAVITY_M_S2 * sin_theta) * gain, rel=2e-3
        )


def test_a_point_mass_pushed_uphill_loses_what_gravity_takes() -> None:
    mass_kg, force_n = 5.0, 6.0
    robots = [point_mass_robot("a", mass_kg=mass_kg, limits=FAST)]
    commands = JointCommands(np.full(2, CommandMode.EFFORT, np.int8), np.array([force_n, 0.0]))
    with sim_on(ramp(), robots) as plant:
        hold(plant, commands, 2.0)
        state = plant.read()
        c = ROLLING_DAMPING_1_S
        pull_m_s2 = GRAVITY_M_S2 * GRADE / math.sqrt(1.0 + GRADE**2)
        expected = (force_n / mass_kg - pull_m_s2) * (1.0 - math.exp(-2.0 * c)) / c
        assert state.velocity_xy_m_s[0, 0] == pytest.approx(expected, rel=2e-3)
        assert abs(state.velocity_xy_m_s[0, 1]) < 1e-12
        assert state.position_world_m[0, 2] == pytest.approx(
            GRADE * state.position_world_m[0, 0], abs=1e-9
        )


def test_velocity_drives_report_the_effort_the_slope_takes() -> None:
    mass_kg, wheel_radius_m, speed_m_s = 10.0, 0.1, 1.0
    robots = [
        diff_drive_robot("dd", mass_kg=mass_kg, limits=FAST),
        point_mass_robot("pm", mass_kg=5.0, limits=FAST),
    ]
    goals = np.array([speed_m_s / wheel_radius_m, speed_m_s / wheel_radius_m, speed_m_s, 0.0])
    commands = JointCommands(np.full(4, CommandMode.VELOCITY, np.int8), goals)
    climbing, level = sim_on(ramp(), robots), sim_on(None, robots)
    with climbing, level:
        hold(climbing, commands, 3.0)
        hold(level, commands, 3.0)
        state, flat = climbing.read(), level.read()
        # The velocity loop holds the speed on the slope too; the drives supply m g sin θ.
        np.testing.assert_array_equal(state.joint_velocity, flat.joint_velocity)
        sin_theta = GRADE / math.sqrt(1.0 + GRADE**2)
        extra = state.joint_effort - flat.joint_effort
        wheel_n_m = mass_kg * GRAVITY_M_S2 * sin_theta * wheel_radius_m / 2.0
        np.testing.assert_allclose(extra[:2], wheel_n_m, rtol=1e-9)
        assert extra[2] == pytest.approx(5.0 * GRAVITY_M_S2 * sin_theta, rel=1e-9)
        assert extra[3] == pytest.approx(0.0, abs=1e-12)


# ---- flat courses are left as they were ------------------------------------------------------


def level_terrain() -> Terrain:
    points = np.array([[-50.0, 0.0, 0.0], [450.0, 0.0, 0.0]])
    return Terrain(course_points_xyz_m=points, closed=False, half_width_m=5.0)


def test_a_level_course_gives_the_reduced_order_plant_the_same_bits() -> None:
    robots = [diff_drive_robot("dd", limits=FAST), point_mass_robot("pm", limits=FAST)]
    velocity = JointCommands(
        np.full(4, CommandMode.VELOCITY, np.int8), np.array([8.0, 9.0, 0.7, -0.3])
    )
    effort = JointCommands(np.full(4, CommandMode.EFFORT, np.int8), np.array([0.3, 0.2, 2.0, 1.0]))
    states = []
    for terrain in (None, level_terrain()):
        with sim_on(terrain, robots) as plant:
            hold(plant, velocity, 1.0)
            hold(plant, effort, 1.0)
            states.append(plant.read())
    for field in ("position_world_m", "velocity_world_m_s", "joint_position", "joint_effort"):
        np.testing.assert_array_equal(getattr(states[0], field), getattr(states[1], field))


def test_a_level_course_gives_the_mujoco_plant_the_same_bits() -> None:
    spec = spec_of([diff_drive_robot("a", backend="mujoco", limits=FAST)])
    setup = PlantSetup(
        initial_position_world_m=np.array([[3.0, 1.0, 0.0]]),
        initial_yaw_rad=np.array([0.4]),
        physics_step_s=0.001,
    )
    commands = JointCommands(np.full(2, CommandMode.VELOCITY, np.int8), np.array([6.0, 8.0]))
    states = []
    for terrain in (None, level_terrain()):
        with ArticulatedPlant(spec, dataclasses.replace(setup, terrain=terrain)) as plant:
            plant.configure()
            plant.activate()
            for k in range(1, 51):
                plant.write(commands)
                plant.advance(k * 0.01)
            states.append(plant.read())
    np.testing.assert_array_equal(states[0].position_world_m, states[1].position_world_m)
    np.testing.assert_array_equal(states[0].joint_velocity, states[1].joint_velocity)
