"""The Plant contract: every backend in ``conftest.BACKEND_CASES`` must pass all of these.

The tests only use the HAL seam (``create_plant``, the lifecycle, ``read`` / ``write`` /
``advance``) plus the case's ``break_robot``, so they hold for simulated and real backends.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from herdsman.controller.hal import (
    CommandMode,
    Health,
    JointCommands,
    LifecycleError,
    LifecycleState,
    Plant,
    PlantState,
    SpecError,
)
from herdsman.controller.robot_models import DIFF_DRIVE, DRIVE_X, DRIVE_Y, POINT_MASS
from tests.contract.conftest import BackendCase

MakePlant = Callable[..., Plant]


# ---- helpers ------------------------------------------------------------------------------


def _configured(make_plant: MakePlant, **kwargs: object) -> Plant:
    plant = make_plant(**kwargs)
    plant.configure()
    return plant


def _active(make_plant: MakePlant, **kwargs: object) -> Plant:
    plant = _configured(make_plant, **kwargs)
    plant.activate()
    return plant


def _diff_drive(plant: Plant) -> np.ndarray:
    return plant.spec.robots_with_model(DIFF_DRIVE)


def _point_mass(plant: Plant) -> np.ndarray:
    return plant.spec.robots_with_model(POINT_MASS)


def _wheel_radius_per_joint_m(plant: Plant) -> np.ndarray:
    spec = plant.spec
    return np.array([spec.robots[joint.robot_index].wheel_radius_m for joint in spec.joints])


def _drive_commands(
    plant: Plant,
    *,
    speed_m_s: float = 1.0,
    turn_rad_s: float = 0.0,
    point_mass_velocity_m_s: tuple[float, float] = (0.0, 0.0),
) -> JointCommands:
    """Velocity commands: diff drives at (speed, turn), point masses at a world velocity."""
    spec = plant.spec
    value = np.zeros(spec.n_joints)
    for index, joint in enumerate(spec.joints):
        robot = spec.robots[joint.robot_index]
        if robot.model == DIFF_DRIVE:
            side = -1.0 if joint.name == "wheel_left" else 1.0
            rim_m_s = speed_m_s + side * turn_rad_s * robot.track_width_m / 2.0
            value[index] = rim_m_s / robot.wheel_radius_m
        elif joint.name == DRIVE_X:
            value[index] = point_mass_velocity_m_s[0]
        elif joint.name == DRIVE_Y:
            value[index] = point_mass_velocity_m_s[1]
    return JointCommands(np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8), value)


def _run(
    plant: Plant,
    commands: Callable[[PlantState, int], JointCommands],
    duration_s: float,
    period_s: float,
) -> tuple[PlantState, list[JointCommands]]:
    """A control loop: read, write, advance to start + k·period (no drift); returns the end."""
    start_s = plant.read().time_s
    sent: list[JointCommands] = []
    for k in range(1, round(duration_s / period_s) + 1):
        state = plant.read()
        sent.append(plant.write(commands(state, k)))
        plant.advance(start_s + k * period_s)
    return plant.read(), sent


def _assert_states_equal(first: PlantState, second: PlantState) -> None:
    for item in dataclasses.fields(PlantState):
        a, b = getattr(first, item.name), getattr(second, item.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype, item.name
            np.testing.assert_array_equal(a, b, err_msg=item.name)
        else:
            assert a == b, item.name


# ---- the seam -----------------------------------------------------------------------------


def test_a_backend_is_a_plant(make_plant: MakePlant, plant_case: BackendCase) -> None:
    plant = make_plant()
    assert isinstance(plant, Plant)
    assert plant.lifecycle_state is LifecycleState.UNCONFIGURED
    assert plant.spec.robot_names == plant_case.make_spec().robot_names


# ---- lifecycle ----------------------------------------------------------------------------


def test_read_advance_and_write_before_configure_are_refused(make_plant: MakePlant) -> None:
    plant = make_plant()
    with pytest.raises(LifecycleError, match="configure"):
        plant.read()
    with pytest.raises(LifecycleError, match="configure"):
        plant.advance(0.01)
    with pytest.raises(LifecycleError):
        plant.write(JointCommands.disabled(plant.spec))
    with pytest.raises(LifecycleError):
        plant.activate()


def test_write_before_activate_is_refused(make_plant: MakePlant) -> None:
    plant = _configured(make_plant)
    with pytest.raises(LifecycleError, match="activate"):
        plant.write(JointCommands.disabled(plant.spec))


def test_write_after_deactivate_is_refused(make_plant: MakePlant) -> None:
    plant = _active(make_plant)
    plant.write(_drive_commands(plant))
    plant.deactivate()
    assert plant.lifecycle_state is LifecycleState.INACTIVE
    with pytest.raises(LifecycleError):
        plant.write(_drive_commands(plant))


def test_activate_twice_is_refused(make_plant: MakePlant) -> None:
    plant = _active(make_plant)
    with pytest.raises(LifecycleError, match="deactivate"):
        plant.activate()
    assert plant.lifecycle_state is LifecycleState.ACTIVE


def test_configure_twice_is_refused(make_plant: MakePlant) -> None:
    plant = _configured(make_plant)
    with pytest.raises(LifecycleError):
        plant.configure()


def test_configure_after_shutdown_is_refused(make_plant: MakePlant) -> None:
    plant = _configured(make_plant)
    plant.shutdown()
    with pytest.raises(LifecycleError, match="shut down"):
        plant.configure()


def test_deactivate_outside_active_does_nothing(make_plant: MakePlant) -> None:
    plant = make_plant()
    plant.deactivate()
    assert plant.lifecycle_state is LifecycleState.UNCONFIGURED
    plant.configure()
    plant.deactivate()
    assert plant.lifecycle_state is LifecycleState.INACTIVE


def test_shutdown_twice_is_fine(make_plant: MakePlant) -> None:
    plant = _active(make_plant)
    plant.shutdown()
    plant.shutdown()
    assert plant.lifecycle_state is LifecycleState.FINALIZED


@pytest.mark.parametrize("state", ["unconfigured", "inactive", "active"])
def test_shutdown_from_every_state(make_plant: MakePlant, state: str) -> None:
    plant = make_plant()
    if state != "unconfigured":
        plant.configure()
    if state == "active":
        plant.activate()
        plant.write(_drive_commands(plant))
    plant.shutdown()
    assert plant.lifecycle_state is LifecycleState.FINALIZED
    with pytest.raises(LifecycleError):
        plant.read()
    with pytest.raises(LifecycleError):
        plant.advance(1.0)
    with pytest.raises(LifecycleError):
        plant.activate()


def test_context_manager_shuts_down(make_plant: MakePlant) -> None:
    with make_plant() as plant:
        plant.configure()
        plant.activate()
    assert plant.lifecycle_state is LifecycleState.FINALIZED


def test_context_manager_shuts_down_when_the_body_raises(make_plant: MakePlant) -> None:
    plant = make_plant()

    def crash() -> None:
        with plant:
            plant.configure()
            plant.activate()
            raise RuntimeError("controller crashed")

    with pytest.raises(RuntimeError, match="crashed"):
        crash()
    assert plant.lifecycle_state is LifecycleState.FINALIZED


def test_reactivation_starts_from_rest_not_from_stale_targets(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    period_s = plant_case.control_period_s
    _run(plant, lambda _s, _k: _drive_commands(plant, speed_m_s=1.0), 1.0, period_s)
    plant.deactivate()
    plant.advance(plant.read().time_s + plant_case.tolerances.settle_s)
    stopped = plant.read()
    assert np.all(stopped.speed_m_s < 0.05)
    plant.activate()
    plant.advance(stopped.time_s + 1.0)
    assert np.all(plant.read().speed_m_s < 0.05), "reactivated plant drove to old targets"


# ---- state --------------------------------------------------------------------------------


def test_state_has_the_documented_shapes_dtypes_and_units(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _configured(make_plant)
    spec = plant.spec
    setup = plant_case.make_setup(spec, 0, {})
    state = plant.read()
    state.check(spec)
    n, j = spec.n_robots, spec.n_joints
    for name in (
        "position_world_m",
        "attitude_rpy_rad",
        "velocity_world_m_s",
        "angular_velocity_world_rad_s",
        "joint_position",
        "joint_velocity",
        "joint_effort",
        "last_good_time_s",
    ):
        array = getattr(state, name)
        assert array.dtype == np.float64, name
        assert np.all(np.isfinite(array)), name
    assert state.position_world_m.shape == (n, 3)
    assert state.joint_position.shape == (j,)
    assert state.health.dtype == np.int8
    assert set(state.health.tolist()) <= {int(code) for code in Health}
    assert len(state.health_reason) == n
    assert all(isinstance(reason, str) for reason in state.health_reason)
    assert state.contact_pairs.ndim == 2
    assert state.contact_pairs.shape[1] == 2
    assert np.issubdtype(state.contact_pairs.dtype, np.integer)
    assert isinstance(state.time_s, float)
    # metres: the robots are where the setup put them; radians: yaw in (−π, π]
    np.testing.assert_allclose(
        state.position_world_m,
        setup.initial_position_world_m,
        atol=plant_case.tolerances.position_m,
    )
    assert np.all(state.yaw_rad > -math.pi)
    assert np.all(state.yaw_rad <= math.pi)
    heading_error = np.angle(np.exp(1j * (state.yaw_rad - setup.initial_yaw_rad)))
    assert np.all(np.abs(heading_error) <= plant_case.tolerances.yaw_rad)


def test_a_healthy_group_reports_ok_and_fresh_readings(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    state, _ = _run(plant, lambda _s, _k: _drive_commands(plant), 0.2, plant_case.control_period_s)
    assert np.all(state.health == Health.OK)
    assert all(reason == "" for reason in state.health_reason)
    np.testing.assert_array_equal(state.last_good_time_s, np.full(state.n_robots, state.time_s))


def test_robots_stay_put_without_commands(make_plant: MakePlant, plant_case: BackendCase) -> None:
    plant = _configured(make_plant)
    start = plant.read()
    plant.advance(start.time_s + 1.0)
    end = plant.read()
    np.testing.assert_allclose(
        end.position_world_m, start.position_world_m, atol=plant_case.tolerances.position_m
    )


def test_read_returns_arrays_the_caller_cannot_use_to_change_the_plant(
    make_plant: MakePlant,
) -> None:
    plant = _active(make_plant)
    plant.write(_drive_commands(plant))
    plant.advance(0.1)
    before = plant.read()
    scribbled = plant.read()
    for item in dataclasses.fields(PlantState):
        array = getattr(scribbled, item.name)
        if isinstance(array, np.ndarray) and array.size:
            array[...] = 99
    _assert_states_equal(plant.read(), before)


def test_yaw_stays_in_minus_pi_to_pi_while_spinning(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    yaws: list[np.ndarray] = []

    def spin(state: PlantState, _k: int) -> JointCommands:
        yaws.append(state.yaw_rad.copy())
        return _drive_commands(plant, speed_m_s=0.0, turn_rad_s=2.5)

    state, _ = _run(plant, spin, 4.0, plant_case.control_period_s)
    yaws.append(state.yaw_rad)
    every = np.concatenate(yaws)
    assert np.all(every > -math.pi)
    assert np.all(every <= math.pi)
    # the diff drives turned through more than a full turn, so wrapping was exercised
    unwrapped = np.unwrap(np.stack(yaws)[:, _diff_drive(plant)], axis=0)
    assert np.all(np.abs(unwrapped[-1] - unwrapped[0]) > 2 * math.pi)


# ---- time ---------------------------------------------------------------------------------


def test_time_lands_exactly_on_until(make_plant: MakePlant) -> None:
    plant = _configured(make_plant)
    start_s = plant.read().time_s
    for offset_s in (0.01, 0.02, 0.0237, 0.0237, 1.0 / 3.0, 0.5, 1.0, 1.0 + 1e-7, 2.0):
        plant.advance(start_s + offset_s)
        assert plant.read().time_s == start_s + offset_s


def test_time_advances_without_drift_over_many_periods(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    period_s = plant_case.control_period_s
    start_s = plant.read().time_s
    state, _ = _run(plant, lambda _s, _k: _drive_commands(plant), 500 * period_s, period_s)
    assert state.time_s == start_s + 500 * period_s


def test_advance_backwards_or_to_a_non_finite_time_is_refused(make_plant: MakePlant) -> None:
    plant = _configured(make_plant)
    plant.advance(1.0)
    with pytest.raises(SpecError):
        plant.advance(0.5)
    with pytest.raises(SpecError):
        plant.advance(math.nan)
    with pytest.raises(SpecError):
        plant.advance(math.inf)
    assert plant.read().time_s == 1.0


# ---- motion -------------------------------------------------------------------------------


def test_forward_velocity_commands_move_diff_drives_along_their_heading_at_that_speed(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    tolerance = plant_case.tolerances
    speed_m_s = 1.0
    period_s = plant_case.control_period_s
    start = plant.read()
    settled, _ = _run(
        plant,
        lambda _s, _k: _drive_commands(plant, speed_m_s=speed_m_s),
        tolerance.settle_s,
        period_s,
    )
    end, _ = _run(plant, lambda _s, _k: _drive_commands(plant, speed_m_s=speed_m_s), 1.0, period_s)
    robots = _diff_drive(plant)
    assert robots.size > 0, "the contract needs diff-drive robots in the case's group"

    # along the initial heading
    moved = end.position_xy_m[robots] - start.position_xy_m[robots]
    direction = np.arctan2(moved[:, 1], moved[:, 0])
    heading_error = np.angle(np.exp(1j * (direction - start.yaw_rad[robots])))
    assert np.all(np.abs(heading_error) < tolerance.heading_rad)
    # at the commanded speed: over the last second, and as reported
    last_second_m = np.linalg.norm(
        end.position_xy_m[robots] - settled.position_xy_m[robots], axis=1
    )
    np.testing.assert_allclose(last_second_m, speed_m_s, rtol=tolerance.speed_fraction)
    np.testing.assert_allclose(end.speed_m_s[robots], speed_m_s, rtol=tolerance.speed_fraction)
    # the velocity vector points along the heading
    velocity = end.velocity_xy_m_s[robots]
    along = velocity[:, 0] * np.cos(end.yaw_rad[robots]) + velocity[:, 1] * np.sin(
        end.yaw_rad[robots]
    )
    np.testing.assert_allclose(along, speed_m_s, rtol=tolerance.speed_fraction)
    # units: wheel speed (rad/s) × wheel radius (m) = forward speed (m/s)
    wheel_joints = np.isin(plant.spec.joint_robot_index, robots)
    rim_m_s = end.joint_velocity[wheel_joints] * _wheel_radius_per_joint_m(plant)[wheel_joints]
    np.testing.assert_allclose(rim_m_s, speed_m_s, rtol=tolerance.speed_fraction)


def test_point_mass_velocity_commands_are_world_frame(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    plant = _active(make_plant)
    robots = _point_mass(plant)
    if robots.size == 0:
        pytest.skip("this case has no point-mass robots")
    tolerance = plant_case.tolerances
    velocity_m_s = (0.6, -0.8)
    period_s = plant_case.control_period_s

    def drive(_state: PlantState, _k: int) -> JointCommands:
        return _drive_commands(plant, speed_m_s=0.0, point_mass_velocity_m_s=velocity_m_s)

    settled, _ = _run(plant, drive, tolerance.settle_s, period_s)
    end, _ = _run(plant, drive, 1.0, period_s)
    moved = end.position_xy_m[robots] - settled.position_xy_m[robots]
    np.testing.assert_allclose(
        moved, np.tile(velocity_m_s, (robots.size, 1)), atol=tolerance.speed_fraction
    )
    np.testing.assert_allclose(
        end.velocity_xy_m_s[robots],
        np.tile(velocity_m_s, (robots.size, 1)),
        atol=tolerance.speed_fraction,
    )


def test_write_returns_the_filtered_commands(make_plant: MakePlant) -> None:
    plant = _active(make_plant)
    spec = plant.spec
    j = spec.n_joints
    mode = np.full(j, CommandMode.VELOCITY, dtype=np.int8)
    value = np.linspace(-0.5, 0.5, j)
    mode[0], value[0] = CommandMode.VELOCITY, math.nan
    mode[1], value[1] = CommandMode.VELOCITY, 10 * spec.joint_velocity_limit[1]
    mode[2], value[2] = CommandMode.EFFORT, -10 * spec.joint_effort_limit[2]
    mode[3], value[3] = CommandMode.EFFORT, math.inf
    mode[4], value[4] = 42, 1.0  # not a mode at all
    requested = JointCommands(mode, value)
    kept = requested.copy()

    sent = plant.write(requested)

    assert sent.mode.shape == (j,)
    assert sent.value.shape == (j,)
    assert np.all(np.isfinite(sent.value)), "NaN or inf reached the actuators"
    np.testing.assert_array_equal(requested.mode, kept.mode)  # the request is not modified
    np.testing.assert_array_equal(requested.value, kept.value)
    assert sent.value[0] == 0.0  # NaN velocity → stop
    assert sent.value[1] == spec.joint_velocity_limit[1]  # clamped
    assert sent.value[2] == -spec.joint_effort_limit[2]
    assert sent.value[3] == 0.0
    assert sent.mode[4] == CommandMode.DISABLED
    assert sent.value[4] == 0.0
    np.testing.assert_array_equal(sent.value[5:], value[5:])  # in range: unchanged
    for index in range(j):
        accepted = spec.joint_mode_allowed[index, sent.mode[index]]
        assert accepted, f"joint {index} was sent mode {sent.mode[index]} it does not accept"


def test_write_refuses_commands_of_the_wrong_shape(make_plant: MakePlant) -> None:
    plant = _active(make_plant)
    j = plant.spec.n_joints
    with pytest.raises(SpecError):
        plant.write(JointCommands(np.zeros(j + 1, dtype=np.int8), np.zeros(j + 1)))


# ---- determinism --------------------------------------------------------------------------


def _varying_commands(plant: Plant) -> Callable[[PlantState, int], JointCommands]:
    def commands(_state: PlantState, k: int) -> JointCommands:
        phase = 0.05 * k
        return _drive_commands(
            plant,
            speed_m_s=1.2 * math.sin(phase),
            turn_rad_s=1.5 * math.cos(0.7 * phase),
            point_mass_velocity_m_s=(math.cos(phase), math.sin(1.3 * phase)),
        )

    return commands


@pytest.mark.parametrize("noisy", [False, True], ids=["quiet", "noisy"])
def test_the_same_seed_gives_identical_states(
    make_plant: MakePlant, plant_case: BackendCase, noisy: bool
) -> None:
    if noisy and plant_case.noise_options is None:
        pytest.skip("this backend has no randomness")
    options = plant_case.noise_options if noisy else {}
    period_s = plant_case.control_period_s
    runs = []
    for _ in range(2):
        plant = _active(make_plant, seed=7, options=options)
        runs.append(_run(plant, _varying_commands(plant), 200 * period_s, period_s))
    (first, first_sent), (second, second_sent) = runs
    assert np.any(first.speed_m_s > 0.1), "the commands did not move the robots"
    _assert_states_equal(first, second)
    for a, b in zip(first_sent, second_sent, strict=True):
        np.testing.assert_array_equal(a.mode, b.mode)
        np.testing.assert_array_equal(a.value, b.value)


def test_a_different_seed_gives_different_states_with_noise(
    make_plant: MakePlant, plant_case: BackendCase
) -> None:
    if plant_case.noise_options is None:
        pytest.skip("this backend has no randomness")
    period_s = plant_case.control_period_s
    ends = []
    for seed in (7, 8):
        plant = _active(make_plant, seed=seed, options=plant_case.noise_options)
        ends.append(_run(plant, _varying_commands(plant), 200 * period_s, period_s)[0])
    assert not np.array_equal(ends[0].position_world_m, ends[1].position_world_m)


# ---- health -------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["first", "last"])
def test_a_broken_robot_is_reported_and_the_others_keep_going(
    make_plant: MakePlant, plant_case: BackendCase, which: str
) -> None:
    plant = _active(make_plant)
    broken = 0 if which == "first" else plant.spec.n_robots - 1
    others = np.array([i for i in range(plant.spec.n_robots) if i != broken])
    period_s = plant_case.control_period_s

    def forward(_state: PlantState, _k: int) -> JointCommands:
        return _drive_commands(plant, speed_m_s=1.0, point_mass_velocity_m_s=(1.0, 0.0))

    _run(plant, forward, 0.5, period_s)
    plant_case.break_robot(plant, broken)
    broke_at_s = plant.read().time_s
    soon, _ = _run(plant, forward, 0.5, period_s)
    end, sent = _run(plant, forward, 1.0, period_s)

    assert end.health[broken] == Health.FAULT
    assert end.health_reason[broken] != ""
    # its last good reading stopped advancing; the others' are fresh
    assert end.last_good_time_s[broken] <= broke_at_s + period_s
    assert end.last_good_time_s[broken] == soon.last_good_time_s[broken]
    assert np.all(end.health[others] == Health.OK)
    assert all(end.health_reason[i] == "" for i in others)
    np.testing.assert_array_equal(end.last_good_time_s[others], end.time_s)
    # the others kept moving
    moved_m = np.linalg.norm(end.position_xy_m[others] - soon.position_xy_m[others], axis=1)
    assert np.all(moved_m > 0.5)
    # its commands were disabled in what write returned, the others' were sent
    own_joints = plant.spec.joint_robot_index == broken
    for commands in sent:
        assert np.all(commands.mode[own_joints] == CommandMode.DISABLED)
        assert np.all(commands.value[own_joints] == 0.0)
        assert np.all(commands.mode[~own_joints] == CommandMode.VELOCITY)
