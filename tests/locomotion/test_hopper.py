"""The hopper controller on the MuJoCo hopper: steady hops, speed tracking, turning, pushes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.hal import CommandMode, Health, JointCommands
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.locomotion.hopper import HopperGains, HopperLocomotion, hip_angles_for
from herdsman.controller.navigation.desired import DesiredVelocity
from tests.locomotion.hopper_sim import constant, make_hoppers

HOP_HEIGHT_M = HopperGains().hop_height_m


def _window(
    times: list[float], values: list[np.ndarray], start_s: float, end_s: float
) -> np.ndarray:
    t = np.asarray(times)
    return np.asarray(values)[(t >= start_s) & (t < end_s)]


def test_a_hopper_hops_steadily_in_place_at_the_desired_height() -> None:
    run = make_hoppers(1)
    run.run(5.0, constant(1, 0.0, 0.0))
    settled = [apex[0] for time_s, apex in run.apexes if time_s > 1.5]
    assert len(settled) >= 6, "fewer than 6 hops in 3.5 s"
    assert np.all(np.abs(np.asarray(settled) - HOP_HEIGHT_M) < 0.02), settled
    state = run.plant.read()
    assert state.health[0] == Health.OK
    assert np.hypot(*state.position_world_m[0, :2]) < 0.1, "a hop in place drifted away"
    assert abs(state.attitude_rpy_rad[0, 0]) < 0.05
    assert abs(state.attitude_rpy_rad[0, 1]) < 0.05


def test_a_hopper_tracks_a_step_in_desired_speed_within_about_one_hop() -> None:
    run = make_hoppers(1)
    run.run(3.0, constant(1, 0.0, 0.0))
    step_s, speed_m_s = run.plant.read().time_s, 1.0
    run.run(4.0, constant(1, 0.0, speed_m_s))
    # One hop (stance ≈ 0.23 s + flight ≈ 0.28 s) after the step it is mostly there …
    first_hop = _window(run.times, run.velocities, step_s + 0.5, step_s + 1.0)[:, 0, 0]
    assert first_hop.mean() > 0.7 * speed_m_s
    # … and from then on it holds the speed within 20 %, in the desired direction.
    held = _window(run.times, run.velocities, step_s + 1.0, step_s + 4.0)[:, 0]
    assert abs(held[:, 0].mean() - speed_m_s) < 0.2 * speed_m_s
    assert abs(held[:, 1].mean()) < 0.1
    assert all(abs(apex[0] - HOP_HEIGHT_M) < 0.03 for t, apex in run.apexes if t > step_s + 1.5)


def test_a_hopper_turns_its_body_and_its_hops_toward_the_desired_heading() -> None:
    run = make_hoppers(1)
    run.run(2.0, constant(1, 0.0, 0.0))
    heading_rad = 1.5
    run.run(5.0, constant(1, heading_rad, 0.8))
    state = run.plant.read()
    assert abs(state.yaw_rad[0] - heading_rad) < 0.1
    travel = _window(run.times, run.velocities, state.time_s - 1.0, state.time_s + 1.0)[:, 0]
    direction = math.atan2(travel[:, 1].mean(), travel[:, 0].mean())
    assert abs(direction - heading_rad) < 0.15
    assert 0.6 < np.hypot(*travel.mean(axis=0)) < 1.0


def test_a_hopper_recovers_from_a_sideways_push() -> None:
    run = make_hoppers(1)
    run.run(3.0, constant(1, 0.0, 0.0))
    pushed_s = run.plant.read().time_s
    run.plant.apply_impulse(0, np.array([0.0, 12.0, 0.0]))  # 0.7 m/s sideways for 17 kg
    run.run(4.0, constant(1, 0.0, 0.0))
    after = _window(run.times, run.velocities, pushed_s, pushed_s + 0.3)[:, 0]
    assert np.abs(after[:, 1]).max() > 0.5, "the push did not move the hopper"
    late = _window(run.times, run.velocities, pushed_s + 3.0, pushed_s + 4.0)[:, 0]
    assert np.abs(late).mean(axis=0).max() < 0.1
    state = run.plant.read()
    assert state.health[0] == Health.OK
    assert abs(state.attitude_rpy_rad[0, 0]) < 0.1


def test_a_non_finite_desired_velocity_hops_in_place_with_finite_efforts() -> None:
    run = make_hoppers(2)
    bad = DesiredVelocity(np.array([math.nan, 0.0]), np.array([1.0, math.inf]))
    run.run(2.0, lambda _t: bad)
    state = run.plant.read()
    assert np.all(state.health == Health.OK)
    assert np.all(np.hypot(state.velocity_world_m_s[:, 0], state.velocity_world_m_s[:, 1]) < 0.2)
    commands = JointCommands.disabled(run.plant.spec)
    run.locomotion.write(state, bad, commands)
    assert np.all(np.isfinite(commands.value))
    assert np.all(commands.mode == CommandMode.EFFORT)


def test_the_locomotion_controller_drives_hoppers_with_efforts_within_limits() -> None:
    run = make_hoppers(3)
    spec = run.plant.spec
    controller = LocomotionController(spec, heading_gain_per_s=1.0)
    assert any(isinstance(part, HopperLocomotion) for part in controller.parts)
    state = run.plant.read()
    commands = controller.commands(state, DesiredVelocity(np.zeros(3), np.full(3, 1.0)))
    assert np.all(commands.mode == CommandMode.EFFORT)
    assert np.all(np.abs(commands.value) <= spec.joint_effort_limit)


@pytest.mark.parametrize(
    ("roll", "pitch"), [(0.0, 0.0), (0.3, 0.0), (0.0, -0.4), (-0.2, 0.35), (0.5, 0.5)]
)
def test_hip_angles_point_the_leg_where_asked(roll: float, pitch: float) -> None:
    direction = np.array(
        [[-math.sin(pitch), math.cos(pitch) * math.sin(roll), -math.cos(pitch) * math.cos(roll)]]
    )
    got_roll, got_pitch = hip_angles_for(direction)
    assert got_roll[0] == pytest.approx(roll, abs=1e-12)
    assert got_pitch[0] == pytest.approx(pitch, abs=1e-12)


def test_gains_are_checked() -> None:
    with pytest.raises(ValueError, match="hop_height_m"):
        HopperGains(hop_height_m=-0.1)
    with pytest.raises(ValueError, match="liftoff"):
        HopperGains(touchdown_compression_m=0.001, liftoff_compression_m=0.002)


def test_a_reset_hopper_starts_its_gait_afresh_and_keeps_its_learnt_thrust() -> None:
    run = make_hoppers(2)
    run.run(3.0, constant(2, 0.0, 0.5))
    loco = run.locomotion
    learnt = loco.thrust_loss_n.copy()
    assert np.isfinite(loco.apex_height_m).all()
    loco.reset_robots(np.array([1, 7]))  # 7 is no robot of the spec: ignored
    assert np.isfinite(loco.apex_height_m[0])
    assert math.isnan(loco.apex_height_m[1])
    assert not loco.in_stance[1]
    assert loco.thrust_n[1] == learnt[1]
    assert loco.thrust_loss_n[1] == learnt[1]
    assert loco.stance_time_s[1] == loco.robot_gains[1].stance_time_s
    # It hops on from there.
    run.run(2.0, constant(2, 0.0, 0.5))
    assert np.isfinite(loco.apex_height_m).all()
