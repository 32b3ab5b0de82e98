"""The hardware plant on ZLAC8015D drives of either kind: the project's emulator or the double.

:func:`modbus_rig` builds the same team (robot k on unit k + 1, left wheel axis 0, right
wheel axis 1 mirrored) against :class:`~herdsman.sim_backend.devices.modbus.emulated.
ModbusEmulatedBus` (``kind="emulator"``) or :class:`tests.doubles.modbus.zlac8015d.
ZlacDoubleLine` (``kind="double"``), each behind a small :class:`DriveView` so one test runs
against both. Time is emulated (``wall=False``: advancing jumps and integrates the drives)
or the wall clock (``wall=True``: advancing sleeps, as on real hardware).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any, Protocol

from herdsman.config.hardware import BusConfig, HardwareConfig
from herdsman.controller.hal.plant import PlantSetup
from herdsman.drivers.bus import WallTimeSource
from herdsman.drivers.hardware_plant import HardwarePlant
from herdsman.drivers.options import HardwareOptions
from herdsman.sim_backend.devices.modbus.drive import EmulatedDrive
from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedDevice
from tests.contract.specs import diff_drive_robot, grid_setup, spec_of
from tests.doubles.modbus.zlac8015d import CONTROL, TARGET, DriveDouble, ZlacDoubleLine
from tests.drivers.modbus.rig import layout

KINDS = ("emulator", "double")


class DriveView(Protocol):
    """What a test reads from and injects into one drive, whatever its kind."""

    @property
    def enabled(self) -> bool:
        """The drive is enabled (its motors follow their targets)."""
        ...

    def speed_rad_s(self, axis: int) -> float:
        """Actual motor speed, rad/s."""
        ...

    @property
    def watchdog_trips(self) -> int:
        """Times its communication-offline watchdog stopped it."""
        ...

    def refuse_target_writes(self, code: int) -> None:
        """Answer every write of a target with exception ``code``."""
        ...

    def refuse_every_write(self, code: int) -> None:
        """Answer every write of a target or the control word with exception ``code``."""
        ...

    def set_silent(self, silent: bool) -> None:
        """Answer nothing (a cut wire)."""
        ...

    def set_delay(self, delay_s: float) -> None:
        """Answer every request ``delay_s`` late (wall clock)."""
        ...

    def restart(self) -> None:
        """A power dip: registers back to their power-on values."""
        ...


@dataclasses.dataclass
class _EmulatorView:
    drive: EmulatedDrive

    @property
    def enabled(self) -> bool:
        return self.drive.enabled

    def speed_rad_s(self, axis: int) -> float:
        return self.drive.motors[axis].velocity_rad_s

    @property
    def watchdog_trips(self) -> int:
        return self.drive.watchdog_trips

    def refuse_target_writes(self, code: int) -> None:
        self.drive.injection.register_exceptions.update(dict.fromkeys(TARGET, code))

    def refuse_every_write(self, code: int) -> None:
        self.drive.injection.register_exceptions.update(dict.fromkeys((*TARGET, CONTROL), code))

    def set_silent(self, silent: bool) -> None:
        self.drive.injection.silent = silent

    def set_delay(self, delay_s: float) -> None:
        self.drive.injection.delay_s = delay_s

    def restart(self) -> None:
        self.drive.restart()


@dataclasses.dataclass
class _DoubleView:
    drive: DriveDouble

    @property
    def enabled(self) -> bool:
        return self.drive.enabled

    def speed_rad_s(self, axis: int) -> float:
        return self.drive.speed_rad_s(axis)

    @property
    def watchdog_trips(self) -> int:
        return self.drive.watchdog_trips

    def refuse_target_writes(self, code: int) -> None:
        self.drive.refuse_writes.update(dict.fromkeys(TARGET, code))

    def refuse_every_write(self, code: int) -> None:
        self.drive.refuse_writes.update(dict.fromkeys((*TARGET, CONTROL), code))

    def set_silent(self, silent: bool) -> None:
        self.drive.silent = silent

    def set_delay(self, delay_s: float) -> None:
        self.drive.delay_s = delay_s

    def restart(self) -> None:
        self.drive.restart()


class RigTime:
    """The plant's time source: emulated (jumps) or wall clock; advancing runs the drives."""

    def __init__(self, *, wall: bool) -> None:
        self._wall = WallTimeSource() if wall else None
        self._t = 0.0
        self.devices: Any = None

    def now_s(self) -> float:
        """Plant time, s."""
        return self._wall.now_s() if self._wall is not None else self._t

    def advance(self, until_s: float) -> None:
        """Wait (wall) or jump (emulated) to ``until_s``; the drives run up to it."""
        if self._wall is not None:
            self._wall.advance(until_s)
        else:
            self._t = max(self._t, until_s)
        if self.devices is not None:
            self.devices.advance(self.now_s())


@dataclasses.dataclass
class ModbusRig:
    """A plant of ``n`` diff-drive robots on one Modbus TCP line, and its drives."""

    kind: str
    plant: HardwarePlant
    time: RigTime
    views: dict[int, DriveView]

    def drive(self, unit: int) -> DriveView:
        """The drive with that unit id."""
        return self.views[unit]

    def stall(self, seconds: float) -> None:
        """Time passes and nothing is sent (the loop is stuck between two calls)."""
        self.time.advance(self.time.now_s() + seconds)


@contextlib.contextmanager
def modbus_rig(
    kind: str,
    n: int = 2,
    *,
    wall: bool = False,
    settings: HardwareConfig | None = None,
    **bus: Any,
) -> Iterator[ModbusRig]:
    """The plant (not configured) on drives of ``kind``; everything is closed afterwards."""
    spec = spec_of([diff_drive_robot(f"agv-{k}") for k in range(n)])
    base = layout(spec, settings=settings or HardwareConfig(), **bus)
    time = RigTime(wall=wall)
    units = list(range(1, n + 1))
    with contextlib.ExitStack() as stack:
        ports: dict[str, Any] = {}
        views: dict[int, DriveView]
        if kind == "double":
            line = stack.enter_context(ZlacDoubleLine(units, clock=time.now_s))
            config: BusConfig = base.buses[0].model_copy(update={"port": line.host_port})
            views = {uid: _DoubleView(line.drives[uid]) for uid in units}
            time.devices = line
        else:
            devices = [
                EmulatedDevice(robot=spec.robots[k], joint=joint, device=device)
                for k in range(n)
                for joint, device in base.devices[spec.robots[k].name].items()
            ]
            emulator = ModbusEmulatedBus(base.buses[0], devices, clock=time.now_s)
            stack.callback(emulator.close)
            config = emulator.bus_config
            ports = {"line": emulator.port}
            views = {uid: _EmulatorView(emulator.drive(uid)) for uid in units}
            time.devices = emulator
        driven = dataclasses.replace(base, buses=(config,))
        setup = grid_setup(spec, spacing_m=3.0, seed=0)
        plant = HardwarePlant(
            spec,
            PlantSetup(
                initial_position_world_m=setup.initial_position_world_m,
                initial_yaw_rad=setup.initial_yaw_rad,
                options=HardwareOptions(layout=driven, ports=ports, time_source=time),
            ),
        )
        stack.callback(plant.shutdown)
        yield ModbusRig(kind=kind, plant=plant, time=time, views=views)


def rpm_step_rad_s(speed_rad_s: float) -> float:
    """The speed a target register with 1 rpm steps carries for ``speed_rad_s``."""
    return round(speed_rad_s * 60.0 / (2.0 * math.pi)) * 2.0 * math.pi / 60.0
