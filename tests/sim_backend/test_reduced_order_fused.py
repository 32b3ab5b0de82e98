"""The compiled passes of the reduced-order plant leave its numpy references' state, bit for bit.

:class:`~tests.sim_backend.reduced_order_reference.ReferencePlant` runs every pass as the
whole-array numpy code the compiled passes fuse (its read, its commands, the diff drives'
``_step_numpy``, the heading renormalisation, the contact check). These tests drive a
compiled plant and a reference plant through the same random ticks, over every layout of the model
groups (one model; two models in blocks, interleaved, or scattered so that the robots of a
model are no slice), with shared and per-robot parameters, effort and disabled joints,
noise, faults, partial and multi-step advances, and compare everything: what ``read`` and
``write`` return, and the state the plants keep. "The same" means the same bytes: a −0.0
where the reference has 0.0 fails.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from herdsman.controller.hal import CommandMode, Health, JointCommands, MobilityLimits, PlantState
from herdsman.controller.hal.types import PlantSpec, RobotSpec
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.reduced_order import ReducedOrderPlant
from herdsman.sim_backend.reduced_order import group as group_module
from herdsman.sim_backend.reduced_order.contacts import ContactTracker
from herdsman.sim_backend.reduced_order.diff_drive import _DiffDriveGroup
from herdsman.sim_backend.reduced_order.group import _ModelGroup, _same_bits
from herdsman.sim_backend.reduced_order.point_mass import _PointMassGroup
from tests.contract.specs import diff_drive_robot, grid_setup, point_mass_robot
from tests.sim_backend.reduced_order_reference import (
    REFERENCE_GROUPS,
    ReferenceContactTracker,
    ReferencePlant,
    as_reference,
    read_numpy,
    renormalise_heading,
    set_commands_numpy,
)

PERIOD_S = 0.01
_STATE_FIELDS = tuple(field.name for field in dataclasses.fields(PlantState))
_GROUP_FIELDS = (
    "x_m",
    "y_m",
    "heading_cos",
    "heading_sin",
    "yaw_rate_rad_s",
    "mode",
    "value",
    "is_velocity",
    "is_effort",
    "velocity_goal",
    "effort_goal",
    "any_effort",
    "all_velocity",
    "_last_step_s",
)
_DIFF_DRIVE_FIELDS = (
    "speed_m_s",
    "distance_m",
    "turned_rad",
    "_speed_before_m_s",
    "_yaw_rate_before_rad_s",
    "_speed_goal_m_s",
    "_yaw_rate_goal_rad_s",
    "_has_effort",
)
_POINT_MASS_FIELDS = ("velocity_m_s", "_velocity_before_m_s")


def _assert_same_bits(got: object, want: object, what: str) -> None:
    """Equal values and, for arrays, equal dtype, shape and bytes (signed zeros count)."""
    if not isinstance(want, np.ndarray):
        assert type(got) is type(want), what
        if isinstance(want, float):
            assert np.float64(got).tobytes() == np.float64(want).tobytes(), (what, got, want)
        else:
            assert got == want, (what, got, want)
        return
    assert isinstance(got, np.ndarray), what
    assert (got.dtype, got.shape) == (want.dtype, want.shape), what
    # Element by element, as bytes: C order, whatever the memory layout.
    got_bytes = np.ascontiguousarray(got).reshape(-1).view(np.uint8).reshape(got.size, -1)
    want_bytes = np.ascontiguousarray(want).reshape(-1).view(np.uint8).reshape(want.size, -1)
    differ = np.flatnonzero((got_bytes != want_bytes).any(axis=1))
    if differ.size:
        at = int(differ[0])
        raise AssertionError(
            f"{what}: {differ.size} elements differ in their bits, the first at flat index "
            f"{at}: {got.ravel()[at]!r} vs {want.ravel()[at]!r}"
        )


def _assert_states_same(got: PlantState, want: PlantState, when: str) -> None:
    for name in _STATE_FIELDS:
        _assert_same_bits(getattr(got, name), getattr(want, name), f"{when}: state.{name}")


def _assert_plants_same(got: ReducedOrderPlant, want: ReducedOrderPlant, when: str) -> None:
    for name in ("_x_m", "_y_m", "_z_m", "_health", "_fault_time_s", "_time_s"):
        _assert_same_bits(getattr(got, name), getattr(want, name), f"{when}: plant.{name}")
    assert got.contact_events == want.contact_events, when
    _assert_same_bits(got._contacts.pairs, want._contacts.pairs, f"{when}: contact pairs")
    for index, (mine, theirs) in enumerate(zip(got._groups, want._groups, strict=True)):
        names = _GROUP_FIELDS + (
            _DIFF_DRIVE_FIELDS if isinstance(mine, _DiffDriveGroup) else _POINT_MASS_FIELDS
        )
        for name in names:
            _assert_same_bits(
                getattr(mine, name), getattr(theirs, name), f"{when}: group {index}.{name}"
            )


def _robots(layout: str, n: int, rng: np.random.Generator, *, varied: bool) -> list[RobotSpec]:
    """n robots of the two models laid out as ``layout``; ``varied``: per-robot parameters."""
    if layout == "diff_drive":
        is_diff_drive = np.ones(n, dtype=bool)
    elif layout == "blocks":  # both models, each a slice of consecutive robots
        is_diff_drive = np.arange(n) < n // 2
    elif layout == "interleaved":  # each model a slice with step 2
        is_diff_drive = np.arange(n) % 2 == 0
    elif layout == "scattered":  # no slice at all: index arrays
        is_diff_drive = rng.random(n) < 0.6
        is_diff_drive[:2] = (True, False)
    else:
        raise ValueError(layout)
    robots = []
    for index, diff_drive in enumerate(is_diff_drive):
        if not varied:
            robots.append((diff_drive_robot if diff_drive else point_mass_robot)(f"r{index}"))
            continue
        limits = MobilityLimits(
            max_speed_m_s=float(rng.uniform(0.5, 2.5)),
            max_accel_m_s2=float(rng.uniform(0.5, 4.0)),
            max_turn_rate_rad_s=float(rng.uniform(0.5, 4.0)),
        )
        common = {
            "limits": limits,
            "radius_m": float(rng.uniform(0.2, 0.35)),
            "mass_kg": float(rng.uniform(4.0, 15.0)),
            "motor_time_constant_s": float(rng.choice([0.001, 0.02, 0.05, 0.2])),
        }
        if diff_drive:
            robots.append(
                diff_drive_robot(
                    f"r{index}",
                    wheel_radius_m=float(rng.uniform(0.05, 0.15)),
                    track_width_m=float(rng.uniform(0.25, 0.6)),
                    **common,
                )
            )
        else:
            robots.append(point_mass_robot(f"r{index}", **common))
    return robots


def _random_commands(spec: PlantSpec, rng: np.random.Generator, kind: int) -> JointCommands:
    """Commands past every limit, with some −0.0 values, in modes of one of three kinds.

    ``kind`` 0: every joint in VELOCITY; 1: VELOCITY or DISABLED (the compiled step runs
    for both); 2: every mode, EFFORT too (the diff drives' step is numpy passes then).
    """
    n = spec.n_joints
    if kind == 0:
        mode = np.full(n, CommandMode.VELOCITY, dtype=np.int8)
    else:
        codes = [CommandMode.VELOCITY, CommandMode.EFFORT, CommandMode.DISABLED]
        chances = [0.8, 0.0, 0.2] if kind == 1 else [0.6, 0.25, 0.15]
        mode = rng.choice(np.array(codes, dtype=np.int8), size=n, p=chances)
        mode[rng.random(n) < 0.02] = CommandMode.POSITION  # refused: the filter disables it
    scale = np.where(spec.joint_velocity_limit > 3.0, 15.0, 2.5)  # wheels (rad/s), drives
    value = rng.uniform(-1.0, 1.0, n) * scale
    value[rng.random(n) < 0.05] = -0.0
    return JointCommands(mode.astype(np.int8), value)


@contextmanager
def _twins(
    spec: PlantSpec, *, physics_step_s: float = 0.005, **options: object
) -> Iterator[tuple[ReducedOrderPlant, ReducedOrderPlant]]:
    """An active compiled plant and an active reference plant with the same setup.

    The robots stand 0.55 m apart, closer than two footprints: they touch from the start.
    """
    faults = options.pop("faults", ())
    setup = grid_setup(
        spec,
        spacing_m=0.55,
        seed=3,
        physics_step_s=physics_step_s,
        options=options,
        faults=faults,  # type: ignore[arg-type]
    )
    compiled = ReducedOrderPlant(spec, setup)
    reference = ReferencePlant(spec, setup)
    try:
        for plant in (compiled, reference):
            plant.configure()
            plant.activate()
        yield compiled, reference
    finally:
        compiled.shutdown()
        reference.shutdown()


def _drive_both(
    compiled: ReducedOrderPlant,
    reference: ReducedOrderPlant,
    rng: np.random.Generator,
    ticks: int,
) -> None:
    """Run both plants through the same ticks and compare them after every call."""
    spec = compiled.spec
    time_s = compiled.read().time_s
    for tick in range(ticks):
        state = compiled.read()
        _assert_states_same(state, reference.read(), f"tick {tick} read")
        if tick % 13 == 5:  # a second read returns the same state again
            _assert_states_same(compiled.read(), reference.read(), f"tick {tick} re-read")
        if tick == 9:
            for plant in (compiled, reference):
                plant.inject_fault(1, "motor driver overheated")
        if tick == 21:
            for plant in (compiled, reference):
                plant.clear_fault(1)
        if tick % 11 != 10:  # sometimes no write: the last commands hold
            commands = _random_commands(spec, rng, kind=min(tick % 4, 2))
            sent = compiled.write(commands.copy())
            sent_reference = reference.write(commands.copy())
            _assert_same_bits(sent.mode, sent_reference.mode, f"tick {tick} sent modes")
            _assert_same_bits(sent.value, sent_reference.value, f"tick {tick} sent values")
        if tick % 17 == 16:
            time_s += 0.0  # an advance that takes no step
        elif tick % 7 == 3:
            time_s += 0.0137  # a last, shorter step
        elif tick % 9 == 4:
            time_s += 3 * PERIOD_S  # several steps in one advance
        else:
            time_s += PERIOD_S
        for plant in (compiled, reference):
            plant.advance(time_s)
        _assert_plants_same(compiled, reference, f"tick {tick} advance")
    assert compiled.contact_events > 0  # the crowd touched: the contact paths ran


@pytest.mark.parametrize("layout", ["diff_drive", "blocks", "interleaved", "scattered"])
@pytest.mark.parametrize("varied", [False, True])
def test_a_compiled_plant_runs_as_its_numpy_reference(layout: str, varied: bool) -> None:
    rng = np.random.default_rng([sum(map(ord, layout)), varied])
    spec = build_spec(_robots(layout, 64, rng, varied=varied))
    faults = [{"robot": "r5", "at_s": 0.1}, {"robot": "r6", "at_s": 0.2337}]
    with _twins(spec, faults=faults) as (compiled, reference):
        _drive_both(compiled, reference, rng, 60)
        # the paths the layouts are meant to take were taken
        groups = compiled._groups
        assert all(group._contiguous for group in groups) == (layout in ("diff_drive", "blocks"))
        assert not any(type(group) in REFERENCE_GROUPS.values() for group in groups)
        assert all(type(group) in REFERENCE_GROUPS.values() for group in reference._groups)


@pytest.mark.parametrize("physics_step_s", [0.001, 0.005, 0.01, 0.1])
def test_noise_and_long_steps_keep_the_plants_together(physics_step_s: float) -> None:
    # 0.1 s steps at up to 4 rad/s turn by more than the series covers: sin and cos.
    rng = np.random.default_rng(int(physics_step_s * 1e4))
    spec = build_spec(_robots("interleaved", 40, rng, varied=True))
    with _twins(spec, physics_step_s=physics_step_s, velocity_noise_std_m_s=0.05) as twins:
        _drive_both(*twins, rng, 40)


def test_reads_hand_out_fresh_arrays_that_alias_nothing_the_plant_keeps() -> None:
    rng = np.random.default_rng(0)
    spec = build_spec(_robots("blocks", 30, rng, varied=False))
    with _twins(spec) as (plant, _):
        _drive_both(plant, _, rng, 3)
        first, second = plant.read(), plant.read()
        kept: list[np.ndarray] = []
        for owner in (plant, plant._contacts, *plant._groups):
            for value in vars(owner).values():
                if isinstance(value, np.ndarray):
                    kept.append(value)
                elif isinstance(value, tuple):
                    kept.extend(item for item in value if isinstance(item, np.ndarray))
        for name in _STATE_FIELDS:
            array = getattr(first, name)
            if not isinstance(array, np.ndarray):
                continue
            assert array.flags.writeable, name
            assert array.flags.owndata, name
            assert not np.shares_memory(array, getattr(second, name)), name
            for other in kept:
                assert not np.shares_memory(array, other), name


def _scramble(group: _ModelGroup, rng: np.random.Generator, n_joints: int) -> None:
    """Random internal state, with the cases that decide signs and selects."""
    m = group.size
    yaw = rng.uniform(-math.pi, math.pi, m)
    group.heading_cos[...] = np.cos(yaw)
    group.heading_sin[...] = np.sin(yaw)
    group.heading_cos[:4] = (-1.0, -1.0, 1.0, -0.0)
    group.heading_sin[:4] = (-0.0, 0.0, -0.0, -1.0)  # yaw π, not −π; 0; −π/2
    group.yaw_rate_rad_s[...] = rng.normal(0.0, 1.0, m)
    group.yaw_rate_rad_s[rng.random(m) < 0.1] = -0.0
    codes = np.array(list(CommandMode), dtype=np.int8)
    flat_mode = rng.choice(codes, size=n_joints)  # every mode, POSITION and DISABLED too
    flat_value = rng.normal(0.0, 3.0, n_joints)
    set_commands_numpy(group, flat_mode, flat_value)
    group._last_step_s = float(rng.choice([0.005, 0.0037, 0.01]))
    if isinstance(group, _DiffDriveGroup):
        for name in ("speed_m_s", "_speed_before_m_s", "_yaw_rate_before_rad_s", "distance_m"):
            setattr(group, name, rng.normal(0.0, 1.0, m))
        group.turned_rad = rng.normal(0.0, 10.0, m)
        group.speed_m_s[rng.random(m) < 0.1] = -0.0
    else:
        group.velocity_m_s = rng.normal(0.0, 1.0, (2, m))
        group._velocity_before_m_s = rng.normal(0.0, 1.0, (2, m))


@pytest.mark.parametrize("layout", ["diff_drive", "blocks", "interleaved", "scattered"])
@pytest.mark.parametrize("all_velocity", [False, True])
def test_the_compiled_read_equals_the_reference_on_random_states(
    layout: str, all_velocity: bool
) -> None:
    rng = np.random.default_rng(7)
    spec = build_spec(_robots(layout, 50, rng, varied=layout == "scattered"))
    with _twins(spec) as (plant, _):
        for _ in range(5):
            for group in plant._groups:
                _scramble(group, rng, spec.n_joints)
                if all_velocity:
                    group.mode[...] = CommandMode.VELOCITY
                    group._refresh_commands()
                assert group.all_velocity == all_velocity
            faulted = rng.random(spec.n_robots) < 0.2
            plant._health[...] = np.where(faulted, Health.FAULT, Health.OK)
            plant._fault_time_s[...] = rng.uniform(0.0, 1.0, spec.n_robots)
            plant._time_s = float(rng.uniform(1.0, 2.0))
            _assert_states_same(plant._on_read(), read_numpy(plant), "random state")


@pytest.mark.parametrize("model", [_DiffDriveGroup, _PointMassGroup])
def test_compiled_commands_equal_the_reference_ones(model: type[_ModelGroup]) -> None:
    rng = np.random.default_rng(11)
    robots = _robots("diff_drive", 60, rng, varied=True)
    if model is _PointMassGroup:
        robots = [point_mass_robot(robot.name, limits=robot.limits) for robot in robots]
    spec = build_spec(robots)
    for rows in (
        np.sort(rng.choice(60, 25, replace=False)),  # scattered: indices
        np.arange(10, 40),  # consecutive
        np.arange(3, 60, 3),  # evenly spaced
    ):
        compiled = model(spec, rows, 0.005)
        reference = REFERENCE_GROUPS[model](spec, rows, 0.005)
        for _ in range(6):
            mode = rng.choice(np.array(list(CommandMode), dtype=np.int8), size=spec.n_joints)
            if rng.random() < 0.3:
                mode[...] = CommandMode.VELOCITY
            value = rng.normal(0.0, 5.0, spec.n_joints)
            value[rng.random(spec.n_joints) < 0.1] = -0.0
            compiled.set_commands(mode, value)
            reference.set_commands(mode, value)
            names = _GROUP_FIELDS + (
                _DIFF_DRIVE_FIELDS if model is _DiffDriveGroup else _POINT_MASS_FIELDS
            )
            for field in names:
                _assert_same_bits(getattr(compiled, field), getattr(reference, field), field)


@pytest.mark.parametrize("model", [_DiffDriveGroup, _PointMassGroup])
def test_the_one_pass_set_commands_equals_the_numpy_copies_it_fuses(
    model: type[_ModelGroup], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The plant's write hands set_commands fresh contiguous int8 / float64 (J,) arrays, which
    # take one compiled pass; anything else (here strided views, and wider dtypes) takes the
    # numpy copies, mode counts and body-goal pass. Both must keep the same state.
    rng = np.random.default_rng(12)
    robots = _robots("diff_drive", 40, rng, varied=True)
    if model is _PointMassGroup:
        robots = [point_mass_robot(robot.name, limits=robot.limits) for robot in robots]
    spec = build_spec(robots)
    j = spec.n_joints
    calls = {"one pass": 0, "numpy copies": 0}

    def counted(name: str, function: Any) -> Any:
        def call(*arguments: Any) -> Any:
            calls[name] += 1
            return function(*arguments)

        return call

    model_module = sys.modules[model.__module__]  # where the group calls the kernel
    monkeypatch.setattr(
        model_module,
        "_take_commands_kernel",
        counted("one pass", group_module._take_commands_kernel),
    )
    monkeypatch.setattr(
        group_module, "_count_modes", counted("numpy copies", group_module._count_modes)
    )
    for rows in (
        np.sort(rng.choice(40, 17, replace=False)),  # scattered: indices
        np.arange(5, 33),  # consecutive
        np.arange(0, 40, 4),  # evenly spaced
        np.arange(40),  # the whole plant
    ):
        fused = model(spec, rows, 0.005)
        numpy_copies = model(spec, rows, 0.005)
        for case in range(8):
            mode = rng.choice(np.array(list(CommandMode), dtype=np.int8), size=j)
            if case % 3 == 0:
                mode[...] = CommandMode.VELOCITY
            value = rng.normal(0.0, 5.0, j)
            value[rng.random(j) < 0.1] = -0.0
            value[rng.random(j) < 0.05] = np.nan
            fused.set_commands(mode, value)
            assert calls == {"one pass": 1, "numpy copies": 0}
            if case == 5:  # a wider integer type
                numpy_copies.set_commands(mode.astype(np.int64), value)
            elif case == 7:  # lists
                numpy_copies.set_commands(mode.tolist(), value.tolist())  # type: ignore[arg-type]
            else:  # the same values, strided
                strided_mode, strided_value = np.repeat(mode, 2)[::2], np.repeat(value, 2)[::2]
                assert not strided_mode.flags.c_contiguous
                numpy_copies.set_commands(strided_mode, strided_value)
            assert calls == {"one pass": 1, "numpy copies": 1}
            calls.update({"one pass": 0, "numpy copies": 0})
            names = _GROUP_FIELDS + (
                _DIFF_DRIVE_FIELDS if model is _DiffDriveGroup else _POINT_MASS_FIELDS
            )
            for field in names:
                _assert_same_bits(getattr(fused, field), getattr(numpy_copies, field), field)
            assert fused.all_velocity == (case % 3 == 0)


@pytest.mark.parametrize(
    "largest_half_rad",
    # either side of each series threshold, exactly on them, and beyond both
    [0.0, 0.0065, np.nextafter(0.0065, 1.0), 0.013, 0.02, np.nextafter(0.02, 1.0), 0.5],
)
@pytest.mark.parametrize("last", [False, True])
@pytest.mark.parametrize("sign", [1.0, -1.0])  # the largest turn to the left or the right
def test_the_compiled_step_picks_the_series_the_reference_picks(
    largest_half_rad: float, last: bool, sign: float
) -> None:
    rng = np.random.default_rng(5)
    n, dt_s = 200, 0.01
    spec = build_spec(
        [
            diff_drive_robot(
                f"r{k}",
                limits=MobilityLimits(
                    max_speed_m_s=2.0, max_accel_m_s2=1e3, max_turn_rate_rad_s=1e3
                ),
            )
            for k in range(n)
        ]
    )
    compiled = _DiffDriveGroup(spec, np.arange(n), dt_s)
    compiled.reset(rng.uniform(-9, 9, n), rng.uniform(-9, 9, n), rng.uniform(-3, 3, n))
    reference = as_reference(compiled)
    # Turn rates whose largest half turn is largest_half_rad; τ = 0.05 s, so the goal is
    # reached over a few steps, and the threshold is met on the way.
    yaw_rate = rng.uniform(-1.0, 1.0, n) * (2.0 * largest_half_rad / dt_s)
    yaw_rate[0] = sign * 2.0 * largest_half_rad / dt_s
    speed_goal = rng.uniform(-1.0, 1.0, n)
    for group in (compiled, reference):
        group._speed_goal_m_s = speed_goal.copy()
        group._yaw_rate_goal_rad_s = yaw_rate.copy()
        group.yaw_rate_rad_s = yaw_rate.copy()  # already at the goal: the exact half turn
        group._speed_before_m_s = group.speed_m_s.copy()
    for _ in range(3):
        compiled.step(dt_s, None, last=last)
        reference.step(dt_s, None, last=last)
        if last:  # the reference renormalises in finish_advance; the compiled step did
            renormalise_heading(reference)
        for field in ("x_m", "y_m", "heading_cos", "heading_sin", "speed_m_s", "turned_rad"):
            _assert_same_bits(getattr(compiled, field), getattr(reference, field), field)
    assert compiled._heading_renormalised == last


def test_a_nan_turn_gives_the_reference_a_nan_series_choice_too() -> None:
    n, dt_s = 50, 0.01
    spec = build_spec([diff_drive_robot(f"r{k}") for k in range(n)])
    compiled = _DiffDriveGroup(spec, np.arange(n), dt_s)
    compiled.reset(np.zeros(n), np.arange(n, dtype=np.float64), np.zeros(n))
    reference = as_reference(compiled)
    goal = np.full(n, 1.0)
    goal[7] = np.nan  # numpy's max is NaN: neither series test holds, the long series runs
    for group in (compiled, reference):
        group._yaw_rate_goal_rad_s = goal.copy()
    compiled.step(dt_s, None)
    reference.step(dt_s, None)
    for field in ("x_m", "y_m", "heading_cos", "heading_sin", "yaw_rate_rad_s"):
        np.testing.assert_array_equal(getattr(compiled, field), getattr(reference, field))


def test_shared_parameters_are_told_apart_by_their_bits() -> None:
    assert _same_bits(np.full(5, 0.3), np.zeros(3))
    assert not _same_bits(np.array([0.0, -0.0]))  # equal numbers, different bits
    assert not _same_bits(np.array([1.0, np.nextafter(1.0, 2.0)]))
    assert _same_bits(np.zeros(0))
    shared = _DiffDriveGroup(
        build_spec([diff_drive_robot(f"r{k}") for k in range(4)]), np.arange(4), 0.005
    )
    assert shared._limits_shared
    assert shared._inertia_shared
    assert shared._nominal_coefficients.shared
    rng = np.random.default_rng(1)
    varied = _DiffDriveGroup(
        build_spec(_robots("diff_drive", 4, rng, varied=True)), np.arange(4), 0.005
    )
    assert not varied._limits_shared
    assert not varied._inertia_shared


def test_positions_live_in_the_plant_arrays_only_for_consecutive_robots() -> None:
    rng = np.random.default_rng(2)
    for layout, bound in (("blocks", True), ("interleaved", False), ("scattered", False)):
        spec = build_spec(_robots(layout, 20, rng, varied=False))
        with _twins(spec) as (plant, reference):
            for group in plant._groups:
                assert group._positions_bound == bound
                assert np.shares_memory(group.x_m, plant._x_m) == bound
            for group in reference._groups:
                assert not np.shares_memory(group.x_m, reference._x_m)


def test_a_copied_plant_runs_on_as_the_reference_does() -> None:
    # A deep copy holds copies of the plant-wide positions, no longer views of them.
    rng = np.random.default_rng(8)
    spec = build_spec(_robots("blocks", 24, rng, varied=False))
    with _twins(spec) as (plant, reference):
        _drive_both(plant, reference, rng, 5)
        copied = copy.deepcopy(plant)
        try:
            _drive_both(copied, reference, rng, 20)
        finally:
            copied.shutdown()


@pytest.mark.parametrize("skin_m", [0.0, 0.3, None])
def test_the_compiled_contact_update_equals_the_reference(skin_m: float | None) -> None:
    rng = np.random.default_rng(4)
    n = 300
    radius = rng.uniform(0.1, 0.3, n)
    compiled = ContactTracker(radius, skin_m=skin_m)
    reference = ReferenceContactTracker(radius, skin_m=skin_m)
    x, y = rng.uniform(0.0, 10.0, (2, n))
    for step in range(80):
        x = x + rng.normal(0.0, 0.03, n)
        y = y + rng.normal(0.0, 0.03, n)
        if step % 19 == 18:
            x[rng.integers(n)] += 4.0  # a jump: the list is rebuilt
        if step % 23 == 22:
            x[:50], y[:50] = 5.0, 5.0  # a pile-up: many pairs at once
        assert compiled.update(x, y) == reference.update(x, y)
        _assert_same_bits(compiled.pairs, reference.pairs, f"step {step} pairs")
        assert compiled.events == reference.events
        assert compiled.rebuilds == reference.rebuilds
        assert compiled._skin_m == reference._skin_m
        _assert_same_bits(
            compiled._candidate_reach_sq_m2,
            reference._candidate_reach_sq_m2,
            f"step {step} candidate reach",
        )
    assert compiled.events > 50
