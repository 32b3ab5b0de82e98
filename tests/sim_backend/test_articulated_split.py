"""The MuJoCo plant with its group split into models stepped side by side."""

from __future__ import annotations

import dataclasses
import math
import threading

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
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend import _articulated_kernels as kernels
from herdsman.sim_backend import articulated_threads
from herdsman.sim_backend.articulated import (
    PARTITION_MARGIN_M,
    UNSTABLE_REASON,
    ArticulatedPlant,
)
from herdsman.sim_backend.articulated_section import partition_robots
from tests.contract.specs import diff_drive_robot
from tests.locomotion.hopper_sim import constant, make_hoppers

_STATE_FIELDS = (
    "position_world_m",
    "attitude_rpy_rad",
    "velocity_world_m_s",
    "angular_velocity_world_rad_s",
    "joint_position",
    "joint_velocity",
    "joint_effort",
    "health",
)


def _assert_same_states(first: object, second: object) -> None:
    for name in _STATE_FIELDS:
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)


def _diff_drives(
    positions: list[tuple[float, float]], yaws: list[float], **options: object
) -> ArticulatedPlant:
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
    assert isinstance(plant, ArticulatedPlant)
    plant.configure()
    plant.activate()
    return plant


def test_a_group_apart_is_split_into_models_of_neighbours() -> None:
    plant = make_hoppers(4, parallel_models=2).plant  # 2 m apart along x
    sections = plant.sections
    assert [section.robots.tolist() for section in sections] == [[0, 1], [2, 3]]
    for section in sections:
        roots = [
            name
            for body in range(section.model.nbody)
            if (
                name := mujoco.mj_id2name(section.model, mujoco.mjtObj.mjOBJ_BODY, body) or ""
            ).endswith("/root")
        ]
        assert roots == [f"{plant.robot_prefix(robot)}root" for robot in section.robots]
    assert plant.robot_prefix(3) == "r3/"
    with pytest.raises(SpecError, match="2 MuJoCo models"):
        _ = plant.model
    with pytest.raises(SpecError, match="parallel_models = 1"):
        _ = plant.data
    plant.shutdown()


def test_auto_splits_a_large_group_and_keeps_a_small_one_whole() -> None:
    for count, options, models in (
        (2, {}, 1),
        (19, {}, 1),
        (20, {}, 2),
        (20, {"parallel_models": 1}, 1),
    ):
        plant = make_hoppers(count, **options).plant
        assert len(plant.sections) == models, (count, options)
        plant.shutdown()


def test_robots_that_may_touch_always_share_a_model() -> None:
    # Two pairs of wheeled robots, each pair side by side 0.9 m apart (a 0.3 m gap), the
    # pairs 10 m apart: asked for four models, the plant makes two.
    plant = _diff_drives(
        [(0.0, 0.0), (0.0, 0.9), (10.0, 0.0), (10.0, 0.9)], [0.0] * 4, parallel_models=4
    )
    assert [section.robots.tolist() for section in plant.sections] == [[0, 1], [2, 3]]
    plant.shutdown()


def test_a_group_in_one_cluster_is_one_model_and_runs_as_with_one_model() -> None:
    # Robots this close are one cluster: "split" into two, the group is one model, the
    # model of parallel_models = 1, and its run is that run to the bit.
    positions = [(0.0, 0.0), (0.0, 0.8), (0.8, 0.0)]
    whole = _diff_drives(positions, [0.0, 0.5, 1.0], parallel_models=1)
    split = _diff_drives(positions, [0.0, 0.5, 1.0], parallel_models=2)
    assert len(split.sections) == 1
    commands = JointCommands(
        np.full(whole.spec.n_joints, CommandMode.VELOCITY, dtype=np.int8),
        np.linspace(-3.0, 4.0, whole.spec.n_joints),
    )
    for k in range(1, 51):
        for plant in (whole, split):
            plant.write(commands)
            plant.advance(k * 0.01)
    _assert_same_states(whole.read(), split.read())
    whole.shutdown()
    split.shutdown()


def test_a_split_run_is_deterministic_and_the_same_on_one_core(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ends = []
    for cores in (2, 2, 1):
        monkeypatch.setattr(articulated_threads, "usable_cores", lambda cores=cores: cores)
        run = make_hoppers(4, seed=5, parallel_models=2, disturbance_force_std_n=5.0)
        run.run(0.6, constant(4, 0.3, 0.5))
        ends.append(run.plant.read())
        assert len(run.plant.sections) == 2
        run.plant.shutdown()
    _assert_same_states(ends[0], ends[1])
    _assert_same_states(ends[0], ends[2])


def test_a_split_group_hops_as_the_group_in_one_model_does() -> None:
    # The models' constraint solvers see fewer islands each, which changes results at
    # rounding level only (the plant's module docstring): after a second of hopping the
    # hoppers are where they are in one model to within a nanometre.
    whole = make_hoppers(4, parallel_models=1)
    split = make_hoppers(4, parallel_models=2)
    for run in (whole, split):
        run.run(1.0, constant(4, 0.3, 0.6))
    first, second = whole.plant.read(), split.plant.read()
    np.testing.assert_allclose(first.position_world_m, second.position_world_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.joint_velocity, second.joint_velocity, rtol=0, atol=1e-6)
    assert np.all(second.health == Health.OK)
    whole.plant.shutdown()
    split.plant.shutdown()


def test_robots_driven_together_are_moved_into_one_model_before_they_touch() -> None:
    # Robot 0 drives at robot 1, which drives at it; robot 1 stands beside 2 and 3, so it
    # starts in their model. They must meet in one model and push each other as they do
    # when the whole group is one model. (How far each gets in the pushing contest depends
    # on wheel slip, and so on the frictional contacts' unconverged solver, which a model
    # of one robot takes another path through: within a few centimetres of the same.)
    positions = [(0.0, 0.0), (3.0, 0.0), (3.0, 0.8), (3.0, -0.8)]
    yaws = [0.0, math.pi, 0.0, 0.0]
    runs = []
    for options in ({"parallel_models": 1}, {"parallel_models": 2}):
        plant = _diff_drives(positions, yaws, **options)
        if options["parallel_models"] == 2:
            assert [s.robots.tolist() for s in plant.sections] == [[0], [1, 2, 3]]
        spec = plant.spec
        speed = np.zeros(spec.n_joints)
        speed[spec.joint_robot_index <= 1] = 5.0  # 0.5 m/s: they meet after about 2.4 s
        commands = JointCommands(np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8), speed)
        seen: set[tuple[int, int]] = set()
        for k in range(1, 401):
            plant.write(commands)
            plant.advance(k * 0.01)
            pairs = {tuple(pair) for pair in plant.read().contact_pairs.tolist()}
            if pairs and not seen and options["parallel_models"] == 2:
                # At their first contact, they already share a model.
                assert any({0, 1} <= set(section.robots.tolist()) for section in plant.sections)
            seen |= pairs
        runs.append((plant, seen, plant.read()))
    (whole, whole_seen, whole_end), (split, split_seen, split_end) = runs
    assert (0, 1) in whole_seen
    assert split_seen == whole_seen
    assert split.contact_events == whole.contact_events
    assert split.model_rebuilds >= 2  # the first cut, then robot 0 joined the others
    np.testing.assert_allclose(
        split_end.position_world_m, whole_end.position_world_m, rtol=0, atol=0.15
    )
    whole.shutdown()
    split.shutdown()


def test_robots_carried_into_new_models_go_on_exactly_as_they_would_have() -> None:
    # Two plants split alike; one of them is cut into other models and back (every robot
    # carried twice into a freshly compiled model): its run goes on to the bit.
    runs = [make_hoppers(4, seed=2, parallel_models=2) for _ in range(2)]
    for run in runs:
        run.run(0.4, constant(4, 1.0, 0.7))  # mid-hop, turning
    moved = runs[1].plant
    before = moved.read()
    moved._rebuild([np.array([0, 1, 2, 3])])
    moved._rebuild([np.array([0, 1]), np.array([2, 3])])
    after = moved.read()
    for name in ("position_world_m", "velocity_world_m_s", "joint_position", "joint_velocity"):
        np.testing.assert_array_equal(getattr(before, name), getattr(after, name), err_msg=name)
    for run in runs:
        run.run(0.4, constant(4, 1.0, 0.7))
    _assert_same_states(runs[0].plant.read(), runs[1].plant.read())
    for run in runs:
        run.plant.shutdown()


def test_faults_falls_and_repairs_work_in_every_model() -> None:
    run = make_hoppers(4, parallel_models=2)
    plant = run.plant
    run.run(0.2, constant(4, 0.0, 0.0))
    second = plant.sections[1]
    dof = int(second.model.body(f"{plant.robot_prefix(3)}root").dofadr[0])
    second.data.qvel[dof] = math.nan
    plant.inject_fault(1, "motor driver overheated")
    plant.apply_impulse(2, np.array([0.0, 40.0, 0.0]))  # robot 2 is knocked over
    spec = plant.spec
    for _ in range(600):
        state = plant.read()
        commands = JointCommands.disabled(spec)
        run.locomotion.write(state, constant(4, 0.0, 0.0)(state.time_s), commands)
        plant.write(commands)
        plant.advance(state.time_s + 0.002)
    state = plant.read()
    assert state.health_reason[3] == UNSTABLE_REASON
    assert state.health_reason[1] == "motor driver overheated"
    assert state.health_reason[2].startswith("fell over (")
    assert state.health[0] == Health.OK
    assert plant.unstable_repairs >= 1
    assert np.all(np.isfinite(state.position_world_m))
    sent = plant.write(
        JointCommands(
            np.full(spec.n_joints, CommandMode.EFFORT, dtype=np.int8), np.ones(spec.n_joints)
        )
    )
    assert np.all(sent.mode[spec.joint_robot_index != 0] == CommandMode.DISABLED)
    plant.shutdown()


def test_a_robots_state_moves_between_models_of_a_split_group() -> None:
    plant = make_hoppers(4, parallel_models=2).plant
    plant.apply_impulse(3, np.array([17.0, 0.0, 0.0]))
    state = plant.robot_physics_state(3)  # robot 3's model
    plant.set_robot_physics_state({0: state})  # into robot 0's, the other model
    read = plant.read()
    np.testing.assert_array_equal(read.position_world_m[0], read.position_world_m[3])
    np.testing.assert_allclose(read.velocity_world_m_s[0, 0], 1.0)
    plant.shutdown()


def test_parallel_models_is_checked() -> None:
    spec = build_spec([diff_drive_robot("dd", backend="mujoco")])
    for bad in (0, 9, "two", True, 2.0):
        setup = PlantSetup(
            initial_position_world_m=np.zeros((1, 3)),
            initial_yaw_rad=np.zeros(1),
            options={"parallel_models": bad},
        )
        with pytest.raises(SpecError, match=r"parallel_models': must be 'auto' or an integer"):
            ArticulatedPlant(spec, setup)


# ---- the compiled checks and the cut, against plain formulations -------------------------


def _random_bounds(rng: np.random.Generator, n: int) -> np.ndarray:
    low = rng.uniform(-5.0, 5.0, (n, 2))
    size = rng.uniform(0.0, 1.0, (n, 2))
    bounds = np.empty((n, 5))
    bounds[:, 0], bounds[:, 1] = low[:, 0], low[:, 0] + size[:, 0]
    bounds[:, 2], bounds[:, 3] = low[:, 1], low[:, 1] + size[:, 1]
    bounds[:, 4] = rng.uniform(0.0, 3.0, n)
    return bounds


def _near_reference(bounds: np.ndarray, horizon_s: float, margin_m: float) -> set[tuple[int, int]]:
    grow = margin_m + horizon_s * bounds[:, 4]
    finite = np.isfinite(bounds).all(axis=1)
    pairs = set()
    n = bounds.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            g = grow[i] + grow[j]
            apart = (
                bounds[j, 0] - bounds[i, 1] > g
                or bounds[i, 0] - bounds[j, 1] > g
                or bounds[j, 2] - bounds[i, 3] > g
                or bounds[i, 2] - bounds[j, 3] > g
            )
            # A robot whose bounds are not finite may be anywhere: near every other.
            if not (apart and finite[i] and finite[j]):
                pairs.add((i, j))
    return pairs


@pytest.mark.parametrize("seed", range(6))
def test_the_near_checks_find_exactly_the_pairs_a_plain_comparison_finds(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    bounds = _random_bounds(rng, n)
    if seed % 3 == 2:
        bounds[int(rng.integers(n)), int(rng.integers(5))] = math.nan
    horizon_s, margin_m = 0.1, 0.05
    expected = _near_reference(bounds, horizon_s, margin_m)
    found = {tuple(pair) for pair in kernels.near_pairs(bounds, horizon_s, margin_m).tolist()}
    assert found == expected
    section_of = rng.integers(0, 2, n).astype(np.intp)
    across = any(section_of[i] != section_of[j] for i, j in expected)
    assert kernels.any_near_across(bounds, section_of, horizon_s, margin_m) == across


def test_the_bounds_are_the_boxes_of_the_colliding_geoms_and_the_fastest_part() -> None:
    run = make_hoppers(3)
    run.run(0.3, constant(3, 0.5, 0.8))
    plant = run.plant
    model, data = plant.model, plant.data
    bounds = np.zeros((3, 5))
    section = plant._sections[0]
    section.bounds_into(bounds)
    for robot in range(3):
        prefix = plant.robot_prefix(robot)
        root = model.body(f"{prefix}root")
        geoms = [
            g
            for g in range(model.ngeom)
            if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(prefix)
            or model.body_rootid[model.geom_bodyid[g]] == root.id
        ]
        geoms = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]
        centre, radius = data.geom_xpos[geoms], model.geom_rbound[geoms]
        np.testing.assert_allclose(bounds[robot, 0], (centre[:, 0] - radius).min())
        np.testing.assert_allclose(bounds[robot, 1], (centre[:, 0] + radius).max())
        np.testing.assert_allclose(bounds[robot, 2], (centre[:, 1] - radius).min())
        np.testing.assert_allclose(bounds[robot, 3], (centre[:, 1] + radius).max())
        reach = (np.linalg.norm(centre - data.xpos[root.id], axis=1) + radius).max()
        dof = int(root.dofadr[0])
        expected = (
            np.linalg.norm(data.qvel[dof : dof + 3])
            + np.linalg.norm(data.qvel[dof + 3 : dof + 6]) * reach
        )
        np.testing.assert_allclose(bounds[robot, 4], expected)


def test_the_cut_keeps_clusters_whole_and_balances_the_parts() -> None:
    # Robots in a row along y (the long axis), 1 m apart, boxes 0.4 m wide: apart, but
    # robots 2, 3, 4 and robots 7, 8 stand 0.45 m apart, within each other's margin.
    y = np.array([0.0, 1.0, 2.0, 2.45, 2.9, 4.0, 5.0, 6.0, 6.45, 8.0])
    bounds = np.zeros((y.size, 5))
    bounds[:, 0], bounds[:, 1] = -0.2, 0.2
    bounds[:, 2], bounds[:, 3] = y - 0.2, y + 0.2
    weights = np.full(y.size, 10.0)
    parts = partition_robots(bounds, weights, 2, horizon_s=0.0, margin_m=PARTITION_MARGIN_M)
    assert [part.tolist() for part in parts] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    parts = partition_robots(bounds, weights, 3, horizon_s=0.0, margin_m=PARTITION_MARGIN_M)
    for cluster in ({2, 3, 4}, {7, 8}):
        assert sum(bool(cluster & set(part.tolist())) for part in parts) == 1
    assert sorted(np.concatenate(parts).tolist()) == list(range(y.size))
    heavy = weights.copy()
    heavy[9] = 50.0  # a bicyclist among hoppers
    parts = partition_robots(bounds, heavy, 2, horizon_s=0.0, margin_m=PARTITION_MARGIN_M)
    assert [part.tolist() for part in parts] == [[0, 1, 2, 3, 4, 5, 6], [7, 8, 9]]
    one = partition_robots(bounds, weights, 1, horizon_s=0.0, margin_m=PARTITION_MARGIN_M)
    assert [part.tolist() for part in one] == [list(range(y.size))]
    # Moving fast, the robots' margins grow over the horizon until all are one cluster.
    fast = bounds.copy()
    fast[:, 4] = 10.0
    parts = partition_robots(fast, weights, 2, horizon_s=0.1, margin_m=PARTITION_MARGIN_M)
    assert [part.tolist() for part in parts] == [list(range(y.size))]


# ---- the worker threads -------------------------------------------------------------------


def test_tasks_side_by_side_return_in_order_on_named_workers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(articulated_threads, "usable_cores", lambda: 2)
    names = articulated_threads.run_side_by_side(
        [lambda k=k: (k, threading.current_thread().name) for k in range(3)]
    )
    assert [k for k, _ in names] == [0, 1, 2]
    assert names[0][1] == threading.current_thread().name
    assert {name for _, name in names[1:]} == {"herdsman-physics-1", "herdsman-physics-2"}


def test_the_first_tasks_error_is_raised_after_every_task_ended(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(articulated_threads, "usable_cores", lambda: 2)
    ended: list[int] = []

    def fails(k: int) -> int:
        ended.append(k)
        raise ValueError(f"task {k}")

    def works() -> int:
        ended.append(0)
        return 0

    with pytest.raises(ValueError, match="task 1"):
        articulated_threads.run_side_by_side([works, lambda: fails(1), lambda: fails(2)])
    assert sorted(ended) == [0, 1, 2]


def test_a_split_plant_keeps_the_options_of_the_whole_group() -> None:
    # Every model gets the solver options decided for the whole group (Newton for a group
    # with a bicycle, whatever robots a model holds).
    from tests.locomotion.test_bicycle_ride import bicycle

    robots = [
        bicycle("bike", "bicycle_human"),
        *(dataclasses.replace(diff_drive_robot(f"dd-{k}"), backend="mujoco") for k in range(2)),
    ]
    spec = build_spec(robots)
    setup = PlantSetup(
        initial_position_world_m=np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0], [23.0, 0.0, 0.0]]),
        initial_yaw_rad=np.zeros(3),
        physics_step_s=0.001,
        options={"parallel_models": 2},
    )
    plant = ArticulatedPlant(spec, setup)
    plant.configure()
    sections = plant.sections
    assert len(sections) == 2
    for section in sections:
        assert section.model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
        assert section.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    plant.shutdown()


def test_tasks_run_side_by_side_or_in_turn_whichever_was_faster(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(articulated_threads, "usable_cores", lambda: 2)
    runner = articulated_threads.SideBySideOrInTurn()
    names: list[set[str]] = []

    def task() -> str:
        return threading.current_thread().name

    for _ in range(2 * runner.PROBE_EVERY):
        names.append(set(runner.run([task, task], work=1.0)))
    # Both ways were tried; every call gave both tasks' results.
    assert runner.side_by_side_calls >= 1
    assert any(len(found) == 1 for found in names)  # in turn: both on this thread
    assert any(len(found) == 2 for found in names)  # side by side: a worker too
    monkeypatch.setattr(articulated_threads, "usable_cores", lambda: 1)
    before = runner.side_by_side_calls
    assert runner.run([task, task], work=1.0) == [threading.current_thread().name] * 2
    assert runner.side_by_side_calls == before
