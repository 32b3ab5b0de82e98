"""The robots of a team: robot types, groups, single robots, limits, start poses, spawn rows.

Robots are written as groups (``count`` robots of one type, named ``<group>-00``,
``<group>-01``, …) or as single robots; ``[types.NAME]`` tables define robot types beside
the shipped ones. Robots without a start pose begin in rows across the course
(``[spawn]``); ``[[faults]]`` schedules a fault in one of them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Annotated, Any, Final, Literal

from pydantic import AfterValidator, Field, field_validator, model_validator

from herdsman.config._messages import Loc, custom_error, rule_error, show, suggestion
from herdsman.config._model import ConfigModel
from herdsman.config.backends import TEAM_FILE_OPTIONS, options_problems
from herdsman.config.hardware import HARDWARE_BACKEND, DeviceConfig

__all__ = [
    "ARTICULATED_EFFORT_JOINTS",
    "ARTICULATED_SENSED_JOINTS",
    "MAX_GROUP_COUNT",
    "NAME_RULE",
    "BackendOptions",
    "FaultConfig",
    "GroupConfig",
    "LimitsOverride",
    "Name",
    "ResolvedRobot",
    "RobotConfig",
    "RobotTypeConfig",
    "SpawnConfig",
    "StartPose",
    "TypeGainsConfig",
    "expanded_name_width",
]

MAX_GROUP_COUNT: Final = 1_000_000
"""Most robots one group may have."""

_NAME_PATTERN: Final = re.compile(r"[A-Za-z0-9_-]+")
NAME_RULE: Final = "letters, digits, '_' or '-' only, at least one"
"""What a group, robot or type name may hold, as error messages say it."""


def _check_name(value: str) -> str:
    if _NAME_PATTERN.fullmatch(value) is None:
        raise custom_error(f"must be {NAME_RULE}; got {show(value)}")
    return value


Name = Annotated[str, AfterValidator(_check_name)]
"""A group, robot or type name: ``[A-Za-z0-9_-]+``."""

BackendOptions = dict[str, Any]
"""Backend-specific options of a group or robot, as written (checked for shipped backends)."""


def _check_options(backend: str, options: Mapping[str, Any]) -> None:
    """Raise a rule error unless ``options`` fit a shipped ``backend``'s model.

    A backend that is not shipped (a third party's) checks its own options at assembly.
    """
    model = TEAM_FILE_OPTIONS.get(backend)
    if model is None:
        return
    problems = options_problems(model, options)
    if problems:
        raise rule_error([(("options", *loc), message) for loc, message in problems])


ARTICULATED_EFFORT_JOINTS: Final[Mapping[str, tuple[str, ...]]] = {
    "hopper": ("hip_roll", "hip_pitch", "leg", "yaw_wheel"),
    "bicycle": ("steer", "leg_left", "leg_right", "lean"),
}
"""Joints of the articulated models that take an effort (``controller.robot_models`` has
the full layouts; config imports nothing from the project, a test keeps the two equal)."""
ARTICULATED_SENSED_JOINTS: Final[Mapping[str, tuple[str, ...]]] = {"bicycle": ("crank",)}
"""Joints of the articulated models that are sensed only."""


class TypeGainsConfig(ConfigModel):
    """One robot type's own controller gains (``[types.<name>.gains]``).

    Robot types realise a navigation request differently (a bicycle leans before it turns,
    a hopper changes velocity only in flight), so gains tuned for one do not carry to
    another. Each key left out keeps the team's value (``[navigation]``,
    ``[navigation.herding]``) or the model's default. ``herdsman tune`` writes these tables.
    """

    lookahead_s: float | None = Field(
        default=None, gt=0, description="path-following look-ahead time, in s"
    )
    kp_per_s: float | None = Field(
        default=None, ge=0, description="herding PD proportional gain, in 1/s"
    )
    kd: float | None = Field(default=None, ge=0, description="herding PD derivative gain")
    herding_weight: float | None = Field(
        default=None, ge=0, description="weight of the herding vote relative to path following"
    )
    velocity_matching_weight: float | None = Field(
        default=None, ge=0, description="weight of the vote to go the neighbours' way"
    )
    speed_gain_per_s: float | None = Field(
        default=None, ge=0, description="herding speed change per metre of error, in 1/s"
    )
    heading_gain_per_s: float | None = Field(
        default=None,
        gt=0,
        description="yaw rate per radian of heading error (diff_drive locomotion), in 1/s",
    )
    locomotion: dict[str, float] = Field(
        default_factory=dict,
        description="gains of the model's locomotion controller by name, e.g. "
        "{ speed_gain_n_m_s = 80.0 } for a bicycle (BicycleGains, HopperGains)",
    )

    @field_validator("locomotion")
    @classmethod
    def _finite_locomotion_gains(cls, value: dict[str, float]) -> dict[str, float]:
        problems: list[tuple[Loc, str]] = [
            ((name,), f"must be a finite number; got {gain!r}")
            for name, gain in value.items()
            if not math.isfinite(gain)
        ]
        if problems:
            raise rule_error(problems)
        return value


class RobotTypeConfig(ConfigModel):
    """What one kind of robot is and can do.

    ``model`` fixes the kinematics and the joints: ``"diff_drive"`` (two driven wheels;
    needs ``wheel_radius_m`` and ``track_width_m``), ``"point_mass"`` (drives in x and y
    directly; has no wheels), or one of the articulated characters simulated on MuJoCo
    (backend ``"mujoco"``): ``"hopper"`` (a 3D one-legged hopper) and ``"bicycle"`` (a
    bicycle and its rider). An articulated type may give ``joint_effort_limits`` per joint;
    its other joints use ``drive_effort_limit``.
    """

    model: Literal["diff_drive", "point_mass", "hopper", "bicycle"] = Field(
        description="kinematic model: 'diff_drive', 'point_mass', 'hopper' or 'bicycle'"
    )
    radius_m: float = Field(gt=0, description="footprint radius for contacts, in metres")
    mass_kg: float = Field(gt=0, description="robot mass in kg")
    max_speed_m_s: float = Field(gt=0, description="largest forward speed in m/s")
    max_accel_m_s2: float = Field(gt=0, description="largest change of speed in m/s²")
    max_turn_rate_rad_s: float = Field(gt=0, description="largest yaw rate in rad/s")
    motor_time_constant_s: float = Field(
        gt=0, description="first-order lag of the drive motors in seconds"
    )
    drive_effort_limit: float = Field(
        gt=0,
        description="largest wheel torque in N·m (diff_drive) or drive force in N (point_mass)",
    )
    wheel_radius_m: float | None = Field(
        default=None, gt=0, description="wheel radius in metres (diff_drive only)"
    )
    track_width_m: float | None = Field(
        default=None, gt=0, description="distance between the wheels in metres (diff_drive only)"
    )
    joint_effort_limits: dict[str, float] | None = Field(
        default=None,
        description="largest effort per joint in N·m (revolute) or N (prismatic), e.g. "
        "{ leg = 1200.0 } (hopper and bicycle only)",
    )
    description: str = Field(default="", description="one line about the type")
    gains: TypeGainsConfig = Field(
        default_factory=TypeGainsConfig,
        description="this type's own controller gains ([types.<name>.gains] table)",
    )

    @field_validator("joint_effort_limits")
    @classmethod
    def _effort_limits_are_positive(cls, value: dict[str, float] | None) -> dict[str, float] | None:
        if value is None:
            return None
        problems: list[tuple[Loc, str]] = [
            ((joint,), f"must be greater than 0 (N·m or N); got {limit!r}")
            for joint, limit in value.items()
            if not limit > 0
        ]
        if problems:
            raise rule_error(problems)
        return value

    @model_validator(mode="after")
    def _effort_limits_match_model(self) -> RobotTypeConfig:
        if self.joint_effort_limits is None:
            return self
        joints = ARTICULATED_EFFORT_JOINTS.get(self.model)
        if joints is None:
            articulated = " and ".join(f"'{model}'" for model in ARTICULATED_EFFORT_JOINTS)
            raise rule_error(
                [
                    (
                        ("joint_effort_limits",),
                        f"only for models {articulated}; a '{self.model}' type uses "
                        "drive_effort_limit, so remove this key",
                    )
                ]
            )
        problems: list[tuple[Loc, str]] = []
        for joint in self.joint_effort_limits:
            if joint not in joints:
                if joint in ARTICULATED_SENSED_JOINTS.get(self.model, ()):
                    why = f"joint '{joint}' of model '{self.model}' is sensed only (no effort);"
                else:
                    why = f"'{joint}' is not a joint of model '{self.model}';"
                problems.append(
                    (
                        ("joint_effort_limits", joint),
                        f"{why}{suggestion(joint, joints)} effort joints: {', '.join(joints)}",
                    )
                )
        if problems:
            raise rule_error(problems)
        return self

    @model_validator(mode="after")
    def _wheels_match_model(self) -> RobotTypeConfig:
        wheel_keys = {
            "wheel_radius_m": "the wheel radius in metres",
            "track_width_m": "the distance between the wheels in metres",
        }
        problems: list[tuple[Loc, str]] = []
        for key, what in wheel_keys.items():
            value = getattr(self, key)
            if self.model == "diff_drive" and value is None:
                problems.append(
                    ((key,), f"required for model 'diff_drive': {what}, greater than 0")
                )
            elif self.model != "diff_drive" and value is not None:
                problems.append(
                    (
                        (key,),
                        f"only for model 'diff_drive'; a '{self.model}' type does not use "
                        "it, so remove this key",
                    )
                )
        if problems:
            raise rule_error(problems)
        return self


_LIMIT_KEYS: Final = ("max_speed_m_s", "max_accel_m_s2", "max_turn_rate_rad_s")


class LimitsOverride(ConfigModel):
    """Tighter mobility limits for one group or robot; each may only lower its type's limit."""

    max_speed_m_s: float | None = Field(
        default=None, gt=0, description="largest forward speed in m/s"
    )
    max_accel_m_s2: float | None = Field(
        default=None, gt=0, description="largest change of speed in m/s²"
    )
    max_turn_rate_rad_s: float | None = Field(
        default=None, gt=0, description="largest yaw rate in rad/s"
    )

    def given(self) -> dict[str, float]:
        """The limits this override sets, by key (keys left out are not in the result)."""
        return {key: value for key in _LIMIT_KEYS if (value := getattr(self, key)) is not None}

    def applied_to(self, robot_type: RobotTypeConfig) -> RobotTypeConfig:
        """``robot_type`` with the limits this override sets (the type itself if it sets none).

        The team's validation checks that each override only lowers its type's limit.
        """
        given = self.given()
        return robot_type.model_copy(update=given) if given else robot_type


class StartPose(ConfigModel):
    """Where a single robot starts, in the world frame."""

    x_m: float = Field(description="x position in metres")
    y_m: float = Field(description="y position in metres")
    yaw_rad: float = Field(default=0.0, description="heading in radians, counter-clockwise from +x")
    z_m: float = Field(default=0.0, description="height in metres")


class GroupConfig(ConfigModel):
    """``count`` robots of one type, named ``<name>-00``, ``<name>-01``, ….

    Names are zero-padded to the width of ``count - 1``, at least two digits: a group of 3
    gives ``scouts-00 … scouts-02``, a group of 150 gives ``herd-000 … herd-149``.
    """

    name: Name = Field(
        description=f"group name ({NAME_RULE}); robots are named <name>-00, <name>-01, …"
    )
    type: str = Field(min_length=1, description="robot type, a key of [types] or a shipped type")
    count: int = Field(
        ge=1, le=MAX_GROUP_COUNT, description=f"number of robots, 1 to {MAX_GROUP_COUNT}"
    )
    backend: str = Field(
        default="sim", min_length=1, description="backend that drives these robots, e.g. 'sim'"
    )
    limits: LimitsOverride = Field(
        default_factory=LimitsOverride, description="tighter mobility limits for this group"
    )
    options: BackendOptions = Field(
        default_factory=dict,
        description="backend-specific options; a shipped backend's are checked against its "
        "model (herdsman.config.backends)",
    )

    @field_validator("backend")
    @classmethod
    def _not_hardware(cls, backend: str) -> str:
        if backend == HARDWARE_BACKEND:
            raise custom_error(
                f"a group cannot be '{HARDWARE_BACKEND}': each hardware robot has its own "
                "devices, so list it in a [[robots]] table with [robots.devices.<joint>] tables"
            )
        return backend

    @model_validator(mode="after")
    def _options_fit_the_backend(self) -> GroupConfig:
        _check_options(self.backend, self.options)
        return self

    def robot_name(self, index: int) -> str:
        """Name of robot ``index`` (0-based) of this group, e.g. ``"scouts-02"``."""
        return f"{self.name}-{index:0{expanded_name_width(self.count)}d}"

    def robot_index(self, robot_name: str) -> int | None:
        """The 0-based index of this group's robot called ``robot_name``, or ``None``.

        The inverse of :meth:`robot_name`, found without expanding the group.
        """
        prefix, dash, suffix = robot_name.rpartition("-")
        if not dash or prefix != self.name or not (suffix.isascii() and suffix.isdigit()):
            return None
        if len(suffix) != expanded_name_width(self.count) or int(suffix) >= self.count:
            return None
        return int(suffix)


class RobotConfig(ConfigModel):
    """One robot on its own; its group is its own name."""

    name: Name = Field(description=f"robot name ({NAME_RULE})")
    type: str = Field(min_length=1, description="robot type, a key of [types] or a shipped type")
    backend: str = Field(
        default="sim", min_length=1, description="backend that drives this robot, e.g. 'sim'"
    )
    start: StartPose | None = Field(
        default=None,
        description="start pose (x_m, y_m, yaw_rad, z_m); without one the spawn rows place it",
    )
    limits: LimitsOverride = Field(
        default_factory=LimitsOverride, description="tighter mobility limits for this robot"
    )
    options: BackendOptions = Field(
        default_factory=dict,
        description="backend-specific options; a shipped backend's are checked against its "
        "model (herdsman.config.backends)",
    )
    devices: dict[str, DeviceConfig] = Field(
        default_factory=dict,
        description="backend 'hardware' only: the device behind each joint "
        "([robots.devices.<joint>] tables with bus and id)",
    )
    pose_source: Literal["odometry", "external"] = Field(
        default="odometry",
        description="backend 'hardware' only: where the pose comes from, 'odometry' (wheel "
        "encoders) or 'external' (fed by a localisation or motion-capture source)",
    )

    @model_validator(mode="after")
    def _devices_match_backend(self) -> RobotConfig:
        """A hardware robot lists its devices; a robot on any other backend has none."""
        if self.backend != HARDWARE_BACKEND and self.devices:
            message = (
                f"only for backend '{HARDWARE_BACKEND}'; this robot's backend is "
                f"'{self.backend}', so remove its devices or set backend = '{HARDWARE_BACKEND}'"
            )
        elif self.backend == HARDWARE_BACKEND and not self.devices:
            message = (
                f"a '{HARDWARE_BACKEND}' robot needs a [robots.devices.<joint>] table (bus, id) "
                "for each of its joints"
            )
        else:
            return self
        raise rule_error([(("devices",), message)])

    @model_validator(mode="after")
    def _options_fit_the_backend(self) -> RobotConfig:
        _check_options(self.backend, self.options)
        return self


class SpawnConfig(ConfigModel):
    """Where robots without a start pose begin: rows across the course.

    The front row is centred on the course ``along_m`` metres from its first point, robots
    in a row ``spacing_m`` apart across the path; each further row is ``spacing_m`` further
    back towards the start (on an open course, rows that would fall before the start push
    the whole block forward). Robots fill rows in file order (groups, then single robots
    without a start pose), :meth:`robots_per_row` to a row.
    """

    along_m: float = Field(
        default=0.0, ge=0, description="distance along the course of the front row, in metres"
    )
    spacing_m: float = Field(
        default=2.0, gt=0, description="distance between robots in a row and between rows, in m"
    )
    per_row: int | None = Field(
        default=None, ge=1, description="robots per row (default: as many as fit across the path)"
    )

    def robots_per_row(self, half_width_m: float) -> int:
        """Robots in one row on a course of half width ``half_width_m`` (metres).

        ``per_row`` if given, else as many as fit across the path with ``spacing_m`` between
        them and half a spacing to each edge: ``floor(2 * half_width_m / spacing_m)``, at
        least 1.
        """
        if self.per_row is not None:
            return self.per_row
        return self.fitting_per_row(half_width_m)

    def fitting_per_row(self, half_width_m: float) -> int:
        """Robots that fit in one row across a course of half width ``half_width_m`` (metres).

        ``floor(2 * half_width_m / spacing_m)``, at least 1.
        """
        # The small tolerance keeps 10 m / 2 m at 5 despite rounding.
        return max(1, math.floor(2.0 * half_width_m / self.spacing_m + 1e-9))


def expanded_name_width(count: int) -> int:
    """Digits in the names of a group of ``count`` robots: width of ``count - 1``, at least 2."""
    return max(2, len(str(count - 1)))


@dataclass(frozen=True, slots=True, kw_only=True)
class ResolvedRobot:
    """One robot of the team with everything it needs, after groups are expanded.

    Attributes:
        name: Unique robot name, e.g. ``"scouts-03"``.
        group: Name of the group it came from, or its own name for a single robot.
        type_name: Name of its robot type, e.g. ``"diff_drive"``.
        type: Its robot type with the group's or robot's limit overrides applied. Robots of
            one group share one instance.
        backend: Name of the backend that drives it.
        start: Its start pose, or ``None`` to be placed by the spawn rows.
        options: Backend-specific options (read-only; shared by the robots of a group).
        devices: The device behind each joint (hardware robots only), by joint name.
        pose_source: ``"odometry"`` or ``"external"`` (hardware robots only).
    """

    name: str
    group: str
    type_name: str
    type: RobotTypeConfig
    backend: str
    start: StartPose | None
    options: Mapping[str, Any]
    devices: Mapping[str, DeviceConfig] = field(default_factory=lambda: MappingProxyType({}))
    pose_source: str = "odometry"


class FaultConfig(ConfigModel):
    """A fault injected into one robot at a given time (simulated backends).

    Dry runs use it to show fault isolation: at ``at_s`` the robot is marked faulted with
    ``reason``, its drive stops, and the rest of the group goes on.
    """

    robot: str = Field(min_length=1, description="name of the robot that fails")
    at_s: float = Field(ge=0, description="plant time of the failure, in seconds")
    reason: str = Field(
        default="injected fault", min_length=1, description="why it failed, as reported"
    )
