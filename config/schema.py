"""The schema of a team file: what a user may write, with units, bounds and cross-field rules.

A team file (TOML) names the course the group follows, the rates of the control loop, the
navigation parameters, where robots start, the robot types, and the robots themselves, as
groups (``count`` robots of one type, named ``<group>-00``, ``<group>-01``, …) or single
robots. Every model here is frozen and forbids unknown keys; every float must be finite.
Values are checked strictly: a string is never taken for a number (``count = "10"`` is an
error, not 10).

The loader (:mod:`herdsman.config.loader`) reads the file, resolves ``course = { file = … }`` and
merges the shipped robot types before these models see the data; :func:`validate_team` turns
pydantic's errors into a :class:`~herdsman.config.errors.ConfigError` that names the file, the group
or robot, and the key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Final, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from herdsman.config._messages import (
    Loc,
    custom_error,
    describe,
    is_finite_number,
    quote_name,
    rule_error,
    show,
    suggestion,
    toml_key,
    translate,
    unknown_key_message,
)
from herdsman.config.errors import ConfigError, Problem
from herdsman.config.hardware import (
    CAN_PROTOCOLS,
    DEVICE_ID_RANGES,
    HARDWARE_BACKEND,
    BusConfig,
    DeviceConfig,
    HardwareConfig,
)

__all__ = [
    "MAX_GROUP_COUNT",
    "MAX_OBSTACLE_POINTS",
    "OBSTACLE_SHAPES",
    "AvoidanceConfig",
    "CharacterConfig",
    "CircleObstacleConfig",
    "CourseConfig",
    "FaultConfig",
    "GroupConfig",
    "LimitsOverride",
    "NavigationConfig",
    "ObstacleConfig",
    "PolygonObstacleConfig",
    "RatesConfig",
    "ResolvedRobot",
    "RobotConfig",
    "RobotTypeConfig",
    "SpawnConfig",
    "StartPose",
    "TeamConfig",
    "expanded_name_width",
    "validate_team",
]

MAX_GROUP_COUNT: Final = 1_000_000
"""Most robots one group may have."""

_MULTIPLE_TOLERANCE: Final = 1e-9
"""Relative tolerance when checking that one rate is an integer multiple of another."""

_NAME_PATTERN: Final = re.compile(r"[A-Za-z0-9_-]+")
_NAME_RULE: Final = "letters, digits, '_' or '-' only, at least one"
_MAX_POINT_PROBLEMS: Final = 5


def _check_name(value: str) -> str:
    if _NAME_PATTERN.fullmatch(value) is None:
        raise custom_error(f"must be {_NAME_RULE}; got {show(value)}")
    return value


Name = Annotated[str, AfterValidator(_check_name)]
"""A group, robot or type name: ``[A-Za-z0-9_-]+``."""


class _Model(BaseModel):
    """Shared configuration: frozen, unknown keys are errors, strict types, finite floats."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class RatesConfig(_Model):
    """How often each part of the control loop runs.

    ``control_hz`` must be an integer multiple of ``navigation_hz`` and of ``telemetry_hz``
    (the loop is phase-locked: navigation and telemetry run on every k-th control tick), and
    one physics step may not be longer than one control period.
    """

    navigation_hz: float = Field(
        default=10.0, gt=0, description="navigation rate in Hz (desired velocities)"
    )
    control_hz: float = Field(
        default=100.0, gt=0, description="locomotion and joint control rate in Hz"
    )
    telemetry_hz: float = Field(default=10.0, gt=0, description="telemetry rate in Hz")
    physics_step_s: float = Field(
        default=0.005, gt=0, description="simulated physics step in seconds"
    )

    @model_validator(mode="after")
    def _rates_fit_together(self) -> RatesConfig:
        problems: list[tuple[Loc, str]] = []
        for other in ("navigation_hz", "telemetry_hz"):
            base = float(getattr(self, other))
            ratio = self.control_hz / base
            nearest = round(ratio)
            if nearest < 1 or abs(ratio - nearest) > _MULTIPLE_TOLERANCE * ratio:
                candidates = sorted({max(1, math.floor(ratio)), max(1, math.ceil(ratio))})
                tries = " or ".join(repr(round(k * base, 9)) for k in candidates)
                problems.append(
                    (
                        ("control_hz",),
                        f"must be an integer multiple of {other} ({base!r}); "
                        f"got {self.control_hz!r} (try {tries})",
                    )
                )
        control_period_s = 1.0 / self.control_hz
        if self.physics_step_s > control_period_s * (1.0 + _MULTIPLE_TOLERANCE):
            problems.append(
                (
                    ("physics_step_s",),
                    f"must be at most the control period 1 / control_hz "
                    f"({control_period_s:.6g} s); got {self.physics_step_s!r}",
                )
            )
        if problems:
            raise rule_error(problems)
        return self


Point = tuple[float, float] | tuple[float, float, float]
"""A course control point: x, y and optionally elevation z, in metres."""


class CourseConfig(_Model):
    """The path the group follows: a Catmull-Rom centre line and a half width.

    The centre line passes through every control point in order; a closed course joins the
    last point back to the first (do not repeat the first point at the end). Robots stay
    within ``half_width_m`` of the centre line.
    """

    name: str = Field(default="course", min_length=1, description="course name, for logs")
    closed: bool = Field(
        default=False, description="whether the path joins its last point back to its first"
    )
    half_width_m: float = Field(
        default=5.0, gt=0, description="distance from the centre line to each edge in metres"
    )
    points_m: list[Point] = Field(
        description=(
            "control points of the centre line in metres, "
            "e.g. points_m = [[0, 0], [10, 0], [20, 5]] ([x, y] or [x, y, z])"
        ),
    )

    @field_validator("points_m", mode="before")
    @classmethod
    def _points_are_numbers(cls, value: object) -> list[tuple[float, ...]]:
        if not isinstance(value, list | tuple):
            raise custom_error(
                f"must be an array of points [x, y] or [x, y, z] in metres; got {describe(value)}"
            )
        points: list[tuple[float, ...]] = []
        problems: list[tuple[Loc, str]] = []
        for index, point in enumerate(value):
            if not isinstance(point, list | tuple) or len(point) not in (2, 3):
                problems.append(
                    ((index,), f"must be a point [x, y] or [x, y, z] in metres; got {show(point)}")
                )
            elif not all(is_finite_number(coordinate) for coordinate in point):
                problems.append(
                    ((index,), f"coordinates must be finite numbers in metres; got {show(point)}")
                )
            else:
                points.append(tuple(float(coordinate) for coordinate in point))
        if len(problems) > _MAX_POINT_PROBLEMS:
            hidden = len(problems) - _MAX_POINT_PROBLEMS
            problems = problems[:_MAX_POINT_PROBLEMS]
            problems.append(((), f"and {hidden} more bad points"))
        if problems:
            raise rule_error(problems)
        return points

    @model_validator(mode="after")
    def _enough_distinct_points(self) -> CourseConfig:
        needed = 3 if self.closed else 2
        if len(self.points_m) < needed:
            kind = "a closed" if self.closed else "an open"
            raise rule_error(
                [
                    (
                        ("points_m",),
                        f"{kind} course needs at least {needed} points; got {len(self.points_m)}",
                    )
                ]
            )
        points = self.points_xyz_m()
        problems: list[tuple[Loc, str]] = []
        for index in range(1, len(points)):
            if points[index] == points[index - 1]:
                problems.append(
                    (
                        ("points_m", index),
                        f"repeats the point before it ({show(list(self.points_m[index]))}); "
                        "consecutive points must differ",
                    )
                )
        if self.closed and points[-1] == points[0]:
            problems.append(
                (
                    ("points_m", len(points) - 1),
                    "repeats the first point; a closed course joins its last point to its "
                    "first by itself, so drop the last point",
                )
            )
        if problems:
            raise rule_error(problems)
        return self

    def points_xyz_m(self) -> list[tuple[float, float, float]]:
        """Control points with elevation filled in: ``(x, y, z)`` in metres, z = 0 if absent."""
        return [
            (point[0], point[1], point[2] if len(point) == 3 else 0.0) for point in self.points_m
        ]


MAX_HERD_NEIGHBOURS: Final = 64
"""Most neighbours a robot may herd with (``navigation.herding.n_neighbours``)."""


class HerdingConfig(_Model):
    """Herding: keep a spacing D from the visible neighbours (``[navigation.herding]``).

    Each robot looks at its ``n_neighbours`` nearest neighbours within ``view_radius_m`` and
    the field of view, wants to stand ``spacing_m`` from each, and steers toward that
    herding position by the paper's PD law ``atan2(ẏ + kp·e_y + kd·ė_y, ẋ + kp·e_x +
    kd·ė_x)``; its speed is the nominal speed plus ``speed_gain_per_s`` times the error
    along its heading. See :mod:`herdsman.controller.navigation.herding`. ``spacing_m`` must be less
    than ``view_radius_m``.
    """

    enabled: bool = Field(default=True, description="whether robots herd at all")
    spacing_m: float = Field(
        default=2.0, gt=0, description="desired distance D to each visible neighbour, in m"
    )
    n_neighbours: int = Field(
        default=6,
        ge=1,
        le=MAX_HERD_NEIGHBOURS,
        description=f"most neighbours a robot herds with, 1 to {MAX_HERD_NEIGHBOURS}",
    )
    view_radius_m: float = Field(
        default=5.0, gt=0, description="farthest distance at which a neighbour is seen, in m"
    )
    fov_deg: float = Field(
        default=360.0,
        gt=0,
        le=360,
        description="full angle of the forward field of view, in degrees (360: all round)",
    )
    kp_per_s: float = Field(
        default=1.0, ge=0, description="proportional gain of the herding PD law, in 1/s"
    )
    kd: float = Field(
        default=1.0, ge=0, description="derivative gain of the herding PD law (dimensionless)"
    )
    weight: float = Field(
        default=1.0, ge=0, description="weight of the herding vote relative to path following"
    )
    velocity_matching_weight: float = Field(
        default=0.5,
        ge=0,
        description="weight of the vote to go the neighbours' way (0: off)",
    )
    speed_gain_per_s: float = Field(
        default=0.5,
        ge=0,
        description="speed change per metre of herding error along the heading, in 1/s",
    )
    same_group_only: bool = Field(
        default=True, description="herd only with robots of the same group"
    )

    @model_validator(mode="after")
    def _spacing_within_view(self) -> HerdingConfig:
        if self.spacing_m >= self.view_radius_m:
            raise rule_error(
                [
                    (
                        ("spacing_m",),
                        f"must be less than view_radius_m ({self.view_radius_m!r}), or no "
                        f"robot sees a neighbour at that distance; got {self.spacing_m!r}",
                    )
                ]
            )
        return self


class NavigationConfig(_Model):
    """Parameters of the navigation controller (one desired velocity per robot)."""

    nominal_speed_m_s: float = Field(
        default=1.0, gt=0, description="speed the group travels at when unhindered, in m/s"
    )
    lookahead_s: float = Field(
        default=2.0, gt=0, description="how far ahead along the path a robot aims, in seconds"
    )
    edge_margin_m: float = Field(
        default=1.0,
        ge=0,
        description="distance inside the edge at which a robot starts steering back, in metres",
    )
    heading_gain_per_s: float = Field(
        default=2.0,
        gt=0,
        description="yaw rate per radian of heading error used by locomotion, in 1/s",
    )
    keep_lane: bool = Field(
        default=True,
        description="follow the course at each robot's own lateral offset (true) or "
        "converge onto the centre line (false)",
    )
    herding: HerdingConfig = Field(
        default_factory=HerdingConfig,
        description="herding with the visible neighbours ([navigation.herding] table)",
    )


ARTICULATED_EFFORT_JOINTS: Final[Mapping[str, tuple[str, ...]]] = {
    "hopper": ("hip_roll", "hip_pitch", "leg", "yaw_wheel"),
    "bicycle": ("steer", "leg_left", "leg_right", "lean"),
}
"""Joints of the articulated models that take an effort (``controller.robot_models`` has
the full layouts; config imports nothing from the project, a test keeps the two equal)."""
ARTICULATED_SENSED_JOINTS: Final[Mapping[str, tuple[str, ...]]] = {"bicycle": ("crank",)}
"""Joints of the articulated models that are sensed only."""


class RobotTypeConfig(_Model):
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


class LimitsOverride(_Model):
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


class StartPose(_Model):
    """Where a single robot starts, in the world frame."""

    x_m: float = Field(description="x position in metres")
    y_m: float = Field(description="y position in metres")
    yaw_rad: float = Field(default=0.0, description="heading in radians, counter-clockwise from +x")
    z_m: float = Field(default=0.0, description="height in metres")


class GroupConfig(_Model):
    """``count`` robots of one type, named ``<name>-00``, ``<name>-01``, ….

    Names are zero-padded to the width of ``count - 1``, at least two digits: a group of 3
    gives ``scouts-00 … scouts-02``, a group of 150 gives ``herd-000 … herd-149``.
    """

    name: Name = Field(
        description=f"group name ({_NAME_RULE}); robots are named <name>-00, <name>-01, …"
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
    options: dict[str, Any] = Field(
        default_factory=dict, description="backend-specific options, passed through unchecked"
    )

    def robot_name(self, index: int) -> str:
        """Name of robot ``index`` (0-based) of this group, e.g. ``"scouts-02"``."""
        return f"{self.name}-{index:0{expanded_name_width(self.count)}d}"


class RobotConfig(_Model):
    """One robot on its own; its group is its own name."""

    name: Name = Field(description=f"robot name ({_NAME_RULE})")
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
    options: dict[str, Any] = Field(
        default_factory=dict, description="backend-specific options, passed through unchecked"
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


class SpawnConfig(_Model):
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
        return _fitting_per_row(half_width_m, self.spacing_m)


def _fitting_per_row(half_width_m: float, spacing_m: float) -> int:
    # The small tolerance keeps 10 m / 2 m at 5 despite rounding.
    return max(1, math.floor(2.0 * half_width_m / spacing_m + 1e-9))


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


_COURSE_FORMS: Final = (
    'file = "<name of a shipped course or a path relative to this file>" alone, '
    "or an inline course: points_m = [[x, y], …] with optional name, closed, half_width_m"
)


class FaultConfig(_Model):
    """A fault injected into one robot at a given time (simulated backends).

    Dry runs use it to show fault isolation: at ``at_s`` the robot is marked faulted with
    ``reason``, its drive stops, and the rest of the group goes on.
    """

    robot: str = Field(min_length=1, description="name of the robot that fails")
    at_s: float = Field(ge=0, description="plant time of the failure, in seconds")
    reason: str = Field(
        default="injected fault", min_length=1, description="why it failed, as reported"
    )


OBSTACLE_SHAPES: Final = ("circle", "polygon", "character")
"""The ``shape`` of an ``[[obstacles]]`` table."""

MAX_OBSTACLE_POINTS: Final = 256
"""Most points of one polygon or character track."""

_SHAPE_HELP: Final = (
    "the kind of obstacle: 'circle' (centre_m, radius_m), 'polygon' (points_m) or "
    "'character' (waypoints_m, speed_m_s, radius_m)"
)


def _xy_point(value: object) -> tuple[float, float] | str:
    """``value`` as an ``(x, y)`` point in metres, or why it is not one."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        return f"must be a point [x, y] in metres; got {show(value)}"
    if not all(is_finite_number(coordinate) for coordinate in value):
        return f"coordinates must be finite numbers in metres; got {show(value)}"
    return (float(value[0]), float(value[1]))


def _one_xy_point(value: object) -> tuple[float, float]:
    point = _xy_point(value)
    if isinstance(point, str):
        raise custom_error(point)
    return point


def _xy_points(value: object) -> list[tuple[float, float]]:
    """An array of ``[x, y]`` points, each bad point located by its index."""
    if not isinstance(value, list | tuple):
        raise custom_error(f"must be an array of points [x, y] in metres; got {describe(value)}")
    if len(value) > MAX_OBSTACLE_POINTS:
        raise custom_error(f"must have at most {MAX_OBSTACLE_POINTS} points; got {len(value)}")
    points: list[tuple[float, float]] = []
    problems: list[tuple[Loc, str]] = []
    for index, item in enumerate(value):
        point = _xy_point(item)
        if isinstance(point, str):
            problems.append(((index,), point))
        else:
            points.append(point)
    if len(problems) > _MAX_POINT_PROBLEMS:
        hidden = len(problems) - _MAX_POINT_PROBLEMS
        problems = problems[:_MAX_POINT_PROBLEMS]
        problems.append(((), f"and {hidden} more bad points"))
    if problems:
        raise rule_error(problems)
    return points


def _repeated_points(
    key: str, points: Sequence[tuple[float, float]], *, closing: str | None
) -> list[tuple[Loc, str]]:
    """Consecutive repeats; with ``closing``, also the last point repeating the first."""
    problems: list[tuple[Loc, str]] = []
    for index in range(1, len(points)):
        if points[index] == points[index - 1]:
            problems.append(
                (
                    (key, index),
                    f"repeats the point before it ({show(list(points[index]))}); "
                    "consecutive points must differ",
                )
            )
    if closing is not None and len(points) > 2 and points[-1] == points[0]:
        problems.append(((key, len(points) - 1), f"repeats the first point; {closing}"))
    return problems


def _turn(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """Cross product (a − o) × (b − o): > 0 if o → a → b turns left, 0 if collinear."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _in_box(a: tuple[float, float], b: tuple[float, float], p: tuple[float, float]) -> bool:
    """Whether p lies in the bounding box of segment ab."""
    x_inside = min(a[0], b[0]) <= p[0] <= max(a[0], b[0])
    return x_inside and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def _segments_meet(
    a: tuple[float, float],
    b: tuple[float, float],
    c: tuple[float, float],
    d: tuple[float, float],
) -> bool:
    """Whether segments ab and cd share any point (crossing or touching)."""
    d1, d2 = _turn(c, d, a), _turn(c, d, b)
    d3, d4 = _turn(a, b, c), _turn(a, b, d)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return (
        (d1 == 0 and _in_box(c, d, a))
        or (d2 == 0 and _in_box(c, d, b))
        or (d3 == 0 and _in_box(a, b, c))
        or (d4 == 0 and _in_box(a, b, d))
    )


def _first_self_crossing(points: Sequence[tuple[float, float]]) -> tuple[int, int] | None:
    """Edges ``i < j`` of a closed polygon that meet other than at a shared corner.

    Edge k runs from point k to point k + 1 (the last edge back to point 0). Neighbouring
    edges share a corner and may not fold back onto each other.
    """
    v = len(points)
    for i in range(v):
        a, b = points[i], points[(i + 1) % v]
        for j in range(i + 1, v):
            c, d = points[j], points[(j + 1) % v]
            if j == i + 1:  # b == c: folds back if a, b, d are collinear with d behind b
                dot = (b[0] - a[0]) * (d[0] - b[0]) + (b[1] - a[1]) * (d[1] - b[1])
                if _turn(a, b, d) == 0 and dot < 0:
                    return i, j
            elif i == 0 and j == v - 1:  # d == a
                dot = (a[0] - c[0]) * (b[0] - a[0]) + (a[1] - c[1]) * (b[1] - a[1])
                if _turn(c, a, b) == 0 and dot < 0:
                    return i, j
            elif _segments_meet(a, b, c, d):
                return i, j
    return None


class CircleObstacleConfig(_Model):
    """A static circular obstacle (``shape = "circle"``)."""

    shape: Literal["circle"] = Field(description=_SHAPE_HELP)
    name: str | None = Field(
        default=None, min_length=1, description="obstacle name, for errors, logs and plots"
    )
    centre_m: tuple[float, float] = Field(description="centre [x, y] in metres")
    radius_m: float = Field(gt=0, description="radius in metres")

    @field_validator("centre_m", mode="before")
    @classmethod
    def _centre_is_a_point(cls, value: object) -> tuple[float, float]:
        return _one_xy_point(value)


class PolygonObstacleConfig(_Model):
    """A static polygon obstacle (``shape = "polygon"``), convex or not.

    The last point joins the first (do not repeat it); edges may meet only at their shared
    corners, and the polygon must enclose an area.
    """

    shape: Literal["polygon"] = Field(description=_SHAPE_HELP)
    name: str | None = Field(
        default=None, min_length=1, description="obstacle name, for errors, logs and plots"
    )
    points_m: list[tuple[float, float]] = Field(
        description="corners [[x, y], …] in metres, at least 3, in either winding"
    )

    @field_validator("points_m", mode="before")
    @classmethod
    def _points_are_points(cls, value: object) -> list[tuple[float, float]]:
        return _xy_points(value)

    @model_validator(mode="after")
    def _simple_polygon(self) -> PolygonObstacleConfig:
        points = self.points_m
        if len(points) < 3:
            raise rule_error(
                [(("points_m",), f"a polygon needs at least 3 points; got {len(points)}")]
            )
        problems = _repeated_points(
            "points_m",
            points,
            closing="a polygon joins its last point to its first by itself, so drop the last point",
        )
        if problems:
            raise rule_error(problems)
        # Consecutive points differ, so points 0 and 1 fix a line. A simple polygon off
        # that line has an area; the crossing check below finds every other degenerate one.
        if all(_turn(points[0], points[1], point) == 0 for point in points[2:]):
            raise rule_error([(("points_m",), "encloses no area: the points lie on one line")])
        crossing = _first_self_crossing(points)
        if crossing is not None:
            i, j = crossing
            v = len(points)
            raise rule_error(
                [
                    (
                        ("points_m", j),
                        f"the edge from points_m[{j}] to points_m[{(j + 1) % v}] meets the "
                        f"edge from points_m[{i}] to points_m[{(i + 1) % v}]; a polygon's "
                        "edges may meet only at their shared corners",
                    )
                ]
            )
        return self


class CharacterConfig(_Model):
    """A scripted moving obstacle (``shape = "character"``), standing in for a user-driven one.

    It starts at the first waypoint at time 0 and drives from waypoint to waypoint at
    ``speed_m_s``; with ``loop`` it drives from the last waypoint back to the first and
    round again (a last waypoint equal to the first closes the loop itself), else it stops
    at the last. Its position is a function of plant time only.
    """

    shape: Literal["character"] = Field(description=_SHAPE_HELP)
    name: str | None = Field(
        default=None, min_length=1, description="obstacle name, for errors, logs and plots"
    )
    radius_m: float = Field(gt=0, description="footprint radius in metres")
    waypoints_m: list[tuple[float, float]] = Field(
        description="points [[x, y], …] in metres it drives through, at least 2"
    )
    speed_m_s: float = Field(gt=0, description="speed along the waypoints in m/s")
    loop: bool = Field(
        default=True, description="drive from the last waypoint back to the first, for ever"
    )

    @field_validator("waypoints_m", mode="before")
    @classmethod
    def _waypoints_are_points(cls, value: object) -> list[tuple[float, float]]:
        return _xy_points(value)

    @model_validator(mode="after")
    def _distinct_waypoints(self) -> CharacterConfig:
        if len(self.waypoints_m) < 2:
            raise rule_error(
                [
                    (
                        ("waypoints_m",),
                        f"a character needs at least 2 waypoints; got {len(self.waypoints_m)}",
                    )
                ]
            )
        # A track may come back to its start ([a, b, a]): a real waypoint, not a repeat.
        problems = _repeated_points("waypoints_m", self.waypoints_m, closing=None)
        if problems:
            raise rule_error(problems)
        return self


ObstacleConfig = Annotated[
    CircleObstacleConfig | PolygonObstacleConfig | CharacterConfig,
    Field(discriminator="shape"),
]
"""One ``[[obstacles]]`` table; ``shape`` says which kind."""

_OBSTACLE_MODELS: Final[Mapping[str, type[_Model]]] = {
    "circle": CircleObstacleConfig,
    "polygon": PolygonObstacleConfig,
    "character": CharacterConfig,
}


class AvoidanceConfig(_Model):
    """How robots avoid obstacles and robots of other groups (``[avoidance]``).

    A robot steers around an obstacle once its clearance (the distance from its footprint
    to the obstacle) is below ``influence_m``, or will be within ``lookahead_s`` at its
    current velocity; the vote has ``weight`` (relative to path following) at contact. See
    :mod:`herdsman.controller.navigation.obstacles`.
    """

    influence_m: float = Field(
        default=1.5,
        gt=0,
        description="clearance in metres below which a robot steers away from an obstacle",
    )
    weight: float = Field(
        default=2.0,
        ge=0,
        description="weight of the avoidance vote at contact, relative to path following (1)",
    )
    lookahead_s: float = Field(
        default=1.0,
        ge=0,
        description="how far ahead in time a robot checks its course for obstacles, in s",
    )
    avoid_other_groups: bool = Field(
        default=True, description="steer around robots of other groups as moving obstacles"
    )
    mate_clearance_m: float = Field(
        default=0.4,
        ge=0,
        description=(
            "clearance in metres below which a robot also steers away from a herd mate "
            "(0: never; herding keeps the spacing, this stops contact in a squeeze)"
        ),
    )


class TeamConfig(_Model):
    """A whole team: course, rates, navigation, spawn rows, robot types and robots.

    Build one with :func:`herdsman.config.load_team` (from a file) or
    :func:`herdsman.config.team_from_dict`;
    both resolve the course and merge the shipped robot types into :attr:`types`.
    Validating a ``TeamConfig`` directly checks the same rules but merges nothing.

    Rules across fields: at least one group or robot; every ``type`` is a key of
    :attr:`types`; limit overrides only lower a type's limits; group names are unique and
    robot names are unique across expanded groups and single robots; spawn rows fit the
    course; ``navigation.edge_margin_m`` is less than the course's half width; obstacle
    names are unique.
    """

    name: str = Field(min_length=1, description="team name, for logs and telemetry")
    description: str = Field(default="", description="a few words about the team")
    seed: int = Field(default=0, ge=0, description="random seed of the run, an integer ≥ 0")
    duration_s: float = Field(default=60.0, gt=0, description="length of a run in seconds")
    rates: RatesConfig = Field(default_factory=RatesConfig, description="loop rates")
    course: CourseConfig = Field(description=f"the course: {_COURSE_FORMS}")
    navigation: NavigationConfig = Field(
        default_factory=NavigationConfig, description="navigation parameters"
    )
    spawn: SpawnConfig = Field(
        default_factory=SpawnConfig, description="where robots without a start pose begin"
    )
    types: dict[Name, RobotTypeConfig] = Field(
        default_factory=dict, description="robot types by name ([types.NAME] tables)"
    )
    groups: list[GroupConfig] = Field(
        default_factory=list, description="groups of robots ([[groups]] tables)"
    )
    robots: list[RobotConfig] = Field(
        default_factory=list, description="single robots ([[robots]] tables)"
    )
    faults: list[FaultConfig] = Field(
        default_factory=list, description="scheduled fault injection ([[faults]] tables)"
    )
    obstacles: list[ObstacleConfig] = Field(
        default_factory=list,
        description="static and moving obstacles ([[obstacles]] tables with a shape)",
    )
    avoidance: AvoidanceConfig = Field(
        default_factory=AvoidanceConfig,
        description="how robots avoid obstacles and other groups ([avoidance] table)",
    )
    buses: list[BusConfig] = Field(
        default_factory=list,
        description="buses of the hardware robots ([[buses]] tables: name, protocol, port)",
    )
    hardware: HardwareConfig = Field(
        default_factory=HardwareConfig,
        description="safety settings of the hardware robots ([hardware] table)",
    )

    _source_path: Path | None = PrivateAttr(default=None)

    @property
    def source_path(self) -> Path | None:
        """The file the team was loaded from, or ``None`` if it was built in memory."""
        return self._source_path

    @property
    def robot_count(self) -> int:
        """Number of robots after groups are expanded."""
        return sum(group.count for group in self.groups) + len(self.robots)

    @model_validator(mode="after")
    def _team_rules(self) -> TeamConfig:
        problems = _team_problems(self)
        if problems:
            raise rule_error(problems)
        return self

    def resolved_robots(self) -> list[ResolvedRobot]:
        """Every robot in file order: groups expanded in their order, then single robots.

        Each robot's type has its group's or its own limit overrides applied. Computed on
        each call, in time linear in the number of robots (100,000 robots take well under a
        second).
        """
        resolved: list[ResolvedRobot] = []
        for group in self.groups:
            robot_type = _apply_limits(self.types[group.type], group.limits)
            options = MappingProxyType(group.options)
            width = expanded_name_width(group.count)
            prefix = group.name
            resolved.extend(
                ResolvedRobot(
                    name=f"{prefix}-{index:0{width}d}",
                    group=prefix,
                    type_name=group.type,
                    type=robot_type,
                    backend=group.backend,
                    start=None,
                    options=options,
                )
                for index in range(group.count)
            )
        for robot in self.robots:
            resolved.append(
                ResolvedRobot(
                    name=robot.name,
                    group=robot.name,
                    type_name=robot.type,
                    type=_apply_limits(self.types[robot.type], robot.limits),
                    backend=robot.backend,
                    start=robot.start,
                    options=MappingProxyType(robot.options),
                    devices=MappingProxyType(robot.devices),
                    pose_source=robot.pose_source,
                )
            )
        return resolved

    def with_overrides(
        self, *, duration_s: float | None = None, seed: int | None = None
    ) -> TeamConfig:
        """A copy with command-line overrides applied, validated like the file.

        Args:
            duration_s: New run length in seconds (> 0), or ``None`` to keep it.
            seed: New random seed (≥ 0), or ``None`` to keep it.

        Returns:
            The new team; :attr:`source_path` is kept.

        Raises:
            ConfigError: an override breaks the schema, e.g. a negative duration.
        """
        data: dict[str, Any] = {name: getattr(self, name) for name in type(self).model_fields}
        if duration_s is not None:
            data["duration_s"] = duration_s
        if seed is not None:
            data["seed"] = seed
        path = self.source_path if self.source_path is not None else Path("<team>")
        return validate_team(data, path=path, source_path=self.source_path)


def _apply_limits(robot_type: RobotTypeConfig, limits: LimitsOverride) -> RobotTypeConfig:
    given = limits.given()
    # Values were checked when the team was validated: each override lowers a valid limit.
    return robot_type.model_copy(update=given) if given else robot_type


def _type_problems(
    team: TeamConfig, loc: Loc, type_name: str, limits: LimitsOverride
) -> list[tuple[Loc, str]]:
    robot_type = team.types.get(type_name)
    if robot_type is None:
        known = ", ".join(sorted(team.types)) or "none"
        return [
            (
                (*loc, "type"),
                f"unknown robot type {quote_name(type_name)};"
                f"{suggestion(type_name, team.types)} known types: {known} "
                f"(or define it in a [types.{toml_key(type_name)}] table)",
            )
        ]
    problems: list[tuple[Loc, str]] = []
    for key, value in limits.given().items():
        type_value = getattr(robot_type, key)
        if value > type_value:
            problems.append(
                (
                    (*loc, "limits", key),
                    f"may only lower the limit of type {quote_name(type_name)} "
                    f"({key} = {type_value!r}); got {value!r}",
                )
            )
    return problems


def _team_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    problems: list[tuple[Loc, str]] = []
    if not team.groups and not team.robots:
        problems.append(
            (
                ("groups",),
                "a team needs at least one robot: add a [[groups]] table "
                "(name, type, count) or a [[robots]] table (name, type)",
            )
        )
    group_index: dict[str, int] = {}
    for index, group in enumerate(team.groups):
        loc: Loc = ("groups", index)
        first = group_index.setdefault(group.name, index)
        if first != index:
            problems.append(
                (
                    (*loc, "name"),
                    f"'{group.name}' is already the name of group #{first + 1} (this is group "
                    f"#{index + 1}); group names must be unique",
                )
            )
        problems.extend(_type_problems(team, loc, group.type, group.limits))
    robot_index: dict[str, int] = {}
    for index, robot in enumerate(team.robots):
        loc = ("robots", index)
        problems.extend(_type_problems(team, loc, robot.type, robot.limits))
        clash = _robot_name_clash(team, index, robot.name, robot_index, group_index)
        if clash is not None:
            problems.append(((*loc, "name"), clash))
        robot_index.setdefault(robot.name, index)
    problems.extend(_spawn_problems(team))
    problems.extend(_fault_problems(team))
    problems.extend(_obstacle_problems(team))
    problems.extend(_hardware_problems(team))
    margin_m = team.navigation.edge_margin_m
    if margin_m >= team.course.half_width_m:
        problems.append(
            (
                ("navigation", "edge_margin_m"),
                f"must be less than the course's half_width_m ({team.course.half_width_m!r}); "
                f"got {margin_m!r}",
            )
        )
    return problems


def _robot_name_clash(
    team: TeamConfig,
    index: int,
    name: str,
    earlier: Mapping[str, int],
    group_index: Mapping[str, int],
) -> str | None:
    """Why single robot ``index`` may not be called ``name``, or ``None`` if it may.

    Checks names without expanding groups: a group's robots are ``<group>-<digits>``.
    """
    if name in earlier:
        return (
            f"'{name}' is already the name of robot #{earlier[name] + 1} (this is robot "
            f"#{index + 1}); robot names must be unique"
        )
    if name in group_index:
        return (
            f"'{name}' is the name of group '{name}'; a single robot is its own group, "
            "so its name must differ from every group's"
        )
    prefix, dash, suffix = name.rpartition("-")
    if not dash or prefix not in group_index or not (suffix.isascii() and suffix.isdigit()):
        return None
    group = team.groups[group_index[prefix]]
    if len(suffix) == expanded_name_width(group.count) and int(suffix) < group.count:
        return (
            f"robot name '{name}' is also robot #{int(suffix) + 1} of group '{group.name}' "
            f"(which expands to {group.robot_name(0)} … {group.robot_name(group.count - 1)})"
        )
    return None


def _hardware_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    """Hardware robots list their devices; devices name existing buses; ids are unique."""
    problems: list[tuple[Loc, str]] = []
    bus_index: dict[str, int] = {}
    for index, bus in enumerate(team.buses):
        is_can = bus.protocol in CAN_PROTOCOLS
        if is_can and bus.interface is None:
            problems.append(
                (
                    ("buses", index, "interface"),
                    f"required for protocol '{bus.protocol}': the python-can interface, e.g. "
                    "'socketcan', 'pcan' or 'virtual' (it is never read from the environment)",
                )
            )
        elif not is_can and bus.interface is not None:
            problems.append(
                (
                    ("buses", index, "interface"),
                    f"only for CAN protocols; a '{bus.protocol}' bus has no python-can "
                    "interface, so remove this key",
                )
            )
        first = bus_index.setdefault(bus.name, index)
        if first != index:
            problems.append(
                (
                    ("buses", index, "name"),
                    f"'{bus.name}' is already the name of bus #{first + 1}; bus names must be "
                    "unique",
                )
            )
    for index, group in enumerate(team.groups):
        if group.backend == HARDWARE_BACKEND:
            problems.append(
                (
                    ("groups", index, "backend"),
                    "a group cannot be 'hardware': each hardware robot has its own devices, "
                    "so list it in a [[robots]] table with [robots.devices.<joint>] tables",
                )
            )
    used: dict[tuple[str, int, int], str] = {}
    known_buses = ", ".join(repr(name) for name in bus_index) or "none (add a [[buses]] table)"
    for index, robot in enumerate(team.robots):
        loc: Loc = ("robots", index)
        if robot.backend != HARDWARE_BACKEND:
            if robot.devices:
                problems.append(
                    (
                        (*loc, "devices"),
                        f"only for backend 'hardware'; this robot's backend is "
                        f"'{robot.backend}', so remove its devices or set backend = 'hardware'",
                    )
                )
            continue
        if not robot.devices:
            problems.append(
                (
                    (*loc, "devices"),
                    "a 'hardware' robot needs a [robots.devices.<joint>] table (bus, id) for "
                    "each of its joints",
                )
            )
        for joint, device in robot.devices.items():
            bus_of_device = team.buses[bus_index[device.bus]] if device.bus in bus_index else None
            if bus_of_device is not None:
                low, high = DEVICE_ID_RANGES[bus_of_device.protocol]
                if not low <= device.id <= high:
                    problems.append(
                        (
                            (*loc, "devices", joint, "id"),
                            f"must be {low} to {high} on a '{bus_of_device.protocol}' bus "
                            f"('{device.bus}'); got {device.id}",
                        )
                    )
            if device.bus not in bus_index:
                problems.append(
                    (
                        (*loc, "devices", joint, "bus"),
                        f"no bus is called '{device.bus}';{suggestion(device.bus, bus_index)} "
                        f"buses: {known_buses}",
                    )
                )
                continue
            key = (device.bus, device.id, device.channel)
            other = used.setdefault(key, f"{robot.name}.{joint}")
            if other != f"{robot.name}.{joint}":
                axis = f" channel {device.channel}" if device.channel else ""
                problems.append(
                    (
                        (*loc, "devices", joint, "id"),
                        f"id {device.id}{axis} on bus '{device.bus}' is already used by "
                        f"{other}; a device (and axis) may drive one joint only",
                    )
                )
    return problems


def _obstacle_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    problems: list[tuple[Loc, str]] = []
    first_with: dict[str, int] = {}
    for index, obstacle in enumerate(team.obstacles):
        if obstacle.name is None:
            continue
        first = first_with.setdefault(obstacle.name, index)
        if first != index:
            problems.append(
                (
                    ("obstacles", index, "name"),
                    f"{quote_name(obstacle.name)} is already the name of obstacle #{first + 1} "
                    f"(this is obstacle #{index + 1}); obstacle names must be unique",
                )
            )
    return problems


def _fault_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    if not team.faults:
        return []
    names = {robot.name for robot in team.robots}
    groups = {group.name: group for group in team.groups}
    problems: list[tuple[Loc, str]] = []
    for index, fault in enumerate(team.faults):
        if fault.robot in names:
            continue
        prefix, _, suffix = fault.robot.rpartition("-")
        group = groups.get(prefix)
        if (
            group is not None
            and suffix.isascii()
            and suffix.isdigit()
            and len(suffix) == expanded_name_width(group.count)
            and int(suffix) < group.count
        ):
            continue
        problems.append(
            (
                ("faults", index, "robot"),
                f"no robot is called '{fault.robot}'; robots are the single robots' names "
                "and <group>-<index> for groups (e.g. "
                + (team.groups[0].robot_name(0) if team.groups else "leader")
                + ")",
            )
        )
    return problems


def _spawn_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    spawn = team.spawn
    half_width_m = team.course.half_width_m
    fitting = _fitting_per_row(half_width_m, spawn.spacing_m)
    if spawn.per_row is not None and spawn.per_row > fitting:
        return [
            (
                ("spawn", "per_row"),
                f"must be at most {fitting}, the robots that fit across the course "
                f"(2 × half_width_m {half_width_m!r} / spacing_m {spawn.spacing_m!r}); "
                f"got {spawn.per_row}",
            )
        ]
    return []


def place_in_team(loc: Loc, data: object) -> tuple[str, Loc]:
    """Split a location in team data into a place and a key location.

    ``("groups", 1, "count")`` → ``("group 'scouts'", ("count",))`` using the group's name in
    ``data`` (``"group #2"`` when it has none); ``("types", "x", "radius_m")`` →
    ``("type 'x'", ("radius_m",))``; ``("obstacles", 0, "circle", "radius_m")`` →
    ``("obstacle 'rock'", ("radius_m",))`` (``"obstacle #1"`` without a name; the shape's
    tag is dropped); ``("rates", "control_hz")`` → ``("rates", …)``; a top-level key stays
    at the top level (``""``).
    """
    if len(loc) < 2:
        return "", loc
    head, second = loc[0], loc[1]
    if head == "faults" and isinstance(second, int):
        return f"fault #{second + 1}", loc[2:]
    if head in ("groups", "robots") and isinstance(second, int):
        label = "group" if head == "groups" else "robot"
        name = _item_name(data, head, second)
        return (f"{label} {quote_name(name)}" if name else f"{label} #{second + 1}"), loc[2:]
    if head == "types":
        return f"type {quote_name(str(second))}", loc[2:]
    if head == "buses" and isinstance(second, int):
        name = _item_name(data, head, second)
        return (f"bus {quote_name(name)}" if name else f"bus #{second + 1}"), loc[2:]
    if head == "obstacles" and isinstance(second, int):
        name = _item_name(data, head, second)
        where = f"obstacle {quote_name(name)}" if name else f"obstacle #{second + 1}"
        rest = loc[2:]
        if rest and rest[0] in OBSTACLE_SHAPES:
            # pydantic puts the tag of the shape's model into the location: not a key.
            rest = rest[1:]
        elif not rest and _item_is_table(data, head, second):
            # At a table itself pydantic reports only a missing or unknown shape.
            rest = ("shape",)
        return where, rest
    if head in ("course", "rates", "navigation", "spawn", "avoidance", "hardware"):
        return str(head), loc[1:]
    return "", loc


def _item_is_table(data: object, table: str, index: int) -> bool:
    items = data.get(table) if isinstance(data, Mapping) else None
    if not isinstance(items, Sequence) or isinstance(items, str) or index >= len(items):
        return False
    return isinstance(items[index], Mapping | BaseModel)


def _item_name(data: object, table: str, index: int) -> str | None:
    items = data.get(table) if isinstance(data, Mapping) else None
    if not isinstance(items, Sequence) or isinstance(items, str) or index >= len(items):
        return None
    item = items[index]
    name = item.get("name") if isinstance(item, Mapping) else getattr(item, "name", None)
    if not isinstance(name, str) or not name:
        return None
    return name if len(name) <= 40 else name[:39] + "…"


def _team_message(details: ErrorDetails) -> str | None:
    loc = tuple(details["loc"])
    if loc == ("course",) and details["type"] == "missing":
        return f"missing course; add a [course] table with {_COURSE_FORMS}"
    if len(loc) == 2 and loc[0] == "course" and details["type"] == "extra_forbidden":
        return unknown_key_message(str(loc[1]), [*CourseConfig.model_fields, "file"])
    return _obstacle_message(details)


def _obstacle_message(details: ErrorDetails) -> str | None:
    """Messages for ``[[obstacles]]`` that need the shape's model to say what is allowed."""
    loc = tuple(details["loc"])
    kind = details["type"]
    if not loc or loc[0] != "obstacles":
        return None
    given = details.get("input")
    if loc == ("obstacles",) and kind == "list_type":
        return f"must be an array of tables, each written [[obstacles]]; got {describe(given)}"
    if len(loc) == 2 and kind == "union_tag_not_found":
        return f"required but missing; {_SHAPE_HELP}"
    if len(loc) == 2 and kind == "union_tag_invalid":
        shape = given.get("shape") if isinstance(given, Mapping) else given
        message = (
            "must be 'circle' (centre_m, radius_m), 'polygon' (points_m) or 'character' "
            f"(waypoints_m, speed_m_s, radius_m); got {show(shape)}"
        )
        hint = suggestion(str(shape), OBSTACLE_SHAPES)
        return f"{message};{hint}" if hint else message
    model = _OBSTACLE_MODELS.get(str(loc[2])) if len(loc) == 4 else None
    if model is None:
        return None
    key = str(loc[3])
    if kind == "missing":
        field = model.model_fields.get(key)
        description = field.description if field is not None else None
        return f"required but missing; {description}" if description else None
    if kind == "extra_forbidden":
        if key in TeamConfig.model_fields:
            return (
                f"unknown key {quote_name(key)} in [[obstacles]]; '{key}' is a top-level key, "
                "but every key after a table header belongs to that table: move it above "
                "the first [table] header of the file"
            )
        return unknown_key_message(key, list(model.model_fields))
    return None


def validate_team(
    data: object,
    *,
    path: Path,
    source_path: Path | None = None,
    earlier: Sequence[Problem] = (),
    course_reported: bool = False,
) -> TeamConfig:
    """Validate team data, turning every pydantic error into a located problem.

    Args:
        data: The team as plain data (tables as dicts) or partly as models.
        path: The file to name in errors.
        source_path: Recorded as the team's :attr:`TeamConfig.source_path`.
        earlier: Problems the caller found already (they come first in the error).
        course_reported: The caller already reported why there is no course, so a missing
            course is not reported again.

    Returns:
        The validated team.

    Raises:
        ConfigError: with every problem found, ``earlier`` ones first.
    """

    def already_reported(details: ErrorDetails) -> bool:
        return course_reported and tuple(details["loc"]) == ("course",)

    try:
        team = TeamConfig.model_validate(data)
    except ValidationError as err:
        problems = [
            *earlier,
            *translate(
                err,
                path=path,
                root=TeamConfig,
                data=data,
                place=place_in_team,
                hook=_team_message,
                ignore=already_reported,
            ),
        ]
        if not problems:
            problems = [Problem(path=path, message=str(err))]
        raise ConfigError(problems=problems) from err
    if earlier:
        raise ConfigError(problems=earlier)
    team._source_path = source_path
    return team
