"""Realistic robot specs and plant setups shared by the tests.

Numbers are those of a small indoor differential-drive robot (0.6 m footprint, 10 kg,
0.1 m wheels on a 0.4 m track) and a 5 kg omnidirectional base modelled as a point mass.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from herdsman.config.backends import ScheduledFault
from herdsman.controller.hal import MobilityLimits, PlantSetup, PlantSpec, RobotSpec
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS, build_spec

DIFF_DRIVE_LIMITS = MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=1.5, max_turn_rate_rad_s=2.5)
POINT_MASS_LIMITS = MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=2.0, max_turn_rate_rad_s=3.0)

_DIFF_DRIVE = RobotSpec(
    name="diff-drive",
    robot_type="scout",
    model=DIFF_DRIVE,
    group="scouts",
    backend="sim",
    radius_m=0.3,
    limits=DIFF_DRIVE_LIMITS,
    wheel_radius_m=0.1,
    track_width_m=0.4,
    motor_time_constant_s=0.05,
    mass_kg=10.0,
    drive_effort_limit=4.0,
)
_POINT_MASS = RobotSpec(
    name="point-mass",
    robot_type="omni",
    model=POINT_MASS,
    group="omnis",
    backend="sim",
    radius_m=0.25,
    limits=POINT_MASS_LIMITS,
    motor_time_constant_s=0.05,
    mass_kg=5.0,
    drive_effort_limit=10.0,
)


def diff_drive_robot(name: str, **overrides: Any) -> RobotSpec:
    """A differential-drive robot with realistic numbers; keyword overrides replace fields."""
    return dataclasses.replace(_DIFF_DRIVE, name=name, **overrides)


def point_mass_robot(name: str, **overrides: Any) -> RobotSpec:
    """A point-mass robot with realistic numbers; keyword overrides replace fields."""
    return dataclasses.replace(_POINT_MASS, name=name, **overrides)


def limits(**overrides: float) -> MobilityLimits:
    """Differential-drive limits with some values replaced."""
    return dataclasses.replace(DIFF_DRIVE_LIMITS, **overrides)


def mixed_spec(n_diff_drive: int, n_point_mass: int) -> PlantSpec:
    """A group of both models, interleaved (dd-0, pm-0, dd-1, …) so neither is contiguous."""
    robots: list[RobotSpec] = []
    for k in range(max(n_diff_drive, n_point_mass)):
        if k < n_diff_drive:
            robots.append(diff_drive_robot(f"dd-{k}"))
        if k < n_point_mass:
            robots.append(point_mass_robot(f"pm-{k}"))
    return build_spec(robots)


def spec_of(robots: Sequence[RobotSpec]) -> PlantSpec:
    """Shorthand for :func:`herdsman.controller.robot_models.build_spec`."""
    return build_spec(list(robots))


def scheduled_faults(faults: Sequence[Mapping[str, Any]]) -> tuple[ScheduledFault, ...]:
    """``[[faults]]``-like tables as a setup's scheduled faults."""
    return tuple(ScheduledFault.model_validate(fault) for fault in faults)


def grid_setup(
    spec: PlantSpec,
    *,
    spacing_m: float = 3.0,
    seed: int = 0,
    physics_step_s: float = 0.005,
    options: Mapping[str, Any] | None = None,
    faults: Sequence[Mapping[str, Any]] = (),
    z_m: float = 0.1,
) -> PlantSetup:
    """Robots on a square grid ``spacing_m`` apart, at height ``z_m``, with varied headings."""
    n = spec.n_robots
    per_row = max(1, int(np.ceil(np.sqrt(n))))
    k = np.arange(n)
    position = np.zeros((n, 3))
    position[:, 0] = (k % per_row) * spacing_m
    position[:, 1] = (k // per_row) * spacing_m
    position[:, 2] = z_m
    yaw = (0.7 * k + np.pi) % (2 * np.pi) - np.pi
    return PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=yaw,
        seed=seed,
        physics_step_s=physics_step_s,
        options=dict(options or {}),
        scheduled_faults=scheduled_faults(faults),
    )


def placed_setup(
    positions_xy_m: Sequence[tuple[float, float]],
    yaws_rad: Sequence[float] | None = None,
    *,
    seed: int = 0,
    physics_step_s: float = 0.005,
    options: Mapping[str, Any] | None = None,
    faults: Sequence[Mapping[str, Any]] = (),
) -> PlantSetup:
    """Robots at the given ground positions (z = 0)."""
    n = len(positions_xy_m)
    position = np.zeros((n, 3))
    position[:, :2] = np.asarray(positions_xy_m, dtype=np.float64).reshape(n, 2)
    yaw = np.zeros(n) if yaws_rad is None else np.asarray(yaws_rad, dtype=np.float64)
    return PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=yaw,
        seed=seed,
        physics_step_s=physics_step_s,
        options=dict(options or {}),
        scheduled_faults=scheduled_faults(faults),
    )
