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

Each drive is an :class:`~herdsman.sim_backend.devices.canopen.node.EmulatedCia402Node` (its
object checks, PDOs, deadline monitor, NMT and EMCY) with the SDO server of
:mod:`~herdsman.sim_backend.devices.canopen.sdo_server`; this module is the bus: the
virtual channel, the emulated clock, the wire and the injected faults.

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
from canopen.network import PeriodicMessageTask

from herdsman.config.hardware import BusConfig
from herdsman.controller.hal.errors import SpecError
from herdsman.drivers.canopen.codec import EmcyMessage, FrameError, decode_nmt
from herdsman.drivers.canopen.eds import resolve_eds
from herdsman.drivers.canopen.objects import COB
from herdsman.drivers.errors import UnknownModelError
from herdsman.sim_backend.devices.can_wire import CanWire
from herdsman.sim_backend.devices.canopen.drive import DriveMotor
from herdsman.sim_backend.devices.canopen.node import EmulatedCia402Node
from herdsman.sim_backend.devices.pacing import wait_until

__all__ = ["CanOpenEmulatedBus", "CanOpenFaults", "EmulatedCia402Node"]

logger = logging.getLogger(__name__)

OVERHEAT_CODE: Final = 0x4310
"""EMCY code of :meth:`CanOpenEmulatedBus.hardware_fault`: excess temperature, drive."""
_OVERHEAT_REGISTER: Final = 0x09  # generic + temperature
_STEP_S: Final = 0.001
_MIN_REPLY_BUDGET_S: Final = 0.1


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
