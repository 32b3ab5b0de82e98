"""CiA 402 drives on one CAN bus as a :class:`~herdsman.drivers.bus.DeviceBus` (canopen).

The drives speak python-can frames through the canopen package.

One slot is one drive is one axis; its node id is the device id and its ``model`` names
its EDS (:mod:`herdsman.drivers.canopen.eds`). The python-can bus is opened with the team file's
``interface``, channel (``port``) and bit rate, always explicitly (``can.Bus()`` with no
arguments would read ``~/can.conf`` and the environment), or taken from the ``port`` the
emulator hands over. One canopen ``Network`` and one Notifier per bus; per drive a
``BaseNode402`` for SDO and NMT, with this driver's own PDO, heartbeat and EMCY handlers.

Boot (:meth:`CanOpenBus.open`): NMT reset communication to every drive and wait for the
boot-ups (the drive is then PRE-OPERATIONAL with its communication objects at their
defaults); check device type 0x1000 (profile 402, the EDS's value) and identity 0x1018
(vendor, product code against the EDS; revision major ≥ ``min_firmware``); read the unit
objects (feed constant 0x6092, rated torque 0x6076, max profile velocity 0x607F, max
torque 0x6072); configure by SDO: heartbeat producer 0x1017, modes of operation 0x6060
(position 1, velocity 3, current → torque 4), quick stop option 0x605A = 6, abort
connection option 0x6007 = 3, and the PDOs (CiA 301 order: invalidate, clear, map, count,
type, validate):

    =====  ======  ===========================================  =====================
    PDO    COB-ID  mapped objects                               transmission
    =====  ======  ===========================================  =====================
    RPDO1  0x200+n controlword 0x6040 + target 0x60FF / 0x607A   asynchronous (255),
                   / 0x6071 (per mode)                          deadline = watchdog_s
    TPDO1  0x180+n statusword 0x6041 + position actual 0x6064    synchronous (1)
    TPDO2  0x280+n velocity actual 0x606C + torque actual 0x6077 synchronous (1)
    =====  ======  ===========================================  =====================

(the four actual values are 12 bytes: two classic CAN frames). Then NMT start.

Cycle: :meth:`write` sends one RPDO per drive (applied on receipt, as profile modes are);
:meth:`read` sends one SYNC and waits up to ``timeout_s`` for both TPDOs of every drive.
One SYNC per read rather than a free-running SYNC producer: sampling is then tied to the
control cycle whatever clock drives it (wall time, or the emulator's faster-than-real
time), and a TPDO that does not answer this SYNC is known missing at once. A drive whose
TPDOs are missing or malformed is ``ok = False`` (never a value); after
``missed_reads_to_fault`` such reads in a row the driver stops waiting for it. The cycle's
frames are handled a cycle at a time (:mod:`~herdsman.drivers.canopen.cycle`): the read
receives in the control thread itself, first what came since the last read (heartbeats,
EMCYs; TPDOs too late for their SYNC are dropped), then the SYNC's answer, and decodes the
TPDOs in one pass; a receiving thread runs only while drives are configured (canopen's SDO
client waits for it) and to drain the queue when nobody reads
(:mod:`~herdsman.drivers.can_reception`).

Boot-up: a node must send its boot-up message on entering PRE-OPERATIONAL after the reset
(CiA 301). One that answers SDO without it may not have reset; by default it is accepted
with a warning (everything the cycle uses is written explicitly anyway); with the bus key
``require_boot_up = true`` it is refused (:class:`DeviceMismatchError`).

Health the driver latches (until :meth:`rearm`):

* EMCY (0x80 + n) classified as a fault (see :mod:`~herdsman.drivers.canopen.supervision`:
  the bus's ``emcy`` table by code or range, else a fault when the drive's statusword shows
  FAULT): ``"EMCY 0x4310 (excess temperature, drive), error register 0x09"``; 0x0000
  (error reset) is ignored;
* a statusword in FAULT, or a drive that left OPERATION ENABLED on its own;
* heartbeat consumer: canopen does not enforce a timeout, this driver does: a drive whose
  last heartbeat is older than ``heartbeat_timeout_s`` is ``"no heartbeat for 0.12 s"``;
  a heartbeat whose NMT state is not OPERATIONAL is a fault too;
* a boot-up message after configuration: the drive restarted and lost its PDO mapping and
  mode. The driver faults it (it cannot know what the drive did meanwhile, and a reset
  incremental encoder moves the odometry's reference) and :meth:`rearm` re-configures it.

Warnings (logged, and handed out by :meth:`drain_warnings` for the robot's health events;
never latched): an EMCY from a drive that keeps working (e.g. 0x8120 CAN error passive on
a noisy bus, a manufacturer code 0xFFxx), or one the ``emcy`` table calls a warning; the
rising edge of statusword bit 7 (warning); a node without a boot-up message.

Command watchdog: RPDO1's event timer is the drive's deadline monitor (``watchdog_s``);
when RPDOs stop the drive quick-stops (0x6007 = 3) and sends EMCY 0x8250. A gap of
0.8 × ``watchdog_s`` in the driver's own writes, on the plant clock, is a stall of the
driver (:class:`~herdsman.drivers.canopen.supervision.RpdoGapMonitor`). Then that EMCY is a
warning ("this driver sent no command for 0.51 s; the drive quick-stopped and the next
RPDO re-enabled it"), QUICK STOP ACTIVE is expected, the heartbeat consumer timers start
again, and the next RPDO's "enable operation" takes the drive back to OPERATION ENABLED
(CiA 402 transition 16, quick stop option 6): no robot is faulted, ``watchdog_rearms``
counts it. Per phase of the loop (read → compute → write → advance):

    ========  ======================================  ==========================================
    stall in  how the driver sees it                  outcome
    ========  ======================================  ==========================================
    advance   the read's ``now_s`` − last write       recovered as above
    read      (its ``now_s`` was taken before) the    what the read saw (QUICK STOP ACTIVE,
              next write's ``now_s`` − last write     EMCY 0x8250) is held until that write:
                                                      recovered as above
    compute   the write's ``now_s`` − last write      recovered as above
    write     (its ``now_s`` was taken before) the    its RPDOs re-enable the drives late; the
              next read's ``now_s`` − last write      next read sees the gap: recovered as above
    ========  ======================================  ==========================================

An RPDO timeout without a gap (RPDOs lost on the bus) is a warning that says so, and the
QUICK STOP ACTIVE it brings latches "drive left OPERATION ENABLED" at the next write; a
drive whose reaction was FAULT (no 0x6007, or a drive that faults on it) is faulted and
needs a re-arm, stall or not.

Stops (``[hardware] stop``): a CiA 402 quick stop is not "torque off", so
``"torque_off"`` sends Shutdown (0x06: OPERATION ENABLED → READY TO SWITCH ON, power stage
off, the shaft coasts) and ``"zero_goal"`` sends Quick stop (0x02) with quick stop option
6: the drive brakes on its quick stop ramp and stays in QUICK STOP ACTIVE, energised,
holding zero velocity. Both go in the RPDO, twice (an RPDO has no reply), and are repeated
every cycle until re-armed. Re-arm: fault reset (controlword bit 7 rising edge) where the
drive is in FAULT, re-configuration where it restarted, then Shutdown → Switch on →
Enable operation (bounded in time) with targets from the measured state.

Units: position units and velocity units (position units per second) per the feed
constant 0x6092 (position units per output-shaft turn); torque in per-mille of the rated
torque 0x6076. SI only at the :class:`~herdsman.drivers.bus.DeviceBus` interface.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterable, Sequence
from functools import partial
from typing import Any, ClassVar, Final

import can
import canopen
import numpy as np
from canopen.profiles.p402 import BaseNode402

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import BusBase, BusSample, GoalKind, SlotSpec
from herdsman.drivers.can_frames import FrameData
from herdsman.drivers.can_reception import CanReception
from herdsman.drivers.canopen.codec import FrameError, decode_emcy, decode_heartbeat
from herdsman.drivers.canopen.cycle import TARGET_OBJECT, PdoCycle, wrap32
from herdsman.drivers.canopen.eds import (
    EdsInfo,
    eds_info,
    object_dictionary,
    pdo_entry,
    resolve_eds,
)
from herdsman.drivers.canopen.health import ENABLE_GRACE_READS, OPERATIONAL, DriveHealth
from herdsman.drivers.canopen.objects import (
    COB,
    CONTROL_CHANGE_SET_IMMEDIATELY,
    CONTROL_NEW_SET_POINT,
    EMCY_BASE,
    MODE_OF_OPERATION,
    Command,
    DriveState,
    NmtCommand,
    Obj,
    OperationMode,
    drive_state,
)
from herdsman.drivers.canopen.sdo import SdoAccess
from herdsman.drivers.canopen.setup import (
    DriveInfo,
    configure_drive,
    fault_reset,
    identify,
    mismatch,
    step_state,
)
from herdsman.drivers.canopen.supervision import EmcyPolicy, RpdoGapMonitor
from herdsman.drivers.errors import (
    BusOpenError,
    BusTimeoutError,
    DeviceFaultError,
    DeviceMismatchError,
    DeviceMissingError,
    DeviceRefusedError,
    DriverError,
    UnknownModelError,
)

__all__ = ["CanOpenBus", "DriveInfo"]

_BOOT_UP: Final = 0x00


class CanOpenBus(BusBase):
    """CiA 402 drives on one CAN bus; see the module docstring.

    A python-can error on send or receive, a closed channel, or a controller that reports
    bus-off or error-passive is a lost transport
    (:class:`~herdsman.drivers.errors.BusLostError` from ``read``/``write``).

    Args:
        config: The bus table (interface, channel, bit rate, SDO timeout, heartbeat timeout,
            retries).
        slots: The drives, in slot order.
        settings: The ``[hardware]`` table (watchdog, stop, missed reads).
        port: An open ``can.BusABC`` to use instead of opening one, or ``None``.

    Attributes:
        watchdog_rearms: Cycles after a driver stall whose RPDO re-enabled quick-stopped
            drives.
        failed_stops: Stop requests that could not be sent (the drive's deadline monitor
            stops it then).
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
        super().__init__(config, slots, settings=settings)
        self._given_bus = port
        self._can: can.BusABC | None = None
        self._network: canopen.Network | None = None
        n = len(self._slots)
        labels = [slot.label for slot in self._slots]
        self._ids = [int(slot.device_id) for slot in self._slots]
        self._modes = [MODE_OF_OPERATION[str(slot.mode)] for slot in self._slots]
        self._nodes: list[BaseNode402] = []
        self._info: list[DriveInfo] = []
        self._sdo = SdoAccess(labels)
        self._gaps = RpdoGapMonitor(settings.watchdog_s)
        self._health = DriveHealth(
            labels,
            emcy_policy=EmcyPolicy.from_config(config),
            gaps=self._gaps,
            heartbeat_timeout_s=config.heartbeat_timeout_s,
            missed_reads_to_fault=settings.missed_reads_to_fault,
        )
        self._pdos = PdoCycle(self._ids, self._modes)
        self._misses = [0] * n
        self._set_point_toggle = False
        self._sync_frame = can.Message(
            arbitration_id=COB.SYNC, data=FrameData(), is_extended_id=False
        )
        self._reception = CanReception(self._on_frame, name=f"CAN receive '{config.name}'")
        self._canopen_listeners: list[Any] = []
        # COB-ID → this driver's own handler (heartbeats, EMCYs), for frames it receives.
        self._own_handlers: dict[int, Any] = {}
        # Written by whichever thread receives (under _rx): heartbeats, boot-ups, EMCYs.
        self._rx = threading.Lock()
        self._heartbeats = [0] * n
        self._bootups = [0] * n
        self._nmt_state = [-1] * n
        self._emcy: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        self._boot_event = [threading.Event() for _ in range(n)]
        self._undecodable = 0
        self.watchdog_rearms = 0

    # -- DeviceBus: identity -------------------------------------------------------------

    @property
    def drives(self) -> tuple[DriveInfo, ...]:
        """What each drive reported at :meth:`open`, in slot order."""
        return tuple(self._info)

    @property
    def bad_frames(self) -> int:
        """Frames on a drive's PDO, heartbeat or EMCY id that did not decode."""
        return self._pdos.bad_frames + self._undecodable

    def slot_label(self, slot: int) -> str:
        """``"<bus> node <n>"``."""
        return f"{self._config.name} node {self._ids[slot]}"

    # -- open and boot --------------------------------------------------------------------

    def _open_can(self) -> can.BusABC:
        if self._given_bus is not None:
            given: can.BusABC = self._given_bus
            return given
        config = self._config
        if config.interface is None:
            raise BusOpenError(f"bus '{self.name}': a CAN bus needs its python-can interface")
        try:
            # Interface, channel and bit rate always explicit: never from ~/can.conf or env.
            return can.Bus(
                interface=config.interface, channel=config.port, bitrate=config.baud_rate
            )
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as err:
            raise BusOpenError(
                f"bus '{self.name}': cannot open CAN channel {config.port!r} on interface "
                f"{config.interface!r} at {config.baud_rate} bit/s: {err}"
            ) from err

    def _open(self) -> None:
        """Open the bus, boot every drive, check and configure it (see the module doc).

        Raises:
            BusOpenError: the CAN channel cannot be opened.
            DeviceMissingError: drives that do not answer (all of them named).
            DeviceMismatchError: drives that are not what the team file says.
            UnknownModelError: a model that names no EDS.
            DeviceRefusedError: a drive refused its configuration.
        """
        # A bus reopened after a lost transport starts from no nodes.
        self._nodes = []
        self._own_handlers = {}
        self._can = self._open_can()
        network = canopen.Network(self._can)
        self._network = network
        problems: list[str] = []
        infos: list[EdsInfo] = []
        for slot, spec in enumerate(self._slots):
            try:
                path = resolve_eds(spec.model)
                infos.append(eds_info(path))
            except UnknownModelError as err:
                problems.append(f"{spec.label}: {err}")
                continue
            node_id = self._ids[slot]
            # Ours first: canopen's own heartbeat/EMCY handlers raise on malformed frames
            # and would keep these from running.
            on_heartbeat = partial(self._on_heartbeat, slot)
            on_emcy = partial(self._on_emcy, slot)
            network.subscribe(COB.HEARTBEAT + node_id, on_heartbeat)
            network.subscribe(EMCY_BASE + node_id, on_emcy)
            self._own_handlers[COB.HEARTBEAT + node_id] = on_heartbeat
            self._own_handlers[EMCY_BASE + node_id] = on_emcy
            node = BaseNode402(node_id, object_dictionary(path, node_id))  # type: ignore[no-untyped-call]
            node.sdo.RESPONSE_TIMEOUT = self._config.timeout_s
            node.sdo.MAX_RETRIES = self._config.retries
            network.add_node(node)
            self._nodes.append(node)
        if problems:
            raise self._bus_error(UnknownModelError, problems)
        # canopen's own dispatch (NMT, SDO, the handlers above) gets every frame that is
        # not a TPDO; the TPDOs are the cycle's (see read).
        self._canopen_listeners = list(network.listeners)
        self._sdo.nodes = self._nodes
        self._pdos.build([node.object_dictionary for node in self._nodes])
        self._reception.start(self._can)
        with self._reception.serving():
            self._boot(infos)

    def _boot(self, infos: Sequence[EdsInfo]) -> None:
        """Reset, identify and configure every drive (frames received meanwhile)."""
        for slot in range(self.n_slots):
            self._boot_event[slot].clear()
            self._send_nmt(NmtCommand.RESET_COMMUNICATION, self._ids[slot])
        deadline = time.monotonic() + self._boot_timeout_s()
        for event in self._boot_event:
            event.wait(max(0.0, deadline - time.monotonic()))
        missing: list[str] = []
        mismatched: list[str] = []
        drives: list[DriveInfo] = []
        no_boot_up: list[int] = []
        for slot, spec in enumerate(self._slots):
            booted = self._boot_event[slot].is_set()
            try:
                info = identify(self._ids[slot], infos[slot], partial(self._sdo.read, slot))
            except (BusTimeoutError, DeviceRefusedError) as err:
                missing.append(f"{spec.label}: {err}" + ("" if booted else " (no boot-up)"))
                continue
            problem = mismatch(spec, info)
            if problem:
                mismatched.append(f"{spec.label}: {problem}")
            if not booted:
                no_boot_up.append(slot)
            drives.append(info)
        silent_boot = (
            f"answered SDO but sent no boot-up message within {self._boot_timeout_s():.2f} s "
            "of NMT reset communication (CiA 301: a node sends one on entering "
            "PRE-OPERATIONAL)"
        )
        if self._config.require_boot_up:
            mismatched.extend(
                f"{self._slots[slot].label}: {silent_boot} and require_boot_up is set"
                for slot in no_boot_up
            )
        if missing:
            raise self._bus_error(
                DeviceMissingError, missing, f"{self._config.interface} {self._config.port}"
            )
        if mismatched:
            raise self._bus_error(DeviceMismatchError, mismatched)
        self._info = drives
        self._pdos.scale(drives)
        for slot in no_boot_up:
            # It may not have reset: everything the cycle uses is written explicitly below.
            self._health.warn(slot, f"{silent_boot}; accepted (set require_boot_up to refuse it)")
        for slot in range(self.n_slots):
            self._configure(slot)

    def _boot_timeout_s(self) -> float:
        # A drive resetting its communication answers within milliseconds; allow the SDO
        # budget of a few transactions so a loaded machine does not lose a boot-up.
        return max(0.5, 10.0 * self._config.timeout_s)

    def _send_nmt(self, command: int, node_id: int) -> None:
        assert self._network is not None
        self._network.send_message(COB.NMT, bytes((command, node_id)))

    def _heartbeat_ms(self) -> int:
        # The bus's heartbeat_period_s, else three heartbeats per consumer timeout: one lost
        # frame is not a fault.
        return max(1, int(self._config.node_heartbeat_period_s * 1000.0 + 1e-9))

    def _configure(self, slot: int) -> None:
        """SDO configuration of one drive, then NMT start (frames received meanwhile)."""
        node_id = self._ids[slot]
        od = self._nodes[slot].object_dictionary
        mode = self._modes[slot]
        configure_drive(
            partial(self._sdo.read, slot),
            partial(self._sdo.write, slot),
            label=self._slots[slot].label,
            node_id=node_id,
            od=od,
            eds=self._info[slot].eds,
            mode=mode,
            target=pdo_entry(od, TARGET_OBJECT[mode]),
            tpdo_layouts=self._pdos.tpdo_layouts[slot],
            heartbeat_ms=self._heartbeat_ms(),
            watchdog_ms=math.ceil(self._settings.watchdog_s * 1000.0),
        )
        health = self._health
        with self._rx:
            health.seen_bootups[slot] = self._bootups[slot]
            self._nmt_state[slot] = -1
        self._send_nmt(NmtCommand.START, node_id)
        health.configured[slot] = True
        self._pdos.last_raw_position[slot] = None
        self._misses[slot] = 0
        health.heartbeat_s[slot] = math.nan

    # -- receive side ------------------------------------------------------------------------

    def _on_frame(self, message: can.Message) -> None:
        """A frame received outside a read: a TPDO is late for its SYNC, the rest as below."""
        if not (message.is_error_frame or message.is_remote_frame) and self._pdos.is_tpdo(
            message.arbitration_id
        ):
            return  # never a value
        self._on_other_frame(message)

    def _on_other_frame(self, message: can.Message) -> None:
        """A frame that is no TPDO: heartbeats and EMCYs to this driver, the rest to canopen.

        canopen's own heartbeat and EMCY consumers keep state this driver never reads, so
        they are passed by; its SDO client and NMT master get everything else, as its
        Notifier listener would hand it (error and remote frames dropped).
        """
        if not (message.is_error_frame or message.is_remote_frame):
            handler = self._own_handlers.get(message.arbitration_id)
            if handler is not None:
                handler(message.arbitration_id, message.data, message.timestamp)
                return
        for listener in self._canopen_listeners:
            listener(message)

    def _on_heartbeat(self, slot: int, can_id: int, data: bytes, timestamp: float) -> None:
        try:
            state = decode_heartbeat(data)
        except FrameError:
            with self._rx:
                self._undecodable += 1
            return
        with self._rx:
            self._heartbeats[slot] += 1
            self._nmt_state[slot] = state
            if state == _BOOT_UP:
                self._bootups[slot] += 1
        if state == _BOOT_UP:
            self._boot_event[slot].set()

    def _on_emcy(self, slot: int, can_id: int, data: bytes, timestamp: float) -> None:
        try:
            message = decode_emcy(data)
        except FrameError:
            with self._rx:
                self._undecodable += 1
            return
        with self._rx:
            self._emcy[slot].append((message.code, message.register))

    # -- cycle ---------------------------------------------------------------------------------

    def drain_warnings(self) -> list[tuple[int, str]]:
        """Warnings since the last drain, oldest first: ``(slot, text)``.

        A warning is something a drive reported while it goes on working (an EMCY the
        drive did not stop for, statusword bit 7, a missing boot-up message); it is logged
        and never latched. The hardware plant records each as a health event of the slot's
        robot (:meth:`~herdsman.controller.hal.health.RobotHealth.warn`).
        """
        return self._health.drain_warnings()

    def read(self, now_s: float) -> BusSample:
        """SYNC, then both TPDOs of every drive; missing or malformed ones are ``ok = False``.

        Raises:
            BusLostError: the CAN channel is closed, bus-off or error-passive, or a send or
                receive failed with a python-can error.
        """
        n = self.n_slots
        health = self._health
        threshold = self._settings.missed_reads_to_fault
        configured = health.configured
        misses = self._misses
        expected = [configured[slot] and misses[slot] < threshold for slot in range(n)]
        self._check_bus_state()
        frames = self._receive_cycle(expected)
        with self._rx:
            heartbeats = list(self._heartbeats)
            bootups = list(self._bootups)
            nmt_state = list(self._nmt_state)
            emcys = self._emcy
            if any(emcys):
                self._emcy = [[] for _ in range(n)]
            else:
                emcys = [[]] * n  # none queued: nothing to take (the queues stay live)
        stalled = self._gaps.on_read(now_s)
        pdos = self._pdos
        ok, statuswords, position_units, velocity_units, torque_permille = pdos.decode(
            frames, configured
        )
        health.check_cycle(now_s, statuswords, emcys, heartbeats, bootups, nmt_state, stalled)
        for slot in range(n):
            misses[slot] = 0 if ok[slot] else misses[slot] + 1
        position = pdos.positions(position_units, ok)
        # A slot that is not ok keeps 0 units: velocity and effort 0, as before.
        velocity = [v * r for v, r in zip(velocity_units, pdos.rad_per_unit, strict=True)]
        effort = [t * k for t, k in zip(torque_permille, pdos.n_m_per_permille, strict=True)]
        return BusSample(
            position_rad=np.array(position, dtype=float),
            velocity_rad_s=np.array(velocity, dtype=float),
            effort_n_m=np.array(effort, dtype=float),
            ok=np.array(ok, dtype=bool),
            fault=tuple(health.fault),
        )

    def _receive_cycle(self, expected: list[bool]) -> list[Any]:
        """The SYNC and its TPDOs, received in this thread (see :mod:`.cycle`).

        Raises:
            BusLostError: the channel is closed, or a send or receive failed.
        """
        network, bus = self._network, self._can
        if network is None or bus is None:
            if self.is_open:
                raise self._lost_error("bus closed")
            return [None] * (2 * self.n_slots)
        sync = self._sync_frame

        def send_sync() -> bool:
            self._send_frame(network, sync)
            return True

        try:
            with self._reception.receiving():
                self._reception.check()
                return self._pdos.receive_tpdos(
                    bus,
                    expected,
                    send_sync=send_sync,
                    other=self._on_other_frame,
                    budget_s=self._config.timeout_s,
                )
        except (can.CanError, OSError, RuntimeError) as err:
            if not self.is_open:
                return [None] * (2 * self.n_slots)
            raise self._lost_error("bus closed" if isinstance(err, RuntimeError) else err) from err

    def write(self, kind: Int8Array, goal: FloatArray, now_s: float) -> None:
        """One RPDO per drive: enable operation + target, or the stop command if stopped.

        Raises:
            BusLostError: the CAN channel is closed, bus-off, or its send fails.
        """
        if self._network is None:
            if self.is_open:
                raise self._lost_error("bus closed")
            return
        if not self._info:
            return
        health = self._health
        stall_ended = self._gaps.on_write(now_s)
        if stall_ended:
            # The drives' deadline monitors quick-stopped them; this RPDO re-enables them.
            self.watchdog_rearms += 1
            for slot, stopped in enumerate(health.stopped):
                if not stopped:
                    health.grace[slot] = ENABLE_GRACE_READS
        held = health.held
        for slot, reason in enumerate(held):
            if reason:
                # What only a stall would have explained, and there was none: a fault.
                held[slot] = ""
                if not stall_ended:
                    health.latch(slot, reason)
        units = self._goal_units(kind, goal)
        self._set_point_toggle = not self._set_point_toggle
        self._send_rpdos(range(self.n_slots), units)

    def _goal_units(self, kind: Int8Array, goal: FloatArray) -> list[int]:
        """SI goals → device units, clamped (:meth:`.cycle.PdoCycle.goal_units`)."""
        return self._pdos.goal_units(kind, goal)

    def _check_bus_state(self) -> None:
        """Raise the controller's bus-off or error-passive state as a lost transport.

        Raises:
            BusLostError: the CAN controller is bus-off or error-passive.
        """
        bus = self._can
        if bus is None:
            if self.is_open:
                raise self._lost_error("bus closed")
            return
        state = bus.state
        if state is can.BusState.ERROR:
            raise self._lost_error("bus-off")
        if state is can.BusState.PASSIVE:
            raise self._lost_error("error-passive")

    def _send_frame(self, network: canopen.Network, frame: can.Message) -> None:
        """Send a prebuilt frame the way ``Network.send_message`` sends a new one.

        Raises:
            RuntimeError: the network has no bus (closed).
            can.CanError: the send failed.
        """
        bus = network.bus
        if bus is None:
            raise RuntimeError("Not connected to CAN bus")
        with network.send_lock:
            bus.send(frame)

    def _send_rpdos(self, slots: Iterable[int], units: Sequence[int]) -> None:
        """The RPDOs of ``slots``, packed and sent back to back under one send lock.

        python-can sends one frame per call (it has no batch send); the lock is taken
        once for the whole batch, so a stop from another thread goes out between two
        cycles' batches, never inside one and never into a half-written frame.
        """
        network = self._network
        assert network is not None
        bus = network.bus
        if bus is None:
            raise RuntimeError("Not connected to CAN bus")
        health = self._health
        stop_word = int(
            Command.SHUTDOWN if self._settings.stop == "torque_off" else Command.QUICK_STOP
        )
        enable_word = int(Command.ENABLE_OPERATION)
        # Profile position takes a set-point on a rising edge of bit 4 (with bit 5: at
        # once), so the edge comes every second cycle.
        position_word = enable_word | CONTROL_CHANGE_SET_IMMEDIATELY
        if self._set_point_toggle:
            position_word |= CONTROL_NEW_SET_POINT
        configured, stopped, fault = health.configured, health.stopped, health.fault
        pdos = self._pdos
        is_position, frames, packs = pdos.is_position_list, pdos.rpdo_frames, pdos.rpdo_pack
        send = bus.send
        with network.send_lock:
            for slot in slots:
                if not configured[slot]:
                    continue
                if stopped[slot] or fault[slot]:
                    word = stop_word
                elif is_position[slot]:
                    word = position_word
                else:
                    word = enable_word
                frame = frames[slot]
                try:
                    packs[slot](frame.data, 0, word, units[slot])
                except struct.error as err:
                    raise FrameError(
                        f"PDO values {(word, units[slot])} do not fit the layout: {err}"
                    ) from err
                try:
                    send(frame)
                except (can.CanError, OSError) as err:
                    if self.is_transport_error(err):
                        raise self._lost_error(err) from err

    def stop_slots(self, slots: np.ndarray) -> None:
        """Stop some drives; they get the stop command every cycle until re-armed. Never raises."""
        chosen = [int(s) for s in slots]
        for slot in chosen:
            self._health.stopped[slot] = True
        if self._network is None or not self._info:
            return
        try:
            stop_goal = np.full(self.n_slots, GoalKind.STOP, dtype=np.int8)
            units = self._goal_units(stop_goal, np.zeros(self.n_slots))
            # Twice: an RPDO has no reply, so one lost frame would go unseen.
            for _ in range(2):
                self._send_rpdos(chosen, units)
        except Exception:  # stopping must never raise: the drive's deadline monitor backs it up
            self.failed_stops += 1

    # -- activation and re-arm -------------------------------------------------------------

    def activate(self, now_s: float) -> None:
        """Enable every drive from its measured state (targets first, then the state machine).

        Raises:
            DeviceFaultError: a drive is in FAULT (re-arm it).
            DriverError: a drive refused or did not reach OPERATION ENABLED in time.
            BusLostError: the transport failed meanwhile (the CAN interface went down).
        """
        try:
            with self._reception.serving():
                for slot in range(self.n_slots):
                    if self._health.fault[slot]:
                        continue
                    self._enable(slot)
            self._after_enable(np.arange(self.n_slots), now_s)
        except Exception as err:
            if isinstance(err, DriverError) or not self.is_transport_error(err):
                raise
            raise self._lost_error(err) from err

    def _after_enable(self, slots: np.ndarray, now_s: float) -> None:
        units = self._goal_units(
            np.full(self.n_slots, GoalKind.STOP, dtype=np.int8), np.zeros(self.n_slots)
        )
        fault = self._health.fault
        self._send_rpdos([int(s) for s in slots if not fault[int(s)]], units)
        self._gaps.reset(now_s)

    def _enable_timeout_s(self) -> float:
        return max(0.5, 20.0 * self._config.timeout_s)

    def _enable(self, slot: int) -> None:
        label = self._slots[slot].label
        mode = self._modes[slot]
        pdos = self._pdos
        position = self._sdo.read(slot, Obj.POSITION_ACTUAL)
        signed = wrap32(position)
        pdos.last_position_rad[slot] = (
            pdos.position_units[slot] if pdos.last_raw_position[slot] is not None else signed
        ) * pdos.rad_per_unit[slot]
        if mode == OperationMode.PROFILE_POSITION:
            self._sdo.write(slot, Obj.TARGET_POSITION, 0, signed)
        else:
            self._sdo.write(slot, TARGET_OBJECT[mode], 0, 0)
        state = drive_state(self._sdo.read(slot, Obj.STATUSWORD))
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            raise DeviceFaultError(f"{label}: drive in FAULT; re-arm it")
        steps = (
            (Command.SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
            (Command.SWITCH_ON, DriveState.SWITCHED_ON),
            (Command.ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        )
        if state is DriveState.QUICK_STOP_ACTIVE:
            self._command(slot, Command.DISABLE_VOLTAGE, DriveState.SWITCH_ON_DISABLED)
        for command, reached in steps:
            self._command(slot, command, reached)
        self._health.stopped[slot] = False
        self._health.grace[slot] = ENABLE_GRACE_READS

    def _command(self, slot: int, command: Command, reached: DriveState) -> None:
        step_state(
            partial(self._sdo.read, slot),
            partial(self._sdo.write, slot),
            self._slots[slot].label,
            command,
            reached,
            self._enable_timeout_s(),
        )

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """Fault reset (or re-configure a restarted drive), then enable from the measured state.

        Raises:
            DeviceMissingError: a drive does not answer.
            DeviceFaultError: it is still in FAULT after the fault reset.
            DriverError: it refused its configuration or did not enable in time.
        """
        chosen = [int(s) for s in slots]
        health = self._health
        with self._reception.serving():
            for slot in chosen:
                label = self._slots[slot].label
                try:
                    statusword = self._sdo.read(slot, Obj.STATUSWORD)
                    with self._rx:
                        nmt_state = self._nmt_state[slot]
                    if not health.configured[slot] or nmt_state not in (-1, OPERATIONAL):
                        self._configure(slot)
                    state = drive_state(statusword)
                    if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                        fault_reset(
                            partial(self._sdo.read, slot),
                            partial(self._sdo.write, slot),
                            label,
                            self._enable_timeout_s(),
                        )
                except BusTimeoutError as err:
                    raise DeviceMissingError(f"{label}: {err}") from err
                health.forget(slot)
                with self._rx:
                    self._emcy[slot].clear()
                self._enable(slot)
                self._misses[slot] = 0
                health.heartbeat_s[slot] = now_s
        self._after_enable(np.array(chosen, dtype=np.intp), now_s)

    def _release(self) -> None:
        """Stop the receiving thread and release the CAN channel."""
        self._reception.stop()
        self._network = None
        bus, self._can = self._can, None
        if bus is not None:
            bus.shutdown()
