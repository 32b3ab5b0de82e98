"""One emulated CiA 402 drive: a canopen ``LocalNode`` from its EDS and a drive model.

What :class:`~herdsman.sim_backend.devices.canopen.emulated.CanOpenEmulatedBus` adds to
canopen's ``LocalNode`` for each drive (see that module's docstring for the fidelity
table): live objects read from the drive model, writes checked as CiA 301 §7.5.2 and
CiA 402 say (PDO communication and mapping parameters, modes, option codes, ramps),
RPDOs applied with the mapping the driver wrote (targets before the controlword), TPDOs
built for SYNC and event-driven transmission types, RPDO deadline monitoring, NMT
resets and EMCYs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from herdsman.drivers.canopen.codec import EmcyMessage, PdoEntry, encode_emcy
from herdsman.drivers.canopen.eds import object_dictionary
from herdsman.drivers.canopen.objects import (
    COB,
    MODE_OF_OPERATION,
    DriveState,
    NmtCommand,
    Obj,
)
from herdsman.sim_backend.devices.canopen.drive import Cia402Drive, DriveMotor
from herdsman.sim_backend.devices.canopen.sdo_server import DriveNode

__all__ = ["EmulatedCia402Node"]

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
_ABORT_CANNOT_MAP: Final = 0x06040041
_ABORT_MAP_TOO_LONG: Final = 0x06040042
_ABORT_INCOMPATIBLE: Final = 0x06040043
_ABORT_INVALID_VALUE: Final = 0x06090030
_ABORT_VALUE_TOO_HIGH: Final = 0x06090031
_ABORT_VALUE_TOO_LOW: Final = 0x06090032
_ABORT_NO_OBJECT: Final = 0x06020000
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
        network: canopen.Network,
        *,
        motor: DriveMotor,
        now_s: Callable[[], float],
    ) -> None:
        self.node_id = node_id
        self._network = network
        self._now_s = now_s
        self.node = DriveNode(node_id, object_dictionary(eds_path, node_id))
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
