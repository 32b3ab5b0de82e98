"""A Dynamixel Protocol 2.0 servo chain as a :class:`~herdsman.drivers.bus.DeviceBus`.

Built on dynamixel-sdk's low-level API (``PortHandler``, ``PacketHandler``): per control
cycle one SYNC_WRITE per goal register in use and one SYNC_READ (FAST_SYNC_READ when every
servo's firmware has it) of Present Current, Velocity and Position (addresses 126–135 on
every X-series model). The SDK's ``GroupSyncRead`` gives up at the first servo that does
not answer and drops every status packet after it, and it discards the error byte; this
driver sends the same SYNC_READ and collects the status packets itself with the SDK's
``rxPacket``, so a missing servo costs only its own reading and the alert bit (0x80) of every
reply is seen.

Rules the driver keeps:

* A failed read is never a value: a slot that did not answer is ``ok = False``.
* An alert bit makes the driver read Hardware Error Status (70); a non-zero value latches a
  fault (``"overheating, overload"``) until :meth:`DynamixelBus.rearm`, which REBOOTs the
  servo. A faulted slot gets no goals.
* The Bus Watchdog (98) is armed at activation. When the service stalls longer than the
  watchdog, the servos stop themselves and refuse goals until the watchdog is cleared: the
  driver sees the gap in its own write times (0.8 × ``watchdog_s`` on the plant clock) and
  clears and re-arms before the next goal; no robot is faulted. Per phase of the loop
  (read → compute → write → advance): a stall in advance, in the read or in the compute
  phase shows as the gap at the next write, which re-arms before its goals; a stall inside
  a write after its ``now_s`` was taken lets that write's goals reach tripped servos, which
  refuse them, and the next write sees the gap and re-arms (one cycle later). Reads go on
  throughout: a tripped watchdog refuses only goal writes.
* A servo in velocity mode that turns at less than a fifth of its (clamped) goal for
  :data:`STALL_TIME_S` is latched as stalled (a jammed wheel): the servo's own overload
  protection takes seconds, and a robot dragging a dead wheel must stop now.
* One lock per port (the SDK's PortHandler is not thread-safe): every transaction group
  holds it, including ``herdsman scan`` on the same port.
* Configuration transactions are retried ``retries`` times; cycle transactions are not
  retried (the next cycle is the retry).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import BusBase, BusSample, GoalKind, SlotSpec
from herdsman.drivers.dynamixel.control_table import (
    Item,
    ModelInfo,
    OperatingMode,
    describe,
    model_by_name,
    model_by_number,
)
from herdsman.drivers.dynamixel.cycle import (
    READ_LENGTH,
    READ_START,
    ReadPlan,
    ServoUnits,
    SyncWritePlan,
    fast_records,
)
from herdsman.drivers.dynamixel.port import open_port_handler
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    Packet,
    PacketParser,
    encode_instruction,
    parse_fast_read_status,
    sync_read_parameters,
)
from herdsman.drivers.errors import (
    DeviceFaultError,
    DeviceMismatchError,
    DeviceMissingError,
    DriverError,
    UnknownModelError,
)

__all__ = ["DynamixelBus", "ServoInfo", "open_port_handler"]

_PROTOCOL_VERSION: Final = 2.0
_ALERT_BIT: Final = 0x80
_WATCHDOG_UNIT_S: Final = 0.020
_READ_START: Final = READ_START
_READ_LENGTH: Final = READ_LENGTH
_READ_ITEMS: Final = (Item.PRESENT_CURRENT, Item.PRESENT_VELOCITY, Item.PRESENT_POSITION)
# The block as read: signed 16-bit current (or load), signed 32-bit velocity and position.
_PRESENT: Final = struct.Struct("<hii")
_GOAL_4: Final = struct.Struct("<Bi")
_GOAL_2: Final = struct.Struct("<Bh")
_NO_READING: Final = (0, 0, 0)
_SYNC_HEADER: Final = struct.Struct("<HH")  # SYNC_WRITE: start address, data length
_FLUSH_LIMIT_S: Final = 0.05  # longest wait for late replies to stop (see _flush_late_replies)

_MODE_REGISTER: Final = {
    "velocity": OperatingMode.VELOCITY,
    "position": OperatingMode.POSITION,
    "extended_position": OperatingMode.EXTENDED_POSITION,
    "current": OperatingMode.CURRENT,
}
_MODE_GOAL_ITEM: Final = {
    "velocity": Item.GOAL_VELOCITY,
    "position": Item.GOAL_POSITION,
    "extended_position": Item.GOAL_POSITION,
    "current": Item.GOAL_CURRENT,
}

STALL_TIME_S: Final = 0.5
"""How long a velocity-mode servo may lag far behind its goal before it is latched stalled."""
# Goals below this (rad/s) are "stand still": a servo holding zero cannot be stalled.
_STALL_MIN_GOAL_RAD_S: Final = 0.5
_STALL_FRACTION: Final = 0.2


@dataclass(frozen=True, kw_only=True)
class ServoInfo:
    """What a servo said about itself when the bus was opened.

    Attributes:
        device_id: Its id.
        model: Its control table.
        firmware_version: Firmware Version (6).
        operating_mode: Operating Mode (11) as found.
        return_delay_time_us: Return Delay Time (9) in µs (register × 2 µs).
        bus_watchdog: Bus Watchdog (98) as found (20 ms units; -1 = tripped).
        hardware_error: Hardware Error Status (70) as found.
        velocity_limit: Velocity Limit (44) in device units.
        current_limit: Current Limit (38) in device units, or 0 if the model has none.
        min_position_ticks: Min Position Limit (52).
        max_position_ticks: Max Position Limit (48).
    """

    device_id: int
    model: ModelInfo
    firmware_version: int
    operating_mode: int
    return_delay_time_us: int
    bus_watchdog: int
    hardware_error: int
    velocity_limit: int
    current_limit: int
    min_position_ticks: int
    max_position_ticks: int


def _result_text(handler: Any, result: int, error: int = 0) -> str:
    if result != COMM_SUCCESS:
        text: str = handler.getTxRxResult(result)
        return text.removeprefix("[TxRxResult] ")
    packet_text: str = handler.getRxPacketError(error)
    return packet_text.removeprefix("[RxPacketError] ")


class DynamixelBus(BusBase):
    """One Dynamixel chain on one serial port; see the module docstring.

    Args:
        config: The bus from the team file (port, baud rate, latency timer, retries).
        slots: The servos on it, in slot order.
        settings: The team's ``[hardware]`` table (watchdog, stop behaviour).
        port: An already-open serial-like object to use instead of opening ``config.port``
            (an emulated transport), or ``None``.
    """

    def __init__(
        self,
        config: BusConfig,
        slots: Sequence[SlotSpec],
        *,
        settings: HardwareConfig,
        port: Any = None,
    ) -> None:
        super().__init__(config, slots, settings=settings)
        self._serial = port
        self._handler: Any = None
        self._parser = PacketParser()
        self._port: Any = None
        n = len(self._slots)
        self._ids = [int(slot.device_id) for slot in self._slots]
        self._modes = [str(slot.mode) for slot in self._slots]
        self._info: list[ServoInfo] = []
        # Per-slot state as plain lists (see cycle: the cycle works on lists).
        self._fault = [""] * n
        self._stopped = [False] * n
        self._last_position_rad = [0.0] * n
        self._goal_rad_s = [0.0] * n
        self._misses = [0] * n
        # Which slots are still asked (one byte each), recomputed when a miss count
        # reaches the limit or a re-arm resets it (None: to recompute).
        self._asked: bytes | None = None
        self._stall_since_s = [math.nan] * n
        self._stall_watch = False
        self._last_write_s: float | None = None
        self._fast = False
        self.watchdog_rearms = 0
        """How many times a stall made the driver clear and re-arm the watchdogs."""
        self.fast_read_fallbacks = 0
        """Cycles whose FAST_SYNC_READ failed and fell back to a plain SYNC_READ."""
        self.late_reply_flushes = 0
        """Times the driver waited out late replies after an incomplete read."""
        self._late_replies_possible = False
        # Per-cycle packets, built once per set of servos (see _goal_packets, _read_plan).
        self._write_plans: dict[bytes, list[SyncWritePlan]] = {}
        self._read_plans: dict[bytes, ReadPlan] = {}

    # -- DeviceBus ----------------------------------------------------------------------

    @property
    def servos(self) -> tuple[ServoInfo, ...]:
        """What each servo reported at :meth:`open`, in slot order."""
        return tuple(self._info)

    @property
    def uses_fast_sync_read(self) -> bool:
        """Whether cycles read with FAST_SYNC_READ."""
        return self._fast

    def slot_label(self, slot: int) -> str:
        """``"<bus> id <n>"``."""
        return f"{self._config.name} id {self._ids[slot]}"

    def _open(self) -> None:
        """Open the port, ping every servo and check its model, firmware and mode.

        Raises:
            BusOpenError: the port cannot be opened at the baud rate.
            DeviceMissingError: servos that do not answer (all of them named).
            DeviceMismatchError: servos that are not what the team file says.
        """
        self._port = open_port_handler(
            self._config.port,
            baud_rate=self._config.baud_rate,
            latency_timer_ms=self._config.latency_timer_ms,
            serial_object=self._serial,
        )
        self._handler = PacketHandler(_PROTOCOL_VERSION)
        missing: list[str] = []
        mismatched: list[str] = []
        infos: list[ServoInfo] = []
        with self._lock:
            for slot in self._slots:
                try:
                    info = self._identify(int(slot.device_id))
                except DeviceMissingError as err:
                    missing.append(f"{slot.label}: {err}")
                    continue
                except UnknownModelError as err:
                    mismatched.append(f"{slot.label}: {err}")
                    continue
                problem = self._mismatch(slot, info)
                if problem:
                    mismatched.append(f"{slot.label}: {problem}")
                infos.append(info)
        if missing:
            raise self._bus_error(
                DeviceMissingError,
                missing,
                f"{self._config.port} at {self._config.baud_rate} bps",
            )
        if mismatched:
            raise self._bus_error(DeviceMismatchError, mismatched)
        self._info = infos
        self._fast = self._config.fast_sync_read and all(
            info.model.fast_sync_read_available(info.firmware_version) for info in infos
        )
        self._fault = [
            describe(info.hardware_error) if info.hardware_error else "" for info in infos
        ]
        self._scale_arrays()

    def _scale_arrays(self) -> None:
        """Per-slot unit conversions and goal limits (:class:`.cycle.ServoUnits`)."""
        infos = self._info
        modes = self._modes
        limits: list[tuple[int, int]] = []
        for info, mode in zip(infos, modes, strict=True):
            if mode == "velocity":
                limits.append((-info.velocity_limit, info.velocity_limit))
            elif mode == "position":
                limits.append((info.min_position_ticks, info.max_position_ticks))
            elif mode == "extended_position":
                bound = info.model.extended_position_limit_ticks
                limits.append((-bound, bound))
            else:
                limits.append((-info.current_limit, info.current_limit))
        self._units = ServoUnits([info.model for info in infos], modes, limits)
        self._goal_field = [
            info.model.fields[_MODE_GOAL_ITEM[mode]]
            for info, mode in zip(infos, modes, strict=True)
        ]
        # Models, limits or return delays may have changed (a re-arm re-identifies).
        self._write_plans = {}
        self._read_plans = {}

    def _identify(self, device_id: int) -> ServoInfo:
        """Ping and read the settings of one servo (with the bus's retries)."""
        handler, port = self._handler, self._port
        model_number = None
        reason = "no reply"
        for _ in range(self._config.retries + 1):
            number, result, error = handler.ping(port, device_id)
            if result == COMM_SUCCESS:
                model_number = int(number)
                break
            reason = _result_text(handler, result, error)
        if model_number is None:
            raise DeviceMissingError(f"no reply to PING ({reason})")
        model = model_by_number(model_number)
        eeprom = self._read_block(device_id, 0, 56)
        ram = self._read_block(device_id, 64, 8)
        watchdog = self._read_block(device_id, 98, 1)
        table = model.fields
        has_current = Item.CURRENT_LIMIT in table
        return ServoInfo(
            device_id=device_id,
            model=model,
            firmware_version=table[Item.FIRMWARE_VERSION].decode(eeprom, 6),
            operating_mode=table[Item.OPERATING_MODE].decode(eeprom, 11),
            return_delay_time_us=2 * table[Item.RETURN_DELAY_TIME].decode(eeprom, 9),
            bus_watchdog=table[Item.BUS_WATCHDOG].decode(watchdog, 0),
            hardware_error=table[Item.HARDWARE_ERROR_STATUS].decode(ram, 70 - 64),
            velocity_limit=table[Item.VELOCITY_LIMIT].decode(eeprom, 44),
            current_limit=table[Item.CURRENT_LIMIT].decode(eeprom, 38) if has_current else 0,
            min_position_ticks=table[Item.MIN_POSITION_LIMIT].decode(eeprom, 52),
            max_position_ticks=table[Item.MAX_POSITION_LIMIT].decode(eeprom, 48),
        )

    def _read_block(self, device_id: int, address: int, length: int) -> bytes:
        handler = self._handler
        reason = "no reply"
        for _ in range(self._config.retries + 1):
            data, result, error = handler.readTxRx(self._port, device_id, address, length)
            if result == COMM_SUCCESS and len(data) == length:
                return bytes(data)
            reason = _result_text(handler, result, error)
        raise DeviceMissingError(f"READ of {length} bytes at {address} failed ({reason})")

    def _mismatch(self, slot: SlotSpec, info: ServoInfo) -> str:
        problems: list[str] = []
        model = info.model
        if slot.model is not None:
            try:
                wanted = model_by_name(slot.model)
            except UnknownModelError as err:
                return str(err)
            if wanted.model_number != model.model_number:
                problems.append(f"is a {model.name}, the team file says {wanted.name}")
        if slot.min_firmware is not None and info.firmware_version < slot.min_firmware:
            problems.append(
                f"firmware {info.firmware_version} is older than min_firmware {slot.min_firmware}"
            )
        if _MODE_REGISTER[slot.mode] not in model.operating_modes:
            modes = ", ".join(mode.name.lower() for mode in sorted(model.operating_modes))
            problems.append(f"{model.name} has no {slot.mode} mode (it has: {modes})")
        for item in _READ_ITEMS:
            if model.fields[item].address < _READ_START or model.fields[item].end > (
                _READ_START + _READ_LENGTH
            ):
                problems.append(f"{model.name} has {item.name} outside 126–135")
        if self._settings.watchdog_s > 0 and info.firmware_version < model.watchdog_min_firmware:
            problems.append(
                f"firmware {info.firmware_version} has no Bus Watchdog (needs "
                f"{model.watchdog_min_firmware}); set [hardware] watchdog_s = 0 or update it"
            )
        return "; ".join(problems)

    def activate(self, now_s: float) -> None:
        """Torque off, set modes, hold the present position, arm the watchdog, torque on.

        Raises:
            DeviceFaultError: a servo reports a hardware fault.
            DriverError: a servo refused or did not confirm a write.
        """
        with self._lock:
            for slot in range(self.n_slots):
                if self._fault[slot]:
                    raise DeviceFaultError(
                        f"{self._slots[slot].label}: hardware error {self._fault[slot]}; "
                        "re-arm (reboot) it before activating"
                    )
                self._enable(slot)
        self._stopped = [False] * self.n_slots
        self._last_write_s = now_s

    def _enable(self, slot: int) -> None:
        """Configure one servo and enable its torque, holding where it is (lock held)."""
        device_id = self._ids[slot]
        table = self._info[slot].model.fields
        mode = self._modes[slot]
        self._write(slot, Item.TORQUE_ENABLE, 0)
        self._write(slot, Item.OPERATING_MODE, int(_MODE_REGISTER[mode]))
        if self._settings.watchdog_s > 0:
            self._write(slot, Item.BUS_WATCHDOG, 0)
        # Start from the measured state: the goal of the device's loop is where it is now,
        # and so is the hold position a stop goal uses until the first cycle's read.
        present = table[Item.PRESENT_POSITION].decode(self._read_block(device_id, 132, 4))
        self._last_position_rad[slot] = present * self._info[slot].model.position_rad_per_tick
        if mode in ("position", "extended_position"):
            self._write(slot, Item.GOAL_POSITION, present)
        else:
            self._write(slot, _MODE_GOAL_ITEM[mode], 0)
        if self._settings.watchdog_s > 0:
            self._write(slot, Item.BUS_WATCHDOG, self._watchdog_units())
        self._write(slot, Item.TORQUE_ENABLE, 1)

    def _watchdog_units(self) -> int:
        return max(1, math.ceil(self._settings.watchdog_s / _WATCHDOG_UNIT_S - 1e-9))

    def _write(self, slot: int, item: Item, value: int) -> None:
        """WRITE one item and check the status reply (with retries; lock held)."""
        field = self._info[slot].model.field(item)
        data = list(field.encode(int(value)))
        handler = self._handler
        reason = "no reply"
        for _ in range(self._config.retries + 1):
            result, error = handler.writeTxRx(
                self._port, self._ids[slot], field.address, field.size, data
            )
            if result == COMM_SUCCESS and (error & ~_ALERT_BIT) == 0:
                return
            reason = _result_text(handler, result, error & ~_ALERT_BIT)
        raise DriverError(f"{self._slots[slot].label}: writing {item.name} = {value}: {reason}")

    def read(self, now_s: float) -> BusSample:
        """SYNC_READ (or FAST_SYNC_READ) every servo; missing ones are ``ok = False``.

        Raises:
            BusLostError: the port or socket is gone (pyserial's errors, ``OSError``).
        """
        if self._port is None:
            raise self._lost_error("port closed")
        try:
            with self._lock:
                present, ok, errors = self._read_present()
                # An alert bit: read Hardware Error Status (in slot order).
                fault = self._fault
                for slot, error in enumerate(errors):
                    if error & _ALERT_BIT and ok[slot] and not fault[slot]:
                        self._check_hardware_error(slot)
        except self.transport_errors as err:
            if not self.is_transport_error(err):
                raise
            raise self._lost_error(err) from err
        current, velocity_units, position_units = present
        units = self._units
        # A slot that is not ok read 0 units: 0 in SI (never passed on as a value).
        effort = [c * k for c, k in zip(current, units.effort_n_m_per_unit, strict=True)]
        velocity = [
            v * k for v, k in zip(velocity_units, units.velocity_rad_s_per_unit, strict=True)
        ]
        position = [p * k for p, k in zip(position_units, units.position_rad_per_tick, strict=True)]
        last_position, misses = self._last_position_rad, self._misses
        threshold = self._settings.missed_reads_to_fault
        for slot, fresh in enumerate(ok):
            if fresh:
                last_position[slot] = position[slot]
                misses[slot] = 0
            else:
                misses[slot] += 1
                if misses[slot] == threshold:
                    self._asked = None
        self._supervise_stalls(velocity, ok, now_s)
        return BusSample(
            position_rad=np.array(position, dtype=np.float64),
            velocity_rad_s=np.array(velocity, dtype=np.float64),
            effort_n_m=np.array(effort, dtype=np.float64),
            ok=np.array(ok, dtype=bool),
            fault=tuple(self._fault),
        )

    def _read_plan(self) -> ReadPlan:
        """The read of the servos still asked (lock held).

        A servo that missed ``missed_reads_to_fault`` reads in a row is given up on until it
        is re-armed: asking it every cycle would cost a timeout (and a flush) per cycle.
        """
        key = self._asked
        if key is None:
            threshold = self._settings.missed_reads_to_fault
            key = self._asked = bytes(misses < threshold for misses in self._misses)
        plan = self._read_plans.get(key)
        if plan is None:
            slots = tuple(slot for slot, asked in enumerate(key) if asked)
            ids = bytes(self._ids[slot] for slot in slots)
            fast = self._fast
            instruction = Instruction.FAST_SYNC_READ if fast else Instruction.SYNC_READ
            plan = ReadPlan(
                slots=slots,
                index=np.asarray(slots, dtype=np.intp),
                request=encode_instruction(
                    BROADCAST_ID, instruction, sync_read_parameters(_READ_START, _READ_LENGTH, ids)
                )
                if slots
                else b"",
                budget_ms=self._reply_budget_ms(slots, fast=fast),
                ids=ids,
                records=ReadPlan.records_struct(len(slots)),
            )
            self._read_plans[key] = plan
        return plan

    def _read_present(
        self,
    ) -> tuple[tuple[Sequence[int], Sequence[int], Sequence[int]], list[bool], list[int]]:
        """Present current, velocity and position of every slot in register units (lock held).

        Returns ``((current, velocity, position), ok, errors)``: per slot the three register
        values (0 where ``ok`` is false: never passed on as values), whether it answered,
        and its reply's error byte.
        """
        n = self.n_slots
        plan = self._read_plan()
        slots = plan.slots
        raw: list[bytes | None] = [None] * n
        error_bytes = [0] * n
        if not slots:
            pass
        elif self._fast and not any(self._fault[s] for s in slots):
            packet = self._fast_read_packet(plan)
            stream = (
                None
                if packet is None
                else fast_records(packet.error, packet.parameters, len(slots))
            )
            if stream is not None:
                values = plan.records.unpack(stream)
                if bytes(values[1::6]) == plan.ids:
                    # The usual cycle: every servo answered, in request order, decoded in
                    # one unpack straight from the packet.
                    return self._scatter(slots, values)
            if packet is None or not self._fast_entries(packet, slots, raw, error_bytes):
                self.fast_read_fallbacks += 1
                raw = [None] * n
                self._sync_read(slots, raw, error_bytes)
        else:
            self._sync_read(slots, raw, error_bytes)
        readings = [_PRESENT.unpack(data) if data is not None else _NO_READING for data in raw]
        current, velocity, position = zip(*readings, strict=True) if readings else ((), (), ())
        ok = [data is not None for data in raw]
        return (current, velocity, position), ok, error_bytes

    def _scatter(
        self, slots: tuple[int, ...], values: tuple[int, ...]
    ) -> tuple[tuple[Sequence[int], Sequence[int], Sequence[int]], list[bool], list[int]]:
        """A whole fast-read status (flat records of ``slots``) as per-slot readings."""
        n = self.n_slots
        if len(slots) == n:  # every servo asked: request order is slot order
            return (values[2::6], values[3::6], values[4::6]), [True] * n, list(values[0::6])
        current, velocity, position = [0] * n, [0] * n, [0] * n
        ok = [False] * n
        errors = [0] * n
        for k, slot in enumerate(slots):
            base = 6 * k
            errors[slot] = values[base]
            current[slot] = values[base + 2]
            velocity[slot] = values[base + 3]
            position[slot] = values[base + 4]
            ok[slot] = True
        return (current, velocity, position), ok, errors

    def _supervise_stalls(self, velocity_rad_s: list[float], ok: list[bool], now_s: float) -> None:
        goal, stopped, since = self._goal_rad_s, self._stopped, self._stall_since_s
        lagging: list[int] = []
        for slot, (fresh, g, v) in enumerate(zip(ok, goal, velocity_rad_s, strict=True)):
            magnitude = abs(g)
            if (
                fresh
                and not stopped[slot]
                and magnitude >= _STALL_MIN_GOAL_RAD_S
                and (v if g > 0 else -v) < _STALL_FRACTION * magnitude
            ):
                lagging.append(slot)
        if not lagging:
            # The usual cycle: nothing lags, so only a running timer needs clearing.
            if self._stall_watch:
                self._stall_since_s = [math.nan] * self.n_slots
                self._stall_watch = False
            return
        self._stall_watch = True
        lags = set(lagging)
        for slot in range(self.n_slots):
            if slot not in lags:
                since[slot] = math.nan
            elif math.isnan(since[slot]):
                since[slot] = now_s
        for slot in lagging:
            if now_s - since[slot] >= STALL_TIME_S and not self._fault[slot]:
                self._fault[slot] = (
                    f"stalled: turning at {velocity_rad_s[slot]:.2f} rad/s for "
                    f"{now_s - since[slot]:.2f} s against a goal of {goal[slot]:.2f} rad/s "
                    "(jammed or overloaded)"
                )
                stopped[slot] = True

    def _send(self, instruction: Instruction, parameters: bytes | bytearray) -> None:
        """Broadcast one instruction packet, built (and byte-stuffed) by our codec."""
        self._send_packet(encode_instruction(BROADCAST_ID, instruction, bytes(parameters)))

    def _send_packet(self, packet: bytes) -> None:
        """Put one whole instruction packet on the line (lock held)."""
        port = self._port
        if self._late_replies_possible:
            self._flush_late_replies()
        port.clearPort()
        port.writePort(packet)

    def _flush_late_replies(self) -> None:
        """Discard replies that come in after a read gave up on them (lock held).

        Protocol 2.0 status packets carry no sequence number: a reply that arrives after
        its read timed out would be taken for the answer to the next read, a stale value
        passed off as fresh. So after an incomplete read, wait until the line has been
        quiet for one reply budget (at most :data:`_FLUSH_LIMIT_S`), dropping what comes.
        """
        port = self._port
        quiet_s = self._reply_budget_ms(range(self.n_slots), fast=False) / 1000.0
        start = time.perf_counter()
        quiet_since = start
        while True:
            now = time.perf_counter()
            available = port.getBytesAvailable()
            if available:
                port.readPort(available)
                quiet_since = now
            elif now - quiet_since >= quiet_s or now - start >= _FLUSH_LIMIT_S:
                break
        self._late_replies_possible = False
        self.late_reply_flushes += 1

    def _receive(self, wanted: int, budget_ms: float) -> list[Packet]:
        """Status packets that arrive within ``budget_ms``, until ``wanted`` have come.

        Bytes go through :class:`~herdsman.drivers.dynamixel.protocol.PacketParser`: a corrupted
        packet is dropped whole (CRC), never half-decoded.
        """
        port = self._port
        parser = self._parser
        parser.reset()
        port.setPacketTimeoutMillis(budget_ms)
        packets: list[Packet] = []
        while len(packets) < wanted:
            available = port.getBytesAvailable()
            if available:
                packets.extend(p for p in parser.feed(port.readPort(available)) if p.is_status)
            elif port.isPacketTimeout():
                self._late_replies_possible = True
                break
        return packets

    def _sync_read(self, slots: Sequence[int], raw: list[bytes | None], errors: list[int]) -> None:
        ids = [self._ids[slot] for slot in slots]
        slot_of = {self._ids[slot]: slot for slot in slots}
        plan = self._read_plan()
        if not self._fast and plan.slots == tuple(slots):
            self._send_packet(plan.request)  # the same packet, built once
            budget_ms = plan.budget_ms
        else:
            self._send(Instruction.SYNC_READ, sync_read_parameters(_READ_START, _READ_LENGTH, ids))
            # The budget counts each servo's Return Delay Time (the SDK's timeout does not:
            # with many servos at a long delay, the delays outlast the bytes).
            budget_ms = self._reply_budget_ms(slots, fast=False)
        for packet in self._receive(len(ids), budget_ms):
            slot = slot_of.get(packet.device_id)
            if slot is None or raw[slot] is not None or len(packet.parameters) != _READ_LENGTH:
                continue
            raw[slot] = packet.parameters
            errors[slot] = packet.error or 0

    def _reply_budget_ms(self, slots: Sequence[int], *, fast: bool) -> float:
        """How long to wait for the replies of one (fast) sync read, in ms.

        Bytes at the baud rate, plus the servos' Return Delay Times (only the first one's
        for FAST_SYNC_READ, whose later segments follow at once), plus the SDK's allowance
        for the adapter's latency (twice the latency timer and 2 ms).
        """
        n = len(slots)
        byte_ms = 10_000.0 / self._config.baud_rate
        delays_us = [self._info[slot].return_delay_time_us for slot in slots]
        if fast:
            reply_bytes = 8 + (_READ_LENGTH + 4) * n
            delay_us = max(delays_us, default=0)
        else:
            reply_bytes = (11 + _READ_LENGTH) * n
            delay_us = sum(delays_us)
        latency_ms = float(self._port.latency_timer_ms)
        return reply_bytes * byte_ms + delay_us / 1000.0 + 2.0 * latency_ms + 2.0

    def _fast_read_packet(self, plan: ReadPlan) -> Packet | None:
        """Send the plan's FAST_SYNC_READ; its combined status, or ``None`` (lock held)."""
        self._send_packet(plan.request)
        # One combined status; a missing servo leaves it short, and the parser never
        # completes it: the read times out and the caller falls back to SYNC_READ.
        packets = self._receive(1, plan.budget_ms)
        if not packets or not packets[0].is_fast_read_status:
            return None
        return packets[0]

    def _fast_entries(
        self,
        packet: Packet,
        slots: Sequence[int],
        raw: list[bytes | None],
        errors: list[int],
    ) -> bool:
        """Split a combined status by id into ``raw`` and ``errors``; whether all answered."""
        try:
            # The parser checked the packet's final CRC, which covers the segments' own.
            entries = parse_fast_read_status(
                packet, [_READ_LENGTH] * len(slots), check_segment_crcs=False
            )
        except ValueError:
            return False
        slot_of = {self._ids[slot]: slot for slot in slots}
        for entry in entries:
            slot = slot_of.get(entry.device_id)
            if slot is None:
                return False
            raw[slot] = entry.data
            errors[slot] = entry.error
        return all(raw[slot] is not None for slot in slots)

    def _check_hardware_error(self, slot: int) -> None:
        """Read Hardware Error Status after an alert bit; latch a fault if it is set."""
        try:
            value = self._read_block(self._ids[slot], 70, 1)[0]
        except DeviceMissingError:
            return  # the next cycle's alert bit will ask again
        if value & 0xFF:
            self._fault[slot] = describe(value)
            self._stopped[slot] = True

    def write(self, kind: Int8Array, goal: FloatArray, now_s: float) -> None:
        """SYNC_WRITE the goals: one packet per goal register in use (see the module doc).

        Raises:
            BusLostError: the port or socket is gone.
        """
        if self._port is None:
            raise self._lost_error("port closed")
        try:
            with self._lock:
                if self._watchdog_may_have_tripped(now_s):
                    self._rearm_watchdogs()
                units = self._goal_array(kind, goal)
                for plan in self._goal_plans():
                    self._send_packet(plan.packet(units))
        except self.transport_errors as err:
            if not self.is_transport_error(err):
                raise
            raise self._lost_error(err) from err
        self._last_write_s = now_s

    def _goal_plans(self) -> list[SyncWritePlan]:
        """The SYNC_WRITE plans of the servos that take goals now (stopped and faulted don't)."""
        key = bytes(self._stopped) + bytes(map(bool, self._fault))
        plans = self._write_plans.get(key)
        if plans is None:
            live = [s for s in range(self.n_slots) if not (self._stopped[s] or self._fault[s])]
            groups: dict[tuple[int, int], list[int]] = {}
            for slot in live:
                field = self._goal_field[slot]
                groups.setdefault((field.address, field.size), []).append(slot)
            plans = [
                SyncWritePlan(self._ids, slots, address, size)
                for (address, size), slots in groups.items()
            ]
            self._write_plans[key] = plans
        return plans

    def _sync_write_goals(self, slots: Sequence[int], units: Sequence[int]) -> None:
        """One SYNC_WRITE per goal register among ``slots`` (lock held)."""
        groups: dict[tuple[int, int], bytearray] = {}
        for slot in slots:
            field = self._goal_field[slot]
            packer = _GOAL_4 if field.size == 4 else _GOAL_2
            groups.setdefault((field.address, field.size), bytearray()).extend(
                packer.pack(self._ids[slot], int(units[slot]))
            )
        for (address, size), params in groups.items():
            self._send(Instruction.SYNC_WRITE, _SYNC_HEADER.pack(address, size) + params)

    def _goal_array(self, kind: Int8Array, goal: FloatArray) -> list[int]:
        """Goals in SI at the shaft → register values, clamped to each servo's limits.

        A goal whose kind is not the one its servo's mode takes, or that is not finite, is
        the stop goal: zero velocity or current, or the last measured position.
        """
        units = self._units
        values = units.goal_units(kind, goal, self._last_position_rad)
        goal_rad_s = self._goal_rad_s
        for slot, scale in units.velocity_slots:
            goal_rad_s[slot] = values[slot] * scale
        return values

    def _field_of(self, item: Item) -> Any:
        for info in self._info:
            if item in info.model.fields:
                return info.model.fields[item]
        raise KeyError(item)

    def _watchdog_may_have_tripped(self, now_s: float) -> bool:
        if self._settings.watchdog_s <= 0 or self._last_write_s is None:
            return False
        # Re-arm a little before the nominal trip time: re-arming costs two packets,
        # a tripped watchdog silently drops every goal.
        return now_s - self._last_write_s >= 0.8 * self._settings.watchdog_s

    def _rearm_watchdogs(self) -> None:
        """Clear and re-arm every enabled servo's Bus Watchdog (lock held)."""
        live = [s for s in range(self.n_slots) if not (self._stopped[s] or self._fault[s])]
        if not live:
            return
        field = self._field_of(Item.BUS_WATCHDOG)
        for value in (0, self._watchdog_units()):
            self._sync_write_item(field, {self._ids[slot]: value for slot in live})
        self.watchdog_rearms += 1

    def _sync_write_item(self, field: Any, values: dict[int, int]) -> None:
        """SYNC_WRITE one item to several servos (lock held)."""
        params = bytearray(_SYNC_HEADER.pack(field.address, field.size))
        for device_id, value in values.items():
            params.append(device_id)
            params += field.encode(value)
        self._send(Instruction.SYNC_WRITE, params)

    def stop_slots(self, slots: np.ndarray) -> None:
        """Stop some servos; they get no goals until re-armed. Never raises."""
        if self._handler is None or self._port is None:
            return
        chosen = [int(s) for s in slots]
        try:
            with self._lock:
                if self._settings.stop == "torque_off":
                    field = self._field_of(Item.TORQUE_ENABLE)
                    # Twice: a SYNC_WRITE has no reply, so one corrupted packet would go unseen.
                    for _ in range(2):
                        self._sync_write_item(field, {self._ids[slot]: 0 for slot in chosen})
                else:
                    self._zero_goals(chosen)
        except Exception:  # stopping must never raise: the device watchdog backs it up
            self.failed_stops += 1
        for slot in chosen:
            self._stopped[slot] = True
            self._goal_rad_s[slot] = 0.0

    def _zero_goals(self, slots: Sequence[int]) -> None:
        stop = np.full(self.n_slots, GoalKind.STOP, dtype=np.int8)
        units = self._goal_array(stop, np.zeros(self.n_slots))
        # Twice: a SYNC_WRITE has no reply, so one corrupted packet would go unseen.
        for _ in range(2):
            self._sync_write_goals(slots, units)

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """REBOOT faulted servos, then configure and enable them again from where they are.

        Raises:
            DeviceMissingError: a servo does not come back after the reboot.
            DeviceFaultError: it still reports a hardware error.
            DriverError: it refused its configuration.
            BusLostError: the port or socket is gone.
        """
        if self._port is None:
            raise self._lost_error("port closed")
        try:
            self._rearm(slots)
        except self.transport_errors as err:
            if not self.is_transport_error(err):
                raise
            raise self._lost_error(err) from err
        self._last_write_s = now_s

    def _rearm(self, slots: np.ndarray) -> None:
        with self._lock:
            for slot in (int(s) for s in slots):
                device_id = self._ids[slot]
                error = self._read_block(device_id, 70, 1)[0]
                if error or self._fault[slot]:
                    result, packet_error = self._handler.reboot(self._port, device_id)
                    if result != COMM_SUCCESS:
                        raise DeviceMissingError(
                            f"{self._slots[slot].label}: REBOOT failed "
                            f"({_result_text(self._handler, result, packet_error)})"
                        )
                    self._info[slot] = self._identify(device_id)
                    self._scale_arrays()
                    if self._info[slot].hardware_error:
                        raise DeviceFaultError(
                            f"{self._slots[slot].label}: still reports "
                            f"{describe(self._info[slot].hardware_error)} after REBOOT"
                        )
                self._fault[slot] = ""
                self._enable(slot)
                self._stopped[slot] = False
                self._goal_rad_s[slot] = 0.0
                self._stall_since_s[slot] = math.nan
                self._misses[slot] = 0
                self._asked = None

    def _release(self) -> None:
        """Close the port (an emulated serial object is closed too)."""
        port, self._port = self._port, None
        if port is not None:
            port.closePort()
