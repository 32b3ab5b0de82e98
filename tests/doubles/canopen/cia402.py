"""CiA 402 drives on python-can's virtual bus, written from the standards, not from herdsman.

Built only from ``canopen`` (``LocalNode`` from the shipped EDS file, its SDO server, its
PDO maps and EMCY producer), ``python-can`` and the documents:

* CiA 301 v4.2: §7.2.8.3.1 NMT commands and §7.3.2 the NMT slave state machine
  (INITIALISING sends the boot-up message, a heartbeat with state 0, and enters
  PRE-OPERATIONAL; reset communication restores 0x1000-0x1FFF; reset node restores every
  object); §7.2.8.3.2 heartbeat producer 0x1017 (ms, 0 = off); §7.2.2 PDOs: an RPDO of the
  wrong length is not processed and answered with EMCY 0x8210 (too short) or 0x8220 (too
  long); synchronous TPDOs (transmission type 1-240) answer every n-th SYNC; PDOs only in
  OPERATIONAL; §7.2.2.5 RPDO event timer 0x1400:5 as deadline monitoring, expiry =
  EMCY 0x8250 "RPDO timeout"; §7.2.7 EMCY (error code, error register 0x1001, 5
  manufacturer bytes; none in STOPPED), EMCY 0x0000 after an error reset.
* CiA 402 (IEC 61800-7-201) §6.3 the power drive state machine and its transitions 2-16,
  the controlword commands (table "device control commands": shutdown x110, switch on
  0111, disable voltage xx0x, quick stop x01x, disable operation 0111, enable operation
  1111, fault reset = rising edge of bit 7) and statusword state coding (bits 0-3, 5, 6;
  bit 4 voltage enabled, bit 7 warning, bit 9 remote, bit 10 target reached); 0x605A quick
  stop option codes (0 disable drive function, 1/5 slow down on the profile deceleration,
  2/6 on the quick stop deceleration, 3/4/7/8 at the current limit; 1-4 then SWITCH ON
  DISABLED, 5-8 stay in QUICK STOP ACTIVE, from where "enable operation" is transition
  16); 0x6007 abort connection option (0 none, 1 fault, 2 disable voltage, 3 quick stop);
  0x603F error code; profile velocity mode (0x60FF target, 0x6083 acceleration, 0x606C
  actual). Only profile velocity mode (3) is accepted in 0x6060.

Time is the double's own clock (:meth:`Cia402DoubleBus.advance`): heartbeats, motion and
the deadline monitor run on it, so a test's stalls are exact. Frames are handled in
canopen's Notifier thread, as a device answers on its own; one lock guards each drive.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.pdo.base import PdoMap
from canopen.sdo.exceptions import SdoAbortedError

__all__ = ["EDS_PATH", "Cia402DoubleBus", "Cia402DoubleDrive", "PowerState"]

EDS_PATH: Final = (
    Path(__file__).resolve().parents[3] / "config" / "data" / "eds" / "herdsman_cia402.eds"
)
"""The EDS file shipped with the project: the object dictionary of every double drive."""

# NMT states (CiA 301 §7.2.8.3.2.1, the heartbeat byte).
INITIALISING: Final = 0x00
STOPPED: Final = 0x04
OPERATIONAL: Final = 0x05
PRE_OPERATIONAL: Final = 0x7F

_STEP_S: Final = 0.001
_COAST_TIME_CONSTANT_S: Final = 0.05
_PROFILE_VELOCITY_MODE: Final = 3


class PowerState:
    """CiA 402 states, with the statusword bits 0-3, 5, 6 each shows."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"

    BITS: Final = {
        NOT_READY_TO_SWITCH_ON: 0b0000_0000,
        SWITCH_ON_DISABLED: 0b0100_0000,
        READY_TO_SWITCH_ON: 0b0010_0001,
        SWITCHED_ON: 0b0010_0011,
        OPERATION_ENABLED: 0b0010_0111,
        QUICK_STOP_ACTIVE: 0b0000_0111,
        FAULT_REACTION_ACTIVE: 0b0000_1111,
        FAULT: 0b0000_1000,
    }


_POWERED: Final = frozenset(
    {
        PowerState.READY_TO_SWITCH_ON,
        PowerState.SWITCHED_ON,
        PowerState.OPERATION_ENABLED,
        PowerState.QUICK_STOP_ACTIVE,
    }
)


def _command(controlword: int) -> str:
    """The device control command of controlword bits 0-3 (CiA 402 table, bit 7 apart)."""
    if not controlword & 0b0010:
        return "disable voltage"
    if not controlword & 0b0100:
        return "quick stop"
    if not controlword & 0b0001:
        return "shutdown"
    if not controlword & 0b1000:
        return "switch on"  # also "disable operation" from OPERATION ENABLED
    return "enable operation"


class Cia402DoubleDrive:
    """One drive: a canopen ``LocalNode`` plus the CiA 402 behaviour behind its objects.

    Args:
        network: The double's canopen network.
        node_id: Node id.
        clock: The double's time, s.

    Attributes:
        state: The power drive state (a :class:`PowerState` value).
        nmt_state: The NMT state byte.
        velocity_units_s: Actual velocity, position units per second.
        position_units: Actual position.
        silent: Cut off the bus (hears and sends nothing).
        heartbeat_muted: Sends no heartbeats (everything else works).
        sends_boot_up: Sends the boot-up message on reset (a non-conforming node does not).
        deadline_trips: RPDO timeouts so far.
    """

    def __init__(self, network: canopen.Network, node_id: int, clock: Any) -> None:
        self.node = canopen.LocalNode(node_id, str(EDS_PATH))
        self.node_id = node_id
        self._network = network
        self._clock = clock
        self.lock = threading.RLock()
        self.state = PowerState.SWITCH_ON_DISABLED
        self.nmt_state = INITIALISING
        self.velocity_units_s = 0.0
        self.position_units = 0.0
        self.warning = False
        self.error_code = 0
        self.error_register = 0
        self._fault_present = False
        self._controlword = 0
        self.silent = False
        self.heartbeat_muted = False
        self.sends_boot_up = True
        self.deadline_trips = 0
        self._next_heartbeat_s = math.inf
        self._last_rpdo_s: float | None = None
        self._sync_count = 0
        self._subscribed: list[tuple[int, Any]] = []
        network.add_node(self.node)
        # canopen's NMT slave neither sends the boot-up nor restores objects on a reset:
        # the double takes NMT itself.
        network.unsubscribe(0, self.node.nmt.on_command)
        # Its heartbeat producer (started when 0x1017 is written) sends on the wall clock,
        # from python-can's cyclic send thread; the double's heartbeats follow its own
        # clock (step), so a muted or emulated-time heartbeat is what the driver sees.
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        network.subscribe(0, self._on_nmt)
        network.subscribe(0x80, self._on_sync)
        self.node.add_read_callback(self._read_object)
        self.node.add_write_callback(self._write_object)
        for pdo_map in self.node.rpdo.map.values():
            pdo_map.add_callback(self._on_rpdo)

    # --- objects -------------------------------------------------------------------------

    def _u(self, index: int, subindex: int = 0) -> int:
        """A stored (not live) object: as written, else the EDS default."""
        item = self.node.object_dictionary[index]
        od = item if isinstance(item, ODVariable) else item[subindex]
        stored = self.node.data_store.get(index, {}).get(od.subindex)
        if stored is not None:
            return int(od.decode_raw(stored))
        return int(od.value if od.value is not None else od.default)

    @property
    def statusword(self) -> int:
        """Statusword 0x6041: state bits, voltage enabled, warning, remote, target reached."""
        word = PowerState.BITS[self.state]
        if self.state in _POWERED:
            word |= 1 << 4
        if self.warning:
            word |= 1 << 7
        word |= 1 << 9
        target = self._u(0x60FF)
        if self.state == PowerState.OPERATION_ENABLED and abs(self.velocity_units_s - target) < 1:
            word |= 1 << 10
        return word

    def _read_object(self, *, index: int, subindex: int, od: Any) -> int | None:
        with self.lock:
            return self._live(index)

    def _live(self, index: int) -> int | None:
        if index == 0x6041:
            return self.statusword
        if index == 0x6064:
            return round(self.position_units)
        if index == 0x606C:
            return round(self.velocity_units_s)
        if index == 0x6077:
            return 0  # no torque model: the double runs profile velocity only
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return self.error_register
        if index == 0x6061:
            return self._u(0x6060)
        return None

    def _write_object(self, *, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self.lock:
            self._write(index, od.decode_raw(data))

    def _write(self, index: int, value: Any) -> None:
        if index == 0x6060 and value != _PROFILE_VELOCITY_MODE:
            raise SdoAbortedError(0x06090030)  # invalid value: only profile velocity here
        if index in (0x605A,) and not 0 <= value <= 8:
            raise SdoAbortedError(0x06090030)
        if index == 0x6007 and not 0 <= value <= 3:
            raise SdoAbortedError(0x06090030)
        if index == 0x1017:
            self._next_heartbeat_s = self._clock() + value / 1000.0 if value else math.inf
        if index == 0x6040:
            self._on_controlword(int(value))

    # --- CiA 402 state machine ---------------------------------------------------------

    def _on_controlword(self, word: int) -> None:
        rising_reset = bool(word & 0x80) and not self._controlword & 0x80
        self._controlword = word
        state = self.state
        if state == PowerState.FAULT:
            if rising_reset and not self._fault_present:
                self.state = PowerState.SWITCH_ON_DISABLED  # 15
                self.error_code = 0
                self.error_register = 0
                self._emcy(0x0000, 0)
            return
        if state in (PowerState.FAULT_REACTION_ACTIVE, PowerState.NOT_READY_TO_SWITCH_ON):
            return
        command = _command(word)
        if state == PowerState.SWITCH_ON_DISABLED:
            if command in ("shutdown",):
                self.state = PowerState.READY_TO_SWITCH_ON  # 2
        elif state == PowerState.READY_TO_SWITCH_ON:
            if command == "switch on":
                self.state = PowerState.SWITCHED_ON  # 3
            elif command == "enable operation":
                self.state = PowerState.OPERATION_ENABLED  # 3 + 4
            elif command in ("disable voltage", "quick stop"):
                self.state = PowerState.SWITCH_ON_DISABLED  # 7
        elif state == PowerState.SWITCHED_ON:
            if command == "enable operation":
                self.state = PowerState.OPERATION_ENABLED  # 4
            elif command == "shutdown":
                self.state = PowerState.READY_TO_SWITCH_ON  # 6
            elif command in ("disable voltage", "quick stop"):
                self.state = PowerState.SWITCH_ON_DISABLED  # 10
        elif state == PowerState.OPERATION_ENABLED:
            if command == "switch on":
                self.state = PowerState.SWITCHED_ON  # 5
            elif command == "shutdown":
                self.state = PowerState.READY_TO_SWITCH_ON  # 8
            elif command == "disable voltage":
                self.state = PowerState.SWITCH_ON_DISABLED  # 9
            elif command == "quick stop":
                self._quick_stop()  # 11
        elif state == PowerState.QUICK_STOP_ACTIVE:
            if command == "disable voltage":
                self.state = PowerState.SWITCH_ON_DISABLED  # 12
            elif command == "enable operation" and self._u(0x605A) >= 5:
                self.state = PowerState.OPERATION_ENABLED  # 16

    def _quick_stop(self) -> None:
        if self._u(0x605A) == 0:
            self.state = PowerState.SWITCH_ON_DISABLED  # disable drive function
        else:
            self.state = PowerState.QUICK_STOP_ACTIVE

    def fault(self, code: int, register: int, *, persistent: bool = False) -> None:
        """An error the drive must stop for: EMCY, FAULT REACTION ACTIVE, then FAULT."""
        with self.lock:
            self.error_code = code
            self.error_register = register
            self._fault_present = persistent
            if self.state not in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
                self.state = PowerState.FAULT_REACTION_ACTIVE  # 13
            self._emcy(code, register)

    def warn(self, code: int, register: int) -> None:
        """An error the drive goes on with: EMCY and statusword bit 7."""
        with self.lock:
            self.warning = True
            self._emcy(code, register)

    def clear_fault_cause(self) -> None:
        """The cause of a persistent fault is gone: fault reset will work."""
        with self.lock:
            self._fault_present = False

    # --- NMT ---------------------------------------------------------------------------

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or self.silent:
            return
        command, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        with self.lock:
            if command == 0x01:
                self._enter(OPERATIONAL)
            elif command == 0x02:
                self._enter(STOPPED)
            elif command == 0x80:
                self._enter(PRE_OPERATIONAL)
            elif command == 0x81:
                self.reset_node()
            elif command == 0x82:
                self._reset_communication()

    def _enter(self, nmt_state: int) -> None:
        self.nmt_state = nmt_state
        self.node.nmt.state = {
            OPERATIONAL: "OPERATIONAL",
            STOPPED: "STOPPED",
            PRE_OPERATIONAL: "PRE-OPERATIONAL",
        }[nmt_state]
        if nmt_state == OPERATIONAL:
            self._load_pdos()
            self._last_rpdo_s = None  # deadline monitoring starts with the first RPDO

    def _reset_communication(self) -> None:
        for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
            del self.node.data_store[index]
        self._boot()

    def reset_node(self) -> None:
        """Reset application: every object to its default, the power stage off, boot-up."""
        with self.lock:
            self.node.data_store.clear()
            self.state = PowerState.SWITCH_ON_DISABLED
            self.velocity_units_s = 0.0
            self.warning = False
            self._controlword = 0
            self._boot()

    def _boot(self) -> None:
        self.nmt_state = INITIALISING
        self._unload_pdos()
        if self.sends_boot_up:
            self._send(0x700 + self.node_id, bytes((INITIALISING,)))
        self.nmt_state = PRE_OPERATIONAL
        self.node.nmt.state = "PRE-OPERATIONAL"
        period_ms = self._u(0x1017)
        self._next_heartbeat_s = self._clock() + period_ms / 1000.0 if period_ms else math.inf

    # --- PDOs --------------------------------------------------------------------------

    def _unload_pdos(self) -> None:
        for cob_id, callback in self._subscribed:
            self._network.unsubscribe(cob_id, callback)
        self._subscribed = []

    def _load_pdos(self) -> None:
        """Take the PDO parameters as written (canopen's PdoMap.read from the own store)."""
        self._unload_pdos()
        for maps in (self.node.rpdo, self.node.tpdo):
            for pdo_map in maps.map.values():
                pdo_map.read(from_od=False)
                # PdoMap.read subscribes enabled maps; remember them to unsubscribe later.
                if pdo_map.enabled and pdo_map.cob_id is not None:
                    self._subscribed.append((pdo_map.cob_id, pdo_map.on_message))
        for pdo_map in self.node.tpdo.map.values():
            if pdo_map.enabled and pdo_map.cob_id is not None:
                # A TPDO of this node is not something it receives.
                self._network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
                self._subscribed.remove((pdo_map.cob_id, pdo_map.on_message))

    @staticmethod
    def _length(pdo_map: PdoMap) -> int:
        return sum(variable.length for variable in pdo_map) // 8

    def _on_rpdo(self, pdo_map: PdoMap) -> None:
        with self.lock:
            if self.silent or self.nmt_state != OPERATIONAL:
                return
            expected = self._length(pdo_map)
            if len(pdo_map.data) != expected:
                self._emcy(0x8210 if len(pdo_map.data) < expected else 0x8220, 0x11)
                return
            if pdo_map.cob_id == self.node.rpdo.map[1].cob_id:
                self._last_rpdo_s = self._clock()
            words = []
            for variable in pdo_map:
                index = variable.od.index
                if index == 0x6040:
                    words.append(int(variable.raw))
                else:
                    self.node.data_store.setdefault(index, {})[variable.od.subindex] = bytes(
                        variable.get_data()
                    )
            # Targets first, then the controlword that acts on them.
            for word in words:
                self.node.data_store.setdefault(0x6040, {})[0] = struct.pack("<H", word)
                self._on_controlword(word)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self.lock:
            if self.silent or self.nmt_state != OPERATIONAL or len(data) > 1:
                return
            self._sync_count += 1
            for pdo_map in self.node.tpdo.map.values():
                kind = pdo_map.trans_type
                if not pdo_map.enabled or kind is None or not 1 <= kind <= 240:
                    continue
                if self._sync_count % kind:
                    continue
                for variable in pdo_map:
                    value = self._read_object(
                        index=variable.od.index, subindex=variable.od.subindex, od=variable.od
                    )
                    variable.raw = (
                        value
                        if value is not None
                        else variable.od.decode_raw(
                            self.node.get_data(variable.od.index, variable.od.subindex)
                        )
                    )
                self._send(pdo_map.cob_id, bytes(pdo_map.data))

    # --- time ----------------------------------------------------------------------------

    def step(self, now_s: float, step_s: float) -> None:
        """Motion, heartbeat and deadline monitor for one step ending at ``now_s``."""
        with self.lock:
            self._move(step_s)
            if now_s + 1e-12 >= self._next_heartbeat_s:
                period_ms = self._u(0x1017)
                self._next_heartbeat_s += period_ms / 1000.0 if period_ms else math.inf
                if not self.heartbeat_muted:
                    self._send(0x700 + self.node_id, bytes((self.nmt_state,)))
            self._check_deadline(now_s)

    def _move(self, step_s: float) -> None:
        v = self.velocity_units_s
        if self.state == PowerState.OPERATION_ENABLED:
            target = max(-self._u(0x607F), min(self._u(0x607F), self._u(0x60FF)))
            v = self._ramp(v, target, self._u(0x6083) * step_s)
        elif self.state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE):
            option = self._u(0x605A)
            rate = self._u(0x6084) if option in (1, 5) else self._u(0x6085)
            v = self._ramp(v, 0.0, rate * step_s)
            if v == 0.0 and self.state == PowerState.FAULT_REACTION_ACTIVE:
                self.state = PowerState.FAULT  # 14
            elif v == 0.0 and 1 <= option <= 4:
                self.state = PowerState.SWITCH_ON_DISABLED  # 12
        else:
            v *= math.exp(-step_s / _COAST_TIME_CONSTANT_S)  # power stage off: it coasts
            if abs(v) < 1.0:
                v = 0.0
        self.velocity_units_s = v
        self.position_units += v * step_s

    @staticmethod
    def _ramp(value: float, target: float, change: float) -> float:
        if abs(target - value) <= change:
            return target
        return value + math.copysign(change, target - value)

    def _check_deadline(self, now_s: float) -> None:
        # CiA 301: monitoring starts with the first RPDO, in OPERATIONAL, whatever the drive
        # state; one expiry per loss (the next RPDO starts it again).
        last_s = self._last_rpdo_s
        if self.silent or self.nmt_state != OPERATIONAL or last_s is None:
            return
        timer_ms = self._u(0x1400, 5)
        if not timer_ms or now_s - last_s <= timer_ms / 1000.0 + 1e-9:
            return
        self._last_rpdo_s = None
        self.deadline_trips += 1
        self._emcy(0x8250, 0x11)
        option = self._u(0x6007)
        if option == 1 and self.state not in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            self.error_code = 0x8250
            self.error_register = 0x11
            self.state = PowerState.FAULT_REACTION_ACTIVE
        elif option == 2 and self.state in _POWERED:
            self.state = PowerState.SWITCH_ON_DISABLED  # 7 / 9 / 10 / 12
        elif option == 3 and self.state == PowerState.OPERATION_ENABLED:
            self._quick_stop()  # 11
        elif option == 3 and self.state in (PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON):
            self.state = PowerState.SWITCH_ON_DISABLED  # 7 / 10

    # --- sending ---------------------------------------------------------------------

    def _emcy(self, code: int, register: int) -> None:
        if self.nmt_state == STOPPED:
            return
        self._send(0x80 + self.node_id, struct.pack("<HB5s", code, register, bytes(5)))

    def _send(self, can_id: int, data: bytes) -> None:
        if self.silent:
            return
        self._network.send_message(can_id, data)


class Cia402DoubleBus:
    """Double drives on one python-can virtual channel, on the double's own clock.

    Args:
        node_ids: The drives' node ids.

    Attributes:
        channel: The virtual channel the driver opens.
        time_s: The double's clock, s.
    """

    def __init__(self, node_ids: Iterable[int]) -> None:
        self.channel = f"double-{id(self)}"
        self.time_s = 0.0
        self._bus = can.Bus(interface="virtual", channel=self.channel)
        self._network = canopen.Network(self._bus)
        self.drives = {
            node_id: Cia402DoubleDrive(self._network, node_id, self.now_s) for node_id in node_ids
        }
        # One listener of ours instead of canopen's: it marks each frame handled, so that
        # advance() can wait until the drives have taken every frame sent to them so far
        # (the clock must not run ahead of the device's own receive thread).
        self._network.listeners = [self._dispatch]  # type: ignore[list-item]
        self._network.connect()
        for drive in self.drives.values():
            with drive.lock:
                drive.reset_node()  # power on: boot-up, PRE-OPERATIONAL

    def now_s(self) -> float:
        """The double's clock, s."""
        return self.time_s

    def _dispatch(self, message: can.Message) -> None:
        try:
            if not (message.is_error_frame or message.is_remote_frame):
                self._network.notify(message.arbitration_id, message.data, message.timestamp)
        finally:
            self._bus.queue.task_done()  # type: ignore[attr-defined]

    def settle(self, timeout_s: float = 5.0) -> None:
        """Wait (bounded) until every frame sent to the drives so far has been handled."""
        pending = self._bus.queue  # type: ignore[attr-defined]
        deadline = time.monotonic() + timeout_s
        while pending.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.0002)

    def advance(self, until_s: float) -> None:
        """Run every drive up to ``until_s`` in 1 ms steps (after the frames sent so far)."""
        self.settle()
        while self.time_s < until_s - 1e-12:
            step_s = min(_STEP_S, until_s - self.time_s)
            self.time_s += step_s
            for drive in self.drives.values():
                drive.step(self.time_s, step_s)
        self.time_s = max(self.time_s, until_s)

    def drive(self, node_id: int) -> Cia402DoubleDrive:
        """The drive with that node id."""
        return self.drives[node_id]

    def close(self) -> None:
        """Stop the notifier and leave the channel (idempotent)."""
        notifier = self._network.notifier
        if notifier is not None:
            notifier.stop(timeout=1.0)
            self._network.notifier = None
        self._bus.shutdown()
