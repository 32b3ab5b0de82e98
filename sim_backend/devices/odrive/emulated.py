"""Emulated ODrive axes on python-can's virtual bus, driven by the emulated clock.

:class:`ODriveEmulatedBus` is the :class:`~herdsman.sim_backend.emulated_hardware.EmulatedBus` of
protocol ``"odrive_can"``. It opens two endpoints of one virtual channel named uniquely per
instance: its own (the axes) and the driver's, which it hands over as ``port`` (and points
the bus table at, interface ``"virtual"``). Frames from the driver are handled by the axes
as they are sent (the driver's endpoint hands every sent frame to the axes before
``send`` returns, so no emulator thread exists); frames from any other endpoint of the
channel are handled at the next :meth:`~ODriveEmulatedBus.advance`. Cyclic messages are
sent at each axis's configured rates in *emulated* time by :meth:`advance`, between
sub-steps of at most 1 ms of the motors.

What follows the ODrive documentation, "CAN Protocol" (CAN Simple, firmware 0.6.x; ids
``node_id << 5 | cmd_id``, little-endian, float32), and what does not:

==============================  ===================================================
Feature                         Emulated
==============================  ===================================================
Heartbeat 0x001, cyclic         modelled: Axis_Error, Axis_State, Procedure_Result,
                                Trajectory_Done_Flag (byte 6 bit 0) at
                                ``heartbeat_msg_rate_ms`` (default 100 ms)
Encoder estimates 0x009         modelled: cyclic at ``encoder_msg_rate_ms`` (default
                                10 ms) and on request; float32 turns, turns/s
Get_Torques 0x01C               modelled: cyclic if ``torques_msg_rate_ms`` > 0, and
                                on request (target, estimate)
Get_* requests                  modelled: a remote frame, or a data frame with no
                                payload, is answered with one data frame (DLC 8)
Get_Version 0x000               modelled (firmware 0.6.11, an S1-like board)
Get_Error 0x003                 modelled: Active_Errors, Disarm_Reason
Get_Iq 0x014                    modelled: setpoint and measured current (torque / Kt)
Get_Temperature 0x015           modelled as constant 40 °C (FET, motor)
Get_Bus_Voltage_Current 0x017   modelled: 24 V, current = shaft power / 24 V (lossless)
Get_Powers 0x01D                modelled: electrical = mechanical power (lossless)
Estop 0x002                     modelled: ESTOP_REQUESTED, axis IDLE until cleared
Clear_Errors 0x018              modelled (payload optional); the identify LED is not
Set_Axis_State 0x007            modelled: IDLE, CLOSED_LOOP_CONTROL,
                                FULL_CALIBRATION_SEQUENCE (BUSY, then IDLE SUCCESS)
Closed loop with errors         refused like the device: IDLE, result DISARMED
Closed loop uncalibrated        refused like the device: IDLE, result NOT_CALIBRATED
Other requested states          refused: result INVALID_STATE (not modelled)
Set_Controller_Mode 0x00B       modelled: torque / velocity / position control with
                                PASSTHROUGH, VEL_RAMP (``vel_ramp_rate``),
                                TORQUE_RAMP (``torque_ramp_rate``), TRAP_TRAJ
                                (position); voltage control and other input modes
                                not modelled: the frame is ignored
Set_Input_Pos 0x00C             modelled with Vel_FF and Torque_FF (int16, 0.001)
Set_Input_Vel 0x00D             modelled with Torque_FF
Set_Input_Torque 0x00E          modelled; torque clamped to current_lim × Kt
Set_Limits 0x00F                modelled: velocity and current limits on the motor
Set_Traj_Vel_Limit 0x011,       modelled: the trapezoidal trajectory's limits
Set_Traj_Accel_Limits 0x012
Set_Traj_Inertia 0x013          stored, not modelled (no effect on the motor)
Set_Absolute_Position 0x019     modelled: the encoder reads the given position
Set_Pos_Gain 0x01A,             stored, not modelled (the loop is a first-order lag
Set_Vel_Gains 0x01B             with the robot type's time constant)
Reboot 0x016                    modelled: Action 0 reboot, 1 save_configuration
                                (then reboot), 2 erase_configuration (then reboot,
                                uncalibrated); silent for ``reboot_s``
Enter_DFU_Mode 0x01F            modelled: the node goes silent (until power cycle,
                                :meth:`ODriveEmulatedBus.reboot`)
Watchdog                        modelled (``watchdog_timeout``, any frame feeds it)
RxSdo/TxSdo 0x004/0x005,        not modelled: ignored
Address 0x006
Unknown command ids             ignored like the device (0x008, 0x00A, 0x010, 0x01E)
Command with a short payload    ignored (fewer bytes than its fields need); longer
                                payloads up to 8 bytes are accepted
NaN in a float command field    ignored (not modelled)
Wire time (``wire_time=True``)  modelled: every frame takes :func:`frame_time_s`
                                (worst-case stuffing) at the bus bit rate
Bus arbitration, error frames   not modelled
==============================  ===================================================

Determinism: the driver reads its endpoint through a Notifier thread. Before it returns,
:meth:`ODriveEmulatedBus.advance` waits until every frame the axes sent has been handled by
the driver's listener, so a run gives the same states every time.

Fault injection (per node): :meth:`silence` (sends and hears nothing), :meth:`stop_heartbeat`
(estimates go on, heartbeats stop), :meth:`hardware_fault` / :meth:`inject_error` (axis
error bits, e.g. motor over-temperature, DC bus over-voltage), :meth:`drop_frames` and
:meth:`corrupt_frames` (a fraction of the node's frames lost, or arriving with a wrong data
length or a NaN payload — what gets past the CAN controller's CRC, which discards bit
errors on a real bus), :meth:`reboot` (comes back IDLE with its saved settings).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any, Final

import can
import numpy as np
from can.interfaces.virtual import VirtualBus, channels_lock

from herdsman.config.hardware import BusConfig
from herdsman.drivers.odrive.protocol import (
    MESSAGES,
    Command,
    arbitration_id,
    decode,
    encode,
)
from herdsman.sim_backend.devices.can_wire import CanWire, frame_time_s
from herdsman.sim_backend.devices.odrive.axis import (
    DC_BUS_OVER_VOLTAGE,
    ESTOP_REQUESTED,
    MOTOR_OVER_TEMP,
    AxisSettings,
    EmulatedAxis,
)
from herdsman.sim_backend.devices.pacing import wait_until

__all__ = [
    "DC_BUS_OVER_VOLTAGE",
    "MOTOR_OVER_TEMP",
    "ODriveEmulatedBus",
    "TrackedVirtualBus",
    "frame_time_s",
    "rig_heartbeat_period_s",
]

_SUBSTEP_S: Final = 0.001
_DRAIN_TIMEOUT_S: Final = 2.0
_EPS_S: Final = 1e-9
_FIRMWARE: Final = (0, 6, 11, 0)  # reported by Get_Version: the table's firmware series
_HARDWARE: Final = (5, 2, 0)  # product line, version, variant (an S1-like board)
_BUS_VOLTAGE_V: Final = 24.0
_CYCLIC: Final = (Command.HEARTBEAT, Command.GET_ENCODER_ESTIMATES, Command.GET_TORQUES)
_OPTIONAL_PAYLOAD: Final = frozenset({Command.CLEAR_ERRORS, Command.REBOOT})
_REBOOT, _SAVE_CONFIGURATION, _ERASE_CONFIGURATION = 0, 1, 2  # Reboot's Action byte
_channel_numbers = itertools.count()


class _CountingQueue(queue.Queue[can.Message]):
    def __init__(self, owner: TrackedVirtualBus) -> None:
        super().__init__()
        self._owner = owner

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        super().put(item, block, timeout)
        self._owner._counted_put()


class TrackedVirtualBus(VirtualBus):
    """A virtual-bus endpoint that can tell when its reader has handled every frame.

    A frame is *handled* once the reader (a Notifier) comes back for the next one, i.e.
    its listeners have returned. :meth:`wait_handled` blocks until every frame put into
    this endpoint's queue so far has been handled, if a reader is active. The reader is
    the last thread that *waited* in a receive (a timeout other than 0): a thread that
    only polls (a driver draining its queue in its own read) takes frames in its own time,
    and nothing waits for it. ``after_send`` is called after each :meth:`send` (in the
    sender's thread).

    The bookkeeping sits in the path of every frame, so it takes no lock there: the
    counts are ``itertools.count`` (whose ``next`` is atomic) and plain stores, and the
    condition is only notified while :meth:`wait_handled` waits on it.
    """

    def __init__(self, channel: str, *, after_send: Callable[[], None] | None = None) -> None:
        super().__init__(channel=channel, receive_own_messages=False)
        self._after_send = after_send
        self._cond = threading.Condition()
        self._waiting = 0
        self._put_count = itertools.count(1)
        self._take_count = itertools.count(1)
        self._puts = 0
        self._taken = 0
        self._handled = 0
        self._reader: threading.Thread | None = None
        with channels_lock:
            counting = _CountingQueue(self)
            index = next(i for i, q in enumerate(self.channel) if q is self.queue)
            self.channel[index] = counting
            self.queue = counting

    def _counted_put(self) -> None:
        self._puts = next(self._put_count)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if timeout != 0.0:
            self._reader = threading.current_thread()
        self._handled = self._taken  # the reader is back: the last frame was handled
        if self._waiting:
            with self._cond:
                self._cond.notify_all()
        message, filtered = super()._recv_internal(timeout)
        if message is not None:
            self._taken = next(self._take_count)
        return message, filtered

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send to every other endpoint, then run ``after_send`` (the emulated axes)."""
        super().send(msg, timeout)
        if self._after_send is not None:
            self._after_send()

    def wait_handled(self, timeout_s: float = _DRAIN_TIMEOUT_S) -> bool:
        """Block until the reader has handled every frame put so far (no reader: at once)."""
        target = self._puts
        with self._cond:
            self._waiting += 1
            try:
                # Short waits: a reader that stopped (its Notifier was stopped) sends no
                # notice.
                for _ in range(max(1, int(timeout_s / 0.05))):
                    reader = self._reader
                    if (
                        reader is None
                        or reader is threading.current_thread()  # its own frames: no wait
                        or not reader.is_alive()
                        or self._handled >= target
                    ):
                        return True
                    self._cond.wait(0.05)
                return False
            finally:
                self._waiting -= 1

    def shutdown(self) -> None:
        """Shut the endpoint down; waiters are released."""
        with self._cond:
            self._reader = None
            self._cond.notify_all()
        super().shutdown()


class _NodeFaults:
    def __init__(self) -> None:
        self.silent = False
        self.no_heartbeat = False
        self.drop_probability = 0.0
        self.corrupt_probability = 0.0


class ODriveEmulatedBus:
    """ODrive axes behind one bus of the team file; see the module docstring.

    Args:
        bus: The bus table (its heartbeat timeout sets the emulated heartbeat rate).
        devices: The axes to emulate (one per :class:`EmulatedDevice`; node = device id).
        clock: The emulated time.
        seed: Seed of the frame-loss and corruption draws.
        wire_time: Every frame takes its time on the wire at the bus's bit rate
            (:func:`frame_time_s`, wall clock) before the other side sees it.
        heartbeat_period_s: The axes' ``config.can.heartbeat_msg_rate_ms``; default
            :func:`rig_heartbeat_period_s` of the bus (its ``heartbeat_period_s``, else
            100 ms, the firmware default).
        encoder_period_s: ``encoder_msg_rate_ms`` (firmware default 10 ms).
        torques_period_s: ``torques_msg_rate_ms`` (0 = off, the firmware default).

    Attributes:
        wire: The wire's occupancy with wire time (``None`` without).
    """

    def __init__(
        self,
        bus: BusConfig,
        devices: Sequence[Any],
        *,
        clock: Callable[[], float],
        seed: int = 0,
        wire_time: bool = False,
        heartbeat_period_s: float | None = None,
        encoder_period_s: float = 0.010,
        torques_period_s: float = 0.0,
    ) -> None:
        channel = f"herdsman-odrive-{bus.name}-{next(_channel_numbers)}-{id(self):x}"
        self._bus = bus.model_copy(update={"interface": "virtual", "port": channel})
        self._clock = clock
        self._rng = np.random.default_rng(seed)
        self.wire = CanWire(bus.baud_rate) if wire_time else None
        self._answering = False
        self._answer_due_s = 0.0
        if heartbeat_period_s is None:
            heartbeat_period_s = rig_heartbeat_period_s(bus)
        self.axes: dict[int, EmulatedAxis] = {}
        for item in devices:
            node = int(item.device.id)
            settings = AxisSettings(
                velocity_time_constant_s=item.robot.motor_time_constant_s,
                heartbeat_period_s=heartbeat_period_s,
                encoder_period_s=encoder_period_s,
                torques_period_s=torques_period_s,
            )
            self.axes[node] = EmulatedAxis(node, settings)
        self._faults = {node: _NodeFaults() for node in self.axes}
        self._lock = threading.RLock()
        self._closed = False
        self.frames_sent = 0
        self.frames_received = 0
        self._devices_end = TrackedVirtualBus(channel)
        self._driver_end = TrackedVirtualBus(channel, after_send=self._pump)
        start_s = clock()
        self._time_s = start_s
        for axis in self.axes.values():
            axis.time_s = start_s
        # Boot: every axis announces itself at once, then at its rates.
        self._due: dict[int, dict[Command, float]] = {node: {} for node in self.axes}
        with self._lock:
            self._send_due(start_s)

    # -- EmulatedBus ------------------------------------------------------------------------

    @property
    def bus_config(self) -> BusConfig:
        """The bus table pointed at this emulator's virtual channel."""
        return self._bus

    @property
    def port(self) -> TrackedVirtualBus:
        """The driver's endpoint of the virtual channel (the driver must not open its own)."""
        return self._driver_end

    def advance(self, until_s: float) -> None:
        """Integrate every axis to ``until_s``, sending cyclic frames when they are due."""
        if self._closed:
            return
        self._pump()
        with self._lock:
            while self._time_s < until_s - _EPS_S:
                next_due = min(
                    (t for dues in self._due.values() for t in dues.values()), default=math.inf
                )
                target = min(until_s, next_due, self._time_s + _SUBSTEP_S)
                dt_s = target - self._time_s
                for axis in self.axes.values():
                    was_silent = axis.silent
                    axis.step(dt_s)
                    if was_silent and not axis.silent:
                        # Back from a reboot: it announces itself at once.
                        self._due[axis.node_id].clear()
                self._time_s = target
                self._send_due(target)
            self._time_s = max(self._time_s, until_s)
        self._driver_end.wait_handled()

    def hardware_fault(self, device_id: int) -> None:
        """The axis's motor overheats: MOTOR_OVER_TEMP, the axis disarms (IDLE)."""
        self.inject_error(device_id, MOTOR_OVER_TEMP)

    def close(self) -> None:
        """Shut both endpoints down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for end in (self._devices_end, self._driver_end):
            with contextlib.suppress(Exception):
                end.shutdown()

    # -- fault injection --------------------------------------------------------------------

    def axis(self, device_id: int) -> EmulatedAxis:
        """The emulated axis with node id ``device_id``.

        Raises:
            KeyError: no such node.
        """
        return self.axes[device_id]

    def inject_error(self, device_id: int, bits: int, *, persistent: bool = False) -> None:
        """Axis error bits (e.g. DC_BUS_OVER_VOLTAGE); ``persistent``: Clear_Errors fails."""
        with self._lock:
            self.axes[device_id].raise_error(bits, persistent=persistent)

    def resolve_errors(self, device_id: int) -> None:
        """The cause of persistent errors went away: Clear_Errors works again."""
        with self._lock:
            self.axes[device_id].persistent_errors = 0

    def silence(self, device_id: int, silent: bool = True) -> None:
        """The node sends nothing and ignores every frame (cable off, power lost)."""
        with self._lock:
            self._faults[device_id].silent = silent

    def stop_heartbeat(self, device_id: int, stopped: bool = True) -> None:
        """The node stops sending heartbeats only (estimates and commands go on)."""
        with self._lock:
            self._faults[device_id].no_heartbeat = stopped

    def drop_frames(self, device_id: int, probability: float) -> None:
        """Each frame the node sends is lost with ``probability``."""
        with self._lock:
            self._faults[device_id].drop_probability = float(probability)

    def corrupt_frames(self, device_id: int, probability: float) -> None:
        """Each frame the node sends arrives with a wrong length or NaN with ``probability``."""
        with self._lock:
            self._faults[device_id].corrupt_probability = float(probability)

    def reboot(self, device_id: int) -> None:
        """The axis reboots (or is power-cycled) now and comes back IDLE with its saved settings."""
        with self._lock:
            self.axes[device_id].reboot()

    def configure_watchdog(self, device_id: int, timeout_s: float) -> None:
        """Save ``config.watchdog_timeout`` (0 = off), as odrivetool would, and apply it."""
        with self._lock:
            axis = self.axes[device_id]
            axis.settings = _replace_watchdog(axis.settings, timeout_s)
            axis.watchdog_timeout_s = timeout_s

    # -- frames -----------------------------------------------------------------------------

    def _send_due(self, now_s: float) -> None:
        """Send every cyclic frame due by ``now_s`` (lock held)."""
        for node, dues in self._due.items():
            axis = self.axes[node]
            for command in _CYCLIC:
                period = _period_s(axis, command)
                if period <= 0:
                    dues.pop(command, None)
                    continue
                due_s = dues.setdefault(command, now_s)
                if due_s > now_s + _EPS_S:
                    continue
                # Catch up without a burst, on the period's grid.
                dues[command] = due_s + period * max(1, math.floor((now_s - due_s) / period) + 1)
                if axis.silent:
                    continue
                if command is Command.HEARTBEAT and self._faults[node].no_heartbeat:
                    continue
                self._transmit(node, command, self._values(axis, command))

    def _values(self, axis: EmulatedAxis, command: Command) -> tuple[float, ...]:
        if command is Command.HEARTBEAT:
            done = int(axis.trajectory_done)
            return (axis.active_errors, int(axis.state), int(axis.procedure_result), done)
        if command is Command.GET_ENCODER_ESTIMATES:
            return (axis.pos_estimate_turns, axis.vel_estimate_turns_s)
        if command is Command.GET_TORQUES:
            return (axis.torque_target_n_m, axis.torque_n_m)
        if command is Command.GET_ERROR:
            return (axis.active_errors, axis.disarm_reason)
        if command is Command.GET_IQ:
            return (axis.iq_setpoint_a, axis.iq_measured_a)
        if command is Command.GET_VERSION:
            return (2, *_HARDWARE, *_FIRMWARE)
        if command is Command.GET_TEMPERATURE:
            return (40.0, 40.0)
        if command is Command.GET_BUS_VOLTAGE_CURRENT:
            return (_BUS_VOLTAGE_V, axis.mechanical_power_w / _BUS_VOLTAGE_V)
        return (axis.mechanical_power_w, axis.mechanical_power_w)  # Get_Powers, no losses

    def _transmit(self, node: int, command: Command, values: tuple[float, ...]) -> None:
        """Send one frame from a node, through its injected losses and corruption."""
        faults = self._faults[node]
        if faults.silent:
            return
        if faults.drop_probability and self._rng.random() < faults.drop_probability:
            return
        data = encode(command, *values)
        if faults.corrupt_probability and self._rng.random() < faults.corrupt_probability:
            if self._rng.random() < 0.5 or MESSAGES[command].layout.count("f") == 0:
                data = data[: int(self._rng.integers(0, len(data)))]
            else:
                data = b"\x00\x00\xc0\x7f" * 2  # float32 NaN in every float field
        message = can.Message(
            arbitration_id=arbitration_id(node, command), is_extended_id=False, data=data
        )
        if self.wire is not None:
            # A reply follows the request that caused it; a cyclic frame takes the wire
            # when it is free (the driver's next frame queues behind it).
            not_before_s = self._answer_due_s if self._answering else None
            arrival_s = self.wire.transmit(len(data), not_before_s=not_before_s)
            if self._answering:
                self._answer_due_s = max(self._answer_due_s, arrival_s)
        with contextlib.suppress(can.CanError):
            self._devices_end.send(message)
            self.frames_sent += 1

    def _pump(self) -> None:
        """Hand every frame waiting at the axes' endpoint to the axes (sender's thread).

        With wire time, return once the driver's frames and the axes' replies to them have
        arrived (a transmit buffer of one frame, as the CANopen emulator models it).
        """
        due_s = 0.0
        with self._lock:
            while not self._closed:
                try:
                    message = self._devices_end.recv(timeout=0.0)
                except can.CanError:
                    break
                if message is None:
                    break
                if self.wire is not None:
                    # The driver's frame is on the wire for its frame time before any axis
                    # has it (a remote frame carries no data field whatever its DLC).
                    data_bytes = 0 if message.is_remote_frame else len(message.data)
                    self._answer_due_s = self.wire.transmit(data_bytes)
                    self._answering = True
                try:
                    self._handle(message)
                except Exception:  # a bad frame must never reach the driver as an error
                    continue
                finally:
                    self._answering = False
                    due_s = max(due_s, self._answer_due_s)
        wait_until(due_s)

    def _handle(self, message: can.Message) -> None:
        if message.is_error_frame or message.is_extended_id or message.arbitration_id > 0x7FF:
            return
        node, command_id = message.arbitration_id >> 5, message.arbitration_id & 0x1F
        axis = self.axes.get(node)
        if axis is None or axis.silent or self._faults[node].silent:
            return
        self.frames_received += 1
        axis.feed_watchdog()
        try:
            command = Command(command_id)
        except ValueError:
            return  # ids the firmware does not use (0x08, 0x0A, 0x10, 0x1E): ignored
        spec = MESSAGES.get(command)
        if spec is None:
            return  # RxSdo/TxSdo/Address: not modelled, ignored
        data = bytes(message.data)
        if spec.sender == "axis":
            # A request is a remote frame, or a data frame without payload for interfaces
            # that cannot send remote frames; a data frame with payload is another node's.
            if spec.rtr and (message.is_remote_frame or not data):
                self._transmit(node, command, self._values(axis, command))
            return
        if message.is_remote_frame:
            return
        if command in _OPTIONAL_PAYLOAD and not data:
            data = b"\x00"  # sent without payload by older masters: action / identify 0
        values = decode(command, data, exact_length=False)
        if values is None:
            return
        self._command(axis, command, values)

    def _command(self, axis: EmulatedAxis, command: Command, values: tuple[float, ...]) -> None:
        """Apply one decoded command frame to an axis (lock held)."""
        if command is Command.SET_AXIS_STATE:
            axis.request_state(int(values[0]))
        elif command is Command.SET_CONTROLLER_MODE:
            axis.set_controller_mode(int(values[0]), int(values[1]))
        elif command is Command.SET_INPUT_POS:
            axis.set_input_pos(float(values[0]), values[1] * 0.001, values[2] * 0.001)
        elif command is Command.SET_INPUT_VEL:
            axis.set_input_vel(float(values[0]), float(values[1]))
        elif command is Command.SET_INPUT_TORQUE:
            axis.input_torque_n_m = float(values[0])
        elif command is Command.SET_LIMITS:
            axis.velocity_limit_turns_s = float(values[0])
            axis.current_limit_a = float(values[1])
        elif command is Command.SET_TRAJ_VEL_LIMIT:
            axis.traj_vel_limit_turns_s = float(values[0])
        elif command is Command.SET_TRAJ_ACCEL_LIMITS:
            axis.traj_accel_limit_turns_s2 = float(values[0])
            axis.traj_decel_limit_turns_s2 = float(values[1])
        elif command is Command.SET_TRAJ_INERTIA:
            axis.traj_inertia = float(values[0])
        elif command is Command.SET_ABSOLUTE_POSITION:
            axis.set_absolute_position(float(values[0]))
        elif command is Command.SET_POS_GAIN:
            axis.pos_gain = float(values[0])
        elif command is Command.SET_VEL_GAINS:
            axis.vel_gain, axis.vel_integrator_gain = float(values[0]), float(values[1])
        elif command is Command.CLEAR_ERRORS:
            axis.clear_errors()
        elif command is Command.ESTOP:
            axis.raise_error(ESTOP_REQUESTED)
        elif command is Command.REBOOT:
            action = int(values[0])
            if action == _REBOOT:
                axis.reboot()
            elif action == _SAVE_CONFIGURATION:
                axis.save_configuration()
            elif action == _ERASE_CONFIGURATION:
                axis.erase_configuration()
        elif command is Command.ENTER_DFU_MODE:
            axis.in_dfu = True

    def configure_can_rates(
        self,
        device_id: int,
        *,
        heartbeat_period_s: float | None = None,
        encoder_period_s: float | None = None,
        torques_period_s: float | None = None,
    ) -> None:
        """Save ``config.can.*_msg_rate_ms`` of an axis (0 = off), as odrivetool would."""
        with self._lock:
            axis = self.axes[device_id]
            settings = axis.settings
            axis.settings = dataclasses.replace(
                settings,
                heartbeat_period_s=_given(heartbeat_period_s, settings.heartbeat_period_s),
                encoder_period_s=_given(encoder_period_s, settings.encoder_period_s),
                torques_period_s=_given(torques_period_s, settings.torques_period_s),
            )
            self._due[device_id].clear()


def rig_heartbeat_period_s(bus: BusConfig) -> float:
    """The heartbeat rate the axes of a bus are configured with, in s.

    The bus's ``heartbeat_period_s`` (the axes' ``config.can.heartbeat_msg_rate_ms``), else
    the firmware default, 100 ms (ODrive docs, CAN protocol: "Heartbeat … 100 ms default").
    """
    return bus.node_heartbeat_period_s


def _given(value: float | None, default: float) -> float:
    return default if value is None else float(value)


def _period_s(axis: EmulatedAxis, command: Command) -> float:
    settings = axis.settings
    if command is Command.HEARTBEAT:
        return settings.heartbeat_period_s
    if command is Command.GET_ENCODER_ESTIMATES:
        return settings.encoder_period_s
    return settings.torques_period_s


def _replace_watchdog(settings: AxisSettings, timeout_s: float) -> AxisSettings:
    return dataclasses.replace(settings, watchdog_timeout_s=float(timeout_s))
