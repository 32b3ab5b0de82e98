"""A hardware plant of diff-drive robots on emulated ZLAC8015D drives (one drive per robot).

``drive`` (read, write, advance for a while) is the HIL tests' own, re-exported here.
"""

from __future__ import annotations

from typing import Any

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig, HardwareLayout
from herdsman.controller.hal import PlantSpec, create_plant
from herdsman.controller.hal.types import JointCommands
from herdsman.sim_backend.devices.modbus.drive import EmulatedDrive
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.contract.specs import diff_drive_robot, grid_setup, spec_of
from tests.drivers.hil import drive
from tests.drivers.hil import forward as hil_forward

WHEEL_RAD_S = 5.0


def layout(
    spec: PlantSpec,
    *,
    protocol: str = "modbus_tcp",
    settings: HardwareConfig | None = None,
    **bus: Any,
) -> HardwareLayout:
    """Robot k on unit k + 1: left wheel axis 0, right wheel axis 1 (mirrored)."""
    devices: dict[str, dict[str, DeviceConfig]] = {}
    for k, robot in enumerate(spec.robots):
        devices[robot.name] = {
            "wheel_left": DeviceConfig(bus="line", id=k + 1, model="ZLAC8015D", channel=0),
            "wheel_right": DeviceConfig(
                bus="line", id=k + 1, model="ZLAC8015D", channel=1, direction=-1
            ),
        }
    port = "/dev/ttyUSB0" if protocol == "modbus_rtu" else "192.0.2.1:502"
    return HardwareLayout(
        buses=(
            BusConfig(
                name="line",
                protocol=protocol,
                port=port,
                baud_rate=115200,
                **bus,  # type: ignore[arg-type]
            ),
        ),
        devices=devices,
        pose_sources={robot.name: "odometry" for robot in spec.robots},
        settings=settings or HardwareConfig(),
    )


def make_plant(n: int = 3, **kwargs: Any) -> EmulatedHardwarePlant:
    """An unconfigured emulated plant of ``n`` diff-drive robots on one Modbus bus."""
    spec = spec_of([diff_drive_robot(f"agv-{k}") for k in range(n)])
    setup = grid_setup(spec, spacing_m=3.0, seed=0, options={"layout": layout(spec, **kwargs)})
    plant = create_plant("emulated", spec, setup)
    assert isinstance(plant, EmulatedHardwarePlant)
    return plant


def drive_of(plant: EmulatedHardwarePlant, unit: int) -> EmulatedDrive:
    """The emulated drive with that unit id."""
    return plant.emulated_buses["line"].drive(unit)  # type: ignore[attr-defined, no-any-return]


def forward(plant: EmulatedHardwarePlant, wheel_rad_s: float = WHEEL_RAD_S) -> JointCommands:
    """Every wheel forward at ``wheel_rad_s``."""
    return hil_forward(plant, wheel_rad_s)


__all__ = ["WHEEL_RAD_S", "drive", "drive_of", "forward", "layout", "make_plant"]
