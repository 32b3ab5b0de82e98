"""The emulated ODrive axes: state machine, motor, cyclic frames in emulated time."""

from __future__ import annotations

import math
import struct
import time
from types import SimpleNamespace

import can
import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.drivers.odrive.protocol import AxisState, Command, arbitration_id, decode, encode
from herdsman.sim_backend.devices.odrive.axis import MOTOR_OVER_TEMP, AxisSettings, EmulatedAxis
from herdsman.sim_backend.devices.odrive.emulated import (
    ODriveEmulatedBus,
    frame_time_s,
    rig_heartbeat_period_s,
)


def test_closed_loop_is_refused_while_an_error_is_active_and_persistent_errors_stay() -> None:
    axis = EmulatedAxis(1, AxisSettings())
    axis.raise_error(MOTOR_OVER_TEMP, persistent=True)
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL)
    assert axis.state == AxisState.IDLE
    axis.clear_errors()
    assert axis.active_errors == MOTOR_OVER_TEMP
    axis.persistent_errors = 0
    axis.clear_errors()
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL)
    assert axis.state == AxisState.CLOSED_LOOP_CONTROL


def test_the_velocity_loop_is_a_first_order_lag_with_the_robot_time_constant() -> None:
    axis = EmulatedAxis(1, AxisSettings(velocity_time_constant_s=0.1))
    axis.set_controller_mode(2, 1)
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL)
    axis.input_vel_turns_s = 1.0
    for _ in range(100):
        axis.step(0.001)
    assert axis.shaft_velocity_rad_s == pytest.approx(2 * math.pi * (1 - math.exp(-1)), rel=1e-9)


def _emulator(**kwargs: float) -> tuple[ODriveEmulatedBus, list[float], can.BusABC]:
    clock = [0.0]
    bus = BusConfig(name="can", protocol="odrive_can", interface="socketcan", port="can0")
    devices = [
        SimpleNamespace(
            robot=SimpleNamespace(motor_time_constant_s=0.05), device=DeviceConfig(bus="can", id=n)
        )
        for n in (1, 2)
    ]
    emulated = ODriveEmulatedBus(bus, devices, clock=lambda: clock[0], **kwargs)
    return emulated, clock, emulated.port


def _drain(port: can.BusABC) -> list[can.Message]:
    frames = []
    while (message := port.recv(timeout=0.0)) is not None:
        frames.append(message)
    return frames


def test_cyclic_frames_follow_the_emulated_clock_and_rtr_requests_are_answered() -> None:
    emulated, clock, port = _emulator(heartbeat_period_s=0.05, encoder_period_s=0.01)
    try:
        assert emulated.bus_config.interface == "virtual"
        assert emulated.bus_config.port.startswith("herdsman-odrive-can-")
        boot = _drain(port)
        assert {m.arbitration_id for m in boot} == {
            arbitration_id(n, c)
            for n in (1, 2)
            for c in (Command.HEARTBEAT, Command.GET_ENCODER_ESTIMATES)
        }
        clock[0] = 0.1
        emulated.advance(0.1)
        frames = _drain(port)
        heartbeats = [m for m in frames if m.arbitration_id == arbitration_id(1, Command.HEARTBEAT)]
        estimates = [
            m
            for m in frames
            if m.arbitration_id == arbitration_id(1, Command.GET_ENCODER_ESTIMATES)
        ]
        assert len(heartbeats) == 2
        assert len(estimates) == 10
        assert decode(Command.HEARTBEAT, bytes(heartbeats[-1].data)) == (0, AxisState.IDLE, 0, 1)
        port.send(
            can.Message(
                arbitration_id=arbitration_id(2, Command.GET_ERROR),
                is_extended_id=False,
                is_remote_frame=True,
                dlc=8,
            )
        )
        reply = _drain(port)
        assert [m.arbitration_id for m in reply] == [arbitration_id(2, Command.GET_ERROR)]
        # commands are handled as they are sent; a short Set_Axis_State (4 bytes) is accepted
        port.send(
            can.Message(
                arbitration_id=arbitration_id(1, Command.SET_CONTROLLER_MODE),
                is_extended_id=False,
                data=encode(Command.SET_CONTROLLER_MODE, 2, 1),
            )
        )
        port.send(
            can.Message(
                arbitration_id=arbitration_id(1, Command.SET_INPUT_VEL),
                is_extended_id=False,
                data=encode(Command.SET_INPUT_VEL, 2.0, 0.0),
            )
        )
        port.send(
            can.Message(
                arbitration_id=arbitration_id(1, Command.SET_AXIS_STATE),
                is_extended_id=False,
                data=struct.pack("<I", 8),
            )
        )
        assert emulated.axis(1).state == AxisState.CLOSED_LOOP_CONTROL
        clock[0] = 1.0
        emulated.advance(1.0)
        assert emulated.axis(1).vel_estimate_turns_s == pytest.approx(2.0, rel=1e-3)
    finally:
        emulated.close()
        emulated.close()


def test_garbage_frames_do_not_disturb_the_axes() -> None:
    emulated, _clock, port = _emulator()
    try:
        for arbitration, data in (
            (0x7FF, b""),
            (arbitration_id(1, Command.SET_INPUT_VEL), b"\x01"),
            (arbitration_id(1, 0x1E), b"12345678"),
        ):
            port.send(can.Message(arbitration_id=arbitration, is_extended_id=False, data=data))
        port.send(
            can.Message(
                arbitration_id=arbitration_id(1, Command.SET_INPUT_VEL),
                is_extended_id=False,
                data=struct.pack("<ff", math.nan, 0.0),
            )
        )
        assert emulated.axis(1).input_vel_turns_s == 0.0
        assert emulated.axis(1).state == AxisState.IDLE
    finally:
        emulated.close()


def test_a_rebooted_axis_is_silent_then_announces_itself_idle() -> None:
    emulated, clock, port = _emulator(heartbeat_period_s=0.1)
    try:
        _drain(port)
        emulated.reboot(1)
        clock[0] = 0.04
        emulated.advance(0.04)
        assert not [m for m in _drain(port) if m.arbitration_id >> 5 == 1]
        clock[0] = 0.06
        emulated.advance(0.06)
        back = [m for m in _drain(port) if m.arbitration_id == arbitration_id(1, Command.HEARTBEAT)]
        assert len(back) == 1
    finally:
        emulated.close()


def test_frame_time_counts_the_standard_frame_and_worst_case_stuffing() -> None:
    # 8 data bytes: 47 + 64 bits and floor(97 / 4) = 24 stuff bits; a remote frame: 47 + 8.
    assert frame_time_s(8, 1_000_000) == pytest.approx(135e-6)
    assert frame_time_s(0, 500_000) == pytest.approx(55 / 500_000)
    assert frame_time_s(4, 250_000) == pytest.approx((47 + 32 + 16) / 250_000)


def test_with_wire_time_a_reply_comes_after_request_and_reply_frame_times() -> None:
    clock = [0.0]
    bus = BusConfig(
        name="can", protocol="odrive_can", interface="socketcan", port="can0", baud_rate=10_000
    )
    device = SimpleNamespace(
        robot=SimpleNamespace(motor_time_constant_s=0.05), device=DeviceConfig(bus="can", id=1)
    )
    emulated = ODriveEmulatedBus(bus, [device], clock=lambda: clock[0], wire_time=True)
    try:
        port = emulated.port
        _drain(port)
        request = can.Message(
            arbitration_id=arbitration_id(1, Command.GET_ENCODER_ESTIMATES),
            is_extended_id=False,
            is_remote_frame=True,
            dlc=8,
        )
        started = time.monotonic()
        port.send(request)
        reply = port.recv(timeout=5.0)
        elapsed_s = time.monotonic() - started
        assert reply is not None
        assert reply.arbitration_id == request.arbitration_id
        # A lower bound only: a slow host makes it later, never earlier.
        assert elapsed_s >= frame_time_s(0, 10_000) + frame_time_s(8, 10_000)
    finally:
        emulated.close()


def test_the_rig_heartbeat_rate_is_the_firmware_default_unless_the_bus_states_it() -> None:
    def rate(**keys: float) -> float:
        bus = BusConfig(
            name="can", protocol="odrive_can", interface="socketcan", port="can0", **keys
        )
        return rig_heartbeat_period_s(bus)

    # ODrive docs (CAN protocol, Heartbeat): 100 ms unless heartbeat_msg_rate_ms says so;
    # the bus's timeout is not the axes' rate.
    assert rate() == pytest.approx(0.1)
    assert rate(heartbeat_timeout_s=1.0) == pytest.approx(0.1)
    assert rate(heartbeat_period_s=0.05) == pytest.approx(0.05)
    assert rate(heartbeat_period_s=0.01, heartbeat_timeout_s=0.04) == pytest.approx(0.01)
    assert AxisSettings().heartbeat_period_s == pytest.approx(0.1)
    assert AxisSettings().encoder_period_s == pytest.approx(0.01)


def test_configured_can_rates_apply_at_once_and_zero_turns_a_message_off() -> None:
    emulated, clock, port = _emulator(heartbeat_period_s=0.1)
    try:
        emulated.configure_can_rates(1, heartbeat_period_s=0.02, encoder_period_s=0.0)
        _drain(port)
        clock[0] = 0.1
        emulated.advance(0.1)
        ids = [m.arbitration_id for m in _drain(port)]
        assert ids.count(arbitration_id(1, Command.HEARTBEAT)) == 5
        assert ids.count(arbitration_id(1, Command.GET_ENCODER_ESTIMATES)) == 0
        assert ids.count(arbitration_id(2, Command.HEARTBEAT)) == 1
    finally:
        emulated.close()


def test_save_configuration_keeps_the_limits_over_a_reboot_and_a_plain_reboot_does_not() -> None:
    axis = EmulatedAxis(1, AxisSettings())
    axis.velocity_limit_turns_s = 3.0
    axis.reboot()
    assert axis.velocity_limit_turns_s == pytest.approx(AxisSettings().velocity_limit_turns_s)
    axis.velocity_limit_turns_s = 3.0
    axis.save_configuration()
    assert axis.silent
    axis.step(1.0)
    assert axis.velocity_limit_turns_s == pytest.approx(3.0)
    axis.erase_configuration()
    axis.step(1.0)
    assert not axis.calibrated
    assert axis.velocity_limit_turns_s == pytest.approx(AxisSettings().velocity_limit_turns_s)


def test_dfu_mode_silences_the_node_until_it_is_power_cycled() -> None:
    emulated, clock, port = _emulator()
    try:
        port.send(
            can.Message(
                arbitration_id=arbitration_id(1, Command.ENTER_DFU_MODE), is_extended_id=False
            )
        )
        _drain(port)
        clock[0] = 0.5
        emulated.advance(0.5)
        assert not [m for m in _drain(port) if m.arbitration_id >> 5 == 1]
        emulated.reboot(1)
        clock[0] = 1.0
        emulated.advance(1.0)
        assert [m for m in _drain(port) if m.arbitration_id == arbitration_id(1, Command.HEARTBEAT)]
    finally:
        emulated.close()
