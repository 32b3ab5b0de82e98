"""Fleeing a herder: the sheep's side of the shepherding model, as a navigation term.

In Strömbom et al.'s model ("Solving the shepherding problem: heuristics for herding
autonomous, interacting agents", J. R. Soc. Interface 11: 20140719, 2014) each sheep moves
away from the shepherd when it is within the sheep's flight distance ``r_s``, while
attraction to its neighbours keeps the flock together. Here the attraction is the herding
term's (:mod:`herdsman.controller.navigation.herding`, the paper's desired position among
the neighbours) and path following still votes; this term adds the repulsion.

For robot i and each herder h (a
:class:`~herdsman.controller.navigation.obstacle_shapes.Character` the team names as one),
with ``d`` the distance between their centres and ``F = flight_distance_m``:

* **closeness** ``q = clip((F − d) / F, 0, 1)``: 0 at the flight distance, 1 with the herder
  on top of the robot;
* **direction** away from the herder, ``(p_i − p_h) / d`` (with the herder exactly on the
  robot: the way the herder is going, else along the path);
* the vote is ``V = Σ_h q_h · û_h``, direction ``V`` with weight ``weight · |V|`` — rising
  linearly as the herder comes closer (Strömbom's repulsion is constant within ``r_s``; a
  ramp does not jolt a robot the moment it comes within reach);
* **speed**: ``s_path + (s_flee − s_path) · max_h q_h``, from the path's speed up to
  ``flee_speed_m_s`` (or the robot's top speed) as the herder closes in.

The vote is edge-gated like herding's: a robot at the lane's edge steers back in first.
The herder's contact is still the avoidance term's business
(:mod:`herdsman.controller.navigation.obstacles`): every herder is also a character avoided
along its predicted track.

A herder whose motion reacts to the group
(:class:`~herdsman.controller.navigation.obstacle_shapes.ReactiveCharacter`, e.g. the
pursuing herder of :mod:`herdsman.controller.navigation.pursuit`) is told the group's state
at the start of every :meth:`FleeTerm.compute`; the navigation controller runs this term
before the avoidance term, so that both, and the metrics, see it where it is now.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM
from herdsman.controller.navigation.obstacle_shapes import Character, ReactiveCharacter
from herdsman.controller.navigation.terms import NavigationContext, TermOutput

__all__ = ["FleeParameters", "FleeTerm"]


@dataclass(frozen=True, kw_only=True)
class FleeParameters:
    """How robots flee a herder (see the module docstring).

    Attributes:
        flight_distance_m: Distance between centres within which a robot flees (> 0).
        weight: Weight of the vote with the herder on top of the robot (≥ 0).
        flee_speed_m_s: Speed asked for then (> 0); None: each robot's top speed.

    Raises:
        ValueError: a parameter out of its range or not finite.
    """

    flight_distance_m: float = 4.0
    weight: float = 2.0
    flee_speed_m_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.flight_distance_m) and self.flight_distance_m > 0.0):
            raise ValueError(
                f"flight_distance_m must be positive and finite, got {self.flight_distance_m}"
            )
        if not (math.isfinite(self.weight) and self.weight >= 0.0):
            raise ValueError(f"weight must be finite and ≥ 0, got {self.weight}")
        speed = self.flee_speed_m_s
        if speed is not None and not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"flee_speed_m_s must be positive and finite, got {speed}")


class FleeTerm:
    """The flee navigation term: robots move away from herders within their flight distance.

    Args:
        herders: The characters to flee from.
        max_speed_m_s: (N,) or scalar top speeds (the flee speed is at most these).
        parameters: Flight distance, weight, flee speed.
        n_robots: N, when ``max_speed_m_s`` is a scalar.

    Raises:
        ValueError: speeds negative or not finite, or no N.
    """

    def __init__(
        self,
        herders: Sequence[Character],
        *,
        max_speed_m_s: npt.ArrayLike,
        parameters: FleeParameters,
        n_robots: int | None = None,
    ) -> None:
        top = np.asarray(max_speed_m_s, dtype=np.float64)
        if top.ndim == 0:
            if n_robots is None:
                raise ValueError("a scalar max_speed_m_s needs n_robots")
            top = np.full(n_robots, float(top))
        if top.ndim != 1 or not (np.isfinite(top).all() and (top >= 0.0).all()):
            raise ValueError("max_speed_m_s must be (N,), finite and not negative")
        self._herders = tuple(herders)
        self._parameters = parameters
        flee = parameters.flee_speed_m_s
        self._flee_speed_m_s: FloatArray = top if flee is None else np.minimum(top, flee)
        self._n = int(top.shape[0])

    @property
    def herders(self) -> tuple[Character, ...]:
        """The characters robots flee from."""
        return self._herders

    @property
    def parameters(self) -> FleeParameters:
        """Flight distance, weight and flee speed."""
        return self._parameters

    def compute(self, context: NavigationContext) -> TermOutput:
        """Tell reactive herders the group's state, then vote (see the module docstring).

        Args:
            context: The group's state at this update.

        Returns:
            Direction ``Σ q·û``, weight ``weight · |Σ q·û|`` (0 for inactive robots), the
            flee speed; all finite.

        Raises:
            ValueError: the context does not have the N robots the term was built for.
        """
        n = self._n
        position = context.position_xy_m
        if position.shape != (n, 2):
            raise ValueError(f"context has {position.shape[0]} robots, the term was built for {n}")
        time_s = context.state.time_s
        for herder in self._herders:
            if isinstance(herder, ReactiveCharacter):
                herder.observe(position, context.active, time_s, context.period_s)
        flight_m = self._parameters.flight_distance_m
        vector = np.zeros((n, 2))
        closest = np.zeros(n)
        along_path = context.path_target.projection.tangent_xy
        for herder in self._herders:
            centre = np.asarray(herder.position_at(time_s), dtype=np.float64)
            if not np.isfinite(centre).all():
                continue
            offset = position - centre
            distance = np.hypot(offset[:, 0], offset[:, 1])
            closeness = np.clip((flight_m - distance) / flight_m, 0.0, 1.0)
            closeness = np.where(np.isfinite(closeness), closeness, 0.0)
            near = closeness > 0.0
            if not near.any():
                continue
            going = np.asarray(herder.velocity_at(time_s), dtype=np.float64)
            going_m_s = float(np.hypot(going[0], going[1])) if np.isfinite(going).all() else 0.0
            # On top of the robot, no side is away: go the herder's way, else the path's.
            fallback = (
                np.broadcast_to(going / going_m_s, (n, 2))
                if going_m_s >= MIN_VECTOR_NORM
                else along_path
            )
            apart = distance >= MIN_VECTOR_NORM
            away = np.where(
                apart[:, None], offset / np.where(apart, distance, 1.0)[:, None], fallback
            )
            vector += closeness[:, None] * away
            closest = np.maximum(closest, closeness)
        active = context.active
        vector = np.where(active[:, None] & np.isfinite(vector), vector, 0.0)
        strength = np.hypot(vector[:, 0], vector[:, 1])
        weight = np.where(active, self._parameters.weight * strength, 0.0)
        path_speed = context.path_target.speed_m_s
        wanted: FloatArray = path_speed + (self._flee_speed_m_s - path_speed) * closest
        wanted = np.where(np.isfinite(wanted), np.maximum(wanted, 0.0), 0.0)
        return TermOutput(vector, weight, wanted)
