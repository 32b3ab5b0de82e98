"""Backend cases of the Plant contract suite (the public plant checker runs over each).

The contract tests take the ``plant_case`` fixture and run once per entry of
:data:`BACKEND_CASES`, each case handed to the checker as a
:class:`~herdsman.controller.hal.checker.PlantUnderTest`. Adding a backend means appending
one :class:`BackendCase`: how to build its plant for a seed, how one of its robots fails,
and the tolerances its physics allows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig, HardwareLayout
from herdsman.controller.hal import FaultInjection, Plant, PlantSetup, PlantSpec, create_plant
from herdsman.controller.hal.checker import CheckTolerances, PlantUnderTest
from herdsman.controller.robot_models import DIFF_DRIVE
from tests.contract.specs import diff_drive_robot, grid_setup, mixed_spec, spec_of

__all__ = ["BACKEND_CASES", "BackendCase", "Tolerances"]


Tolerances = CheckTolerances


@dataclass(frozen=True, kw_only=True)
class BackendCase:
    """One backend as the contract suite sees it.

    Attributes:
        name: Test id.
        backend: Registry name passed to :func:`herdsman.controller.hal.create_plant`.
        make_spec: Builds the group the suite drives (must contain diff-drive robots).
        make_setup: Builds the setup for a spec, a seed and backend options.
        break_robot: Makes one robot fail the way this backend's robots fail.
        tolerances: What the backend's physics allows.
        noise_options: Options that make runs depend on the seed, or ``None`` if the
            backend has no randomness (the different-seed test is then skipped).
        control_period_s: Period of the control loop the suite emulates.
    """

    name: str
    backend: str
    make_spec: Callable[[], PlantSpec]
    make_setup: Callable[[PlantSpec, int, Mapping[str, Any]], PlantSetup]
    break_robot: Callable[[Plant, int], None]
    tolerances: Tolerances = field(default_factory=Tolerances)
    noise_options: Mapping[str, Any] | None = None
    control_period_s: float = 0.01

    def build(self, *, seed: int = 0, options: Mapping[str, Any] | None = None) -> Plant:
        """A new, unconfigured plant of this backend."""
        spec = self.make_spec()
        return create_plant(self.backend, spec, self.make_setup(spec, seed, options or {}))

    def subject(self) -> PlantUnderTest:
        """This case as the public plant checker takes it."""

        def make_plant(*, seed: int = 0, noisy: bool = False) -> Plant:
            return self.build(seed=seed, options=self.noise_options if noisy else None)

        spec = self.make_spec()
        setup = self.make_setup(spec, 0, {})
        return PlantUnderTest(
            make_plant=make_plant,
            initial_position_world_m=setup.initial_position_world_m,
            initial_yaw_rad=setup.initial_yaw_rad,
            break_robot=self.break_robot,
            has_noise=self.noise_options is not None,
            tolerances=self.tolerances,
            control_period_s=self.control_period_s,
        )


def _sim_setup(spec: PlantSpec, seed: int, options: Mapping[str, Any]) -> PlantSetup:
    return grid_setup(spec, spacing_m=3.0, seed=seed, options=options)


def _sim_break_robot(plant: Plant, robot_index: int) -> None:
    assert isinstance(plant, FaultInjection)
    plant.inject_fault(robot_index, "motor driver overheated")


BACKEND_CASES: list[BackendCase] = [
    BackendCase(
        name="sim-mixed",
        backend="sim",
        make_spec=lambda: mixed_spec(3, 2),
        make_setup=_sim_setup,
        break_robot=_sim_break_robot,
        noise_options={"velocity_noise_std_m_s": 0.02},
    ),
]


# ---- MuJoCo (articulated plant) ----------------------------------------------------------
#
# Differential-drive robots built from rigid bodies: wheels rolling on the ground through
# soft contacts, a velocity servo per wheel following the motor lag. Tolerances (honest
# for rigid-body physics with MuJoCo's soft contacts):
#   position_m 1e-3: the robots stand on the ground points they are given and sink into it
#     as the soft contacts settle under their weight (measured 1.7e-4 m over 1 s);
#   speed_fraction 0.05, heading_rad 0.02, settle_s 2.0, yaw_rad 1e-9: as for the reduced-
#     order plant; rolling without slip at steady speed matches the wheel speed to 0.1 %
#     and elliptic friction cones keep a straight run straight in every direction. (Under
#     hard acceleration while turning the wheels do slip, which the reduced-order plant
#     cannot show; no contract test measures that.)
# Noise: a seeded horizontal disturbance force on every chassis.


def _mujoco_spec() -> PlantSpec:
    return spec_of([diff_drive_robot(f"dd-{k}", backend="mujoco") for k in range(4)])


def _mujoco_setup(spec: PlantSpec, seed: int, options: Mapping[str, Any]) -> PlantSetup:
    # Robots stand on the ground (z = 0): the articulated plant's start positions are
    # ground points, and a diff drive's root frame is its footprint frame.
    return grid_setup(spec, spacing_m=3.0, seed=seed, options=options, z_m=0.0)


BACKEND_CASES.append(
    BackendCase(
        name="mujoco-diff-drive",
        backend="mujoco",
        make_spec=_mujoco_spec,
        make_setup=_mujoco_setup,
        break_robot=_sim_break_robot,
        tolerances=Tolerances(position_m=1e-3),
        noise_options={"disturbance_force_std_n": 2.0},
    )
)


# The same group split into two MuJoCo models stepped side by side (the robots stand 3 m
# apart, so each model holds two of them): the contract holds whatever the split.


def _mujoco_split_setup(spec: PlantSpec, seed: int, options: Mapping[str, Any]) -> PlantSetup:
    return _mujoco_setup(spec, seed, {"parallel_models": 2, **options})


BACKEND_CASES.append(
    BackendCase(
        name="mujoco-diff-drive-split",
        backend="mujoco",
        make_spec=_mujoco_spec,
        make_setup=_mujoco_split_setup,
        break_robot=_sim_break_robot,
        tolerances=Tolerances(position_m=1e-3),
        noise_options={"disturbance_force_std_n": 2.0},
    )
)


def _emulated_hardware_case(
    name: str, layout_of: Callable[[PlantSpec], HardwareLayout]
) -> BackendCase:
    """The contract case of the hardware plant over one family of emulated devices.

    A robot breaks as real ones do: the device of its first joint develops its family's
    hardware fault (a servo overheats, a drive sends an EMCY, …), and the driver finds out
    through the wire.
    """

    def setup(spec: PlantSpec, seed: int, options: Mapping[str, Any]) -> PlantSetup:
        return grid_setup(
            spec, spacing_m=3.0, seed=seed, options={"layout": layout_of(spec), **options}
        )

    def break_robot(plant: Plant, robot_index: int) -> None:
        robot = plant.spec.robots[robot_index]
        first = next(j for j in plant.spec.joints if j.robot_index == robot_index)
        device = layout_of(plant.spec).devices[robot.name][first.name]
        plant.emulated_buses[device.bus].hardware_fault(device.id)  # type: ignore[attr-defined]

    return BackendCase(
        name=name,
        backend="emulated",
        make_spec=lambda: mixed_spec(3, 2),
        make_setup=setup,
        break_robot=break_robot,
        tolerances=Tolerances(speed_fraction=0.05),
    )


# ---- Hardware plant over emulated Dynamixel servos ---------------------------------------
#
# The real hardware plant and Dynamixel driver (dynamixel-sdk underneath) talk Protocol 2.0
# to emulated XM430-W350 servos in the same process. Wheels are belt-driven 4:1 (the wheel
# turns four times per servo turn) so the suite's 1 m/s fits the servo's 4.8 rad/s; the
# point masses are gantries whose servo turns 4 rad per metre. Tolerances: positions and
# yaw come from odometry that starts exactly at the setup's pose (1e-9); speeds are
# quantised by the servo's units (0.229 rev/min ≈ 0.024 rad/s, 1 % of the test speed).
# A robot breaks as real ones do: its servo overheats, and the driver finds out through
# the alert bit and Hardware Error Status.


def _hardware_layout(spec: PlantSpec) -> HardwareLayout:
    devices: dict[str, dict[str, DeviceConfig]] = {}
    next_id = 1
    for robot in spec.robots:
        gear = 0.25 if robot.model == DIFF_DRIVE else 4.0
        joints = [joint.name for joint in spec.joints if spec.robots[joint.robot_index] is robot]
        devices[robot.name] = {}
        for joint in joints:
            devices[robot.name][joint] = DeviceConfig(
                bus="chain", id=next_id, model="XM430-W350", gear_ratio=gear
            )
            next_id += 1
    return HardwareLayout(
        buses=(BusConfig(name="chain", protocol="dynamixel", port="emulated://chain"),),
        devices=devices,
        pose_sources={robot.name: "odometry" for robot in spec.robots},
        settings=HardwareConfig(),
    )


BACKEND_CASES.append(_emulated_hardware_case("hardware-emulated-dynamixel", _hardware_layout))


# ---- Hardware plant over emulated ODrive axes (CAN Simple) --------------------------------
#
# The real hardware plant and ODrive CAN Simple driver (python-can underneath) talk to
# emulated ODrive axes on a virtual CAN channel in the same process; every joint is one
# axis in velocity control, node ids 1…n. The heartbeat timeout is 40 ms so the emulated
# axes send a heartbeat every 10 ms (a quarter of it), one per control period, and a fault
# reaches the driver within one cycle. Tolerances: as for the servos; estimates are
# float32 turns, far finer than the suite's tolerances. A robot breaks as ODrives do: its
# first axis reports MOTOR_OVER_TEMP in its heartbeat and disarms.


def _odrive_layout(spec: PlantSpec) -> HardwareLayout:
    devices: dict[str, dict[str, DeviceConfig]] = {}
    next_id = 1
    for robot in spec.robots:
        joints = [joint.name for joint in spec.joints if spec.robots[joint.robot_index] is robot]
        devices[robot.name] = {}
        for joint in joints:
            devices[robot.name][joint] = DeviceConfig(bus="can", id=next_id, model="odrive")
            next_id += 1
    return HardwareLayout(
        buses=(
            BusConfig(
                name="can",
                protocol="odrive_can",
                interface="socketcan",
                port="can0",
                heartbeat_timeout_s=0.04,
                heartbeat_period_s=0.01,
            ),
        ),
        devices=devices,
        pose_sources={robot.name: "odometry" for robot in spec.robots},
        settings=HardwareConfig(),
    )


BACKEND_CASES.append(_emulated_hardware_case("hardware-emulated-odrive", _odrive_layout))


# ---- Hardware plant over emulated Modbus drives (ZLAC8015D, Modbus TCP) -------------------
#
# The real hardware plant and Modbus driver (pymodbus underneath) talk Modbus TCP on
# loopback to emulated ZLAC8015D dual-channel drives (a pymodbus server in a background
# thread): each robot is one drive, its two axes the diff drive's wheels (direct hub
# motors) or the point mass's x and y axes (10 motor rad per metre). Tolerances: speeds are
# quantised by the drive's 1 rpm target steps (0.105 rad/s, about 1 % of the suite's
# 10 rad/s wheels); positions and yaw come from odometry that starts exactly at the setup's
# pose (1e-9). A robot breaks as real ones do: its drive reports over-current in its fault
# register. (RTU over a pty works too, see tests/drivers/modbus, but pymodbus's serial
# client polls in 1 ms steps: too slow for the whole suite.)


def _modbus_layout(spec: PlantSpec) -> HardwareLayout:
    devices: dict[str, dict[str, DeviceConfig]] = {}
    for unit, robot in enumerate(spec.robots, start=1):
        gear = 1.0 if robot.model == DIFF_DRIVE else 10.0
        joints = [joint.name for joint in spec.joints if spec.robots[joint.robot_index] is robot]
        devices[robot.name] = {
            joint: DeviceConfig(
                bus="modbus", id=unit, channel=axis, model="ZLAC8015D", gear_ratio=gear
            )
            for axis, joint in enumerate(joints)
        }
    return HardwareLayout(
        buses=(BusConfig(name="modbus", protocol="modbus_tcp", port="192.0.2.1:502"),),
        devices=devices,
        pose_sources={robot.name: "odometry" for robot in spec.robots},
        settings=HardwareConfig(),
    )


BACKEND_CASES.append(_emulated_hardware_case("hardware-emulated-modbus-tcp", _modbus_layout))


# ---- Hardware plant over emulated CANopen CiA 402 drives ---------------------------------
#
# The real hardware plant and CANopen driver (python-can + canopen underneath) boot, map
# and enable emulated CiA 402 drives (canopen LocalNodes from the shipped generic EDS plus
# a CiA 402 state machine) on a virtual CAN channel in the same process; every joint is one
# drive in profile velocity mode, node ids 1…n, one SYNC per read. Wheels sit behind a 10:1
# gearbox, the point masses' axes turn 20 rad per metre. Tolerances: as for the servos;
# velocities are quantised to 2π/65536 rad/s at the motor, far finer than the suite's.
# A robot breaks as CiA 402 drives do: its first drive overheats, sends EMCY 0x4310 and
# enters FAULT.


def _canopen_layout(spec: PlantSpec) -> HardwareLayout:
    devices: dict[str, dict[str, DeviceConfig]] = {}
    next_id = 1
    for robot in spec.robots:
        gear = 10.0 if robot.model == DIFF_DRIVE else 20.0
        joints = [joint.name for joint in spec.joints if spec.robots[joint.robot_index] is robot]
        devices[robot.name] = {}
        for joint in joints:
            devices[robot.name][joint] = DeviceConfig(
                bus="can", id=next_id, model="herdsman_cia402", gear_ratio=gear
            )
            next_id += 1
    return HardwareLayout(
        buses=(BusConfig(name="can", protocol="canopen", interface="socketcan", port="can0"),),
        devices=devices,
        pose_sources={robot.name: "odometry" for robot in spec.robots},
        settings=HardwareConfig(),
    )


BACKEND_CASES.append(_emulated_hardware_case("hardware-emulated-canopen", _canopen_layout))


# ---- MuJoCo with simulation level of detail -----------------------------------------------
#
# The same robots, with room for all of them in the articulated model (a robot's stand-in
# follows desired velocities, not joint commands, which the contract does not give): what
# the suite checks here is the level-of-detail plant's own lifecycle, state, commands,
# emergency stop and faults around its articulated model. Tolerances as for MuJoCo.


def _lod_setup(spec: PlantSpec, seed: int, options: Mapping[str, Any]) -> PlantSetup:
    everyone = {"articulated_robots": spec.n_robots, "articulated_radius_m": 100.0}
    return _mujoco_setup(spec, seed, {**everyone, **options})


BACKEND_CASES.append(
    BackendCase(
        name="mujoco-lod-diff-drive",
        backend="mujoco_lod",
        make_spec=_mujoco_spec,
        make_setup=_lod_setup,
        break_robot=_sim_break_robot,
        tolerances=Tolerances(position_m=1e-3),
        noise_options={"disturbance_force_std_n": 2.0},
    )
)


@pytest.fixture(params=BACKEND_CASES, ids=[case.name for case in BACKEND_CASES])
def plant_case(request: pytest.FixtureRequest) -> BackendCase:
    """Each backend case in turn."""
    case: BackendCase = request.param
    return case
