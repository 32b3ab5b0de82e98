"""The reduced-order plant's models: motor lag, mobility limits, effort, arcs, contacts, faults."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import numpy as np
import pytest
from pydantic import ValidationError

from herdsman.config.backends import ScheduledFault
from herdsman.controller.hal import (
    CommandMode,
    Health,
    JointCommands,
    LifecycleError,
    MobilityLimits,
    PlantSetup,
    SpecError,
    create_plant,
)
from herdsman.controller.hal.types import JointKind, JointSpec, PlantSpec, RobotSpec
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.reduced_order import (
    ROLLING_DAMPING_1_S,
    ReducedOrderPlant,
    half_angle_terms,
    heading_yaw_rad,
)
from herdsman.sim_backend.reduced_order.diff_drive import _DiffDriveGroup
from tests.contract.specs import (
    diff_drive_robot,
    grid_setup,
    limits,
    mixed_spec,
    placed_setup,
    point_mass_robot,
    spec_of,
)
from tests.sim_backend.conftest import MakeSim

DT_S = 0.005  # physics step
PERIOD_S = 0.01  # control period
WHEEL_RADIUS_M = 0.1
HALF_TRACK_M = 0.2

FAST = MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=1000.0, max_turn_rate_rad_s=50.0)
"""Limits so loose that only the motor lag shapes a step response."""


def _commands(mode: CommandMode | int, value: list[float] | np.ndarray) -> JointCommands:
    value = np.asarray(value, dtype=np.float64)
    return JointCommands(np.full(value.size, mode, dtype=np.int8), value)


def _wheels(speed_m_s: float, turn_rad_s: float = 0.0) -> list[float]:
    """Goal wheel speeds (left, right) in rad/s for a body speed and yaw rate."""
    rim = turn_rad_s * HALF_TRACK_M
    return [(speed_m_s - rim) / WHEEL_RADIUS_M, (speed_m_s + rim) / WHEEL_RADIUS_M]


def _hold(
    plant: ReducedOrderPlant,
    commands: JointCommands | Callable[[int], JointCommands],
    duration_s: float,
    *,
    period_s: float = PERIOD_S,
    every: Callable[[int], None] | None = None,
) -> None:
    """Write the same (or computed) commands every control period for ``duration_s``."""
    start_s = plant.read().time_s
    for k in range(1, round(duration_s / period_s) + 1):
        plant.read()
        plant.write(commands(k) if callable(commands) else commands)
        plant.advance(start_s + k * period_s)
        if every is not None:
            every(k)


# ---- numerics -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "largest_rad",
    [0.0, 0.013, 0.04, 7.0],  # every angle zero; short series; longer series; some exact
)
def test_half_angle_terms_match_numpy(largest_rad: float) -> None:
    angle = np.concatenate([np.linspace(-largest_rad, largest_rad, 2001), [0.0, 1e-300]])
    sin_half, cos_half, sinc_half = half_angle_terms(angle)
    np.testing.assert_allclose(sin_half, np.sin(angle / 2), rtol=4e-16, atol=0)
    np.testing.assert_allclose(cos_half, np.cos(angle / 2), rtol=0, atol=3e-16)
    np.testing.assert_allclose(sinc_half, np.sinc(angle / (2 * np.pi)), rtol=0, atol=4e-16)


def test_yaw_from_a_heading_is_never_minus_pi() -> None:
    yaw = heading_yaw_rad(np.array([-1.0, -1.0, 1.0, 0.0]), np.array([-0.0, 0.0, 0.0, -1.0]))
    np.testing.assert_array_equal(yaw, [math.pi, math.pi, 0.0, -math.pi / 2])


# ---- motor lag and limits -----------------------------------------------------------------


@pytest.mark.parametrize("model", ["diff_drive", "point_mass"])
def test_step_response_reaches_63_percent_after_one_time_constant(
    make_sim: MakeSim, model: str
) -> None:
    tau_s = 0.05
    if model == "diff_drive":
        robot = diff_drive_robot("a", limits=FAST, motor_time_constant_s=tau_s)
        goal = 5.0  # rad/s: 0.5 m/s, far below every limit
    else:
        robot = point_mass_robot("a", limits=FAST, motor_time_constant_s=tau_s)
        goal = 0.5  # m/s
    plant = make_sim([robot])
    plant.write(_commands(CommandMode.VELOCITY, [goal, goal if model == "diff_drive" else 0.0]))
    plant.advance(tau_s)
    first = plant.read().joint_velocity[0] / goal
    assert first == pytest.approx(1 - math.exp(-1), abs=0.01)
    plant.advance(3 * tau_s)
    assert plant.read().joint_velocity[0] / goal == pytest.approx(1 - math.exp(-3), abs=0.01)


def test_diff_drive_speed_and_acceleration_limits_hold_under_excessive_commands(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([diff_drive_robot("a")])
    speeds: list[float] = []
    sent = []

    def record(_k: int) -> None:
        speeds.append(float(plant.read().speed_m_s[0]))

    start = plant.read()
    excessive = _commands(CommandMode.VELOCITY, [1e4, 1e4])
    sent.append(plant.write(excessive))
    _hold(plant, excessive, 3.0, every=record)
    speed = np.array(speeds)
    assert speed.max() <= 2.0 + 1e-12
    assert speed[-1] == pytest.approx(2.0)
    change_per_s = np.diff(np.concatenate([[start.speed_m_s[0]], speed])) / PERIOD_S
    assert np.all(np.abs(change_per_s) <= 1.5 + 1e-9)
    assert change_per_s.max() == pytest.approx(1.5)  # the limit, not the lag, governed
    # the safety filter clamped the wheel goals to the joint limit before the plant saw them
    assert sent[0].value[0] == plant.spec.joint_velocity_limit[0] < 1e4


def test_diff_drive_turn_rate_limit_holds_and_wheels_agree_with_the_body(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([diff_drive_robot("a")])
    rates: list[float] = []

    def check(_k: int) -> None:
        state = plant.read()
        rate = state.angular_velocity_world_rad_s[0, 2]
        rates.append(rate)
        left, right = state.joint_velocity
        assert WHEEL_RADIUS_M * (left + right) / 2 == pytest.approx(state.speed_m_s[0], abs=1e-12)
        assert WHEEL_RADIUS_M * (right - left) / (2 * HALF_TRACK_M) == pytest.approx(
            rate, abs=1e-12
        )

    limit = plant.spec.joint_velocity_limit[0]
    _hold(plant, _commands(CommandMode.VELOCITY, [-limit, limit]), 2.0, every=check)
    assert max(abs(rate) for rate in rates) == pytest.approx(2.5)
    assert all(abs(rate) <= 2.5 + 1e-12 for rate in rates)
    # full speed and full turn at once: both limits hold together
    _hold(plant, _commands(CommandMode.VELOCITY, [0.5 * limit, limit]), 3.0, every=check)
    state = plant.read()
    assert state.speed_m_s[0] <= 2.0 + 1e-12
    assert abs(state.angular_velocity_world_rad_s[0, 2]) <= 2.5 + 1e-12


def test_point_mass_limits_bind_the_vector_not_each_component(make_sim: MakeSim) -> None:
    plant = make_sim([point_mass_robot("a")])
    velocities: list[np.ndarray] = []
    _hold(
        plant,
        _commands(CommandMode.VELOCITY, [2.0, 2.0]),  # each component at its limit: |v| = 2.8
        3.0,
        every=lambda _k: velocities.append(plant.read().velocity_xy_m_s[0].copy()),
    )
    velocity = np.array(velocities)
    speed = np.linalg.norm(velocity, axis=1)
    assert speed.max() <= 2.0 + 1e-12
    np.testing.assert_allclose(velocity[-1], [math.sqrt(2), math.sqrt(2)], rtol=1e-9)
    change = np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], velocity]), axis=0), axis=1)
    assert change.max() / PERIOD_S <= 2.0 + 1e-9


def test_disabled_joints_coast_to_rest_no_faster_than_the_acceleration_limit(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([diff_drive_robot("a")])
    _hold(plant, _commands(CommandMode.VELOCITY, _wheels(1.5)), 2.0)
    assert plant.read().speed_m_s[0] == pytest.approx(1.5)
    speeds: list[float] = []
    disabled = JointCommands.disabled(plant.spec)
    _hold(plant, disabled, 2.0, every=lambda _k: speeds.append(float(plant.read().speed_m_s[0])))
    assert speeds[0] == pytest.approx(1.5 - 1.5 * PERIOD_S)  # limited by max_accel
    assert speeds[-1] < 1e-6  # then the lag's exponential tail
    assert np.all(np.diff(speeds) <= 0)
    np.testing.assert_array_equal(plant.read().joint_effort, [0.0, 0.0])  # torque off


# ---- effort mode --------------------------------------------------------------------------


def test_point_mass_effort_accelerates_the_mass_against_rolling_damping(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([point_mass_robot("a", mass_kg=5.0)])
    force_n = np.array([5.0, -2.5])
    _hold(plant, _commands(CommandMode.EFFORT, force_n), 1.0)
    state = plant.read()
    c = ROLLING_DAMPING_1_S
    expected = force_n / (5.0 * c) * (1 - math.exp(-c * 1.0))  # dv/dt = F/m − c v
    np.testing.assert_allclose(state.velocity_xy_m_s[0], expected, rtol=2e-3)
    np.testing.assert_array_equal(state.joint_effort, force_n)
    # drive joints of a point mass report the world position
    np.testing.assert_array_equal(state.joint_position, state.position_xy_m[0])


def test_diff_drive_effort_equal_torques_drive_straight_opposite_torques_turn(
    make_sim: MakeSim,
) -> None:
    c = ROLLING_DAMPING_1_S
    mass_kg, radius_m = 10.0, 0.3
    plant = make_sim([diff_drive_robot("a", mass_kg=mass_kg, radius_m=radius_m)])
    _hold(plant, _commands(CommandMode.EFFORT, [0.2, 0.2]), 1.0)
    state = plant.read()
    accel_m_s2 = (0.2 + 0.2) / WHEEL_RADIUS_M / mass_kg
    assert state.speed_m_s[0] == pytest.approx(accel_m_s2 / c * (1 - math.exp(-c)), rel=2e-3)
    assert state.angular_velocity_world_rad_s[0, 2] == 0.0
    np.testing.assert_array_equal(state.joint_effort, [0.2, 0.2])

    turner = make_sim([diff_drive_robot("b", mass_kg=mass_kg, radius_m=radius_m)])
    _hold(turner, _commands(CommandMode.EFFORT, [-0.1, 0.1]), 1.0)
    state = turner.read()
    yaw_torque_n_m = (0.1 - -0.1) * (2 * HALF_TRACK_M) / (2 * WHEEL_RADIUS_M)
    yaw_accel = yaw_torque_n_m / (mass_kg * radius_m**2 / 2)
    assert state.angular_velocity_world_rad_s[0, 2] == pytest.approx(
        yaw_accel / c * (1 - math.exp(-c)), rel=2e-3
    )
    assert state.speed_m_s[0] == pytest.approx(0.0, abs=1e-12)


def test_a_robot_mixing_modes_does_not_disturb_its_neighbours(make_sim: MakeSim) -> None:
    mixed = make_sim([diff_drive_robot("mixed"), diff_drive_robot("plain")])
    alone = make_sim([diff_drive_robot("plain")], [(5.0, 0.0)])
    modes = np.array([CommandMode.VELOCITY, CommandMode.EFFORT, 2, 2], dtype=np.int8)
    both = JointCommands(modes, np.array([0.0, 0.3, *_wheels(1.0, 0.5)]))
    _hold(mixed, both, 1.0)
    _hold(alone, _commands(CommandMode.VELOCITY, _wheels(1.0, 0.5)), 1.0)
    state, reference = mixed.read(), alone.read()
    # the plain robot moves exactly as it does on its own
    np.testing.assert_array_equal(state.position_world_m[1], reference.position_world_m[0])
    np.testing.assert_array_equal(state.joint_velocity[2:], reference.joint_velocity)
    # the mixed one: right wheel pushed, left wheel held near 0 by its velocity loop
    assert state.speed_m_s[0] > 0.05
    assert state.angular_velocity_world_rad_s[0, 2] > 0.2
    assert abs(state.joint_velocity[0]) < 0.1 * state.joint_velocity[1]
    assert state.joint_effort[1] == 0.3


def test_velocity_mode_reports_the_torque_the_velocity_loop_needs(make_sim: MakeSim) -> None:
    plant = make_sim([diff_drive_robot("a", mass_kg=10.0)])
    _hold(plant, _commands(CommandMode.VELOCITY, _wheels(1.0)), 3.0)
    # at steady speed the wheels only overcome rolling damping: F = m c v, shared by two
    expected_n_m = 10.0 * ROLLING_DAMPING_1_S * 1.0 / 2 * WHEEL_RADIUS_M
    np.testing.assert_allclose(plant.read().joint_effort, expected_n_m, rtol=1e-6)


# ---- kinematics ---------------------------------------------------------------------------


def test_constant_speed_and_turn_rate_trace_a_circle_of_radius_v_over_omega(
    make_sim: MakeSim,
) -> None:
    speed_m_s, turn_rad_s = 1.0, 0.5
    plant = make_sim([diff_drive_robot("a")], yaws_rad=[0.3])
    commands = _commands(CommandMode.VELOCITY, _wheels(speed_m_s, turn_rad_s))
    _hold(plant, commands, 2.0)  # settle: accel limit and lag
    centres = []
    for _ in range(8):
        _hold(plant, commands, 0.77)
        state = plant.read()
        assert state.speed_m_s[0] == pytest.approx(speed_m_s, rel=1e-9)
        assert state.angular_velocity_world_rad_s[0, 2] == pytest.approx(turn_rad_s, rel=1e-9)
        yaw = state.yaw_rad[0]
        radius_m = speed_m_s / turn_rad_s
        centres.append(
            state.position_xy_m[0] + radius_m * np.array([-math.sin(yaw), math.cos(yaw)])
        )
    # every pose lies on the same circle of radius v/ω (the exact-arc integrator keeps it)
    np.testing.assert_allclose(np.array(centres) - centres[0], 0.0, atol=1e-9)


def test_the_heading_stays_a_unit_vector_over_ten_thousand_steps(make_sim: MakeSim) -> None:
    plant = make_sim([diff_drive_robot("a")])
    plant.write(_commands(CommandMode.VELOCITY, _wheels(1.0, 1.5)))
    plant.advance(50.0)  # one call: 10,000 physics steps of rotation
    state = plant.read()
    # velocity = speed · heading, so its length shows any drift of the heading's length
    wheel_speed_m_s = WHEEL_RADIUS_M * state.joint_velocity.sum() / 2
    assert np.hypot(*state.velocity_xy_m_s[0]) == pytest.approx(wheel_speed_m_s, rel=1e-14, abs=0)


def test_wheel_angles_integrate_to_the_distance_driven(make_sim: MakeSim) -> None:
    plant = make_sim([diff_drive_robot("a")], yaws_rad=[-2.0])
    start = plant.read()
    _hold(plant, _commands(CommandMode.VELOCITY, _wheels(1.2)), 2.5)
    end = plant.read()
    distance_m = np.linalg.norm(end.position_xy_m[0] - start.position_xy_m[0])
    np.testing.assert_allclose(end.joint_position * WHEEL_RADIUS_M, distance_m, rtol=1e-12)


def test_splitting_an_advance_takes_the_same_physics_steps(make_sim: MakeSim) -> None:
    # With noise, each physics step draws from the generator: one extra (tiny) step would
    # shift the random stream and change the motion visibly.
    robots = [diff_drive_robot("a"), point_mass_robot("b")]
    whole = make_sim(robots, velocity_noise_std_m_s=0.05, seed=4)
    split = make_sim(robots, velocity_noise_std_m_s=0.05, seed=4)
    commands = _commands(CommandMode.VELOCITY, [*_wheels(1.0, 0.4), 0.7, -0.3])
    for plant in (whole, split):
        plant.write(commands)
    whole.advance(1.0)
    for k in range(1, 101):
        split.advance(k * 0.01)  # k·0.01 − (k−1)·0.01 is not exactly 2 steps in floating point
    a, b = whole.read(), split.read()
    np.testing.assert_allclose(a.position_world_m, b.position_world_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.joint_position, b.joint_position, rtol=0, atol=1e-12)
    assert a.time_s == b.time_s == 1.0


def test_a_last_partial_step_lands_on_until_with_consistent_motion(make_sim: MakeSim) -> None:
    plant = make_sim([point_mass_robot("a")])
    _hold(plant, _commands(CommandMode.VELOCITY, [0.8, 0.6]), 2.0)  # steady 1 m/s
    before = plant.read()
    plant.advance(before.time_s + 0.0237)  # 4 steps of 5 ms and one of 3.7 ms
    after = plant.read()
    assert after.time_s == before.time_s + 0.0237
    np.testing.assert_allclose(
        after.position_xy_m[0] - before.position_xy_m[0], [0.8 * 0.0237, 0.6 * 0.0237], rtol=1e-9
    )


def test_point_mass_heading_turns_toward_travel_at_the_turn_rate_limit(make_sim: MakeSim) -> None:
    plant = make_sim([point_mass_robot("a")], yaws_rad=[0.0])
    _hold(plant, _commands(CommandMode.VELOCITY, [0.0, 1.0]), 0.2)  # travel toward +y
    state = plant.read()
    assert 0.0 < state.yaw_rad[0] <= 3.0 * 0.2 + 1e-12  # max_turn_rate 3 rad/s
    _hold(plant, _commands(CommandMode.VELOCITY, [0.0, 1.0]), 1.0)
    assert plant.read().yaw_rad[0] == pytest.approx(math.pi / 2, abs=1e-9)


def test_actuator_noise_perturbs_the_motion_and_zero_noise_is_exact(make_sim: MakeSim) -> None:
    commands = _commands(CommandMode.VELOCITY, _wheels(1.0))
    quiet = make_sim([diff_drive_robot("a")])
    noisy = make_sim([diff_drive_robot("a")], velocity_noise_std_m_s=0.05)
    for plant in (quiet, noisy):
        _hold(plant, commands, 2.0)
    assert quiet.read().position_xy_m[0, 1] == 0.0  # straight along +x, exactly
    assert quiet.read().yaw_rad[0] == 0.0
    assert noisy.read().position_xy_m[0, 1] != 0.0
    assert noisy.read().yaw_rad[0] != 0.0


# ---- contacts -----------------------------------------------------------------------------


def test_contact_is_reported_and_counted_once_per_touch(make_sim: MakeSim) -> None:
    robots = [point_mass_robot("a"), point_mass_robot("b"), point_mass_robot("far")]
    plant = make_sim(robots, [(0.0, 0.0), (0.4, 0.0), (10.0, 0.0)])  # radii 0.25: overlap
    state = plant.read()
    np.testing.assert_array_equal(state.contact_pairs, [[0, 1]])
    assert plant.contact_events == 1

    plant.advance(0.5)  # still overlapping: the same contact, not a new event
    np.testing.assert_array_equal(plant.read().contact_pairs, [[0, 1]])
    assert plant.contact_events == 1

    away = _commands(CommandMode.VELOCITY, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    _hold(plant, away, 1.0)
    state = plant.read()
    assert state.contact_pairs.shape == (0, 2)
    assert state.position_xy_m[1, 0] - state.position_xy_m[0, 0] > 0.5
    assert plant.contact_events == 1

    # drive back until they touch (no collision response: they would pass through), stop
    back = _commands(CommandMode.VELOCITY, [0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    for k in range(1, 301):
        plant.write(back)
        plant.advance(state.time_s + k * PERIOD_S)
        if plant.read().contact_pairs.size:
            break
    _hold(plant, _commands(CommandMode.VELOCITY, np.zeros(6)), 1.0)
    np.testing.assert_array_equal(plant.read().contact_pairs, [[0, 1]])
    assert plant.contact_events == 2


def test_contacts_of_a_moving_crowd_match_brute_force(make_sim: MakeSim) -> None:
    n = 120
    rng = np.random.default_rng(3)
    robots = [diff_drive_robot(f"d{i}") if i % 2 else point_mass_robot(f"p{i}") for i in range(n)]
    positions = [tuple(xy) for xy in rng.uniform(0.0, 6.0, (n, 2))]
    plant = make_sim(robots, positions, rng.uniform(-math.pi, math.pi, n).tolist())
    radius_m = plant.spec.radius_m

    def brute_force(xy: np.ndarray) -> np.ndarray:
        distance = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
        i, j = np.nonzero(np.triu(distance < radius_m[:, None] + radius_m[None, :], k=1))
        return np.stack([i, j], axis=1)

    initial = brute_force(plant.read().position_xy_m)
    np.testing.assert_array_equal(plant.read().contact_pairs, initial)
    previous = {(int(i), int(j)) for i, j in initial}
    expected_events = len(previous)  # overlaps at configure count once
    assert plant.contact_events == expected_events
    for k in range(1, 81):
        goal = rng.uniform(-2.0, 2.0, plant.spec.n_joints) * np.where(
            plant.spec.joint_robot_index % 2, 10.0, 1.0
        )
        plant.write(_commands(CommandMode.VELOCITY, goal))
        plant.advance(k * 0.05)
        state = plant.read()
        pairs = brute_force(state.position_xy_m)
        np.testing.assert_array_equal(state.contact_pairs, pairs)
        now = {(int(i), int(j)) for i, j in pairs}
        expected_events += len(now - previous)
        previous = now
        assert plant.contact_events == expected_events
    assert expected_events > 10


# ---- faults -------------------------------------------------------------------------------


def test_a_scheduled_fault_fires_when_plant_time_reaches_it(make_sim: MakeSim) -> None:
    robots = [diff_drive_robot("a"), point_mass_robot("b")]
    plant = make_sim(
        robots,
        faults=[{"robot": "a", "at_s": 0.25, "reason": "wheel encoder lost"}],
    )
    drive = _commands(CommandMode.VELOCITY, [*_wheels(1.0), 1.0, 0.0])
    seen: list[tuple[float, int]] = []
    _hold(
        plant,
        drive,
        2.0,
        every=lambda _k: seen.append((plant.read().time_s, plant.read().health[0])),
    )
    before = [health for time_s, health in seen if time_s < 0.25 - 1e-9]
    after = [health for time_s, health in seen if time_s >= 0.25 - 1e-9]
    assert set(before) == {Health.OK}
    assert set(after) == {Health.FAULT}
    state = plant.read()
    assert state.health_reason[0] == "wheel encoder lost"
    assert state.last_good_time_s[0] == pytest.approx(0.25, abs=1e-12)
    assert state.speed_m_s[0] < 1e-6  # coasted to rest
    assert state.health[1] == Health.OK
    assert state.speed_m_s[1] == pytest.approx(1.0)


def test_a_fault_scheduled_inside_a_physics_step_fires_at_the_next_boundary(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([point_mass_robot("a")], faults=[{"robot": "a", "at_s": 0.0123}])
    plant.advance(0.01)
    assert plant.read().health[0] == Health.OK
    plant.advance(0.02)
    state = plant.read()
    assert state.health[0] == Health.FAULT
    assert state.health_reason[0] == "scheduled fault"
    assert state.last_good_time_s[0] == pytest.approx(0.015)


def test_a_fault_during_a_long_advance_cuts_the_drive_at_once(make_sim: MakeSim) -> None:
    plant = make_sim([point_mass_robot("a")], faults=[{"robot": "a", "at_s": 1.0}])
    plant.write(_commands(CommandMode.VELOCITY, [1.0, 0.0]))
    plant.advance(3.0)  # one call: no write after the fault
    state = plant.read()
    assert state.health[0] == Health.FAULT
    assert state.speed_m_s[0] < 1e-6
    # it drove ~1 s (minus the ramp), then stopped within 0.5 m: not 3 s of driving
    assert 0.5 < state.position_xy_m[0, 0] < 1.5


def test_a_fault_at_time_zero_is_present_from_configure(make_sim: MakeSim) -> None:
    plant = make_sim(
        [point_mass_robot("a"), point_mass_robot("b")], faults=[{"robot": "b", "at_s": 0}]
    )
    assert list(plant.read().health) == [Health.OK, Health.FAULT]


@pytest.mark.parametrize(
    ("fault", "key"),
    [
        ({"robot": "a", "at_s": -1.0}, "at_s"),
        ({"robot": "a", "at_s": math.nan}, "at_s"),
        ({"robot": "a", "at_s": 1.0, "reason": ""}, "reason"),
        ({"robot": "a", "at_s": 1.0, "when": 2}, "when"),
        ({"at_s": 1.0}, "robot"),
    ],
)
def test_a_bad_scheduled_fault_is_refused_naming_the_key(fault: object, key: str) -> None:
    with pytest.raises(ValidationError, match=key):
        ScheduledFault.model_validate(fault)


def test_a_scheduled_fault_of_an_unknown_robot_is_refused() -> None:
    spec = spec_of([point_mass_robot("a")])
    setup = placed_setup([(0.0, 0.0)], faults=[{"robot": "nobody", "at_s": 1.0}])
    with pytest.raises(SpecError, match="nobody"):
        create_plant("sim", spec, setup)


def test_inject_fault_isolates_the_robot_and_clear_fault_rearms_it_at_rest(
    make_sim: MakeSim,
) -> None:
    plant = make_sim([diff_drive_robot("a"), diff_drive_robot("b")])
    drive = _commands(CommandMode.VELOCITY, [*_wheels(2.0), *_wheels(2.0)])
    _hold(plant, drive, 2.0)
    fault_time_s = plant.read().time_s
    plant.inject_fault(0, "motor driver overheated")
    sent = plant.write(drive)  # no read in between: the plant itself disables the robot
    np.testing.assert_array_equal(sent.mode, [0, 0, CommandMode.VELOCITY, CommandMode.VELOCITY])
    np.testing.assert_array_equal(sent.value[:2], [0.0, 0.0])
    plant.inject_fault(0, "a second reason")  # the first one is kept
    _hold(plant, drive, 2.0)
    state = plant.read()
    assert state.health_reason[0] == "motor driver overheated"
    assert state.last_good_time_s[0] == fault_time_s
    assert state.speed_m_s[0] < 1e-6  # coasted to rest through the lag and accel limit
    assert state.speed_m_s[1] == pytest.approx(2.0)

    plant.clear_fault(0)
    state = plant.read()
    assert state.health[0] == Health.OK
    assert state.health_reason[0] == ""
    assert state.last_good_time_s[0] == state.time_s
    plant.advance(state.time_s + 1.0)  # no write yet: zero goals, no jump to old targets
    assert plant.read().speed_m_s[0] < 1e-6
    _hold(plant, drive, 2.0)
    assert plant.read().speed_m_s[0] == pytest.approx(2.0)


@pytest.mark.parametrize("index", [-1, 2, 1.5, "0"])
def test_inject_fault_refuses_a_robot_that_does_not_exist(make_sim: MakeSim, index: object) -> None:
    plant = make_sim([point_mass_robot("a"), point_mass_robot("b")])
    with pytest.raises(SpecError):
        plant.inject_fault(index, "x")  # type: ignore[arg-type]
    with pytest.raises(SpecError):
        plant.clear_fault(index)  # type: ignore[arg-type]


def test_inject_fault_needs_a_reason_and_a_configured_plant(make_sim: MakeSim) -> None:
    plant = make_sim([point_mass_robot("a")])
    with pytest.raises(SpecError, match="reason"):
        plant.inject_fault(0, "")
    spec = spec_of([point_mass_robot("a")])
    fresh = ReducedOrderPlant(spec, placed_setup([(0.0, 0.0)]))
    with pytest.raises(LifecycleError):
        fresh.inject_fault(0, "x")
    fresh.shutdown()
    with pytest.raises(LifecycleError):
        fresh.clear_fault(0)


# ---- construction -------------------------------------------------------------------------


def test_unknown_or_invalid_options_are_refused() -> None:
    spec = spec_of([point_mass_robot("a")])
    with pytest.raises(SpecError, match="velocity_noise"):
        create_plant("sim", spec, placed_setup([(0.0, 0.0)], options={"velocity_nosie": 0.1}))
    with pytest.raises(SpecError, match="velocity_noise_std_m_s"):
        create_plant(
            "sim", spec, placed_setup([(0.0, 0.0)], options={"velocity_noise_std_m_s": -1})
        )


def test_robots_the_plant_cannot_simulate_are_refused() -> None:
    setup = placed_setup([(0.0, 0.0)])
    with pytest.raises(SpecError, match="track_width_m"):
        create_plant("sim", spec_of([diff_drive_robot("a", track_width_m=0.0)]), setup)
    with pytest.raises(SpecError, match="radius_m"):
        create_plant("sim", spec_of([diff_drive_robot("a", radius_m=0.0)]), setup)
    with pytest.raises(SpecError, match="mass_kg"):
        create_plant("sim", spec_of([point_mass_robot("a", mass_kg=0.0)]), setup)
    with pytest.raises(SpecError, match="max_speed"):
        create_plant(
            "sim", spec_of([point_mass_robot("a", limits=limits(max_speed_m_s=math.inf))]), setup
        )
    hopper = point_mass_robot("a", model="hopper")
    joints = [
        JointSpec(
            name=name,
            robot_index=0,
            kind=JointKind.PRISMATIC,
            modes=frozenset({CommandMode.VELOCITY}),
            velocity_limit=1.0,
            effort_limit=1.0,
        )
        for name in ("drive_x", "drive_y")
    ]
    with pytest.raises(SpecError, match="hopper"):
        create_plant("sim", PlantSpec.build([hopper], joints), setup)
    positional = [
        JointSpec(
            name=name,
            robot_index=0,
            kind=JointKind.PRISMATIC,
            modes=frozenset({CommandMode.POSITION}),
            velocity_limit=1.0,
            effort_limit=1.0,
        )
        for name in ("drive_x", "drive_y")
    ]
    with pytest.raises(SpecError, match="velocity and effort only"):
        create_plant("sim", PlantSpec.build([point_mass_robot("a")], positional), setup)


def test_a_mismatched_setup_is_refused() -> None:
    spec = spec_of([point_mass_robot("a"), point_mass_robot("b")])
    with pytest.raises(SpecError, match="shape"):
        ReducedOrderPlant(spec, placed_setup([(0.0, 0.0)]))


# ---- scale --------------------------------------------------------------------------------


def test_ten_thousand_robots_advance_together(make_sim: MakeSim) -> None:
    spec = mixed_spec(5_000, 5_000)
    setup = grid_setup(spec, spacing_m=1.0, seed=5, options={"velocity_noise_std_m_s": 0.01})
    plant = create_plant("sim", spec, setup)
    with plant:
        plant.configure()
        plant.activate()
        rng = np.random.default_rng(0)
        start = plant.read()
        for k in range(1, 11):
            value = rng.uniform(-1.0, 1.0, spec.n_joints)
            wheel = spec.joint_velocity_limit > 3.0  # the diff drives' wheel joints
            value[wheel] *= 10.0
            plant.write(_commands(CommandMode.VELOCITY, value))
            plant.advance(k * PERIOD_S)
        state = plant.read()
        state.check(spec)
        assert state.time_s == 10 * PERIOD_S
        for name in ("position_world_m", "velocity_world_m_s", "joint_position", "joint_effort"):
            assert np.all(np.isfinite(getattr(state, name))), name
        moved = np.linalg.norm(state.position_xy_m - start.position_xy_m, axis=1)
        assert np.all(moved > 0.0)
        assert np.all(state.speed_m_s <= 2.0 + 1e-9)
        assert state.contact_pairs.ndim == 2
        assert np.all(state.contact_pairs[:, 0] < state.contact_pairs[:, 1])


def test_setup_is_not_aliased_by_the_plant(make_sim: MakeSim) -> None:
    spec = spec_of([point_mass_robot("a")])
    setup = PlantSetup(
        initial_position_world_m=np.array([[1.0, 2.0, 0.5]]), initial_yaw_rad=np.array([0.25])
    )
    plant = make_sim([point_mass_robot("a")], setup=setup)
    plant.write(_commands(CommandMode.VELOCITY, [1.0, 0.0]))
    plant.advance(1.0)
    np.testing.assert_array_equal(setup.initial_position_world_m, [[1.0, 2.0, 0.5]])
    assert plant.read().position_world_m[0, 2] == 0.5
    assert spec.n_robots == 1


# --- the compiled diff-drive physics step leaves the state its numpy reference leaves ---

_KERNEL_STATE = (
    "x_m",
    "y_m",
    "heading_cos",
    "heading_sin",
    "speed_m_s",
    "yaw_rate_rad_s",
    "distance_m",
    "turned_rad",
    "_speed_before_m_s",
    "_yaw_rate_before_rad_s",
)


def _kernel_group(n: int, physics_step_s: float) -> _DiffDriveGroup:
    rng = np.random.default_rng(n)
    robots = [
        RobotSpec(
            name=f"r{index}",
            robot_type="diff_drive",
            model="diff_drive",
            group="g",
            backend="sim",
            radius_m=0.3,
            limits=MobilityLimits(
                max_speed_m_s=float(rng.uniform(0.5, 2.0)),
                max_accel_m_s2=float(rng.uniform(0.5, 3.0)),
                max_turn_rate_rad_s=float(rng.uniform(0.5, 4.0)),
            ),
            wheel_radius_m=0.1,
            track_width_m=float(rng.uniform(0.2, 0.6)),
            motor_time_constant_s=float(rng.choice([0.001, 0.05, 0.2])),
            mass_kg=10.0,
            drive_effort_limit=4.0,
        )
        for index in range(n)
    ]
    spec = build_spec(robots)
    group = _DiffDriveGroup(spec, np.arange(n), physics_step_s)
    group.reset(rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-np.pi, np.pi, n))
    return group


@pytest.mark.parametrize("physics_step_s", [0.001, 0.01, 0.1])
@pytest.mark.parametrize("noisy", [False, True])
def test_the_compiled_step_equals_the_numpy_one(physics_step_s: float, noisy: bool) -> None:
    rng = np.random.default_rng(7)
    n = 300
    compiled = _kernel_group(n, physics_step_s)
    mode = np.full(2 * n, CommandMode.VELOCITY, dtype=np.int8)
    mode[rng.random(2 * n) < 0.1] = CommandMode.DISABLED
    reference = copy.deepcopy(compiled)
    for step in range(40):
        value = rng.uniform(-30.0, 30.0, 2 * n)  # wheel speeds past every limit
        for group in (compiled, reference):
            group.set_commands(mode, value)
        noise = rng.normal(0.0, 0.05, (2, n)) if noisy else None
        dt_s = physics_step_s * (1.0 if step % 5 else 0.5)  # also a shorter, partial step
        compiled.step(dt_s, noise)
        reference._step_numpy(dt_s, reference._coefficients(dt_s), noise)
        reference._last_step_s = dt_s
        for name in _KERNEL_STATE:
            np.testing.assert_array_equal(getattr(compiled, name), getattr(reference, name), name)
