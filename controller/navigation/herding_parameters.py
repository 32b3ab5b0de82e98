"""What the herding terms are given: parameters for the group, and gains per robot.

:class:`HerdingParameters` holds the paper's spacing, visibility and gains for a team;
:class:`HerdingGains` the gains again, one value per robot, for robot types (or tuning
candidates side by side) with their own. See :mod:`herdsman.controller.navigation.herding`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.hal.types import FloatArray

__all__ = ["HerdingGains", "HerdingParameters"]


@dataclass(frozen=True, kw_only=True)
class HerdingParameters:
    """Parameters of the herding and velocity-matching terms.

    The defaults were tuned on the reduced-order plant with the shipped teams and a
    30-robot group on the s_bend and on a closed twisting loop (diff-drive and point-mass
    robots at 0.8–1.2 m/s on 10 m wide courses, navigation at 10 Hz). The settled spacing
    depends little on the gains (it is set by the geometry of eq. 3, see
    :mod:`herdsman.controller.navigation.herding`): ``kp_per_s`` 0.25 → 2 moved the mean
    nearest-neighbour distance by under 2 % of D while the yaw-rate oscillation rose by
    50 %; 1.0 is the compromise.
    ``speed_gain_per_s`` 0.5 → 2 tightened the spacing error from 0.11 D to 0.08 D on the
    s_bend but tripled the oscillation of the mixed default team; 0.5 is kept.
    ``kd = 1`` makes the law follow the neighbours' velocity rather than the robot's own
    (lower oscillation than 0 or 0.5); ``velocity_matching_weight`` 0.5 damps heading
    oscillation by about 15 % at no cost in spacing.

    Attributes:
        spacing_m: The paper's D: desired distance to each visible neighbour, in m (> 0,
            less than ``view_radius_m``).
        n_neighbours: The paper's n: most neighbours a robot herds with (≥ 1).
        view_radius_m: Farthest distance at which a neighbour is visible, in m (> 0).
        fov_deg: Full angle of the forward field of view, in degrees, in (0, 360].
        kp_per_s: Proportional gain k_p of eq. 4–5, in 1/s (≥ 0).
        kd: Derivative gain k_d of eq. 4–5, dimensionless (≥ 0).
        weight: Weight of the herding vote relative to path following (≥ 0).
        velocity_matching_weight: Weight of the velocity-matching vote (≥ 0; 0 disables it).
        speed_gain_per_s: k_v of the speed law, in 1/s (≥ 0).
        same_group_only: Herd only with robots of the same group.

    Raises:
        ValueError: a value out of its range, not finite, or of the wrong type.
    """

    spacing_m: float = 2.0
    n_neighbours: int = 6
    view_radius_m: float = 5.0
    fov_deg: float = 360.0
    kp_per_s: float = 1.0
    kd: float = 1.0
    weight: float = 1.0
    velocity_matching_weight: float = 0.5
    speed_gain_per_s: float = 0.5
    same_group_only: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.n_neighbours, bool) or not isinstance(self.n_neighbours, int):
            raise ValueError(
                f"HerdingParameters.n_neighbours must be an integer, got {self.n_neighbours!r}"
            )
        if self.n_neighbours < 1:
            raise ValueError(
                f"HerdingParameters.n_neighbours must be at least 1, got {self.n_neighbours}"
            )
        for name in ("spacing_m", "view_radius_m", "fov_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"HerdingParameters.{name} must be finite and > 0, got {value}")
        for name in ("kp_per_s", "kd", "weight", "velocity_matching_weight", "speed_gain_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HerdingParameters.{name} must be finite and ≥ 0, got {value}")
        if self.fov_deg > 360.0:
            raise ValueError(f"HerdingParameters.fov_deg must be at most 360, got {self.fov_deg}")
        if self.spacing_m >= self.view_radius_m:
            raise ValueError(
                f"HerdingParameters.spacing_m ({self.spacing_m}) must be less than "
                f"view_radius_m ({self.view_radius_m}): a robot must see a neighbour at D"
            )
        if not isinstance(self.same_group_only, bool):
            raise ValueError(
                f"HerdingParameters.same_group_only must be a bool, got {self.same_group_only!r}"
            )

    @property
    def fov_rad(self) -> float:
        """The field of view in radians."""
        return math.radians(self.fov_deg)


_PER_ROBOT_GAINS: Final = (
    "kp_per_s",
    "kd",
    "weight",
    "velocity_matching_weight",
    "speed_gain_per_s",
)


@dataclass(frozen=True)
class HerdingGains:
    """The gains of :class:`HerdingParameters`, one value per robot.

    Robot types realise a herding request differently (a bicycle cannot side-step, a
    hopper changes velocity only in flight), so each type may have its own gains; a tuner
    also evaluates several candidates side by side in one group. Build it with
    :meth:`uniform` (every robot the same) or :meth:`per_robot`.

    Attributes:
        kp_per_s: (N,) k_p of eq. 4–5, in 1/s.
        kd: (N,) k_d, dimensionless.
        weight: (N,) weight of the herding vote.
        velocity_matching_weight: (N,) weight of the velocity-matching vote.
        speed_gain_per_s: (N,) k_v of the speed law, in 1/s.

    Raises:
        ValueError: arrays not of one shape (N,), or values negative or not finite.
    """

    kp_per_s: FloatArray
    kd: FloatArray
    weight: FloatArray
    velocity_matching_weight: FloatArray
    speed_gain_per_s: FloatArray

    def __post_init__(self) -> None:
        shape = np.shape(self.kp_per_s)
        for name in _PER_ROBOT_GAINS:
            values = np.array(getattr(self, name), dtype=np.float64)
            if values.ndim != 1 or values.shape != shape:
                raise ValueError(
                    f"HerdingGains.{name} must have shape {shape} like kp_per_s, got {values.shape}"
                )
            if not (np.isfinite(values).all() and (values >= 0.0).all()):
                raise ValueError(f"HerdingGains.{name} must be finite and ≥ 0")
            values.setflags(write=False)
            object.__setattr__(self, name, values)

    @property
    def n_robots(self) -> int:
        """How many robots the gains are for."""
        return int(self.kp_per_s.shape[0])

    @classmethod
    def uniform(cls, parameters: HerdingParameters, n_robots: int) -> HerdingGains:
        """The gains of ``parameters`` for each of ``n_robots`` robots."""
        return cls(
            **{
                name: np.full(n_robots, float(getattr(parameters, name)))
                for name in _PER_ROBOT_GAINS
            }
        )

    @classmethod
    def per_robot(cls, parameters: Sequence[HerdingParameters]) -> HerdingGains:
        """The gains of each robot's own parameters (their other fields are not read)."""
        return cls(
            **{
                name: np.array([float(getattr(item, name)) for item in parameters])
                for name in _PER_ROBOT_GAINS
            }
        )
