"""Typed options of the shipped backends: what a group's or robot's ``options`` table holds.

A team file gives a backend settings in the ``options`` table of each group and robot it
drives (``options = { velocity_noise_std_m_s = 0.02 }``). For herdsman's own backends those
tables are validated when the file is loaded, against the backend's model here, with the
same located messages as every other key (``group 'scouts': key
'options.velocity_noise_std_m_s': must be greater than or equal to 0; got -1``). A
third-party backend's tables pass through as written and its own model
(:attr:`BackendOptions` subclass) checks them when the team is assembled.

Every backend's model derives from :class:`BackendOptions`. Scheduled faults are not
options: the team file's ``[[faults]]`` tables reach each backend as
:class:`ScheduledFault` entries of its setup.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Final, Literal

from pydantic import Field, ValidationError, field_validator

from herdsman.config._messages import custom_error, describe, located_messages
from herdsman.config._model import ConfigModel

__all__ = [
    "MAX_PARALLEL_MODELS",
    "TEAM_FILE_OPTIONS",
    "BackendOptions",
    "LevelOfDetailOptions",
    "MujocoOptions",
    "ScheduledFault",
    "SimOptions",
    "options_problems",
]


MAX_PARALLEL_MODELS: Final = 8
"""Most MuJoCo models a ``mujoco`` group may be split into (``options.parallel_models``)."""


class ScheduledFault(ConfigModel):
    """A robot that fails when plant time reaches ``at_s`` (from a ``[[faults]]`` table)."""

    robot: str = Field(min_length=1, description="name of the robot that fails")
    at_s: float = Field(ge=0.0, description="plant time at which it fails, in s")
    reason: str = Field(
        default="scheduled fault", min_length=1, description="what its health reason says"
    )


class BackendOptions(ConfigModel):
    """Base of every backend's options model; a backend without options takes it as it is."""


class SimOptions(BackendOptions):
    """Options of backend ``sim``, the reduced-order plant."""

    velocity_noise_std_m_s: float = Field(
        default=0.0,
        ge=0.0,
        description="standard deviation of the seeded actuator noise on each wheel's rim "
        "speed (diff drive) or velocity component (point mass) every physics step, in m/s",
    )


class MujocoOptions(BackendOptions):
    """Options of backend ``mujoco``, the articulated rigid-body plant."""

    fall_tilt_rad: float = Field(
        default=1.0,
        gt=0.0,
        le=math.pi,
        description="tilt of a robot's root body beyond which it has fallen (faulted), in rad",
    )
    initial_position_noise_m: float = Field(
        default=0.0, ge=0.0, description="seeded perturbation of each start position, in m"
    )
    initial_yaw_noise_rad: float = Field(
        default=0.0, ge=0.0, description="seeded perturbation of each start heading, in rad"
    )
    disturbance_force_std_n: float = Field(
        default=0.0,
        ge=0.0,
        description="seeded horizontal gust on every root body each advance, per axis, in N",
    )
    solver_iterations: int = Field(
        default=20, ge=1, description="most constraint-solver iterations per physics step"
    )
    parallel_models: Literal["auto"] | int = Field(
        default="auto",
        description="how many MuJoCo models the group is split into, stepped side by side "
        "on the machine's cores (robots that may touch always share one): 'auto' (two for "
        "a group of about 20 hoppers or 4 bicyclists and more, else one), 1 (one model: "
        f"every robot in one contact solver) or up to {MAX_PARALLEL_MODELS}",
    )

    @field_validator("parallel_models", mode="before")
    @classmethod
    def _parallel_models(cls, value: object) -> object:
        # One message for both forms the key takes, rather than one per form.
        if value == "auto" and isinstance(value, str):
            return value
        if type(value) is int and 1 <= value <= MAX_PARALLEL_MODELS:
            return value
        raise custom_error(
            f"must be 'auto' or an integer from 1 to {MAX_PARALLEL_MODELS}; got {describe(value)}"
        )


class LevelOfDetailOptions(MujocoOptions):
    """Options of backend ``mujoco_lod``: MuJoCo for the robots near a point of interest.

    The robots nearest the point of interest (at most ``articulated_robots``, within
    ``articulated_radius_m``) run their articulated model; the others run a reduced-order
    stand-in. The MuJoCo options apply to the articulated robots.
    """

    articulated_robots: int = Field(
        default=8, ge=0, description="most robots simulated articulated at once"
    )
    articulated_radius_m: float = Field(
        default=15.0,
        gt=0.0,
        description="robots within this distance of the point of interest run articulated, "
        "the nearest first, in m",
    )
    hysteresis_m: float = Field(
        default=2.0,
        ge=0.0,
        description="an articulated robot keeps its model until it is this much farther "
        "than the radius, or a stand-in is this much nearer, in m",
    )
    review_period_s: float = Field(
        default=0.5,
        gt=0.0,
        description="how often the choice of articulated robots is reviewed (each change "
        "compiles the articulated model anew), in s",
    )
    point_of_interest_xy_m: tuple[float, float] | None = Field(
        default=None,
        description="fixed point of interest (x, y) in m; unset: the robot nearest the "
        "centre of those that are not faulted",
    )

    @field_validator("point_of_interest_xy_m")
    @classmethod
    def _finite_point(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is not None and not all(math.isfinite(component) for component in value):
            raise ValueError("must be two finite numbers")
        return value


TEAM_FILE_OPTIONS: Final[Mapping[str, type[BackendOptions]]] = {
    "sim": SimOptions,
    "mujoco": MujocoOptions,
    "mujoco_lod": LevelOfDetailOptions,
    "hardware": BackendOptions,
}
"""The model of each shipped backend's ``options`` tables, by backend name."""


def options_problems(
    model: type[BackendOptions], options: Mapping[str, Any]
) -> list[tuple[tuple[str | int, ...], str]]:
    """What is wrong with an ``options`` table for ``model``, as (key path, message) pairs.

    Args:
        model: The backend's options model.
        options: The table as written.

    Returns:
        One pair per problem, the key path relative to the table; empty when it is valid.
    """
    try:
        model.model_validate(dict(options))
    except ValidationError as err:
        return located_messages(err, model)
    return []
