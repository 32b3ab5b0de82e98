"""CiA 402 drives on python-can's virtual bus, for the CANopen driver to talk to.

:class:`CanOpenEmulatedBus` is the :class:`~herdsman.sim_backend.emulated_hardware.EmulatedBus` of
protocol ``"canopen"``: one virtual CAN channel per instance (``herdsman-<id>``), and on it
one canopen ``LocalNode`` per drive, built from the drive's EDS, with a
:class:`~herdsman.sim_backend.devices.canopen.drive.Cia402Drive` behind its object dictionary. The
driver sees the bus table rewritten to ``interface = "virtual"`` and that channel.

What the emulator adds to ``LocalNode`` (which has no CiA 402 behaviour, sends no PDOs and
keeps RPDO data to itself):

* live objects: statusword, actual values, modes display and error code are read from the
  drive model; controlword, modes of operation and targets written by SDO or RPDO reach it;
* RPDOs decoded with the mapping the driver wrote (0x1400/0x1600); targets are applied
  before the controlword so a profile-position set-point edge takes the new target; a PDO
  of the wrong length is not processed and answered with EMCY 0x8210 / 0x8220;
* TPDOs (0x1800/0x1A00 as written) built from the mapped objects on every SYNC (on the
  COB-ID of 0x1005) for synchronous transmission types, and for event-driven ones (254,
  255) when their data changed (no sooner than the inhibit time 0x18xx:3 after the last)
  or when the event timer 0x18xx:5 elapsed, checked every emulation step; only in NMT
  OPERATIONAL;
* NMT: start, stop, pre-operational, reset communication (communication objects back to the
  EDS defaults, boot-up message) and reset node (every object, the drive too); in STOPPED
  the node hears only NMT and sends only heartbeats;
* EMCY on the COB-ID of 0x1014 (none while bit 31 is set), and EMCY 0x0000 after a fault
  reset;
* heartbeats on the emulated clock (0x1017 as written), sent from :meth:`advance`;
* RPDO deadline monitoring: RPDO1's event timer (0x1400:5, ms) while OPERATION ENABLED; on
  expiry EMCY 0x8250 and the reaction of 0x6007 (1 fault, 2 disable voltage, 3 quick stop);
* the SDO server and object checks of a device (abort codes below).

Fidelity to CiA 301 v4.2 and CiA 402 (CiA 61800-7-201); "refused" is what a device that
lacks the feature answers::

    feature                                          status
    NMT state machine, services per state (301 7.3.2)    modelled (STOPPED: NMT + heartbeat)
    boot-up message, reset node / communication           modelled
    heartbeat producer 0x1017 (301 7.2.8.3.2)             modelled, emulated clock
    heartbeat consumer 0x1016                             not modelled (not in the EDS)
    node guarding / life guarding (RTR on 0x700+n)        refused: no answer (no 0x100C/D)
    SDO expedited / segmented upload and download         modelled
    SDO block upload / download (301 7.2.4.3.9-16)        refused: abort 0x05040001
    SDO abort multiplexer (301 7.2.4.3.17)                modelled: the request's, else 0
    abort 0x06020000 / 0x06090011 object / subindex       modelled
    abort 0x06010002 read-only, 0x06010001 write-only     modelled (no write-only object)
    abort 0x06070012 / 0x06070013 length high / low       modelled
    abort 0x06090030/31/32 value (modes, 0x605A, 0x6007,  modelled
        transmission types, accelerations 0, COB-IDs)
    abort 0x05030000 toggle bit, 0x05040000 SDO timeout   toggle modelled; timeout not
    frame time on the wire (wire_time=True)               modelled, worst-case bit stuffing
    PDO mapping procedure (301 7.5.2.36), 0x0604004x      modelled: only while not valid and
                                                          sub-index 0 = 0; mappable, length,
                                                          direction, 64 bits checked
    PDO COB-ID / inhibit time fixed while valid           modelled (abort 0x06090030)
    TPDO types 0, 1-240, 254, 255; event timer; inhibit   modelled
    TPDO types 252 / 253 (RTR only), RTR on PDOs          not modelled (accepted, never sent)
    RPDO types (applied on receipt), wrong length EMCY    modelled (0x8210 / 0x8220)
    SYNC consumer on 0x1005; producer (bit 30)            consumer modelled; producer refused
    SYNC counter 0x1019, SYNC start value 0x18xx:6        not modelled
    EMCY producer on 0x1014, inhibit 0x1015               producer modelled; 0x1015 absent
    EMCY 0x0000 on error reset (301 7.2.7)                modelled
    error register 0x1001, error code 0x603F              modelled
    pre-defined error field 0x1003, store/restore 0x1010  not modelled (not in the EDS)
    CiA 402 state machine, transitions 2-16               modelled
    statusword bits 0-6, 9, 10, 11, 12                    modelled; bit 7 warning never set
    modes 0x6060 / display 0x6061 / supported 0x6502      modelled (pp, pv, tq)
    profile ramps 0x6083 / 0x6084 / 0x6085, halt bit 8    modelled
    quick stop option codes 0x605A 0-8                    modelled (3, 4, 7, 8 as the lag)
    abort connection option 0x6007                        modelled (RPDO1 deadline)
    shutdown / disable / halt / fault reaction 0x605B-E   not modelled (not in the EDS)
    homing, interpolated, cyclic synchronous modes        refused: 0x6060 abort 0x06090030

No thread: the emulator's end of the virtual channel hands every frame the driver sends
to the drives at once, inside the driver's ``send``, and their replies go into the driver's
receive queue. Without wire time the wire takes no time; with ``wire_time=True`` every frame
occupies the one wire for its worst-case frame time (:class:`~herdsman.sim_backend.devices.
can_wire.CanWire`), and the driver's ``send`` returns when its frame and every answer to it
have arrived (a transmit buffer of one frame: the driver's computing does not overlap the
wire, so a cycle takes its CPU time plus its bus time). So by the time :meth:`advance` runs, the
targets the driver wrote have taken effect, and runs are deterministic.

Fault injection (:class:`CanOpenFaults`): a silent node (cut off the bus: hears and sends
nothing), heartbeat loss only, an EMCY with FAULT (optionally persistent: fault reset is
refused), a restart (boot-up, PRE-OPERATIONAL, every object reset: PDO mapping lost), bus
errors on the frames the drives send (dropped, or corrupted: on a real bus a frame that fails
its CRC is never delivered, so corruption that reaches an application is a wrong length
(DLC) or an error frame), and garbage frames.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import can
import can.interfaces.virtual
import canopen
from canopen import objectdictionary
from canopen.network import PeriodicMessageTask
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError
from canopen.sdo.server import SdoServer

from herdsman.config.hardware import BusConfig
from herdsman.controller.hal.errors import SpecError
from herdsman.drivers.canopen.codec import (
    EmcyMessage,
    FrameError,
    PdoEntry,
    decode_nmt,
    encode_emcy,
)
from herdsman.drivers.canopen.eds import object_dictionary, resolve_eds
from herdsman.drivers.canopen.objects import (
    COB,
    MODE_OF_OPERATION,
    DriveState,
    NmtCommand,
    Obj,
)
from herdsman.drivers.errors import UnknownModelError
from herdsman.sim_backend.devices.can_wire import CanWire
from herdsman.sim_backend.devices.canopen.drive import Cia402Drive, DriveMotor
from herdsman.sim_backend.devices.pacing import wait_until

__all__ = ["CanOpenEmulatedBus", "CanOpenFaults", "EmulatedCia402Node"]

logger = logging.getLogger(__name__)

OVERHEAT_CODE: Final = 0x4310
"""EMCY code of :meth:`CanOpenEmulatedBus.hardware_fault`: excess temperature, drive."""
_OVERHEAT_REGISTER: Final = 0x09  # generic + temperature
_STEP_S: Final = 0.001
_MIN_REPLY_BUDGET_S: Final = 0.1
_LIVE_OBJECTS: Final = frozenset(
    {
        Obj.ERROR_REGISTER,
        Obj.ERROR_CODE,
        Obj.STATUSWORD,
        Obj.MODES_OF_OPERATION_DISPLAY,
        Obj.POSITION_ACTUAL,
        Obj.VELOCITY_ACTUAL,
        Obj.TORQUE_ACTUAL,
    }
)
_SUPPORTED_MODES: Final = frozenset(int(mode) for mode in MODE_OF_OPERATION.values())
_NOT_VALID: Final = 0x80000000
_SDO_ENDS_SEGMENTS: Final = 0x01  # "c" bit of a segment: no more segments
_SDO_EXPEDITED: Final = 0x02
_SDO_SIZE_SPECIFIED: Final = 0x01
_CCS_DOWNLOAD_SEGMENT: Final = 0x00
_CCS_INITIATE_DOWNLOAD: Final = 0x20
_CCS_INITIATE_UPLOAD: Final = 0x40
_CCS_UPLOAD_SEGMENT: Final = 0x60
_CCS_ABORT: Final = 0x80
_CCS_BLOCK_UPLOAD: Final = 0xA0
_CCS_BLOCK_DOWNLOAD: Final = 0xC0
_ABORT_COMMAND: Final = 0x05040001
_ABORT_LENGTH_TOO_HIGH: Final = 0x06070012
_ABORT_LENGTH_TOO_LOW: Final = 0x06070013
_ABORT_CANNOT_MAP: Final = 0x06040041
_ABORT_MAP_TOO_LONG: Final = 0x06040042
_ABORT_INCOMPATIBLE: Final = 0x06040043
_ABORT_INVALID_VALUE: Final = 0x06090030
_ABORT_VALUE_TOO_HIGH: Final = 0x06090031
_ABORT_VALUE_TOO_LOW: Final = 0x06090032
_ABORT_NO_OBJECT: Final = 0x06020000
_ABORT_WRITE_READ_ONLY: Final = 0x06010002
_MAX_PDO_BITS: Final = 64
_MAX_MAPPED: Final = 8
_PDO_ASYNC_TYPES: Final = frozenset({254, 255})
_RPDO_TYPES: Final = frozenset({*range(241), 254, 255})
_TPDO_TYPES: Final = frozenset({*range(241), 252, 253, 254, 255})
_QUICK_STOP_OPTIONS: Final = range(9)
_ABORT_CONNECTION_OPTIONS: Final = range(4)
_ACCELERATIONS: Final = frozenset(
    {Obj.PROFILE_ACCELERATION, Obj.PROFILE_DECELERATION, Obj.QUICK_STOP_DECELERATION}
)


@dataclass
class CanOpenFaults:
    """Faults to inject into an emulated CAN bus (see the module docstring).

    Attributes:
        silent: Node ids cut off the bus.
        no_heartbeat: Node ids whose heartbeats are lost (everything else works).
        drop_probability: Chance that a frame a drive sends is lost.
        corrupt_probability: Chance that a frame a drive sends arrives with a wrong
            length or as an error frame.
    """

    silent: set[int] = field(default_factory=set)
    no_heartbeat: set[int] = field(default_factory=set)
    drop_probability: float = 0.0
    corrupt_probability: float = 0.0

    def clear(self) -> None:
        """No more injected faults (a persistent drive fault is cleared by the bus)."""
        self.silent.clear()
        self.no_heartbeat.clear()
        self.drop_probability = 0.0
        self.corrupt_probability = 0.0


class _DeliverNow(queue.Queue[can.Message]):
    """The emulator's receive queue on the virtual channel: a frame put is handled at once."""

    def __init__(self, deliver: Callable[[can.Message], None]) -> None:
        super().__init__()
        self._deliver = deliver

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        """Hand the frame to the drives (in the sender's thread) instead of storing it."""
        self._deliver(item)


class _ClockedMessage(PeriodicMessageTask):
    """A periodic frame sent on the emulated clock instead of a python-can thread."""

    def __init__(
        self,
        schedule: _Schedule,
        can_id: int,
        data: bytes,
        period_s: float,
        bus: Any,
        remote: bool = False,
    ) -> None:
        self._schedule = schedule
        self.next_s = schedule.now_s() + period_s
        super().__init__(can_id, data, period_s, bus, remote)

    def _start(self) -> None:
        self._schedule.tasks.append(self)

    def stop(self) -> None:
        """Stop sending (idempotent)."""
        with contextlib.suppress(ValueError):
            self._schedule.tasks.remove(self)

    def update(self, data: bytes) -> None:
        """Send ``data`` from now on."""
        self.msg.data = bytearray(data)


@dataclass
class _Schedule:
    now_s: Callable[[], float]
    tasks: list[_ClockedMessage] = field(default_factory=list)


class _EmulatorNetwork(canopen.Network):
    """The emulator's canopen network: faults on sent frames, periodic frames on the clock."""

    def __init__(self, bus: can.BusABC, emulator: CanOpenEmulatedBus) -> None:
        super().__init__(bus)
        self._emulator = emulator

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send a frame from a drive, unless a fault loses or corrupts it."""
        message = self._emulator.outgoing(can_id, bytes(data))
        if message is not None and self.bus is not None:
            self._emulator.put_on_wire(message)
            with self.send_lock:
                self.bus.send(message)

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> PeriodicMessageTask:
        """A heartbeat task driven by :meth:`CanOpenEmulatedBus.advance`."""
        return _ClockedMessage(self._emulator.schedule, can_id, bytes(data), period, self.bus)


class _DriveNode(canopen.LocalNode):
    """canopen's ``LocalNode`` with CiA 301 length abort codes and a stricter SDO server."""

    def __init__(self, node_id: int, od: objectdictionary.ObjectDictionary) -> None:
        super().__init__(node_id, od)
        self.sdo = _SdoServer(0x600 + node_id, 0x580 + node_id, self)

    def set_data(
        self, index: int, subindex: int, data: bytes, check_writable: bool = False
    ) -> None:
        """Store a value; a length that is not the object's: 0x06070012 / 0x06070013.

        Raises:
            SdoAbortedError: no such object, read-only, wrong length, or refused by a
                write callback.
        """
        obj = self._find_object(index, subindex)  # type: ignore[no-untyped-call]
        if obj.data_type in objectdictionary.NUMBER_TYPES:
            bits = 8 * len(data)
            if bits > len(obj):
                raise SdoAbortedError(_ABORT_LENGTH_TOO_HIGH)
            if bits < len(obj):
                raise SdoAbortedError(_ABORT_LENGTH_TOO_LOW)
        super().set_data(index, subindex, data, check_writable)


class _SdoServer(SdoServer):
    """The drive's SDO server (CiA 301 §7.2.4): expedited and segmented transfers.

    Differences from canopen's server, as a device behaves: an abort names the request's
    multiplexer (index, subindex), or 0 for a request that has none (a bad command
    specifier, a segment with no transfer in progress); block transfers are refused with
    0x05040001 (this drive implements none, CiA 301 allows a server without them); a
    segmented download is checked (object exists, writable, indicated size) when it
    starts; requests that are not 8 bytes are refused.
    """

    def __init__(self, rx_cobid: int, tx_cobid: int, node: canopen.LocalNode) -> None:
        super().__init__(rx_cobid, tx_cobid, node)  # type: ignore[no-untyped-call]
        self._transfer: str | None = None
        self._aborted = False

    def _refuse(self, code: int, index: int = 0, subindex: int = 0) -> None:
        self._index, self._subindex = index, subindex
        self.abort(code)

    def abort(self, abort_code: int = 0x08000000) -> None:
        """Send an SDO abort for the current request and end the transfer."""
        self._transfer = None
        self._buffer = None
        self._aborted = True
        if self._index is None:
            self._index, self._subindex = 0, 0
        super().abort(abort_code)  # type: ignore[no-untyped-call]

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Serve one SDO request (the caller ensures the node may answer SDOs)."""
        if len(data) != 8:
            self._refuse(_ABORT_COMMAND)
            return
        command = data[0]
        ccs = command & 0xE0
        index = int.from_bytes(data[1:3], "little")
        subindex = data[3]
        if ccs == _CCS_ABORT:
            self._transfer = None
            self._buffer = None
            return
        if ccs in (_CCS_BLOCK_UPLOAD, _CCS_BLOCK_DOWNLOAD):
            self._refuse(_ABORT_COMMAND, index, subindex)
            return
        if ccs in (_CCS_INITIATE_UPLOAD, _CCS_INITIATE_DOWNLOAD):
            self._transfer = None
            self._buffer = None
            self._index, self._subindex = index, subindex
            segmented = ccs == _CCS_INITIATE_DOWNLOAD and not command & _SDO_EXPEDITED
            if segmented and not self._start_download(command, data, index, subindex):
                return
        elif ccs == _CCS_UPLOAD_SEGMENT:
            if self._transfer != "upload":
                self._refuse(_ABORT_COMMAND)
                return
        elif ccs == _CCS_DOWNLOAD_SEGMENT:
            if self._transfer != "download":
                self._refuse(_ABORT_COMMAND)
                return
        else:
            self._refuse(_ABORT_COMMAND)
            return
        self._aborted = False
        super().on_request(can_id, data, timestamp)  # type: ignore[no-untyped-call]
        self._after(ccs, command)

    def _start_download(self, command: int, data: bytearray, index: int, subindex: int) -> bool:
        try:
            obj = self._node._find_object(index, subindex)
        except SdoAbortedError as err:
            self.abort(err.code)
            return False
        if not obj.writable:
            self.abort(_ABORT_WRITE_READ_ONLY)
            return False
        if command & _SDO_SIZE_SPECIFIED and obj.data_type in objectdictionary.NUMBER_TYPES:
            size = int.from_bytes(data[4:8], "little")
            if 8 * size != len(obj):
                self.abort(_ABORT_LENGTH_TOO_HIGH if 8 * size > len(obj) else _ABORT_LENGTH_TOO_LOW)
                return False
        return True

    def _after(self, ccs: int, command: int) -> None:
        """Track the segmented transfer in progress after a request was served."""
        if self._aborted:
            self._transfer = None
        elif ccs == _CCS_INITIATE_UPLOAD:
            self._transfer = "upload" if self._buffer else None
        elif ccs == _CCS_INITIATE_DOWNLOAD:
            self._transfer = None if command & _SDO_EXPEDITED else "download"
        else:
            upload_done = ccs == _CCS_UPLOAD_SEGMENT and not self._buffer
            download_done = ccs == _CCS_DOWNLOAD_SEGMENT and command & _SDO_ENDS_SEGMENTS
            if upload_done or download_done:
                self._transfer = None


@dataclass
class _TpdoState:
    """What an asynchronous TPDO last sent, and when (emulated seconds)."""

    data: bytes | None = None
    sent_s: float = -1e9


class EmulatedCia402Node:
    """One emulated drive: a canopen ``LocalNode`` from the EDS and a CiA 402 drive model.

    Args:
        node_id: CANopen node id (1-127).
        eds_path: Its EDS.
        network: The emulator's network.
        motor: The motor model.

    Attributes:
        node: The ``LocalNode``.
        drive: The drive model.
        last_rpdo_s: Emulated time of the last RPDO1 processed (deadline monitoring).
    """

    def __init__(
        self,
        node_id: int,
        eds_path: Any,
        network: _EmulatorNetwork,
        *,
        motor: DriveMotor,
        now_s: Callable[[], float],
    ) -> None:
        self.node_id = node_id
        self._network = network
        self._now_s = now_s
        self.node = _DriveNode(node_id, object_dictionary(eds_path, node_id))
        self.drive = Cia402Drive(self._parameter, motor=motor, error_reset=self._error_reset)
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        network.add_node(self.node)
        # The NMT service is the emulator's (resets and boot-up need it); canopen's slave
        # still keeps the state and the heartbeat task.
        network.unsubscribe(COB.NMT, self.node.nmt.on_command)
        self.last_rpdo_s = 0.0
        self.sync_count = 0
        self._sent_async: dict[int, _TpdoState] = {}
        self._tpdo_cache: list[tuple[int, int, int, int, int]] | None = None
        self.rpdo_deadline_trips = 0
        self.node.nmt.send_command(NmtCommand.RESET_NODE)  # boot-up on power-on
        self.node.nmt.send_command(NmtCommand.ENTER_PRE_OPERATIONAL)

    # --- object dictionary ---------------------------------------------------------------

    def _variable(self, index: int, subindex: int) -> ODVariable:
        item = self.node.object_dictionary[index]
        if isinstance(item, ODVariable):
            return item
        sub = item[subindex]
        assert isinstance(sub, ODVariable)
        return sub

    def _parameter(self, index: int, subindex: int) -> int:
        """A parameter as the drive holds it (written value, else the EDS default)."""
        try:
            raw = self.node.data_store[index][subindex]
        except KeyError:
            try:
                variable = self._variable(index, subindex)
            except KeyError:
                return 0
            return int(variable.default or 0)
        value = self._variable(index, subindex).decode_raw(raw)
        return int(value)

    def _on_read(self, *, index: int, subindex: int, od: ODVariable) -> int | None:
        drive = self.drive
        if index not in _LIVE_OBJECTS:
            return None
        getters: dict[int, Callable[[], int]] = {
            Obj.ERROR_REGISTER: lambda: drive.error_register,
            Obj.ERROR_CODE: lambda: drive.error_code,
            Obj.STATUSWORD: lambda: drive.statusword,
            Obj.MODES_OF_OPERATION_DISPLAY: lambda: drive.mode,
            Obj.POSITION_ACTUAL: lambda: drive.position_units,
            Obj.VELOCITY_ACTUAL: lambda: drive.velocity_units,
            Obj.TORQUE_ACTUAL: lambda: drive.torque_permille,
        }
        return int(getters[index]())

    def _on_write(self, *, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """A write by SDO or RPDO, before it is stored: checks, then the drive."""
        value = int(od.decode_raw(data))
        if 0x1000 <= index < 0x2000:
            self._check_communication(index, subindex, value)
            self._tpdo_cache = None
            return
        drive = self.drive
        if index == Obj.CONTROLWORD:
            drive.write_controlword(value)
        elif index == Obj.MODES_OF_OPERATION:
            if value not in _SUPPORTED_MODES:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            drive.mode = value
        elif index == Obj.TARGET_VELOCITY:
            drive.target_velocity_units = value
        elif index == Obj.TARGET_POSITION:
            drive.target_position_units = value
        elif index == Obj.TARGET_TORQUE:
            drive.target_torque_permille = value
        elif index == Obj.QUICK_STOP_OPTION and value not in _QUICK_STOP_OPTIONS:
            raise SdoAbortedError(_ABORT_INVALID_VALUE)  # CiA 402 §10.3.4: 0-8 defined
        elif index == Obj.ABORT_CONNECTION_OPTION and value not in _ABORT_CONNECTION_OPTIONS:
            raise SdoAbortedError(_ABORT_INVALID_VALUE)  # CiA 402 §10.3.1: 0-3 defined
        elif index in _ACCELERATIONS and value == 0:
            raise SdoAbortedError(_ABORT_VALUE_TOO_LOW)  # a ramp of 0 would never move

    def _check_communication(self, index: int, subindex: int, value: int) -> None:
        """CiA 301 §7.5.2 rules for the communication objects (raise the abort code).

        Raises:
            SdoAbortedError: the write is refused.
        """
        if index == Obj.COB_ID_SYNC:
            # Bit 30: SYNC producer (this drive only consumes SYNC); bit 29: 29-bit id.
            if value & 0x60000000:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
        elif index == Obj.COB_ID_EMCY:
            current = self._parameter(index, 0)
            if value & 0x20000000:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            changed = (value ^ current) & 0x1FFFFFFF
            if changed and not current & _NOT_VALID and not value & _NOT_VALID:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)  # id change while valid
        elif Obj.RPDO1_COMMUNICATION <= index < 0x1A00:
            if index >= Obj.RPDO1_MAPPING and index < Obj.TPDO1_COMMUNICATION:
                self._check_mapping(index, subindex, value, receive=True)
            elif index >= Obj.RPDO1_MAPPING + 0x200:
                self._check_pdo_communication(index, subindex, value, receive=False)
            else:
                self._check_pdo_communication(index, subindex, value, receive=True)
        elif Obj.TPDO1_MAPPING <= index < 0x1C00:
            self._check_mapping(index, subindex, value, receive=False)

    def _check_pdo_communication(
        self, index: int, subindex: int, value: int, *, receive: bool
    ) -> None:
        valid = not self._parameter(index, 1) & _NOT_VALID
        if subindex == 1:
            if value & 0x20000000:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)  # no 29-bit ids here
            changed = (value ^ self._parameter(index, 1)) & 0x1FFFFFFF
            if valid and not value & _NOT_VALID and changed:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)  # §7.5.2.35: id while valid
            if not value & _NOT_VALID:
                mapping = index + 0x200
                bits = sum(entry.bits for entry in self._mapping(mapping))
                if bits > _MAX_PDO_BITS:
                    raise SdoAbortedError(_ABORT_MAP_TOO_LONG)
        elif subindex == 2:
            if value not in (_RPDO_TYPES if receive else _TPDO_TYPES):
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
        elif subindex == 3 and valid:
            raise SdoAbortedError(_ABORT_INVALID_VALUE)  # inhibit time only while invalid

    def _check_mapping(self, index: int, subindex: int, value: int, *, receive: bool) -> None:
        """CiA 301 §7.5.2.36: map only while the PDO is not valid and sub-index 0 is 0."""
        communication = index - 0x200
        if not self._parameter(communication, 1) & _NOT_VALID:
            raise SdoAbortedError(_ABORT_INCOMPATIBLE)
        if subindex == 0:
            if value > _MAX_MAPPED:
                raise SdoAbortedError(_ABORT_VALUE_TOO_HIGH)
            bits = 0
            for sub in range(1, value + 1):
                entry = self._parameter(index, sub)
                self._check_mapped_object(entry, receive=receive)
                bits += entry & 0xFF
            if bits > _MAX_PDO_BITS:
                raise SdoAbortedError(_ABORT_MAP_TOO_LONG)
            return
        if self._parameter(index, 0):
            raise SdoAbortedError(_ABORT_INCOMPATIBLE)  # sub-index 0 must be 0 first
        self._check_mapped_object(value, receive=receive)

    def _check_mapped_object(self, entry: int, *, receive: bool) -> None:
        if entry == 0:
            raise SdoAbortedError(_ABORT_CANNOT_MAP)
        try:
            variable = self._variable(entry >> 16, entry >> 8 & 0xFF)
        except KeyError:
            raise SdoAbortedError(_ABORT_NO_OBJECT) from None
        allowed = variable.writable if receive else variable.readable
        if not variable.pdo_mappable or not allowed:
            raise SdoAbortedError(_ABORT_CANNOT_MAP)
        if entry & 0xFF != len(variable):
            raise SdoAbortedError(_ABORT_INCOMPATIBLE)

    def _error_reset(self) -> None:
        """Fault reset (CiA 301 §7.2.7): EMCY 0x0000 'error reset or no error'."""
        self.send_emcy(EmcyMessage(0x0000, self.drive.error_register))

    # --- PDOs ----------------------------------------------------------------------------

    def _mapping(self, mapping_index: int) -> list[PdoEntry]:
        count = self._parameter(mapping_index, 0)
        entries = []
        for sub in range(1, count + 1):
            value = self._parameter(mapping_index, sub)
            signed = self._variable(value >> 16, value >> 8 & 0xFF).data_type in (2, 3, 4)
            entries.append(PdoEntry.from_mapping_value(value, signed=signed))
        return entries

    def _cob_id(self, communication_index: int) -> int | None:
        """The PDO's COB-ID, or ``None`` while it is not valid (bit 31)."""
        cob_id = self._parameter(communication_index, 1)
        return None if cob_id & 0x80000000 else cob_id & 0x7FF

    def rpdo_cob_ids(self) -> dict[int, int]:
        """COB-ID → PDO number (0-based) of every valid RPDO."""
        found = {}
        for number in range(self._pdo_count(Obj.RPDO1_COMMUNICATION)):
            cob_id = self._cob_id(Obj.RPDO1_COMMUNICATION + number)
            if cob_id is not None:
                found[cob_id] = number
        return found

    def _pdo_count(self, first: int) -> int:
        return sum(1 for n in range(4) if first + n in self.node.object_dictionary)

    def on_rpdo(self, number: int, data: bytes) -> None:
        """Process an RPDO: targets first, then the controlword (lock held)."""
        if self.node.nmt.state != "OPERATIONAL":
            return
        entries = self._mapping(Obj.RPDO1_MAPPING + number)
        size = sum(entry.bits // 8 for entry in entries)
        if len(data) != size:
            code = 0x8210 if len(data) < size else 0x8220
            self.send_emcy(EmcyMessage(code, 0x11))
            return
        chunks: list[tuple[PdoEntry, bytes]] = []
        offset = 0
        for entry in entries:
            chunks.append((entry, data[offset : offset + entry.bits // 8]))
            offset += entry.bits // 8
        ordered = [c for c in chunks if c[0].index != Obj.CONTROLWORD] + [
            c for c in chunks if c[0].index == Obj.CONTROLWORD
        ]
        for entry, chunk in ordered:
            try:
                self.node.set_data(entry.index, entry.subindex, chunk)
            except SdoAbortedError:
                self.send_emcy(EmcyMessage(0x8210, 0x11))
                return
        if number == 0:
            self.last_rpdo_s = self._now_s()

    def _tpdos(self) -> list[tuple[int, int, int, int, int]]:
        """Valid TPDOs: (number, COB-ID, transmission type, inhibit 100 µs, event timer ms)."""
        if self._tpdo_cache is None:
            found = []
            for number in range(self._pdo_count(Obj.TPDO1_COMMUNICATION)):
                communication = Obj.TPDO1_COMMUNICATION + number
                cob_id = self._cob_id(communication)
                if cob_id is None:
                    continue
                found.append(
                    (
                        number,
                        cob_id,
                        self._parameter(communication, 2),
                        self._parameter(communication, 3),
                        self._parameter(communication, 5),
                    )
                )
            self._tpdo_cache = found
        return self._tpdo_cache

    def _tpdo_data(self, number: int) -> bytes:
        entries = self._mapping(Obj.TPDO1_MAPPING + number)
        return b"".join(self.node.get_data(e.index, e.subindex)[: e.bits // 8] for e in entries)

    @property
    def has_async_tpdo(self) -> bool:
        """A valid TPDO of transmission type 254/255 exists (checked every emulation step)."""
        return any(kind in _PDO_ASYNC_TYPES for _, _, kind, _, _ in self._tpdos())

    def tpdo_frames(self, *, on_sync: bool, now_s: float = 0.0) -> list[tuple[int, bytes]]:
        """The TPDOs due now (CiA 301 §7.2.2.4, transmission types; only OPERATIONAL).

        On a SYNC: the synchronous ones (type 0 only when their data changed, 1-240 every
        n-th SYNC). Otherwise the event-driven ones (254, 255): when their data changed
        and the inhibit time (0x18xx:3, 100 µs) has passed since the last one, or when the
        event timer (0x18xx:5, ms) has elapsed since the last one.
        """
        if self.node.nmt.state != "OPERATIONAL":
            return []
        frames = []
        for number, cob_id, kind, inhibit, timer_ms in self._tpdos():
            synchronous = kind <= 240
            if synchronous != on_sync:
                continue
            if synchronous and kind > 1 and self.sync_count % kind:
                continue
            if not synchronous and kind not in _PDO_ASYNC_TYPES:
                continue  # 252 / 253: on remote request only, not modelled
            data = self._tpdo_data(number)
            state = self._sent_async.setdefault(number, _TpdoState())
            if synchronous:
                if kind == 0 and state.data == data:
                    continue
            else:
                since_s = now_s - state.sent_s
                changed = state.data != data and since_s >= inhibit * 1e-4 - 1e-9
                timed = timer_ms > 0 and since_s >= timer_ms / 1000.0 - 1e-9
                if not (changed or timed):
                    continue
            state.data, state.sent_s = data, now_s
            frames.append((cob_id, data))
        return frames

    def sync_cob_id(self) -> int:
        """The COB-ID this drive takes as SYNC (0x1005 bits 0-10)."""
        return self._parameter(Obj.COB_ID_SYNC, 0) & 0x7FF

    @property
    def stopped(self) -> bool:
        """NMT STOPPED: only NMT and heartbeat (CiA 301 §7.3.2.2, services per state)."""
        return bool(self.node.nmt.state == "STOPPED")

    def check_deadline(self, now_s: float) -> None:
        """RPDO1 deadline monitoring (0x1400:5) while OPERATION ENABLED."""
        timer_ms = self._parameter(Obj.RPDO1_COMMUNICATION, 5)
        drive = self.drive
        if not timer_ms or drive.state is not DriveState.OPERATION_ENABLED:
            return
        if now_s - self.last_rpdo_s <= timer_ms / 1000.0 + 1e-9:
            return
        self.rpdo_deadline_trips += 1
        option = self._parameter(Obj.ABORT_CONNECTION_OPTION, 0)
        self.send_emcy(EmcyMessage(0x8250, 0x11))
        if option == 1:
            drive.fault(0x8250, register=0x11, persistent=False)
        elif option == 2:
            drive.write_controlword(0x0000)
        elif option == 3:
            drive.write_controlword(0x0002)

    # --- NMT and faults ------------------------------------------------------------------

    def on_nmt(self, command: int) -> None:
        """An NMT command for this node (lock held)."""
        nmt = self.node.nmt
        if command == NmtCommand.RESET_NODE:
            self.node.data_store.clear()
            self.drive.reset()
        elif command == NmtCommand.RESET_COMMUNICATION:
            for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                del self.node.data_store[index]
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            nmt.stop_heartbeat()  # type: ignore[no-untyped-call]
            self._sent_async.clear()
            self._tpdo_cache = None
            nmt.send_command(command)  # INITIALISING: the boot-up message
            nmt.send_command(NmtCommand.ENTER_PRE_OPERATIONAL)
            return
        nmt.send_command(command)
        if command == NmtCommand.START:
            self.last_rpdo_s = self._now_s()

    def send_emcy(self, message: EmcyMessage) -> None:
        """Send an EMCY on 0x1014's COB-ID (CiA 301 §7.2.7; none while STOPPED or not valid)."""
        cob_id = self._parameter(Obj.COB_ID_EMCY, 0)
        if self.stopped or cob_id & _NOT_VALID:
            return
        self._network.send_message(cob_id & 0x7FF, encode_emcy(message))

    def restart(self) -> None:
        """The drive resets itself (brown-out, watchdog): as a power-on."""
        self.drive.velocity_rad_s = 0.0
        self.on_nmt(NmtCommand.RESET_NODE)


class CanOpenEmulatedBus:
    """CiA 402 drives on one virtual CAN channel; see the module docstring.

    Args:
        bus: The bus table from the team file (its interface and channel are replaced).
        devices: The drives (``EmulatedDevice`` s: node id = device id, model = EDS).
        clock: The emulated time in seconds.
        seed: Seed of the bus-error draws.
        wire_time: Frames take their time on the wire at the bus's bit rate
            (:func:`~herdsman.sim_backend.devices.can_wire.frame_time_s`): the driver's
            ``send`` returns once its frame and the drives' answers to it have arrived.

    Attributes:
        faults: What to inject.
        nodes: Node id → emulated drive.
        frames_sent: Frames the drives sent (after faults).
        handler_errors: Frames whose handling raised (logged; the drive goes on).
        handling_cpu_s: CPU time spent handling the driver's frames (it runs inside the
            driver's ``send``; benchmarks take it out of the driver's figure).
        wire: The wire's occupancy with wire time (``None`` without).

    Raises:
        SpecError: a model that is no EDS, or a node id used twice.
    """

    def __init__(
        self,
        bus: BusConfig,
        devices: Sequence[Any],
        *,
        clock: Callable[[], float],
        seed: int = 0,
        wire_time: bool = False,
    ) -> None:
        self.channel = f"herdsman-{id(self)}"
        # The drives answer from a Python thread on a shared, noisy machine: an SDO or
        # TPDO reply can take a scheduler tick, so the reply budget is at least 0.1 s.
        self._bus_config = bus.model_copy(
            update={
                "interface": "virtual",
                "port": self.channel,
                "timeout_s": max(bus.timeout_s, _MIN_REPLY_BUDGET_S),
            }
        )
        self._clock = clock
        self._time_s = clock()
        self._random = random.Random(seed)
        self.faults = CanOpenFaults()
        self.frames_sent = 0
        self.handler_errors = 0
        self.handling_cpu_s = 0.0
        self.wire = CanWire(bus.baud_rate) if wire_time else None
        self._delivering = False
        self._answer_due_s = 0.0
        self._lock = threading.RLock()
        self._closed = False
        self.schedule = _Schedule(now_s=lambda: self._time_s)
        self._can = can.Bus(interface="virtual", channel=self.channel)
        self._network = _EmulatorNetwork(self._can, self)
        self.nodes: dict[int, EmulatedCia402Node] = {}
        self._rpdo_of: dict[int, tuple[EmulatedCia402Node, int]] = {}
        try:
            for item in devices:
                device = item.device
                if device.id in self.nodes:
                    raise SpecError(f"bus {bus.name!r}: node id {device.id} used twice")
                try:
                    path = resolve_eds(device.model)
                except UnknownModelError as err:
                    raise SpecError(str(err)) from err
                motor = DriveMotor(velocity_time_constant_s=item.robot.motor_time_constant_s)
                with self._lock:
                    self.nodes[device.id] = EmulatedCia402Node(
                        device.id, path, self._network, motor=motor, now_s=self.schedule.now_s
                    )
            # The virtual bus puts each frame into every other instance's queue inside the
            # sender's send(); replacing this instance's queue (python-can 4.x: the
            # channel's list of queues and VirtualBus.queue) by one that handles frames
            # on arrival makes the wire instantaneous and needs no receive thread.
            sink = _DeliverNow(self._deliver)
            virtual_bus: Any = self._can
            with can.interfaces.virtual.channels_lock:
                queues = virtual_bus.channel
                queues[next(i for i, q in enumerate(queues) if q is virtual_bus.queue)] = sink
                virtual_bus.queue = sink
        except BaseException:
            self._can.shutdown()
            raise

    # --- EmulatedBus ---------------------------------------------------------------------

    @property
    def bus_config(self) -> BusConfig:
        """The bus table the driver uses.

        It is on ``interface = "virtual"`` and this emulator's channel, with a reply budget
        (``timeout_s``) of at least 0.1 s.
        """
        return self._bus_config

    @property
    def port(self) -> None:
        """Nothing: the driver opens the virtual channel itself, as it would a real one."""
        return None

    def advance(self, until_s: float) -> None:
        """Integrate the motors, send heartbeats and check RPDO deadlines up to ``until_s``."""
        with self._lock:
            while self._time_s < until_s - 1e-12:
                step_s = min(_STEP_S, until_s - self._time_s)
                for emulated in self.nodes.values():
                    emulated.drive.step(step_s)
                self._time_s += step_s
                self._send_due_periodic()
                self._send_async_tpdos(every_step=True)
            self._time_s = max(self._time_s, until_s)
            for emulated in self.nodes.values():
                if emulated.node_id not in self.faults.silent:
                    emulated.check_deadline(self._time_s)
            self._send_async_tpdos(every_step=False)

    def _send_async_tpdos(self, *, every_step: bool) -> None:
        """Event-driven TPDOs; per step only for drives that have one (they are rare)."""
        for emulated in self.nodes.values():
            if emulated.node_id in self.faults.silent:
                continue
            if every_step and not emulated.has_async_tpdo:
                continue
            for cob_id, data in emulated.tpdo_frames(on_sync=False, now_s=self._time_s):
                self._network.send_message(cob_id, data)

    def hardware_fault(self, device_id: int) -> None:
        """The drive overheats: EMCY 0x4310 and FAULT (fault reset works once it cooled)."""
        self.emcy(device_id, OVERHEAT_CODE, register=_OVERHEAT_REGISTER)

    def close(self) -> None:
        """Leave the virtual channel (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            self._can.shutdown()

    # --- fault injection -----------------------------------------------------------------

    def node(self, node_id: int) -> EmulatedCia402Node:
        """The emulated drive with that node id.

        Raises:
            KeyError: no such node.
        """
        return self.nodes[node_id]

    def emcy(
        self, node_id: int, code: int, *, register: int = 0x01, persistent: bool = False
    ) -> None:
        """The drive detects an error: EMCY ``code`` and FAULT.

        With ``persistent`` the cause stays: fault reset is refused until
        :meth:`clear_faults`.
        """
        with self._lock:
            emulated = self.nodes[node_id]
            emulated.drive.fault(code, register=register, persistent=persistent)
            emulated.send_emcy(EmcyMessage(code, register))

    def restart(self, node_id: int) -> None:
        """The drive restarts: boot-up message, PRE-OPERATIONAL, every object reset."""
        with self._lock:
            self.nodes[node_id].restart()

    def clear_faults(self) -> None:
        """No more injected faults; persistent drive faults become resettable."""
        with self._lock:
            self.faults.clear()
            for emulated in self.nodes.values():
                emulated.drive.persistent_fault = False

    def send_garbage(self, count: int) -> None:
        """Put ``count`` random frames on the bus (random ids, lengths and data)."""
        with self._lock:
            for _ in range(count):
                can_id = self._random.randrange(0x800)
                data = bytes(self._random.randrange(256) for _ in range(self._random.randrange(9)))
                self._can.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    # --- internals -----------------------------------------------------------------------

    def outgoing(self, can_id: int, data: bytes) -> can.Message | None:
        """The frame a drive's send becomes after the injected faults, or ``None`` if lost."""
        node_id = can_id & 0x7F
        function = can_id & 0x780
        faults = self.faults
        if node_id in faults.silent and can_id != COB.SYNC:
            return None
        if function == COB.HEARTBEAT and node_id in faults.no_heartbeat:
            return None
        if faults.drop_probability and self._random.random() < faults.drop_probability:
            return None
        if faults.corrupt_probability and self._random.random() < faults.corrupt_probability:
            self.frames_sent += 1
            if self._random.random() < 0.3:
                return can.Message(arbitration_id=can_id, is_error_frame=True, is_extended_id=False)
            size = self._random.choice([n for n in range(9) if n != len(data)])
            junk = bytes(self._random.randrange(256) for _ in range(size))
            return can.Message(arbitration_id=can_id, data=junk, is_extended_id=False)
        self.frames_sent += 1
        return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)

    def _send_due_periodic(self) -> None:
        for task in sorted(self.schedule.tasks, key=lambda t: t.next_s):
            while task.next_s <= self._time_s + 1e-12:
                task.next_s += task.period
                self._network.send_message(task.msg.arbitration_id, bytes(task.msg.data))

    def put_on_wire(self, message: can.Message) -> None:
        """Count a drive's frame on the wire (with wire time): it follows what is on it.

        An answer to the driver's frame starts once that frame has arrived; the driver's
        ``send`` waits for the last of them (see :meth:`_deliver`).
        """
        if self.wire is None:
            return
        with self._lock:
            data_bytes = 0 if message.is_remote_frame else len(message.data)
            not_before_s = self._answer_due_s if self._delivering else None
            arrival_s = self.wire.transmit(data_bytes, not_before_s=not_before_s)
            if self._delivering:
                self._answer_due_s = max(self._answer_due_s, arrival_s)

    def _deliver(self, message: can.Message) -> None:
        start_s = time.thread_time()
        due_s = 0.0
        try:
            with self._lock:
                if not self._closed:
                    if self.wire is not None:
                        data_bytes = 0 if message.is_remote_frame else len(message.data)
                        self._answer_due_s = self.wire.transmit(data_bytes)
                        self._delivering = True
                    try:
                        self._handle(message)
                    finally:
                        self._delivering = False
                        due_s = self._answer_due_s
        except Exception:  # a bad frame must not take the emulated drives down
            self.handler_errors += 1
            logger.exception("canopen emulator: handling %s failed", message)
        finally:
            self.handling_cpu_s += time.thread_time() - start_s
        # Outside the lock: the emulated motors go on while the frames are on the wire.
        wait_until(due_s)

    def _handle(self, message: can.Message) -> None:
        if message.is_error_frame or message.is_remote_frame or message.is_extended_id:
            return
        can_id, data = message.arbitration_id, bytes(message.data)
        if can_id == COB.NMT:
            try:
                command, target = decode_nmt(data)
            except FrameError:
                return
            for node_id, emulated in self.nodes.items():
                if target in (0, node_id) and node_id not in self.faults.silent:
                    emulated.on_nmt(command)
            return
        synced = False
        for node_id, emulated in self.nodes.items():
            if node_id in self.faults.silent or emulated.stopped:
                continue
            if can_id == emulated.sync_cob_id() and len(data) <= 1:
                synced = True
                emulated.sync_count += 1
                for cob_id, frame in emulated.tpdo_frames(on_sync=True, now_s=self._time_s):
                    self._network.send_message(cob_id, frame)
        if synced:
            return
        node_id = can_id & 0x7F
        emulated_node = self.nodes.get(node_id)
        if emulated_node is None or node_id in self.faults.silent or emulated_node.stopped:
            return
        rpdos = emulated_node.rpdo_cob_ids()
        if can_id in rpdos:
            emulated_node.on_rpdo(rpdos[can_id], data)
            return
        # SDO requests and whatever else canopen's LocalNode subscribes to.
        self._network.notify(can_id, bytearray(data), message.timestamp)
