"""A herder that pursues the group: the shepherd of Strömbom et al.'s collect-and-drive model.

The paper's Border Collie scene has a user-driven character herd the hoppers into a
corral; in a dry run this character stands in for the user. Its policy is the shepherd
heuristic of Strömbom, Mann, Wilson, Hailes, Morton, Sumpter & King, "Solving the
shepherding problem: heuristics for herding autonomous, interacting agents",
J. R. Soc. Interface 11: 20140719 (2014):

* With ``r_a`` the robots' interaction distance and N the number of robots, the group is
  **cohesive** when every robot is within ``f(N) = r_a · N^(2/3)`` of the group's centre of
  mass ``G``.
* Cohesive: **drive**. The herder heads for ``P_d = G + r_a·√N · (G − goal) / |G − goal|``,
  behind the group on the far side from the goal, so that the group, fleeing it, moves
  toward the goal.
* Not cohesive: **collect**. The herder heads for ``P_c = S_f + r_a · (S_f − G) / |S_f − G|``,
  just behind the robot ``S_f`` furthest from ``G``, which flees back toward the group.

Two rules the heuristic leaves open are fixed here: once ``G`` is within ``goal_radius_m``
of the goal the herder **holds** where it is (driving on would take it round the penned
group and out through it again), and it never closes in on a robot nearer than
``stand_off_m`` (Strömbom's shepherd stops within ``3 r_a`` of an agent, so as not to
break the group up): the part of its velocity toward each robot is limited so that the gap
cannot fall below the stand-off within one update.

The herder is a :class:`~herdsman.controller.navigation.obstacle_shapes.Character`: between
two navigation updates it moves at constant velocity, so its position is a pure function of
plant time for the avoidance term and the metrics. At every update the flee term
(:class:`~herdsman.controller.navigation.flee.FleeTerm`) calls :meth:`PursuingHerder.observe`
with the robots' positions, and the herder chooses its velocity until the next one. A
plant time earlier than the last update (a new run from the start) starts it afresh at its
start point.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM
from herdsman.controller.navigation.obstacle_shapes import LARGEST_EXTENT_M

__all__ = ["PursuingHerder", "PursuitAim", "PursuitMode", "PursuitParameters", "pursuit_aim"]

# Passes of the stand-off limit (each removes the largest excess toward one robot).
_STAND_OFF_PASSES: Final = 4


class PursuitMode(enum.StrEnum):
    """What the herder is doing."""

    COLLECT = "collect"
    """Fetching the robot furthest from the group back to it."""
    DRIVE = "drive"
    """Pushing the cohesive group toward the goal from behind."""
    HOLD = "hold"
    """Standing: the group is at the goal, or there is no robot to herd."""


@dataclass(frozen=True, kw_only=True)
class PursuitParameters:
    """The pursuit policy's parameters (see the module docstring).

    Attributes:
        goal_xy_m: Where the group is to be driven, (x, y) in metres.
        interaction_distance_m: ``r_a``, the distance at which robots interact (> 0).
        drive_offset_m: Distance behind ``G`` of the drive point (None: ``r_a·√N``).
        collect_offset_m: Distance behind the furthest robot of the collect point
            (None: ``r_a``).
        cohesion_radius_m: ``f(N)``, the group is cohesive within it (None: ``r_a·N^(2/3)``).
        goal_radius_m: The herder holds once ``G`` is this close to the goal (None: the
            drive offset).
        stand_off_m: Smallest distance from the herder's surface to a robot's centre it
            closes to (≥ 0).

    Raises:
        ValueError: a goal not finite, or a distance out of its range.
    """

    goal_xy_m: tuple[float, float]
    interaction_distance_m: float = 1.0
    drive_offset_m: float | None = None
    collect_offset_m: float | None = None
    cohesion_radius_m: float | None = None
    goal_radius_m: float | None = None
    stand_off_m: float = 1.0

    def __post_init__(self) -> None:
        if not all(abs(value) <= LARGEST_EXTENT_M for value in self.goal_xy_m):
            raise ValueError(f"goal_xy_m must be finite, got {self.goal_xy_m}")
        if not (math.isfinite(self.interaction_distance_m) and self.interaction_distance_m > 0):
            raise ValueError(
                f"interaction_distance_m must be positive, got {self.interaction_distance_m}"
            )
        for name in ("drive_offset_m", "collect_offset_m", "cohesion_radius_m", "goal_radius_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {value}")
        if not (math.isfinite(self.stand_off_m) and self.stand_off_m >= 0.0):
            raise ValueError(f"stand_off_m must be finite and ≥ 0, got {self.stand_off_m}")

    def drive_offset_for(self, n_robots: int) -> float:
        """The drive point's distance behind the centre for ``n_robots`` robots, in metres."""
        if self.drive_offset_m is not None:
            return self.drive_offset_m
        return self.interaction_distance_m * math.sqrt(n_robots)

    def cohesion_radius_for(self, n_robots: int) -> float:
        """``f(N)`` for ``n_robots`` robots, in metres."""
        if self.cohesion_radius_m is not None:
            return self.cohesion_radius_m
        return self.interaction_distance_m * math.pow(n_robots, 2.0 / 3.0)


@dataclass(frozen=True)
class PursuitAim:
    """Where the herder heads, and why.

    Attributes:
        mode: Collect, drive or hold.
        target_xy_m: (2,) the point it heads for (for hold: NaN, it stays).
        centre_xy_m: (2,) the group's centre of mass ``G`` (NaN without robots).
        furthest: Index (into the robots given) of the robot furthest from ``G``, or −1.
    """

    mode: PursuitMode
    target_xy_m: FloatArray
    centre_xy_m: FloatArray
    furthest: int


def _away(from_xy: FloatArray, to_xy: FloatArray, fallback: FloatArray) -> FloatArray:
    """Unit vector from ``from_xy`` to ``to_xy`` (``fallback`` where they coincide)."""
    offset = to_xy - from_xy
    length = float(np.hypot(offset[0], offset[1]))
    if length < MIN_VECTOR_NORM:
        return fallback
    unit: FloatArray = offset / length
    return unit


def pursuit_aim(
    position_xy_m: npt.ArrayLike,
    parameters: PursuitParameters,
    *,
    herder_xy_m: npt.ArrayLike = (0.0, 0.0),
) -> PursuitAim:
    """Strömbom's choice between collecting and driving, for robots at ``position_xy_m``.

    Args:
        position_xy_m: (N, 2) positions of the robots to herd; rows that are not finite
            are left out.
        parameters: The policy's parameters.
        herder_xy_m: (2,) where the herder is: the side it drives from when the group's
            centre is exactly at the goal, or it collects a robot exactly at the centre.

    Returns:
        The mode and the point to head for.
    """
    points = np.asarray(position_xy_m, dtype=np.float64).reshape(-1, 2)
    points = points[np.isfinite(points).all(axis=1)]
    herder = np.asarray(herder_xy_m, dtype=np.float64).reshape(2)
    nowhere = np.full(2, np.nan)
    n = points.shape[0]
    if n == 0:
        return PursuitAim(PursuitMode.HOLD, nowhere, nowhere, -1)
    centre = points.mean(axis=0)
    goal = np.asarray(parameters.goal_xy_m, dtype=np.float64)
    offset = points - centre
    distance = np.hypot(offset[:, 0], offset[:, 1])
    furthest = int(np.argmax(distance))
    behind_herder = _away(centre, herder, np.array([-1.0, 0.0]))
    if distance[furthest] > parameters.cohesion_radius_for(n):
        straggler = points[furthest]
        out = _away(centre, straggler, behind_herder)
        collect_offset_m = (
            parameters.collect_offset_m
            if parameters.collect_offset_m is not None
            else parameters.interaction_distance_m
        )
        target = straggler + out * collect_offset_m
        return PursuitAim(PursuitMode.COLLECT, target, centre, furthest)
    drive_offset_m = parameters.drive_offset_for(n)
    goal_radius_m = (
        parameters.goal_radius_m if parameters.goal_radius_m is not None else drive_offset_m
    )
    if float(np.hypot(*(centre - goal))) <= goal_radius_m:
        return PursuitAim(PursuitMode.HOLD, nowhere, centre, furthest)
    target = centre + _away(goal, centre, behind_herder) * drive_offset_m
    return PursuitAim(PursuitMode.DRIVE, target, centre, furthest)


class PursuingHerder:
    """A herder character that collects and drives the group toward a goal.

    Args:
        start_xy_m: (2,) where it starts.
        radius_m: Radius of its footprint (> 0).
        speed_m_s: Top speed (> 0).
        parameters: The pursuit policy's parameters.
        name: Label for logs, plots and the API.

    Raises:
        ValueError: a start not finite, or a radius or speed not in
            (0, :data:`~herdsman.controller.navigation.obstacle_shapes.LARGEST_EXTENT_M`].

    Example:
        >>> dog = PursuingHerder(
        ...     (0.0, 0.0), radius_m=0.5, speed_m_s=1.0,
        ...     parameters=PursuitParameters(goal_xy_m=(20.0, 0.0), stand_off_m=0.0),
        ... )
        >>> sheep = np.array([[10.0, 0.0], [10.0, 1.0]])
        >>> dog.observe(sheep, np.array([True, True]), 0.0, 0.1)
        >>> str(dog.mode), dog.velocity_at(0.0).round(3).tolist()
        ('drive', [1.0, 0.0])
    """

    def __init__(
        self,
        start_xy_m: npt.ArrayLike,
        *,
        radius_m: float,
        speed_m_s: float,
        parameters: PursuitParameters,
        name: str = "",
    ) -> None:
        for label, value in (("radius_m", radius_m), ("speed_m_s", speed_m_s)):
            if not 0.0 < value <= LARGEST_EXTENT_M:
                raise ValueError(f"{label} must be in (0, {LARGEST_EXTENT_M:g}], got {value}")
        start = np.array(start_xy_m, dtype=np.float64).reshape(2)
        if not (np.abs(start) <= LARGEST_EXTENT_M).all():
            raise ValueError(f"start_xy_m must be finite, got {start.tolist()}")
        start.setflags(write=False)
        self.start_xy_m: FloatArray = start
        """(2,) where it starts."""
        self.radius_m = float(radius_m)
        """Footprint radius."""
        self.speed_m_s = float(speed_m_s)
        """Top speed."""
        self.parameters = parameters
        """The policy's parameters."""
        self.name = name
        """Label for logs, plots and the API."""
        self.mode = PursuitMode.HOLD
        """What it did at the latest update."""
        # (plant time of the latest update, position then, velocity since)
        self._since_s = -math.inf
        self._origin: FloatArray = start.copy()
        self._velocity: FloatArray = np.zeros(2)

    def reset(self) -> None:
        """Back to the start, standing (a new run)."""
        self._since_s = -math.inf
        self._origin = self.start_xy_m.copy()
        self._velocity = np.zeros(2)
        self.mode = PursuitMode.HOLD

    def position_at(self, time_s: float) -> FloatArray:
        """(2,) centre at plant time ``time_s``: on at its latest velocity since the update."""
        if not (math.isfinite(time_s) and math.isfinite(self._since_s)) or time_s <= self._since_s:
            return self._origin.copy()
        position: FloatArray = self._origin + self._velocity * (time_s - self._since_s)
        return position

    def velocity_at(self, time_s: float) -> FloatArray:
        """(2,) velocity at plant time ``time_s`` (the one chosen at the latest update)."""
        return self._velocity.copy()

    def observe(
        self, position_xy_m: FloatArray, active: BoolArray, time_s: float, period_s: float
    ) -> None:
        """Choose the velocity until the next update (see the module docstring).

        Args:
            position_xy_m: (N, 2) robot positions.
            active: (N,) robots to herd (the others are ignored, as are positions that are
                not finite).
            time_s: Plant time of the update; earlier than the latest update starts afresh.
            period_s: Time until the next update (> 0): it does not overshoot its target,
                or close in on a robot beyond the stand-off, within it.
        """
        if not math.isfinite(time_s):
            return
        if time_s < self._since_s:
            self.reset()
        here = self.position_at(time_s)
        points = np.asarray(position_xy_m, dtype=np.float64).reshape(-1, 2)
        mask = np.asarray(active, dtype=np.bool_).reshape(-1) & np.isfinite(points).all(axis=1)
        points = points[mask]
        aim = pursuit_aim(points, self.parameters, herder_xy_m=here)
        velocity = np.zeros(2)
        step_s = period_s if math.isfinite(period_s) and period_s > 0.0 else 1.0
        if aim.mode is not PursuitMode.HOLD:
            offset = aim.target_xy_m - here
            distance = float(np.hypot(offset[0], offset[1]))
            if distance >= MIN_VECTOR_NORM:
                speed = min(self.speed_m_s, distance / step_s)
                velocity = offset * (speed / distance)
        velocity = self._stand_off(velocity, here, points, step_s)
        self.mode = aim.mode
        self._since_s = time_s
        self._origin = here
        self._velocity = velocity

    def _stand_off(
        self, velocity: FloatArray, here: FloatArray, points: FloatArray, step_s: float
    ) -> FloatArray:
        """``velocity`` with its part toward each robot limited to keep the stand-off."""
        if not points.size:
            return velocity
        offset = points - here
        distance = np.hypot(offset[:, 0], offset[:, 1])
        gap = distance - self.radius_m - self.parameters.stand_off_m
        near = gap < self.speed_m_s * step_s
        if not near.any():
            return velocity
        toward = offset[near] / np.maximum(distance[near], MIN_VECTOR_NORM)[:, None]
        allowed = np.maximum(gap[near], 0.0) / step_s
        for _ in range(_STAND_OFF_PASSES):
            excess = toward @ velocity - allowed
            worst = int(np.argmax(excess))
            if excess[worst] <= 0.0:
                break
            velocity = velocity - excess[worst] * toward[worst]
        return velocity
