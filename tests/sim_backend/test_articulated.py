"""The articulated MuJoCo plant beyond the contract: faults, falls, instability, seeds."""

from __future__ import annotations

import copy
import dataclasses
import math

import mujoco
import numpy as np
import pytest

from herdsman.controller.hal import (
    CommandMode,
    Health,
    JointCommands,
    PlantSetup,
    SpecError,
    create_plant,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend import _articulated_kernels as kernels
from herdsman.sim_backend.articulated import RUNAWAY_SPEED, UNSTABLE_REASON, ArticulatedPlant
from herdsman.sim_backend.articulated_model import (
    explicit_damping_is_accurate,
    physics_step_for,
    rpy_from_quaternion,
)
from tests.contract.specs import diff_drive_robot, point_mass_robot
from tests.locomotion.hopper_sim import constant, hopper_robot, make_hoppers
from tests.sim_backend.articulated_reference import rotate_to_world


def _states_equal(first: object, second: object) -> None:
    for item in dataclasses.fields(first):  # type: ignore[arg-type]
        a, b = getattr(first, item.name), getattr(second, item.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=item.name)
        else:
            assert a == b, item.name


def _diff_drives(positions: list[tuple[float, float]], yaws: list[float], **options: object):
    robots = [diff_drive_robot(f"dd-{k}", backend="mujoco") for k in range(len(positions))]
    spec = build_spec(robots)
    position = np.zeros((len(positions), 3))
    position[:, :2] = positions
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.asarray(yaws, dtype=float),
        physics_step_s=0.001,
        options=dict(options),
    )
    plant = create_plant("mujoco", spec, setup)
    plant.configure()
    plant.activate()
    return plant


def test_the_physics_step_is_the_setups_up_to_2_ms_else_split_to_at_most_1_ms() -> None:
    assert physics_step_for(0.001) == 0.001
    assert physics_step_for(0.002) == 0.002
    assert physics_step_for(0.005) == pytest.approx(0.001)
    assert physics_step_for(0.01) == pytest.approx(0.001)
    assert physics_step_for(0.0025) == pytest.approx(0.0025 / 3)


def test_hoppers_are_deterministic_under_a_seed_and_differ_across_seeds() -> None:
    ends = []
    for seed in (3, 3, 4):
        run = make_hoppers(3, seed=seed, disturbance_force_std_n=5.0, initial_yaw_noise_rad=0.1)
        run.run(1.0, constant(3, 0.3, 0.5))
        ends.append(run.plant.read())
        run.plant.shutdown()
    _states_equal(ends[0], ends[1])
    assert not np.array_equal(ends[0].position_world_m, ends[2].position_world_m)


def test_an_uncontrolled_hopper_falls_over_and_is_faulted_with_its_tilt() -> None:
    run = make_hoppers(2)
    spec = run.plant.spec
    run.plant.apply_impulse(0, np.array([0.0, 3.0, 0.0]))  # a nudge: it lands off balance
    for k in range(1, 1501):
        state = run.plant.read()
        commands = JointCommands.disabled(spec)
        # Hopper 1 is controlled, hopper 0 gets nothing: it lands and topples.
        ours = JointCommands.disabled(spec)
        run.locomotion.write(state, constant(2, 0.0, 0.0)(state.time_s), ours)
        mine = spec.joint_robot_index == 1
        commands.mode[mine], commands.value[mine] = ours.mode[mine], ours.value[mine]
        run.plant.write(commands)
        run.plant.advance(k * 0.002)
    state = run.plant.read()
    assert state.health[0] == Health.FAULT
    assert state.health_reason[0].startswith("fell over (")
    assert state.health_reason[0].endswith(" rad)")
    tilt = float(state.health_reason[0].split()[-2])
    assert abs(tilt) > 1.0
    assert state.health[1] == Health.OK
    effort = np.full(spec.n_joints, CommandMode.EFFORT, dtype=np.int8)
    sent = run.plant.write(JointCommands(effort, np.ones(spec.n_joints)))
    assert np.all(sent.mode[spec.joint_robot_index == 0] == CommandMode.DISABLED)


def test_a_robot_whose_physics_blows_up_is_isolated_and_the_others_keep_going() -> None:
    run = make_hoppers(3)
    run.run(0.5, constant(3, 0.0, 0.0))
    plant = run.plant
    dof = int(plant.model.body(f"{plant.robot_prefix(1)}root").dofadr[0])
    plant.data.qvel[dof] = math.nan
    run.run(1.0, constant(3, 0.0, 0.0))
    state = plant.read()
    assert state.health[1] == Health.FAULT
    assert state.health_reason[1] == UNSTABLE_REASON
    assert plant.unstable_repairs >= 1
    for name in ("position_world_m", "velocity_world_m_s", "joint_position", "joint_velocity"):
        assert np.all(np.isfinite(getattr(state, name))), name
    assert np.all(np.isfinite(plant.data.qpos))
    assert state.health[0] == Health.OK
    assert state.health[2] == Health.OK


def test_a_runaway_robot_is_found_inside_a_batched_advance() -> None:
    run = make_hoppers(2)
    run.run(0.2, constant(2, 0.0, 0.0))
    plant = run.plant
    dof = int(plant.model.body(f"{plant.robot_prefix(0)}root").dofadr[0])
    state = plant.read()
    plant.write(JointCommands.disabled(plant.spec))
    plant.data.qvel[dof] = 5e3  # far beyond any real hopper
    plant.advance(state.time_s + 0.05)  # 50 steps in one call
    after = plant.read()
    assert after.health[0] == Health.FAULT
    assert after.health_reason[0] == UNSTABLE_REASON
    assert after.health[1] == Health.OK
    assert np.abs(plant.data.qvel).max() < 1e3


def test_scheduled_faults_fire_at_their_time() -> None:
    run = make_hoppers(2, faults=[{"robot": "hopper-1", "at_s": 0.25, "reason": "leg valve stuck"}])
    run.run(0.2, constant(2, 0.0, 0.0))
    assert run.plant.read().health[1] == Health.OK
    run.run(0.1, constant(2, 0.0, 0.0))
    state = run.plant.read()
    assert state.health_reason[1] == "leg valve stuck"
    assert state.last_good_time_s[1] == pytest.approx(0.25, abs=0.002)
    run.plant.clear_fault(1)
    assert run.plant.read().health[1] == Health.OK


def test_robots_that_collide_are_reported_as_contact_pairs() -> None:
    # Two diff drives 1 m apart, facing each other, driven together.
    plant = _diff_drives([(0.0, 0.0), (1.0, 0.0), (10.0, 0.0)], [0.0, math.pi, 0.0])
    spec = plant.spec
    assert plant.read().contact_pairs.shape == (0, 2)
    wheel_speed = np.full(spec.n_joints, 5.0)
    mode = np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8)
    commands = JointCommands(mode, wheel_speed)
    seen = set()
    for k in range(1, 151):
        plant.write(commands)
        plant.advance(k * 0.01)
        seen |= {tuple(pair) for pair in plant.read().contact_pairs.tolist()}
    assert seen == {(0, 1)}
    assert plant.contact_events >= 1  # type: ignore[attr-defined]
    plant.shutdown()


def test_an_impulse_changes_the_velocity_by_impulse_over_mass() -> None:
    run = make_hoppers(1)
    plant = run.plant
    before = plant.read().velocity_world_m_s[0].copy()
    plant.apply_impulse(0, np.array([17.0, -8.5, 0.0]))
    np.testing.assert_allclose(plant.read().velocity_world_m_s[0] - before, [1.0, -0.5, 0.0])
    with pytest.raises(SpecError, match="impulse"):
        plant.apply_impulse(0, np.array([math.nan, 0.0, 0.0]))


def test_a_hoppers_leg_joint_reads_its_length_and_it_starts_just_above_the_ground() -> None:
    run = make_hoppers(1)
    state = run.plant.read()
    assert state.joint_position[2] == pytest.approx(0.55)
    assert state.position_world_m[0, 2] == pytest.approx(0.55 + 0.03 + 0.05)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"fall_tilt": 1.0}, "unknown key 'fall_tilt'; did you mean 'fall_tilt_rad'"),
        ({"fall_tilt_rad": -1.0}, "fall_tilt_rad"),
        ({"fall_tilt_rad": 4.0}, "fall_tilt_rad': must be less than or equal to 3.14"),
        ({"disturbance_force_std_n": "strong"}, "disturbance_force_std_n"),
        ({"solver_iterations": 0}, "solver_iterations"),
    ],
)
def test_bad_options_are_refused(options: dict[str, object], match: str) -> None:
    spec = build_spec([hopper_robot("h")])
    setup = PlantSetup(
        initial_position_world_m=np.zeros((1, 3)), initial_yaw_rad=np.zeros(1), options=options
    )
    with pytest.raises(SpecError, match=match):
        ArticulatedPlant(spec, setup)


def test_a_model_without_a_character_is_refused() -> None:
    spec = build_spec([point_mass_robot("pm")])
    setup = PlantSetup(initial_position_world_m=np.zeros((1, 3)), initial_yaw_rad=np.zeros(1))
    with pytest.raises(SpecError, match="no character for model 'point_mass'"):
        ArticulatedPlant(spec, setup)


def test_mujoco_autoreset_is_off_and_the_step_is_fixed() -> None:
    run = make_hoppers(1)
    model = run.plant.model
    assert model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    assert model.opt.timestep == 0.001
    run.plant.advance(0.0237)
    assert run.plant.read().time_s == 0.0237
    assert run.plant.data.time == pytest.approx(0.023)


def test_the_state_read_is_the_root_pose_and_joints_of_the_mujoco_state() -> None:
    run = make_hoppers(3)
    run.run(0.7, constant(3, 2.0, 0.8))  # hopping, turning: every angle and rate nonzero
    plant = run.plant
    state = plant.read()
    model, data = plant.model, plant.data
    roots = [model.body(f"{plant.robot_prefix(k)}root") for k in range(3)]
    qpos = np.array([data.qpos[model.jnt_qposadr[b.jntadr[0]] :][:7] for b in roots])
    qvel = np.array([data.qvel[model.jnt_dofadr[b.jntadr[0]] :][:6] for b in roots])
    np.testing.assert_array_equal(state.position_world_m, qpos[:, :3])
    np.testing.assert_allclose(state.attitude_rpy_rad, rpy_from_quaternion(qpos[:, 3:]), atol=1e-15)
    np.testing.assert_array_equal(state.velocity_world_m_s, qvel[:, :3])
    np.testing.assert_allclose(
        state.angular_velocity_world_rad_s, rotate_to_world(qpos[:, 3:], qvel[:, 3:]), atol=1e-15
    )
    # The world-frame rate is MuJoCo's own: cvel of the state read (after mj_forward; a
    # step leaves cvel at the state before it).
    forward = mujoco.MjData(model)
    mujoco.mj_copyData(forward, model, data)
    mujoco.mj_forward(model, forward)
    np.testing.assert_allclose(
        state.angular_velocity_world_rad_s, forward.cvel[[b.id for b in roots], :3], atol=1e-12
    )
    spec_joints = plant.spec.joints
    joints = [model.joint(f"{plant.robot_prefix(j.robot_index)}{j.name}") for j in spec_joints]
    np.testing.assert_array_equal(state.joint_position, [data.qpos[j.qposadr[0]] for j in joints])
    np.testing.assert_array_equal(state.joint_velocity, [data.qvel[j.dofadr[0]] for j in joints])
    np.testing.assert_array_equal(
        state.joint_effort, [data.qfrc_actuator[j.dofadr[0]] for j in joints]
    )
    assert all(a.flags.c_contiguous for a in (state.position_world_m, state.joint_effort))


def test_hoppers_integrate_with_explicit_damping_and_servos_implicitly() -> None:
    hoppers = make_hoppers(2).plant.model
    assert hoppers.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert hoppers.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    assert explicit_damping_is_accurate(hoppers)
    stiff = copy.deepcopy(hoppers)
    stiff.dof_damping[stiff.dof_damping > 0] = 2000.0  # h·b/m ≈ 6: explicit would blow up
    assert not explicit_damping_is_accurate(stiff)
    # Wheels on velocity servos (a velocity term in the actuator bias) stay implicit,
    # alone or beside hoppers.
    wheels = _diff_drives([(0.0, 0.0)], [0.0])
    assert not explicit_damping_is_accurate(wheels.model)  # type: ignore[attr-defined]
    assert wheels.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # type: ignore[attr-defined]
    wheels.shutdown()
    spec = build_spec([hopper_robot("h"), diff_drive_robot("dd", backend="mujoco")])
    mixed = create_plant(
        "mujoco",
        spec,
        PlantSetup(
            initial_position_world_m=np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]),
            initial_yaw_rad=np.zeros(2),
            physics_step_s=0.001,
        ),
    )
    mixed.configure()
    model = mixed.model  # type: ignore[attr-defined]
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert not model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    mixed.shutdown()


def test_explicit_damping_hops_as_the_implicit_integrator_does() -> None:
    # Explicit damping moves the leg's damping force by about h·b/m ≈ 2 % of itself: like
    # a 2 % different damper, it shifts single hops a little (a touchdown one tick
    # later), not how the hoppers hop: apex height and speed after settling.
    speeds = np.array([0.0, 0.8, 1.2])
    figures = []
    for implicit in (False, True):
        run = make_hoppers(3)
        if implicit:
            run.plant.model.opt.integrator = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
            run.plant.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        desired = DesiredVelocity(np.zeros(3), speeds)
        run.run(4.0, lambda _t, d=desired: d)
        apexes = np.array([apex for time_s, apex in run.apexes if time_s > 2.0])
        times = np.asarray(run.times)
        velocity = np.asarray(run.velocities)[times > 2.5].mean(axis=0)
        figures.append((np.nanmean(apexes, axis=0), velocity, run.plant.read()))
    (apex, velocity, state), (apex_ref, velocity_ref, state_ref) = figures
    np.testing.assert_allclose(apex, apex_ref, atol=2e-3)
    np.testing.assert_allclose(velocity, velocity_ref, atol=0.03)
    assert np.all(state.health == Health.OK)
    assert np.all(state_ref.health == Health.OK)


@pytest.mark.parametrize(
    ("field", "index", "value"),
    [
        ("qpos", 4, math.nan),
        ("qvel", 7, math.inf),
        ("qvel", 2, -2e3),
        ("act", 1, math.nan),
        ("warmstart", 0, math.nan),
    ],
)
def test_the_stability_check_catches_every_kind_of_bad_state(
    field: str, index: int, value: float
) -> None:
    arrays = {"qpos": np.zeros(8), "qvel": np.zeros(8), "act": np.zeros(3)}
    arrays["warmstart"] = np.zeros(8)
    assert kernels.state_is_sound(*arrays.values(), RUNAWAY_SPEED)
    arrays[field][index] = value
    assert not kernels.state_is_sound(*arrays.values(), RUNAWAY_SPEED)


def test_contact_keys_are_the_sorted_unique_pairs_of_different_robots() -> None:
    geom_robot = np.array([-1, 0, 0, 1, 2], dtype=np.intp)  # the ground, then robots' geoms
    contacts = np.array([[3, 1], [0, 1], [1, 2], [4, 3], [2, 3], [4, 0]], dtype=np.int32)
    keys = kernels.contact_keys(contacts, geom_robot, 3)
    np.testing.assert_array_equal(keys, [0 * 3 + 1, 1 * 3 + 2])
    assert kernels.contact_keys(contacts[:0], geom_robot, 3).size == 0


@pytest.mark.parametrize(
    ("field", "index", "value"),
    [
        (None, 0, 0.0),
        ("qpos", 4, math.nan),
        ("qvel", 7, math.inf),
        ("qvel", 2, -2e3),
        ("act", 1, math.nan),
        ("warmstart", 0, math.nan),
    ],
)
def test_the_guards_fused_passes_agree_with_the_separate_checks(
    field: str | None, index: int, value: float
) -> None:
    rng = np.random.default_rng(7)
    arrays = {"qpos": rng.normal(size=8), "qvel": rng.normal(size=8), "act": rng.normal(size=3)}
    arrays["warmstart"] = rng.normal(size=8)
    arrays["qpos"][3:7] = [math.cos(0.8), math.sin(0.8), 0.0, 0.0]  # the root, tilted 1.6 rad
    if field is not None:
        arrays[field][index] = value
    sound = kernels.state_is_sound(*arrays.values(), RUNAWAY_SPEED)
    assert sound == (field is None)
    copies = [np.full_like(array, -7.0) for array in arrays.values()]
    assert kernels.snapshot_if_sound(*arrays.values(), RUNAWAY_SPEED, *copies) == sound
    for copied, original in zip(copies, arrays.values(), strict=True):
        np.testing.assert_array_equal(copied, original)  # bit for bit, NaN where NaN
    root_qpos = np.array([0], dtype=np.intp)
    cos_tilt = math.cos(1.0)
    for health, fell in ((Health.OK, True), (Health.FAULT, False)):
        fallen = np.zeros(1, dtype=np.bool_)
        codes = np.array([health], dtype=np.int8)
        status = kernels.sound_and_falls(
            *arrays.values(), RUNAWAY_SPEED, root_qpos, codes, cos_tilt, fallen
        )
        expected = np.zeros(1, dtype=np.bool_)
        any_fell = kernels.find_falls(arrays["qpos"], root_qpos, codes, cos_tilt, expected)
        if sound:
            assert any_fell == fell
            assert status == (2 if fell else 1)
            np.testing.assert_array_equal(fallen, expected)
        else:
            assert status == 0


def test_the_contact_precheck_finds_exactly_the_contacts_between_robots() -> None:
    geom_robot = np.array([-1, 0, 0, 1, 2], dtype=np.intp)
    contacts = np.array([[3, 1], [0, 1], [1, 2], [4, 3], [2, 3], [4, 0]], dtype=np.int32)
    for rows in ([], [1], [2], [1, 2, 5], [0], [3], [1, 4]):
        subset = contacts[rows]
        expected = kernels.contact_keys(subset, geom_robot, 3).size > 0
        assert kernels.any_robot_pair(subset, geom_robot) == expected


def test_the_guard_restores_the_state_from_just_before_the_bad_call() -> None:
    # After many sound steps (the snapshot buffers swapped each time), a robot driven to a
    # runaway between advances is put back where it was before the last sound step call
    # (the guard's last good snapshot), at rest.
    run = make_hoppers(2)
    run.run(0.3, constant(2, 0.0, 0.0))
    plant = run.plant
    assert isinstance(plant, ArticulatedPlant)
    data = plant.data
    prefix = plant.robot_prefix(0)
    root = plant.model.body(f"{prefix}root")
    qpos_address = int(plant.model.jnt_qposadr[root.jntadr[0]])
    good = data.qpos[qpos_address : qpos_address + 7].copy()
    plant.advance(plant.read().time_s + 0.002)  # a sound step
    moved = data.qpos[qpos_address : qpos_address + 7].copy()
    data.qvel[int(root.dofadr[0])] = 5e3
    plant.advance(plant.read().time_s + 0.002)
    state = plant.read()
    assert state.health[0] == Health.FAULT
    assert state.health_reason[0] == UNSTABLE_REASON
    # Put back at ``good`` at rest, then stepped once (two steps from ``good`` the robot
    # was at ``moved``, which is where a guard that lost its snapshot would have started).
    after = data.qpos[qpos_address : qpos_address + 7]
    repaired_error = np.abs(after - good).max()
    assert repaired_error < 1e-4
    assert repaired_error < 0.1 * np.abs(moved - good).max()
    assert state.health[1] == Health.OK


def test_robots_start_with_the_horizontal_velocity_they_are_given() -> None:
    from tests.locomotion.test_bicycle_ride import bicycle

    robots = [hopper_robot("hop"), diff_drive_robot("dd", backend="mujoco")]
    robots.append(bicycle("bike", "bicycle_human"))
    spec = build_spec(robots)
    yaw = np.array([0.0, math.pi / 2.0, math.pi / 4.0])
    setup = PlantSetup(
        initial_position_world_m=np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [10.0, 0.0, 0.0]]),
        initial_yaw_rad=yaw,
        physics_step_s=0.001,
    )
    velocity = np.array([[1.5, -0.5], [0.3, 0.4], [3.0, 3.0]])
    plant = ArticulatedPlant(spec, setup, initial_velocity_world_m_s=velocity)
    plant.configure()
    state = plant.read()
    # The hopper keeps both components; the wheeled robots the one along their heading.
    np.testing.assert_allclose(state.velocity_world_m_s[0, :2], [1.5, -0.5], atol=1e-9)
    np.testing.assert_allclose(state.velocity_world_m_s[1, :2], [0.0, 0.4], atol=1e-9)
    np.testing.assert_allclose(state.velocity_world_m_s[2, :2], [3.0, 3.0], atol=1e-9)
    # The wheels roll with the body: a diff drive's wheels turn at v / r.
    wheels = [k for k, joint in enumerate(spec.joints) if joint.robot_index == 1]
    radius = spec.robots[1].wheel_radius_m
    np.testing.assert_allclose(state.joint_velocity[wheels], 0.4 / radius, rtol=1e-9)
    with pytest.raises(SpecError, match=r"finite \(3, 2\)"):
        ArticulatedPlant(spec, setup, initial_velocity_world_m_s=np.zeros((2, 2)))
    plant.shutdown()


def test_a_robots_state_carried_into_another_model_goes_on_as_it_would_have() -> None:
    group = make_hoppers(2)
    group.run(0.7, constant(2, 0.3, 0.8))  # mid-hop, moving, with a gait under way
    alone = make_hoppers(1)
    state = group.plant.robot_physics_state(1)  # "r1/..." in the group, "r0/..." alone
    alone.plant.set_robot_physics_state({0: state})
    np.testing.assert_array_equal(
        alone.plant.read().position_world_m[0], group.plant.read().position_world_m[1]
    )
    # Both models step the same hopper with the same efforts: the same motion follows.
    commands = JointCommands.disabled(group.plant.spec)
    group.locomotion.write(group.plant.read(), constant(2, 0.3, 0.8)(0.0), commands)
    joints = slice(4, 8)
    single = JointCommands(commands.mode[joints].copy(), commands.value[joints].copy())
    start_s = group.plant.read().time_s
    group.plant.write(commands)
    alone.plant.write(single)
    group.plant.advance(start_s + 0.05)
    alone.plant.advance(alone.plant.read().time_s + 0.05)
    np.testing.assert_allclose(
        alone.plant.read().position_world_m[0], group.plant.read().position_world_m[1], atol=1e-9
    )
    with pytest.raises(SpecError, match="joint"):
        _diff_drives([(0.0, 0.0)], [0.0]).set_robot_physics_state({0: state})
