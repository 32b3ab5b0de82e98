"""Navigation parameters an operator may change while the team runs.

A change is a partial ``[navigation]`` table (and optionally another shipped course): it is
merged into the running team file and the whole file is validated again with the same
rules as at load (:func:`herdsman.config.schema.team.validate_team`), so a bad value gets
the same located message a bad file gets (``navigation.herding.spacing_m: must be > 0``).
A value the file allows but a robot type cannot follow is clamped and reported: a nominal
speed above every robot's top speed is lowered to the fastest type's top speed (each robot
is held to its own limit by navigation anyway).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from herdsman.config import ConfigError, TeamConfig
from herdsman.config.loader import load_course, shipped_courses
from herdsman.config.schema.team import validate_team
from herdsman.service.assembly import Team, assemble

__all__ = ["CHANGEABLE_KEYS", "ParameterChange", "ParameterError", "changed_team"]

CHANGEABLE_KEYS: Final = frozenset(
    {
        "nominal_speed_m_s",
        "lookahead_s",
        "edge_margin_m",
        "heading_gain_per_s",
        "keep_lane",
        "herding",
    }
)
"""Keys of ``[navigation]`` a change may set (``herding`` takes a partial table)."""

_CHANGEABLE_HERDING_KEYS: Final = frozenset(
    {
        "spacing_m",
        "n_neighbours",
        "view_radius_m",
        "fov_deg",
        "kp_per_s",
        "kd",
        "weight",
        "velocity_matching_weight",
        "speed_gain_per_s",
    }
)


class ParameterError(ValueError):
    """A change that the team file's rules refuse; the message names each key.

    Attributes:
        problems: ``(key, message)`` pairs, the key dotted from the team file's top.
    """

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        self.problems = problems
        super().__init__("; ".join(f"{key}: {message}" for key, message in problems))


@dataclass(frozen=True, kw_only=True)
class ParameterChange:
    """A change that was accepted.

    Attributes:
        team: The team with the change applied (a new navigation controller comes from it).
        applied: The ``[navigation]`` values now in force (after clamping).
        course: The course now in force.
        clamped: What was lowered to the robot types' limits, and why.
    """

    team: Team
    applied: dict[str, Any]
    course: str
    clamped: list[str]


def _merge(base: dict[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _unknown_keys(navigation: Mapping[str, Any]) -> list[tuple[str, str]]:
    problems = [
        (
            f"navigation.{key}",
            f"cannot be changed while running (allowed: {', '.join(sorted(CHANGEABLE_KEYS))})",
        )
        for key in navigation
        if key not in CHANGEABLE_KEYS
    ]
    herding = navigation.get("herding")
    if isinstance(herding, Mapping):
        problems += [
            (
                f"navigation.herding.{key}",
                "cannot be changed while running (allowed: "
                f"{', '.join(sorted(_CHANGEABLE_HERDING_KEYS))})",
            )
            for key in herding
            if key not in _CHANGEABLE_HERDING_KEYS
        ]
    elif herding is not None:
        problems.append(("navigation.herding", "must be a table of herding keys"))
    return problems


def changed_team(
    team: Team, navigation: Mapping[str, Any], *, course: str | None = None
) -> ParameterChange:
    """The running team with ``navigation`` (a partial table) and ``course`` applied.

    Args:
        team: The team as it runs now.
        navigation: ``[navigation]`` keys to change; ``herding`` may be a partial table.
        course: A shipped course's name, or ``None`` to keep the course.

    Returns:
        The accepted change.

    Raises:
        ParameterError: an unknown or unchangeable key, or a value the team file's rules
            refuse (each problem with its dotted key).
    """
    problems = _unknown_keys(navigation)
    if problems:
        raise ParameterError(problems)
    config = team.config
    data: dict[str, Any] = {name: getattr(config, name) for name in type(config).model_fields}
    data["navigation"] = _merge(config.navigation.model_dump(), navigation)
    if course is not None:
        shipped = shipped_courses()
        if course not in shipped:
            raise ParameterError(
                [("course", f"no shipped course {course!r}; shipped: {', '.join(shipped)}")]
            )
        data["course"] = load_course(course)
    path = config.source_path if config.source_path is not None else Path("<team>")
    try:
        changed = validate_team(data, path=path, source_path=config.source_path)
    except ConfigError as err:
        raise ParameterError(
            [(_dotted(problem.where, problem.key), problem.message) for problem in err.problems]
        ) from err
    changed, clamped = _clamped(changed, team)
    try:
        new_team = (
            assemble(changed) if course is not None else dataclasses.replace(team, config=changed)
        )
    except ValueError as err:  # AssemblyError or ConfigError: the course cannot be built
        raise ParameterError([("course", str(err))]) from err
    if course is not None:
        # The robots, obstacles and characters stay as they are: only the course changes.
        new_team = dataclasses.replace(
            new_team,
            spec=team.spec,
            setup=team.setup,
            parts=team.parts,
            backend=team.backend,
            obstacles=team.obstacles,
        )
    return ParameterChange(
        team=new_team,
        applied=changed.navigation.model_dump(),
        course=changed.course.name,
        clamped=clamped,
    )


def _dotted(where: str, key: str) -> str:
    return ".".join(part for part in (where, key) if part) or "navigation"


def _clamped(config: TeamConfig, team: Team) -> tuple[TeamConfig, list[str]]:
    top_speed_m_s = float(team.spec.max_speed_m_s.max())
    nominal = config.navigation.nominal_speed_m_s
    if nominal <= top_speed_m_s:
        return config, []
    fastest = max(team.spec.robots, key=lambda robot: robot.limits.max_speed_m_s)
    navigation = config.navigation.model_copy(update={"nominal_speed_m_s": top_speed_m_s})
    return config.model_copy(update={"navigation": navigation}), [
        f"navigation.nominal_speed_m_s: {nominal:g} m/s lowered to {top_speed_m_s:g} m/s, "
        f"the top speed of the fastest robot type ({fastest.robot_type!r})"
    ]
