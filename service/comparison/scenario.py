"""One comparison scenario, scaled to each robot type: same navigation, same course shape.

Every type runs the *reference scenario* below, scaled so that it asks the same of each in
units of the type's own speed:

* **Nominal speed**: :data:`NOMINAL_SPEED_FRACTION` of the type's ``max_speed_m_s`` (point
  mass 1.5 m/s, diff drive 1.2, hopper 0.9, bicycle 5.4). A fixed fraction leaves every type
  the same headroom above nominal for herding's speed corrections and for catching up; one
  speed for all would either crawl for the bicycle (which needs speed to balance) or exceed
  the hopper.
* **Length unit** L = nominal speed × 1 s. The course, its half width, the edge margin,
  the spacing D, the view radius and the spawn are given in L, so each type covers the
  same course (the same turns, in the same number of look-aheads: the look-ahead is one
  time, :data:`LOOKAHEAD_S`, for all) in the same time. A perfect kinematic robot would
  run the same scenario in each type's units; what differs is the robot.
* **Gains**: one set for every type (the gentlest shipped herding set, the peloton's,
  which the bicycle needs and the others follow easily). The PD gains and the speed gain
  are per second, so they mean the same at every scale. Each type keeps its own locomotion
  controller and its own mobility limits (acceleration, turn rate): those are what is
  compared.
* **Disturbances**, in the course itself and so in units of L for every type: after a
  gentle left bend (0.065 rad/s at nominal speed), a **sudden heading change** of the path,
  80° to the right within 3 L (0.47 rad/s, above the bicycle's 0.4 rad/s turn-rate limit),
  and later a **lateral jog**, the path stepping about one half width sideways (45° out
  and back within 6 L, 46–52 L along: runs of 40 s end before it, a 60 s run meets it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from herdsman.config import TeamConfig, team_from_dict
from herdsman.config.loader import read_toml, shipped_robot_types, shipped_teams

__all__ = [
    "COMPARED_TYPES",
    "DEFAULT_TYPES",
    "LOOKAHEAD_S",
    "NOMINAL_SPEED_FRACTION",
    "PAPER_TYPES",
    "ComparedType",
    "ScenarioSize",
    "comparison_team",
    "reference_course_points",
]

NOMINAL_SPEED_FRACTION: Final = 0.6
"""Each type's nominal speed as a fraction of its speed limit."""

LOOKAHEAD_S: Final = 2.5
"""Path-following look-ahead time, the same for every type."""

HALF_WIDTH_L: Final = 3.0
"""Half width of the course, in length units L."""

EDGE_MARGIN_L: Final = 0.6
SPACING_L: Final = 1.4
"""Herding spacing D, in L: 2.1 m for point masses, 1.26 m for hoppers, 7.6 m for bicycles."""
VIEW_RADIUS_L: Final = 3.5 * SPACING_L
SPAWN_ALONG_L: Final = 5.0
ROBOTS_PER_ROW: Final = 3

HERDING_GAINS: Final[Mapping[str, float]] = {
    "kp_per_s": 0.3,
    "kd": 0.5,
    "weight": 0.5,
    "velocity_matching_weight": 0.5,
    "speed_gain_per_s": 0.2,
}
"""The herding gains every type runs with (config/teams/peloton.toml's)."""

HEADING_GAIN_PER_S: Final = 2.0
"""The diff drive's heading loop (the only type that uses it)."""

# The course as a heading profile over arc length, in L: (start, end, heading at the end in
# degrees); the heading turns at a steady rate from start to end and holds in between.
_HEADING_RAMPS_L: Final = (
    (12.0, 24.0, 45.0),  # gentle left bend
    (28.0, 31.0, -35.0),  # the sudden heading change: 80° right within 3 L
    (34.0, 42.0, 0.0),  # back to the start's heading
    (46.0, 48.0, -45.0),  # the lateral jog: out …
    (50.0, 52.0, 0.0),  # … and back, about one half width to the right
)
_COURSE_LENGTH_L: Final = 64.0
_POINT_SPACING_L: Final = 1.0


def _heading_rad(s_l: float) -> float:
    heading_deg = 0.0
    for start, end, target in _HEADING_RAMPS_L:
        if s_l <= start:
            break
        if s_l < end:
            heading_deg += (target - heading_deg) * (s_l - start) / (end - start)
            break
        heading_deg = target
    return math.radians(heading_deg)


def reference_course_points() -> list[tuple[float, float]]:
    """The course's control points in L (x, y), one every L, from the heading profile."""
    points = [(0.0, 0.0)]
    substeps = 10
    ds = _POINT_SPACING_L / substeps
    x = y = 0.0
    s = 0.0
    while s < _COURSE_LENGTH_L - 1e-9:
        for _ in range(substeps):
            heading = _heading_rad(s + ds / 2.0)
            x += ds * math.cos(heading)
            y += ds * math.sin(heading)
            s += ds
        points.append((x, y))
    return points


@dataclass(frozen=True)
class ComparedType:
    """A robot type in the comparison.

    Attributes:
        key: Name in the comparison (``--types``), figures and plot.
        type_name: The robot type the team uses.
        backend: The plant that drives it.
        control_hz: Locomotion rate its controller needs.
        physics_step_s: Integration step its plant needs.
        type_table: The type's table when it is not a shipped type (taken from the
            shipped team that defines it), else None.
    """

    key: str
    type_name: str
    backend: str
    control_hz: float
    physics_step_s: float
    type_table: Mapping[str, Any] | None = None

    @property
    def max_speed_m_s(self) -> float:
        """The type's speed limit."""
        if self.type_table is not None:
            return float(self.type_table["max_speed_m_s"])
        return shipped_robot_types()[self.type_name].max_speed_m_s

    @property
    def nominal_speed_m_s(self) -> float:
        """Its nominal speed in the comparison (also its length unit L per second)."""
        return NOMINAL_SPEED_FRACTION * self.max_speed_m_s


def _peloton_type(name: str) -> dict[str, Any]:
    """A bicycle type as the shipped peloton team defines it (one source for its figures)."""
    types = read_toml(shipped_teams()["peloton"]).get("types", {})
    return dict(types[name])


def _compared_types() -> dict[str, ComparedType]:
    return {
        "point_mass": ComparedType("point_mass", "point_mass", "sim", 100.0, 0.005),
        "diff_drive": ComparedType("diff_drive", "diff_drive", "sim", 100.0, 0.005),
        # The hopper's touchdown, thrust and hip loops need 500 Hz and a 1 ms step.
        "hopper": ComparedType("hopper", "hopper", "mujoco", 500.0, 0.001),
        # The steer servo needs >= 100 Hz; the rolling contact a 1 ms step.
        "bicycle": ComparedType(
            "bicycle", "bicycle_human", "mujoco", 100.0, 0.001, _peloton_type("bicycle_human")
        ),
    }


COMPARED_TYPES: Final = tuple(_compared_types())
"""Every type the comparison can run."""

PAPER_TYPES: Final = ("point_mass", "hopper", "bicycle")
"""The paper's three, in its order of robustness (most robust first)."""

DEFAULT_TYPES: Final = ("point_mass", "diff_drive", "hopper", "bicycle")


def compared_type(key: str) -> ComparedType:
    """The comparison's entry for ``key``.

    Raises:
        ValueError: not a type the comparison knows.
    """
    types = _compared_types()
    if key not in types:
        raise ValueError(f"unknown type {key!r}; choose from {', '.join(types)}")
    return types[key]


@dataclass(frozen=True)
class ScenarioSize:
    """How big and long each type's run is.

    Attributes:
        count: Robots per type.
        duration_s: Run length, in s.
        seed: The team's seed (spawn jitter).
        navigation_hz: Navigation rate, the same for every type.
    """

    count: int = 6
    duration_s: float = 40.0
    seed: int = 1
    navigation_hz: float = 10.0


def comparison_team(kind: ComparedType, size: ScenarioSize, *, base_dir: Path) -> TeamConfig:
    """The reference scenario scaled to ``kind``, as a validated team.

    ``base_dir``: the folder the team stands in (errors name a file there).
    """
    length_m = kind.nominal_speed_m_s * 1.0
    spacing_m = SPACING_L * length_m
    data: dict[str, Any] = {
        "name": f"compare-{kind.key}",
        "description": f"robustness comparison: {size.count} {kind.key} robots",
        "seed": size.seed,
        "duration_s": size.duration_s,
        "rates": {
            "navigation_hz": size.navigation_hz,
            "control_hz": kind.control_hz,
            "telemetry_hz": size.navigation_hz,
            "physics_step_s": kind.physics_step_s,
        },
        "course": {
            "name": f"compare-{kind.key}",
            "closed": False,
            "half_width_m": HALF_WIDTH_L * length_m,
            "points_m": [[x * length_m, y * length_m] for x, y in reference_course_points()],
        },
        "navigation": {
            "nominal_speed_m_s": kind.nominal_speed_m_s,
            "lookahead_s": LOOKAHEAD_S,
            "edge_margin_m": EDGE_MARGIN_L * length_m,
            "heading_gain_per_s": HEADING_GAIN_PER_S,
            "herding": {
                "spacing_m": spacing_m,
                "n_neighbours": 5,
                "view_radius_m": VIEW_RADIUS_L * length_m,
                **HERDING_GAINS,
            },
        },
        "spawn": {
            "along_m": SPAWN_ALONG_L * length_m,
            "spacing_m": spacing_m,
            "per_row": ROBOTS_PER_ROW,
        },
        "groups": [
            {
                "name": kind.key,
                "type": kind.type_name,
                "count": size.count,
                "backend": kind.backend,
            }
        ],
    }
    if kind.type_table is not None:
        data["types"] = {kind.type_name: dict(kind.type_table)}
    return team_from_dict(data, source_path=base_dir / f"compare-{kind.key}.toml")
