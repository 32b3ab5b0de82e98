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
* ``achieved_hz``: cycles per second measured (wall clock, everything included: the
  driver, dynamixel-sdk, the wait for the wire, and the emulator's own CPU time, which a
  real bus does not cost — so this is conservative);
* ``fraction_of_wire_limit``: achieved / limit (target ≥ 0.9);
* ``achieved_hz_without_emulator``: the same with the emulator's CPU time subtracted; it
  can read above the limit, because the emulator partly computes while the previous
  packet is still on the (modelled) wire;
* ``driver_cpu_us``: the driver's CPU time per cycle, measured with replies instant (wire
  time off), the emulator's time taken out; ``driver_cpu_fraction_of_wire``: that over the
  cycle's wire time (target ≤ 0.10 at 1 Mbps);
* ``table_hz``: the figure of the table in buses.md (4-byte reads, SYNC_READ), for scale.

Run: ``python benchmarks/dynamixel.py [--cycles 400] [--plain-sync-read]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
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
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo
from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial

READ_BYTES = 10  # Present Current 2 + Velocity 4 + Position 4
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


def _bus(n: int, baud: int, rdt_us: float, *, wire_time: bool, fast: bool) -> tuple[Any, Any]:
    model = model_by_name("XM430-W350")
    servos = [
        EmulatedServo(i + 1, model, baud_rate_bps=baud, return_delay_time_s=rdt_us * 1e-6)
        for i in range(n)
    ]
    chain = ServoChain(servos)
    serial = InProcessSerial(chain, baudrate=baud, wire_time=wire_time)
    emulator_s = [0.0]
    respond = chain.respond

    def timed_respond(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return respond(*args, **kwargs)
        finally:
            emulator_s[0] += time.perf_counter() - start

    chain.respond = timed_respond  # type: ignore[method-assign]
    config = BusConfig(
        name="bench",
        protocol="dynamixel",
        port="emulated://bench",
        baud_rate=baud,
        latency_timer_ms=1.0,
        fast_sync_read=fast,
    )
    slots = [
        SlotSpec(device_id=i + 1, mode="velocity", model=None, min_firmware=None, label=f"id {i}")
        for i in range(n)
    ]
    bus = DynamixelBus(config, slots, settings=HardwareConfig(watchdog_s=0.0), port=serial)
    bus.open()
    bus.activate(0.0)
    return bus, emulator_s


def _measure(bus: Any, emulator_s: list[float], n: int, cycles: int) -> tuple[float, float]:
    """(wall seconds per cycle, the same with the emulator's CPU time taken out)."""
    kind = np.full(n, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.linspace(-2.0, 2.0, n)
    for _ in range(20):  # warm-up
        bus.write(kind, goal, 0.0)
        bus.read(0.0)
    emulator_s[0] = 0.0
    wall0 = time.perf_counter()
    for _ in range(cycles):
        bus.write(kind, goal, 0.0)
        sample = bus.read(0.0)
        if not sample.ok.all():
            raise RuntimeError("a servo did not answer during the benchmark")
    wall = time.perf_counter() - wall0
    return wall / cycles, (wall - emulator_s[0]) / cycles


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=400)
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 12, 24])
    parser.add_argument("--plain-sync-read", action="store_true")
    args = parser.parse_args()
    fast = not args.plain_sync_read
    print(json.dumps({"machine": describe_machine()}))
    for n in args.sizes:
        for baud, rdt_us in CASES:
            bus, emulator_s = _bus(n, baud, rdt_us, wire_time=True, fast=fast)
            cycle_s, cycle_without_emulator_s = _measure(bus, emulator_s, n, args.cycles)
            used_fast = bus.uses_fast_sync_read
            bus.close()
            # CPU of the driver: the same cycle with replies instant (no wire to wait for).
            bus, emulator_s = _bus(n, baud, rdt_us, wire_time=False, fast=fast)
            _, instant_s = _measure(bus, emulator_s, n, args.cycles)
            bus.close()
            wire_s = wire_time_s(n, baud, rdt_us, fast=used_fast)
            print(
                json.dumps(
                    {
                        "servos": n,
                        "baud_rate": baud,
                        "return_delay_us": rdt_us,
                        "read": "fast_sync_read" if used_fast else "sync_read",
                        "wire_limit_hz": round(1.0 / wire_s, 1),
                        "achieved_hz": round(1.0 / cycle_s, 1),
                        "fraction_of_wire_limit": round(wire_s / cycle_s, 3),
                        "achieved_hz_without_emulator": round(1.0 / cycle_without_emulator_s, 1),
                        "driver_cpu_us": round(instant_s * 1e6, 1),
                        "driver_cpu_fraction_of_wire": round(instant_s / wire_s, 3),
                        "table_hz": TABLE_HZ.get((n, baud, rdt_us)),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
