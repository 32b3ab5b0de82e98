"""The path the group follows (``[course]``): a centre line through control points, a width.

A team file gives its course inline or as ``course = { file = … }`` (a shipped course or a
course file); the loader reads the file before the team is validated.
"""

from __future__ import annotations

from typing import Final

from pydantic import Field, field_validator, model_validator

from herdsman.config._messages import rule_error
from herdsman.config._model import ConfigModel
from herdsman.config.schema._points import parse_points, repeated_points

__all__ = ["COURSE_FORMS", "CourseConfig", "Point"]

COURSE_FORMS: Final = (
    'file = "<name of a shipped course or a path relative to this file>" alone, '
    "or an inline course: points_m = [[x, y], …] with optional name, closed, half_width_m"
)
"""The two ways a team file writes its ``[course]`` table."""

Point = tuple[float, float] | tuple[float, float, float]
"""A course control point: x, y and optionally elevation z, in metres."""


class CourseConfig(ConfigModel):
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
        return parse_points(value, sizes=(2, 3))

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
        closing = (
            "a closed course joins its last point to its first by itself, so drop the last point"
            if self.closed
            else None
        )
        problems = repeated_points("points_m", self.points_m, closing=closing)
        if problems:
            raise rule_error(problems)
        return self

    def points_xyz_m(self) -> list[tuple[float, float, float]]:
        """Control points with elevation filled in: ``(x, y, z)`` in metres, z = 0 if absent."""
        return [
            (point[0], point[1], point[2] if len(point) == 3 else 0.0) for point in self.points_m
        ]
