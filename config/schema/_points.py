"""Points in metres as a team file writes them: ``[x, y]`` (and ``[x, y, z]`` on a course).

Courses and obstacles read arrays of points the same way: each bad point is reported at
its index (a few of them, then how many more), and consecutive repeats are errors.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from herdsman.config._messages import (
    Loc,
    custom_error,
    describe,
    is_finite_number,
    rule_error,
    show,
)

__all__ = ["parse_point", "parse_points", "repeated_points"]

_MAX_POINT_PROBLEMS: Final = 5
"""Bad points reported one by one; the rest are counted."""

_FORMS: Final = {2: "[x, y]", 3: "[x, y, z]"}


def _form(sizes: Sequence[int]) -> str:
    """How a point is written, e.g. ``[x, y] or [x, y, z]``."""
    return " or ".join(_FORMS[size] for size in sizes)


def parse_point(value: object, *, sizes: Sequence[int] = (2,)) -> tuple[float, ...] | str:
    """``value`` as a point in metres, or why it is not one.

    Args:
        value: What the file holds.
        sizes: How many coordinates a point may have.

    Returns:
        The coordinates as floats, or the message that says what is wrong.
    """
    if not isinstance(value, list | tuple) or len(value) not in sizes:
        return f"must be a point {_form(sizes)} in metres; got {show(value)}"
    if not all(is_finite_number(coordinate) for coordinate in value):
        return f"coordinates must be finite numbers in metres; got {show(value)}"
    return tuple(float(coordinate) for coordinate in value)


def parse_points(
    value: object, *, sizes: Sequence[int] = (2,), max_points: int | None = None
) -> list[tuple[float, ...]]:
    """An array of points in metres, for a ``mode="before"`` field validator.

    Args:
        value: What the file holds.
        sizes: How many coordinates a point may have.
        max_points: Most points allowed, or ``None`` for no limit.

    Returns:
        The points, each as a tuple of floats.

    Raises:
        PydanticCustomError: ``value`` is not an array, has too many points, or holds bad
            points (each located by its index).
    """
    if not isinstance(value, list | tuple):
        raise custom_error(
            f"must be an array of points {_form(sizes)} in metres; got {describe(value)}"
        )
    if max_points is not None and len(value) > max_points:
        raise custom_error(f"must have at most {max_points} points; got {len(value)}")
    points: list[tuple[float, ...]] = []
    problems: list[tuple[Loc, str]] = []
    for index, item in enumerate(value):
        point = parse_point(item, sizes=sizes)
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


def _in_3d(point: Sequence[float]) -> tuple[float, ...]:
    """The point with a missing elevation taken as 0, so that [x, y] equals [x, y, 0]."""
    return (*point, *(0.0,) * (3 - len(point)))


def repeated_points(
    key: str, points: Sequence[Sequence[float]], *, closing: str | None
) -> list[tuple[Loc, str]]:
    """Consecutive repeats; with ``closing``, also the last point repeating the first.

    Args:
        key: The key of the points, to locate each repeat (``("points_m", 3)``).
        points: The points, each with 2 or 3 coordinates.
        closing: For a closed line, why its last point may not repeat the first (said
            after ``"repeats the first point; "``); ``None`` for an open line.

    Returns:
        One located problem per repeat, in order.
    """
    problems: list[tuple[Loc, str]] = []
    for index in range(1, len(points)):
        if _in_3d(points[index]) == _in_3d(points[index - 1]):
            problems.append(
                (
                    (key, index),
                    f"repeats the point before it ({show(list(points[index]))}); "
                    "consecutive points must differ",
                )
            )
    if closing is not None and len(points) > 2 and _in_3d(points[-1]) == _in_3d(points[0]):
        problems.append(((key, len(points) - 1), f"repeats the first point; {closing}"))
    return problems
