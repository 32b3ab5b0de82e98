"""Modbus motor drives (RTU over a serial line, or TCP) as a device bus.

The bus is a :class:`~herdsman.drivers.bus.DeviceBus`.

One slot is one axis: the unit id is ``DeviceConfig.id``, the axis ``DeviceConfig.channel``
and the register map ``DeviceConfig.model`` (a shipped map name or a path, see
:mod:`herdsman.drivers.modbus.register_map`). The clients are pymodbus's synchronous ones
(``ModbusSerialClient`` for ``modbus_rtu``, ``ModbusTcpClient`` for ``modbus_tcp``) with the
bus's ``timeout_s`` and ``retries``.

Per control cycle, per unit (a dual-motor drive is one unit):

* one WRITE MULTIPLE REGISTERS (0x10) of every axis's target (contiguous on the ZLAC8015D);
* one READ HOLDING REGISTERS (0x03) of the fault codes, positions and velocities of every
  axis (the map's ``cycle.read``, grouped into as few reads as the addresses allow);

plus one supervision read per cycle, round robin over the units, of the operating-mode
register: a drive that restarted (power dip, brown-out, its own reset) comes back with its
registers reset — the mode reads 0 — and is latched as faulted (``"drive restarted: …"``).
A restart also resets the encoder count; a position that jumps further than the drive can
turn in the elapsed time is refused (``ok = False``) and latched as a fault at once, so
odometry never integrates the jump.

Time budget: a transaction that gets no reply costs up to ``timeout_s × (retries + 1)``.
The bus driver is not told the control period, so :meth:`ModbusBus.open` checks that
budget against the drives' communication-loss watchdog (``[hardware] watchdog_s``): if one
lost reply alone could outlast the watchdog, every drive on the line would stop on a single
glitch, and :meth:`open` refuses the bus. When every transaction of a cycle timing out
(:attr:`ModbusBus.worst_case_cycle_s`) would outlast it, a warning is logged at open.

Errors: exception responses become messages naming the unit, the function and the register
(``"unit 2: illegal data address (exception 2) reading 0x20AB"``); a timeout or a reply that
does not fit the request (wrong function, count or address) makes the unit's slots
``ok = False`` for that cycle, never a value, and the plant faults the robot after
``missed_reads_to_fault`` such cycles. A non-zero fault register is decoded with the map's
codes and latched until :meth:`ModbusBus.rearm` (fault reset per the map, then the drive is
configured and enabled again from its measured state).

Refused writes: a target write answered with an exception response latches the unit's axes
faulted with the drive's reason (``"the drive refused its target: unit 2: illegal data value
(exception 3) writing 0x2088"``); the plant then stops the robot.

Stalls, by phase of the loop (``[hardware] watchdog_s`` is the drives' communication-offline
time, 2000h, which counts from the last frame a drive received, read or write):

* read: a unit that does not answer within ``timeout_s × (retries + 1)`` is ``ok = False``
  for that cycle (its robot STALE), FAULT after ``missed_reads_to_fault`` cycles; re-arm
  (``clear_fault``) brings it back from its measured state.
* compute (between ``read`` and ``write``) or advance (after ``write``) longer than the
  watchdog: every drive stops by itself; the next call sees the gap since the unit last
  answered, and that cycle's write sends zero targets, the enable sequence and the new
  targets (counted in :attr:`ModbusBus.watchdog_rearms`): recovered, no fault.
* write: a target write with no reply makes the unit's next read ``ok = False`` (STALE for a
  cycle; the goal may not have arrived); it recovers with the next answered cycle.
* slow but answered cycles do not re-enable anything (the reads feed the watchdog); the
  plant marks the robots STALE when a cycle overruns the period by the bus's
  ``cycle_overrun_margin_s``, and :meth:`open` refuses a line whose measured reply time alone
  makes a cycle outlast the watchdog.

Stop: ``torque_off`` writes the map's disable sequence when every configured axis of the unit
stops (the control word is unit-wide); an axis whose unit-mate keeps driving gets a zero
target instead. ``zero_goal`` writes zero targets. Every step is tried for every unit
whatever failed before it, and what failed is returned per slot (the plant faults those
robots with it); a unit none of whose stop steps went out gets no more frames until re-armed,
so its own watchdog stops it. One lock per serial line (or TCP
endpoint) serialises every transaction group in this process.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.types import Int8Array
from herdsman.drivers.bus import MODE_GOAL_KIND, BusBase, BusSample, SlotSpec, StopFailures
from herdsman.drivers.errors import (
    BusOpenError,
    DeviceFaultError,
    DeviceMismatchError,
    DeviceMissingError,
    DeviceRefusedError,
    DriverError,
    UnknownModelError,
)
from herdsman.drivers.modbus.register_map import (
    DriveMap,
    Register,
    SequenceStep,
    decode_value,
    describe_fault,
    encode_value,
    load_map,
)
from herdsman.drivers.modbus.transactions import (
    EXCEPTION_NAMES,
    ModbusTransactionError,
    check_read_response,
    check_write_response,
    make_client,
)

__all__ = [
    "EXCEPTION_NAMES",
    "ModbusBus",
    "ModbusTransactionError",
    "check_read_response",
    "check_write_response",
    "make_client",
]

_LOG = logging.getLogger(__name__)

# A position may move at most twice the reported speed (+10 rad/s) times the time between
# reads, plus 0.5 rad, before it counts as a jump (restart or encoder fault).
_JUMP_SPEED_FACTOR: Final = 2.0
_JUMP_SPEED_MARGIN_RAD_S: Final = 10.0
_JUMP_MARGIN_RAD: Final = 0.5
# Re-enable the drives a little before their watchdog trips after a gap in our writes.
_WATCHDOG_REARM_FRACTION: Final = 0.8


@dataclass
class _Unit:
    """One drive on the line: its id, map, and which slot drives each of its axes."""

    unit_id: int
    drive_map: DriveMap
    mode: str
    axis_slot: dict[int, int]
    enabled: bool = False
    quiet: bool = False
    """A stop did not reach it: it gets no more frames, so its own watchdog stops it."""
    read_plan: list[tuple[int, int]] = field(default_factory=list)
    write_plan: list[tuple[int, list[int]]] = field(default_factory=list)


def _group_spans(
    items: Sequence[tuple[int, int]], limit: int, *, gaps: bool
) -> list[tuple[int, int]]:
    """(address, words) items → (start, count) spans of at most ``limit`` registers.

    With ``gaps`` a span may cover registers between items (fine for reads); without, spans
    are contiguous runs (writes must not touch registers the map does not name).
    """
    spans: list[tuple[int, int]] = []
    for address, words in sorted(set(items)):
        if spans:
            start, count = spans[-1]
            end = start + count
            reachable = address <= end if not gaps else True
            if reachable and address + words - start <= limit and address >= start:
                spans[-1] = (start, max(count, address + words - start))
                continue
        spans.append((address, words))
    return spans


class ModbusBus(BusBase):
    """Modbus drives on one RTU line or TCP endpoint; see the module docstring.

    Args:
        config: The bus (protocol ``modbus_rtu`` or ``modbus_tcp``, port, baud rate,
            timeout, retries).
        slots: The axes on it, in slot order.
        settings: The team's ``[hardware]`` table (watchdog, stop behaviour).
        port: A pymodbus synchronous client to use instead of building one from
            ``config``, a callable that returns one (an emulator's factory: called at
            :meth:`open`), or ``None``.

    Raises:
        DriverError: at construction, a slot whose map cannot be loaded, an axis the map
            does not have, two slots on the same axis, or axes of one unit in different
            modes or maps (all problems in one message).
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
        is_client = hasattr(port, "read_holding_registers")
        self._client: Any = port if is_client else None
        self._client_factory: Any = port if port is not None and not is_client else None
        n = len(self._slots)
        self._fault = [""] * n
        self._stopped = np.ones(n, dtype=bool)
        self._raw_target = [0] * n
        self._last_position_rad = np.full(n, np.nan)
        self._last_good_s = np.full(n, np.nan)
        self._last_velocity = np.zeros(n)
        self._distrust = np.zeros(n, dtype=bool)
        self._last_write_s: float | None = None
        # Plant time of the call in progress, and per unit id the plant time of the last
        # transaction it answered (any answer, exception replies too: the drive heard the
        # frame, which is what feeds its communication watchdog).
        self._call_now_s = 0.0
        self._call_started = time.perf_counter()
        self._heard_s: dict[int, float] = {}
        # Units that went at least the re-arm part of their watchdog without a frame.
        self._gapped: set[int] = set()
        # Slots whose target write of the last cycle got no reply: their next read is not ok.
        self._write_missed = np.zeros(n, dtype=bool)
        self._supervise_next = 0
        self._units: list[_Unit] = []
        self._slot_unit: list[int] = [0] * n
        self._slot_axis: list[int] = [0] * n
        self.watchdog_rearms = 0
        """Times a gap in the writes made the driver enable the drives again."""
        self.transactions = 0
        """Transactions sent since open (cycle and configuration)."""
        self.reply_time_s = math.nan
        """Median round trip of the transactions at :meth:`open`, s (wall clock)."""
        self.last_errors: list[str] = []
        """The transaction errors of the last cycle (for messages and tests)."""
        self._build_units()

    # -- construction ------------------------------------------------------------------

    def _build_units(self) -> None:
        problems: list[str] = []
        by_id: dict[int, _Unit] = {}
        for index, slot in enumerate(self._slots):
            try:
                drive_map = load_map(slot.model)
            except UnknownModelError as err:
                problems.append(f"{slot.label}: {err}")
                continue
            axis = int(slot.channel)
            if axis >= drive_map.axes:
                problems.append(
                    f"{slot.label}: channel {axis}, but a {drive_map.name} has "
                    f"{drive_map.axes} axes (0..{drive_map.axes - 1})"
                )
                continue
            if slot.mode not in drive_map.modes:
                problems.append(
                    f"{slot.label}: {drive_map.name} has no {slot.mode} mode in its map "
                    f"(it has: {', '.join(sorted(drive_map.modes))})"
                )
                continue
            unit = by_id.get(int(slot.device_id))
            if unit is None:
                unit = _Unit(int(slot.device_id), drive_map, str(slot.mode), {})
                by_id[unit.unit_id] = unit
                self._units.append(unit)
            if unit.drive_map is not drive_map:
                problems.append(
                    f"{slot.label}: unit {unit.unit_id} is also a {unit.drive_map.name}"
                )
                continue
            if unit.mode != slot.mode:
                problems.append(
                    f"{slot.label}: unit {unit.unit_id} runs one mode for every axis "
                    f"({unit.mode}), not {slot.mode}"
                )
                continue
            if axis in unit.axis_slot:
                other = self._slots[unit.axis_slot[axis]].label
                problems.append(f"{slot.label}: unit {unit.unit_id} axis {axis} is also {other}")
                continue
            unit.axis_slot[axis] = index
            self._slot_unit[index] = self._units.index(unit)
            self._slot_axis[index] = axis
        if problems:
            raise self._bus_error(DriverError, problems)
        for unit in self._units:
            drive_map = unit.drive_map
            reads = [
                (register.address(axis), register.words)
                for register in drive_map.cycle_read
                for axis in range(drive_map.axes)
            ]
            unit.read_plan = _group_spans(reads, drive_map.max_read_registers, gaps=True)
            target = drive_map.modes[unit.mode].target
            writes = [(target.address(axis), target.words) for axis in range(drive_map.axes)]
            unit.write_plan = [
                (start, [0] * count) for start, count in _group_spans(writes, 123, gaps=False)
            ]

    # -- DeviceBus ----------------------------------------------------------------------

    def slot_label(self, slot: int) -> str:
        """``"<bus> unit <id> axis <n>"``."""
        unit_id = self._slots[slot].device_id
        return f"{self._config.name} unit {unit_id} axis {self._slot_axis[slot]}"

    @property
    def transaction_budget_s(self) -> float:
        """Worst-case wait of one transaction: ``timeout_s × (retries + 1)``."""
        return self._config.timeout_s * (self._config.retries + 1)

    @property
    def transactions_per_cycle(self) -> int:
        """Transactions of one write + read cycle (targets, readings, one supervision read)."""
        cycle = sum(len(unit.write_plan) + len(unit.read_plan) for unit in self._units)
        supervised = any(unit.drive_map.supervise is not None for unit in self._units)
        return cycle + int(supervised)

    @property
    def worst_case_cycle_s(self) -> float:
        """Wait of a cycle in which every transaction times out, in s."""
        return self.transactions_per_cycle * self.transaction_budget_s

    def _open(self) -> None:
        """Connect, check the time budget, probe every unit and read its fault codes.

        Raises:
            BusOpenError: the port or endpoint cannot be opened.
            DriverError: one lost reply could outlast the drives' watchdog.
            DeviceMissingError: units that do not answer (all named).
            DeviceMismatchError: units whose probe register refuses or reads a value the
                map does not allow.
        """
        watchdog_s = self._settings.watchdog_s
        if watchdog_s > 0 and self.transaction_budget_s >= watchdog_s:
            raise DriverError(
                f"bus '{self.name}': one lost reply waits timeout_s × (retries + 1) = "
                f"{self.transaction_budget_s:.3f} s, not less than [hardware] watchdog_s = "
                f"{watchdog_s:.3f} s: a single missed reply would trip every drive's "
                "communication watchdog; lower timeout_s or retries, or raise watchdog_s"
            )
        if watchdog_s > 0 and self.worst_case_cycle_s >= watchdog_s:
            _LOG.warning(
                "bus '%s': if every one of its %d transactions per cycle timed out, a cycle "
                "would wait %.3f s, longer than the drives' watchdog (%.3f s)",
                self.name,
                self.transactions_per_cycle,
                self.worst_case_cycle_s,
                watchdog_s,
            )
        if self._client is None:
            factory = self._client_factory
            self._client = factory() if factory is not None else make_client(self._config)
        if not self._client.connect():
            self.close()
            raise BusOpenError(
                f"bus '{self.name}': cannot open {self._config.protocol} port {self._config.port!r}"
            )
        missing: list[str] = []
        mismatched: list[str] = []
        replies_s: list[float] = []
        with self._lock:
            for unit in self._units:
                label = self._unit_label(unit)
                drive_map = unit.drive_map
                unit.quiet = False
                try:
                    started = time.perf_counter()
                    (value,) = self._read_values(unit, drive_map.probe, 0)
                    replies_s.append(time.perf_counter() - started)
                except ModbusTransactionError as err:
                    if err.exception_code is None:
                        missing.append(f"{label}: no reply to the probe read ({err})")
                    else:
                        mismatched.append(f"{label}: {err}")
                    continue
                if drive_map.probe_values and value not in drive_map.probe_values:
                    mismatched.append(
                        f"{label}: probe register 0x{drive_map.probe.address(0):04X} reads "
                        f"{value}, a {drive_map.name} holds one of "
                        f"{sorted(drive_map.probe_values)}: is this a {drive_map.name}?"
                    )
                    continue
                for axis, slot in unit.axis_slot.items():
                    try:
                        started = time.perf_counter()
                        (code,) = self._read_values(unit, drive_map.fault_register, axis)
                        replies_s.append(time.perf_counter() - started)
                    except ModbusTransactionError as err:
                        mismatched.append(f"{label}: {err}")
                        break
                    if code:
                        self._fault[slot] = describe_fault(drive_map, code)
        if missing:
            raise self._bus_error(
                DeviceMissingError, missing, f"{self._config.protocol} {self._config.port}"
            )
        if mismatched:
            raise self._bus_error(DeviceMismatchError, mismatched)
        if replies_s:
            self._check_reply_budget(statistics.median(replies_s))

    def _check_reply_budget(self, reply_s: float) -> None:
        """Refuse a line whose answered replies alone make a cycle outlast the watchdog.

        The timeout check in :meth:`_open` covers replies that never come; this one covers
        replies that come, but slowly (a long RS-485 line, a busy gateway, a slow drive):
        a cycle of ``transactions_per_cycle`` such replies leaves every drive as long
        without a frame, so each would trip its communication watchdog on every cycle.

        Raises:
            DriverError: ``transactions_per_cycle × reply_s`` is not less than
                ``[hardware] watchdog_s``.
        """
        self.reply_time_s = reply_s
        watchdog_s = self._settings.watchdog_s
        answered_cycle_s = self.transactions_per_cycle * reply_s
        if watchdog_s > 0 and answered_cycle_s >= watchdog_s:
            raise DriverError(
                f"bus '{self.name}': replies take {1000.0 * reply_s:.0f} ms (measured at "
                f"open), so the {self.transactions_per_cycle} transactions of a cycle take "
                f"{1000.0 * answered_cycle_s:.0f} ms, not less than [hardware] watchdog_s = "
                f"{watchdog_s:.3f} s: every drive's communication watchdog would trip; raise "
                "watchdog_s or the baud rate, or put fewer drives on the line"
            )

    def _unit_label(self, unit: _Unit) -> str:
        labels = [self._slots[slot].label for slot in unit.axis_slot.values()]
        return f"unit {unit.unit_id} ({', '.join(labels)})"

    def activate(self, now_s: float) -> None:
        """Disable, set the mode and the watchdog, zero the targets and enable every unit.

        Raises:
            DeviceFaultError: a unit reports a fault (re-arm it first).
            DriverError: a unit refused or did not confirm a write.
        """
        with self._lock:
            self._begin(now_s)
            for unit in self._units:
                for slot in unit.axis_slot.values():
                    if self._fault[slot]:
                        raise DeviceFaultError(
                            f"{self._slots[slot].label}: {self._fault[slot]}; re-arm it first"
                        )
                self._configure(unit)
        self._stopped[:] = False
        self._write_missed[:] = False
        self._last_write_s = now_s

    def _configure(self, unit: _Unit) -> None:
        """Configure one unit from scratch and enable it, targets zero (lock held)."""
        drive_map = unit.drive_map
        unit.quiet = False
        self._run_sequence(unit, drive_map.disable)
        unit.enabled = False
        self._write_value(unit, drive_map.mode_register, 0, drive_map.modes[unit.mode].value)
        if drive_map.watchdog is not None:
            self._write_value(unit, drive_map.watchdog, 0, self._watchdog_raw(drive_map))
        for slot in unit.axis_slot.values():
            self._raw_target[slot] = 0
        for start, values in unit.write_plan:
            self._transact_write(unit, start, [0] * len(values))
        self._run_sequence(unit, drive_map.enable)
        unit.enabled = True

    def _watchdog_raw(self, drive_map: DriveMap) -> int:
        register = drive_map.watchdog
        assert register is not None
        if self._settings.watchdog_s <= 0:
            return drive_map.watchdog_off
        raw = math.ceil(self._settings.watchdog_s / drive_map.watchdog_unit_s - 1e-9)
        return max(register.raw_min, min(register.raw_max, max(1, raw)))

    def _run_sequence(self, unit: _Unit, steps: Sequence[SequenceStep]) -> None:
        for step in steps:
            self._write_value(unit, step.register, 0, step.value)

    # -- transactions (lock held) ----------------------------------------------------

    def _call(self, what: str, unit: int, function: Any, *args: Any, **kwargs: Any) -> Any:
        from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

        self.transactions += 1
        sent_s = self._call_now_s + (time.perf_counter() - self._call_started)
        heard_s = self._heard_s.get(unit)
        watchdog_s = self._settings.watchdog_s
        if (
            heard_s is not None
            and watchdog_s > 0
            and sent_s - heard_s >= _WATCHDOG_REARM_FRACTION * watchdog_s
        ):
            self._gapped.add(unit)
        try:
            response = function(*args, device_id=unit, **kwargs)
            # Any reply, an exception response too, means the drive heard the request.
            self._heard_s[unit] = sent_s
            return response
        except ConnectionException as err:
            raise self._lost_error(str(err) or "connection closed") from err
        except ModbusException as err:
            client = self._client
            if isinstance(err, ModbusIOException) and not getattr(client, "connected", True):
                # An I/O error on a connection pymodbus has since closed: the peer is gone,
                # not one reply late.
                raise self._lost_error(f"connection closed ({err})") from err
            raise ModbusTransactionError(
                f"unit {unit}: no reply {what} within {self.transaction_budget_s:.3f} s "
                f"({type(err).__name__})"
            ) from err
        except OSError as err:
            # A serial line that vanished, or a socket the peer reset.
            raise self._lost_error(err) from err
        except ValueError as err:
            # A reply pymodbus could not even frame.
            raise ModbusTransactionError(f"unit {unit}: {what}: {err}") from err

    def _transact_read(self, unit: _Unit, address: int, count: int) -> list[int]:
        response = self._call(
            f"reading 0x{address:04X}",
            unit.unit_id,
            self._client.read_holding_registers,
            address,
            count=count,
        )
        return check_read_response(response, address=address, count=count, unit=unit.unit_id)

    def _transact_write(self, unit: _Unit, address: int, values: list[int]) -> None:
        response = self._call(
            f"writing 0x{address:04X}",
            unit.unit_id,
            self._client.write_registers,
            address,
            values,
        )
        check_write_response(response, address=address, count=len(values), unit=unit.unit_id)

    def _read_values(self, unit: _Unit, register: Register, axis: int) -> list[int]:
        address = register.address(axis)
        words = self._retry(lambda: self._transact_read(unit, address, register.words))
        return [decode_value(words, register.kind, unit.drive_map.word_order)]

    def _write_value(self, unit: _Unit, register: Register, axis: int, value: int) -> None:
        address = register.address(axis)
        words = encode_value(int(value), register.kind, unit.drive_map.word_order)

        def write() -> None:
            if register.words == 1 and 6 in unit.drive_map.function_codes:
                response = self._call(
                    f"writing 0x{address:04X}",
                    unit.unit_id,
                    self._client.write_register,
                    address,
                    words[0],
                )
                check_write_response(
                    response, address=address, count=1, unit=unit.unit_id, function_code=6
                )
            else:
                self._transact_write(unit, address, words)

        try:
            self._retry(write)
        except ModbusTransactionError as err:
            error: type[DriverError] = (
                DeviceRefusedError if err.exception_code is not None else DriverError
            )
            raise error(f"{self._unit_label(unit)}: {register.name} = {value}: {err}") from err

    def _retry(self, action: Any) -> Any:
        """Run a configuration transaction, once more after a garbled reply.

        pymodbus already retries timeouts; a reply to an earlier, timed-out request can
        arrive late on RTU and fail the check, so such a failure gets one more try.
        """
        try:
            return action()
        except ModbusTransactionError as err:
            if err.exception_code is not None:
                raise
            return action()

    # -- cycle ------------------------------------------------------------------------

    def read(self, now_s: float) -> BusSample:
        """Read every unit (one transaction each, as the map allows) and supervise one."""
        n = self.n_slots
        position = np.zeros(n)
        velocity = np.zeros(n)
        ok = np.zeros(n, dtype=bool)
        errors: list[str] = []
        with self._lock:
            self._begin(now_s)
            for unit in self._units:
                if unit.quiet:
                    continue
                try:
                    block = self._read_block(unit)
                except ModbusTransactionError as err:
                    errors.append(str(err))
                    continue
                self._decode_unit(unit, block, position, velocity, ok, now_s)
            restarted = self._supervise(errors)
            # A goal that got no reply may not have arrived: the axis is not under control.
            ok &= ~self._write_missed
            self._write_missed[:] = False
        if restarted is not None:
            # Its readings this cycle may already be the restarted drive's (encoder at 0).
            for slot in restarted.axis_slot.values():
                ok[slot] = False
                self._distrust[slot] = True
        self.last_errors = errors
        return BusSample(
            position_rad=position,
            velocity_rad_s=velocity,
            effort_n_m=np.zeros(n),
            ok=ok,
            fault=tuple(self._fault),
        )

    def _read_block(self, unit: _Unit) -> dict[int, int]:
        block: dict[int, int] = {}
        for start, count in unit.read_plan:
            words = self._transact_read(unit, start, count)
            block.update(zip(range(start, start + count), words, strict=True))
        return block

    def _decode_unit(
        self,
        unit: _Unit,
        block: dict[int, int],
        position: np.ndarray,
        velocity: np.ndarray,
        ok: np.ndarray,
        now_s: float,
    ) -> None:
        drive_map = unit.drive_map
        pos_reg = drive_map.registers["actual_position"]
        vel_reg = drive_map.registers["actual_velocity"]
        for axis, slot in unit.axis_slot.items():
            values = {}
            for register in drive_map.cycle_read:
                start = register.address(axis)
                words = [block[a] for a in range(start, start + register.words)]
                values[register.name] = decode_value(words, register.kind, drive_map.word_order)
            code = values[drive_map.fault_register.name]
            if code and not self._fault[slot]:
                self._latch(slot, describe_fault(drive_map, code))
            pos = drive_map.to_si(pos_reg, values["actual_position"])
            vel = drive_map.to_si(vel_reg, values["actual_velocity"])
            last_pos, last_s = self._last_position_rad[slot], self._last_good_s[slot]
            if np.isfinite(last_pos) and not self._stopped[slot]:
                # Where the shaft can have got to from the speeds it reported, with room
                # for acceleration between reads; a restarted drive's encoder reads 0.
                speed = _JUMP_SPEED_FACTOR * max(abs(vel), abs(self._last_velocity[slot]))
                allowed = (speed + _JUMP_SPEED_MARGIN_RAD_S) * max(now_s - last_s, 0.0)
                allowed += _JUMP_MARGIN_RAD
                if abs(pos - last_pos) > allowed:
                    self._latch(
                        slot,
                        f"position jumped by {pos - last_pos:.2f} rad in {now_s - last_s:.3f} s "
                        "(the drive restarted or its encoder failed)",
                    )
                    self._distrust[slot] = True
            if self._distrust[slot]:
                # Until re-armed its positions count from another zero: never pass them on.
                continue
            position[slot] = pos
            velocity[slot] = vel
            ok[slot] = True
            self._last_velocity[slot] = vel
            self._last_position_rad[slot] = pos
            self._last_good_s[slot] = now_s

    def _latch(self, slot: int, reason: str) -> None:
        if not self._fault[slot]:
            self._fault[slot] = reason
        self._stopped[slot] = True
        self._raw_target[slot] = 0

    def _supervise(self, errors: list[str]) -> _Unit | None:
        """Read one live unit's supervision register (round robin); lock held.

        Returns:
            The unit, if it was found restarted.
        """
        live = [
            unit
            for unit in self._units
            if unit.drive_map.supervise is not None
            and not unit.quiet
            and any(not self._stopped[slot] for slot in unit.axis_slot.values())
        ]
        if not live:
            return None
        unit = live[self._supervise_next % len(live)]
        self._supervise_next += 1
        drive_map = unit.drive_map
        register = drive_map.supervise
        assert register is not None
        try:
            words = self._transact_read(unit, register.address(0), register.words)
        except ModbusTransactionError as err:
            errors.append(str(err))
            return None
        value = decode_value(words, register.kind, drive_map.word_order)
        expected = drive_map.modes[unit.mode].value
        if register is drive_map.mode_register and value != expected:
            for slot in unit.axis_slot.values():
                if not self._stopped[slot]:
                    self._latch(
                        slot,
                        f"drive restarted: operating mode reads {value}, expected {expected} "
                        f"({unit.mode}); it lost its configuration and is disabled",
                    )
            unit.enabled = False
            return unit
        return None

    def write(self, kind: Int8Array, goal: np.ndarray, now_s: float) -> None:
        """Write every unit's targets (one WRITE MULTIPLE REGISTERS each).

        A unit that answers the target write with an exception response (it refuses the
        goal: exception 3 for a value it will not take, 2 for an address, 4 for a drive
        failure …) is latched faulted with the drive's reason, so the next read reports it
        and the plant stops its robot; a write with no reply makes the unit's next read
        ``ok = False`` (the goal may not have arrived). Never raises on a device error.

        Raises:
            BusLostError: the transport is gone.
        """
        errors: list[str] = []
        with self._lock:
            self._begin(now_s)
            self._reenable_after_gap(now_s, errors)
            for unit in self._units:
                if unit.quiet:
                    continue
                drive_map = unit.drive_map
                target = drive_map.modes[unit.mode].target
                accepted = MODE_GOAL_KIND[unit.mode]
                for slot in unit.axis_slot.values():
                    live = not (self._stopped[slot] or self._fault[slot])
                    if live and int(kind[slot]) == accepted:
                        self._raw_target[slot] = drive_map.to_raw(target, float(goal[slot]))
                    else:
                        self._raw_target[slot] = 0
                try:
                    self._write_targets(unit)
                except ModbusTransactionError as err:
                    errors.append(str(err))
                    self._write_failed(unit, err)
        self.last_errors = errors
        self._last_write_s = now_s

    def _write_failed(self, unit: _Unit, err: ModbusTransactionError) -> None:
        """A refused target write faults the unit's axes; one with no reply is a miss."""
        for slot in unit.axis_slot.values():
            if err.exception_code is None:
                self._write_missed[slot] = True
            elif not self._fault[slot]:
                self._latch(slot, f"the drive refused its target: {err}")

    def _write_targets(self, unit: _Unit) -> None:
        drive_map = unit.drive_map
        target = drive_map.modes[unit.mode].target
        raw_of_axis = {axis: self._raw_target[slot] for axis, slot in unit.axis_slot.items()}
        for start, template in unit.write_plan:
            words = list(template)
            for axis in range(drive_map.axes):
                address = target.address(axis)
                if start <= address < start + len(words):
                    encoded = _encode(raw_of_axis.get(axis, 0), target, drive_map.word_order)
                    words[address - start : address - start + target.words] = encoded
            self._transact_write(unit, start, words)

    def _begin(self, now_s: float) -> None:
        """A call at plant time ``now_s`` starts: its transactions are stamped from here."""
        self._call_now_s = now_s
        self._call_started = time.perf_counter()

    def _watchdog_gap(self, unit: _Unit, now_s: float) -> bool:
        """Whether ``unit`` may have gone without a frame for its watchdog's time.

        The ZLAC8015D's communication-offline time (2000h) counts from the last frame the
        drive received, read or write alike, so the gap is measured between transactions
        the unit answered (stamped with the plant time of their call plus the wall time
        since it began), not between target writes: on a slow line the reads between two
        writes keep the drive enabled, and re-enabling it (zero targets first) would only
        brake it every cycle. A little before the full watchdog
        (``_WATCHDOG_REARM_FRACTION``) counts, as the stamps are taken when a request goes
        out, not when the drive has it.
        """
        watchdog_s = self._settings.watchdog_s
        heard_s = self._heard_s.get(unit.unit_id)
        if watchdog_s <= 0 or heard_s is None:
            return False
        gapped = unit.unit_id in self._gapped
        self._gapped.discard(unit.unit_id)
        sent_s = now_s + (time.perf_counter() - self._call_started)
        return gapped or sent_s - heard_s >= _WATCHDOG_REARM_FRACTION * watchdog_s

    def _reenable_after_gap(self, now_s: float, errors: list[str]) -> None:
        """Enable again the live units that may have tripped their watchdog in a stall.

        Zero targets go first, so a drive that tripped does not jump to an old target;
        this cycle's targets follow in the same write.
        """
        rearmed = False
        for unit in self._units:
            if unit.quiet or not self._watchdog_gap(unit, now_s):
                continue
            if all(self._stopped[slot] or self._fault[slot] for slot in unit.axis_slot.values()):
                continue
            try:
                for start, values in unit.write_plan:
                    self._transact_write(unit, start, [0] * len(values))
                for step in unit.drive_map.enable:
                    self._transact_write(
                        unit,
                        step.register.address(0),
                        _encode(step.value, step.register, unit.drive_map.word_order),
                    )
                unit.enabled = True
                rearmed = True
            except ModbusTransactionError as err:
                errors.append(str(err))
        self.watchdog_rearms += int(rearmed)

    def stop_slots(self, slots: np.ndarray) -> StopFailures:
        """Stop some axes; they get zero targets until re-armed. Never raises.

        Every step is attempted for every unit, whatever failed before it: the zero
        targets, then (``torque_off``, every axis of the unit stopping) each step of the
        map's disable sequence. A unit none of whose steps went out is made *quiet*: it
        gets no more frames (reads included) until re-armed, so its own communication
        watchdog stops it instead of being fed by the polling.

        Returns:
            Per slot, the steps that failed and why (empty: all went out).
        """
        chosen = {int(s) for s in slots}
        for slot in chosen:
            self._stopped[slot] = True
            self._raw_target[slot] = 0
        failures: StopFailures = {}
        if self._client is None:
            return failures
        with self._lock:
            for unit in self._units:
                mine = chosen & set(unit.axis_slot.values())
                if not mine:
                    continue
                failed = self._stop_unit(unit)
                if failed:
                    self.failed_stops += 1
                    text = "; ".join(failed)
                    _LOG.error("bus '%s': stop of %s: %s", self.name, self._unit_label(unit), text)
                    for slot in mine:
                        failures[slot] = text
        return failures

    def _stop_unit(self, unit: _Unit) -> list[str]:
        """Every step of one unit's stop (lock held); what failed, as text."""
        everyone_stops = all(self._stopped[slot] for slot in unit.axis_slot.values())
        steps: list[tuple[str, Any]] = [("zero targets", lambda: self._write_targets(unit))]
        if self._settings.stop == "torque_off" and everyone_stops:
            for step in unit.drive_map.disable:
                steps.append(
                    (
                        f"{step.register.name} = {step.value}",
                        lambda step=step: self._transact_write(
                            unit,
                            step.register.address(0),
                            _encode(step.value, step.register, unit.drive_map.word_order),
                        ),
                    )
                )
        failed: list[str] = []
        for what, action in steps:
            try:
                action()
            except (ModbusTransactionError, OSError) as err:
                # A stop never raises (a lost transport included): the next step, and the
                # next unit, still have to be tried.
                failed.append(f"{what}: {err}")
        if len(failed) == len(steps):
            unit.quiet = everyone_stops
        elif self._settings.stop == "torque_off" and everyone_stops:
            unit.enabled = False
        return failed

    def rearm(self, slots: np.ndarray, now_s: float) -> None:
        """Reset faults of the units of ``slots``, configure and enable them again.

        Every axis of a unit is re-armed together (mode and enable are unit-wide); the
        targets start at zero and positions are taken as they are (a restarted drive
        counts from its new encoder zero).

        Raises:
            DeviceMissingError: a unit does not answer.
            DeviceFaultError: it still reports a fault after the fault reset.
            DriverError: it refused its configuration.
        """
        chosen = {int(s) for s in slots}
        with self._lock:
            self._begin(now_s)
            for unit in self._units:
                mine = set(unit.axis_slot.values())
                if not chosen & mine:
                    continue
                drive_map = unit.drive_map
                label = self._unit_label(unit)
                try:
                    codes = self._fault_codes(unit)
                    if any(codes.values()) or any(self._fault[slot] for slot in mine):
                        self._run_sequence(unit, drive_map.fault_reset)
                        codes = self._fault_codes(unit)
                except ModbusTransactionError as err:
                    raise DeviceMissingError(f"{label}: {err}") from err
                still = {axis: code for axis, code in codes.items() if code}
                if still:
                    text = "; ".join(
                        f"axis {axis}: {describe_fault(drive_map, code)}"
                        for axis, code in still.items()
                    )
                    raise DeviceFaultError(f"{label}: still faulted after fault reset: {text}")
                self._configure(unit)
                for slot in mine:
                    self._fault[slot] = ""
                    self._stopped[slot] = False
                    self._last_position_rad[slot] = np.nan
                    self._last_good_s[slot] = np.nan
                    self._last_velocity[slot] = 0.0
                    self._distrust[slot] = False
                    self._write_missed[slot] = False
        self._last_write_s = now_s

    def _fault_codes(self, unit: _Unit) -> dict[int, int]:
        register = unit.drive_map.fault_register
        return {axis: self._read_values(unit, register, axis)[0] for axis in unit.axis_slot}

    def _release(self) -> None:
        """Close the client."""
        client, self._client = self._client, None
        if client is not None:
            client.close()


def _encode(value: int, register: Register, word_order: str) -> list[int]:
    return encode_value(int(value), register.kind, word_order)
