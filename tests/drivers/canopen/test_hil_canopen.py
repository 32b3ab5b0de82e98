"""The hardware plant and the CANopen driver against emulated CiA 402 drives: faults, HIL.

Everything goes through python-can's virtual bus and canopen (NMT, SDO, PDO, SYNC,
heartbeat, EMCY frames) to emulated drives; their emulated motors are what moves.
"""

from __future__ import annotations

import socket
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from herdsman.config import shipped_teams, team_from_dict
from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import CommandMode, Health, JointCommands
from herdsman.drivers.canopen.bus import CanOpenBus
from herdsman.drivers.canopen.objects import DriveState, Obj
from herdsman.drivers.errors import BusOpenError, DeviceFaultError, DeviceMissingError, DriverError
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.service.assembly import Team, assemble
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.hil import check_emergency_stop, drive, forward, run_loop

TEAM_FILE = shipped_teams()["canopen_pair"]
WHEEL_RAD_S = 4.0
PERIOD_S = 0.01


def team_data(**changes: Any) -> dict[str, Any]:
    data = tomllib.loads(Path(TEAM_FILE).read_text())
    data.update(changes)
    return data


def emulated_team(data: dict[str, Any] | None = None) -> Team:
    config = team_from_dict(data if data is not None else team_data(), source_path=TEAM_FILE)
    return assemble(config).emulated()


def _plant(data: dict[str, Any] | None = None) -> EmulatedHardwarePlant:
    made = emulated_team(data).create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    return made


@pytest.fixture
def plant() -> Iterator[EmulatedHardwarePlant]:
    made = _plant()
    made.configure()
    made.activate()
    yield made
    made.shutdown()


def _emulator(plant: EmulatedHardwarePlant) -> CanOpenEmulatedBus:
    bus = plant.emulated_buses["can"]
    assert isinstance(bus, CanOpenEmulatedBus)
    return bus


def _go(plant: EmulatedHardwarePlant, seconds: float) -> list[Any]:
    return drive(plant, seconds, lambda _s: forward(plant, WHEEL_RAD_S), period_s=PERIOD_S)


def _state(plant: EmulatedHardwarePlant, node_id: int) -> DriveState:
    return _emulator(plant).node(node_id).drive.state


def test_every_drive_is_booted_mapped_and_enabled(plant: EmulatedHardwarePlant) -> None:
    emulator = _emulator(plant)
    for node_id in range(1, 5):
        emulated = emulator.node(node_id)
        assert emulated.drive.state is DriveState.OPERATION_ENABLED
        assert emulated.drive.mode == 3  # profile velocity
        assert emulated.node.nmt.state == "OPERATIONAL"
        store = emulated.node.data_store
        assert int.from_bytes(store[Obj.PRODUCER_HEARTBEAT_TIME][0], "little") == 33
        assert int.from_bytes(store[Obj.TPDO1_MAPPING][1], "little") == 0x60410010
        assert int.from_bytes(store[Obj.TPDO1_MAPPING + 1][2], "little") == 0x60770010
        assert int.from_bytes(store[Obj.RPDO1_MAPPING][2], "little") == 0x60FF0020
        assert int.from_bytes(store[Obj.RPDO1_COMMUNICATION][5], "little") == 100  # watchdog
    bus = plant.buses[0]
    assert isinstance(bus, CanOpenBus)
    assert [info.product_code for info in bus.drives] == [0x4020] * 4


def test_wheels_turn_and_mirrored_drives_turn_the_other_way(plant: EmulatedHardwarePlant) -> None:
    states = _go(plant, 1.0)
    end = states[-1]
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.01)
    emulator = _emulator(plant)
    assert emulator.node(1).drive.velocity_rad_s == pytest.approx(10 * WHEEL_RAD_S, rel=0.01)
    assert emulator.node(2).drive.velocity_rad_s == pytest.approx(-10 * WHEEL_RAD_S, rel=0.01)
    assert np.all(end.health == Health.OK)


def test_a_silent_drive_isolates_its_robot_and_rearm_restores_it_from_the_measured_state(
    plant: EmulatedHardwarePlant,
) -> None:
    _go(plant, 0.3)
    emulator = _emulator(plant)
    emulator.faults.silent.add(3)  # cart-2's left wheel
    states = _go(plant, 0.1)
    assert states[1].health[1] == Health.STALE
    end = states[-1]
    assert end.health[1] == Health.FAULT
    assert end.health_reason[1] == (
        "robot 'cart-2' joint 'wheel_left' (can id 3): no reply for 3 cycles"
    )
    assert end.health[0] == Health.OK
    assert _state(plant, 4) is DriveState.READY_TO_SWITCH_ON  # its other wheel: shutdown
    joint = plant.spec.joint_indices("wheel_left")[1]
    assert all(s.joint_position[joint] == end.joint_position[joint] for s in states[2:])
    with pytest.raises(DeviceMissingError, match=r"id 3"):
        plant.clear_fault(1)
    emulator.faults.clear()
    pose = plant.read().position_xy_m[1].copy()
    plant.clear_fault(1)
    resumed = _go(plant, 0.5)
    assert resumed[0].health[1] == Health.OK
    np.testing.assert_allclose(resumed[0].position_xy_m[1], pose, atol=0.05)
    assert resumed[-1].joint_velocity[joint] == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_lost_heartbeats_fault_the_drive_within_the_heartbeat_timeout(
    plant: EmulatedHardwarePlant,
) -> None:
    _go(plant, 0.2)
    _emulator(plant).faults.no_heartbeat.add(2)
    states = _go(plant, 0.3)
    faulted = [k for k, s in enumerate(states) if s.health[0] == Health.FAULT]
    assert faulted, "lost heartbeats were never noticed"
    # heartbeats every 33 ms, timeout 0.1 s: noticed 0.1-0.15 s after the last one
    assert faulted[0] * PERIOD_S <= 0.15
    reason = states[-1].health_reason[0]
    assert reason.startswith("robot 'cart-1' joint 'wheel_right' (can id 2): no heartbeat for 0.1")
    assert reason.endswith(" s")
    assert states[-1].health[1] == Health.OK
    _emulator(plant).faults.clear()
    plant.clear_fault(0)
    assert np.all(_go(plant, 0.3)[-1].health == Health.OK)


def test_an_emcy_faults_with_its_code_and_meaning_and_a_persistent_fault_refuses_rearm(
    plant: EmulatedHardwarePlant,
) -> None:
    _go(plant, 0.2)
    emulator = _emulator(plant)
    emulator.emcy(4, 0x2310, register=0x03, persistent=True)
    states = _go(plant, 0.1)
    assert states[0].health[1] == Health.FAULT
    assert states[0].health_reason[1] == (
        "robot 'cart-2' joint 'wheel_right' (can id 4): EMCY 0x2310 (continuous over-current "
        "(output side)), error register 0x03"
    )
    assert _state(plant, 3) is DriveState.READY_TO_SWITCH_ON
    with pytest.raises(DeviceFaultError, match="still in FAULT after fault reset"):
        plant.clear_fault(1)
    assert plant.read().health[1] == Health.FAULT
    emulator.clear_faults()
    plant.clear_fault(1)
    assert _state(plant, 4) is DriveState.OPERATION_ENABLED
    end = _go(plant, 0.5)[-1]
    assert np.all(end.health == Health.OK)
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.02)


def test_a_restarted_drive_is_faulted_and_rearm_reconfigures_it(
    plant: EmulatedHardwarePlant,
) -> None:
    _go(plant, 0.2)
    emulator = _emulator(plant)
    emulator.restart(1)
    assert emulator.node(1).node.nmt.state == "PRE-OPERATIONAL"
    states = _go(plant, 0.1)
    assert states[0].health[0] == Health.FAULT
    assert "drive restarted (boot-up message)" in states[0].health_reason[0]
    assert states[-1].health[1] == Health.OK
    plant.clear_fault(0)
    emulated = emulator.node(1)
    assert emulated.node.nmt.state == "OPERATIONAL"
    assert emulated.drive.state is DriveState.OPERATION_ENABLED
    assert int.from_bytes(emulated.node.data_store[Obj.TPDO1_MAPPING][0], "little") == 2
    end = _go(plant, 0.5)[-1]
    assert np.all(end.health == Health.OK)
    assert end.joint_velocity[0] == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_bus_errors_and_garbage_frames_never_become_values(plant: EmulatedHardwarePlant) -> None:
    emulator = _emulator(plant)
    emulator.faults.drop_probability = 0.02
    emulator.faults.corrupt_probability = 0.02
    states = []
    for _ in range(20):
        emulator.send_garbage(20)
        states.extend(_go(plant, 0.05))
    assert any(np.any(s.health == Health.STALE) for s in states), "faults never seen"
    left = plant.spec.joint_indices("wheel_left")
    positions = np.array([s.joint_position[left] for s in states])
    steps = np.diff(positions, axis=0)
    assert np.all(steps >= -1e-9)  # forward only: a made-up value would step back
    assert np.all(steps < WHEEL_RAD_S * PERIOD_S * 10)
    assert all(np.all(np.isfinite(s.joint_velocity)) for s in states)
    bus = plant.buses[0]
    assert isinstance(bus, CanOpenBus)
    assert bus.bad_frames > 0


def test_torque_off_stop_is_shutdown(plant: EmulatedHardwarePlant) -> None:
    _go(plant, 0.3)
    plant.deactivate()
    for node_id in range(1, 5):
        assert _state(plant, node_id) is DriveState.READY_TO_SWITCH_ON
    plant.activate()  # from rest: the drives enable again with zero targets
    assert _state(plant, 1) is DriveState.OPERATION_ENABLED
    assert _emulator(plant).node(1).drive.target_velocity_units == 0


def test_zero_goal_stop_is_quick_stop_holding_zero_velocity() -> None:
    with _plant(team_data(hardware={"watchdog_s": 0.1, "stop": "zero_goal"})) as plant:
        plant.configure()
        plant.activate()
        _go(plant, 0.3)
        plant.deactivate()
        plant.advance(plant.read().time_s + 0.6)  # 12 motor time constants
        for node_id in range(1, 5):
            drive_model = _emulator(plant).node(node_id).drive
            assert drive_model.state is DriveState.QUICK_STOP_ACTIVE
            assert abs(drive_model.velocity_rad_s) < 0.01


@pytest.mark.parametrize(
    ("stop", "stopped"),
    [("torque_off", DriveState.READY_TO_SWITCH_ON), ("zero_goal", DriveState.QUICK_STOP_ACTIVE)],
)
def test_emergency_stop_in_every_state_is_shutdown_or_quick_stop(
    stop: str, stopped: DriveState
) -> None:
    def safe(plant: EmulatedHardwarePlant) -> None:
        for node_id in range(1, 5):
            assert _state(plant, node_id) is stopped

    check_emergency_stop(
        lambda: _plant(team_data(hardware={"watchdog_s": 0.1, "stop": stop})), _go, safe
    )


def test_nan_and_out_of_limit_commands_are_never_written(plant: EmulatedHardwarePlant) -> None:
    n = plant.spec.n_joints
    value = np.array([np.nan, np.inf, 1e6, -1e6])
    sent = plant.write(
        JointCommands(mode=np.full(n, CommandMode.VELOCITY, dtype=np.int8), value=value)
    )
    assert np.all(np.isfinite(sent.value))
    plant.advance(plant.read().time_s + PERIOD_S)
    targets = [_emulator(plant).node(k).drive.target_velocity_units for k in range(1, 5)]
    assert targets[:2] == [0, 0]
    assert max(abs(t) for t in targets) <= 3276800  # 0x607F max profile velocity


def test_a_stalled_loop_trips_the_rpdo_deadline_and_the_next_rpdo_reenables(
    plant: EmulatedHardwarePlant,
) -> None:
    _go(plant, 0.3)
    plant.advance(plant.read().time_s + 0.5)  # no commands for 0.5 s; watchdog 0.1 s
    for node_id in range(1, 5):
        assert _state(plant, node_id) is DriveState.QUICK_STOP_ACTIVE
        assert _emulator(plant).node(node_id).rpdo_deadline_trips == 1
    end = _go(plant, 0.5)[-1]
    bus = plant.buses[0]
    assert isinstance(bus, CanOpenBus)
    assert bus.watchdog_rearms == 1
    assert np.all(end.health == Health.OK)
    np.testing.assert_allclose(end.joint_velocity, WHEEL_RAD_S, rtol=0.02)


def test_a_missing_drive_is_named_when_the_bus_opens() -> None:
    plant = _plant()
    try:
        _emulator(plant).faults.silent.add(2)
        # the plant reports every bus's problems in one DriverError
        expected = r"wheel_right' \(can id 2\): no SDO reply.*no boot-up"
        with pytest.raises(DriverError, match=expected):
            plant.configure()
    finally:
        plant.shutdown()
        _emulator(plant).close()


def test_a_drive_that_is_not_what_the_eds_says_is_refused() -> None:
    plant = _plant()
    try:
        # another product: its read-only product code 0x1018:2 differs from the EDS's
        _emulator(plant).node(3).node.object_dictionary[Obj.IDENTITY][2].default = 0x1234
        with pytest.raises(DriverError, match=r"can id 3.*product code 0x00001234"):
            plant.configure()
    finally:
        plant.shutdown()
        _emulator(plant).close()


def test_the_interface_and_channel_come_from_the_file_never_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-the-environment")
    slots = [SlotSpec(device_id=1, mode="velocity", model=None, min_firmware=None, label="x")]
    config = BusConfig(name="can", protocol="canopen", interface="no-such-interface", port="can7")
    bus = CanOpenBus(config, slots, settings=HardwareConfig())
    with pytest.raises(BusOpenError, match="'can7' on interface 'no-such-interface'"):
        bus.open()
    bus.close()


def _socketcan_available() -> bool:
    try:
        probe = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    probe.close()
    return True


@pytest.mark.skipif(not _socketcan_available(), reason="no CAN in this kernel")
def test_on_socketcan_a_bus_without_drives_reports_them_missing() -> None:
    try:
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
    except (OSError, can.CanError):
        pytest.skip("no vcan0 interface (ip link add vcan0 type vcan)")
    slots = [SlotSpec(device_id=9, mode="velocity", model=None, min_firmware=None, label="n9")]
    config = BusConfig(name="can", protocol="canopen", interface="socketcan", port="vcan0")
    bus = CanOpenBus(config, slots, settings=HardwareConfig())
    try:
        with pytest.raises(DeviceMissingError, match="n9"):
            bus.open()
    finally:
        bus.close()


def test_sim_and_emulated_drives_drive_the_same_trajectories() -> None:
    """Tolerance: 1 cm after 10 s — drive units quantise velocity to 2π/65536 rad/s and
    positions to 2π/65536 rad at the motor; the reduced-order plant does not."""
    data = team_data()
    emulated = run_loop(emulated_team(data), 10.0)
    twin = dict(data)
    twin.pop("buses")
    twin.pop("hardware")
    twin["robots"] = [
        {k: v for k, v in robot.items() if k != "devices"} | {"backend": "sim"}
        for robot in data["robots"]
    ]
    simulated = run_loop(assemble(team_from_dict(twin, source_path=TEAM_FILE)), 10.0)
    assert np.all(np.linalg.norm(simulated.velocity_xy_m_s, axis=1) > 0.1)
    np.testing.assert_allclose(emulated.position_xy_m, simulated.position_xy_m, atol=0.01)
    np.testing.assert_allclose(emulated.yaw_rad, simulated.yaw_rad, atol=0.01)
