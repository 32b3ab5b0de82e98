"""The path-following navigation term: aim at a point on the path a look-ahead time ahead.

For each robot (all at once), :class:`PathFollowing` projects the robot onto the path and
places its *target* on the centre line ``lookahead_s × nominal_speed_m_s`` of arc length
ahead of that projection (the paper's "desired position relative to the path"): wrapped on a
closed path, clamped at the end of an open one. The term's direction is the unit vector from
the robot to its target.

Edges
-----
``edge_urgency`` rises linearly from 0 at ``half_width − edge_margin`` from the centre line
to 1 at the edge and beyond. The target slides with it, from the look-ahead point toward a
*return point*: the robot's closest centre-line point pulled forward along the path by
``min(look-ahead distance, half_width / 2)``. A robot at or beyond an edge (urgency 1) aims
at the return point only, so it comes back toward the centre at least
``atan(2) ≈ 63°`` steeply from its own side, still moving forward along the course, and the
controller gives this term precedence over every other one there (see
:mod:`herdsman.controller.navigation.controller`). The slide is continuous, so the target never
jumps
as a robot crosses the margin or the edge.

End of an open path
-------------------
The speed this term asks for is ``min(nominal, sqrt(2 · a_brake · remaining))``, with
``remaining`` the arc length left to the end: a constant-deceleration stop that reaches zero
exactly at the end. Braking starts ``nominal² / (2 · a_brake)`` before the end (the braking
distance; 1.125 m for 1.5 m/s at 1 m/s²). ``a_brake`` is per robot, so each type can brake
within its own acceleration limit. Past the end (the projection clamps there) the speed is
zero. On a closed path ``remaining`` is infinite and the speed is nominal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation import _path_following_kernels
from herdsman.controller.navigation._split import run_rows
from herdsman.controller.navigation.path import CatmullRomPath, PathProjection


@dataclass(frozen=True)
class PathTarget:
    """What the path-following term computed for every robot at one update.

    Attributes:
        projection: Where each robot is relative to the path.
        target_xy_m: (N, 2) the point on the path each robot aims at.
        direction_xy: (N, 2) unit vector from each robot to its target (the path tangent
            where the robot stands on its target, e.g. at the end of an open path).
        speed_m_s: (N,) speed the term asks for: nominal, braking to 0 at the end of an
            open path (``min(nominal, speed_limit_m_s)``).
        speed_limit_m_s: (N,) the braking profile alone, ``sqrt(2 · a_brake · remaining)``:
            the speed no request may exceed (``inf`` on a closed path).
        remaining_m: (N,) arc length from the projection to the end of an open path;
            ``inf`` on a closed path.
        outside: (N,) whether the robot is farther than the half width from the centre.
        edge_urgency: (N,) 0 well inside, rising to 1 at the edge and beyond.
        along_track_speed_m_s: (N,) velocity component along the path tangent.
        lateral_speed_m_s: (N,) velocity component across the path, positive to the left
            (the rate of change of the lateral offset).
    """

    projection: PathProjection
    target_xy_m: FloatArray
    direction_xy: FloatArray
    speed_m_s: FloatArray
    speed_limit_m_s: FloatArray
    remaining_m: FloatArray
    outside: BoolArray
    edge_urgency: FloatArray
    along_track_speed_m_s: FloatArray
    lateral_speed_m_s: FloatArray


class PathFollowing:
    """Aim every robot at the path point a look-ahead time ahead, and back inside the edges.

    Args:
        path: The course.
        nominal_speed_m_s: The user's nominal speed along the path (≥ 0).
        lookahead_s: Look-ahead time (≥ 0); the target is ``lookahead_s × nominal_speed_m_s``
            of arc length ahead of each robot's projection.
        edge_margin_m: Width of the band inside each edge where ``edge_urgency`` rises from
            0 to 1, in [0, half_width]; 0 makes the urgency a step at the edge.
        braking_decel_m_s2: Deceleration used to stop at the end of an open path, scalar or
            (N,) per robot (> 0).
        keep_lane: Aim at the look-ahead point shifted to the robot's own lateral offset
            (clamped to ``half_width − edge_margin``) instead of at the centre line, so a
            group spreads over the course's width rather than forming a single file.
        lookahead_per_robot_s: (N,) each robot's own look-ahead time (≥ 0), replacing
            ``lookahead_s`` (robot types realise a request at different speeds); None:
            every robot uses ``lookahead_s``.

    Raises:
        ValueError: a parameter outside its range or not finite.
    """

    def __init__(
        self,
        path: CatmullRomPath,
        *,
        nominal_speed_m_s: float,
        lookahead_s: float,
        edge_margin_m: float,
        braking_decel_m_s2: npt.ArrayLike = 1.0,
        keep_lane: bool = False,
        lookahead_per_robot_s: npt.ArrayLike | None = None,
    ) -> None:
        for name, value in (
            ("nominal_speed_m_s", nominal_speed_m_s),
            ("lookahead_s", lookahead_s),
            ("edge_margin_m", edge_margin_m),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and not negative, got {value}")
        if edge_margin_m > path.half_width_m:
            raise ValueError(
                f"edge_margin_m ({edge_margin_m}) must not exceed the path's half width "
                f"({path.half_width_m})"
            )
        decel = np.asarray(braking_decel_m_s2, dtype=np.float64)
        if decel.ndim > 1 or not (np.isfinite(decel).all() and (decel > 0.0).all()):
            raise ValueError("braking_decel_m_s2 must be positive and finite, scalar or (N,)")
        self._path = path
        self._nominal_speed_m_s = float(nominal_speed_m_s)
        self._lookahead_s = float(lookahead_s)
        self._edge_margin_m = float(edge_margin_m)
        self._braking_decel_m_s2 = decel
        self._lookahead_m = self._lookahead_s * self._nominal_speed_m_s
        self._return_lead_m = min(self._lookahead_m, path.half_width_m / 2.0)
        self._own_lookahead: tuple[FloatArray, FloatArray] | None = None
        if lookahead_per_robot_s is not None:
            own_s = np.array(lookahead_per_robot_s, dtype=np.float64)
            if own_s.ndim != 1 or not (np.isfinite(own_s).all() and (own_s >= 0.0).all()):
                raise ValueError("lookahead_per_robot_s must be (N,), finite and not negative")
            own_m = own_s * self._nominal_speed_m_s
            lead_m = np.minimum(own_m, path.half_width_m / 2.0)
            own_m.setflags(write=False)
            lead_m.setflags(write=False)
            self._own_lookahead = (own_m, lead_m)
        # The look-ahead distances broadcast to the last group size seen (read-only).
        self._lookahead_per_robot: tuple[int, FloatArray, FloatArray] | None = None
        self._keep_lane = keep_lane
        # A kept lane lies where the edge urge is still zero.
        self._lane_limit_m = path.half_width_m - self._edge_margin_m
        # What ``_path_following_kernels.follow_path`` reads besides the robots' arrays,
        # gathered once (the path does not change): a tick then passes them on without
        # looking each one up.
        self._follow_constants = (
            path.half_width_m,
            self._edge_margin_m,
            self._keep_lane,
            self._lane_limit_m,
            self._nominal_speed_m_s,
            path.wrap_mode,
            path.closed,
            path.length_m,
            *path.arc_length_tables,
        )
        # The decelerations broadcast to the last group size seen: a read-only view, so
        # every call may share it, made once instead of every tick.
        self._decel_per_robot: tuple[int, FloatArray] | None = None

    @property
    def path(self) -> CatmullRomPath:
        """The course."""
        return self._path

    @property
    def nominal_speed_m_s(self) -> float:
        """The nominal speed."""
        return self._nominal_speed_m_s

    @property
    def lookahead_m(self) -> float:
        """Arc length from a robot's projection to its target (robots without their own)."""
        return self._lookahead_m

    @property
    def return_lead_m(self) -> float:
        """How far the return point of a robot at the edge lies ahead of its projection."""
        return self._return_lead_m

    def lookahead_per_robot_m(self, n_robots: int) -> tuple[FloatArray, FloatArray]:
        """(N,) look-ahead arc lengths and return leads of each robot, in m (read-only).

        Raises:
            ValueError: per-robot look-ahead times of another length than ``n_robots``.
        """
        cached = self._lookahead_per_robot
        if cached is not None and cached[0] == n_robots:
            return cached[1], cached[2]
        if self._own_lookahead is not None:
            ahead, lead = self._own_lookahead
            if ahead.shape != (n_robots,):
                raise ValueError(
                    f"lookahead_per_robot_s has shape {ahead.shape}, expected ({n_robots},)"
                )
        else:
            ahead = np.broadcast_to(np.float64(self._lookahead_m), (n_robots,))
            lead = np.broadcast_to(np.float64(self._return_lead_m), (n_robots,))
        self._lookahead_per_robot = (n_robots, ahead, lead)
        return ahead, lead

    def braking_distance_m(self) -> FloatArray:
        """Arc length before the end of an open path where braking from nominal starts."""
        return np.asarray(self._nominal_speed_m_s**2 / (2.0 * self._braking_decel_m_s2))

    def edge_urgency(self, lateral_m: FloatArray) -> FloatArray:
        """Urgency of returning toward the centre, from the lateral offset.

        Args:
            lateral_m: (N,) signed offsets from the centre line, in metres.

        Returns:
            (N,) in [0, 1]: 0 up to ``half_width − edge_margin``, 1 from the edge outward.
        """
        distance = np.abs(lateral_m)
        half_width = self._path.half_width_m
        if self._edge_margin_m == 0.0:
            return np.where(distance >= half_width, 1.0, 0.0)
        urgency: FloatArray = np.clip(
            (distance - (half_width - self._edge_margin_m)) / self._edge_margin_m, 0.0, 1.0
        )
        return urgency

    def compute(
        self,
        position_xy_m: FloatArray,
        velocity_xy_m_s: FloatArray,
        hint_s_m: FloatArray | None = None,
    ) -> PathTarget:
        """Targets, directions, speeds and edge state for every robot.

        Args:
            position_xy_m: (N, 2) robot positions in the ground plane; finite.
            velocity_xy_m_s: (N, 2) robot velocities in the ground plane; finite.
            hint_s_m: (N,) each robot's previous arc length, or None (see
                :meth:`CatmullRomPath.project`).

        Returns:
            The term's result for every robot.

        Raises:
            ValueError: arrays of the wrong shape, non-finite positions, or per-robot
                braking decelerations of another length than N.
        """
        path = self._path
        projection = path.project(position_xy_m, hint_s_m=hint_s_m)
        n = projection.n_robots
        velocity = np.asarray(velocity_xy_m_s, dtype=np.float64)
        if velocity.shape != (n, 2):
            raise ValueError(f"velocity_xy_m_s must have shape ({n}, 2), got {velocity.shape}")
        decel = self._decelerations(n)
        s = projection.s_m
        position = np.asarray(position_xy_m, dtype=np.float64)
        direction = np.empty((n, 2))
        remaining = np.empty(n)
        limit = np.empty(n)
        speed = np.empty(n)
        along = np.empty(n)
        across = np.empty(n)
        urgency = np.empty(n)
        outside = np.empty(n, dtype=np.bool_)
        target = np.empty((n, 2))
        # Everything after the projection in one compiled pass
        # (``_path_following_kernels.follow_path``), the numpy steps below one robot at a
        # time; those run only where the fast wrap of an arc length gives up (huge or
        # non-finite arc lengths).
        done = run_rows(
            _path_following_kernels.follow_path,
            _path_following_kernels.follow_path_split,
            n,
            position,
            velocity,
            s,
            projection.lateral_m,
            projection.tangent_xy,
            decel,
            *self.lookahead_per_robot_m(n),
            *self._follow_constants,
            urgency,
            outside,
            target,
            direction,
            remaining,
            limit,
            speed,
            along,
            across,
        )
        if not done:
            urgency = self.edge_urgency(projection.lateral_m)
            outside = np.abs(projection.lateral_m) > path.half_width_m
            target = self._targets(s, projection.lateral_m, urgency)
            # The rest, per robot in one compiled pass (``_path_following_kernels.follow_targets``):
            # direction to the target (the tangent for robots standing on it, e.g. at the
            # end of an open path), braking profile, speed, and the velocity along and
            # across the path.
            _path_following_kernels.follow_targets(
                0,
                n,
                target,
                position,
                projection.tangent_xy,
                velocity,
                s,
                decel,
                path.closed,
                path.length_m,
                self._nominal_speed_m_s,
                direction,
                remaining,
                limit,
                speed,
                along,
                across,
            )
        return PathTarget(
            projection=projection,
            target_xy_m=target,
            direction_xy=direction,
            speed_m_s=speed,
            speed_limit_m_s=limit,
            remaining_m=remaining,
            outside=outside,
            edge_urgency=urgency,
            along_track_speed_m_s=along,
            lateral_speed_m_s=across,
        )

    def _decelerations(self, n: int) -> FloatArray:
        """(n,) braking decelerations, the scalar one broadcast (a read-only view).

        Raises:
            ValueError: per-robot decelerations of another length than n.
        """
        cached = self._decel_per_robot
        if cached is not None and cached[0] == n:
            return cached[1]
        try:
            decel = np.broadcast_to(self._braking_decel_m_s2, (n,))
        except ValueError:
            raise ValueError(
                f"braking_decel_m_s2 has shape {self._braking_decel_m_s2.shape}, expected ({n},)"
            ) from None
        self._decel_per_robot = (n, decel)
        return decel

    def _targets(self, s_m: FloatArray, lateral_m: FloatArray, urgency: FloatArray) -> FloatArray:
        """(N, 2) target points: the look-ahead point, slid toward the return point."""
        path = self._path
        lookahead_m, return_lead_m = self.lookahead_per_robot_m(s_m.shape[0])
        ahead_s = s_m + lookahead_m
        target: FloatArray = path.point_at(ahead_s)[:, :2]
        if self._keep_lane:
            # Aim at the look-ahead point at the robot's own lateral offset (clamped inside
            # the margin band), so a group uses the width of the course instead of
            # converging onto its centre line in single file.
            lane = np.clip(lateral_m, -self._lane_limit_m, self._lane_limit_m)
            ahead_tangent = path.tangent_at(ahead_s)
            target[:, 0] -= ahead_tangent[:, 1] * lane
            target[:, 1] += ahead_tangent[:, 0] * lane
        pulled = np.flatnonzero(urgency > 0.0)
        if pulled.size:
            # Slide from the look-ahead point toward the return point as urgency rises.
            back = path.point_at(s_m[pulled] + return_lead_m[pulled])[:, :2]
            weight = urgency[pulled, None]
            target[pulled] = (1.0 - weight) * target[pulled] + weight * back
        return target
