"""How close the emulators' wire time (``herdsman emulate --wire-time``) comes to the arithmetic.

With wire time, every emulated bus answers after the time its bytes take on the real wire.
This benchmark measures, per family, what a client actually waits against what the protocol
arithmetic says it must wait, and the same measurement without wire time in the same run
(the emulator's own overhead):

* ``transaction`` lines — one request and its reply, through an independent client (the
  served Dynamixel chain and Modbus line in a child process, as ``herdsman emulate`` runs):
  Dynamixel PING through ``dynamixel_sdk`` on a served chain (10 + 14 bytes at 10 bits a byte,
  plus Return Delay Time, e-manual Protocol 2.0); CANopen SDO upload of 0x1000 through the
  ``canopen`` package (two 8-byte frames); ODrive Get_Encoder_Estimates as a remote frame
  through raw python-can (a 0-byte and an 8-byte frame); Modbus RTU read of 8 holding
  registers through pymodbus (8 + 21 bytes of 11 bits, two 3.5-character gaps). CAN frame
  times use worst-case bit stuffing.
* ``cycle`` lines — the project's CANopen and ODrive drivers running write + read back to
  back as fast as they can against a wire-timed emulator on the wall clock: the achieved
  cycle against the time the emulator counted its frames on the wire.

Every line has ``measured_s`` (median), ``arithmetic_s`` (or ``wire_busy_s`` for cycles),
``measured_to_arithmetic`` (1.0 is exact, above 1 the emulator is slower than the wire),
``baseline_s`` (the same without wire time) and ``excess_over_baseline_s`` = measured −
arithmetic − baseline (what pacing adds beyond the emulator's own work).

Run: ``python benchmarks/wire_time.py [--repeats 200] [--cycles 300]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bus_canopen
import bus_odrive
from machine import describe_machine, rounded

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.drivers.bus import GoalKind
from herdsman.sim_backend.devices.can_wire import frame_time_s


def _median_s(call: Callable[[], object], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def _line(
    family: str, kind: str, measured_s: float, arithmetic_s: float, baseline_s: float, **extra: Any
) -> dict[str, Any]:
    return {
        "family": family,
        "kind": kind,
        **extra,
        "measured_s": measured_s,
        "arithmetic_s": arithmetic_s,
        "measured_to_arithmetic": measured_s / arithmetic_s,
        "baseline_s": baseline_s,
        "excess_over_baseline_s": measured_s - arithmetic_s - baseline_s,
    }


# --- transactions ----------------------------------------------------------------------------


def _serve_chain(baud: int, wire_time: bool, address: Any, stop: Any) -> None:
    from herdsman.sim_backend.devices.dynamixel import ServoChain
    from herdsman.sim_backend.devices.dynamixel.servers import TcpServer

    chain = ServoChain.of_model([1], "XL430-W250", baud_rate_bps=baud)
    server = TcpServer(chain, wire_time=wire_time, baud_rate=baud)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    address.send(server.url)
    stop.wait()
    server.stop()
    thread.join(timeout=5.0)
    server.close()


def _serve_modbus_line(baud: int, wire_time: bool, address: Any, stop: Any) -> None:
    from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus

    bus = BusConfig(name="b", protocol="modbus_rtu", port="/dev/null", baud_rate=baud)
    devices = [
        SimpleNamespace(
            device=SimpleNamespace(id=1, model="ZLAC8015D", channel=axis),
            robot=SimpleNamespace(motor_time_constant_s=0.05),
        )
        for axis in (0, 1)
    ]
    line = ModbusEmulatedBus(bus, devices, clock=time.monotonic, wire_time=wire_time)
    line.serve()
    address.send(line.bus_config.port)
    stop.wait()
    line.close()


@contextlib.contextmanager
def _served_elsewhere(serve: Callable[..., None], *args: Any) -> Iterator[str]:
    """Serve in a child process, as ``herdsman emulate`` does; yield where it listens.

    In one process the client's polling and the server's thread would share the GIL, and
    the server would take a request up to a switch interval (5 ms) late.
    """
    context = multiprocessing.get_context("fork")
    receive, send = context.Pipe(duplex=False)
    stop = context.Event()
    child = context.Process(target=serve, args=(*args, send, stop), daemon=True)
    child.start()
    try:
        if not receive.poll(30.0):
            raise RuntimeError("the emulator process did not start")
        yield str(receive.recv())
    finally:
        stop.set()
        child.join(timeout=10.0)
        if child.is_alive():
            child.kill()


@contextlib.contextmanager
def _dynamixel_port(wire_time: bool, baud: int) -> Iterator[Any]:
    from herdsman.drivers.dynamixel.port import SerialPortHandler

    with _served_elsewhere(_serve_chain, baud, wire_time) as url:
        port = SerialPortHandler(url)
        port.baudrate = baud
        try:
            if not port.openPort():
                raise RuntimeError("could not open the served chain")
            yield port
        finally:
            port.closePort()


def dynamixel_ping(repeats: int, baud: int = 1_000_000) -> dict[str, Any]:
    """PING of one XL430 (Return Delay Time at its initial 500 µs) through dynamixel_sdk."""
    import dynamixel_sdk as sdk

    packet = sdk.PacketHandler(2.0)
    medians = {}
    for wire_time in (False, True):
        with _dynamixel_port(wire_time, baud) as port:

            def ping(port: Any = port) -> None:
                if packet.ping(port, 1)[1] != sdk.COMM_SUCCESS:
                    raise RuntimeError("ping failed")

            medians[wire_time] = _median_s(ping, repeats)
    arithmetic_s = 10 * (10 + 14) / baud + 500e-6
    return _line(
        "dynamixel",
        "transaction",
        medians[True],
        arithmetic_s,
        medians[False],
        request="PING",
        rate=baud,
    )


def _canopen_devices(n: int) -> list[Any]:
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    return [
        SimpleNamespace(robot=robot, device=DeviceConfig(bus="b", id=k)) for k in range(1, n + 1)
    ]


def canopen_sdo(repeats: int, bit_rate: int = 1_000_000) -> dict[str, Any]:
    """Expedited SDO upload of 0x1000 through canopen's RemoteNode."""
    import canopen

    from herdsman.drivers.canopen.eds import resolve_eds
    from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

    medians = {}
    for wire_time in (False, True):
        bus = BusConfig(
            name="b", protocol="canopen", port="b", interface="virtual", baud_rate=bit_rate
        )
        devices = _canopen_devices(1)
        emulator = CanOpenEmulatedBus(bus, devices, clock=lambda: 0.0, wire_time=wire_time)
        network = canopen.Network()
        network.connect(interface="virtual", channel=emulator.bus_config.port)
        try:
            node = canopen.RemoteNode(1, str(resolve_eds(devices[0].device.model)))
            network.add_node(node)
            medians[wire_time] = _median_s(lambda node=node: node.sdo.upload(0x1000, 0), repeats)
        finally:
            network.disconnect()
            emulator.close()
    arithmetic_s = 2 * frame_time_s(8, bit_rate)
    return _line(
        "canopen",
        "transaction",
        medians[True],
        arithmetic_s,
        medians[False],
        request="SDO upload 0x1000",
        rate=bit_rate,
    )


def odrive_rtr(repeats: int, bit_rate: int = 1_000_000) -> dict[str, Any]:
    """Get_Encoder_Estimates (0x009) as a remote frame, answered with 8 bytes."""
    import can

    from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus

    medians = {}
    for wire_time in (False, True):
        bus = BusConfig(
            name="b", protocol="odrive_can", port="b", interface="virtual", baud_rate=bit_rate
        )
        # The axes' cyclic frames are off, so the only traffic is the request and its reply.
        emulator = ODriveEmulatedBus(
            bus,
            _canopen_devices(1),
            clock=lambda: 0.0,
            wire_time=wire_time,
            heartbeat_period_s=0.0,
            encoder_period_s=0.0,
        )
        port = emulator.port
        request = can.Message(
            arbitration_id=(1 << 5) | 0x009, is_remote_frame=True, dlc=8, is_extended_id=False
        )
        try:
            while port.recv(timeout=0.05) is not None:
                pass  # the boot frames

            def round_trip(port: Any = port, request: Any = request) -> None:
                port.send(request)
                while True:
                    reply = port.recv(timeout=1.0)
                    if reply is None:
                        raise RuntimeError("no encoder estimate")
                    if reply.arbitration_id == request.arbitration_id and not reply.is_remote_frame:
                        return

            medians[wire_time] = _median_s(round_trip, repeats)
        finally:
            emulator.close()
    arithmetic_s = frame_time_s(0, bit_rate) + frame_time_s(8, bit_rate)
    return _line(
        "odrive_can",
        "transaction",
        medians[True],
        arithmetic_s,
        medians[False],
        request="Get_Encoder_Estimates RTR",
        rate=bit_rate,
    )


def modbus_rtu_read(repeats: int, baud: int = 115_200) -> dict[str, Any]:
    """Read Holding Registers (0x03): a ZLAC8015D's 8 from faults to velocities, by pymodbus."""
    from pymodbus.client import ModbusSerialClient

    from herdsman.sim_backend.devices.modbus.emulated import rtu_wire_time_s

    medians = {}
    for wire_time in (False, True):
        with _served_elsewhere(_serve_modbus_line, baud, wire_time) as path:
            client = ModbusSerialClient(port=path, baudrate=baud, timeout=1.0, retries=0)
            try:
                if not client.connect():
                    raise RuntimeError("pymodbus could not open the emulated line")

                def read(client: Any = client) -> None:
                    if client.read_holding_registers(0x20A5, count=8, device_id=1).isError():
                        raise RuntimeError("read refused")

                medians[wire_time] = _median_s(read, repeats)
            finally:
                client.close()
    arithmetic_s = rtu_wire_time_s(8, 5 + 2 * 8, baud)
    return _line(
        "modbus_rtu",
        "transaction",
        medians[True],
        arithmetic_s,
        medians[False],
        request="read 8 holding registers",
        rate=baud,
    )


# --- driver cycles ---------------------------------------------------------------------------


def driver_cycle(family: str, n_axes: int, cycles: int) -> dict[str, Any]:
    """The driver's write + read back to back on the wall clock against wire-timed axes."""
    pair = {"canopen": bus_canopen, "odrive_can": bus_odrive}[family].driver_and_emulator
    kind = np.full(n_axes, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.full(n_axes, 3.0)
    walls: dict[bool, float] = {}
    busy_s = frames = 0.0
    for wire_time in (False, True):
        with pair(n_axes, wire_time=wire_time) as (driver, emulator, clock_s):
            start = time.perf_counter()
            offset = clock_s[0] - start
            busy0 = emulator.wire.busy_s if wire_time else 0.0
            frames0 = emulator.wire.frames if wire_time else 0
            samples = []
            for _ in range(cycles):
                cycle_start = time.perf_counter()
                now_s = cycle_start + offset
                driver.write(kind, goal, now_s)
                clock_s[0] = now_s
                emulator.advance(now_s)
                driver.read(now_s)
                samples.append(time.perf_counter() - cycle_start)
            walls[wire_time] = statistics.median(samples)
            if wire_time:
                busy_s = (emulator.wire.busy_s - busy0) / cycles
                frames = (emulator.wire.frames - frames0) / cycles
    row = _line(
        family, "cycle", walls[True], busy_s, walls[False], axes=n_axes, frames_per_cycle=frames
    )
    row["wire_busy_s"] = row.pop("arithmetic_s")
    return row


def main() -> None:
    """Print the machine, then one JSON line per transaction and per driver cycle."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--axes", type=int, nargs="+", default=[6, 12])
    args = parser.parse_args()
    print(json.dumps({"machine": describe_machine()}), flush=True)
    rows: list[Callable[[], dict[str, Any]]] = [
        lambda: dynamixel_ping(args.repeats),
        lambda: dynamixel_ping(args.repeats, baud=57_600),
        lambda: canopen_sdo(args.repeats),
        lambda: canopen_sdo(args.repeats, bit_rate=125_000),
        lambda: odrive_rtr(args.repeats),
        lambda: odrive_rtr(args.repeats, bit_rate=250_000),
        lambda: modbus_rtu_read(max(20, args.repeats // 5)),
    ]
    for n in args.axes:
        rows.append(lambda n=n: driver_cycle("canopen", n, args.cycles))
        rows.append(lambda n=n: driver_cycle("odrive_can", n, args.cycles))
    for row in rows:
        print(json.dumps({k: rounded(v) for k, v in row().items()}), flush=True)


if __name__ == "__main__":
    main()
