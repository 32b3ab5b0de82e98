"""ZLAC8015D-like dual-motor drives behind pymodbus' own TCP server and simulator datastore.

Written from the drive's documentation only, never from the project's register map or
emulator (so the driver and its emulator cannot share a misunderstanding):

* ZLTECH "ZLAC8015D Low-Voltage Servo Driver Manual", chapter RS-485 (Modbus RTU), object
  table 2000h-20B0h: 2000h communication-offline time (ms, 0 = off), 200Dh operating mode
  (1 relative position, 2 absolute position, 3 speed), 200Eh control word (05h emergency
  stop, 06h clear fault, 07h stop, 08h enable, 10h-12h position start), 2080h-2083h
  acceleration / deceleration time (ms from 0 to 3000 rpm, 500 at power-on),
  2088h / 2089h target speed (rpm, -3000..3000), 20A1h bus voltage (0.01 V), 20A4h motor
  temperatures, 20A5h / 20A6h fault codes (bit field), 20A7h-20AAh actual position (32-bit,
  high word first, 16384 counts a turn), 20ABh / 20ACh actual speed (0.1 rpm), 20ADh / 20AEh
  actual current (0.1 A), 20B0h driver temperature. Functions 03h, 06h and 10h only.
* Modbus Application Protocol V1.1b3 §7: exception 01 for a function the drive lacks, 02
  for an address it lacks or one that is read-only, 03 for a value it will not take.

The communication-offline watchdog counts from the last frame addressed to the drive (a
read feeds it as well as a write); when it expires while enabled the drive stops (it is
disabled and its motors decelerate) and stays so until it is enabled again.

The datastore is pymodbus' :class:`~pymodbus.simulator.SimDevice` / ``SimData`` (gaps are
invalid addresses, status objects read-only, both answered with exception 02 by pymodbus
itself); a ``SimDevice`` action keeps the live registers and checks values. Time is the
caller's clock: motors and watchdog are brought up to ``clock()`` on every request and by
:meth:`ZlacDoubleLine.advance`.

Injections per unit (:class:`DriveDouble`): ``silent`` (no reply, the frame is not heard),
``delay_s`` (the reply comes that much later, wall clock), ``refuse_writes`` (address →
exception code answered to any write touching it), :meth:`DriveDouble.restart` (power dip:
registers back to power-on values, encoder count 0).
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import functools
import math
import socket
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import NoSuchIdException
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

__all__ = ["COUNTS_PER_TURN", "DriveDouble", "ZlacDoubleLine"]

COUNTS_PER_TURN: Final = 16384
COMM_TIMEOUT: Final = 0x2000
MODE: Final = 0x200D
CONTROL: Final = 0x200E
ACCEL: Final = (0x2080, 0x2081)
DECEL: Final = (0x2082, 0x2083)
TARGET: Final = (0x2088, 0x2089)
BUS_VOLTAGE: Final = 0x20A1
MOTOR_TEMPERATURE: Final = 0x20A4
FAULT: Final = (0x20A5, 0x20A6)
POSITION_HIGH: Final = (0x20A7, 0x20A9)
SPEED: Final = (0x20AB, 0x20AC)
CURRENT: Final = (0x20AD, 0x20AE)
DRIVER_TEMPERATURE: Final = 0x20B0
CONTROL_WORDS: Final = frozenset({0x05, 0x06, 0x07, 0x08, 0x10, 0x11, 0x12})
MODES: Final = frozenset({0, 1, 2, 3})
SPEED_MODE: Final = 3
FUNCTIONS: Final = frozenset({3, 6, 16})
FULL_SPEED_RPM: Final = 3000.0
# (address, count, read-only) of the objects the double serves; anything else is a gap.
_BLOCKS: Final = (
    (COMM_TIMEOUT, 1, False),
    (MODE, 2, False),
    (ACCEL[0], 4, False),
    (TARGET[0], 2, False),
    (BUS_VOLTAGE, 1, True),
    (MOTOR_TEMPERATURE, 11, True),  # 20A4h-20AEh
    (DRIVER_TEMPERATURE, 1, True),
)


@dataclass
class DriveDouble:
    """One drive's state (two motors), its injections and what it saw.

    Attributes:
        unit_id: Its Modbus unit id.
        mode: 200Dh.
        enabled: Enabled by control word 08h and not stopped since.
        comm_timeout_ms: 2000h (0 = off).
        target_rpm: 2088h / 2089h as written.
        accel_ms: 2080h / 2081h.
        decel_ms: 2082h / 2083h.
        speed_rpm: Actual motor speeds.
        position_counts: Encoder counts (float; the register holds the rounded value).
        faults: 20A5h / 20A6h.
        watchdog_trips: Times the communication-offline time expired while enabled.
        control_writes: Every value written to the control word, in order (refused too).
        silent: Answers nothing and hears nothing.
        delay_s: Wall-clock delay of every reply.
        refuse_writes: Address → exception code for any write that touches it.
    """

    unit_id: int
    mode: int = 0
    enabled: bool = False
    comm_timeout_ms: int = 0
    target_rpm: list[int] = field(default_factory=lambda: [0, 0])
    accel_ms: list[int] = field(default_factory=lambda: [500, 500])
    decel_ms: list[int] = field(default_factory=lambda: [500, 500])
    speed_rpm: list[float] = field(default_factory=lambda: [0.0, 0.0])
    position_counts: list[float] = field(default_factory=lambda: [0.0, 0.0])
    faults: list[int] = field(default_factory=lambda: [0, 0])
    watchdog_trips: int = 0
    restarts: int = 0
    control_writes: list[int] = field(default_factory=list)
    silent: bool = False
    delay_s: float = 0.0
    refuse_writes: dict[int, int] = field(default_factory=dict)
    time_s: float = 0.0
    last_frame_s: float = 0.0

    def speed_rad_s(self, axis: int) -> float:
        """Actual speed of one motor, rad/s."""
        return self.speed_rpm[axis] * 2.0 * math.pi / 60.0

    def restart(self) -> None:
        """A power dip: every object back to its power-on value, encoder count 0."""
        self.mode = 0
        self.enabled = False
        self.comm_timeout_ms = 0
        self.target_rpm = [0, 0]
        self.accel_ms = [500, 500]
        self.decel_ms = [500, 500]
        self.faults = [0, 0]
        self.position_counts = [0.0, 0.0]
        self.restarts += 1

    def inject_fault(self, axis: int, bit: int) -> None:
        """A fault bit on one motor (20A5h / 20A6h); the drive disables."""
        self.faults[axis] |= bit
        self.enabled = False

    # -- time -------------------------------------------------------------------------

    def run_to(self, now_s: float) -> None:
        """Motors and watchdog up to ``now_s``."""
        if self.enabled and self.comm_timeout_ms > 0:
            trip_s = self.last_frame_s + self.comm_timeout_ms / 1000.0
            if self.time_s < trip_s <= now_s:
                self._integrate(trip_s)
                self.enabled = False
                self.watchdog_trips += 1
        self._integrate(now_s)

    def _integrate(self, until_s: float) -> None:
        dt_s = until_s - self.time_s
        if dt_s <= 0:
            return
        for axis in range(2):
            driving = self.enabled and self.mode == SPEED_MODE
            goal = float(self.target_rpm[axis]) if driving else 0.0
            speed = self.speed_rpm[axis]
            growing = abs(goal) > abs(speed) and goal * speed >= 0
            ramp_ms = self.accel_ms[axis] if growing else self.decel_ms[axis]
            rate = math.inf if ramp_ms <= 0 else FULL_SPEED_RPM / (ramp_ms / 1000.0)
            step = rate * dt_s
            reach_s = abs(goal - speed) / rate if rate != math.inf else 0.0
            if step >= abs(goal - speed):
                # Reaches the goal inside the step: ramp, then hold.
                mean = 0.5 * (speed + goal) * reach_s + goal * (dt_s - reach_s)
                new_speed = goal
            else:
                new_speed = speed + math.copysign(step, goal - speed)
                mean = 0.5 * (speed + new_speed) * dt_s
            self.position_counts[axis] += mean / 60.0 * COUNTS_PER_TURN
            self.speed_rpm[axis] = new_speed
        self.time_s = until_s

    # -- registers ----------------------------------------------------------------------

    def register(self, address: int) -> int:
        """The 16-bit word at ``address`` now."""
        if address == COMM_TIMEOUT:
            return self.comm_timeout_ms
        if address == MODE:
            return self.mode
        if address == CONTROL:
            return 0x08 if self.enabled else 0x07
        for axis in range(2):
            if address == ACCEL[axis]:
                return self.accel_ms[axis]
            if address == DECEL[axis]:
                return self.decel_ms[axis]
            if address == TARGET[axis]:
                return self.target_rpm[axis] & 0xFFFF
            if address == FAULT[axis]:
                return self.faults[axis]
            if address in (POSITION_HIGH[axis], POSITION_HIGH[axis] + 1):
                raw = round(self.position_counts[axis]) & 0xFFFF_FFFF
                return raw >> 16 if address == POSITION_HIGH[axis] else raw & 0xFFFF
            if address == SPEED[axis]:
                return round(self.speed_rpm[axis] * 10.0) & 0xFFFF
        if address == BUS_VOLTAGE:
            return 2400
        if address == MOTOR_TEMPERATURE:
            return (30 << 8) | 30
        if address == DRIVER_TEMPERATURE:
            return 350
        return 0

    def write(self, address: int, value: int) -> ExcCodes | None:
        """Apply one written word; an exception code refuses the whole request."""
        signed = value - 0x10000 if value & 0x8000 else value
        if address == COMM_TIMEOUT:
            if value > 32767:
                return ExcCodes.ILLEGAL_VALUE
            self.comm_timeout_ms = value
        elif address == MODE:
            if value not in MODES:
                return ExcCodes.ILLEGAL_VALUE
            self.mode = value
        elif address == CONTROL:
            self.control_writes.append(value)
            if value not in CONTROL_WORDS:
                return ExcCodes.ILLEGAL_VALUE
            if value == 0x08:
                self.enabled = not any(self.faults)
            elif value == 0x07:
                self.enabled = False
            elif value == 0x05:
                self.enabled = False
                self.speed_rpm = [0.0, 0.0]
            elif value == 0x06:
                self.faults = [0, 0]
        elif address in TARGET:
            if not -FULL_SPEED_RPM <= signed <= FULL_SPEED_RPM:
                return ExcCodes.ILLEGAL_VALUE
            self.target_rpm[TARGET.index(address)] = signed
        elif address in ACCEL + DECEL:
            if value > 32767:
                return ExcCodes.ILLEGAL_VALUE
            table = self.accel_ms if address in ACCEL else self.decel_ms
            table[(ACCEL + DECEL).index(address) % 2] = value
        return None


class ZlacDoubleLine:
    """ZLAC8015D-like drives on one pymodbus TCP server (a Modbus gateway to a line).

    Args:
        unit_ids: The drives' unit ids.
        clock: The drives' time, s (the plant's time source, emulated or wall).

    Use as a context manager (the server runs in a thread of its own while open).

    Attributes:
        drives: Unit id → its :class:`DriveDouble`.
        host_port: ``"127.0.0.1:PORT"`` for the bus table.
    """

    def __init__(self, unit_ids: Sequence[int], *, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        start_s = clock()
        self.drives = {
            uid: DriveDouble(uid, time_s=start_s, last_frame_s=start_s) for uid in unit_ids
        }
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind(("127.0.0.1", 0))
            self._port = int(probe.getsockname()[1])
        self.host_port = f"127.0.0.1:{self._port}"
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None

    def __enter__(self) -> ZlacDoubleLine:
        ready = threading.Event()
        loop = asyncio.new_event_loop()
        self._loop = loop

        def run() -> None:
            asyncio.set_event_loop(loop)
            loop.run_until_complete(self._start())
            ready.set()
            loop.run_forever()
            pending = asyncio.all_tasks(loop)
            for task in pending:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.close()

        self._thread = threading.Thread(target=run, name="zlac double", daemon=True)
        self._thread.start()
        if not ready.wait(10.0):
            raise RuntimeError("the Modbus double did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(self._server.shutdown(), loop).result(5.0)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5.0)
        self._loop = self._thread = None

    async def _start(self) -> None:
        devices = [
            SimDevice(
                id=uid,
                simdata=[
                    SimData(
                        address,
                        count=count,
                        values=0,
                        datatype=DataType.REGISTERS,
                        readonly=readonly,
                    )
                    for address, count, readonly in _BLOCKS
                ],
                action=functools.partial(self._action, uid),
            )
            for uid in self.drives
        ]
        self._server = ModbusTcpServer(
            devices,
            address=("127.0.0.1", self._port),
            ignore_missing_devices=True,
            trace_pdu=self._heard,
        )
        await self._server.serve_forever(background=True)

    def _heard(self, sending: bool, pdu: Any) -> Any:
        """Every frame addressed to a drive feeds its watchdog (whatever it asks)."""
        drive = self.drives.get(getattr(pdu, "dev_id", -1))
        if not sending and drive is not None and not drive.silent:
            with self._lock:
                drive.run_to(self._clock())
                drive.last_frame_s = self._clock()
        return pdu

    async def _action(
        self,
        uid: int,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        drive = self.drives[uid]
        if drive.silent:
            # pymodbus sends nothing for an id it does not know: a real timeout.
            raise NoSuchIdException(f"unit {uid} is silent")
        if drive.delay_s > 0:
            await asyncio.sleep(drive.delay_s)
        if function_code not in FUNCTIONS:
            return ExcCodes.ILLEGAL_FUNCTION
        with self._lock:
            drive.run_to(self._clock())
            if set_values is not None:
                words = [int(v) for v in set_values]
                for offset in range(len(words)):
                    code = drive.refuse_writes.get(address + offset)
                    if code is not None:
                        if address + offset == CONTROL:
                            drive.control_writes.append(words[offset])
                        return ExcCodes(code)
                # All or nothing: the request is tried on a copy first.
                trial = copy.deepcopy(drive)
                for offset, word in enumerate(words):
                    refused = trial.write(address + offset, word)
                    if refused is not None:
                        drive.control_writes = trial.control_writes
                        return refused
                for offset, word in enumerate(words):
                    drive.write(address + offset, word)
                # pymodbus stores set_values next; what reads return is the drive's own.
                return None
            for offset in range(count):
                registers[address - start_address + offset] = drive.register(address + offset)
        return None

    def advance(self, until_s: float) -> None:
        """Every drive's motors and watchdog up to ``until_s``."""
        with self._lock:
            for drive in self.drives.values():
                drive.run_to(until_s)
