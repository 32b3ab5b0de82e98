"""The hardware plant and the ODrive CAN Simple driver against emulated axes: faults, HIL.

Everything goes through python-can frames on a virtual channel to the emulated axes; the
emulated motors are what moves. The team is the shipped ``odrive_pair``.
"""

from __future__ import annotations

import dataclasses
import socket
import tomllib
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from benchmarks.bus_odrive import cycle_figures
from herdsman.config import shipped_teams, team_from_dict
from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.controller.hal.types import Health
from herdsman.drivers.bus import GoalKind
from herdsman.drivers.errors import BusOpenError, DeviceFaultError, DeviceMissingError
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.drivers.odrive.bus import ODriveCanBus
from herdsman.drivers.odrive.protocol import AxisState, ControlMode
from herdsman.service.assembly import Team, assemble
from herdsman.sim_backend.devices.odrive.emulated import DC_BUS_OVER_VOLTAGE, ODriveEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.hil import check_emergency_stop, drive, forward, run_loop

TEAM_FILE = shipped_teams()["odrive_pair"]
WHEEL_RAD_S = 3.0
PERIOD_S = 0.01


def _data(**changes: Any) -> dict[str, Any]:
    data = tomllib.loads(Path(TEAM_FILE).read_text())
    data.update(changes)
    return data


def _team(data: dict[str, Any] | None = None) -> Team:
    return assemble(team_from_dict(data or _data(), source_path=TEAM_FILE))


def _plant(data: dict[str, Any] | None = None) -> EmulatedHardwarePlant:
    made = _team(data).emulated().create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    return made


@pytest.fixture
def plant() -> Iterator[EmulatedHardwarePlant]:
    made = _plant()
    made.configure()
    made.activate()
    yield made
    made.shutdown()


def _bus(plant: EmulatedHardwarePlant) -> ODriveEmulatedBus:
    bus = plant.emulated_buses["can"]
    assert isinstance(bus, ODriveEmulatedBus)
    return bus


def _run(plant: EmulatedHardwarePlant, seconds: float, rad_s: float = WHEEL_RAD_S) -> list[Any]:
    return drive(plant, seconds, lambda _s: forward(plant, rad_s), period_s=PERIOD_S)


def test_every_axis_is_configured_and_in_closed_loop_after_activation(
    plant: EmulatedHardwarePlant,
) -> None:
    _run(plant, 0.05)
    for node in range(1, 5):
        axis = _bus(plant).axis(node)
        assert axis.state == AxisState.CLOSED_LOOP_CONTROL
        assert axis.control_mode == ControlMode.VELOCITY_CONTROL
    assert plant.buses[0].name == "can"


def test_wheels_turn_and_mirrored_axes_turn_the_other_way(plant: EmulatedHardwarePlant) -> None:
    states = _run(plant, 1.0)
    end = states[-1]
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.02)
    assert _bus(plant).axis(1).shaft_velocity_rad_s > 2.9
    assert _bus(plant).axis(2).shaft_velocity_rad_s < -2.9  # direction = -1
    # 3 rad/s on 0.1 m wheels for ~1 s with a 50 ms lag: about 0.29 m, straight ahead
    moved_m = np.linalg.norm(end.position_xy_m - states[0].position_xy_m, axis=1)
    assert np.all((moved_m > 0.27) & (moved_m < 0.31))
    assert np.all(end.health == Health.OK)


def test_a_silent_node_makes_its_robot_stale_then_faulted_and_the_others_go_on(
    plant: EmulatedHardwarePlant,
) -> None:
    _run(plant, 0.1)
    _bus(plant).silence(4)
    states = _run(plant, 0.3)
    stale = [s for s in states if s.health[1] == Health.STALE]
    assert stale, "the robot went straight to FAULT"
    end = states[-1]
    assert end.health[1] == Health.FAULT
    assert end.health_reason[1].startswith("robot 'cart-2' joint 'wheel_right' (can id 4): ")
    first_fault = next(s for s in states if s.health[1] == Health.FAULT)
    assert first_fault.time_s - states[0].time_s <= 0.05  # timeout_s + 3 missed reads
    assert end.health[0] == Health.OK
    assert np.all(np.isfinite(end.joint_position))
    # back on the bus: re-arm restores control
    _bus(plant).silence(4, False)
    _run(plant, 0.05)
    plant.clear_fault(1)
    resumed = _run(plant, 0.5)
    assert resumed[-1].health[1] == Health.OK
    assert resumed[-1].joint_velocity[3] == pytest.approx(WHEEL_RAD_S, rel=0.03)


def test_heartbeat_loss_alone_faults_the_robot_within_the_timeout_and_rearm_waits_for_it(
    plant: EmulatedHardwarePlant,
) -> None:
    _run(plant, 0.1)
    _bus(plant).stop_heartbeat(3)
    states = _run(plant, 0.4)
    faulted = next(s for s in states if s.health[1] == Health.FAULT)
    reason = faulted.health_reason[1]
    assert reason.startswith(
        "robot 'cart-2' joint 'wheel_left' (can id 3): no heartbeat from node 3 for 0.2"
    )
    assert reason.endswith(" s")
    # heartbeat_timeout_s 0.2 + one heartbeat period (50 ms) + a cycle
    assert faulted.time_s - states[0].time_s <= 0.2 + 0.05 + 2 * PERIOD_S
    assert states[-1].health[0] == Health.OK
    with pytest.raises(DeviceMissingError, match="no heartbeat from node 3"):
        plant.clear_fault(1)
    _bus(plant).stop_heartbeat(3, False)
    _run(plant, 0.1)
    pose = plant.read().position_xy_m[1].copy()
    plant.clear_fault(1)
    resumed = _run(plant, 0.3)
    assert all(s.health[1] == Health.OK for s in resumed)
    np.testing.assert_allclose(resumed[0].position_xy_m[1], pose, atol=0.01)


def test_an_overheated_motor_faults_its_robot_latched_until_rearm(
    plant: EmulatedHardwarePlant,
) -> None:
    _run(plant, 0.2)
    _bus(plant).inject_error(2, 0x2000, persistent=True)
    states = _run(plant, 0.1)
    assert states[-1].health[0] == Health.FAULT
    assert states[-1].health_reason[0] == (
        "robot 'cart-1' joint 'wheel_right' (can id 2): motor over-temperature (axis IDLE)"
    )
    assert _bus(plant).axis(1).state == AxisState.IDLE  # the whole robot is stopped
    later = _run(plant, 0.5)[-1]
    assert later.health[0] == Health.FAULT
    assert later.health[1] == Health.OK
    with pytest.raises(DeviceFaultError, match="still reports motor over-temperature"):
        plant.clear_fault(0)
    _bus(plant).resolve_errors(2)  # it cooled down
    pose = plant.read().position_xy_m[0].copy()
    plant.clear_fault(0)
    resumed = _run(plant, 0.5)
    assert all(s.health[0] == Health.OK for s in resumed)
    np.testing.assert_allclose(resumed[0].position_xy_m[0], pose, atol=1e-3)
    assert resumed[-1].joint_velocity[1] == pytest.approx(WHEEL_RAD_S, rel=0.03)


def test_a_dc_bus_over_voltage_is_reported_by_name(plant: EmulatedHardwarePlant) -> None:
    _run(plant, 0.1)
    _bus(plant).inject_error(3, DC_BUS_OVER_VOLTAGE)
    end = _run(plant, 0.1)[-1]
    assert end.health_reason[1].endswith("(can id 3): DC bus over-voltage (axis IDLE)")
    plant.clear_fault(1)  # a transient error: Clear_Errors clears it
    assert _run(plant, 0.2)[-1].health[1] == Health.OK


def test_dropped_and_corrupted_frames_never_become_values(plant: EmulatedHardwarePlant) -> None:
    bus = _bus(plant)
    bus.corrupt_frames(1, 0.3)
    bus.drop_frames(2, 0.3)
    states = _run(plant, 1.0)
    driver = plant.buses[0]
    assert isinstance(driver, ODriveCanBus)
    assert driver.garbage_frames > 10
    for state in states:
        assert np.all(np.isfinite(state.joint_velocity))
        # a value is a real estimate: never a NaN, never a made-up zero once moving
        assert np.all(np.abs(state.joint_velocity[:2]) < 3.2)
    assert any(s.health[0] == Health.STALE for s in states)
    bus.drop_frames(1, 1.0)
    assert _run(plant, 0.2)[-1].health[0] == Health.FAULT


def test_a_rebooted_axis_is_found_and_rearm_restores_its_settings(
    plant: EmulatedHardwarePlant,
) -> None:
    _run(plant, 0.3)
    _bus(plant).reboot(4)  # silent for 50 ms: its estimates stop first
    states = _run(plant, 0.3)
    end = states[-1]
    assert end.health[1] == Health.FAULT
    assert (
        end.health_reason[1]
        == "robot 'cart-2' joint 'wheel_right' (can id 4): no reply for 3 cycles"
    )
    axis = _bus(plant).axis(4)
    assert axis.state == AxisState.IDLE
    assert axis.control_mode == ControlMode.POSITION_CONTROL  # its default after boot
    assert abs(axis.pos_estimate_turns) < 0.1  # the encoder restarted at 0
    pose = end.position_xy_m[1].copy()
    plant.clear_fault(1)
    resumed = _run(plant, 0.5)
    assert all(s.health[1] == Health.OK for s in resumed)
    assert axis.control_mode == ControlMode.VELOCITY_CONTROL
    assert axis.state == AxisState.CLOSED_LOOP_CONTROL
    np.testing.assert_allclose(resumed[0].position_xy_m[1], pose, atol=0.02)
    assert resumed[-1].joint_velocity[3] == pytest.approx(WHEEL_RAD_S, rel=0.03)


def test_a_quick_reboot_is_caught_by_the_heartbeat_and_its_estimates_are_not_trusted(
    plant: EmulatedHardwarePlant,
) -> None:
    axis = _bus(plant).axis(4)
    axis.settings = dataclasses.replace(axis.settings, reboot_s=0.005)
    _run(plant, 0.3)
    _bus(plant).reboot(4)
    states = _run(plant, 0.1)
    reason = states[-1].health_reason[1]
    assert reason.endswith(
        "(can id 4): left closed loop control without an error (now IDLE): rebooted, or "
        "disarmed by another master"
    )
    driver = plant.buses[0]
    assert not driver.read(plant.read().time_s).ok[3]  # a restarted encoder count
    plant.clear_fault(1)
    assert _run(plant, 0.3)[-1].health[1] == Health.OK


def test_the_drive_watchdog_disarms_an_axis_when_commands_stop(
    plant: EmulatedHardwarePlant,
) -> None:
    bus = _bus(plant)
    bus.configure_watchdog(1, 0.1)
    _run(plant, 0.3)
    assert plant.read().health[0] == Health.OK  # fed every cycle
    start_s = plant.read().time_s
    plant.advance(start_s + 0.15)  # the service stalls: no frames for 150 ms
    _run(plant, 0.1)
    state = plant.read()
    assert state.health[0] == Health.FAULT
    assert state.health_reason[0].endswith("watchdog timer expired (axis IDLE)")


def test_stop_leaves_every_axis_idle(plant: EmulatedHardwarePlant) -> None:
    _run(plant, 0.2)
    plant.deactivate()
    for node in range(1, 5):
        assert _bus(plant).axis(node).state == AxisState.IDLE


def test_zero_goal_stop_keeps_closed_loop_and_holds_zero_velocity() -> None:
    made = _plant(_data(hardware={"stop": "zero_goal", "watchdog_s": 0.1}))
    try:
        made.configure()
        made.activate()
        _run(made, 0.3)
        made.deactivate()
        made.advance(made.read().time_s + 0.5)
        for node in range(1, 5):
            axis = _bus(made).axis(node)
            assert axis.state == AxisState.CLOSED_LOOP_CONTROL
            assert axis.input_vel_turns_s == 0.0
            assert abs(axis.shaft_velocity_rad_s) < 0.01
    finally:
        made.shutdown()


@pytest.mark.parametrize("stop", ["torque_off", "zero_goal"])
def test_emergency_stop_in_every_state_leaves_the_axes_idle_or_at_zero_velocity(
    stop: str,
) -> None:
    def safe(plant: EmulatedHardwarePlant) -> None:
        for node in range(1, 5):
            axis = _bus(plant).axis(node)
            if stop == "torque_off":
                assert axis.state == AxisState.IDLE
            else:
                assert axis.input_vel_turns_s == 0.0

    check_emergency_stop(
        lambda: _plant(_data(hardware={"stop": stop, "watchdog_s": 0.1})), _run, safe
    )


def test_nan_and_wrong_mode_commands_are_sent_as_zero(plant: EmulatedHardwarePlant) -> None:
    driver = plant.buses[0]
    kind = np.array([2, 2, 1, 2], dtype=np.int8)  # slot 2 gets a position goal: wrong kind
    driver.write(kind, np.array([np.nan, 1.0, 5.0, np.inf]), plant.read().time_s)
    bus = _bus(plant)
    assert [bus.axis(n).input_vel_turns_s for n in range(1, 5)] == pytest.approx(
        [0.0, 1.0 / (2 * np.pi), 0.0, 0.0]
    )


def test_position_mode_starts_from_the_measured_position() -> None:
    clock = [0.0]
    config = BusConfig(name="can", protocol="odrive_can", interface="virtual", port="x")
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    emulated = ODriveEmulatedBus(
        config,
        [SimpleNamespace(robot=robot, device=DeviceConfig(bus="can", id=7))],
        clock=lambda: clock[0],
    )
    slots = [SlotSpec(device_id=7, mode="position", model=None, min_firmware=None, label="a")]
    driver = ODriveCanBus(emulated.bus_config, slots, settings=HardwareConfig(), port=emulated.port)

    def step(until_s: float) -> None:
        clock[0] = until_s
        emulated.advance(until_s)

    try:
        driver.open()
        axis = emulated.axis(7)
        axis.shaft_angle_rad = 1.25  # pushed by hand while IDLE
        step(0.02)
        assert driver.read(0.02).position_rad[0] == pytest.approx(1.25, abs=1e-6)
        driver.activate(0.02)
        step(0.3)
        assert driver.read(0.3).fault == ("",)
        assert axis.state == AxisState.CLOSED_LOOP_CONTROL
        assert axis.control_mode == ControlMode.POSITION_CONTROL
        assert axis.input_pos_turns * 2 * np.pi == pytest.approx(1.25, abs=1e-6)
        assert axis.shaft_angle_rad == pytest.approx(1.25, abs=1e-6)  # no jump
        for k in range(100):
            driver.write(np.array([GoalKind.POSITION], dtype=np.int8), np.array([2.0]), 0.3)
            step(0.3 + (k + 1) * 0.01)
        assert axis.shaft_angle_rad == pytest.approx(2.0, abs=0.01)
        assert driver.read(clock[0]).ok[0]
    finally:
        driver.stop()
        driver.close()
        emulated.close()


def test_a_missing_node_fails_open_naming_it() -> None:
    config = BusConfig(name="can", protocol="odrive_can", interface="virtual", port="x")
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    emulated = ODriveEmulatedBus(
        config,
        [SimpleNamespace(robot=robot, device=DeviceConfig(bus="can", id=7))],
        clock=lambda: 0.0,
    )
    slots = [
        SlotSpec(device_id=node, mode="velocity", model=None, min_firmware=None, label=f"j{node}")
        for node in (7, 9)
    ]
    driver = ODriveCanBus(emulated.bus_config, slots, settings=HardwareConfig(), port=emulated.port)
    try:
        with pytest.raises(
            DeviceMissingError, match=r"j9: no heartbeat from node 9 within 1\.05 s"
        ):
            driver.open()
    finally:
        driver.close()
        emulated.close()


def test_sim_and_emulated_odrives_drive_the_same_trajectories() -> None:
    """Tolerance: 1 cm after 10 s (≈ 4 m travelled): estimates are float32 turns and the
    emulated axes integrate in 1 ms sub-steps."""
    emulated = run_loop(_team().emulated(), 10.0)
    data = _data()
    data.pop("buses")
    data.pop("hardware")
    data["robots"] = [
        {k: v for k, v in robot.items() if k != "devices"} | {"backend": "sim"}
        for robot in data["robots"]
    ]
    simulated = run_loop(_team(data), 10.0)
    travelled_m = np.linalg.norm(simulated.position_xy_m - np.array([[1.5, 0.0]]), axis=1)
    assert np.all(travelled_m > 1.0)
    np.testing.assert_allclose(emulated.position_xy_m, simulated.position_xy_m, atol=0.01)
    np.testing.assert_allclose(emulated.yaw_rad, simulated.yaw_rad, atol=0.01)


def _socketcan_available() -> bool:
    try:
        sock = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
    except (AttributeError, OSError):
        return False
    sock.close()
    return True


@pytest.mark.skipif(not _socketcan_available(), reason="no CAN in this kernel")
def test_a_socketcan_channel_that_does_not_exist_is_a_bus_open_error() -> None:
    config = BusConfig(
        name="can", protocol="odrive_can", interface="socketcan", port="herdsman-nocan0"
    )
    slots = [SlotSpec(device_id=1, mode="velocity", model=None, min_firmware=None, label="a")]
    driver = ODriveCanBus(config, slots, settings=HardwareConfig())
    with pytest.raises(BusOpenError, match="socketcan"):
        driver.open()
    driver.close()


def test_an_interface_python_can_cannot_open_is_a_bus_open_error() -> None:
    config = BusConfig(name="can", protocol="odrive_can", interface="socketcan", port="can0")
    slots = [SlotSpec(device_id=1, mode="velocity", model=None, min_firmware=None, label="a")]
    driver = ODriveCanBus(config, slots, settings=HardwareConfig())
    if _socketcan_available():
        pytest.skip("this kernel has CAN: can0 might exist")
    with pytest.raises(BusOpenError, match="cannot open python-can interface 'socketcan'"):
        driver.open()
    driver.close()


def test_cycle_figures_count_frames_and_bus_time() -> None:
    figures = cycle_figures(6, cycles=30)
    assert figures["frames_per_cycle"] == pytest.approx(12.6)  # 6 + 6 + 6 × 10 ms / 100 ms
    assert figures["bus_time_per_cycle_s"] == pytest.approx(12.6 * 111e-6)
    assert figures["bus_load_worst"] == pytest.approx(12.6 * 135e-6 / 0.01)
    assert 0 < figures["driver_cpu_per_cycle_s"] < 0.01
