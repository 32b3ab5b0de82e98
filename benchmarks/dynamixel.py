"""Dynamixel driver cycle time against the wire limit of Protocol 2.0.

One cycle is what the hardware plant does every control period: one SYNC_WRITE of Goal
Velocity (4 bytes per servo) and one read of Present Current, Velocity and Position
(10 bytes per servo, addresses 126-135) with FAST_SYNC_READ (the servos' firmware has it)
or, with ``--plain-sync-read``, SYNC_READ. The driver is the real one
(:class:`herdsman.drivers.dynamixel.bus.DynamixelBus` on dynamixel-sdk) talking to emulated
XM430-W350 servos through an in-process serial port in *wire-time mode*: every reply is
readable only after its bytes would have crossed the wire at the baud rate, after the
servo's Return Delay Time.

Printed per case (JSON lines):

* ``wire_limit_hz``: the cycle rate the bytes and return delays allow, computed from the
  protocol for exactly the packets the driver sends (no USB latency, as in buses.md);
* ``achieved_hz``: cycles per second the driver reaches (wall clock, everything included)
  against a *replaying bus in another process* behind a pseudo-terminal
  (:mod:`bus_dynamixel_replay`): the emulator's replies recorded once, answered at wire
  time (request bytes, return delays, reply bytes at the baud rate) and nothing else, so
  the rate is bounded by the wire, the pseudo-terminal and the driver, not by an emulator;
  ``fraction_of_wire_limit``: achieved / limit (target ≥ 0.9); ``incomplete_reads``: reads
  of the measured cycles whose reply came too late (the other process not scheduled in
  time on a loaded machine; their time stays in the rate); ``floor_hz``: the same run's
  baseline, the same requests written and the same replies awaited through the same
  ``PortHandler`` and pseudo-terminal with no driver (what the transport and the replaying
  process allow), and ``fraction_of_floor``: achieved / floor;
* ``achieved_hz_emulator_process``: the same against the emulated servos served in another
  process (:class:`~herdsman.sim_backend.devices.dynamixel.process.EmulatorProcess`, wire
  time on): bounded too by the emulator's own time per request (its servo physics and
  reply in Python), which is longer than the wire time at 4 Mbit/s;
* ``achieved_hz_emulator_in_process``: the same with the emulated servos in this process
  (an in-process serial port in wire-time mode): the emulator's CPU time is in the cycle;
  ``achieved_hz_without_emulator``: that with the emulator's CPU time subtracted (it can
  read above the limit: the emulator partly computes while a packet is on the wire);
* ``driver_cpu_us``: the driver's CPU per cycle (least of three block medians) against a
  *replaying* port: each request is answered at once with the bytes the emulator gave for
  that request (recorded in a warm-up long enough for the servos to reach their goals),
  so no emulator work is in it at all, only the driver, dynamixel-sdk's ``PortHandler``
  and a port that hands bytes over; ``driver_cpu_fraction_of_wire``: that over the
  cycle's wire time (target ≤ 0.10);
* ``driver_cpu_us_emulator_subtracted``: the same cycle against the emulator with replies
  instant (wire time off), the emulator's own time (its time step and its answer) taken
  out, mean; the in-process port's bookkeeping stays in;
* ``transport_floor_us``: the same run's baseline: the same packets (prebuilt) written and
  the same replies read through the same ``PortHandler`` and replaying port, with no
  driver; ``driver_cpu_to_floor``: ``driver_cpu_us`` over it (1.0 would be a driver that
  costs nothing beyond moving the bytes);
* ``table_hz``: the figure of the table in buses.md (4-byte reads, SYNC_READ), for scale;
* ``machine``: CPU model and vector features, cores, versions.

Run: ``python benchmarks/dynamixel.py [--cycles 400] [--sizes 6 12 24] [--plain-sync-read]``
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind
from herdsman.drivers.dynamixel.bus import DynamixelBus
from herdsman.drivers.dynamixel.control_table import model_by_name
from herdsman.drivers.hardware_plant import SlotSpec
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain
from herdsman.sim_backend.devices.dynamixel.process import EmulatorProcess
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo, MotorParameters
from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial

READ_BYTES = 10  # Present Current 2 + Velocity 4 + Position 4
_BLOCKS = 3  # measured cycles run in blocks; the quietest block counts
WRITE_BYTES = 4  # Goal Velocity
CASES = [  # (baud rate, return delay time in µs): the three columns of the buses.md table
    (1_000_000, 500.0),
    (1_000_000, 0.0),
    (4_000_000, 0.0),
]
TABLE_HZ = {  # buses.md: SYNC_WRITE + SYNC_READ of 4 bytes, 8N1, no USB latency
    (6, 1_000_000, 500.0): 220,
    (12, 1_000_000, 500.0): 114,
    (24, 1_000_000, 500.0): 58,
    (6, 1_000_000, 0.0): 649,
    (12, 1_000_000, 0.0): 357,
    (24, 1_000_000, 0.0): 188,
    (6, 4_000_000, 0.0): 2597,
    (12, 4_000_000, 0.0): 1429,
    (24, 4_000_000, 0.0): 752,
}


def wire_time_s(n: int, baud: int, rdt_us: float, *, fast: bool) -> float:
    """Seconds one cycle keeps the wire busy: bytes × 10 bits / baud + return delays."""
    write = 14 + (1 + WRITE_BYTES) * n
    request = 14 + n
    if fast:
        # One status packet: header, id, length, instruction, then per servo error, id,
        # data and CRC (e-manual, Fast Sync Read); only the first servo waits its RDT.
        reply = 8 + (READ_BYTES + 4) * n
        delays = 1
    else:
        reply = (11 + READ_BYTES) * n
        delays = n
    return (write + request + reply) * 10.0 / baud + delays * rdt_us * 1e-6


def _config(
    n: int, baud: int, port: str, *, fast: bool, latency_timer_ms: float = 1.0
) -> tuple[BusConfig, list[SlotSpec]]:
    config = BusConfig(
        name="bench",
        protocol="dynamixel",
        port=port,
        baud_rate=baud,
        latency_timer_ms=latency_timer_ms,
        fast_sync_read=fast,
    )
    slots = [
        SlotSpec(device_id=i + 1, mode="velocity", model=None, min_firmware=None, label=f"id {i}")
        for i in range(n)
    ]
    return config, slots


def _chain(n: int, baud: int, rdt_us: float) -> ServoChain:
    model = model_by_name("XM430-W350")
    servos = [
        EmulatedServo(i + 1, model, baud_rate_bps=baud, return_delay_time_s=rdt_us * 1e-6)
        for i in range(n)
    ]
    return ServoChain(servos)


def _bus(
    n: int,
    baud: int,
    rdt_us: float,
    *,
    wire_time: bool,
    fast: bool,
    clock: Any = time.perf_counter,
) -> tuple[Any, Any]:
    """The driver open and active on ``n`` emulated servos; the emulator's time is counted
    in the returned one-element list, on ``clock``."""
    chain = _chain(n, baud, rdt_us)
    serial = InProcessSerial(chain, baudrate=baud, wire_time=wire_time)
    emulator_s = [0.0]
    respond = chain.respond

    def timed_respond(*args: Any, **kwargs: Any) -> Any:
        start = clock()
        try:
            return respond(*args, **kwargs)
        finally:
            emulator_s[0] += clock() - start

    chain.respond = timed_respond  # type: ignore[method-assign]
    advance = chain.advance

    def timed_advance(*args: Any, **kwargs: Any) -> Any:
        # The emulated servos' time step (the port advances them before every request):
        # emulator work, not the driver's.
        start = clock()
        try:
            return advance(*args, **kwargs)
        finally:
            emulator_s[0] += clock() - start

    chain.advance = timed_advance  # type: ignore[method-assign]
    config, slots = _config(n, baud, "emulated://bench", fast=fast)
    bus = DynamixelBus(config, slots, settings=HardwareConfig(watchdog_s=0.0), port=serial)
    bus.open()
    bus.activate(0.0)
    return bus, emulator_s


def _measure(
    bus: Any, emulator_s: list[float], n: int, cycles: int, *, clock: Any = time.perf_counter
) -> tuple[float, float]:
    """(seconds per cycle on ``clock``, the same with the emulator's time taken out)."""
    kind = np.full(n, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.linspace(-2.0, 2.0, n)
    for _ in range(20):  # warm-up
        bus.write(kind, goal, 0.0)
        bus.read(0.0)
    emulator_s[0] = 0.0
    wall0 = clock()
    for _ in range(cycles):
        bus.write(kind, goal, 0.0)
        sample = bus.read(0.0)
        if not sample.ok.all():
            raise RuntimeError("a servo did not answer during the benchmark")
    wall = clock() - wall0
    return wall / cycles, (wall - emulator_s[0]) / cycles


class ReplayingSerial:
    """A serial-like port that answers each request with the emulator's recorded reply.

    While :attr:`recording`, requests go to ``inner`` (the emulator's in-process port) and
    the reply bytes are kept per request kind (id, length and instruction: a cycle's
    SYNC_WRITE, FAST_SYNC_READ or SYNC_READ); afterwards every request is answered at once
    with those bytes and the emulator is not run at all.
    """

    def __init__(self, inner: InProcessSerial) -> None:
        self.inner = inner
        self.recording = True
        self.port = "replay"
        self.baudrate = inner.baudrate
        self.timeout: float | None = 0.0
        self.is_open = True
        self._replies: dict[bytes, bytes] = {}
        self._received = bytearray()

    def open(self) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to close."""

    def write(self, data: bytes | bytearray | Iterable[int]) -> int:
        """Answer ``data`` (record the emulator's answer first while recording)."""
        payload = bytes(data)
        key = payload[4:8]
        if self.recording:
            self.inner.write(payload)
            self._replies[key] = self.inner.read(1 << 16)
        self._received += self._replies.get(key, b"")
        return len(payload)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes of the replies."""
        chunk = bytes(self._received[:size])
        del self._received[:size]
        return chunk

    @property
    def in_waiting(self) -> int:
        """Bytes not read yet."""
        return len(self._received)

    def reset_input_buffer(self) -> None:
        """Drop what was not read."""
        self._received.clear()

    def reset_output_buffer(self) -> None:
        """Nothing is buffered."""

    def flush(self) -> None:
        """Nothing is buffered."""


def _replayed_cycle_s(
    n: int, baud: int, rdt_us: float, *, fast: bool, cycles: int
) -> tuple[float, float]:
    """(driver CPU seconds per cycle, transport floor per cycle), replaying port: the least
    of three block medians each."""
    bus, _ = _bus(n, baud, rdt_us, wire_time=False, fast=fast)
    replay = ReplayingSerial(bus._port.ser)
    bus._port.ser = replay
    kind = np.full(n, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.linspace(-2.0, 2.0, n)
    written: list[bytes] = []
    write = replay.write

    def keep(data: Any) -> int:
        written.append(bytes(data))
        return write(data)

    replay.write = keep  # type: ignore[method-assign]
    # Warm-up, recording the emulator's replies. The emulated servos follow the wall
    # clock: run until they have reached their goals (ten velocity lags), so that the
    # replayed replies are a usual cycle's, with no servo lagging behind its goal.
    settled_s = time.perf_counter() + 10 * MotorParameters().velocity_time_constant_s
    warm = 0
    while warm < 20 or time.perf_counter() < settled_s:
        warm += 1
        bus.write(kind, goal, 0.0)
        if not bus.read(0.0).ok.all():
            raise RuntimeError("a servo did not answer during the benchmark")
    replay.recording = False
    replay.write = write  # type: ignore[method-assign]
    requests = written[-2:]  # the last cycle's SYNC_WRITE and read request
    reply_bytes = len(replay._replies[requests[1][4:8]])
    clock = time.thread_time  # CPU time: other processes on the machine do not count
    samples = []
    for _ in range(cycles):
        start = clock()
        bus.write(kind, goal, 0.0)
        bus.read(0.0)
        samples.append(clock() - start)
    port = bus._port
    floor = []
    for _ in range(cycles):
        start = clock()
        for request in requests:
            port.clearPort()
            port.writePort(request)
        port.setPacketTimeoutMillis(10.0)
        got = 0
        while got < reply_bytes:
            available = port.getBytesAvailable()
            if available:
                got += len(port.readPort(available))
            elif port.isPacketTimeout():
                raise RuntimeError("the replaying port gave no reply")
        floor.append(clock() - start)
    bus.close()
    return _least_block_median(samples), _least_block_median(floor)


def _least_block_median(samples: list[float], blocks: int = 3) -> float:
    """The least median over ``blocks`` consecutive blocks: the machine is shared, and the
    quietest stretch is the closest to the code's own cost."""
    size = max(1, len(samples) // blocks)
    return min(
        statistics.median(samples[start : start + size])
        for start in range(0, size * blocks, size)
        if samples[start : start + size]
    )


def _cycles_s(bus: Any, n: int, cycles: int) -> tuple[float, int]:
    """Wall-clock seconds per cycle (write + read) after a warm-up, and the incomplete reads.

    The cycles run in three blocks; the figure is the fastest block's (the machine is
    shared: the quietest stretch is the closest to what the setup allows).

    Against another process a reply can come too late for its read on a loaded machine
    (the other process not scheduled within the reply budget): such a cycle is counted,
    and its time (the wait, the late reply flushed) stays in the rate.
    """
    kind = np.full(n, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.linspace(-2.0, 2.0, n)
    for _ in range(20):
        bus.write(kind, goal, 0.0)
        bus.read(0.0)
    incomplete = 0
    best_s = math.inf
    per_block = max(1, cycles // _BLOCKS)
    for _ in range(_BLOCKS):
        start = time.perf_counter()
        for _ in range(per_block):
            bus.write(kind, goal, 0.0)
            if not bus.read(0.0).ok.all():
                incomplete += 1
        best_s = min(best_s, (time.perf_counter() - start) / per_block)
    return best_s, incomplete


def _driver_on(port: str, n: int, baud: int, *, fast: bool) -> Any:
    # Another process on a loaded machine may answer a few milliseconds late: a reply
    # budget of 2 × 20 ms + 2 ms waits for it instead of timing out (a retried request's
    # second reply, arriving late, would be taken for the next request's: Protocol 2.0
    # has no sequence numbers). A late reply's wait stays in the measured rate.
    config, slots = _config(n, baud, port, fast=fast, latency_timer_ms=20.0)
    bus = DynamixelBus(config, slots, settings=HardwareConfig(watchdog_s=0.0))
    try:
        bus.open()
        bus.activate(0.0)
    except BaseException:
        bus.close()
        raise
    return bus


def _replayed_process_cycle_s(
    n: int, baud: int, rdt_us: float, *, fast: bool, cycles: int
) -> tuple[float, int, float]:
    """Against the replaying bus in another process (see the module doc): wall seconds
    per cycle, incomplete reads, and the same run's floor (seconds per cycle of the same
    requests and replies through the same port with no driver)."""
    from bus_dynamixel_replay import ReplayProcess

    # Record every request of a whole session (open, activation, cycles) and the
    # emulator's reply to it; the driver sends the same requests to the replayer.
    chain = _chain(n, baud, rdt_us)
    table: dict[bytes, Any] = {}
    requests: list[bytes] = []
    respond = chain.respond

    def recording(request: bytes, **kwargs: Any) -> Any:
        chunks = respond(request, **kwargs)
        table[bytes(request)] = list(chunks)
        requests.append(bytes(request))
        return chunks

    chain.respond = recording  # type: ignore[method-assign]
    config, slots = _config(n, baud, "emulated://record", fast=fast)
    serial = InProcessSerial(chain, baudrate=baud, wire_time=False)
    recorder = DynamixelBus(config, slots, settings=HardwareConfig(watchdog_s=0.0), port=serial)
    recorder.open()
    recorder.activate(0.0)
    _cycles_s(recorder, n, 5)
    recorder.close()
    cycle = requests[-2:]  # the last cycle's SYNC_WRITE and read request
    reply_bytes = sum(len(chunk.data) for request in cycle for chunk in table[request])
    with ReplayProcess(table) as path:
        bus = _driver_on(path, n, baud, fast=fast)
        try:
            cycle_s, incomplete = _cycles_s(bus, n, cycles)
            floor_s = _port_cycle_s(bus._port, cycle, reply_bytes, cycles)
        finally:
            bus.close()
    return cycle_s, incomplete, floor_s


def _port_cycle_s(port: Any, requests: list[bytes], reply_bytes: int, cycles: int) -> float:
    """Wall seconds per cycle of ``requests`` and their replies through ``port``, no driver
    (the fastest of three blocks, as :func:`_cycles_s`)."""
    best_s = math.inf
    per_block = max(1, cycles // _BLOCKS)
    for _ in range(_BLOCKS):
        start = time.perf_counter()
        for _ in range(per_block):
            for request in requests:
                port.clearPort()
                port.writePort(request)
            port.setPacketTimeoutMillis(50.0)
            got = 0
            while got < reply_bytes:
                available = port.getBytesAvailable()
                if available:
                    got += len(port.readPort(available))
                elif port.isPacketTimeout():
                    break
        best_s = min(best_s, (time.perf_counter() - start) / per_block)
    return best_s


def _emulator_process_cycle_s(
    n: int, baud: int, rdt_us: float, *, fast: bool, cycles: int
) -> tuple[float, int]:
    """Wall seconds per cycle against the emulated servos served in another process."""
    with EmulatorProcess(
        ids=range(1, n + 1),
        transport="pty",
        baud_rate=baud,
        wire_time=True,
        return_delay_us=rdt_us,
    ) as emulator:
        assert emulator.url is not None
        bus = _driver_on(emulator.url, n, baud, fast=fast)
        try:
            return _cycles_s(bus, n, cycles)
        finally:
            bus.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=400)
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 12, 24])
    parser.add_argument("--plain-sync-read", action="store_true")
    args = parser.parse_args()
    fast = not args.plain_sync_read
    machine = describe_machine()
    for n in args.sizes:
        for baud, rdt_us in CASES:
            replayed_s, replayed_incomplete, port_floor_s = _replayed_process_cycle_s(
                n, baud, rdt_us, fast=fast, cycles=args.cycles
            )
            served_s, served_incomplete = _emulator_process_cycle_s(
                n, baud, rdt_us, fast=fast, cycles=args.cycles
            )
            bus, emulator_s = _bus(n, baud, rdt_us, wire_time=True, fast=fast)
            cycle_s, cycle_without_emulator_s = _measure(bus, emulator_s, n, args.cycles)
            used_fast = bus.uses_fast_sync_read
            bus.close()
            # CPU of the driver: the same cycle with replies instant (no wire to wait for),
            # CPU time (this thread's), so that other processes on the machine do not count.
            cpu = time.thread_time
            bus, emulator_s = _bus(n, baud, rdt_us, wire_time=False, fast=fast, clock=cpu)
            _, instant_s = _measure(bus, emulator_s, n, args.cycles, clock=cpu)
            bus.close()
            driver_s, floor_s = _replayed_cycle_s(n, baud, rdt_us, fast=fast, cycles=args.cycles)
            wire_s = wire_time_s(n, baud, rdt_us, fast=used_fast)
            print(
                json.dumps(
                    {
                        "servos": n,
                        "baud_rate": baud,
                        "return_delay_us": rdt_us,
                        "read": "fast_sync_read" if used_fast else "sync_read",
                        "wire_limit_hz": round(1.0 / wire_s, 1),
                        "achieved_hz": round(1.0 / replayed_s, 1),
                        "fraction_of_wire_limit": round(wire_s / replayed_s, 3),
                        "incomplete_reads": replayed_incomplete,
                        "floor_hz": round(1.0 / port_floor_s, 1),
                        "fraction_of_floor": round(port_floor_s / replayed_s, 3),
                        "achieved_hz_emulator_process": round(1.0 / served_s, 1),
                        "fraction_of_wire_limit_emulator_process": round(wire_s / served_s, 3),
                        "incomplete_reads_emulator_process": served_incomplete,
                        "achieved_hz_emulator_in_process": round(1.0 / cycle_s, 1),
                        "achieved_hz_without_emulator": round(1.0 / cycle_without_emulator_s, 1),
                        "driver_cpu_us": round(driver_s * 1e6, 1),
                        "driver_cpu_fraction_of_wire": round(driver_s / wire_s, 3),
                        "driver_cpu_us_emulator_subtracted": round(instant_s * 1e6, 1),
                        "driver_cpu_fraction_of_wire_emulator_subtracted": round(
                            instant_s / wire_s, 3
                        ),
                        "transport_floor_us": round(floor_s * 1e6, 1),
                        "driver_cpu_to_floor": round(driver_s / floor_s, 2),
                        "table_hz": TABLE_HZ.get((n, baud, rdt_us)),
                        "machine": machine,
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
