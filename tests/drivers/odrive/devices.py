"""The ODrive driver on axes of either kind: the project's emulator or the independent double.

:func:`odrive_rig` opens an :class:`~herdsman.drivers.odrive.bus.ODriveCanBus` of two
velocity axes (nodes 1 and 2) on :class:`~herdsman.sim_backend.devices.odrive.emulated.
ODriveEmulatedBus` (``kind="emulator"``) or :class:`tests.doubles.odrive.axis.
ODriveDoubleBus` (``kind="double"``), on an emulated clock, behind :class:`AxisView`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind, SlotSpec
from herdsman.drivers.odrive.bus import ODriveCanBus
from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedDevice
from tests.contract.specs import diff_drive_robot, spec_of
from tests.doubles.odrive.axis import ODriveDoubleBus

KINDS = ("emulator", "double")
NODES = (1, 2)
PERIOD_S = 0.01


@dataclasses.dataclass
class OdriveRig:
    """An open ODrive bus, its axes and the clock."""

    kind: str
    bus: ODriveCanBus
    devices: Any
    clock: list[float]

    @property
    def now_s(self) -> float:
        """The axes' and the bus's time, s."""
        return self.clock[0]

    def silence(self, node: int, silent: bool = True) -> None:
        """The axis sends and hears nothing."""
        if self.kind == "emulator":
            self.devices.silence(node, silent)
        else:
            self.devices.axes[node].silent = silent

    def reboot(self, node: int) -> None:
        """The axis reboots."""
        if self.kind == "emulator":
            self.devices.reboot(node)
        else:
            self.devices.axes[node].reboot()

    def velocity_rad_s(self, node: int) -> float:
        """The axis's shaft speed, rad/s."""
        if self.kind == "emulator":
            return float(self.devices.axis(node).shaft_velocity_rad_s)
        return float(self.devices.axes[node].velocity_turns_s * 2.0 * math.pi)

    def closed_loop(self, node: int) -> bool:
        """Whether the axis is in CLOSED_LOOP_CONTROL."""
        axes = self.devices.axes
        return int(axes[node].state) == 8

    def stall(self, seconds: float) -> None:
        """Time passes, nothing is sent."""
        self.clock[0] += seconds
        self.devices.advance(self.clock[0])

    def cycle(self, wheel_rad_s: float) -> np.ndarray:
        """One write, advance, read at :data:`PERIOD_S`; the readings' ``ok``."""
        kind = np.full(len(NODES), GoalKind.VELOCITY, dtype=np.int8)
        self.bus.write(kind, np.full(len(NODES), wheel_rad_s), self.now_s)
        self.stall(PERIOD_S)
        return self.bus.read(self.now_s).ok

    def run(self, seconds: float, wheel_rad_s: float) -> None:
        """Cycles for ``seconds``."""
        for _ in range(round(seconds / PERIOD_S)):
            self.cycle(wheel_rad_s)


@contextlib.contextmanager
def odrive_rig(
    kind: str,
    *,
    watchdog_s: float = 0.0,
    firmware: tuple[int, int, int] = (0, 6, 11),
    open_bus: bool = True,
) -> Iterator[OdriveRig]:
    """The bus on axes of ``kind`` (opened unless ``open_bus`` is false); all closed after."""
    config = BusConfig(
        name="can",
        protocol="odrive_can",  # type: ignore[arg-type]
        port="x",
        interface="virtual",
        heartbeat_timeout_s=0.1,
        heartbeat_period_s=0.025,
        timeout_s=0.05,
    )
    clock = [0.0]
    with contextlib.ExitStack() as stack:
        if kind == "emulator":
            robot = spec_of([diff_drive_robot("r")]).robots[0]
            devices = [
                EmulatedDevice(
                    robot=robot,
                    joint=f"j{node}",
                    device=DeviceConfig(bus="can", id=node, mode="velocity"),
                )
                for node in NODES
            ]
            emulated = ODriveEmulatedBus(
                config, devices, clock=lambda: clock[0], heartbeat_period_s=0.025
            )
            stack.callback(emulated.close)
            for node in NODES:
                emulated.configure_watchdog(node, watchdog_s)
            handle: Any = emulated
            port = emulated.port
        else:
            double = ODriveDoubleBus(
                NODES, clock=lambda: clock[0], firmware=firmware, watchdog_timeout_s=watchdog_s
            )
            stack.callback(double.close)
            handle, port = double, double.port
        slots = [
            SlotSpec(
                device_id=node, mode="velocity", model=None, min_firmware=None, label=f"axis {node}"
            )
            for node in NODES
        ]
        bus = ODriveCanBus(config, slots, settings=HardwareConfig(), port=port)
        stack.callback(bus.close)
        rig = OdriveRig(kind=kind, bus=bus, devices=handle, clock=clock)
        if open_bus:
            bus.open()
            bus.activate(0.0)
        yield rig
