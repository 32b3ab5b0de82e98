"""ODrive axes speaking CAN Simple on python-can's virtual bus, written from the ODrive docs.

Source: ODrive documentation "CAN Protocol" (docs.odriverobotics.com/v/latest/manual/
can-protocol.html, firmware 0.6.x, and the published DBC files odrive-cansimple-0.6.10 and
-0.5.6): 11-bit ids ``node << 5 | cmd``, little-endian, float32; ``Get_*`` messages answered
to a remote frame with the same id. Messages served here:

* 0x000 Get_Version (0.6.x only; 0.5.x has no such message): eight uint8, protocol version
  (always 2), hardware major / minor / variant, firmware major / minor / revision /
  unreleased;
* 0x001 Heartbeat, cyclic: Axis_Error uint32, Axis_State uint8, then (0.6.x)
  Procedure_Result uint8 and Trajectory_Done_Flag bit 48, or (0.5.x) the motor / encoder /
  controller error flags;
* 0x002 Estop; 0x003 Get_Error (0.6.x: Active_Errors, Disarm_Reason, uint32 each);
  0x007 Set_Axis_State; 0x009 Get_Encoder_Estimates (cyclic and on request: Pos_Estimate
  turns, Vel_Estimate turns/s, float32); 0x00B Set_Controller_Mode; 0x00C Set_Input_Pos;
  0x00D Set_Input_Vel; 0x018 Clear_Errors.

Error bits: 0.6.x ``ODrive.Error`` WATCHDOG_TIMER_EXPIRED 0x01000000, ESTOP_REQUESTED
0x02000000; 0.5.x ``Axis.Error`` WATCHDOG_TIMER_EXPIRED 0x800, ESTOP_REQUESTED 0x4000. The
axis watchdog (``config.watchdog_timeout`` with ``enable_watchdog``): in closed loop, when
no CAN message addressed to the axis arrives for that long, it disarms (IDLE) with the
watchdog error. Closed loop is refused while an error is active (0.6.x: procedure result
DISARMED).

Motor: the velocity follows its setpoint with a first-order lag of ``time_constant_s``;
position control commands ``error / (2 τ)``. Time is the caller's: cyclic frames and the
watchdog run in :meth:`ODriveDoubleBus.advance`; requests are answered as they come (a
thread polls the double's endpoint).
"""

from __future__ import annotations

import itertools
import math
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Final

import can
from can.interfaces.virtual import VirtualBus

__all__ = ["AxisDouble", "ODriveDoubleBus"]

GET_VERSION, HEARTBEAT, ESTOP, GET_ERROR = 0x000, 0x001, 0x002, 0x003
SET_AXIS_STATE, GET_ENCODER_ESTIMATES, SET_CONTROLLER_MODE = 0x007, 0x009, 0x00B
SET_INPUT_POS, SET_INPUT_VEL, CLEAR_ERRORS = 0x00C, 0x00D, 0x018
IDLE, CLOSED_LOOP = 1, 8
VELOCITY_CONTROL, POSITION_CONTROL = 2, 3
DISARMED = 3
WATCHDOG_BIT: Final = {6: 0x0100_0000, 5: 0x0000_0800}
ESTOP_BIT: Final = {6: 0x0200_0000, 5: 0x0000_4000}
_SUBSTEP_S: Final = 0.001
_POLL_S: Final = 0.002
_channels = itertools.count()


@dataclass
class AxisDouble:
    """One axis: its state, errors, setpoints and motor.

    Attributes:
        node_id: CAN node id.
        firmware: (major, minor, revision).
        state: Axis_State.
        errors: Active error bits.
        silent: Sends and hears nothing (cable off).
        watchdog_timeout_s: ``config.watchdog_timeout`` (0 = off).
    """

    node_id: int
    firmware: tuple[int, int, int] = (0, 6, 11)
    time_constant_s: float = 0.05
    state: int = IDLE
    errors: int = 0
    disarm_reason: int = 0
    procedure_result: int = 0
    control_mode: int = POSITION_CONTROL
    input_vel_turns_s: float = 0.0
    input_pos_turns: float = 0.0
    position_turns: float = 0.0
    velocity_turns_s: float = 0.0
    watchdog_timeout_s: float = 0.0
    fed_s: float = 0.0
    silent: bool = False
    encoder_offset_turns: float = 0.0
    states_requested: list[int] = field(default_factory=list)

    @property
    def series(self) -> int:
        """Firmware minor series: 6 for 0.6.x, 5 for 0.5.x."""
        return self.firmware[1]

    def raise_error(self, bits: int) -> None:
        """An error: active, and the axis disarms."""
        self.errors |= bits
        if self.state != IDLE:
            self.disarm_reason = bits
            self.procedure_result = DISARMED
        self.state = IDLE

    def reboot(self) -> None:
        """A reboot: IDLE, no errors, position control, the encoder counts from 0 again."""
        self.state = IDLE
        self.errors = 0
        self.control_mode = POSITION_CONTROL
        self.input_vel_turns_s = 0.0
        self.encoder_offset_turns = self.position_turns

    def step(self, now_s: float, dt_s: float) -> None:
        """Watchdog and motor over one sub-step ending at ``now_s``."""
        if (
            self.state == CLOSED_LOOP
            and self.watchdog_timeout_s > 0
            and now_s - self.fed_s > self.watchdog_timeout_s
        ):
            self.raise_error(WATCHDOG_BIT[self.series])
        if self.state != CLOSED_LOOP:
            target = 0.0
        elif self.control_mode == VELOCITY_CONTROL:
            target = self.input_vel_turns_s
        else:
            target = (self.input_pos_turns - self.estimate_turns) / (2.0 * self.time_constant_s)
        decay = math.exp(-dt_s / self.time_constant_s)
        self.velocity_turns_s = target + (self.velocity_turns_s - target) * decay
        self.position_turns += self.velocity_turns_s * dt_s

    @property
    def estimate_turns(self) -> float:
        """Pos_Estimate (restarts at 0 after a reboot)."""
        return self.position_turns - self.encoder_offset_turns


class _DriverEnd(VirtualBus):
    """The driver's endpoint; tells when its reader has handled every frame put so far."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel, receive_own_messages=False)
        self._cond = threading.Condition()
        self._taken = 0
        self._handled = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._cond:
            self._handled = self._taken  # the reader came back: the last frame is handled
            self._cond.notify_all()
        message, filtered = super()._recv_internal(timeout)
        if message is not None:
            with self._cond:
                self._taken += 1
        return message, filtered

    def wait_handled(self, count: int, timeout_s: float = 2.0) -> None:
        """Block until ``count`` frames were taken and handled (or ``timeout_s``)."""
        with self._cond:
            self._cond.wait_for(lambda: self._handled >= count, timeout_s)


class ODriveDoubleBus:
    """ODrive axes on one virtual CAN channel; see the module docstring.

    Args:
        node_ids: The axes' node ids.
        clock: The axes' time, s.
        firmware: Firmware of every axis, (major, minor, revision).
        heartbeat_period_s: ``config.can.heartbeat_msg_rate_ms``.
        encoder_period_s: ``config.can.encoder_msg_rate_ms``.
        watchdog_timeout_s: ``config.watchdog_timeout`` of every axis (0 = off).

    Attributes:
        axes: Node id → :class:`AxisDouble`.
        port: The driver's endpoint (pass it as the bus driver's ``port``).
    """

    def __init__(
        self,
        node_ids: Sequence[int],
        *,
        clock: Callable[[], float],
        firmware: tuple[int, int, int] = (0, 6, 11),
        heartbeat_period_s: float = 0.025,
        encoder_period_s: float = 0.010,
        watchdog_timeout_s: float = 0.0,
    ) -> None:
        channel = f"odrive-double-{next(_channels)}-{id(self):x}"
        self._clock = clock
        self._lock = threading.Lock()
        self._time_s = clock()
        self.axes = {
            node: AxisDouble(
                node, firmware=firmware, watchdog_timeout_s=watchdog_timeout_s, fed_s=self._time_s
            )
            for node in node_ids
        }
        self._periods = {HEARTBEAT: heartbeat_period_s, GET_ENCODER_ESTIMATES: encoder_period_s}
        self._due = dict.fromkeys(self._periods, self._time_s)
        self._end = VirtualBus(channel=channel, receive_own_messages=False)
        self.port = _DriverEnd(channel)
        self._sent = 0
        self._closed = threading.Event()
        with self._lock:
            self._send_due(self._time_s)
        self._thread = threading.Thread(target=self._serve, name="odrive double", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop answering and shut both endpoints down."""
        self._closed.set()
        self._thread.join(2.0)
        self._end.shutdown()
        self.port.shutdown()

    def __enter__(self) -> ODriveDoubleBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- time -------------------------------------------------------------------------

    def advance(self, until_s: float) -> None:
        """Run every axis to ``until_s``, sending cyclic frames when due."""
        with self._lock:
            self._drain()
            while self._time_s < until_s - 1e-9:
                target = min(until_s, self._time_s + _SUBSTEP_S, *self._due.values())
                dt_s = target - self._time_s
                for axis in self.axes.values():
                    axis.step(target, dt_s)
                self._time_s = target
                self._send_due(target)
            sent = self._sent
        self.port.wait_handled(sent)

    def _send_due(self, now_s: float) -> None:
        for command, period in self._periods.items():
            if self._due[command] > now_s + 1e-9:
                continue
            behind = math.floor((now_s - self._due[command]) / period) + 1
            self._due[command] += period * max(1, behind)
            for axis in self.axes.values():
                self._reply(axis, command)

    # -- frames -------------------------------------------------------------------------

    def _serve(self) -> None:
        while not self._closed.is_set():
            with self._lock:
                handled = self._drain()
            if not handled:
                self._closed.wait(_POLL_S)

    def _drain(self) -> int:
        """Handle every frame waiting at the axes' endpoint (lock held)."""
        count = 0
        while True:
            message = self._end.recv(timeout=0.0)
            if message is None:
                return count
            count += 1
            self._handle(message)

    def _reply(self, axis: AxisDouble, command: int) -> None:
        if axis.silent:
            return
        if command == HEARTBEAT:
            if axis.series >= 6:
                data = struct.pack("<IBBBx", axis.errors, axis.state, axis.procedure_result, 1)
            else:
                data = struct.pack("<IBBBB", axis.errors, axis.state, 0, 0, 0)
        elif command == GET_ENCODER_ESTIMATES:
            data = struct.pack("<ff", axis.estimate_turns, axis.velocity_turns_s)
        elif command == GET_ERROR:
            data = struct.pack("<II", axis.errors, axis.disarm_reason)
        elif command == GET_VERSION:
            data = bytes((2, 4, 4, 58, *axis.firmware, 0))
        else:
            return
        self._end.send(
            can.Message(arbitration_id=axis.node_id << 5 | command, is_extended_id=False, data=data)
        )
        self._sent += 1

    def _handle(self, message: can.Message) -> None:
        if message.is_extended_id or message.is_error_frame:
            return
        node, command = message.arbitration_id >> 5, message.arbitration_id & 0x1F
        axis = self.axes.get(node)
        if axis is None or axis.silent:
            return
        # A frame counts at the double's own time: the clock may already be past it when
        # a frame sent before the caller's advance is handled.
        axis.fed_s = self._time_s
        data = bytes(message.data)
        if message.is_remote_frame:
            if command == GET_VERSION and axis.series < 6:
                return  # 0.5.x: 0x000 is not Get_Version
            # The heartbeat is cyclic only: a request for it is not answered.
            if command in (GET_VERSION, GET_ENCODER_ESTIMATES, GET_ERROR):
                self._reply(axis, command)
            return
        if command == SET_AXIS_STATE and len(data) >= 4:
            requested = struct.unpack_from("<I", data)[0]
            axis.states_requested.append(requested)
            if requested == CLOSED_LOOP:
                if axis.errors:
                    axis.procedure_result = DISARMED
                    return
                if axis.state != CLOSED_LOOP:
                    axis.input_pos_turns = axis.estimate_turns
                    axis.fed_s = self._time_s
                axis.state = CLOSED_LOOP
                axis.procedure_result = 0
            elif requested == IDLE:
                axis.state = IDLE
        elif command == SET_CONTROLLER_MODE and len(data) >= 8:
            axis.control_mode = struct.unpack_from("<I", data)[0]
        elif command == SET_INPUT_VEL and len(data) >= 8:
            axis.input_vel_turns_s = struct.unpack_from("<f", data)[0]
        elif command == SET_INPUT_POS and len(data) >= 4:
            axis.input_pos_turns = struct.unpack_from("<f", data)[0]
        elif command == CLEAR_ERRORS:
            axis.errors = 0
            axis.disarm_reason = 0
            axis.procedure_result = 0
        elif command == ESTOP:
            axis.raise_error(ESTOP_BIT[axis.series])
