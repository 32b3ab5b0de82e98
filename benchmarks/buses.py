"""Frames (or transactions) per control cycle, the bus time they take, and the drivers' CPU.

For 6, 12 and 24 axes per bus, one JSON line per family:

* ``canopen``: CiA 402 drives at 1 Mbit/s — SYNC + one RPDO + two TPDOs per axis per cycle
  (+ heartbeats at their rate); bits per frame from buses.md (111 nominal, 135 stuffed);
* ``odrive_can``: ODrive axes at 1 Mbit/s — one setpoint and one cyclic estimate per axis
  (+ heartbeats);
* ``modbus_rtu``: ZLAC8015D dual-axis drives on one RS-485 line at 115200 baud — one write of
  both targets and one block read per drive (+ one supervision read per cycle), against the
  RTU wire limit (11-bit characters and 3.5-character gaps);

each with ``driver_cpu_per_cycle_s`` measured against that family's emulator in this
process (the emulator's own handling taken out) and ``cpu_to_bus_time``, the target being
≤ 0.10: the drivers must never be the bottleneck. The CAN families also give the same
against a replaying python-can bus (no emulator, no virtual interface) and the same run's
transport floor (python-can alone moving the same frames), see ``bus_replay``. Every line
carries ``machine`` (CPU model and vector features, cores, versions).

Run: ``python benchmarks/buses.py [--axes 6 12 24] [--cycles 200]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bus_canopen
import bus_modbus
import bus_odrive
from machine import describe_machine, rounded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--axes", type=int, nargs="+", default=[6, 12, 24])
    parser.add_argument("--cycles", type=int, default=200)
    args = parser.parse_args()
    machine = describe_machine()
    for n in args.axes:
        for family, figures in (
            ("canopen", lambda n=n: bus_canopen.cycle_figures(n, cycles=args.cycles)),
            ("odrive_can", lambda n=n: bus_odrive.cycle_figures(n, cycles=args.cycles)),
            ("modbus_rtu", lambda n=n: bus_modbus.cycle_figures(n, cycles=args.cycles)),
        ):
            row = {"family": family, "axes": n, **figures()}
            rounded_row = {k: rounded(v) for k, v in row.items()}
            print(json.dumps({**rounded_row, "machine": machine}), flush=True)


if __name__ == "__main__":
    main()
