"""A small harness: hoppers on the MuJoCo plant under HopperLocomotion, stepped at 500 Hz."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herdsman.controller.hal import (
    JointCommands,
    MobilityLimits,
    PlantSetup,
    RobotSpec,
    create_plant,
)
from herdsman.controller.locomotion.hopper import HopperLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.sim_backend.articulated import ArticulatedPlant
from tests.contract.specs import scheduled_faults

CONTROL_PERIOD_S = 0.002
HOPPER_LIMITS = MobilityLimits(max_speed_m_s=1.5, max_accel_m_s2=1.0, max_turn_rate_rad_s=1.0)


def hopper_robot(name: str) -> RobotSpec:
    """The shipped hopper type's numbers (config/data/robot_types.toml)."""
    return RobotSpec(
        name=name,
        robot_type="hopper",
        model="hopper",
        group="herd",
        backend="mujoco",
        radius_m=0.3,
        limits=HOPPER_LIMITS,
        mass_kg=17.0,
        motor_time_constant_s=0.005,
        drive_effort_limit=60.0,
        joint_effort_limits={"leg": 800.0, "yaw_wheel": 5.0},
    )


@dataclass
class HopperRun:
    """A configured, active plant with its controller; ``run`` steps it."""

    plant: ArticulatedPlant
    locomotion: HopperLocomotion
    heights: list[np.ndarray] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    velocities: list[np.ndarray] = field(default_factory=list)
    yaws: list[np.ndarray] = field(default_factory=list)
    apexes: list[tuple[float, np.ndarray]] = field(default_factory=list)

    def run(self, duration_s: float, desired: Callable[[float], DesiredVelocity]) -> None:
        start_s = self.plant.read().time_s
        spec = self.plant.spec
        for k in range(1, round(duration_s / CONTROL_PERIOD_S) + 1):
            state = self.plant.read()
            commands = JointCommands.disabled(spec)
            before = self.locomotion.apex_height_m.copy()
            self.locomotion.write(state, desired(state.time_s), commands)
            changed = ~np.isclose(before, self.locomotion.apex_height_m, equal_nan=True)
            if changed.any():
                self.apexes.append((state.time_s, self.locomotion.apex_height_m.copy()))
            self.plant.write(commands)
            self.plant.advance(start_s + k * CONTROL_PERIOD_S)
            self.times.append(state.time_s)
            self.heights.append(state.position_world_m[:, 2].copy())
            self.velocities.append(state.velocity_world_m_s[:, :2].copy())
            self.yaws.append(state.yaw_rad.copy())


def make_hoppers(n: int = 1, *, seed: int = 0, **options: Any) -> HopperRun:
    """``n`` hoppers 2 m apart along x, facing +x, landing from a small drop."""
    spec = build_spec([hopper_robot(f"hopper-{k}") for k in range(n)])
    position = np.zeros((n, 3))
    position[:, 0] = 2.0 * np.arange(n)
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.zeros(n),
        seed=seed,
        physics_step_s=0.001,
        scheduled_faults=scheduled_faults(options.pop("faults", ())),
        options=options,
    )
    plant = create_plant("mujoco", spec, setup)
    assert isinstance(plant, ArticulatedPlant)
    plant.configure()
    plant.activate()
    return HopperRun(plant, HopperLocomotion(spec))


def constant(n: int, heading_rad: float, speed_m_s: float) -> Callable[[float], DesiredVelocity]:
    """The same desired velocity all the time."""
    desired = DesiredVelocity(np.full(n, heading_rad), np.full(n, speed_m_s))
    return lambda _t: desired
