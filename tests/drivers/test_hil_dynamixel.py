"""The hardware plant and the Dynamixel driver against emulated servos: faults, safety, HIL.

Everything here goes through dynamixel-sdk and Protocol 2.0 bytes to the emulator; the
emulated motors are what moves.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from herdsman.controller.hal.errors import LifecycleError, SpecError
from herdsman.controller.hal.plant import LifecycleState
from herdsman.controller.hal.types import CommandMode, Health, JointCommands
from herdsman.drivers.dynamixel.control_table import Item
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.hil import (
    check_emergency_stop,
    drive,
    emulated_team,
    forward,
    run_loop,
    simulated_twin,
    team_data,
)

WHEEL_RAD_S = 3.0


@pytest.fixture
def plant() -> Iterator[EmulatedHardwarePlant]:
    team = emulated_team()
    made = team.create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    made.configure()
    made.activate()
    yield made
    made.shutdown()


def _servo(plant: EmulatedHardwarePlant, device_id: int):  # type: ignore[no-untyped-def]
    return plant.chains["chain"].servo(device_id)


def test_every_servo_is_configured_and_enabled_at_activation(plant: EmulatedHardwarePlant) -> None:
    for device_id in range(1, 7):
        servo = _servo(plant, device_id)
        assert servo.torque_enabled
        assert servo.value(Item.OPERATING_MODE) == 1  # velocity
        assert servo.value(Item.BUS_WATCHDOG) == 5  # 0.1 s in 20 ms units


def test_wheels_turn_and_mirrored_servos_turn_the_other_way(plant: EmulatedHardwarePlant) -> None:
    states = drive(plant, 1.0, lambda _s: forward(plant, WHEEL_RAD_S))
    end = states[-1]
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.03)
    assert _servo(plant, 1).shaft_velocity_rad_s > 2.5
    assert _servo(plant, 2).shaft_velocity_rad_s < -2.5  # direction = -1
    # 3 rad/s on 33 mm wheels: 0.099 m/s, straight ahead
    moved_m = np.linalg.norm(end.position_xy_m - states[0].position_xy_m, axis=1)
    assert np.all((moved_m > 0.08) & (moved_m < 0.1))
    assert np.all(end.health == Health.OK)


def test_a_mute_servo_makes_its_robot_stale_then_faulted_and_the_others_go_on(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.2, lambda _s: forward(plant, WHEEL_RAD_S))
    plant.chains["chain"].faults.mute(3)  # turtle-2's left wheel
    states = drive(plant, 0.2, lambda _s: forward(plant, WHEEL_RAD_S))
    first_after = states[0]
    assert first_after.health[1] == Health.STALE
    assert "turtle-2" in first_after.health_reason[1]
    assert "no reply" in first_after.health_reason[1]
    end = states[-1]
    assert end.health[1] == Health.FAULT
    assert end.health_reason[1] == (
        "robot 'turtle-2' joint 'wheel_left' (chain id 3): no reply for 3 cycles"
    )
    assert list(end.health[[0, 2]]) == [Health.OK, Health.OK]
    # its other servo was stopped: torque off
    assert not _servo(plant, 4).torque_enabled
    # a failed read is never a value: the last good reading is held
    joint = plant.spec.joint_indices("wheel_left")[1]
    assert all(state.joint_position[joint] == end.joint_position[joint] for state in states[1:])
    # the others kept driving
    assert np.all(end.joint_velocity[[0, 1, 4, 5]] > 2.5)


def test_an_overheated_servo_faults_its_robot_with_the_reason_and_rearm_recovers(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.2, lambda _s: forward(plant, WHEEL_RAD_S))
    plant.chains["chain"].faults.overheat(6)
    states = drive(plant, 0.1, lambda _s: forward(plant, WHEEL_RAD_S))
    assert states[0].health[2] == Health.FAULT
    assert states[0].health_reason[2] == (
        "robot 'turtle-3' joint 'wheel_right' (chain id 6): overheating"
    )
    assert not _servo(plant, 5).torque_enabled
    assert not _servo(plant, 6).torque_enabled
    # latched: still faulted a while later, even though the servo answers
    later = drive(plant, 0.5, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
    assert later.health[2] == Health.FAULT
    pose = later.position_xy_m[2].copy()
    # the overheating clears (it cooled down); re-arm reboots the servo and restarts it
    plant.chains["chain"].faults.clear()
    plant.clear_fault(2)
    assert _servo(plant, 6).hardware_error == 0
    assert _servo(plant, 6).torque_enabled
    resumed = drive(plant, 0.5, lambda _s: forward(plant, WHEEL_RAD_S))
    assert resumed[0].health[2] == Health.OK
    # from the measured state: no jump in the pose when the encoder reference is retaken
    np.testing.assert_allclose(resumed[0].position_xy_m[2], pose, atol=1e-3)
    assert resumed[-1].joint_velocity[plant.spec.joint_indices("wheel_right")[2]] > 2.5


def test_a_stuck_wheel_is_found_and_isolated(plant: EmulatedHardwarePlant) -> None:
    drive(plant, 0.3, lambda _s: forward(plant, WHEEL_RAD_S))
    plant.chains["chain"].faults.stuck(1)
    states = drive(plant, 1.0, lambda _s: forward(plant, WHEEL_RAD_S))
    faulted = [k for k, state in enumerate(states) if state.health[0] == Health.FAULT]
    assert faulted, "the stuck wheel was never found"
    assert faulted[0] * 0.02 < 0.8  # within the 0.5 s stall window and a few cycles
    assert "stalled" in states[-1].health_reason[0]
    assert np.all(states[-1].health[1:] == Health.OK)


def test_dropped_and_corrupted_replies_never_become_values(plant: EmulatedHardwarePlant) -> None:
    faults = plant.chains["chain"].faults
    faults.drop_probability = 0.15
    faults.corrupt_probability = 0.15
    states = drive(plant, 2.0, lambda _s: forward(plant, WHEEL_RAD_S))
    stale = sum(int(np.any(state.health == Health.STALE)) for state in states)
    assert stale > 0, "the injected faults were never seen"
    # wheels turn forward only: a made-up value (0, or garbage) would show as a step back
    left = plant.spec.joint_indices("wheel_left")
    positions = np.array([state.joint_position[left] for state in states])
    assert np.all(np.diff(positions, axis=0) >= -1e-9)
    assert np.all(np.diff(positions, axis=0) < WHEEL_RAD_S * 0.02 * 10)


def test_a_stalled_loop_trips_the_servo_watchdog_and_the_driver_rearms_it(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.3, lambda _s: forward(plant, WHEEL_RAD_S))
    # The service stalls: no command for 0.5 s (the watchdog is 0.1 s).
    plant.advance(plant.read().time_s + 0.5)
    for device_id in range(1, 7):
        assert _servo(plant, device_id).watchdog_tripped
        assert abs(_servo(plant, device_id).shaft_velocity_rad_s) < 0.05
    end = drive(plant, 0.5, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
    assert plant.buses[0].watchdog_rearms == 1  # type: ignore[attr-defined]
    assert not _servo(plant, 1).watchdog_tripped
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.03)


def test_stop_leaves_every_servo_torque_off_at_once(plant: EmulatedHardwarePlant) -> None:
    drive(plant, 0.3, lambda _s: forward(plant, WHEEL_RAD_S))
    plant.deactivate()
    for device_id in range(1, 7):
        assert not _servo(plant, device_id).torque_enabled


def test_zero_goal_stop_keeps_torque_and_holds_zero_velocity() -> None:
    data = team_data(hardware={"watchdog_s": 0.1, "stop": "zero_goal"})
    made = emulated_team(data).create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    with made as plant:
        plant.configure()
        plant.activate()
        drive(plant, 0.3, lambda _s: forward(plant, WHEEL_RAD_S))
        plant.deactivate()
        for device_id in range(1, 7):
            servo = plant.chains["chain"].servo(device_id)
            assert servo.torque_enabled
            assert servo.value(Item.GOAL_VELOCITY) == 0


def test_nan_and_out_of_limit_commands_are_never_written(plant: EmulatedHardwarePlant) -> None:
    n = plant.spec.n_joints
    value = np.array([np.nan, np.inf, 1e6, -1e6, 3.0, -np.inf])
    sent = plant.write(
        JointCommands(mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=value)
    )
    assert np.all(np.isfinite(sent.value))
    goals = [_servo(plant, device_id).value(Item.GOAL_VELOCITY) for device_id in range(1, 7)]
    limit = _servo(plant, 1).value(Item.VELOCITY_LIMIT)
    assert goals[:2] == [0, 0]  # NaN and inf became 0
    assert all(abs(goal) <= limit for goal in goals)
    assert abs(goals[2]) == limit  # clamped, not wrapped


def test_sim_and_emulated_hardware_drive_the_same_trajectories() -> None:
    """Tolerance: 2 cm after 20 s (≈ 3 m travelled) — the servos quantise velocity to
    0.229 rev/min and positions to 1/4096 turn; the reduced-order plant does not."""
    emulated = run_loop(emulated_team(), 20.0)
    simulated = run_loop(simulated_twin(), 20.0)
    travelled_m = np.linalg.norm(simulated.position_xy_m - np.array([[1.5, 0.0]]), axis=1)
    assert np.all(travelled_m > 1.0)
    np.testing.assert_allclose(emulated.position_xy_m, simulated.position_xy_m, atol=0.02)
    np.testing.assert_allclose(emulated.yaw_rad, simulated.yaw_rad, atol=0.02)


def test_a_scheduled_fault_reaches_the_driver_through_the_wire() -> None:
    data = team_data(faults=[{"robot": "turtle-2", "at_s": 1.0, "reason": "scheduled"}])
    end = run_loop(emulated_team(data), 2.0)
    assert end.health[1] == Health.FAULT
    assert end.health_reason[1].endswith("overheating")
    assert list(end.health[[0, 2]]) == [Health.OK, Health.OK]


def test_a_mute_servo_costs_only_its_own_reading_on_a_fast_sync_read_chain(
    plant: EmulatedHardwarePlant,
) -> None:
    bus = plant.buses[0]
    assert bus.uses_fast_sync_read  # type: ignore[attr-defined]
    plant.chains["chain"].faults.mute(5)
    states = drive(plant, 0.1, lambda _s: forward(plant, WHEEL_RAD_S))
    # the combined FAST_SYNC_READ status is cut short; the driver falls back to SYNC_READ
    assert bus.fast_read_fallbacks > 0  # type: ignore[attr-defined]
    assert np.all(states[-1].health[:2] == Health.OK)


def test_replies_delayed_past_the_timeout_make_robots_stale_then_faulted_and_recover(
    plant: EmulatedHardwarePlant,
) -> None:
    faults = plant.chains["chain"].faults
    faults.extra_delay_s = 0.0005  # well inside the reply budget
    assert np.all(drive(plant, 0.1, lambda _s: forward(plant, WHEEL_RAD_S))[-1].health == 0)
    faults.extra_delay_s = 0.012  # beyond it (fast read ≈ 4 ms, plain sync read ≈ 8 ms)
    states = drive(plant, 0.1, lambda _s: forward(plant, WHEEL_RAD_S))
    assert np.all(states[0].health == Health.STALE)
    assert np.all(states[-1].health == Health.FAULT)
    faults.extra_delay_s = 0.0
    # The late replies queued on the (modelled) line, 12 ms each, arrive and are dropped.
    time.sleep(0.8)
    for robot in range(plant.spec.n_robots):
        plant.clear_fault(robot)
    end = drive(plant, 0.5, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
    assert np.all(end.health == Health.OK)
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.03)


def test_a_team_mixing_simulated_and_emulated_hardware_robots_runs_as_one() -> None:
    data = team_data()
    data["groups"] = [{"name": "sims", "type": "turtle", "count": 3}]
    team = emulated_team(data)
    assert team.backend == "sim + emulated"
    end = run_loop(team, 5.0)
    assert np.all(end.health == Health.OK)
    assert end.time_s == pytest.approx(5.0)
    # hardware robots are the last three; every robot moved along the loop
    assert np.all(np.hypot(*end.velocity_xy_m_s.T) > 0.05)


def test_emergency_stop_from_another_thread_stops_every_servo_and_latches(
    plant: EmulatedHardwarePlant,
) -> None:
    drive(plant, 0.2, lambda _s: forward(plant, WHEEL_RAD_S))
    stopper = threading.Thread(target=plant.emergency_stop, args=("e-stop pressed",))
    stopper.start()
    stopper.join()
    assert plant.lifecycle_state is LifecycleState.INACTIVE
    with pytest.raises(LifecycleError):
        plant.write(forward(plant, WHEEL_RAD_S))
    state = plant.read()
    assert all(reason == "e-stop pressed" for reason in state.health_reason)
    assert np.all(state.health == Health.FAULT)
    for device_id in range(1, 7):
        assert not _servo(plant, device_id).torque_enabled
    with pytest.raises(LifecycleError, match="emergency stop"):
        plant.activate()
    plant.release_emergency_stop()
    plant.activate()
    end = drive(plant, 0.5, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
    assert np.all(end.health == Health.OK)
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.05)


@pytest.mark.parametrize("stop", ["torque_off", "zero_goal"])
def test_emergency_stop_in_every_state_leaves_the_servos_as_the_team_file_says(stop: str) -> None:
    def make() -> EmulatedHardwarePlant:
        made = emulated_team(team_data(hardware={"watchdog_s": 0.1, "stop": stop})).create_plant()
        assert isinstance(made, EmulatedHardwarePlant)
        return made

    def safe(plant: EmulatedHardwarePlant) -> None:
        for device_id in range(1, 7):
            servo = _servo(plant, device_id)
            assert servo.torque_enabled == (stop == "zero_goal")
            if stop == "zero_goal":
                assert servo.value(Item.GOAL_VELOCITY) == 0

    check_emergency_stop(make, lambda p, s: drive(p, s, lambda _s: forward(p, WHEEL_RAD_S)), safe)


def test_an_external_pose_replaces_odometry_and_goes_stale_when_not_fed() -> None:
    data = team_data()
    data["robots"][0]["pose_source"] = "external"
    made = emulated_team(data).create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    with made as plant:
        plant.configure()
        plant.activate()
        plant.feed_pose("turtle-1", x_m=2.0, y_m=1.0, yaw_rad=0.5)
        state = drive(plant, 0.1, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
        np.testing.assert_allclose(state.position_xy_m[0], [2.0, 1.0])
        assert state.yaw_rad[0] == 0.5
        assert state.health[0] == Health.OK
        # no fix for longer than the stale limit (2 × watchdog, at least 0.2 s)
        state = drive(plant, 0.4, lambda _s: forward(plant, WHEEL_RAD_S))[-1]
        assert state.health[0] == Health.STALE
        assert "external pose older than" in state.health_reason[0]
        with pytest.raises(SpecError, match="takes its pose from odometry"):
            plant.feed_pose("turtle-2", x_m=0.0, y_m=0.0, yaw_rad=0.0)
