"""Obstacle avoidance: static circles and polygons, robots of other groups, a scripted character.

The obstacles themselves are :mod:`herdsman.controller.navigation.obstacle_shapes`'s (their
geometry: signed distances, closest points, normals).

Method
------
The avoidance term is a steering behaviour in the sense of Reynolds ("Steering behaviors for
autonomous characters", Game Developers Conference 1999: *obstacle avoidance* with a probe
ahead of the character, *containment* near surfaces), the lineage of the paper's group
navigation. It votes, like every term (:mod:`herdsman.controller.navigation.terms`), with a
direction
and a weight per robot. For robot i and every obstacle within reach:

1. **Two samples of the clearance.** ``c₀`` now, and ``c₁`` at the predicted position
   ``p + (v − v_obstacle) · lookahead_s`` (the relative motion, so a robot closing on a
   moving obstacle turns early, and one moving away does not). The prediction is limited to
   ``max_speed · lookahead_s``.
2. **Closeness** ``ρ = clip((influence − c) / influence, 0, 2)``: 0 at ``influence_m`` from
   the surface, 1 at contact, 2 at ``influence_m`` inside. For the predicted sample ρ is
   capped at 1 (a predicted contact counts as contact, not as deep penetration).
   **Urgency**: for the prediction ``u₁ = ρ₁²`` (a gentle early turn, at most 1); for the
   present a barrier, ``u₀ = ρ₀² / max(1 − ρ₀, ε)`` with ``ε =``
   :data:`CONTACT_CLEARANCE_FRACTION`: ``ρ²`` far out, growing like ``influence / c``
   close in (0.5 at half the influence distance, 8 at a tenth of it), 20 at contact and up
   to 80 inside. The barrier lets the vote overrule every other term near contact, whatever
   they add up to (path following, herding, velocity matching).
3. **Direction: around, not only away.** ``d = (t + ρ·n) / √(1 + ρ²)``, with ``t = ±n⊥``
   the tangent of the surface on the side that keeps the robot moving forward along the
   path (``t · path_tangent > 0``; exactly head-on, the left of the path). Far out the
   vote is to slide along the surface, at contact it points 45° outward, inside it points
   mostly out. A group meeting an obstacle on its centre line therefore splits by the side
   each robot is on, and goes on along the path past it. A pure normal would cancel the
   path vote head-on and leave the robot stuck in front of the obstacle.
4. **One vote per obstacle**: urgency ``u = max(u₀, u₁)``, direction the urgency-weighted
   mean of ``d₀`` and ``d₁``. Obstacles add up: ``V = Σ u_k · d_k``; the term votes the
   direction of V with weight ``weight · |V|``. Two obstacles either side of a gap cancel
   their normals and keep their tangents: the robot goes through the middle.
5. **Speed**: heading into an obstacle slows the robot,
   ``s = s_path · min_k (1 − κ_k · max(0, −ĥ · n_k))`` with ``ĥ`` the robot's heading and
   ``κ = max(min(ρ₀, 1), ρ₁)``: the speed the term asks for is 0 when heading straight at a
   (predicted) contact, the path speed when sliding along a surface.

With the default weight 2, the vote of a robot at a clearance of a tenth of the influence
distance, facing the obstacle, has an outward component of ``2 · 8.1 · 0.9 / √1.81 ≈ 11``,
against 1 for a path vote straight into the obstacle: the path target cannot drag a robot
through an obstacle on the centre line.

Moving obstacles are (a) the robots of *other groups* (keeping spacing within a group is
herding's job; only a herd mate within ``mate_clearance_m`` of contact, or about to be, is
avoided like them, from the herding term's neighbours: in a squeeze an obstacle's barrier
overrules herding and pressed mates into contact) found with
:func:`~herdsman.controller.navigation.neighbours.find_neighbours` among the
:data:`OTHER_ROBOTS_CONSIDERED` nearest robots within reach, and (b) scripted characters
(:class:`MovingObstacle`), circles that drive along waypoints at a constant speed, their
position a pure function of plant time so that runs stay deterministic. They stand in for
the paper's user-driven character.

The controller's edge gate
--------------------------
The navigation controller fades every term's weight by ``1 − edge_urgency`` so that a
robot at an edge steers back before anything else; this term's votes opt out
(``edge_gated=False``), because an obstacle near an edge must still be avoided.

Cost
----
The obstacles' geometry (:mod:`herdsman.controller.navigation.obstacle_shapes`) tests each
robot only against the obstacles near it, O(N + pairs) per update whatever the number of
obstacles, with no Python loop over robots. Robots of other groups cost one neighbour search
plus a vectorised pass over the robot pairs within reach.

Limitations: a concave pocket opening toward the group (a U) can hold robots in a local
minimum, as with any local steering; a robot whose nearest
:data:`OTHER_ROBOTS_CONSIDERED` neighbours are all its group mates does not see a farther
robot of another group until it comes closer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import FloatArray, Health, IntArray
from herdsman.controller.navigation import _obstacle_kernels
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM
from herdsman.controller.navigation.herding import HerdingTerm
from herdsman.controller.navigation.neighbours import find_neighbours
from herdsman.controller.navigation.obstacle_shapes import (
    Character,
    Obstacles,
    SurfacePoint,
    circle_surface,
)
from herdsman.controller.navigation.terms import NavigationContext, TermOutput

FAULTED_RADIUS_FACTOR: Final = 2.0
"""A faulted robot is avoided as a circle this many times its footprint radius (it may have
fallen over)."""

OTHER_ROBOTS_CONSIDERED: Final = 8
"""Nearest robots (of any group) each robot checks for robots of other groups to avoid."""

# Herd-mate pairs near contact that one update has room for before it makes more.
_MATE_PAIRS_ROOM: Final = 1024


CHARACTER_SAMPLES: Final = 11
"""Times (0 to ``lookahead_s``, evenly spaced) at which a character's predicted track is
compared with each robot's predicted position."""

WAY_OUT_DIRECTIONS: Final = 16
"""Headings (evenly spaced) of the candidate velocities a robot near a character weighs."""

WAY_OUT_SPEEDS: Final = (1.0 / 3.0, 2.0 / 3.0, 1.0)
"""Speeds of the candidate velocities, as fractions of the robot's top speed (and 0)."""

WAY_OUT_RISK_COST: Final = 10.0
"""Cost of a candidate's predicted intrusion into a character's influence distance (per
influence distance, a sure contact now counts 1), against 1 per top speed of change from
the velocity the path asks for."""

WAY_OUT_GAIN: Final = 4.0
"""Vote of the way out per unit of the path velocity's risk (before ``weight``)."""

CLOSENESS_MAX: Final = 2.0
"""Largest closeness ρ (reached ``influence_m`` inside an obstacle)."""

CONTACT_CLEARANCE_FRACTION: Final = 0.05
"""Clearance, as a fraction of ``influence_m``, below which the present urgency stops
growing (ε of the module docstring): 20 at contact, at most 80 inside."""

# A tangent whose path component is smaller than this counts as a head-on tie.
_SIDE_TIE: Final = 1e-9


# --- the avoidance term ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class AvoidanceParameters:
    """How robots avoid obstacles (see the module docstring).

    Attributes:
        influence_m: Clearance (beyond the footprint) below which a robot steers away (> 0).
        weight: Weight of the vote at contact, relative to path following (≥ 0).
        lookahead_s: Horizon of the predicted position, in s (≥ 0).
        avoid_other_groups: Treat robots of other groups as moving obstacles.
        mate_clearance_m: Clearance (beyond both footprints) below which a robot also
            steers away from a herd mate (≥ 0; 0: never). Far below the herding spacing,
            so it only acts where other votes press mates together (an obstacle's barrier
            in a squeeze); needs the herding term's neighbours (``ObstacleTerm(herding=…)``).
        character_lookahead_s: Horizon over which a character's track is predicted, in s
            (≥ 0): longer than ``lookahead_s``, because a character may be faster than the
            robots and come from the side or from behind, where a robot must get out of
            its way early.

    Raises:
        ValueError: a parameter outside its range or not finite.
    """

    influence_m: float = 1.5
    weight: float = 2.0
    lookahead_s: float = 1.0
    avoid_other_groups: bool = True
    mate_clearance_m: float = 0.4
    character_lookahead_s: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.influence_m) and self.influence_m > 0.0):
            raise ValueError(f"influence_m must be positive and finite, got {self.influence_m}")
        for name in ("weight", "lookahead_s", "mate_clearance_m", "character_lookahead_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {value}")


@dataclass
class _Votes:
    """Running sums of one update's votes: ``Σ u·d`` and the smallest speed factor."""

    vector: FloatArray
    speed_factor: FloatArray = field(init=False)
    character_speed_m_s: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        self.speed_factor = np.ones(self.vector.shape[0])
        self.character_speed_m_s = np.full(self.vector.shape[0], np.nan)

    def add(self, robot: IntArray, vector: FloatArray, factor: FloatArray) -> None:
        n = self.vector.shape[0]
        self.vector[:, 0] += np.bincount(robot, weights=vector[:, 0], minlength=n)
        self.vector[:, 1] += np.bincount(robot, weights=vector[:, 1], minlength=n)
        np.minimum.at(self.speed_factor, robot, factor)


def _left_of(direction: FloatArray) -> FloatArray:
    return np.column_stack([-direction[:, 1], direction[:, 0]])


def _around(normal: FloatArray, closeness: FloatArray, path_tangent: FloatArray) -> FloatArray:
    """Unit direction ``(t + ρ·n) / √(1 + ρ²)``, t the tangent that goes forward on the path."""
    perpendicular = _left_of(normal)
    forward = np.sum(perpendicular * path_tangent, axis=1)
    # Head-on (no forward side), go to the left of the path: the perpendicular that lies
    # left of the path tangent.
    left = path_tangent[:, 0] * perpendicular[:, 1] - path_tangent[:, 1] * perpendicular[:, 0]
    side = np.where(
        forward > _SIDE_TIE,
        1.0,
        np.where(forward < -_SIDE_TIE, -1.0, np.where(left >= 0.0, 1.0, -1.0)),
    )
    direction: FloatArray = (side[:, None] * perpendicular + closeness[:, None] * normal) / np.sqrt(
        1.0 + closeness * closeness
    )[:, None]
    return direction


def _clip_length(vectors: FloatArray, limit_m: float) -> FloatArray:
    length = np.hypot(vectors[:, 0], vectors[:, 1])
    longer = length > limit_m
    scale = np.where(longer, limit_m / np.where(longer, length, 1.0), 1.0)
    clipped: FloatArray = vectors * scale[:, None]
    return clipped


class ObstacleTerm:
    """The obstacle-avoidance navigation term (see the module docstring for the method).

    Args:
        obstacles: Static obstacles and characters (may be empty).
        radius_m: (N,) footprint radius of each robot.
        max_speed_m_s: (N,) or scalar speed limits; bound the prediction and the reach.
        max_accel_m_s2: (N,) or scalar acceleration limits, for the ways out of a
            character's track (default: none).
        parameters: Influence, weight, look-ahead, whether to avoid other groups.
        group: (N,) group name of each robot; needed to avoid other groups (None: every
            robot in one group, so no robot is avoided).
        herding: The herding term whose neighbours are the herd mates to keep out of
            contact (``mate_clearance_m``); None: mates are not avoided.

    Raises:
        ValueError: arrays of different lengths, or radii or speeds negative or not finite.
    """

    def __init__(
        self,
        obstacles: Obstacles,
        *,
        radius_m: npt.ArrayLike,
        max_speed_m_s: npt.ArrayLike,
        parameters: AvoidanceParameters,
        max_accel_m_s2: npt.ArrayLike = math.inf,
        group: Sequence[str] | None = None,
        herding: HerdingTerm | None = None,
    ) -> None:
        radius = np.array(radius_m, dtype=np.float64)
        if radius.ndim != 1 or not (np.isfinite(radius).all() and (radius >= 0.0).all()):
            raise ValueError("radius_m must be (N,), finite and not negative")
        n = radius.shape[0]
        speed = np.broadcast_to(np.asarray(max_speed_m_s, dtype=np.float64), (n,))
        if not (np.isfinite(speed).all() and (speed >= 0.0).all()):
            raise ValueError("max_speed_m_s must be finite and not negative")
        names = list(group) if group is not None else [""] * n
        if len(names) != n:
            raise ValueError(f"group has {len(names)} entries, radius_m has {n}")
        # Ranks of sorted group names: the same whatever the robot order.
        _, rank = np.unique(np.array(names, dtype=object), return_inverse=True)
        self._n = n
        self._obstacles = obstacles
        self._parameters = parameters
        self._radius = radius
        self._group_rank = np.asarray(rank, dtype=np.intp).reshape(n)
        self._avoid_robots = parameters.avoid_other_groups and len(set(names)) > 1
        self._herding = herding if parameters.mate_clearance_m > 0.0 else None
        largest_radius = float(radius.max(initial=0.0))
        self._max_speed = float(speed.max(initial=0.0))
        self._speed = speed.copy()
        accel = np.broadcast_to(np.asarray(max_accel_m_s2, dtype=np.float64), (n,))
        if np.isnan(accel).any() or (accel < 0.0).any():
            raise ValueError("max_accel_m_s2 must not be negative or NaN")
        self._accel = accel.copy()
        self._probe_limit_m = self._max_speed * parameters.lookahead_s
        self._static_reach_m = parameters.influence_m + largest_radius + self._probe_limit_m
        self._robot_view_m = parameters.influence_m + 2.0 * largest_radius + self._probe_limit_m

    @property
    def obstacles(self) -> Obstacles:
        """What the term avoids besides other groups."""
        return self._obstacles

    @property
    def parameters(self) -> AvoidanceParameters:
        """Influence, weight, look-ahead and whether other groups are avoided."""
        return self._parameters

    @property
    def avoids_other_groups(self) -> bool:
        """Whether robots of other groups are avoided (asked for, and there are groups)."""
        return self._avoid_robots

    def compute(self, context: NavigationContext) -> TermOutput:
        """This term's vote for every robot.

        Args:
            context: The group's state at this update.

        Returns:
            Direction ``Σ u·d``, weight ``weight · |Σ u·d|`` (not edge-gated, 0 for
            inactive robots) and the speed the term would like; all finite.

        Raises:
            ValueError: the context does not have the N robots the term was built for.
        """
        n = self._n
        position = context.position_xy_m
        if position.shape != (n, 2):
            raise ValueError(f"context has {position.shape[0]} robots, the term was built for {n}")
        velocity = context.velocity_xy_m_s
        votes = _Votes(np.zeros((n, 2)))
        lookahead_s = self._parameters.lookahead_s
        # Only robots near something are evaluated: no work of size N beyond the searches.
        static = self._obstacles.static
        if static.n_obstacles:
            robot, obstacle = static.candidate_pairs(position, self._static_reach_m)
            if robot.size:
                left = _left_of(context.path_target.projection.tangent_xy[robot])
                probe = _clip_length(velocity[robot] * lookahead_s, self._probe_limit_m)
                now = static.surface_of(position[robot], obstacle, fallback_normal_xy=left)
                ahead = static.surface_of(
                    position[robot] + probe, obstacle, fallback_normal_xy=left
                )
                votes.add(robot, *self._steer(context, robot, now, ahead))

        time_s = context.state.time_s
        for character in self._obstacles.characters:
            self._avoid_character(context, character, time_s, votes)
        if self._obstacles.characters:
            self._choose_way_out(context, time_s, votes)

        if self._avoid_robots:
            self._avoid_other_groups(context, votes)
        if self._herding is not None:
            self._avoid_mates(context, self._herding, votes)
        self._avoid_faulted_robots(context, votes)

        strength = np.hypot(votes.vector[:, 0], votes.vector[:, 1])
        weight = self._parameters.weight * strength
        weight = np.where(context.active, weight, 0.0)
        speed = context.path_target.speed_m_s * votes.speed_factor
        # Where a character is about to cross a robot's way, the speed of the way out.
        chosen = np.isfinite(votes.character_speed_m_s)
        speed = np.where(chosen, votes.character_speed_m_s, speed)
        return TermOutput(votes.vector, weight, speed, edge_gated=False)

    def _avoid_character(
        self, context: NavigationContext, character: Character, time_s: float, votes: _Votes
    ) -> None:
        """Votes to avoid one character, predicted along its own track (closest approach).

        The character's centre is taken where its track puts it at the
        :data:`CHARACTER_SAMPLES` times ``τ`` of the look-ahead (``position_at(t + τ)``: a
        scripted character turns at its waypoints, an operated or pursuing one goes on at its
        velocity), each robot's at ``p + v·τ``; the predicted sample is the one of least
        clearance. A walker that crosses a robot's path within the look-ahead is avoided
        for the contact it would make midway, which the end of a straight relative probe
        (past the walker by then) missed.
        """
        centre = np.asarray(character.position_at(time_s), dtype=np.float64)
        if not np.isfinite(centre).all():
            return
        position = context.position_xy_m
        offset = position - centre
        horizon_s = max(self._parameters.character_lookahead_s, self._parameters.lookahead_s)
        robot_reach_m = self._static_reach_m - self._probe_limit_m + self._max_speed * horizon_s
        # Beyond this distance no sample can come within the influence distance.
        reach = robot_reach_m + character.radius_m + character.speed_m_s * horizon_s
        robot = np.flatnonzero(np.hypot(offset[:, 0], offset[:, 1]) < reach)
        if not robot.size:
            return
        left = _left_of(context.path_target.projection.tangent_xy[robot])
        ahead_s = horizon_s * np.linspace(0.0, 1.0, CHARACTER_SAMPLES)
        track = np.array([character.position_at(time_s + tau) for tau in ahead_s])
        # A track that is not finite ahead is where the character is now.
        track = np.where(np.isfinite(track), track, centre)
        velocity = context.velocity_xy_m_s[robot]
        limit_m = self._max_speed * horizon_s
        moved = np.stack(
            [_clip_length(velocity * tau, limit_m) for tau in ahead_s]
        )  # (S, M, 2) each robot's displacement at each sample
        relative = position[robot][None, :, :] + moved - track[:, None, :]
        gap = np.hypot(relative[..., 0], relative[..., 1])
        nearest = np.argmin(gap, axis=0)
        closest = relative[nearest, np.arange(robot.size)]
        now = circle_surface(position[robot], centre, character.radius_m, fallback_normal_xy=left)
        ahead = circle_surface(
            centre + closest, centre, character.radius_m, fallback_normal_xy=left
        )
        votes.add(robot, *self._steer(context, robot, now, ahead))

    def _choose_way_out(self, context: NavigationContext, time_s: float, votes: _Votes) -> None:
        """A way out where the path's velocity runs into a character's predicted track.

        A sampled velocity obstacle (Fiorini & Shiller, "Motion planning in dynamic
        environments using velocity obstacles", IJRR 17(7), 1998), over the characters'
        own predicted tracks rather than straight lines: for every robot within reach of a
        character, candidate velocities (:data:`WAY_OUT_DIRECTIONS` headings ×
        :data:`WAY_OUT_SPEEDS` of the top speed, standing still, and the path's velocity
        ``v_path``) are followed over ``character_lookahead_s`` from the robot's velocity
        now, at its acceleration limit; each costs its *risk*,
        ``max_τ max(0, influence − clearance(τ)) · (1 − τ / 2H) / influence`` over the
        characters (a later intrusion counts less: the character may still turn), times
        :data:`WAY_OUT_RISK_COST`, plus ``|u − v_path| / top speed``. Where ``v_path``
        carries risk, the robot votes the least costly candidate's direction with
        ``WAY_OUT_GAIN · risk(v_path)`` and asks for its speed: it stops to let a walker
        cross in front, speeds up or turns away from one coming from the side or behind.
        """
        characters = self._obstacles.characters
        horizon_s = max(self._parameters.character_lookahead_s, self._parameters.lookahead_s)
        ahead_s = horizon_s * np.linspace(0.0, 1.0, CHARACTER_SAMPLES)
        tracks: list[FloatArray] = []
        radii: list[float] = []
        for character in characters:
            track = np.array(
                [character.position_at(time_s + tau) for tau in ahead_s], dtype=np.float64
            )
            if np.isfinite(track).all():
                tracks.append(track)
                radii.append(character.radius_m)
        if not tracks:
            return
        track = np.stack(tracks)  # (C, S, 2)
        radius_c = np.array(radii)
        influence = self._parameters.influence_m
        position = context.position_xy_m
        # Robots within reach of a character's track at some sample.
        reach = influence + float(self._radius.max(initial=0.0)) + self._max_speed * horizon_s
        span_lo = track.min(axis=1) - radius_c[:, None] - reach  # (C, 2)
        span_hi = track.max(axis=1) + radius_c[:, None] + reach
        within = np.any(
            np.all((position[:, None, :] >= span_lo) & (position[:, None, :] <= span_hi), axis=2),
            axis=1,
        )
        robot = np.flatnonzero(within & context.active)
        if not robot.size:
            return
        m = robot.size
        top = self._speed[robot]
        accel = self._accel[robot]
        target = context.path_target
        preferred = target.direction_xy[robot] * target.speed_m_s[robot][:, None]
        # Headings relative to the path's direction, so that the choice turns with the scene.
        path_rad = np.arctan2(target.direction_xy[robot, 1], target.direction_xy[robot, 0])
        angle = path_rad[:, None] + np.linspace(
            -math.pi, math.pi, WAY_OUT_DIRECTIONS, endpoint=False
        )
        unit = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (M, D, 2)
        fractions = np.array(WAY_OUT_SPEEDS)
        fan = (unit[:, :, None, :] * fractions[None, None, :, None]).reshape(m, -1, 2)
        candidates = np.concatenate(
            [fan * top[:, None, None], np.zeros((m, 1, 2)), preferred[:, None, :]], axis=1
        )  # (M, Q, 2); the last one is the path's velocity
        velocity = context.velocity_xy_m_s[robot]
        change = candidates - velocity[:, None, :]
        change_m_s = np.hypot(change[..., 0], change[..., 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            ramp_s = np.where(accel[:, None] > 0.0, change_m_s / accel[:, None], np.inf)
        tau = ahead_s[None, None, :]
        ramp = ramp_s[..., None]
        # Displacement of the velocity change at τ: reached at the acceleration limit.
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(
                tau < ramp, tau * tau / np.where(ramp > 0.0, 2.0 * ramp, 1.0), tau - ramp / 2.0
            )
        share = np.where(np.isfinite(ramp), share, 0.0)  # no acceleration: no change
        moved = (
            velocity[:, None, None, :] * tau[..., None] + change[:, :, None, :] * share[..., None]
        )  # (M, Q, S, 2)
        robot_ahead = position[robot][:, None, None, :] + moved
        offset = robot_ahead[:, :, None, :, :] - track[None, None, :, :, :]  # (M, Q, C, S, 2)
        clearance = (
            np.hypot(offset[..., 0], offset[..., 1])
            - radius_c[None, None, :, None]
            - self._radius[robot][:, None, None, None]
        )
        discount = 1.0 - ahead_s / (2.0 * horizon_s)
        intrusion = np.maximum(influence - clearance, 0.0) * discount / influence
        risk = intrusion.max(axis=(2, 3))  # (M, Q)
        path_risk = risk[:, -1]
        risky = path_risk > 0.0
        if not risky.any():
            return
        cost = (
            WAY_OUT_RISK_COST * risk
            + np.hypot(*(candidates - preferred[:, None, :]).transpose(2, 0, 1))
            / np.maximum(top, MIN_VECTOR_NORM)[:, None]
        )
        best = np.argmin(cost, axis=1)
        chosen = candidates[np.arange(m), best]
        robot, chosen, path_risk = robot[risky], chosen[risky], path_risk[risky]
        speed = np.hypot(chosen[:, 0], chosen[:, 1])
        heading_rad = context.heading_rad[robot]
        heading = np.column_stack([np.cos(heading_rad), np.sin(heading_rad)])
        # Standing still keeps the heading (a vote for it, so others cannot drag it on).
        direction = np.where(
            (speed >= MIN_VECTOR_NORM)[:, None],
            chosen / np.maximum(speed, MIN_VECTOR_NORM)[:, None],
            heading,
        )
        votes.add(robot, WAY_OUT_GAIN * path_risk[:, None] * direction, np.ones(robot.size))
        previous = votes.character_speed_m_s[robot]
        votes.character_speed_m_s[robot] = np.where(
            np.isfinite(previous), np.minimum(previous, speed), speed
        )

    def _avoid_faulted_robots(self, context: NavigationContext, votes: _Votes) -> None:
        """Robots isolated by a fault are obstacles where they stopped (or fell).

        A faulted robot takes no part in herding, but its body is still there: every other
        robot goes round it as round a standing circle of :data:`FAULTED_RADIUS_FACTOR`
        times its footprint radius — an articulated character that fell lies on the ground
        and covers more than its footprint. Faults are few, so one pass over the group per
        faulted robot.
        """
        state = context.state
        faulted = np.flatnonzero(state.health == Health.FAULT)
        if not faulted.size:
            return
        position = context.position_xy_m
        velocity = context.velocity_xy_m_s
        lookahead_s = self._parameters.lookahead_s
        for them in faulted:
            centre = state.position_xy_m[them]
            if not np.all(np.isfinite(centre)):
                continue
            radius_m = FAULTED_RADIUS_FACTOR * float(self._radius[them])
            offset = position - centre
            reach = self._static_reach_m + radius_m
            near = (np.hypot(offset[:, 0], offset[:, 1]) < reach) & context.active
            near[them] = False
            robot = np.flatnonzero(near)
            if not robot.size:
                continue
            left = _left_of(context.path_target.projection.tangent_xy[robot])
            probe = _clip_length(velocity[robot] * lookahead_s, self._probe_limit_m)
            now = circle_surface(position[robot], centre, radius_m, fallback_normal_xy=left)
            ahead = circle_surface(
                position[robot] + probe, centre, radius_m, fallback_normal_xy=left
            )
            votes.add(robot, *self._steer(context, robot, now, ahead))

    def _avoid_other_groups(self, context: NavigationContext, votes: _Votes) -> None:
        position = context.position_xy_m
        velocity = context.velocity_xy_m_s
        # A robot whose reading the controller replaced (not finite, absurd) is not a body
        # where the context puts it.
        real = np.all(position == context.state.position_xy_m, axis=1)
        neighbours = find_neighbours(
            position,
            k=OTHER_ROBOTS_CONSIDERED,
            view_radius_m=self._robot_view_m,
            active=context.active,
        )
        index = neighbours.index
        seen = np.where(index >= 0, index, 0)
        rank = self._group_rank
        other = (index >= 0) & (rank[seen] != rank[:, None]) & real[seen]
        robot, column = np.nonzero(other)
        them = index[robot, column]
        relative = _clip_length(
            (velocity[robot] - velocity[them]) * self._parameters.lookahead_s,
            2.0 * self._probe_limit_m,
        )
        # Pairs whose samples cannot come within the influence distance cast no vote.
        gap = neighbours.distance_m[robot, column] - self._radius[robot] - self._radius[them]
        near = gap - np.hypot(relative[:, 0], relative[:, 1]) < self._parameters.influence_m
        robot, them, relative = robot[near], them[near], relative[near]
        if not robot.size:
            return
        # Two coincident robots part: the one of the lower-ranked group to the left.
        part = np.where(rank[robot] < rank[them], 1.0, -1.0)
        self._avoid_pairs(context, votes, robot, them, relative, part)

    def _avoid_mates(self, context: NavigationContext, herding: HerdingTerm, votes: _Votes) -> None:
        """Herd mates closer than ``mate_clearance_m`` (or about to be) are obstacles too.

        Herding keeps the spacing, but near an obstacle its barrier overrules herding (that
        is what it is for), and in a squeeze between the obstacle and the group it pressed
        mates into contact (the split-and-rejoin scene had 1–4 contacts a run). The same
        barrier, with ``mate_clearance_m`` for its influence, holds mates apart there. The
        pairs are the herding term's neighbours at this update (its search, no other): the
        nearest mate of a robot is always among them.
        """
        found = herding.found_neighbours(context)
        position = context.position_xy_m
        arguments = (
            found.index,
            found.distance_m,
            np.ascontiguousarray(context.velocity_xy_m_s, dtype=np.float64),
            self._radius,
            self._group_rank,
            position,
            context.state.position_xy_m,
            self._parameters.lookahead_s,
            2.0 * self._probe_limit_m,
            self._parameters.mate_clearance_m,
        )
        # Room for a few pairs: mostly there are none (fresh (N·k) outputs every update
        # cost more than the pass); a crowd runs the pass again with room for all.
        room = _MATE_PAIRS_ROOM
        while True:
            robot = np.empty(room, dtype=np.intp)
            them = np.empty(room, dtype=np.intp)
            relative = np.empty((room, 2))
            count = _obstacle_kernels.close_mates(*arguments, robot, them, relative)
            if count <= room:
                break
            room = count
        if not count:
            return
        robot, them, relative = robot[:count], them[:count], relative[:count]
        # Two coincident mates part: the lower index to the left.
        part = np.where(robot < them, 1.0, -1.0)
        self._avoid_pairs(
            context,
            votes,
            robot,
            them,
            relative,
            part,
            influence_m=self._parameters.mate_clearance_m,
        )

    def _avoid_pairs(
        self,
        context: NavigationContext,
        votes: _Votes,
        robot: IntArray,
        them: IntArray,
        relative: FloatArray,
        part: FloatArray,
        *,
        influence_m: float | None = None,
    ) -> None:
        """Votes of robots ``robot`` to avoid robots ``them`` (circles of their footprint).

        ``relative``: each pair's probe (relative motion over the look-ahead); ``part``: ±1,
        the side (left of the path, or right) a robot takes where the two coincide.
        """
        position = context.position_xy_m
        fallback = _left_of(context.path_target.projection.tangent_xy[robot]) * part[:, None]
        now = circle_surface(
            position[robot], position[them], self._radius[them], fallback_normal_xy=fallback
        )
        ahead = circle_surface(
            position[robot] + relative,
            position[them],
            self._radius[them],
            fallback_normal_xy=fallback,
        )
        votes.add(robot, *self._steer(context, robot, now, ahead, influence_m=influence_m))

    def _steer(
        self,
        context: NavigationContext,
        robot: IntArray,
        now: SurfacePoint,
        ahead: SurfacePoint,
        *,
        influence_m: float | None = None,
        ahead_closeness_max: float = 1.0,
    ) -> tuple[FloatArray, FloatArray]:
        """Vote vectors ``u·d`` (M, 2) and speed factors (M,) of M robot–obstacle pairs.

        ``influence_m``: the clearance the closeness is measured against (default: the
        parameters' ``influence_m``). ``ahead_closeness_max``: cap of the predicted
        sample's closeness (1: a predicted contact counts as contact; a character's
        predicted overlap counts by its depth, up to :data:`CLOSENESS_MAX`).
        """
        influence = self._parameters.influence_m if influence_m is None else influence_m
        radius = self._radius[robot]
        path_tangent = context.path_target.projection.tangent_xy[robot]
        heading_rad = context.heading_rad[robot]
        heading = np.column_stack([np.cos(heading_rad), np.sin(heading_rad)])
        closeness_now = np.clip(
            (influence - (now.signed_distance_m - radius)) / influence, 0.0, CLOSENESS_MAX
        )
        closeness_ahead = np.clip(
            (influence - (ahead.signed_distance_m - radius)) / influence, 0.0, ahead_closeness_max
        )
        urgency_now = closeness_now**2 / np.maximum(1.0 - closeness_now, CONTACT_CLEARANCE_FRACTION)
        urgency_ahead = closeness_ahead**2
        blend = urgency_now[:, None] * _around(
            now.normal_xy, closeness_now, path_tangent
        ) + urgency_ahead[:, None] * _around(ahead.normal_xy, closeness_ahead, path_tangent)
        length = np.hypot(blend[:, 0], blend[:, 1])
        urgency = np.maximum(urgency_now, urgency_ahead)
        # Opposite samples (a probe beyond a thin obstacle) may cancel: then no direction.
        vector = np.where(
            (length >= MIN_VECTOR_NORM)[:, None],
            blend * (urgency / np.where(length >= MIN_VECTOR_NORM, length, 1.0))[:, None],
            0.0,
        )
        normal = np.where((urgency_ahead > urgency_now)[:, None], ahead.normal_xy, now.normal_xy)
        closeness = np.minimum(np.maximum(closeness_now, closeness_ahead), 1.0)
        into = np.maximum(-np.sum(heading * normal, axis=1), 0.0)
        return vector, 1.0 - closeness * into
