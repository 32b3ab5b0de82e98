"""A herder and a corral in a team file (``[herder]``, ``[corral]``): the Border Collie scene.

``[herder]`` adds a character the robots flee from within ``flight_distance_m`` (and avoid,
like every character). Its ``policy`` says how it moves in a run:

* ``"pursuit"`` — the shepherd heuristic of Strömbom et al. (2014): it collects the robot
  furthest from the group when the group is spread out, else drives the group from behind
  toward ``goal_m`` (by default the middle of the ``[corral]``), starting at ``start_m``
  (by default behind the robots' start);
* ``"waypoints"`` — a scripted track, like a ``shape = "character"`` obstacle
  (``waypoints_m``, ``loop``).

Under ``herdsman serve --herder`` the operator drives it instead.

``[corral]`` names a region (a simple polygon) whose robots the run counts: how many are
inside at the end, and when the last of them entered (``metrics.json``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from herdsman.config._messages import Loc, custom_error, rule_error
from herdsman.config._model import ConfigModel
from herdsman.config.schema._points import parse_point, parse_points, repeated_points
from herdsman.config.schema.obstacles import MAX_OBSTACLE_POINTS, polygon_problems

__all__ = ["HERDER_POLICIES", "CorralConfig", "HerderConfig"]

HERDER_POLICIES = ("pursuit", "waypoints")
"""How a ``[herder]`` moves in a run."""

_PURSUIT_KEYS = (
    "start_m",
    "goal_m",
    "interaction_distance_m",
    "drive_offset_m",
    "collect_offset_m",
    "cohesion_radius_m",
    "goal_radius_m",
    "stand_off_m",
)
_WAYPOINT_KEYS = ("waypoints_m", "loop")


def _optional_point(value: object) -> tuple[float, float] | None:
    if value is None:
        return None
    point = parse_point(value)
    if isinstance(point, str):
        raise custom_error(point)
    x_m, y_m = point
    return (x_m, y_m)


class HerderConfig(ConfigModel):
    """The character the robots flee from (``[herder]``); see the module docstring."""

    name: str = Field(
        default="herder", min_length=1, description="the herder's name, for logs, plots and API"
    )
    policy: Literal["pursuit", "waypoints"] = Field(
        default="pursuit",
        description="how it moves in a run: 'pursuit' (collect and drive the group toward "
        "goal_m) or 'waypoints' (a scripted track, waypoints_m)",
    )
    radius_m: float = Field(default=0.5, gt=0, description="footprint radius in metres")
    speed_m_s: float = Field(default=1.5, gt=0, description="top speed in m/s")
    flight_distance_m: float = Field(
        default=4.0,
        gt=0,
        description="distance in metres (centre to centre) within which a robot flees it",
    )
    flee_weight: float = Field(
        default=2.0,
        ge=0,
        description="weight of the flee vote with the herder on top of a robot, relative to "
        "path following (1); it falls linearly to 0 at the flight distance",
    )
    flee_speed_m_s: float | None = Field(
        default=None,
        gt=0,
        description="speed in m/s a robot asks for with the herder on top of it "
        "(default: its top speed)",
    )
    start_m: tuple[float, float] | None = Field(
        default=None,
        description="pursuit: where it starts [x, y] in metres (default: 2 m behind the "
        "hindmost robot's start, on the group's mean heading)",
    )
    goal_m: tuple[float, float] | None = Field(
        default=None,
        description="pursuit: where it drives the group [x, y] in metres (default: the "
        "middle of [corral])",
    )
    interaction_distance_m: float = Field(
        default=1.0,
        gt=0,
        description="pursuit: r_a, the robots' interaction distance in metres; sets the "
        "defaults of the offsets and of the cohesion radius",
    )
    drive_offset_m: float | None = Field(
        default=None,
        ge=0,
        description="pursuit: distance in metres behind the group's centre it drives from "
        "(default r_a·√N)",
    )
    collect_offset_m: float | None = Field(
        default=None,
        ge=0,
        description="pursuit: distance in metres behind a straggler it collects from (default r_a)",
    )
    cohesion_radius_m: float | None = Field(
        default=None,
        ge=0,
        description="pursuit: the group counts as together when every robot is this close "
        "to its centre, in metres (default r_a·N^(2/3)); else it collects the furthest",
    )
    goal_radius_m: float | None = Field(
        default=None,
        ge=0,
        description="pursuit: it stands still once the group's centre is this close to "
        "goal_m, in metres (default: the drive offset)",
    )
    stand_off_m: float = Field(
        default=1.0,
        ge=0,
        description="pursuit: it never closes in on a robot's centre nearer than this to its "
        "own footprint, in metres",
    )
    waypoints_m: list[tuple[float, float]] | None = Field(
        default=None,
        description="waypoints: points [[x, y], …] in metres it drives through, at least 2",
    )
    loop: bool = Field(
        default=True,
        description="waypoints: drive from the last waypoint back to the first, for ever",
    )

    @field_validator("start_m", "goal_m", mode="before")
    @classmethod
    def _points(cls, value: object) -> tuple[float, float] | None:
        return _optional_point(value)

    @field_validator("waypoints_m", mode="before")
    @classmethod
    def _waypoints(cls, value: object) -> list[tuple[float, ...]] | None:
        if value is None:
            return None
        return parse_points(value, max_points=MAX_OBSTACLE_POINTS)

    @model_validator(mode="after")
    def _policy_keys(self) -> HerderConfig:
        given = self.model_fields_set
        problems: list[tuple[Loc, str]] = []
        if self.policy == "waypoints":
            waypoints = self.waypoints_m
            if waypoints is None:
                problems.append(
                    (
                        ("waypoints_m",),
                        "required with policy = 'waypoints': the points [[x, y], …] it "
                        "drives through",
                    )
                )
            elif len(waypoints) < 2:
                problems.append(
                    (("waypoints_m",), f"needs at least 2 waypoints; got {len(waypoints)}")
                )
            else:
                problems.extend(repeated_points("waypoints_m", waypoints, closing=None))
            problems.extend(
                ((key,), "only with policy = 'pursuit'") for key in _PURSUIT_KEYS if key in given
            )
        else:
            problems.extend(
                ((key,), "only with policy = 'waypoints'") for key in _WAYPOINT_KEYS if key in given
            )
        if problems:
            raise rule_error(problems)
        return self


class CorralConfig(ConfigModel):
    """The region a run counts robots in (``[corral]``): a simple polygon."""

    name: str = Field(default="corral", min_length=1, description="the corral's name")
    points_m: list[tuple[float, float]] = Field(
        description="corners [[x, y], …] in metres, at least 3, in either winding"
    )

    @field_validator("points_m", mode="before")
    @classmethod
    def _corners(cls, value: object) -> list[tuple[float, ...]]:
        return parse_points(value, max_points=MAX_OBSTACLE_POINTS)

    @model_validator(mode="after")
    def _simple(self) -> CorralConfig:
        problems = polygon_problems(self.points_m)
        if problems:
            raise rule_error(problems)
        return self

    def centroid_m(self) -> tuple[float, float]:
        """The polygon's centroid (its middle by area), in metres."""
        points = self.points_m
        area2 = cx = cy = 0.0
        for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1], strict=True):
            cross = x0 * y1 - x1 * y0
            area2 += cross
            cx += (x0 + x1) * cross
            cy += (y0 + y1) * cross
        return (cx / (3.0 * area2), cy / (3.0 * area2))
