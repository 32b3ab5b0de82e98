"""Obstacles in a team file (``[[obstacles]]``): circles, polygons and scripted characters.

Each table names its ``shape``; the shape decides which keys it takes. Polygons are
checked to be simple (edges meet only at shared corners) and to enclose an area.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Annotated, Final, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_core import ErrorDetails

from herdsman.config._messages import (
    Loc,
    custom_error,
    describe,
    misplaced_top_level_key,
    rule_error,
    show,
    suggestion,
    unknown_key_message,
)
from herdsman.config._model import ConfigModel
from herdsman.config.schema._points import parse_point, parse_points, repeated_points

__all__ = [
    "MAX_OBSTACLE_POINTS",
    "OBSTACLE_MODELS",
    "OBSTACLE_SHAPES",
    "CharacterConfig",
    "CircleObstacleConfig",
    "ObstacleConfig",
    "PolygonObstacleConfig",
    "obstacle_message",
    "polygon_problems",
]

MAX_OBSTACLE_POINTS: Final = 256
"""Most points of one polygon or character track."""

_SHAPES_LISTED: Final = (
    "'circle' (centre_m, radius_m), 'polygon' (points_m) or "
    "'character' (waypoints_m, speed_m_s, radius_m)"
)
_SHAPE_HELP: Final = f"the kind of obstacle: {_SHAPES_LISTED}"


def _one_xy_point(value: object) -> tuple[float, float]:
    point = parse_point(value)
    if isinstance(point, str):
        raise custom_error(point)
    x_m, y_m = point
    return (x_m, y_m)


def _xy_points(value: object) -> list[tuple[float, ...]]:
    """An array of ``[x, y]`` points, each bad point located by its index."""
    return parse_points(value, max_points=MAX_OBSTACLE_POINTS)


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


class CircleObstacleConfig(ConfigModel):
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


class PolygonObstacleConfig(ConfigModel):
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
    def _points_are_points(cls, value: object) -> list[tuple[float, ...]]:
        return _xy_points(value)

    @model_validator(mode="after")
    def _simple_polygon(self) -> PolygonObstacleConfig:
        problems = polygon_problems(self.points_m)
        if problems:
            raise rule_error(problems)
        return self


def polygon_problems(
    points: Sequence[tuple[float, float]], key: str = "points_m"
) -> list[tuple[Loc, str]]:
    """Why ``points`` (the corners at ``key``) are not a simple polygon; empty if they are.

    At least 3 corners, no repeats (nor the first again at the end), an area, and edges
    that meet only at their shared corners.
    """
    if len(points) < 3:
        return [((key,), f"a polygon needs at least 3 points; got {len(points)}")]
    problems = repeated_points(
        key,
        points,
        closing="a polygon joins its last point to its first by itself, so drop the last point",
    )
    if problems:
        return list(problems)
    # Consecutive points differ, so points 0 and 1 fix a line. A simple polygon off
    # that line has an area; the crossing check below finds every other degenerate one.
    if all(_turn(points[0], points[1], point) == 0 for point in points[2:]):
        return [((key,), "encloses no area: the points lie on one line")]
    crossing = _first_self_crossing(points)
    if crossing is not None:
        i, j = crossing
        v = len(points)
        return [
            (
                (key, j),
                f"the edge from {key}[{j}] to {key}[{(j + 1) % v}] meets the "
                f"edge from {key}[{i}] to {key}[{(i + 1) % v}]; a polygon's "
                "edges may meet only at their shared corners",
            )
        ]
    return []


class CharacterConfig(ConfigModel):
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
    def _waypoints_are_points(cls, value: object) -> list[tuple[float, ...]]:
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
        problems = repeated_points("waypoints_m", self.waypoints_m, closing=None)
        if problems:
            raise rule_error(problems)
        return self


ObstacleConfig = Annotated[
    CircleObstacleConfig | PolygonObstacleConfig | CharacterConfig,
    Field(discriminator="shape"),
]
"""One ``[[obstacles]]`` table; ``shape`` says which kind."""

OBSTACLE_MODELS: Final[Mapping[str, type[ConfigModel]]] = {
    "circle": CircleObstacleConfig,
    "polygon": PolygonObstacleConfig,
    "character": CharacterConfig,
}
"""The model of each ``shape``."""

OBSTACLE_SHAPES: Final = tuple(OBSTACLE_MODELS)
"""The ``shape`` of an ``[[obstacles]]`` table."""


def obstacle_message(details: ErrorDetails, *, top_level_keys: Collection[str]) -> str | None:
    """The message for an error in ``[[obstacles]]`` that needs the shape's model to say it.

    Args:
        details: One pydantic error of a team's validation.
        top_level_keys: The keys of the team's top level, to explain one written below an
            ``[[obstacles]]`` header.

    Returns:
        The message, or ``None`` where the usual message says it.
    """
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
        message = f"must be {_SHAPES_LISTED}; got {show(shape)}"
        hint = suggestion(str(shape), OBSTACLE_SHAPES)
        return f"{message};{hint}" if hint else message
    model = OBSTACLE_MODELS.get(str(loc[2])) if len(loc) == 4 else None
    if model is None:
        return None
    key = str(loc[3])
    if kind == "missing":
        field = model.model_fields.get(key)
        description = field.description if field is not None else None
        return f"required but missing; {description}" if description else None
    if kind == "extra_forbidden":
        if key in top_level_keys:
            return misplaced_top_level_key(key, "[[obstacles]]")
        return unknown_key_message(key, list(model.model_fields))
    return None
