"""HAL types, the safety filter and the backend registry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.config.backends import TEAM_FILE_OPTIONS
from herdsman.controller.hal import (
    BackendNotFoundError,
    BackendUnavailableError,
    CommandMode,
    JointCommands,
    JointKind,
    JointSpec,
    LifecyclePlant,
    MobilityLimits,
    PlantSpec,
    PlantState,
    SpecError,
    filter_commands,
    load_backend,
    register_backend,
)
from herdsman.controller.hal.registry import available_backends, unregister_backend
from herdsman.controller.robot_models import build_spec
from tests.contract.specs import diff_drive_robot, point_mass_robot


def _spec() -> PlantSpec:
    return build_spec([diff_drive_robot("a"), point_mass_robot("b")])


def _positioned_spec() -> PlantSpec:
    robot = diff_drive_robot("arm")
    joint = JointSpec(
        name="shoulder",
        robot_index=0,
        kind=JointKind.REVOLUTE,
        modes=frozenset({CommandMode.POSITION, CommandMode.EFFORT}),
        velocity_limit=1.0,
        effort_limit=2.0,
        position_min=-1.0,
        position_max=1.5,
    )
    return PlantSpec.build([robot], [joint])


def test_filter_clamps_velocity_and_effort_to_limits_and_keeps_modes() -> None:
    spec = _spec()
    limit = spec.joint_velocity_limit
    commands = JointCommands(
        np.array([2, 2, 3, 2], dtype=np.int8), np.array([1e3, -1e3, -1e3, 0.5])
    )
    sent = filter_commands(
        spec,
        commands,
        measured_position=np.zeros(4),
        robot_enabled=np.ones(2, dtype=bool),
    )
    assert list(sent.mode) == [2, 2, 3, 2]
    assert sent.value[0] == limit[0]
    assert sent.value[1] == -limit[1]
    assert sent.value[2] == -spec.joint_effort_limit[2]
    assert sent.value[3] == 0.5
    assert commands.value[0] == 1e3  # inputs untouched


def test_filter_replaces_non_finite_values_and_refuses_unknown_or_unaccepted_modes() -> None:
    spec = _spec()
    commands = JointCommands(
        np.array([2, 3, 1, 9], dtype=np.int8),  # position is not accepted by a drive joint
        np.array([math.nan, math.inf, 0.3, 1.0]),
    )
    sent = filter_commands(
        spec, commands, measured_position=np.zeros(4), robot_enabled=np.ones(2, dtype=bool)
    )
    assert list(sent.mode) == [2, 3, 0, 0]
    assert list(sent.value) == [0.0, 0.0, 0.0, 0.0]


def test_filter_holds_a_position_joint_on_nan_and_disables_it_without_a_measurement() -> None:
    spec = _positioned_spec()
    nan_goal = JointCommands(np.array([1], dtype=np.int8), np.array([math.nan]))
    held = filter_commands(
        spec, nan_goal, measured_position=np.array([0.7]), robot_enabled=np.ones(1, bool)
    )
    assert (int(held.mode[0]), float(held.value[0])) == (CommandMode.POSITION, 0.7)
    unknown = filter_commands(
        spec, nan_goal, measured_position=np.array([math.nan]), robot_enabled=np.ones(1, bool)
    )
    assert (int(unknown.mode[0]), float(unknown.value[0])) == (CommandMode.DISABLED, 0.0)
    beyond = JointCommands(np.array([1], dtype=np.int8), np.array([3.0]))
    clamped = filter_commands(
        spec, beyond, measured_position=np.array([0.0]), robot_enabled=np.ones(1, bool)
    )
    assert float(clamped.value[0]) == 1.5


def test_filter_disables_every_joint_of_a_disabled_robot() -> None:
    spec = _spec()
    commands = JointCommands(np.full(4, 2, dtype=np.int8), np.ones(4))
    sent = filter_commands(
        spec,
        commands,
        measured_position=np.zeros(4),
        robot_enabled=np.array([True, False]),
    )
    assert list(sent.mode) == [2, 2, 0, 0]
    assert list(sent.value) == [1.0, 1.0, 0.0, 0.0]


@settings(max_examples=200, deadline=None)
@given(
    modes=st.lists(st.integers(-128, 127), min_size=4, max_size=4),
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4),
    enabled=st.lists(st.booleans(), min_size=2, max_size=2),
)
def test_filter_output_is_always_finite_accepted_and_within_limits(
    modes: list[int], values: list[float], enabled: list[bool]
) -> None:
    spec = _spec()
    sent = filter_commands(
        spec,
        JointCommands(np.array(modes, dtype=np.int8), np.array(values)),
        measured_position=np.zeros(4),
        robot_enabled=np.array(enabled),
    )
    assert np.all(np.isfinite(sent.value))
    assert np.all(spec.joint_mode_allowed[np.arange(4), sent.mode])
    velocity = sent.mode == CommandMode.VELOCITY
    assert np.all(np.abs(sent.value[velocity]) <= spec.joint_velocity_limit[velocity])
    effort = sent.mode == CommandMode.EFFORT
    assert np.all(np.abs(sent.value[effort]) <= spec.joint_effort_limit[effort])
    assert np.all(sent.value[sent.mode == CommandMode.DISABLED] == 0.0)


def test_spec_refuses_duplicate_names_and_bad_geometry() -> None:
    with pytest.raises(SpecError, match="used twice"):
        build_spec([diff_drive_robot("a"), diff_drive_robot("a")])
    with pytest.raises(SpecError, match="'a': track_width_m must be positive"):
        dataclasses.replace(diff_drive_robot("a"), track_width_m=0.0)
    with pytest.raises(SpecError, match="max_speed_m_s must be positive"):
        MobilityLimits(max_speed_m_s=-1.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=1.0)


def test_spec_arrays_are_read_only() -> None:
    spec = _spec()
    with pytest.raises(ValueError, match="read-only"):
        spec.max_speed_m_s[0] = 100.0
    with pytest.raises(ValueError, match="read-only"):
        spec.joint_velocity_limit[0] = 100.0


def test_joint_indices_mark_missing_joints() -> None:
    spec = _spec()
    assert list(spec.joint_indices("wheel_left")) == [0, -1]
    assert list(spec.joint_indices("drive_y")) == [-1, 3]


def test_unknown_backend_lists_the_known_ones() -> None:
    with pytest.raises(BackendNotFoundError, match=r"known backends: .*'sim'"):
        load_backend("warp-drive")


def test_backend_that_cannot_import_says_what_to_install() -> None:
    register_backend("warp-drive", "herdsman_missing_module_for_test.plant:Plant")
    try:
        with pytest.raises(
            BackendUnavailableError,
            match=r"module 'herdsman_missing_module_for_test' is missing; install it",
        ):
            load_backend("warp-drive")
    finally:
        unregister_backend("warp-drive")


def test_a_backend_registered_at_run_time_is_listed_and_loads() -> None:
    register_backend("plain-sim", "herdsman.sim_backend.reduced_order:ReducedOrderPlant")
    try:
        assert "plain-sim" in available_backends()
        assert load_backend("plain-sim") is load_backend("sim")
    finally:
        unregister_backend("plain-sim")
    assert "plain-sim" not in available_backends()


def test_the_shipped_backends_come_from_the_entry_point_group() -> None:
    assert {"sim", "mujoco", "hardware", "emulated"} <= set(available_backends())


def test_a_malformed_target_is_refused() -> None:
    with pytest.raises(ValueError, match="module:Class"):
        register_backend("bad", "no_colon_here")


def test_the_sim_backend_loads_lazily() -> None:
    cls = load_backend("sim")
    assert cls.__name__ == "ReducedOrderPlant"


def test_disabled_commands_are_int8_zeros_that_disable_every_joint() -> None:
    spec = _spec()
    commands = JointCommands.disabled(spec)
    assert commands.mode.dtype == np.int8
    assert commands.value.dtype == np.float64
    np.testing.assert_array_equal(commands.mode, np.full(4, CommandMode.DISABLED))
    assert commands.value.tobytes() == np.zeros(4).tobytes()  # +0.0, not -0.0
    assert not np.shares_memory(commands.mode, JointCommands.disabled(spec).mode)  # fresh


def test_an_assembled_state_is_the_state_the_constructor_builds() -> None:
    rng = np.random.default_rng(0)
    fields = {
        "time_s": 1.25,
        "position_world_m": rng.normal(size=(2, 3)),
        "attitude_rpy_rad": rng.normal(size=(2, 3)),
        "velocity_world_m_s": rng.normal(size=(2, 3)),
        "angular_velocity_world_rad_s": rng.normal(size=(2, 3)),
        "joint_position": rng.normal(size=4),
        "joint_velocity": rng.normal(size=4),
        "joint_effort": rng.normal(size=4),
        "health": np.array([0, 2], dtype=np.int8),
        "health_reason": ("", "stalled"),
        "last_good_time_s": np.array([1.25, 0.5]),
        "contact_pairs": np.array([[0, 1]], dtype=np.intp),
    }
    # Every field of the class, so one added later without assemble() fails here.
    assert list(fields) == [item.name for item in dataclasses.fields(PlantState)]
    built, assembled = PlantState(**fields), PlantState.assemble(**fields)
    assert type(assembled) is PlantState
    assert list(vars(assembled)) == list(vars(built))
    for name, value in vars(built).items():
        assert getattr(assembled, name) is value, name
    with pytest.raises(dataclasses.FrozenInstanceError):
        assembled.time_s = 0.0  # type: ignore[misc]
    assembled.check(_spec())


def test_each_shipped_backend_takes_the_options_its_team_file_tables_are_checked_against() -> None:
    for name, model in TEAM_FILE_OPTIONS.items():
        backend = load_backend(name)
        assert issubclass(backend, LifecyclePlant)
        assert issubclass(backend.options_model, model), name
