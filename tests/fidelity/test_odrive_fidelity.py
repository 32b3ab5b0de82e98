"""The emulated ODrive axes checked against the ODrive CAN Simple documentation.

Every test drives the emulator only through raw python-can frames on its virtual channel,
from an endpoint of python-can's own (the independent client): no herdsman codec is used
to build or read a frame. Sections cited are those of the ODrive documentation, "CAN
Protocol" (firmware 0.6.x).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from types import SimpleNamespace

import can
import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus

HEARTBEAT, ESTOP, GET_ERROR, SET_AXIS_STATE = 0x01, 0x02, 0x03, 0x07
GET_ENCODER_ESTIMATES, SET_CONTROLLER_MODE, SET_INPUT_POS, SET_INPUT_VEL = 0x09, 0x0B, 0x0C, 0x0D
SET_INPUT_TORQUE, SET_LIMITS, SET_TRAJ_VEL_LIMIT, SET_TRAJ_ACCEL_LIMITS = 0x0E, 0x0F, 0x11, 0x12
GET_IQ, GET_TEMPERATURE, REBOOT, GET_BUS_VOLTAGE_CURRENT = 0x14, 0x15, 0x16, 0x17
CLEAR_ERRORS, GET_TORQUES = 0x18, 0x1C
IDLE, FULL_CALIBRATION_SEQUENCE, CLOSED_LOOP_CONTROL = 1, 3, 8
TORQUE_CONTROL, VELOCITY_CONTROL, POSITION_CONTROL = 1, 2, 3
PASSTHROUGH, VEL_RAMP, TRAP_TRAJ = 1, 2, 5
SUCCESS, BUSY, NOT_CALIBRATED = 0, 1, 14
ESTOP_REQUESTED = 0x0200_0000
NODE = 3
TORQUE_CONSTANT_N_M_PER_A = 0.083  # the emulated axis's motor.config.torque_constant


class Client:
    """A raw python-can endpoint on the emulator's channel, and the emulated clock."""

    def __init__(self, emulated: ODriveEmulatedBus, clock: list[float]) -> None:
        self.emulated = emulated
        self.clock = clock
        self.bus = can.Bus(interface="virtual", channel=emulated.bus_config.port)

    def send(self, command: int, data: bytes = b"", *, rtr: bool = False, dlc: int = 0) -> None:
        """One frame to the node, handled at once (a zero-length advance)."""
        self.bus.send(
            can.Message(
                arbitration_id=NODE << 5 | command,
                is_extended_id=False,
                is_remote_frame=rtr,
                dlc=dlc if rtr else len(data),
                data=None if rtr else data,
            )
        )
        self.emulated.advance(self.clock[0])

    def run(self, seconds: float) -> list[can.Message]:
        """Let emulated time pass; the frames seen meanwhile."""
        self.clock[0] += seconds
        self.emulated.advance(self.clock[0])
        return self.drain()

    def drain(self) -> list[can.Message]:
        """Every frame waiting at the endpoint."""
        frames = []
        while (message := self.bus.recv(timeout=0.0)) is not None:
            frames.append(message)
        return frames

    def request(self, command: int, *, rtr: bool = True) -> can.Message | None:
        """A Get_* request (remote frame, or empty data frame); the answer, if any."""
        self.drain()
        self.send(command, rtr=rtr, dlc=8)
        answers = [m for m in self.drain() if m.arbitration_id == NODE << 5 | command]
        return answers[-1] if answers else None

    def heartbeat(self) -> tuple[int, int, int, int]:
        """The next heartbeat: error, state, procedure result, trajectory done."""
        frames = [m for m in self.run(0.1) if m.arbitration_id == NODE << 5 | HEARTBEAT]
        assert frames, "no heartbeat within 100 ms"
        data = bytes(frames[-1].data)
        error, state, result = struct.unpack_from("<IBB", data)
        return error, state, result, data[6] & 1

    def arm_velocity(self) -> None:
        """Velocity control, passthrough, closed loop."""
        self.send(SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY_CONTROL, PASSTHROUGH))
        self.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))


@pytest.fixture
def client() -> Iterator[Client]:
    clock = [0.0]
    bus = BusConfig(
        name="can",
        protocol="odrive_can",
        interface="socketcan",
        port="can0",
        heartbeat_timeout_s=1.0,  # no faster rate asked of the rig: firmware defaults
    )
    device = SimpleNamespace(
        robot=SimpleNamespace(motor_time_constant_s=0.05), device=DeviceConfig(bus="can", id=NODE)
    )
    emulated = ODriveEmulatedBus(bus, [device], clock=lambda: clock[0])
    rig = Client(emulated, clock)
    try:
        yield rig
    finally:
        rig.bus.shutdown()
        emulated.close()


def test_ids_are_node_shifted_by_five_or_command_and_frames_are_standard(client: Client) -> None:
    """ "Frame format": 11-bit id = node_id << 5 | cmd_id; the heartbeat has DLC 8."""
    frames = client.run(0.1)
    assert frames
    assert {m.arbitration_id >> 5 for m in frames} == {NODE}
    assert {m.arbitration_id & 0x1F for m in frames} == {HEARTBEAT, GET_ENCODER_ESTIMATES}
    assert not any(m.is_extended_id for m in frames)
    assert all(m.dlc == 8 for m in frames)


def test_cyclic_rates_are_the_firmware_defaults(client: Client) -> None:
    """ "Cyclic Messages": heartbeat_msg_rate_ms 100, encoder_msg_rate_ms 10 by default."""
    client.drain()
    frames = client.run(1.0)
    ids = [m.arbitration_id & 0x1F for m in frames]
    assert ids.count(HEARTBEAT) == 10
    assert ids.count(GET_ENCODER_ESTIMATES) == 100


def test_heartbeat_layout_of_an_idle_axis(client: Client) -> None:
    """ "Heartbeat" 0x001: Axis_Error u32, Axis_State u8, Procedure_Result u8, bit 48."""
    assert client.heartbeat() == (0, IDLE, SUCCESS, 1)


def test_encoder_estimates_are_float32_turns_and_turns_per_second(client: Client) -> None:
    """ "Get_Encoder_Estimates" 0x009: Pos_Estimate, Vel_Estimate, float32 little-endian."""
    client.arm_velocity()
    client.send(SET_INPUT_VEL, struct.pack("<ff", 1.5, 0.0))
    client.run(1.0)
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert reply.dlc == 8
    position_turns, velocity_turns_s = struct.unpack("<ff", bytes(reply.data))
    assert velocity_turns_s == pytest.approx(1.5, rel=1e-3)
    assert 1.0 < position_turns < 1.5  # one second at up to 1.5 turn/s after a 50 ms lag


@pytest.mark.parametrize("command", [GET_ERROR, GET_IQ, GET_TEMPERATURE, GET_TORQUES])
def test_a_request_is_a_remote_frame_or_a_data_frame_without_payload(
    client: Client, command: int
) -> None:
    """ "Frame format": Get_* messages answer an RTR frame or a zero-length data frame."""
    assert client.request(command, rtr=True) is not None
    assert client.request(command, rtr=False) is not None


def test_unknown_command_ids_are_ignored(client: Client) -> None:
    """ "Messages": ids not in the table (0x08, 0x0A, 0x10, 0x1E) get no answer or effect."""
    client.drain()
    for command in (0x08, 0x0A, 0x10, 0x1E):
        client.send(command, rtr=True, dlc=8)
        client.send(command, struct.pack("<I", CLOSED_LOOP_CONTROL))
    assert not [m for m in client.drain() if m.arbitration_id & 0x1F != HEARTBEAT]
    assert client.heartbeat()[1] == IDLE


def test_a_command_shorter_than_its_fields_is_ignored(client: Client) -> None:
    """ "Set_Input_Vel" 0x00D: Input_Vel needs bytes 0-3; a 2-byte frame sets nothing."""
    client.arm_velocity()
    client.send(SET_INPUT_VEL, struct.pack("<f", 2.0)[:2])
    client.run(0.5)
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert struct.unpack("<ff", bytes(reply.data))[1] == pytest.approx(0.0, abs=1e-6)


def test_estop_disarms_with_estop_requested_and_clear_errors_clears_it(client: Client) -> None:
    """ "Estop" 0x002 and "Clear_Errors" 0x018 (Identify byte), "Get_Error" 0x003."""
    client.arm_velocity()
    assert client.heartbeat()[1] == CLOSED_LOOP_CONTROL
    client.send(ESTOP)
    error, state, _result, _done = client.heartbeat()
    assert error & ESTOP_REQUESTED
    assert state == IDLE
    reply = client.request(GET_ERROR)
    assert reply is not None
    assert struct.unpack("<II", bytes(reply.data)) == (ESTOP_REQUESTED, ESTOP_REQUESTED)
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    assert client.heartbeat()[1] == IDLE  # refused while the error is active
    client.send(CLEAR_ERRORS, b"\x00")
    assert client.heartbeat()[0] == 0
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    assert client.heartbeat()[1] == CLOSED_LOOP_CONTROL


def test_closed_loop_needs_calibration_after_erase_configuration(client: Client) -> None:
    """ "Set_Axis_State" 0x007, "Reboot" 0x016 Action 2 (erase_configuration)."""
    client.send(REBOOT, b"\x02")
    client.run(0.2)
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    _error, state, result, _done = client.heartbeat()
    assert (state, result) == (IDLE, NOT_CALIBRATED)
    client.send(SET_AXIS_STATE, struct.pack("<I", FULL_CALIBRATION_SEQUENCE))
    assert client.heartbeat()[1:3] == (FULL_CALIBRATION_SEQUENCE, BUSY)
    client.run(1.0)
    assert client.heartbeat()[1:3] == (IDLE, SUCCESS)
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    assert client.heartbeat()[1] == CLOSED_LOOP_CONTROL


def test_set_limits_caps_the_motor_speed(client: Client) -> None:
    """ "Set_Limits" 0x00F: Velocity_Limit (turn/s) and Current_Limit (A), float32."""
    client.send(SET_LIMITS, struct.pack("<ff", 2.0, 10.0))
    client.arm_velocity()
    client.send(SET_INPUT_VEL, struct.pack("<ff", 10.0, 0.0))
    client.run(1.0)
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert struct.unpack("<ff", bytes(reply.data))[1] == pytest.approx(2.0, rel=1e-3)


def test_vel_ramp_follows_the_velocity_input_at_the_ramp_rate(client: Client) -> None:
    """ "Set_Controller_Mode" 0x00B with input mode VEL_RAMP (vel_ramp_rate 1 turn/s²)."""
    client.send(SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY_CONTROL, VEL_RAMP))
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    client.send(SET_INPUT_VEL, struct.pack("<ff", 5.0, 0.0))
    client.run(1.0)
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert 0.8 < struct.unpack("<ff", bytes(reply.data))[1] <= 1.0


def test_set_input_vel_torque_feed_forward_shows_in_the_torque_target(client: Client) -> None:
    """ "Set_Input_Vel" 0x00D bytes 4-7 Input_Torque_FF; "Get_Torques" 0x01C Torque_Target."""
    client.arm_velocity()
    client.send(SET_INPUT_VEL, struct.pack("<ff", 0.0, 0.2))
    client.run(0.2)
    reply = client.request(GET_TORQUES)
    assert reply is not None
    assert struct.unpack("<ff", bytes(reply.data))[0] == pytest.approx(0.2, rel=1e-4)


def test_torque_control_reports_target_torque_and_iq(client: Client) -> None:
    """ "Set_Input_Torque" 0x00E, "Get_Torques" 0x01C, "Get_Iq" 0x014 (setpoint, measured)."""
    client.send(SET_CONTROLLER_MODE, struct.pack("<II", TORQUE_CONTROL, PASSTHROUGH))
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    client.send(SET_INPUT_TORQUE, struct.pack("<f", 0.1))
    client.run(0.05)
    torques = client.request(GET_TORQUES)
    iq = client.request(GET_IQ)
    assert torques is not None
    assert iq is not None
    target, estimate = struct.unpack("<ff", bytes(torques.data))
    assert target == pytest.approx(0.1, rel=1e-5)
    assert estimate == pytest.approx(0.1, rel=1e-5)
    setpoint_a, measured_a = struct.unpack("<ff", bytes(iq.data))
    assert setpoint_a == pytest.approx(0.1 / TORQUE_CONSTANT_N_M_PER_A, rel=1e-5)
    assert measured_a == pytest.approx(setpoint_a, rel=1e-5)


def test_trap_traj_moves_within_its_limits_and_flags_the_end(client: Client) -> None:
    """ "Set_Traj_Vel_Limit" 0x011, "Set_Traj_Accel_Limits" 0x012, TRAP_TRAJ, heartbeat bit 48."""
    client.send(SET_CONTROLLER_MODE, struct.pack("<II", POSITION_CONTROL, TRAP_TRAJ))
    client.send(SET_TRAJ_VEL_LIMIT, struct.pack("<f", 1.0))
    client.send(SET_TRAJ_ACCEL_LIMITS, struct.pack("<ff", 2.0, 2.0))
    client.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP_CONTROL))
    client.send(SET_INPUT_POS, struct.pack("<fhh", 2.0, 0, 0))
    assert client.heartbeat()[3] == 0  # under way
    speeds = []
    for _ in range(30):
        estimates = [
            m for m in client.run(0.1) if m.arbitration_id == NODE << 5 | GET_ENCODER_ESTIMATES
        ]
        speeds += [struct.unpack("<ff", bytes(m.data))[1] for m in estimates]
    assert max(speeds) == pytest.approx(1.0, abs=0.1)  # the shaft lags the setpoint a little
    assert client.heartbeat()[3] == 1
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert struct.unpack("<ff", bytes(reply.data))[0] == pytest.approx(2.0, abs=1e-3)


def test_bus_voltage_and_temperature_answer_with_finite_float32(client: Client) -> None:
    """ "Get_Bus_Voltage_Current" 0x017 and "Get_Temperature" 0x015, two float32 each."""
    voltage = client.request(GET_BUS_VOLTAGE_CURRENT)
    temperature = client.request(GET_TEMPERATURE)
    assert voltage is not None
    assert temperature is not None
    bus_voltage_v, bus_current_a = struct.unpack("<ff", bytes(voltage.data))
    assert bus_voltage_v > 0
    assert bus_current_a == pytest.approx(0.0, abs=1e-6)
    fet_c, motor_c = struct.unpack("<ff", bytes(temperature.data))
    assert 0 < fet_c < 100
    assert 0 < motor_c < 100


def test_reboot_is_silent_then_idle_with_the_encoder_restarted(client: Client) -> None:
    """ "Reboot" 0x016 Action 0: the node restarts, IDLE, incremental count at 0."""
    client.arm_velocity()
    client.send(SET_INPUT_VEL, struct.pack("<ff", 1.0, 0.0))
    client.run(0.5)
    client.send(SET_INPUT_VEL, struct.pack("<ff", 0.0, 0.0))
    client.run(0.5)
    client.send(REBOOT, b"\x00")
    assert not client.run(0.02)
    assert client.heartbeat()[:2] == (0, IDLE)
    reply = client.request(GET_ENCODER_ESTIMATES)
    assert reply is not None
    assert abs(struct.unpack("<ff", bytes(reply.data))[0]) < 0.05
