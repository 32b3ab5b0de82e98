"""The hopper's MJCF fragment, the character registry and the joint layouts it relies on."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from herdsman.config.schema import ARTICULATED_EFFORT_JOINTS, ARTICULATED_SENSED_JOINTS
from herdsman.controller.hal import CommandMode, JointCommands, SpecError
from herdsman.controller.hal.safety import filter_commands
from herdsman.controller.robot_models import ARTICULATED_JOINTS, build_spec
from herdsman.sim_backend.articulated_mjcf import PhysicsOptions, group_mjcf
from herdsman.sim_backend.characters import CHARACTERS, CharacterFragment, load_character
from herdsman.sim_backend.characters.hopper import (
    FOOT_MASS_KG,
    FOOT_RADIUS_M,
    LEG_MASS_KG,
    LOWER_LEG_MASS_KG,
    ROD_RADIUS_M,
    SPRING_STIFFNESS_N_M,
    UPPER_LEG_LENGTH_M,
    UPPER_LEG_MASS_KG,
    UPPER_LEG_RADIUS_M,
    Hopper,
    capsule_inertia,
    standing_hip_height_m,
)
from tests.locomotion.hopper_sim import hopper_robot


def _compile(fragments: list[CharacterFragment]) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(group_mjcf(fragments, PhysicsOptions(timestep_s=0.001)))


def _fragment(prefix: str = "r0/", **overrides: object) -> CharacterFragment:
    robot = dataclasses.replace(hopper_robot("h"), **overrides)
    return Hopper().fragment(
        robot,
        prefix=prefix,
        position_world_m=np.array([1.0, 2.0, 0.0]),
        yaw_rad=0.5,
        rng=np.random.default_rng(0),
    )


def test_the_fragment_compiles_with_the_masses_and_joints_of_the_spec() -> None:
    model = _compile([_fragment()])
    root = model.body("r0/root")
    assert root.subtreemass[0] == pytest.approx(17.0)
    for name in Hopper.joint_names:
        assert model.joint(f"r0/{name}").id >= 0
        assert model.actuator(f"r0/{name}").id >= 0
    assert model.jnt_type[model.joint("r0/leg").id] == mujoco.mjtJoint.mjJNT_SLIDE
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.xpos[root.id][2] == pytest.approx(standing_hip_height_m() + 0.05)
    foot = model.body("r0/leg_lower").id
    assert data.xpos[foot][2] == pytest.approx(0.03 + 0.05)  # the foot sphere is 5 cm up


def test_a_hopper_standing_on_its_spring_compresses_it_by_its_weight() -> None:
    model = _compile([_fragment()])
    data = mujoco.MjData(model)
    # Hold the body and hip still by hand, and damp the leg critically for the test, so
    # the landing's bounce dies out (the real leg damping rings for seconds).
    leg_dof = model.joint("r0/leg").dofadr[0]
    hips = [model.joint(f"r0/{name}").dofadr[0] for name in ("hip_roll", "hip_pitch")]
    model.dof_damping[leg_dof] = 2.0 * np.sqrt(SPRING_STIFFNESS_N_M * 17.0)
    for _ in range(2000):
        data.qvel[3:6] = 0.0
        data.qvel[hips] = 0.0
        mujoco.mj_step(model, data)
    leg = data.qpos[model.joint("r0/leg").qposadr[0]]
    sprung_kg = 17.0 - 0.35  # the lower leg is not on the spring
    expected = 0.56 - sprung_kg * 9.81 / SPRING_STIFFNESS_N_M
    assert leg == pytest.approx(expected, abs=0.004)


def test_identical_default_blocks_of_many_robots_are_emitted_once() -> None:
    block = '<default class="hopper_test"><geom rgba="1 0 0 1"/></default>'
    fragments = [dataclasses.replace(_fragment(f"r{k}/"), default_xml=block) for k in range(3)]
    assert group_mjcf(fragments, PhysicsOptions(timestep_s=0.001)).count(block) == 1
    clash = dataclasses.replace(
        fragments[0], default_xml='<default class="hopper_test"><geom rgba="0 1 0 1"/></default>'
    )
    with pytest.raises(SpecError, match="two different"):
        group_mjcf([*fragments, clash], PhysicsOptions(timestep_s=0.001))


def test_too_light_a_hopper_is_refused() -> None:
    with pytest.raises(ValueError, match="mass_kg"):
        _fragment(mass_kg=LEG_MASS_KG + 0.5)


def test_the_registry_loads_characters_by_model_and_names_unknown_ones() -> None:
    assert set(CHARACTERS) >= {"hopper", "bicycle", "diff_drive"}
    hopper = load_character("hopper")
    assert hopper.model == "hopper"
    assert hopper.joint_names == tuple(name for name, _, _ in ARTICULATED_JOINTS["hopper"])
    with pytest.raises(SpecError, match="no character for model 'tank'"):
        load_character("tank")


def test_the_schema_and_the_joint_layouts_agree() -> None:
    for model, layout in ARTICULATED_JOINTS.items():
        effort = tuple(name for name, _, modes in layout if CommandMode.EFFORT in modes)
        sensed = tuple(name for name, _, modes in layout if not modes)
        assert ARTICULATED_EFFORT_JOINTS[model] == effort
        assert ARTICULATED_SENSED_JOINTS.get(model, ()) == sensed


def test_a_sensed_only_joint_is_always_disabled_by_the_safety_filter() -> None:
    bike = dataclasses.replace(hopper_robot("bike"), model="bicycle", joint_effort_limits={})
    spec = build_spec([bike, hopper_robot("hop")])
    crank = int(spec.joint_indices("crank")[0])
    assert spec.joints[crank].modes == frozenset()
    commands = JointCommands(
        np.full(spec.n_joints, CommandMode.EFFORT, dtype=np.int8), np.full(spec.n_joints, 5.0)
    )
    sent = filter_commands(
        spec, commands, measured_position=np.zeros(spec.n_joints), robot_enabled=np.ones(2, bool)
    )
    assert sent.mode[crank] == CommandMode.DISABLED
    assert sent.value[crank] == 0.0
    others = np.arange(spec.n_joints) != crank
    assert np.all(sent.mode[others] == CommandMode.EFFORT)


def test_effort_limits_per_joint_reach_the_spec() -> None:
    spec = build_spec([hopper_robot("hop")])
    limits = dict(zip([j.name for j in spec.joints], spec.joint_effort_limit, strict=True))
    assert limits == {"hip_roll": 60.0, "hip_pitch": 60.0, "leg": 800.0, "yaw_wheel": 5.0}
    with pytest.raises(SpecError, match="has no joint 'knee'"):
        build_spec([dataclasses.replace(hopper_robot("x"), joint_effort_limits={"knee": 1.0})])


def test_capsule_inertia_is_mujocos() -> None:
    mass, radius, length = 1.3, 0.04, 0.3
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="b"><freejoint/>'
        f'<geom type="capsule" fromto="0 0 0 0 0 {length}" size="{radius}" mass="{mass}"/>'
        "</body></worldbody></mujoco>"
    )
    across, along = capsule_inertia(mass, radius, length)
    np.testing.assert_allclose(model.body("b").inertia, [across, across, along], rtol=1e-14)


def test_the_leg_inertials_are_those_of_the_capsule_and_sphere_geoms() -> None:
    # The legs as they were built before: mass-only capsules and the foot sphere's mass.
    leg_upper = (
        f'<geom type="capsule" fromto="0 0 0 0 0 {-UPPER_LEG_LENGTH_M}" '
        f'size="{UPPER_LEG_RADIUS_M}" mass="{UPPER_LEG_MASS_KG}" contype="0" conaffinity="0"/>'
    )
    leg_lower = (
        f'<geom type="capsule" fromto="0 0 0 0 0 {UPPER_LEG_LENGTH_M}" size="{ROD_RADIUS_M}" '
        f'mass="{LOWER_LEG_MASS_KG - FOOT_MASS_KG}" contype="0" conaffinity="0"/>'
        f'<geom type="sphere" size="{FOOT_RADIUS_M}" mass="{FOOT_MASS_KG}"/>'
    )
    geoms = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="root"><freejoint/><geom size="0.1"/>'
        f'<body name="leg_upper">{leg_upper}</body>'
        f'<body name="leg_lower">{leg_lower}</body>'
        "</body></worldbody></mujoco>"
    )
    model = _compile([_fragment()])
    assert model.ngeom == 1 + 2  # the ground, the body sphere, the foot: no leg geoms
    for name in ("leg_upper", "leg_lower"):
        ours, theirs = model.body(f"r0/{name}"), geoms.body(name)
        np.testing.assert_allclose(ours.mass, theirs.mass, rtol=1e-15)
        np.testing.assert_allclose(ours.ipos, theirs.ipos, rtol=1e-15, atol=1e-17)
        np.testing.assert_allclose(ours.iquat, theirs.iquat, atol=1e-15)
        np.testing.assert_allclose(ours.inertia, theirs.inertia, rtol=1e-14)
