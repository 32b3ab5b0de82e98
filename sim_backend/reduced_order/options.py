"""Spec checks of the reduced-order plant, and the model constants its modules share."""

from __future__ import annotations

from typing import Final

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import CommandMode, PlantSpec
from herdsman.controller.robot_models import (
    DIFF_DRIVE,
    DRIVE_X,
    DRIVE_Y,
    POINT_MASS,
    WHEEL_LEFT,
    WHEEL_RIGHT,
)

ROLLING_DAMPING_1_S: Final = 0.5
"""Linear rolling damping ``c`` (1/s) in EFFORT mode: free rolling speed decays as e^(−c t)."""
GRAVITY_M_S2: Final = 9.81
"""Gravitational acceleration g (m/s²) of the slope term on a course with elevation."""
HEADING_MIN_SPEED_M_S: Final = 0.01
"""Below this speed a point mass keeps its heading (it has no direction of travel)."""

_STEP_TOLERANCE: Final = 1e-9
"""Relative tolerance under which a time span counts as a whole number of physics steps."""
_MODEL_JOINTS: Final = {DIFF_DRIVE: (WHEEL_LEFT, WHEEL_RIGHT), POINT_MASS: (DRIVE_X, DRIVE_Y)}
_DRIVEN_MODES: Final = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})


def _check_spec(spec: PlantSpec) -> None:
    """Raise :class:`SpecError` unless every robot is one this plant can simulate."""
    if spec.n_joints != 2 * spec.n_robots:
        raise SpecError(
            f"the sim plant needs two joints per robot; spec has {spec.n_joints} joints "
            f"for {spec.n_robots} robots"
        )
    for index, robot in enumerate(spec.robots):
        where = f"robot {robot.name!r}"
        if robot.model not in _MODEL_JOINTS:
            raise SpecError(f"{where}: the sim plant has no model {robot.model!r}")
        names = (spec.joints[2 * index].name, spec.joints[2 * index + 1].name)
        owners = (spec.joints[2 * index].robot_index, spec.joints[2 * index + 1].robot_index)
        if names != _MODEL_JOINTS[robot.model] or owners != (index, index):
            raise SpecError(
                f"{where}: joints {names} do not match model {robot.model!r}, which needs "
                f"{_MODEL_JOINTS[robot.model]}; build the spec with robot_models.build_spec"
            )
        for joint in spec.joints[2 * index : 2 * index + 2]:
            if not joint.modes <= _DRIVEN_MODES:
                raise SpecError(
                    f"{where}: joint {joint.name!r} accepts {sorted(m.name for m in joint.modes)}; "
                    "the sim plant drives velocity and effort only"
                )
        limits = robot.limits
        numbers = {
            "radius_m": robot.radius_m,
            "mass_kg": robot.mass_kg,
            "motor_time_constant_s": robot.motor_time_constant_s,
            "max_speed_m_s": limits.max_speed_m_s,
            "max_accel_m_s2": limits.max_accel_m_s2,
            "max_turn_rate_rad_s": limits.max_turn_rate_rad_s,
        }
        for name, number in numbers.items():
            if not 0 <= number < np.inf:
                raise SpecError(f"{where}: {name} must be finite and ≥ 0, got {number}")
        if not robot.mass_kg > 0:
            raise SpecError(f"{where}: mass_kg must be > 0, got {robot.mass_kg}")
        if robot.model == DIFF_DRIVE:
            for name, number in {
                "wheel_radius_m": robot.wheel_radius_m,
                "track_width_m": robot.track_width_m,
                "radius_m": robot.radius_m,
            }.items():
                if not 0 < number < np.inf:
                    raise SpecError(f"{where}: {name} must be finite and > 0, got {number}")
