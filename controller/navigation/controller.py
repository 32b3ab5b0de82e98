"""The navigation controller: one desired velocity per robot, for the whole group at once.

One update, all robots, no Python loop over robots:

1. **Project** every robot onto the path, starting from a hint per robot: its arc length at
   the previous update advanced by its along-track speed times the period (what it should
   be now). That keeps each robot on its own branch where the course passes close to
   itself, and makes the projection's local search start where the robot really is.
2. **Terms vote.** Path following
   (:class:`~herdsman.controller.navigation.path_following.PathFollowing`)
   gives a unit direction to its target with weight 1. Further terms (herding, obstacle
   avoidance, neighbour-velocity matching:
   :class:`~herdsman.controller.navigation.terms.NavigationTerm`)
   give a direction and a weight each. They are combined as

   ``d = u_path + Σ_k (1 − edge_urgency) · w_k · u_k``

   with ``u`` the unit direction of each vote. The gate ``(1 − edge_urgency)`` fades every
   other term out as a robot nears an edge, so a robot at or beyond an edge follows only
   the path term back inside ("steer back before anything else"). A term whose vote sets
   ``edge_gated = False`` (obstacle avoidance) is not faded: an obstacle by an edge must
   still be avoided. The desired heading is
   the direction of ``d``; where ``d`` vanishes (votes cancelling) it is the path term's.
   When the terms start with a herding term (and its velocity-matching term), their votes
   and the path term's are summed in one compiled pass
   (:meth:`~herdsman.controller.navigation.herding.HerdingTerm.vote_sums`), the same sums to the
   bit; the other terms are added one by one after them.
3. **Speed.** The requested speed is the nominal speed, or a weighted average of it
   (weight 1) with the speeds of the terms that ask for one (weights
   ``(1 − edge_urgency) · w_k``), capped by the path term's end-of-path braking profile
   (:attr:`~herdsman.controller.navigation.path_following.PathTarget.speed_limit_m_s`). It is
   then multiplied by ``max(cos e, 0)``, with ``e`` the angle between the desired heading
   and the robot's current heading: the part of the requested velocity along where the
   robot is pointing. A robot that must turn more than 90° is asked to stop and turn
   first instead of driving away from where it should go; a small heading error costs
   almost nothing (cos 20° ≈ 0.94).
4. **Clamp** to each robot's mobility limits over one period
   (:func:`~herdsman.controller.navigation.limits.clamp_to_mobility`).

Robots that are not active (faulted), or whose reading is not finite (or absurd: more
than 10⁹ m from the origin, faster than 10⁶ m/s), get speed 0 and keep their current
heading. The output is always finite.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import BoolArray, FloatArray, PlantSpec, PlantState
from herdsman.controller.navigation import _steering_kernels
from herdsman.controller.navigation._split import run_rows
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import HerdingTerm, VelocityMatchingTerm
from herdsman.controller.navigation.path import (
    DEFAULT_HINT_WINDOW_M,
    CatmullRomPath,
    PathProjection,
)
from herdsman.controller.navigation.path_following import PathFollowing, PathTarget
from herdsman.controller.navigation.terms import NavigationContext, NavigationTerm

BRAKING_ACCEL_FRACTION: Final = 0.5
"""Robots brake for the end of an open path at this fraction of their acceleration limit,
so the stop stays feasible with margin under the per-period speed clamp."""

# Braking decelerations are kept in this band so that a zero or infinite acceleration
# limit still gives a finite, positive braking profile.
_BRAKING_DECEL_RANGE_M_S2: Final = (1e-3, 1e3)
# Readings beyond these are treated as missing (see update).
_PLAUSIBLE_POSITION_M: Final = 1e9
_PLAUSIBLE_SPEED_M_S: Final = 1e6
# Largest prediction step of the projection hint, so that a velocity glitch cannot move a
# hint far from where the robot was.
_HINT_PREDICTION_LIMIT_M: Final = DEFAULT_HINT_WINDOW_M / 4.0


@dataclass(frozen=True, kw_only=True)
class NavigationParameters:
    """User-facing navigation parameters.

    Attributes:
        nominal_speed_m_s: Speed along the path the user asks for.
        lookahead_s: Path-following look-ahead time (the paper tunes it by annealing).
        edge_margin_m: Band inside each edge where the urge to return rises from 0 to 1.
        keep_lane: Follow the path at the robot's own lateral offset rather than converge
            onto the centre line (see :class:`PathFollowing`).

    Raises:
        ValueError: a parameter negative or not finite.
    """

    nominal_speed_m_s: float
    lookahead_s: float
    edge_margin_m: float
    keep_lane: bool = False

    def __post_init__(self) -> None:
        for name in ("nominal_speed_m_s", "lookahead_s", "edge_margin_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"NavigationParameters.{name} must be finite and ≥ 0, got {value}")


def _limit_array(values: npt.ArrayLike, name: str) -> FloatArray:
    array = np.array(values, dtype=np.float64)
    if array.ndim != 1:
        raise ValueError(f"{name} must have shape (N,), got {array.shape}")
    if np.isnan(array).any() or (array < 0.0).any():
        raise ValueError(f"{name} must not be negative or NaN")
    array.setflags(write=False)
    return array


def wanted_heading(
    path_direction_xy: FloatArray,
    sums: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None,
    yaw_rad: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The heading of the summed votes (else of the path) and the cosine of its error.

    Returns ``(wanted_rad, cos_error)``, (N,) each: the heading of ``d`` (else of the path
    direction), in rad, and the cosine of its difference from the current yaw.

    For ``_steering_kernels.steer_and_clamp``'s ``wanted_rad`` and ``wanted_cos_error``, in
    SIMD loops (``_steering_kernels.wanted_headings``, split over threads where that pays):
    an arctangent within three ulps of libm's ``atan2``, and a cosine within two ulps of
    libm's. numpy's ``arctan2`` is a SIMD loop only on CPUs with AVX-512; elsewhere it calls
    libm for every robot (0.25 ms for 10,000 robots on an AVX2 EPYC, a tenth of a
    navigation update there). Where ``d`` is not finite the angle is NaN, and the pass
    does not read it.

    Args:
        path_direction_xy: (N, 2) the path term's unit directions.
        sums: ``(dx, dy, speed_sum, speed_weight)`` of the votes, or None without terms.
        yaw_rad: (N,) current headings, in rad.
    """
    if sums is None:
        x, y = path_direction_xy[:, 0], path_direction_xy[:, 1]
    else:
        x, y = sums[0], sums[1]
    n = yaw_rad.shape[0]
    wanted = np.empty(n)
    error = np.empty(n)
    sine = np.empty(n)
    cosine = np.empty(n)
    run_rows(
        _steering_kernels.wanted_headings,
        _steering_kernels.wanted_headings_split,
        n,
        x,
        y,
        yaw_rad,
        wanted,
        error,
        sine,
        cosine,
    )
    return wanted, cosine


class NavigationController:
    """Desired velocity of every robot: path following, edges, mobility clamps.

    Args:
        path: The course.
        max_speed_m_s: (N,) per-robot speed limits (``PlantSpec.max_speed_m_s``).
        max_accel_m_s2: (N,) per-robot acceleration limits.
        max_turn_rate_rad_s: (N,) per-robot yaw-rate limits.
        parameters: Nominal speed, look-ahead time and edge margin.
        terms: Further navigation terms, combined with path following as described in
            the module docstring.
        lookahead_per_robot_s: (N,) each robot's own look-ahead time, replacing
            ``parameters.lookahead_s`` (see :class:`PathFollowing`); None: every robot
            uses ``parameters.lookahead_s``.
        path_offset_xy_m: (N, 2) where each robot's copy of the path lies: a robot follows
            the path translated by its offset (projections and targets are then in the
            path's own frame, world position minus offset). Side-by-side copies of a
            scenario, far apart in one plant, so share one controller. None: no offset.

    Raises:
        ValueError: limit arrays of different lengths, negative or NaN, parameters the
            path cannot use (an edge margin wider than the half width), per-robot arrays
            of another length.
    """

    def __init__(
        self,
        path: CatmullRomPath,
        *,
        max_speed_m_s: npt.ArrayLike,
        max_accel_m_s2: npt.ArrayLike,
        max_turn_rate_rad_s: npt.ArrayLike,
        parameters: NavigationParameters,
        terms: Sequence[NavigationTerm] = (),
        lookahead_per_robot_s: npt.ArrayLike | None = None,
        path_offset_xy_m: npt.ArrayLike | None = None,
    ) -> None:
        self._max_speed_m_s = _limit_array(max_speed_m_s, "max_speed_m_s")
        self._max_accel_m_s2 = _limit_array(max_accel_m_s2, "max_accel_m_s2")
        self._max_turn_rate_rad_s = _limit_array(max_turn_rate_rad_s, "max_turn_rate_rad_s")
        n = int(self._max_speed_m_s.shape[0])
        if self._max_accel_m_s2.shape[0] != n or self._max_turn_rate_rad_s.shape[0] != n:
            raise ValueError(
                "max_speed_m_s, max_accel_m_s2 and max_turn_rate_rad_s must have the same "
                f"length, got {n}, {self._max_accel_m_s2.shape[0]} and "
                f"{self._max_turn_rate_rad_s.shape[0]}"
            )
        self._n = n
        self._path = path
        self._parameters = parameters
        self._terms = tuple(terms)
        if lookahead_per_robot_s is not None and np.shape(lookahead_per_robot_s) != (n,):
            raise ValueError(
                f"lookahead_per_robot_s must have shape ({n},), "
                f"got {np.shape(lookahead_per_robot_s)}"
            )
        self._path_offset_xy_m: FloatArray | None = None
        if path_offset_xy_m is not None:
            offset = np.array(path_offset_xy_m, dtype=np.float64)
            if offset.shape != (n, 2) or not np.isfinite(offset).all():
                raise ValueError(f"path_offset_xy_m must be ({n}, 2) and finite")
            offset.setflags(write=False)
            self._path_offset_xy_m = offset if offset.any() else None
        braking = np.clip(BRAKING_ACCEL_FRACTION * self._max_accel_m_s2, *_BRAKING_DECEL_RANGE_M_S2)
        self._following = PathFollowing(
            path,
            nominal_speed_m_s=parameters.nominal_speed_m_s,
            lookahead_s=parameters.lookahead_s,
            edge_margin_m=parameters.edge_margin_m,
            braking_decel_m_s2=braking,
            keep_lane=parameters.keep_lane,
            lookahead_per_robot_s=lookahead_per_robot_s,
        )
        self._hint_s_m = np.full(n, np.nan)
        self._last_heading_rad: FloatArray | None = None
        self._last_target: PathTarget | None = None

    @classmethod
    def from_spec(
        cls,
        path: CatmullRomPath,
        spec: PlantSpec,
        parameters: NavigationParameters,
        *,
        terms: Sequence[NavigationTerm] = (),
    ) -> NavigationController:
        """A controller for every robot of ``spec``, with the limits of each robot's type.

        Args:
            path: The course.
            spec: The plant's spec.
            parameters: Navigation parameters.
            terms: Further navigation terms.
        """
        return cls(
            path,
            max_speed_m_s=spec.max_speed_m_s,
            max_accel_m_s2=spec.max_accel_m_s2,
            max_turn_rate_rad_s=spec.max_turn_rate_rad_s,
            parameters=parameters,
            terms=terms,
        )

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return self._n

    @property
    def path_offset_xy_m(self) -> FloatArray | None:
        """(N, 2) where each robot's copy of the path lies (read-only), or None."""
        return self._path_offset_xy_m

    @property
    def path(self) -> CatmullRomPath:
        """The course."""
        return self._path

    @property
    def parameters(self) -> NavigationParameters:
        """Navigation parameters."""
        return self._parameters

    @property
    def path_following(self) -> PathFollowing:
        """The built-in path-following term."""
        return self._following

    @property
    def terms(self) -> tuple[NavigationTerm, ...]:
        """The further terms, in the order they vote (e.g. to read a herding term's state)."""
        return self._terms

    @property
    def last_projection(self) -> PathProjection | None:
        """Every robot's projection onto the path at the latest update (None before one).

        For metrics: ``s_m`` is progress along the path, ``lateral_m`` the offset from the
        centre line.
        """
        return None if self._last_target is None else self._last_target.projection

    @property
    def last_target(self) -> PathTarget | None:
        """The path-following term's full result at the latest update (None before one)."""
        return self._last_target

    @property
    def hint_s_m(self) -> FloatArray:
        """(N,) arc length each robot's next projection starts from (NaN: none yet)."""
        return self._hint_s_m.copy()

    def reset(self) -> None:
        """Forget the projection hints and last headings (e.g. after robots were moved)."""
        self._hint_s_m = np.full(self._n, np.nan)
        self._last_heading_rad = None
        self._last_target = None

    def update(
        self, state: PlantState, *, period_s: float, active: BoolArray | None = None
    ) -> DesiredVelocity:
        """Desired velocity of every robot.

        Args:
            state: The group's state.
            period_s: Time until the next navigation update, in s (the horizon of the
                mobility clamps and of the hint prediction).
            active: (N,) robots to navigate; the others (e.g. faulted) get speed 0 and
                keep their yaw. None: every robot.

        Returns:
            Finite desired headings and speeds for all N robots.

        Raises:
            SpecError: the state or ``active`` does not have N robots.
            ValueError: ``period_s`` not positive and finite.
        """
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be positive and finite, got {period_s}")
        n = self._n
        if state.n_robots != n:
            raise SpecError(f"state has {state.n_robots} robots, navigation was built for {n}")
        position = np.asarray(state.position_xy_m, dtype=np.float64)
        velocity = np.asarray(state.velocity_xy_m_s, dtype=np.float64)
        yaw = np.asarray(state.yaw_rad, dtype=np.float64)
        # A reading that is not finite, or absurd (farther than a million km, faster than
        # 1000 km/s), is no reading: that robot is stopped like a faulted one.
        usable = np.empty(n, dtype=np.bool_)
        enabled = np.empty(n, dtype=np.bool_)
        if active is None:
            active_array = usable  # read after it is written: enabled = usable
        else:
            active_array = np.asarray(active, dtype=np.bool_)
            if active_array.shape != (n,):
                raise SpecError(f"active has shape {active_array.shape}, expected ({n},)")
        all_usable = _steering_kernels.usable_readings(
            position,
            velocity,
            yaw,
            active_array,
            _PLAUSIBLE_POSITION_M,
            _PLAUSIBLE_SPEED_M_S,
            usable,
            enabled,
        )
        if not all_usable:
            position = np.where(usable[:, None], position, self._parking_xy_m())
            velocity = np.where(usable[:, None], velocity, 0.0)
            yaw = np.where(np.isfinite(yaw), yaw, self._previous_heading(np.zeros(n)))

        offset = self._path_offset_xy_m
        on_path_frame = position if offset is None else position - offset
        target = self._following.compute(on_path_frame, velocity, self._hint_s_m)
        projection = target.projection
        hint = np.empty(n)
        if _steering_kernels.advance_hints(
            projection.s_m,
            target.along_track_speed_m_s,
            period_s,
            _HINT_PREDICTION_LIMIT_M,
            usable,
            self._path.wrap_mode,
            self._path.length_m,
            self._hint_s_m,
            hint,
        ):
            self._hint_s_m = hint
        else:  # an arc length too large for the fast wrap: wrap exactly
            advance = np.clip(
                target.along_track_speed_m_s * period_s,
                -_HINT_PREDICTION_LIMIT_M,
                _HINT_PREDICTION_LIMIT_M,
            )
            self._hint_s_m = np.where(
                usable, self._path.wrap_s(projection.s_m + advance), self._hint_s_m
            )

        # The current heading is the yaw for every model: a point mass's yaw follows the
        # direction it is driven in at its turn-rate limit (see sim_backend.reduced_order).
        context = NavigationContext(
            state=state,
            position_xy_m=position,
            velocity_xy_m_s=velocity,
            heading_rad=yaw,
            active=enabled,
            period_s=period_s,
            path=self._path,
            path_target=target,
        )
        sums = self._vote_sums(context)
        # Steps 2 (after the votes) to 4 of the module docstring, and the substitution for
        # robots not enabled, in one compiled pass (``_steering_kernels.steer_and_clamp``): the
        # numpy operations of ``clamp_to_mobility`` and friends, one robot at a time. Arrays
        # go in as they are (numba takes any strides): no contiguous copies.
        heading = np.empty(n)
        speed = np.empty(n)
        dx, dy, speed_sum, speed_weight = sums if sums is not None else (yaw,) * 4
        wanted, wanted_cos_error = wanted_heading(target.direction_xy, sums, yaw)
        run_rows(
            _steering_kernels.steer_and_clamp,
            _steering_kernels.steer_and_clamp_split,
            n,
            target.direction_xy,
            dx,
            dy,
            speed_sum,
            speed_weight,
            sums is not None,
            wanted,
            wanted_cos_error,
            target.speed_m_s,
            target.speed_limit_m_s,
            self._parameters.nominal_speed_m_s,
            yaw,
            velocity,
            enabled,
            self._max_speed_m_s,
            self._max_accel_m_s2,
            self._max_turn_rate_rad_s,
            period_s,
            heading,
            speed,
        )
        desired = DesiredVelocity(heading, speed)
        self._last_heading_rad = desired.heading_rad
        self._last_target = target
        return desired

    # --- helpers --------------------------------------------------------------------------

    def _parking_xy_m(self) -> FloatArray:
        # Where a robot without a finite reading is projected from: its last closest path
        # point, else the start of the path. Only keeps the arrays finite; it is inactive.
        if self._last_target is not None:
            closest = self._last_target.projection.closest_xy_m
        else:
            closest = np.broadcast_to(self._path.point_at(0.0)[:2], (self._n, 2))
        if self._path_offset_xy_m is None:
            return closest
        parked: FloatArray = closest + self._path_offset_xy_m
        return parked

    def _previous_heading(self, default: FloatArray) -> FloatArray:
        return default if self._last_heading_rad is None else self._last_heading_rad

    def _vote_sums(
        self, context: NavigationContext
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
        """Sums of the votes: ``d`` (x and y), weighted speeds and speed weights (N,) each.

        None when there are no further terms (path following alone decides).

        Raises:
            ValueError: a term voted with arrays of the wrong shape.
        """
        if not self._terms:
            return None
        target = context.path_target
        n = self._n
        gate = 1.0 - target.edge_urgency
        terms: Sequence[NavigationTerm] = self._terms
        first = terms[0]
        if isinstance(first, HerdingTerm):
            # Herding (and its velocity matching) first: their votes and the path term's
            # summed in one compiled pass, the same sums as the loop below gives.
            second = terms[1] if len(terms) > 1 else None
            matching = (
                second
                if isinstance(second, VelocityMatchingTerm) and second.herding is first
                else None
            )
            dx, dy, speed_sum, speed_weight = first.vote_sums(
                context,
                nominal_speed_m_s=self._parameters.nominal_speed_m_s,
                matching=matching,
            )
            terms = terms[1 if matching is None else 2 :]
        else:
            dx = target.direction_xy[:, 0].copy()
            dy = target.direction_xy[:, 1].copy()
            speed_sum = np.full(n, self._parameters.nominal_speed_m_s)
            speed_weight = np.ones(n)
        for term in terms:
            vote = term.compute(context)
            direction = np.asarray(vote.direction_xy, dtype=np.float64)
            weight = np.asarray(vote.weight, dtype=np.float64)
            if direction.shape != (n, 2) or weight.shape != (n,):
                raise ValueError(
                    f"{type(term).__name__} voted with shapes {direction.shape} and "
                    f"{weight.shape}, expected ({n}, 2) and ({n},)"
                )
            if vote.speed_m_s is None:
                speed = weight  # not read
            else:
                speed = np.asarray(vote.speed_m_s, dtype=np.float64)
                if speed.shape != (n,):
                    raise ValueError(
                        f"{type(term).__name__} asked for speeds of shape {speed.shape}, "
                        f"expected ({n},)"
                    )
            _steering_kernels.accumulate_vote(
                direction,
                weight,
                gate,
                bool(vote.edge_gated),
                speed,
                vote.speed_m_s is not None,
                dx,
                dy,
                speed_sum,
                speed_weight,
            )
        return dx, dy, speed_sum, speed_weight
