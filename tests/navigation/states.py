"""Specs and plant states for navigation and locomotion tests, built directly from arrays.

Numbers: a differential-drive robot of 0.3 m radius on 0.1 m wheels with a 0.4 m track,
limits 2.0 m/s, 1.5 m/s², 2.5 rad/s; a point mass of 0.25 m radius, limits 2.5 m/s,
3.0 m/s², 6.0 rad/s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import Health, MobilityLimits, PlantSpec, PlantState, RobotSpec
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS, build_spec
from tests.contract.specs import diff_drive_robot

DIFF_DRIVE_LIMITS = MobilityLimits(max_speed_m_s=2.0, max_accel_m_s2=1.5, max_turn_rate_rad_s=2.5)
POINT_MASS_LIMITS = MobilityLimits(max_speed_m_s=2.5, max_accel_m_s2=3.0, max_turn_rate_rad_s=6.0)


def point_mass_robot(name: str) -> RobotSpec:
    return RobotSpec(
        name=name,
        robot_type="omni",
        model=POINT_MASS,
        group="omnis",
        backend="sim",
        radius_m=0.25,
        limits=POINT_MASS_LIMITS,
        motor_time_constant_s=0.05,
        mass_kg=5.0,
        drive_effort_limit=20.0,
    )


def spec_of_models(models: Sequence[str]) -> PlantSpec:
    """A spec with one robot per entry of ``models`` ("diff_drive" or "point_mass")."""
    robots = [
        diff_drive_robot(f"dd-{k}") if model == DIFF_DRIVE else point_mass_robot(f"pm-{k}")
        for k, model in enumerate(models)
    ]
    return build_spec(robots)


def make_state(
    xy_m: npt.ArrayLike,
    *,
    yaw_rad: npt.ArrayLike = 0.0,
    velocity_xy_m_s: npt.ArrayLike | None = None,
    n_joints: int = 0,
    z_m: npt.ArrayLike = 0.0,
    health: npt.ArrayLike | None = None,
    time_s: float = 0.0,
) -> PlantState:
    """A plant state with the given planar poses; everything else zero and OK.

    Args:
        xy_m: (N, 2) positions.
        yaw_rad: (N,) or scalar yaw.
        velocity_xy_m_s: (N, 2) velocities, or None for zero.
        n_joints: Length of the joint arrays.
        z_m: (N,) or scalar heights.
        health: (N,) Health codes, or None for all OK.
        time_s: Plant time.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    n = xy.shape[0]
    position = np.column_stack([xy, np.broadcast_to(np.asarray(z_m, dtype=np.float64), (n,))])
    attitude = np.zeros((n, 3))
    attitude[:, 2] = np.broadcast_to(np.asarray(yaw_rad, dtype=np.float64), (n,))
    velocity = np.zeros((n, 3))
    if velocity_xy_m_s is not None:
        velocity[:, :2] = np.asarray(velocity_xy_m_s, dtype=np.float64).reshape(n, 2)
    codes = (
        np.full(n, Health.OK, dtype=np.int8)
        if health is None
        else np.asarray(health, dtype=np.int8).reshape(n)
    )
    return PlantState(
        time_s=time_s,
        position_world_m=position,
        attitude_rpy_rad=attitude,
        velocity_world_m_s=velocity,
        angular_velocity_world_rad_s=np.zeros((n, 3)),
        joint_position=np.zeros(n_joints),
        joint_velocity=np.zeros(n_joints),
        joint_effort=np.zeros(n_joints),
        health=codes,
        health_reason=("",) * n
        if health is None
        else tuple("" if int(code) == Health.OK else "test" for code in codes),
        last_good_time_s=np.full(n, time_s),
    )


def state_for(spec: PlantSpec, xy_m: npt.ArrayLike, **kwargs: object) -> PlantState:
    """:func:`make_state` with the joint arrays sized for ``spec``; checked against it."""
    state = make_state(xy_m, n_joints=spec.n_joints, **kwargs)  # type: ignore[arg-type]
    state.check(spec)
    return state
