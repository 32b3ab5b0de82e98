"""ODrive axes on one CAN bus (CAN Simple, python-can) as a device bus.

The bus is a :class:`~herdsman.drivers.bus.DeviceBus`.

One slot is one ODrive axis, addressed by its node id (the team file's ``id``, 0–62). The
bus is opened with the team file's python-can ``interface``, channel (``port``) and bit rate,
always passed explicitly (``can.Bus()`` without arguments would read ``~/can.conf`` and the
environment), or the bus object an emulator hands over as ``port``. The driver receives
in the control thread (:mod:`~herdsman.drivers.can_reception`): each :meth:`ODriveCanBus.read`
takes every frame that arrived since the last one in one pass and keeps the latest of each
kind per axis, with no thread, lock or callback per frame; the cycle never blocks on the
bus. A helper thread only drains the queue when nobody reads for a while.

Per control cycle: one setpoint frame per axis (Set_Input_Vel, Set_Input_Pos or
Set_Input_Torque, per the axis's mode) and no request at all: the driver reads the latest
**cyclic** Get_Encoder_Estimates (and Get_Torques when the axis sends it) that every axis
broadcasts at ``<axis>.config.can.encoder_msg_rate_ms`` (default 10 ms). Cyclic messages are
what real setups use: an RTR request per axis per cycle would double the frames, add a
round trip to every cycle, and some 0.5.x firmware ignores remote frames of some messages.
(RTR requests are used only outside the cycle: Get_Error after Clear_Errors at re-arm, and
an encoder estimate when none is fresh at activation.)

Freshness is counted in the plant's time: a frame counts as received at the first
:meth:`ODriveCanBus.read` that sees it (so emulated runs, whose time is not the wall
clock, behave as real ones). An estimate older than the bus's ``timeout_s``, or none, is
``ok = False``, never a value.

Firmware: at :meth:`ODriveCanBus.open` every axis is asked for Get_Version (0x000, by RTR;
payload: protocol version, hardware major/minor/variant, firmware major/minor/revision,
unreleased flag, one byte each). Only firmware 0.6.x is driven: 0.5.x has no Get_Version
(it does not answer) and other heartbeat bytes and error bits (its watchdog bit 0x800 is
0.6.x's "DC bus over-regen current"), so it is refused with the bus, node and version
named instead of being decoded with the wrong table.

Health:

* Heartbeat consumer (CAN Simple has no such timeout of its own): an axis whose heartbeat
  is older than ``heartbeat_timeout_s`` is latched ``"no heartbeat from node 3 for 0.12 s"``.
  Configure ``<axis>.config.can.heartbeat_msg_rate_ms`` at most a third of that timeout.
* Axis error bits in the heartbeat (:data:`~herdsman.drivers.odrive.protocol.AXIS_ERRORS`, as data)
  latch a fault (``"motor over-temperature"``) until :meth:`ODriveCanBus.rearm`; so does an
  armed axis that leaves CLOSED_LOOP_CONTROL without an error (it rebooted, or another
  master disarmed it) — its estimates are then not trusted until re-arm, because a
  rebooted ODrive restarts its incremental encoder count.
* Activation: Clear_Errors, Set_Controller_Mode (velocity / position / torque control,
  input mode passthrough), the input set to the measured state (position mode: input pos =
  measured pos), Set_Axis_State CLOSED_LOOP_CONTROL. The heartbeat is cyclic only (it
  cannot be requested), so the state is confirmed by the next heartbeats: an axis not in
  closed loop within ``max(0.25, 3 × heartbeat_timeout_s)`` of plant time is latched
  faulted with the state and errors it reports.
* Re-arm: the heartbeat must be fresh (else :class:`~herdsman.drivers.errors.DeviceMissingError`),
  Clear_Errors, then Get_Error by RTR: errors still active raise
  :class:`~herdsman.drivers.errors.DeviceFaultError`; then activation as above, from the measured
  state.
* Stop: ``[hardware] stop = "torque_off"`` → Set_Axis_State IDLE; ``"zero_goal"`` → input
  velocity / torque 0, or hold the measured position. Sent twice: a frame dropped by a full
  receive FIFO in the drive is acknowledged on the wire by the other nodes and never resent.

The ODrive's own watchdog (``<axis>.config.watchdog_timeout`` with ``enable_watchdog``; it
disarms the axis with WATCHDOG_TIMER_EXPIRED when no CAN message reaches the axis for that
long) is what ``[hardware] watchdog_s`` stands for, but CAN Simple has no command to set it:
the only way over CAN is RxSdo (0x04) with an endpoint id from the firmware build's
``flat_endpoints.json``, which differs between builds. So the driver does not set it; set
``watchdog_timeout = watchdog_s`` and ``enable_watchdog = True`` with odrivetool (or the
web GUI) and save the configuration. The driver feeds it every cycle (one setpoint per
axis); after a stall longer than the watchdog the axis disarms and reports it in its
heartbeat, which latches "watchdog timer expired" until re-arm.

Stalls, by phase of the loop:

* read: no estimate newer than ``timeout_s`` is ``ok = False`` (the robot STALE); no
  heartbeat for ``heartbeat_timeout_s`` latches "no heartbeat from node N" (FAULT) until
  re-arm, which needs a fresh heartbeat again.
* compute, write or advance longer than the axis watchdog (no frame reaches the axis): the
  axis disarms itself with WATCHDOG_TIMER_EXPIRED, its next heartbeat latches "watchdog
  timer expired" (FAULT), and re-arm (Clear_Errors, closed loop from the measured state)
  recovers it. Shorter stalls cost nothing: the next setpoint simply goes out late.

Units: turns and turns/s on the wire, rad and rad/s at the :class:`~herdsman.drivers.bus.DeviceBus`
interface; torques are N·m on both sides (the ODrive applies its torque constant).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any, ClassVar, Final

import can
import numpy as np

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import BusBase, BusSample, GoalKind, SlotSpec
from herdsman.drivers.can_frames import FrameData
from herdsman.drivers.can_reception import CanReception
from herdsman.drivers.errors import (
    BusOpenError,
    DeviceFaultError,
    DeviceMismatchError,
    DeviceMissingError,
)
from herdsman.drivers.odrive.protocol import (
    FIRMWARE_VERSION,
    MAX_NODE_ID,
    MESSAGES,
    AxisState,
    Command,
    ControlMode,
    InputMode,
    arbitration_id,
    decoder,
    describe_errors,
    encode,
)

__all__ = ["MODE_CONTROL", "ODriveCanBus", "confirm_budget_s"]

_TURN_RAD: Final = 2.0 * math.pi

MODE_CONTROL: Final = {
    "velocity": ControlMode.VELOCITY_CONTROL,
    "position": ControlMode.POSITION_CONTROL,
    # ODrive positions are multi-turn already: both position modes are position control.
    "extended_position": ControlMode.POSITION_CONTROL,
    "current": ControlMode.TORQUE_CONTROL,
}
"""Team-file device mode → ODrive control mode."""

_MODE_GOAL: Final = {
    ControlMode.VELOCITY_CONTROL: GoalKind.VELOCITY,
    ControlMode.POSITION_CONTROL: GoalKind.POSITION,
    ControlMode.TORQUE_CONTROL: GoalKind.EFFORT,
}
_SETPOINT: Final = {
    ControlMode.VELOCITY_CONTROL: Command.SET_INPUT_VEL,
    ControlMode.POSITION_CONTROL: Command.SET_INPUT_POS,
    ControlMode.TORQUE_CONTROL: Command.SET_INPUT_TORQUE,
}
# What the listener keeps: messages the axes send.
_RECEIVED: Final = frozenset(command for command, spec in MESSAGES.items() if spec.sender == "axis")
_ACCEPTED_MODELS: Final = frozenset({"odrive", "odrive-cansimple", "odrive-cansimple-0.6"})
# Longest a wait for a requested frame blocks in one receive (it checks its budget between).
_WAIT_RECV_S: Final = 0.01


def confirm_budget_s(config: BusConfig) -> float:
    """How long an axis may take to show up or to confirm a state, in s.

    Three heartbeat timeouts (so at least three heartbeats at the recommended rate), and
    never under 0.25 s (calibration-free arming takes a few ms, brake release more).
    """
    return max(0.25, 3.0 * config.heartbeat_timeout_s)


def _reply_budget_s(config: BusConfig) -> float:
    # The worst-case wait of one request: timeout × (retries + 1).
    return max(config.timeout_s, 0.005) * (config.retries + 1)


class ODriveCanBus(BusBase):
    """ODrive axes on one CAN bus; see the module docstring.

    Args:
        config: The bus from the team file (interface, channel in ``port``, bit rate,
            ``timeout_s`` = largest age of a valid estimate, ``heartbeat_timeout_s``).
        slots: One slot per axis, in slot order.
        settings: The team's ``[hardware]`` table (stop behaviour; see the module
            docstring for the watchdog).
        port: An open :class:`can.BusABC` to use instead of opening one (an emulator's
            virtual bus; it stays the caller's to shut down), or ``None``.

    Attributes:
        garbage_frames: Frames for our nodes that did not decode (wrong length, NaN).
        send_failures: Frames python-can refused to send (bus off, buffer full).
    """

    transport_errors: ClassVar[tuple[type[BaseException], ...]] = (OSError, can.CanError)
    """A dead channel: python-can's errors (``CanOperationError`` …) and ``OSError``."""

    def __init__(
        self,
        config: BusConfig,
        slots: Sequence[SlotSpec],
        *,
        settings: HardwareConfig,
        port: Any = None,
    ) -> None:
        # Re-entrant: a re-arm holds it while it enables and sends.
        super().__init__(config, slots, settings=settings, lock=threading.RLock())
        self._given = port
        self._can: can.BusABC | None = None
        self._reception = CanReception(self._on_message, name=f"CAN receive '{config.name}'")
        n = len(self._slots)
        self._ids = [int(slot.device_id) for slot in self._slots]
        self._control = [MODE_CONTROL[str(slot.mode)] for slot in self._slots]
        self._goal_kind = np.array([_MODE_GOAL[c] for c in self._control], dtype=np.int8)
        # Written by whichever thread receives (the reception's lock held): per axis,
        # command → (values, sequence number) of the latest valid frame, and what came
        # since the last _refresh ((slot, command) → values: the latest of each kind wins,
        # as it would applied in order).
        self._rx: list[dict[Command, tuple[tuple[float, ...], int]]] = [{} for _ in range(n)]
        self._rx_count = 0
        self._unseen: dict[tuple[int, Command], tuple[float, ...]] = {}
        # Plant-time bookkeeping (control thread only).
        self._seen_s: list[dict[Command, float]] = [{} for _ in range(n)]
        self._latest: list[dict[Command, tuple[float, ...]]] = [{} for _ in range(n)]
        # Per-slot state as plain lists: the cycle visits the slots one by one (one frame
        # each), and at 6-24 axes list indexing is cheaper than numpy's per-element access.
        self._fault = [""] * n
        self._armed = [False] * n
        self._stopped = [True] * n
        self._untrusted = [False] * n
        self._deadline_s = [math.nan] * n
        self._hold_turns = [0.0] * n
        self._velocity_limit_turns_s = [math.inf] * n
        self._firmware: list[tuple[int, int, int] | None] = [None] * n
        self._goal_kind_list: list[int] = self._goal_kind.tolist()
        # The listener's routes: arbitration id of a message our axes send -> (slot,
        # command, its decoder); any other id is not ours.
        self._routes = {
            arbitration_id(node, command): (slot, command, decoder(command))
            for slot, node in enumerate(self._ids)
            if 0 <= node <= MAX_NODE_ID
            for command in _RECEIVED
        }
        # One setpoint frame per axis, built once: a cycle only rewrites its data bytes
        # (under _lock, which every sender holds).
        self._setpoints = [
            can.Message(
                arbitration_id=arbitration_id(node, _SETPOINT[control]),
                is_extended_id=False,
                data=FrameData(MESSAGES[_SETPOINT[control]].length),
            )
            if 0 <= node <= MAX_NODE_ID
            else None
            for node, control in zip(self._ids, self._control, strict=True)
        ]
        self._setpoint_structs = [MESSAGES[_SETPOINT[c]].struct for c in self._control]
        self.garbage_frames = 0
        self.send_failures = 0

    # -- DeviceBus ----------------------------------------------------------------------

    def slot_label(self, slot: int) -> str:
        """``"<bus> node <n>"``."""
        return f"{self._config.name} node {self._ids[slot]}"

    def axis_state(self, slot: int) -> AxisState | None:
        """The state in the axis's latest heartbeat seen by :meth:`read`, if any."""
        heartbeat = self._latest[slot].get(Command.HEARTBEAT)
        if heartbeat is None:
            return None
        try:
            return AxisState(int(heartbeat[1]))
        except ValueError:
            return AxisState.UNDEFINED

    def _open(self) -> None:
        """Open the channel, wait for every axis's heartbeat and estimates, configure modes.

        Raises:
            DeviceMismatchError: a node id outside 0–62, a duplicate, a channel other than
                0, or a model that is not an ODrive.
            BusOpenError: python-can cannot open the interface and channel.
            DeviceMissingError: axes that send no heartbeat or no encoder estimates within
                :func:`confirm_budget_s` (all of them named).
            DeviceMismatchError: axes whose firmware is not 0.6.x, or that do not answer
                Get_Version (all of them named, with their version).
        """
        self._check_slots()
        # Frames from before a lost transport prove nothing about the axes now.
        n = self.n_slots
        self._rx = [{} for _ in range(n)]
        self._unseen = {}
        self._seen_s = [{} for _ in range(n)]
        self._latest = [{} for _ in range(n)]
        if self._given is not None:
            self._can = self._given
        else:
            if not self._config.interface:
                raise BusOpenError(f"bus '{self.name}': a CAN bus needs a python-can interface")
            try:
                self._can = can.Bus(
                    interface=self._config.interface,
                    channel=self._config.port,
                    bitrate=self._config.baud_rate,
                )
            except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as err:
                raise BusOpenError(
                    f"bus '{self.name}': cannot open python-can interface "
                    f"{self._config.interface!r} channel {self._config.port!r} at "
                    f"{self._config.baud_rate} bit/s: {err}"
                ) from err
        self._reception.start(self._can)
        budget_s = confirm_budget_s(self._config)
        wanted = (Command.HEARTBEAT, Command.GET_ENCODER_ESTIMATES)
        self._wait(
            lambda: all(self._has(s, c) for s in range(self.n_slots) for c in wanted), budget_s
        )
        missing: list[str] = []
        for slot, spec in enumerate(self._slots):
            if not self._has(slot, Command.HEARTBEAT):
                missing.append(
                    f"{spec.label}: no heartbeat from node {self._ids[slot]} within "
                    f"{budget_s:.2f} s"
                )
            elif not self._has(slot, Command.GET_ENCODER_ESTIMATES):
                missing.append(
                    f"{spec.label}: node {self._ids[slot]} sends no encoder estimates (set "
                    "<axis>.config.can.encoder_msg_rate_ms, e.g. 10)"
                )
        if missing:
            raise self._bus_error(
                DeviceMissingError, missing, f"{self._config.interface} {self._config.port}"
            )
        self._check_firmware()
        # Configure: old errors cleared, each axis in its mode (it stays IDLE until activate).
        for slot in range(self.n_slots):
            self._send(slot, Command.CLEAR_ERRORS, 0)
            self._send(
                slot, Command.SET_CONTROLLER_MODE, self._control[slot], InputMode.PASSTHROUGH
            )

    def firmware_version(self, slot: int) -> tuple[int, int, int] | None:
        """The axis's firmware (major, minor, revision) read at :meth:`open`, if it answered."""
        return self._firmware[slot]

    def _check_firmware(self) -> None:
        """Ask every axis for Get_Version (0x000) and refuse firmware that is not 0.6.x.

        Firmware 0.5.x (ODrive v3.x) has no Get_Version (its 0x000 is the CANopen NMT id)
        and other axis error bits and heartbeat bytes: its watchdog bit 0x800 would read as
        "DC bus over-regen current". So an axis that does not answer, or answers another
        series, is refused at open rather than decoded with the wrong table.

        Raises:
            DeviceMismatchError: axes with no answer or another firmware series (all named,
                with bus, node and version).
        """
        problems: list[str] = []
        budget_s = _reply_budget_s(self._config)
        for slot, spec in enumerate(self._slots):
            node = self._ids[slot]
            before = self._seq(slot, Command.GET_VERSION)
            for _ in range(self._config.retries + 1):
                self._send(slot, Command.GET_VERSION, rtr=True)
                if self._wait(
                    lambda s=slot, b=before: self._seq(s, Command.GET_VERSION) != b, budget_s
                ):
                    break
            reply = self._rx[slot].get(Command.GET_VERSION)
            if reply is None or reply[1] == before:
                problems.append(
                    f"{spec.label}: node {node} does not answer Get_Version (CAN Simple "
                    f"0x000) within {budget_s:.2f} s: firmware older than 0.6 (0.5.x has no "
                    f"Get_Version); this driver speaks ODrive firmware "
                    f"{FIRMWARE_VERSION}.x, upgrade the firmware"
                )
                continue
            values = [int(v) for v in reply[0]]
            major, minor, revision = values[4], values[5], values[6]
            self._firmware[slot] = (major, minor, revision)
            version = f"{major}.{minor}.{revision}" + (" (unreleased)" if values[7] else "")
            if f"{major}.{minor}" != FIRMWARE_VERSION:
                problems.append(
                    f"{spec.label}: node {node} runs ODrive firmware {version}; this driver "
                    f"speaks firmware {FIRMWARE_VERSION}.x (its error bits and heartbeat "
                    "differ), upgrade the firmware"
                )
        if problems:
            raise self._bus_error(DeviceMismatchError, problems)

    def _check_slots(self) -> None:
        problems: list[str] = []
        seen: set[int] = set()
        for spec in self._slots:
            node = int(spec.device_id)
            if not 0 <= node < MAX_NODE_ID:
                problems.append(f"{spec.label}: ODrive node id must be 0-{MAX_NODE_ID - 1}")
            if node in seen:
                problems.append(f"{spec.label}: node id {node} used twice on the bus")
            seen.add(node)
            if spec.channel != 0:
                problems.append(
                    f"{spec.label}: ODrive axes are addressed by node id; channel must be 0"
                )
            model = spec.model
            if model is not None and str(model).lower() not in _ACCEPTED_MODELS:
                problems.append(
                    f"{spec.label}: model {model!r} is not an ODrive; use model = 'odrive' "
                    "or leave it out"
                )
        if problems:
            raise self._bus_error(DeviceMismatchError, problems)

    def activate(self, now_s: float) -> None:
        """Clear errors, set each axis's mode, hold the measured state, request closed loop.

        Raises:
            DeviceFaultError: an axis has a latched fault (re-arm it first).
            DeviceMissingError: an axis's heartbeat is stale, or it has no fresh estimate.
        """
        with self._lock:
            self._refresh(now_s)
            for slot in range(self.n_slots):
                if self._fault[slot]:
                    raise DeviceFaultError(
                        f"{self._slots[slot].label}: {self._fault[slot]}; re-arm it before "
                        "activating"
                    )
                self._require_heartbeat(slot, now_s)
            for slot in range(self.n_slots):
                self._enable(slot, now_s)

    def read(self, now_s: float) -> BusSample:
        """The latest estimates of every axis; stale or missing ones are ``ok = False``.

        Raises:
            BusLostError: the channel is closed, bus-off or error-passive, or a python-can
                error ended the receiving thread.
        """
        n = self.n_slots
        self._check_transport()
        with self._lock:
            self._refresh(now_s)
            self._supervise(now_s)
            position = [0.0] * n
            velocity = [0.0] * n
            effort = [0.0] * n
            ok = [False] * n
            max_age_s = self._config.timeout_s
            torque_age_s = max(max_age_s, self._config.heartbeat_timeout_s)
            estimates, torques_of = Command.GET_ENCODER_ESTIMATES, Command.GET_TORQUES
            for slot, (latest, seen_s) in enumerate(zip(self._latest, self._seen_s, strict=True)):
                estimate = latest.get(estimates)
                if estimate is None or self._untrusted[slot]:
                    continue
                if now_s - seen_s[estimates] > max_age_s:
                    continue
                ok[slot] = True
                position[slot] = estimate[0] * _TURN_RAD
                velocity[slot] = estimate[1] * _TURN_RAD
                torques = latest.get(torques_of)
                if torques is not None and now_s - seen_s[torques_of] <= torque_age_s:
                    effort[slot] = torques[1]
            return BusSample(
                position_rad=np.array(position, dtype=float),
                velocity_rad_s=np.array(velocity, dtype=float),
                effort_n_m=np.array(effort, dtype=float),
                ok=np.array(ok, dtype=bool),
                fault=tuple(self._fault),
            )

    def write(self, kind: Int8Array, goal: FloatArray, now_s: float) -> None:
        """One setpoint frame per live axis; a wrong-kind or non-finite goal is the stop goal.

        Stop goal: velocity 0, torque 0, or the last held position. Faulted and stopped
        axes get nothing.

        Raises:
            BusLostError: the channel is closed or python-can cannot send (bus-off …).
        """
        self._check_transport()
        with self._lock:
            if self._can is None:
                return
            armed, stopped, fault = self._armed, self._stopped, self._fault
            isfinite = math.isfinite
            for slot, (k, g, want) in enumerate(
                zip(
                    np.asarray(kind).tolist(),
                    np.asarray(goal, dtype=float).tolist(),
                    self._goal_kind_list,
                    strict=True,
                )
            ):
                if not armed[slot] or stopped[slot] or fault[slot]:
                    continue
                self._send_goal(slot, g if k == want and isfinite(g) else None)

    def _send_goal(self, slot: int, value: float | None) -> None:
        """The slot's setpoint frame (its mode's Set_Input_*) for ``value``, or the stop goal."""
        control = self._control[slot]
        if control is ControlMode.VELOCITY_CONTROL:
            turns_s = 0.0 if value is None else value / _TURN_RAD
            limit = self._velocity_limit_turns_s[slot]
            self._send_setpoint(slot, max(-limit, min(limit, turns_s)), 0.0)
        elif control is ControlMode.POSITION_CONTROL:
            if value is not None:
                self._hold_turns[slot] = value / _TURN_RAD
            self._send_setpoint(slot, float(self._hold_turns[slot]), 0, 0)
        else:
            self._send_setpoint(slot, 0.0 if value is None else value)

    def _send_setpoint(self, slot: int, *values: float) -> bool:
        """Rewrite and send the slot's prebuilt setpoint frame (lock held), as :meth:`_send`.

        The same payload :func:`~herdsman.drivers.odrive.protocol.encode` gives: float fields packed
        from floats, the rest of the 8 bytes left zero. Interfaces copy or serialise a
        frame inside ``send``, so reusing the message is safe.
        """
        bus = self._can
        frame = self._setpoints[slot]
        if bus is None or frame is None:
            return False
        self._setpoint_structs[slot].pack_into(frame.data, 0, *values)
        try:
            bus.send(frame)
        except (can.CanError, OSError, ValueError) as err:
            self.send_failures += 1
            if self.is_transport_error(err):
                raise self._lost_error(err) from err
            return False
        return True

    def _check_transport(self) -> None:
        """Raise a closed channel, a dead receiving thread or a bus-off controller.

        Raises:
            BusLostError: what is wrong, as its cause.
        """
        bus = self._can
        if bus is None:
            # Never opened (or closed by its owner): nothing to lose.
            if self.is_open:
                raise self._lost_error("bus closed")
            return
        error = self._reception.exception
        if error is not None:
            raise self._lost_error(error)
        state = bus.state
        if state is can.BusState.ERROR:
            raise self._lost_error("bus-off")
        if state is can.BusState.PASSIVE:
            raise self._lost_error("error-passive")

    def stop_slots(self, slots: np.ndarray) -> None:
        """Stop some axes; they get no goals until activated or re-armed. Never raises."""
        with self._lock:
            chosen = [int(s) for s in slots]
            if self._can is not None:
                for _ in range(2):  # see the module docstring: twice
                    for slot in chosen:
                        if self._settings.stop == "torque_off":
                            self._send(slot, Command.SET_AXIS_STATE, AxisState.IDLE)
                        else:
                            self._send_goal(slot, None)
            for slot in chosen:
                self._stopped[slot] = True
                self._armed[slot] = False
                self._deadline_s[slot] = math.nan

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """Clear errors of some axes and enable them again from the measured state.

        Raises:
            DeviceMissingError: an axis's heartbeat is stale, or it has no estimate.
            DeviceFaultError: it still reports errors after Clear_Errors.
        """
        with self._lock:
            self._refresh(now_s)
            for slot in (int(s) for s in slots):
                self._require_heartbeat(slot, now_s)
                self._send(slot, Command.CLEAR_ERRORS, 0)
                before = self._seq(slot, Command.GET_ERROR)
                self._send(slot, Command.GET_ERROR, rtr=True)
                self._wait(
                    lambda s=slot, b=before: self._seq(s, Command.GET_ERROR) != b,
                    _reply_budget_s(self._config),
                )
                reply = self._rx[slot].get(Command.GET_ERROR)
                if reply is not None and reply[1] != before and reply[0][0]:
                    raise DeviceFaultError(
                        f"{self._slots[slot].label}: still reports "
                        f"{describe_errors(int(reply[0][0]))} after Clear_Errors"
                    )
                self._fault[slot] = ""
                self._untrusted[slot] = False
                self._refresh(now_s)
                self._enable(slot, now_s)

    def set_limits(self, slot: int, *, velocity_limit_rad_s: float, current_limit_a: float) -> None:
        """Send Set_Limits to one axis; velocity goals are also clamped to the limit here.

        Raises:
            ValueError: a limit that is not positive and finite.
        """
        for name, value in (
            ("velocity_limit_rad_s", velocity_limit_rad_s),
            ("current_limit_a", current_limit_a),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        with self._lock:
            turns_s = velocity_limit_rad_s / _TURN_RAD
            self._velocity_limit_turns_s[slot] = turns_s
            self._send(slot, Command.SET_LIMITS, turns_s, current_limit_a)

    def _release(self) -> None:
        """Stop the receiving helper and release the channel (a given bus is left open)."""
        self._reception.stop()
        bus, self._can = self._can, None
        if bus is not None and bus is not self._given:
            bus.shutdown()

    # -- internals ----------------------------------------------------------------------

    def _on_message(self, msg: can.Message) -> None:
        """Keep the latest valid frame of each kind per axis (the receiving thread's).

        Must never raise (garbage is counted, never a value).
        """
        try:
            if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
                return
            # Not a route: another node, an unknown command id, or another master's command
            # to our axis.
            route = self._routes.get(msg.arbitration_id)
            if route is None:
                return
            slot, command, decode_exact = route
            values = decode_exact(msg.data)
            if values is None:
                self.garbage_frames += 1
                return
            self._rx_count += 1
            self._rx[slot][command] = (values, self._rx_count)
            self._unseen[slot, command] = values
        except Exception:  # the cycle must survive garbage; it is counted
            self.garbage_frames += 1

    def _receive_pending(self) -> None:
        """Take every frame that arrived since the last receive (reception lock held).

        Raises:
            BusLostError: the channel failed.
        """
        bus = self._can
        if bus is None:
            return
        recv, on_message = bus.recv, self._on_message
        try:
            while (message := recv(0.0)) is not None:
                on_message(message)
        except (can.CanError, OSError) as err:
            raise self._lost_error(err) from err

    def _has(self, slot: int, command: Command) -> bool:
        return command in self._rx[slot]

    def _seq(self, slot: int, command: Command) -> int:
        entry = self._rx[slot].get(command)
        return -1 if entry is None else entry[1]

    def _wait(self, predicate: Any, budget_s: float) -> bool:
        """Receive (wall clock) until ``predicate()`` holds or ``budget_s`` has passed.

        Raises:
            BusLostError: the channel failed while waiting.
        """
        bus = self._can
        deadline = time.monotonic() + budget_s
        with self._reception.receiving():
            if bus is None:
                return bool(predicate())
            try:
                while not predicate():
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return False
                    message = bus.recv(min(remaining, _WAIT_RECV_S))
                    if message is not None:
                        self._on_message(message)
            except (can.CanError, OSError) as err:
                raise self._lost_error(err) from err
        return True

    def _refresh(self, now_s: float) -> None:
        """Receive what came, then see it now: a frame new since the last call is seen at ``now_s``.

        Raises:
            BusLostError: the channel failed.
        """
        with self._reception.receiving():
            self._receive_pending()
            unseen, self._unseen = self._unseen, {}
        seen_s, latest = self._seen_s, self._latest
        for (slot, command), values in unseen.items():
            seen_s[slot][command] = now_s
            latest[slot][command] = values

    def _heartbeat_age_s(self, slot: int, now_s: float) -> float:
        seen = self._seen_s[slot].get(Command.HEARTBEAT)
        return math.inf if seen is None else now_s - seen

    def _require_heartbeat(self, slot: int, now_s: float) -> None:
        age_s = self._heartbeat_age_s(slot, now_s)
        if age_s > self._config.heartbeat_timeout_s:
            raise DeviceMissingError(
                f"{self._slots[slot].label}: no heartbeat from node {self._ids[slot]} for "
                f"{age_s:.2f} s"
            )

    def _supervise(self, now_s: float) -> None:
        """Heartbeat timeout, axis errors, confirmation of closed loop (lock held)."""
        timeout_s = self._config.heartbeat_timeout_s
        for slot in range(self.n_slots):
            if self._fault[slot]:
                continue
            node = self._ids[slot]
            age_s = self._heartbeat_age_s(slot, now_s)
            if age_s > timeout_s:
                self._latch(slot, f"no heartbeat from node {node} for {age_s:.2f} s")
                continue
            if not self._armed[slot]:
                continue
            heartbeat = self._latest[slot][Command.HEARTBEAT]
            error, state = int(heartbeat[0]), int(heartbeat[1])
            if not math.isnan(self._deadline_s[slot]):
                if state == AxisState.CLOSED_LOOP_CONTROL and error == 0:
                    self._deadline_s[slot] = math.nan
                elif now_s - self._deadline_s[slot] > 0:
                    budget_s = confirm_budget_s(self._config)
                    detail = f"; errors: {describe_errors(error)}" if error else ""
                    self._latch(
                        slot,
                        f"did not enter closed loop control within {budget_s:.2f} s "
                        f"(state {_state_name(state)}{detail})",
                    )
                continue
            if error:
                self._latch(slot, f"{describe_errors(error)} (axis {_state_name(state)})")
            elif state != AxisState.CLOSED_LOOP_CONTROL:
                self._latch(
                    slot,
                    f"left closed loop control without an error (now {_state_name(state)}): "
                    "rebooted, or disarmed by another master",
                )
                self._untrusted[slot] = True

    def _latch(self, slot: int, reason: str) -> None:
        self._fault[slot] = reason
        self._armed[slot] = False
        self._stopped[slot] = True
        self._deadline_s[slot] = math.nan

    def _measured_turns(self, slot: int, now_s: float) -> float:
        """The axis's position now, from a fresh estimate (requested by RTR if needed)."""
        seen = self._seen_s[slot].get(Command.GET_ENCODER_ESTIMATES)
        if seen is None or now_s - seen > self._config.timeout_s or self._untrusted[slot]:
            before = self._seq(slot, Command.GET_ENCODER_ESTIMATES)
            self._send(slot, Command.GET_ENCODER_ESTIMATES, rtr=True)
            got = self._wait(
                lambda: self._seq(slot, Command.GET_ENCODER_ESTIMATES) != before,
                _reply_budget_s(self._config),
            )
            if not got:
                raise DeviceMissingError(
                    f"{self._slots[slot].label}: no encoder estimate from node {self._ids[slot]}"
                )
            self._refresh(now_s)
        return float(self._latest[slot][Command.GET_ENCODER_ESTIMATES][0])

    def _enable(self, slot: int, now_s: float) -> None:
        """Mode, input from the measured state, closed loop; confirmed later (lock held)."""
        control = self._control[slot]
        self._send(slot, Command.CLEAR_ERRORS, 0)
        self._send(slot, Command.SET_CONTROLLER_MODE, control, InputMode.PASSTHROUGH)
        if control is ControlMode.POSITION_CONTROL:
            self._hold_turns[slot] = self._measured_turns(slot, now_s)
        self._send_goal(slot, None)
        self._send(slot, Command.SET_AXIS_STATE, AxisState.CLOSED_LOOP_CONTROL)
        self._armed[slot] = True
        self._stopped[slot] = False
        self._deadline_s[slot] = now_s + confirm_budget_s(self._config)

    def _send(self, slot: int, command: Command, *values: float, rtr: bool = False) -> bool:
        """Send one frame to a slot's axis; ``False`` (and counted) if python-can refused."""
        bus = self._can
        if bus is None:
            return False
        spec = MESSAGES[command]
        message = can.Message(
            arbitration_id=arbitration_id(self._ids[slot], command),
            is_extended_id=False,
            is_remote_frame=rtr,
            dlc=spec.length if rtr else None,
            data=None if rtr else encode(command, *values),
        )
        try:
            bus.send(message)
        except (can.CanError, OSError, ValueError):
            self.send_failures += 1
            return False
        return True


def _state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"state {state}"
