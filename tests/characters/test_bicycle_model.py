"""The bicycle character: parameter tables, the MJCF it writes, and the model MuJoCo builds."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from herdsman.controller.hal.plant import PlantSetup
from herdsman.controller.hal.types import MobilityLimits, RobotSpec
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.articulated import ArticulatedPlant
from herdsman.sim_backend.articulated_mjcf import PhysicsOptions, group_mjcf
from herdsman.sim_backend.characters.base import CharacterFragment
from herdsman.sim_backend.characters.bicycle import (
    BICYCLE_JOINTS,
    Bicycle,
    _mass_part,
    bicycle_fragment,
    bicycle_geometry,
    rider_for,
)
from herdsman.sim_backend.characters.bicycle_parameters import (
    RIDER_LINKS,
    ParameterError,
    load_bicycle,
    load_rider,
)

LIMITS = {"steer": 40.0, "leg_left": 1000.0, "leg_right": 1000.0, "lean": 300.0}
DE_LEVA_REFERENCE_MASS_KG = 8.35 / 0.1416  # the paper's upper leg is de Leva's 14.16 %


def robot(robot_type: str = "bicycle_human", name: str = "b0") -> RobotSpec:
    return RobotSpec(
        name=name,
        robot_type=robot_type,
        model="bicycle",
        group="g",
        backend="mujoco",
        radius_m=1.0,
        limits=MobilityLimits(max_speed_m_s=9.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=0.4),
        mass_kg=90.0,
        drive_effort_limit=40.0,
        joint_effort_limits=dict(LIMITS),
    )


def compile_fragments(*fragments: CharacterFragment) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(
        group_mjcf(list(fragments), PhysicsOptions(timestep_s=0.001))
    )
    data = mujoco.MjData(model)
    for fragment in fragments:
        for name, value in fragment.initial_qvel.items():
            joint, _, component = name.partition(":")
            dof = model.jnt_dofadr[model.joint(joint).id] + (int(component) if component else 0)
            data.qvel[dof] = value
    mujoco.mj_forward(model, data)
    return model, data


def rider_fragment(rider: str = "human", *, crank_angle_rad: float = 1.0) -> CharacterFragment:
    return bicycle_fragment(
        load_bicycle("road"),
        load_rider(rider),
        prefix="r0/",
        position_world_m=np.array([2.0, -1.0, 0.0]),
        yaw_rad=0.4,
        speed_m_s=5.0,
        crank_angle_rad=crank_angle_rad,
        effort_limits=LIMITS,
    )


def test_benchmark_table_is_meijaard_2007_table_1() -> None:
    bicycle = load_bicycle("benchmark")
    assert bicycle.wheelbase_m == 1.02
    assert bicycle.trail_m == 0.08
    assert bicycle.steer_axis_tilt_rad == pytest.approx(math.pi / 10.0)
    assert (bicycle.rear_wheel_radius_m, bicycle.rear_wheel_mass_kg) == (0.3, 2.0)
    assert bicycle.rear_wheel_inertia_kg_m2 == (0.0603, 0.12)
    assert (bicycle.front_wheel_radius_m, bicycle.front_wheel_mass_kg) == (0.35, 3.0)
    assert bicycle.front_wheel_inertia_kg_m2 == (0.1405, 0.28)
    assert bicycle.rear_body_com_m == (0.3, -0.9)
    assert bicycle.rear_body_mass_kg == 85.0
    assert bicycle.rear_body_inertia_kg_m2 == (9.2, 11.0, 2.8, 2.4)
    assert bicycle.front_body_com_m == (0.9, -0.7)
    assert bicycle.front_body_mass_kg == 4.0
    assert bicycle.front_body_inertia_kg_m2 == (0.05892, 0.06, 0.00708, -0.00756)
    assert bicycle.rider_included
    assert bicycle.mount is None


def test_geometry_puts_the_steer_axis_one_trail_ahead_of_the_front_contact() -> None:
    bicycle = load_bicycle("benchmark")
    geometry = bicycle_geometry(bicycle)
    axis = geometry.steer_axis
    assert math.atan2(-axis[0], axis[2]) == pytest.approx(math.pi / 10.0)
    # Where the axis meets the ground (z = −r_R in the root frame) ...
    point = geometry.steer_axis_point_m
    ground_x = point[0] + (-bicycle.rear_wheel_radius_m - point[2]) * axis[0] / axis[2]
    assert ground_x - bicycle.wheelbase_m == pytest.approx(bicycle.trail_m)
    # ... and the hub lies perpendicular to it, a small fork offset ahead.
    assert np.dot(geometry.front_hub_m - point, axis) == pytest.approx(0.0, abs=1e-12)
    assert 0.0 < geometry.fork_offset_m < 0.06


def test_benchmark_model_has_the_tabulated_masses_and_inertias() -> None:
    bicycle = load_bicycle("benchmark")
    fragment = bicycle_fragment(
        bicycle,
        None,
        prefix="b/",
        position_world_m=np.zeros(3),
        yaw_rad=0.0,
        speed_m_s=0.0,
        crank_angle_rad=0.0,
        effort_limits={"steer": 10.0},
    )
    model, _ = compile_fragments(fragment)
    assert model.nv == 9  # free joint, two wheels, steer: the Whipple model's bodies
    rear, wheel_r, front, wheel_f = (
        model.body(f"b/{name}").id for name in ("root", "rear_wheel", "fork", "front_wheel")
    )
    assert model.body_mass[rear] == pytest.approx(85.0)
    # Principal moments of the tabulated rear-body tensor [[9.2, 2.4], [2.4, 2.8]], I_yy 11.
    assert sorted(model.body_inertia[rear]) == pytest.approx([2.0, 10.0, 11.0])
    assert model.body_ipos[rear] == pytest.approx([0.3, 0.0, 0.6])  # 0.9 m up, hub at 0.3
    assert model.body_mass[front] == pytest.approx(4.0)
    assert sorted(model.body_inertia[front]) == pytest.approx([0.006, 0.06, 0.06])
    assert sorted(model.body_inertia[wheel_r]) == pytest.approx([0.0603, 0.0603, 0.12])
    assert sorted(model.body_inertia[wheel_f]) == pytest.approx([0.1405, 0.1405, 0.28])
    assert model.body_mass[wheel_r] + model.body_mass[wheel_f] == pytest.approx(5.0)


def test_riders_use_the_paper_and_de_leva() -> None:
    human = load_rider("human")
    assert set(human.links) == set(RIDER_LINKS)
    assert human.link("head").mass_kg == 5.89
    assert human.link("head").inertia_kg_m2 == (0.030, 0.033, 0.023)
    assert human.link("torso").mass_kg == 29.27
    assert human.link("torso").com_to_neck_m == (0.012, 0.0, 0.32)
    assert human.link("upper_leg").inertia_kg_m2 == (0.15, 0.16, 0.025)
    # de Leva's mass fractions of a body of 8.35 kg / 0.1416 = 58.97 kg.
    for link, fraction in (
        ("pelvis", 0.1117),
        ("lower_leg", 0.0433),
        ("foot", 0.0137),
        ("upper_arm", 0.0271),
        ("forearm", 0.0162),
        ("hand", 0.0061),
    ):
        assert human.link(link).mass_kg == pytest.approx(
            fraction * DE_LEVA_REFERENCE_MASS_KG, abs=0.002
        )
    # de Leva's shank: I_transverse = m (0.246 × 0.434 m)².
    shank = human.link("lower_leg")
    assert shank.inertia_kg_m2[0] == pytest.approx(shank.mass_kg * (0.246 * 0.434) ** 2)
    assert human.mass_kg == pytest.approx(71.0, abs=0.05)


def test_alien_has_a_heavy_upper_body_on_light_legs() -> None:
    human, alien = load_rider("human"), load_rider("alien")
    upper = ("head", "torso", "upper_arm", "forearm", "hand")
    legs = ("upper_leg", "lower_leg", "foot")
    for link in upper:
        assert alien.link(link).mass_kg == pytest.approx(1.5 * human.link(link).mass_kg, rel=1e-3)
    for link in legs:
        assert alien.link(link).mass_kg == pytest.approx(0.5 * human.link(link).mass_kg, rel=1e-3)
    assert alien.mass_kg > human.mass_kg


@pytest.mark.parametrize(("rider", "mass_kg"), [("human", 90.795), ("alien", 99.577)])
def test_rider_model_compiles_with_the_rider_on_the_bicycle(rider: str, mass_kg: float) -> None:
    model, data = compile_fragments(rider_fragment(rider))
    assert model.body_subtreemass[model.body("r0/root").id] == pytest.approx(mass_kg, abs=1e-3)
    assert model.nv == 15
    for joint in BICYCLE_JOINTS:
        assert model.joint(f"r0/{joint}").id >= 0
    for joint in ("steer", "leg_left", "leg_right", "lean"):
        actuator = model.actuator(f"r0/{joint}")
        assert model.actuator_trnid[actuator.id, 0] == model.joint(f"r0/{joint}").id
        assert model.actuator_ctrlrange[actuator.id] == pytest.approx(
            [-LIMITS[joint], LIMITS[joint]]
        )
    with pytest.raises(KeyError):
        model.actuator("r0/crank")  # the legs drive the crank
    # The loop pelvis-thigh-shank-pedal closes exactly at the start, and moves consistently.
    equality_rows = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert np.abs(data.efc_pos[equality_rows]).max() < 1e-9
    assert np.abs(data.efc_vel[equality_rows]).max() < 1e-9


def test_joints_read_crank_angle_and_leg_length() -> None:
    bicycle = load_bicycle("road")
    assert bicycle.mount is not None
    angle = 1.3
    model, data = compile_fragments(rider_fragment(crank_angle_rad=angle))
    assert data.qpos[model.jnt_qposadr[model.joint("r0/crank").id]] == pytest.approx(angle)
    # Leg length: the slide reads the hip-to-pedal distance.
    hip = np.array([bicycle.mount.hip_m[0], -bicycle.mount.hip_m[1]])
    bracket = np.array([bicycle.mount.bottom_bracket_m[0], -bicycle.mount.bottom_bracket_m[1]])
    length = bicycle.mount.crank_length_m
    left = bracket + length * np.array([math.sin(angle), math.cos(angle)])
    right = bracket - length * np.array([math.sin(angle), math.cos(angle)])
    for side, pedal in (("left", left), ("right", right)):
        qpos = data.qpos[model.jnt_qposadr[model.joint(f"r0/leg_{side}").id]]
        assert qpos == pytest.approx(float(np.linalg.norm(pedal - hip)))


def test_fixed_gear_couples_crank_and_rear_wheel() -> None:
    bicycle = load_bicycle("road")
    assert bicycle.mount is not None
    model, data = compile_fragments(rider_fragment())
    crank = model.jnt_qposadr[model.joint("r0/crank").id]
    wheel = model.jnt_qposadr[model.joint("r0/rear_wheel").id]
    start = data.qpos[[crank, wheel]].copy()
    mujoco.mj_step(model, data, nstep=300)
    turned = data.qpos[[crank, wheel]] - start
    assert turned[1] > 2.0  # rolled ~1.5 m
    assert turned[1] == pytest.approx(bicycle.mount.gear_ratio * turned[0], rel=1e-3)


def test_wheels_roll_without_slipping_at_the_start() -> None:
    model, data = compile_fragments(rider_fragment())
    for wheel in ("rear_wheel", "front_wheel"):
        body = model.body(f"r0/{wheel}").id
        radius = float(model.geom_size[model.body_geomadr[body], 0])
        velocity = np.zeros(6)
        bottom = data.xpos[body] - np.array([0.0, 0.0, radius])
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
        # Velocity of the bottom of the wheel: v + ω × (bottom − centre).
        contact = velocity[3:] + np.cross(velocity[:3], bottom - data.xpos[body])
        assert np.abs(contact).max() < 1e-9
    root_speed = np.linalg.norm(data.qvel[:2])
    assert root_speed == pytest.approx(5.0)


def test_character_picks_the_rider_from_the_type_and_the_phase_from_the_rng() -> None:
    assert rider_for(robot("bicycle_alien")) == "alien"
    assert rider_for(robot("bicycle_human")) == "human"
    assert rider_for(robot("alien")) == "alien"
    assert rider_for(robot("racer")) == "human"
    character = Bicycle()
    assert character.model == "bicycle"
    assert character.joint_names == ("steer", "crank", "leg_left", "leg_right", "lean")

    def xml(robot_type: str, seed: int) -> str:
        return character.fragment(
            robot(robot_type),
            prefix="r0/",
            position_world_m=np.zeros(3),
            yaw_rad=0.0,
            rng=np.random.default_rng(seed),
        ).worldbody_xml

    assert xml("bicycle_human", 3) == xml("bicycle_human", 3)
    assert xml("bicycle_human", 3) != xml("bicycle_human", 4)
    assert xml("bicycle_human", 3) != xml("bicycle_alien", 3)
    assert Bicycle(rider="alien").rider(robot("bicycle_human")).name == "alien"


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ParameterError, match="includes a rigid rider"):
        Bicycle(bicycle="benchmark")
    with pytest.raises(ParameterError, match="no bicycle 'tandem'"):
        load_bicycle("tandem")
    with pytest.raises(ParameterError, match="no rider 'robot'"):
        load_rider("robot")
    with pytest.raises(ParameterError, match="not physical"):
        _mass_part(1.0, np.zeros(3), np.diag([1.0, 1.0, 3.0]), "rod")
    with pytest.raises(ParameterError, match="needs a rider"):
        bicycle_fragment(
            load_bicycle("road"),
            None,
            prefix="",
            position_world_m=np.zeros(3),
            yaw_rad=0.0,
            speed_m_s=0.0,
            crank_angle_rad=0.0,
            effort_limits=LIMITS,
        )


def test_plant_reports_the_bicycle_rolling_at_its_start_speed() -> None:
    spec = build_spec([robot("bicycle_human", "b0"), robot("bicycle_alien", "b1")])
    setup = PlantSetup(
        initial_position_world_m=np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]]),
        initial_yaw_rad=np.array([0.0, 0.5]),
        seed=2,
        physics_step_s=0.001,
    )
    with ArticulatedPlant(spec, setup) as plant:
        plant.configure()
        state = plant.read()
        assert state.speed_m_s == pytest.approx([5.0, 5.0])
        assert state.yaw_rad == pytest.approx([0.0, 0.5])
        assert state.attitude_rpy_rad[:, 0] == pytest.approx([0.0, 0.0], abs=1e-12)
        # The rear hub is the root: 0.3 m up.
        assert state.position_world_m[:, 2] == pytest.approx([0.3, 0.3])
        crank = spec.joint_indices("crank")
        assert np.all(
            (state.joint_position[crank] >= 0.0) & (state.joint_position[crank] < 2 * math.pi)
        )
