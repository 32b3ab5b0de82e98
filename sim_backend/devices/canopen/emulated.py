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
* TPDOs (0x1800/0x1A00 as written) built from the mapped objects on every SYNC for
  synchronous transmission types, at the end of an :meth:`advance` when their data changed
  for event-driven ones; only in NMT OPERATIONAL;
* NMT: start, stop, pre-operational, reset communication (communication objects back to the
  EDS defaults, boot-up message) and reset node (every object, the drive too);
* heartbeats on the emulated clock (0x1017 as written), sent from :meth:`advance`;
* RPDO deadline monitoring: RPDO1's event timer (0x1400:5, ms) while OPERATION ENABLED; on
  expiry EMCY 0x8250 and the reaction of 0x6007 (1 fault, 2 disable voltage, 3 quick stop).

No thread: the emulator's end of the virtual channel hands every frame the driver sends
to the drives at once, inside the driver's ``send`` (as if the wire took no time), and
their replies go into the driver's receive queue. So by the time :meth:`advance` runs, the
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
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError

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
    EMCY_BASE,
    MODE_OF_OPERATION,
    DriveState,
    NmtCommand,
    Obj,
)
from herdsman.drivers.errors import UnknownModelError
from herdsman.sim_backend.devices.canopen.drive import Cia402Drive, DriveMotor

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
            with self.send_lock:
                self.bus.send(message)

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> PeriodicMessageTask:
        """A heartbeat task driven by :meth:`CanOpenEmulatedBus.advance`."""
        return _ClockedMessage(self._emulator.schedule, can_id, bytes(data), period, self.bus)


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
        self.node = canopen.LocalNode(node_id, object_dictionary(eds_path, node_id))
        self.drive = Cia402Drive(self._parameter, motor=motor)
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        network.add_node(self.node)
        # The NMT service is the emulator's (resets and boot-up need it); canopen's slave
        # still keeps the state and the heartbeat task.
        network.unsubscribe(COB.NMT, self.node.nmt.on_command)
        self.last_rpdo_s = 0.0
        self.sync_count = 0
        self._sent_async: dict[int, bytes] = {}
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
        drive = self.drive
        if index == Obj.CONTROLWORD:
            drive.write_controlword(int(od.decode_raw(data)))
        elif index == Obj.MODES_OF_OPERATION:
            mode = int(od.decode_raw(data))
            if mode not in _SUPPORTED_MODES:
                raise SdoAbortedError(0x06090030)  # invalid value for parameter
            drive.mode = mode
        elif index == Obj.TARGET_VELOCITY:
            drive.target_velocity_units = int(od.decode_raw(data))
        elif index == Obj.TARGET_POSITION:
            drive.target_position_units = int(od.decode_raw(data))
        elif index == Obj.TARGET_TORQUE:
            drive.target_torque_permille = int(od.decode_raw(data))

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

    def tpdo_frames(self, *, on_sync: bool) -> list[tuple[int, bytes]]:
        """The TPDOs due now: synchronous ones on a SYNC, changed event-driven ones else."""
        if self.node.nmt.state != "OPERATIONAL":
            return []
        frames = []
        for number in range(self._pdo_count(Obj.TPDO1_COMMUNICATION)):
            communication = Obj.TPDO1_COMMUNICATION + number
            cob_id = self._cob_id(communication)
            if cob_id is None:
                continue
            kind = self._parameter(communication, 2)
            synchronous = kind <= 240
            if synchronous != on_sync:
                continue
            if synchronous and kind > 1 and self.sync_count % kind:
                continue
            entries = self._mapping(Obj.TPDO1_MAPPING + number)
            data = b"".join(
                self.node.get_data(e.index, e.subindex)[: e.bits // 8] for e in entries
            )
            if not synchronous:
                if self._sent_async.get(number) == data:
                    continue
                self._sent_async[number] = data
            frames.append((cob_id, data))
        return frames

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
            nmt.send_command(command)  # INITIALISING: the boot-up message
            nmt.send_command(NmtCommand.ENTER_PRE_OPERATIONAL)
            return
        nmt.send_command(command)
        if command == NmtCommand.START:
            self.last_rpdo_s = self._now_s()

    def send_emcy(self, message: EmcyMessage) -> None:
        """Send an EMCY from this node."""
        self._network.send_message(EMCY_BASE + self.node_id, encode_emcy(message))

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
        wire_time: Unused: the virtual bus has no wire time (frames are delivered at once).

    Attributes:
        faults: What to inject.
        nodes: Node id → emulated drive.
        frames_sent: Frames the drives sent (after faults).
        handler_errors: Frames whose handling raised (logged; the drive goes on).
        handling_cpu_s: CPU time spent handling the driver's frames (it runs inside the
            driver's ``send``; benchmarks take it out of the driver's figure).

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
            self._time_s = max(self._time_s, until_s)
            for emulated in self.nodes.values():
                if emulated.node_id not in self.faults.silent:
                    emulated.check_deadline(self._time_s)
                    for cob_id, data in emulated.tpdo_frames(on_sync=False):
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

    def _deliver(self, message: can.Message) -> None:
        start_s = time.thread_time()
        try:
            with self._lock:
                if not self._closed:
                    self._handle(message)
        except Exception:  # a bad frame must not take the emulated drives down
            self.handler_errors += 1
            logger.exception("canopen emulator: handling %s failed", message)
        finally:
            self.handling_cpu_s += time.thread_time() - start_s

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
        if can_id == COB.SYNC:
            for node_id, emulated in self.nodes.items():
                if node_id in self.faults.silent:
                    continue
                emulated.sync_count += 1
                for cob_id, frame in emulated.tpdo_frames(on_sync=True):
                    self._network.send_message(cob_id, frame)
            return
        node_id = can_id & 0x7F
        emulated_node = self.nodes.get(node_id)
        if emulated_node is None or node_id in self.faults.silent:
            return
        rpdos = emulated_node.rpdo_cob_ids()
        if can_id in rpdos:
            emulated_node.on_rpdo(rpdos[can_id], data)
            return
        # SDO requests and whatever else canopen's LocalNode subscribes to.
        self._network.notify(can_id, bytearray(data), message.timestamp)
