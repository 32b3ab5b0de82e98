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
``missed_reads_to_fault`` such reads in a row the driver stops waiting for it.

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

import contextlib
import logging
import math
import threading
import time
from collections.abc import Iterable, Sequence
from functools import partial
from typing import Any, ClassVar, Final

import can
import canopen
import numpy as np
from canopen.profiles.p402 import BaseNode402
from canopen.sdo.base import SdoVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import BusBase, BusSample, GoalKind, ReceiveListener, SlotSpec
from herdsman.drivers.canopen.codec import (
    FrameError,
    PdoLayout,
    decode_emcy,
    decode_heartbeat,
)
from herdsman.drivers.canopen.eds import (
    EdsInfo,
    eds_info,
    object_dictionary,
    pdo_entry,
    resolve_eds,
)
from herdsman.drivers.canopen.objects import (
    COB,
    CONTROL_CHANGE_SET_IMMEDIATELY,
    CONTROL_NEW_SET_POINT,
    EMCY_BASE,
    MODE_OF_OPERATION,
    NMT_STATE_NAMES,
    STATUS_WARNING,
    Command,
    DriveState,
    NmtCommand,
    Obj,
    OperationMode,
    describe_emcy,
    describe_sdo_abort,
    drive_state,
)
from herdsman.drivers.canopen.setup import (
    PDO_VALID_OFF,
    DriveInfo,
    fault_reset,
    identify,
    map_pdo,
    mismatch,
    step_state,
)
from herdsman.drivers.canopen.supervision import RPDO_TIMEOUT, EmcyPolicy, RpdoGapMonitor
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

_LOG = logging.getLogger(__name__)

_TAU: Final = 2.0 * math.pi
_OPERATIONAL: Final = 0x05
_BOOT_UP: Final = 0x00
_QUICK_STOP_HOLD: Final = 6  # 0x605A: quick stop ramp, stay in QUICK STOP ACTIVE
_ABORT_QUICK_STOP: Final = 3  # 0x6007: on a communication abort, quick stop
_ENABLE_GRACE_READS: Final = 3
_NOTIFIER_CYCLE_S: Final = 0.02  # how long closing may wait for the notifier thread
_SYNCHRONOUS_EVERY_SYNC: Final = 1
_ASYNCHRONOUS: Final = 255
_TARGET_OBJECT: Final = {
    OperationMode.PROFILE_VELOCITY: Obj.TARGET_VELOCITY,
    OperationMode.PROFILE_POSITION: Obj.TARGET_POSITION,
    OperationMode.PROFILE_TORQUE: Obj.TARGET_TORQUE,
}
_GOAL_KIND: Final = {
    OperationMode.PROFILE_VELOCITY: GoalKind.VELOCITY,
    OperationMode.PROFILE_POSITION: GoalKind.POSITION,
    OperationMode.PROFILE_TORQUE: GoalKind.EFFORT,
}
_INT32: Final = 2**31


class _FrameData(bytearray):
    """The data buffer of a prebuilt frame; its deep copy is a plain ``bytearray`` copy.

    python-can's virtual interface (tests and ``--emulate``) deep-copies every frame it
    sends, once per receiver, and ``copy.deepcopy`` of a ``bytearray`` takes the generic
    ``__reduce_ex__`` path, which costs more than the rest of the send. Interfaces to real
    hardware serialise the data in ``send`` and never copy it: nothing changes there.
    """

    def __deepcopy__(self, memo: dict[int, Any]) -> bytearray:
        return bytearray(self)


def _wrap32(value: int) -> int:
    return (value + _INT32) % (2 * _INT32) - _INT32


class CanOpenBus(BusBase):
    """CiA 402 drives on one CAN bus; see the module docstring.

    A python-can error on send (or one that ended the receiving thread), a closed channel,
    or a controller that reports bus-off or error-passive is a lost transport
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
        bad_frames: Frames on a drive's PDO, heartbeat or EMCY id that did not decode.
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
        self._ids = [int(slot.device_id) for slot in self._slots]
        self._modes = [MODE_OF_OPERATION[str(slot.mode)] for slot in self._slots]
        self._nodes: list[BaseNode402] = []
        self._info: list[DriveInfo] = []
        # Per-slot state as plain lists: the cycle touches every slot one by one (one frame
        # each), and at 6-24 drives list indexing is cheaper than numpy's per-element access.
        self._fault = [""] * n
        self._stopped = [True] * n
        self._configured = [False] * n
        self._misses = [0] * n
        self._grace = [0] * n
        self._heartbeat_s = [math.nan] * n
        self._seen_heartbeats = [0] * n
        self._seen_bootups = [0] * n
        self._position_units = [0.0] * n
        self._last_raw_position: list[int | None] = [None] * n
        self._last_position_rad = [0.0] * n
        self._gaps = RpdoGapMonitor(settings.watchdog_s)
        self._emcy_policy = EmcyPolicy.from_config(config)
        # EMCYs the bus table does not classify, waiting for a statusword to tell whether
        # the drive stopped: (code, register, reads waited).
        self._undecided: list[list[tuple[int, int, int]]] = [[] for _ in range(n)]
        # A reason to fault a drive that only a stall of this driver would explain, held
        # until the next write says whether there was one ("" if none).
        self._held = [""] * n
        self._warning_bit = [False] * n
        self._warnings: list[tuple[int, str]] = []
        self._set_point_toggle = False
        # One can.Message per RPDO and one SYNC, built once (open): a cycle only rewrites
        # their data bytes (see _send_rpdos).
        self._rpdo_frames: list[can.Message] = []
        self._sync_frame = can.Message(
            arbitration_id=COB.SYNC, data=_FrameData(), is_extended_id=False
        )
        # Shared with the notifier thread (all under _rx):
        self._rx = threading.Condition()
        self._window = False
        self._expected = [False] * n
        self._pending = 0
        self._tpdo: list[list[bytes | None]] = [[None, None] for _ in range(n)]
        self._heartbeats = [0] * n
        self._bootups = [0] * n
        self._nmt_state = [-1] * n
        self._emcy: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        self._boot_event = [threading.Event() for _ in range(n)]
        self.watchdog_rearms = 0
        self.bad_frames = 0
        self._rpdo: list[PdoLayout] = []
        self._tpdo_of: dict[int, tuple[int, int]] = {}  # COB-ID -> (slot, TPDO number)
        self._canopen_listeners: list[Any] = []
        self._tpdo_layouts: list[tuple[PdoLayout, PdoLayout]] = []

    # -- DeviceBus: identity -------------------------------------------------------------

    @property
    def drives(self) -> tuple[DriveInfo, ...]:
        """What each drive reported at :meth:`open`, in slot order."""
        return tuple(self._info)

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
        self._tpdo_of = {}
        self._can = self._open_can()
        network = canopen.Network(self._can)
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE_S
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
            self._tpdo_of[COB.TPDO1 + node_id] = (slot, 0)
            self._tpdo_of[COB.TPDO2 + node_id] = (slot, 1)
            network.subscribe(COB.HEARTBEAT + node_id, partial(self._on_heartbeat, slot))
            network.subscribe(EMCY_BASE + node_id, partial(self._on_emcy, slot))
            node = BaseNode402(node_id, object_dictionary(path, node_id))  # type: ignore[no-untyped-call]
            node.sdo.RESPONSE_TIMEOUT = self._config.timeout_s
            node.sdo.MAX_RETRIES = self._config.retries
            network.add_node(node)
            self._nodes.append(node)
        if problems:
            raise self._bus_error(UnknownModelError, problems)
        # The Notifier (made by connect) gets one listener: ours, which forwards all but
        # the TPDOs to canopen's own.
        self._canopen_listeners = list(network.listeners)
        network.listeners = [ReceiveListener(self._on_frame)]  # type: ignore[list-item]
        network.connect()
        self._build_layouts()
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
                info = identify(self._ids[slot], infos[slot], partial(self._sdo_read, slot))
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
        self._scale_arrays()
        for slot in no_boot_up:
            # It may not have reset: everything the cycle uses is written explicitly below.
            self._warn(slot, f"{silent_boot}; accepted (set require_boot_up to refuse it)")
        for slot in range(self.n_slots):
            self._configure(slot)

    def _boot_timeout_s(self) -> float:
        # A drive resetting its communication answers within milliseconds; allow the SDO
        # budget of a few transactions so a loaded machine does not lose a boot-up.
        return max(0.5, 10.0 * self._config.timeout_s)

    def _send_nmt(self, command: int, node_id: int) -> None:
        assert self._network is not None
        self._network.send_message(COB.NMT, bytes((command, node_id)))

    def _build_layouts(self) -> None:
        self._rpdo = []
        self._rpdo_frames = []
        self._tpdo_layouts = []
        for slot, node in enumerate(self._nodes):
            od = node.object_dictionary
            target = pdo_entry(od, _TARGET_OBJECT[self._modes[slot]])
            rpdo = PdoLayout([pdo_entry(od, Obj.CONTROLWORD), target])
            self._rpdo.append(rpdo)
            self._rpdo_frames.append(
                can.Message(
                    arbitration_id=COB.RPDO1 + self._ids[slot],
                    data=_FrameData(rpdo.size),
                    is_extended_id=False,
                )
            )
            self._tpdo_layouts.append(
                (
                    PdoLayout([pdo_entry(od, Obj.STATUSWORD), pdo_entry(od, Obj.POSITION_ACTUAL)]),
                    PdoLayout(
                        [pdo_entry(od, Obj.VELOCITY_ACTUAL), pdo_entry(od, Obj.TORQUE_ACTUAL)]
                    ),
                )
            )

    # -- SDO helpers ------------------------------------------------------------------------

    def _sdo_entry(self, slot: int, index: int, subindex: int) -> SdoVariable:
        obj = self._nodes[slot].sdo[index]
        entry = obj if isinstance(obj, SdoVariable) else obj[subindex]
        assert isinstance(entry, SdoVariable)
        return entry

    def _sdo_read(self, slot: int, index: int, subindex: int = 0) -> int:
        """Upload one object (with the bus's retries).

        Raises:
            BusTimeoutError: no answer.
            DeviceRefusedError: an SDO abort.
        """
        label = self._slots[slot].label
        try:
            entry = self._sdo_entry(slot, index, subindex)
        except KeyError as err:
            raise DeviceRefusedError(
                f"{label}: the EDS has no object 0x{index:04X}:{subindex}"
            ) from err
        try:
            value = entry.raw
        except SdoAbortedError as err:
            raise DeviceRefusedError(
                f"{label}: reading 0x{index:04X}:{subindex}: {describe_sdo_abort(err.code)}"
            ) from err
        except SdoCommunicationError as err:
            raise BusTimeoutError(f"no SDO reply reading 0x{index:04X}:{subindex}") from err
        return int(value)

    def _sdo_write(self, slot: int, index: int, subindex: int, value: int) -> None:
        """Download one object (with the bus's retries).

        Raises:
            BusTimeoutError: no answer.
            DeviceRefusedError: an SDO abort.
        """
        label = self._slots[slot].label
        try:
            entry = self._sdo_entry(slot, index, subindex)
            entry.raw = value
        except KeyError as err:
            raise DeviceRefusedError(
                f"{label}: the EDS has no object 0x{index:04X}:{subindex}"
            ) from err
        except SdoAbortedError as err:
            raise DeviceRefusedError(
                f"{label}: writing 0x{index:04X}:{subindex} = {value}: "
                f"{describe_sdo_abort(err.code)}"
            ) from err
        except SdoCommunicationError as err:
            raise BusTimeoutError(
                f"{label}: no SDO reply writing 0x{index:04X}:{subindex}"
            ) from err

    def _scale_arrays(self) -> None:
        infos = self._info
        self._rad_per_unit = np.array([_TAU / info.feed_units_per_rev for info in infos])
        self._n_m_per_permille = np.array([info.rated_torque_n_m / 1000.0 for info in infos])
        modes = self._modes
        self._goal_kind = np.array([_GOAL_KIND[m] for m in modes], dtype=np.int8)
        self._is_position = np.array([m == OperationMode.PROFILE_POSITION for m in modes])
        self._is_torque = np.array([m == OperationMode.PROFILE_TORQUE for m in modes])
        velocity_limit = np.array([float(info.max_velocity_units) for info in infos])
        torque_limit = np.array([float(info.max_torque_permille) for info in infos])
        self._goal_high = np.where(
            self._is_torque,
            np.minimum(torque_limit, 32767.0),
            np.where(self._is_position, float(_INT32 - 1), np.minimum(velocity_limit, _INT32 - 1)),
        )
        self._goal_low = -self._goal_high
        self._units_per_goal = np.where(
            self._is_torque, 1.0 / self._n_m_per_permille, 1.0 / self._rad_per_unit
        )
        # The same as Python floats and bools, for the per-slot loops of the cycle.
        self._rad_per_unit_list: list[float] = self._rad_per_unit.tolist()
        self._n_m_per_permille_list: list[float] = self._n_m_per_permille.tolist()
        self._goal_kind_list: list[int] = self._goal_kind.tolist()
        self._is_position_list: list[bool] = self._is_position.tolist()
        self._units_per_goal_list: list[float] = self._units_per_goal.tolist()
        self._goal_low_list: list[float] = self._goal_low.tolist()
        self._goal_high_list: list[float] = self._goal_high.tolist()

    def _heartbeat_ms(self) -> int:
        # The bus's heartbeat_period_s, else three heartbeats per consumer timeout: one lost
        # frame is not a fault.
        return max(1, int(self._config.node_heartbeat_period_s * 1000.0 + 1e-9))

    def _configure(self, slot: int) -> None:
        """SDO configuration of one drive, then NMT start (lock-free: SDO is synchronous)."""
        node_id = self._ids[slot]
        od = self._nodes[slot].object_dictionary
        eds = self._info[slot].eds
        write = partial(self._sdo_write, slot)
        write(Obj.PRODUCER_HEARTBEAT_TIME, 0, self._heartbeat_ms())
        write(Obj.MODES_OF_OPERATION, 0, int(self._modes[slot]))
        if eds.has_quick_stop_option:
            write(Obj.QUICK_STOP_OPTION, 0, _QUICK_STOP_HOLD)
        watchdog_ms = math.ceil(self._settings.watchdog_s * 1000.0)
        if eds.has_abort_connection_option and watchdog_ms:
            write(Obj.ABORT_CONNECTION_OPTION, 0, _ABORT_QUICK_STOP)
        target = pdo_entry(od, _TARGET_OBJECT[self._modes[slot]])
        map_pdo(
            write,
            Obj.RPDO1_COMMUNICATION,
            Obj.RPDO1_MAPPING,
            COB.RPDO1 + node_id,
            [pdo_entry(od, Obj.CONTROLWORD), target],
            transmission=_ASYNCHRONOUS,
            event_timer_ms=watchdog_ms,
        )
        layouts = self._tpdo_layouts[slot]
        for number, cob in enumerate((COB.TPDO1, COB.TPDO2)):
            map_pdo(
                write,
                Obj.TPDO1_COMMUNICATION + number,
                Obj.TPDO1_MAPPING + number,
                cob + node_id,
                list(layouts[number].entries),
                transmission=_SYNCHRONOUS_EVERY_SYNC,
                event_timer_ms=None,
            )
        for first, used in ((Obj.RPDO1_COMMUNICATION, 1), (Obj.TPDO1_COMMUNICATION, 2)):
            for number in range(used, 4):
                if first + number in od:
                    cob_id = self._sdo_read(slot, first + number, 1)
                    if not cob_id & PDO_VALID_OFF:
                        write(first + number, 1, cob_id | PDO_VALID_OFF)
        display = self._sdo_read(slot, Obj.MODES_OF_OPERATION_DISPLAY)
        if display != self._modes[slot]:
            raise DeviceRefusedError(
                f"{self._slots[slot].label}: modes of operation display is {display}, "
                f"not {int(self._modes[slot])} after configuration"
            )
        with self._rx:
            self._seen_bootups[slot] = self._bootups[slot]
            self._nmt_state[slot] = -1
        self._send_nmt(NmtCommand.START, node_id)
        self._configured[slot] = True
        self._last_raw_position[slot] = None
        self._misses[slot] = 0
        self._heartbeat_s[slot] = math.nan

    # -- receive side (notifier thread) ------------------------------------------------------

    def _on_frame(self, message: can.Message) -> None:
        """The Notifier's listener: TPDOs straight to :meth:`_on_tpdo`, the rest to canopen.

        Two TPDOs per drive are most of every cycle's frames, and they need none of
        canopen's dispatch (error and remote frames are dropped, as canopen drops them).
        """
        if not (message.is_error_frame or message.is_remote_frame):
            target = self._tpdo_of.get(message.arbitration_id)
            if target is not None:
                self._on_tpdo(target[0], target[1], message.data)
                return
        for listener in self._canopen_listeners:
            listener(message)

    def _on_tpdo(self, slot: int, number: int, data: bytes | bytearray) -> None:
        with self._rx:
            if not self._window:
                return  # late for its SYNC: never a value
            pair = self._tpdo[slot]
            if pair[number] is None and self._expected[slot]:
                self._pending -= 1
            pair[number] = bytes(data)
            if self._pending <= 0:
                self._rx.notify_all()

    def _complete(self) -> bool:
        return self._pending <= 0

    def _on_heartbeat(self, slot: int, can_id: int, data: bytes, timestamp: float) -> None:
        try:
            state = decode_heartbeat(data)
        except FrameError:
            with self._rx:
                self.bad_frames += 1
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
                self.bad_frames += 1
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
        with self._rx:
            warnings, self._warnings = self._warnings, []
        return warnings

    def _warn(self, slot: int, text: str) -> None:
        _LOG.warning("%s: %s", self._slots[slot].label, text)
        with self._rx:
            self._warnings.append((slot, text))

    def read(self, now_s: float) -> BusSample:
        """SYNC, then both TPDOs of every drive; missing or malformed ones are ``ok = False``.

        Raises:
            BusLostError: the CAN channel is closed, bus-off or error-passive, or a send (or
                the receiving thread) failed with a python-can error.
        """
        n = self.n_slots
        threshold = self._settings.missed_reads_to_fault
        configured = self._configured
        misses = self._misses
        expected = [configured[slot] and misses[slot] < threshold for slot in range(n)]
        with self._rx:
            # Fresh pairs every cycle: once the window is closed the notifier no longer
            # writes them, so they are read below without a copy.
            frames: list[list[bytes | None]] = [[None, None] for _ in range(n)]
            self._tpdo = frames
            self._expected = expected
            self._pending = 2 * sum(expected)
            self._window = True
        try:
            self._check_bus_state()
        except DriverError:
            with self._rx:
                self._window = False
            raise
        try:
            assert self._network is not None
            self._send_frame(self._network, self._sync_frame)
            sent = True
        except (can.CanError, OSError, RuntimeError, AssertionError) as err:
            # No network or a python-can error on an open bus: the channel is gone.
            if self.is_open and (
                isinstance(err, (AssertionError, RuntimeError)) or self.is_transport_error(err)
            ):
                with self._rx:
                    self._window = False
                raise self._lost_error(
                    "bus closed" if isinstance(err, AssertionError) else err
                ) from err
            sent = False
        with self._rx:
            if sent:
                self._rx.wait_for(self._complete, timeout=self._config.timeout_s)
            self._window = False
            heartbeats = list(self._heartbeats)
            bootups = list(self._bootups)
            nmt_state = list(self._nmt_state)
            emcys = self._emcy
            if any(emcys):
                self._emcy = [[] for _ in range(n)]
            else:
                emcys = [[]] * n  # none queued: nothing to take (the queues stay live)
        stalled = self._gaps.on_read(now_s)
        ok = [False] * n
        statuswords: list[int | None] = [None] * n
        position_units = [0] * n
        velocity_units = [0] * n
        torque_permille = [0] * n
        layouts = self._tpdo_layouts
        for slot in range(n):
            first, second = frames[slot]
            if first is None or second is None or not configured[slot]:
                continue
            try:
                statusword, position_units[slot] = layouts[slot][0].unpack(first)
                velocity_units[slot], torque_permille[slot] = layouts[slot][1].unpack(second)
            except FrameError:
                self.bad_frames += 1
                continue
            ok[slot] = True
            statuswords[slot] = int(statusword)
        # EMCYs and heartbeats first: an EMCY names the cause of the FAULT a statusword shows.
        for slot in range(n):
            self._check_emcys(slot, emcys[slot], statuswords[slot], stalled)
            self._check_health(
                slot, now_s, heartbeats[slot], bootups[slot], nmt_state[slot], stalled
            )
        for slot in range(n):
            word = statuswords[slot]
            if word is not None:
                self._check_statusword(slot, word, stalled)
            misses[slot] = 0 if ok[slot] else misses[slot] + 1
        position = self._positions(position_units, ok)
        last_position_rad = self._last_position_rad
        for slot in range(n):
            if ok[slot]:
                last_position_rad[slot] = position[slot]
        # A slot that is not ok keeps 0 units: velocity and effort 0, as before.
        velocity = [v * r for v, r in zip(velocity_units, self._rad_per_unit_list, strict=True)]
        effort = [t * k for t, k in zip(torque_permille, self._n_m_per_permille_list, strict=True)]
        return BusSample(
            position_rad=np.array(position, dtype=float),
            velocity_rad_s=np.array(velocity, dtype=float),
            effort_n_m=np.array(effort, dtype=float),
            ok=np.array(ok, dtype=bool),
            fault=tuple(self._fault),
        )

    def _positions(self, raw_units: list[int], ok: list[bool]) -> list[float]:
        # Position actual is INT32: unwrap it so a long run never jumps by 2^32 units.
        units = self._position_units
        last_raw = self._last_raw_position
        for slot, fresh in enumerate(ok):
            if not fresh:
                continue
            value = raw_units[slot]
            last = last_raw[slot]
            if last is None:
                units[slot] = float(value)
            else:
                units[slot] += _wrap32(value - last)
            last_raw[slot] = value
        return [u * r for u, r in zip(units, self._rad_per_unit_list, strict=True)]

    def _latch(self, slot: int, reason: str) -> None:
        if not self._fault[slot]:
            self._fault[slot] = reason
            self._stopped[slot] = True

    def _check_statusword(self, slot: int, statusword: int, stalled: bool) -> None:
        state = drive_state(statusword)
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            self._latch(slot, f"drive in {state.value} (statusword 0x{statusword:04X})")
            return
        warning = bool(statusword & STATUS_WARNING)
        if warning and not self._warning_bit[slot]:
            self._warn(slot, f"drive warning (statusword 0x{statusword:04X}, bit 7)")
        self._warning_bit[slot] = warning
        if self._stopped[slot]:
            return
        if state is DriveState.OPERATION_ENABLED:
            self._grace[slot] = 0
            return
        if state is DriveState.QUICK_STOP_ACTIVE and stalled:
            return  # the command watchdog stopped it; the next RPDO re-enables it
        if self._grace[slot] > 0:
            self._grace[slot] -= 1
            return
        shown = state.value if state is not None else "an undefined state"
        reason = f"drive left OPERATION ENABLED: {shown} (statusword 0x{statusword:04X})"
        if state is DriveState.QUICK_STOP_ACTIVE:
            # The deadline monitor's reaction: a stall inside this very read would explain
            # it, and only the next write's clock sample can tell.
            if not self._held[slot]:
                self._held[slot] = reason
            return
        self._latch(slot, reason)

    def _check_emcys(
        self,
        slot: int,
        emcys: Sequence[tuple[int, int]],
        statusword: int | None,
        stalled: bool,
    ) -> None:
        """Classify one drive's EMCYs (see :mod:`~herdsman.drivers.canopen.supervision`).

        An EMCY the bus table does not classify waits for a statusword: FAULT makes it a
        fault, a drive still working makes it a warning once a second statusword (sampled
        surely after the EMCY) agrees.
        """
        undecided = self._undecided[slot]
        if not emcys and not undecided:
            return
        in_fault = statusword is not None and drive_state(statusword) in (
            DriveState.FAULT,
            DriveState.FAULT_REACTION_ACTIVE,
        )
        policy = self._emcy_policy
        limit = self._settings.missed_reads_to_fault
        waiting: list[tuple[int, int, int]] = []
        for code, register, waited in [*undecided, *((c, r, 0) for c, r in emcys)]:
            action = policy.configured(code)
            if action is None:
                if code == 0:
                    continue
                if in_fault:
                    action = "fault"
                elif (statusword is None or waited == 0) and waited < limit:
                    waiting.append((code, register, waited + 1))
                    continue
                else:
                    action = "warning"
            text = f"EMCY 0x{code:04X} ({describe_emcy(code)}), error register 0x{register:02X}"
            if action == "fault":
                self._latch(slot, text)
            elif action == "warning":
                if code == RPDO_TIMEOUT:
                    text += self._rpdo_timeout_cause(stalled)
                self._warn(slot, text)
        self._undecided[slot] = waiting

    def _rpdo_timeout_cause(self, stalled: bool) -> str:
        if stalled:
            return (
                f": this driver sent no command for {self._gaps.last_gap_s:.2f} s; the drive "
                "quick-stopped and the next RPDO re-enabled it"
            )
        return ": the drive missed RPDOs this driver sent (lost on the bus?)"

    def _check_health(
        self,
        slot: int,
        now_s: float,
        heartbeats: int,
        bootups: int,
        nmt_state: int,
        stalled: bool,
    ) -> None:
        """One drive's boot-ups and heartbeat (counts and state as the read took them).

        Right after a stall of this driver its clock samples say nothing about when the
        heartbeats came: the consumer timer starts again at ``now_s``.
        """
        if not self._configured[slot]:
            return
        if bootups != self._seen_bootups[slot]:
            self._configured[slot] = False
            self._latch(
                slot,
                "drive restarted (boot-up message): its PDO mapping and mode are lost; "
                "re-arm re-configures it",
            )
            return
        if heartbeats != self._seen_heartbeats[slot] or math.isnan(self._heartbeat_s[slot]):
            self._seen_heartbeats[slot] = heartbeats
            self._heartbeat_s[slot] = now_s
            if nmt_state not in (-1, _OPERATIONAL):
                name = NMT_STATE_NAMES.get(nmt_state, f"0x{nmt_state:02X}")
                self._latch(slot, f"NMT state {name}, expected OPERATIONAL")
            return
        if stalled:
            self._heartbeat_s[slot] = now_s
            return
        age_s = now_s - float(self._heartbeat_s[slot])
        if age_s > self._config.heartbeat_timeout_s:
            self._latch(slot, f"no heartbeat for {age_s:.2f} s")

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
        stall_ended = self._gaps.on_write(now_s)
        if stall_ended:
            # The drives' deadline monitors quick-stopped them; this RPDO re-enables them.
            self.watchdog_rearms += 1
            for slot, stopped in enumerate(self._stopped):
                if not stopped:
                    self._grace[slot] = _ENABLE_GRACE_READS
        held = self._held
        for slot, reason in enumerate(held):
            if reason:
                # What only a stall would have explained, and there was none: a fault.
                held[slot] = ""
                if not stall_ended:
                    self._latch(slot, reason)
        units = self._goal_units(kind, goal)
        self._set_point_toggle = not self._set_point_toggle
        self._send_rpdos(range(self.n_slots), units)

    def _goal_units(self, kind: Int8Array, goal: FloatArray) -> list[int]:
        """SI goals → device units, clamped.

        A wrong kind or a non-finite goal is the stop goal (zero velocity or torque, the
        last measured position). One Python loop: cheaper than numpy's per-call overhead at
        6-24 drives, and the same values (clamped first, so rounding never sees an
        overflow; the limits are whole numbers, so clamp-then-round equals round-then-clamp;
        ``round`` rounds half to even like ``np.rint``).
        """
        isfinite = math.isfinite
        units: list[int] = []
        for k, g, want, position, last, scale, low, high in zip(
            np.asarray(kind).tolist(),
            np.asarray(goal).tolist(),
            self._goal_kind_list,
            self._is_position_list,
            self._last_position_rad,
            self._units_per_goal_list,
            self._goal_low_list,
            self._goal_high_list,
            strict=True,
        ):
            if k == want and isfinite(g):
                target = g
            elif position:
                target = last
            else:
                target = 0.0
            units.append(round(min(max(target * scale, low), high)))
        return units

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

        Its send lock, then its check (which raises what killed the notifier thread).
        """
        bus = network.bus
        if bus is None:
            raise RuntimeError("Not connected to CAN bus")
        with network.send_lock:
            bus.send(frame)
        network.check()

    def _send_rpdos(self, slots: Iterable[int], units: Sequence[int]) -> None:
        network = self._network
        assert network is not None
        bus = network.bus
        if bus is None:
            raise RuntimeError("Not connected to CAN bus")
        lock = network.send_lock
        stop_word = int(
            Command.SHUTDOWN if self._settings.stop == "torque_off" else Command.QUICK_STOP
        )
        enable_word = int(Command.ENABLE_OPERATION)
        # Profile position takes a set-point on a rising edge of bit 4 (with bit 5: at
        # once), so the edge comes every second cycle.
        position_word = enable_word | CONTROL_CHANGE_SET_IMMEDIATELY
        if self._set_point_toggle:
            position_word |= CONTROL_NEW_SET_POINT
        configured, stopped, fault = self._configured, self._stopped, self._fault
        is_position, frames, layouts = self._is_position_list, self._rpdo_frames, self._rpdo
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
                # The data is rewritten under the send lock: a stop from another thread
                # never sends this frame half-written. Interfaces copy or serialise a
                # frame inside send(), so reusing the message is safe.
                with lock:
                    layouts[slot].pack_into(frame.data, (word, units[slot]))
                    bus.send(frame)
                network.check()
            except (can.CanError, OSError) as err:
                if self.is_transport_error(err):
                    raise self._lost_error(err) from err

    def stop_slots(self, slots: np.ndarray) -> None:
        """Stop some drives; they get the stop command every cycle until re-armed. Never raises."""
        chosen = [int(s) for s in slots]
        for slot in chosen:
            self._stopped[slot] = True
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
            for slot in range(self.n_slots):
                if self._fault[slot]:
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
        self._send_rpdos([int(s) for s in slots if not self._fault[int(s)]], units)
        self._gaps.reset(now_s)

    def _enable_timeout_s(self) -> float:
        return max(0.5, 20.0 * self._config.timeout_s)

    def _enable(self, slot: int) -> None:
        label = self._slots[slot].label
        mode = self._modes[slot]
        position = self._sdo_read(slot, Obj.POSITION_ACTUAL)
        signed = _wrap32(position)
        self._last_position_rad[slot] = (
            self._position_units[slot] if self._last_raw_position[slot] is not None else signed
        ) * self._rad_per_unit_list[slot]
        if mode == OperationMode.PROFILE_POSITION:
            self._sdo_write(slot, Obj.TARGET_POSITION, 0, signed)
        else:
            self._sdo_write(slot, _TARGET_OBJECT[mode], 0, 0)
        state = drive_state(self._sdo_read(slot, Obj.STATUSWORD))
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
        self._stopped[slot] = False
        self._grace[slot] = _ENABLE_GRACE_READS

    def _command(self, slot: int, command: Command, reached: DriveState) -> None:
        step_state(
            partial(self._sdo_read, slot),
            partial(self._sdo_write, slot),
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
        for slot in chosen:
            label = self._slots[slot].label
            try:
                statusword = self._sdo_read(slot, Obj.STATUSWORD)
                with self._rx:
                    nmt_state = self._nmt_state[slot]
                if not self._configured[slot] or nmt_state not in (-1, _OPERATIONAL):
                    self._configure(slot)
                state = drive_state(statusword)
                if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                    fault_reset(
                        partial(self._sdo_read, slot),
                        partial(self._sdo_write, slot),
                        label,
                        self._enable_timeout_s(),
                    )
            except BusTimeoutError as err:
                raise DeviceMissingError(f"{label}: {err}") from err
            self._fault[slot] = ""
            self._held[slot] = ""
            self._undecided[slot] = []
            with self._rx:
                self._emcy[slot].clear()
            self._enable(slot)
            self._misses[slot] = 0
            self._heartbeat_s[slot] = now_s
        self._after_enable(np.array(chosen, dtype=np.intp), now_s)

    def _release(self) -> None:
        """Stop the notifier and release the CAN channel."""
        network, self._network = self._network, None
        if network is not None:
            with contextlib.suppress(Exception):
                if network.notifier is not None:
                    network.notifier.stop(timeout=1.0)
                network.notifier = None
        bus, self._can = self._can, None
        if bus is not None:
            bus.shutdown()
