"""Figures of the Modbus driver per control cycle: transactions, RTU wire time, CPU.

:func:`cycle_figures` is what ``benchmarks/buses.py`` calls. The drives are ZLAC8015D
dual-channel drivers (two axes per unit, the shipped map), so ``n_axes`` axes are
``ceil(n_axes / 2)`` units, each costing per cycle one WRITE MULTIPLE REGISTERS of both
targets and one READ HOLDING REGISTERS of 8 registers (fault codes, positions,
velocities), plus one supervision read (1 register) per cycle for the whole line.

RTU wire time (Modbus over Serial Line V1.02, 2.5.1): a character is 11 bits (start, 8
data, parity, stop — or 2 stop bits without parity); 8N1, which many drives including the
ZLAC8015D ship with, is 10 bits and is given too. Frames are separated by a silent
interval of 3.5 characters, fixed at 1.75 ms above 19200 baud; one gap after the request and
one after the reply. The drive's own turnaround is not included (not in its manual).
Frame sizes: read request 8 bytes, reply 5 + 2n; write-multiple request 9 + 2n, reply 8.
"""

from __future__ import annotations

import math
import time
from typing import Any, Final

import numpy as np

__all__ = ["cycle_figures", "rtu_transaction_s"]

_GAP_S: Final = 1.75e-3
_READ_REGISTERS: Final = 8
_TARGET_REGISTERS: Final = 2


def rtu_transaction_s(
    request_bytes: int, reply_bytes: int, *, baud_rate: int = 115_200, bits_per_char: int = 11
) -> float:
    """Line time of one RTU transaction: both frames and their 3.5-character gaps, in s."""
    char_s = bits_per_char / baud_rate
    gap_s = _GAP_S if baud_rate > 19_200 else 3.5 * char_s
    return (request_bytes + reply_bytes) * char_s + 2 * gap_s


def _wire_s(units: int, *, baud_rate: int, bits_per_char: int) -> float:
    write = rtu_transaction_s(
        9 + 2 * _TARGET_REGISTERS, 8, baud_rate=baud_rate, bits_per_char=bits_per_char
    )
    read = rtu_transaction_s(
        8, 5 + 2 * _READ_REGISTERS, baud_rate=baud_rate, bits_per_char=bits_per_char
    )
    supervise = rtu_transaction_s(8, 5 + 2, baud_rate=baud_rate, bits_per_char=bits_per_char)
    return units * (write + read) + supervise


def cycle_figures(n_axes: int, *, cycles: int = 200) -> dict[str, Any]:
    """Transactions, RTU wire time at 115200 baud and driver CPU per cycle for ``n_axes``.

    The CPU time is the calling thread's (``time.thread_time``) over ``cycles`` write +
    read cycles of the real driver against the emulated drives over loopback TCP; the
    emulator's server thread is not counted.

    Returns:
        ``n_axes``, ``units``, ``transactions_per_cycle``, ``wire_s_per_cycle`` (11-bit
        characters), ``wire_s_per_cycle_8n1``, ``max_rate_hz`` (1 / wire time),
        ``driver_cpu_s_per_cycle``, ``cpu_fraction_of_wire`` and ``wall_s_per_cycle``
        (loopback TCP, including the emulator).
    """
    from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
    from herdsman.controller.hal.types import MobilityLimits, RobotSpec
    from herdsman.controller.robot_models import DIFF_DRIVE
    from herdsman.drivers.bus import GoalKind
    from herdsman.drivers.hardware_plant import SlotSpec
    from herdsman.drivers.modbus.bus import ModbusBus
    from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus
    from herdsman.sim_backend.emulated_hardware import EmulatedDevice

    units = math.ceil(n_axes / 2)
    robot = RobotSpec(
        name="bench",
        robot_type="bench",
        model=DIFF_DRIVE,
        group="bench",
        backend="hardware",
        radius_m=0.3,
        limits=MobilityLimits(max_speed_m_s=1.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=1.0),
        wheel_radius_m=0.1,
        track_width_m=0.4,
        motor_time_constant_s=0.05,
    )
    config = BusConfig(name="bench", protocol="modbus_tcp", port="127.0.0.1:1", baud_rate=115_200)
    axes = [(1 + k // 2, k % 2) for k in range(n_axes)]
    devices = [
        EmulatedDevice(
            robot=robot,
            joint=f"axis{k}",
            device=DeviceConfig(bus="bench", id=unit, channel=axis, model="ZLAC8015D"),
        )
        for k, (unit, axis) in enumerate(axes)
    ]
    clock = [0.0]
    emulator = ModbusEmulatedBus(config, devices, clock=lambda: clock[0])
    slots = [
        SlotSpec(
            device_id=unit,
            mode="velocity",
            model="ZLAC8015D",
            min_firmware=None,
            label=f"unit {unit} axis {axis}",
            channel=axis,
        )
        for unit, axis in axes
    ]
    bus = ModbusBus(
        emulator.bus_config, slots, settings=HardwareConfig(watchdog_s=1.0), port=emulator.port
    )
    try:
        bus.open()
        bus.activate(0.0)
        kind = np.full(n_axes, GoalKind.VELOCITY, dtype=np.int8)
        goal = np.full(n_axes, 3.0)
        before = bus.transactions
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        for _ in range(cycles):
            bus.write(kind, goal, clock[0])
            clock[0] += 0.01
            emulator.advance(clock[0])
            bus.read(clock[0])
        cpu_s = (time.thread_time() - cpu0) / cycles
        wall_s = (time.perf_counter() - wall0) / cycles
        per_cycle = (bus.transactions - before) / cycles
    finally:
        bus.stop()
        bus.close()
        emulator.close()
    wire_s = _wire_s(units, baud_rate=115_200, bits_per_char=11)
    return {
        "n_axes": n_axes,
        "units": units,
        "transactions_per_cycle": per_cycle,
        "wire_s_per_cycle": wire_s,
        "wire_s_per_cycle_8n1": _wire_s(units, baud_rate=115_200, bits_per_char=10),
        "max_rate_hz": 1.0 / wire_s,
        "driver_cpu_s_per_cycle": cpu_s,
        "cpu_fraction_of_wire": cpu_s / wire_s,
        "wall_s_per_cycle": wall_s,
    }
