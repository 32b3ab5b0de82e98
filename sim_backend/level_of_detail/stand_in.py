"""The reduced-order stand-in of an articulated robot: a unicycle with its model's lags.

A stand-in is what Brogan & Hodgins (2002, "Simulation level of detail for multiagent
control") call a simplified simulation: it answers a desired velocity the way the
articulated robot does on average, without its legs, wheels or balance. Per robot
(arrays over every robot of the plant; ``dt`` the time advanced)::

    speed     u ← s + (u − s) e^(−dt/τ_u),  then  |Δu| ≤ a_max dt,  0 ≤ u ≤ v_max
    heading   ψ ← ψ + clip(wrap(h − ψ) (1 − e^(−dt/τ_ψ)), ±ω_max dt)
    position  p ← p + dt ū (cos ψ̄, sin ψ̄)       (ū, ψ̄: the step's mean speed and heading)

with (h, s) the desired heading and speed, a_max, v_max, ω_max the robot's mobility limits
and τ_u, τ_ψ its model's speed and heading lags (:data:`LAGS_S`). A stopped stand-in (no
goal, faulted, plant inactive or stopped) brakes at its acceleration limit to a standstill
and keeps its heading. The lags are those the
robustness comparison measured for the articulated models (``herdsman compare``, seed 1:
the time shift that best aligns the realised with the requested speed and heading).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, PlantSpec

__all__ = ["DEFAULT_LAGS_S", "LAGS_S", "LEANING_MODELS", "StandIns"]

LAGS_S: Final[Mapping[str, tuple[float, float]]] = {
    # (speed lag, heading lag), s: hoppers change velocity only in flight (about one hop);
    # bicycles lean before they turn and pedal against their inertia.
    "hopper": (0.48, 0.41),
    "bicycle": (1.0, 0.77),
    "diff_drive": (0.052, 0.5),
    "point_mass": (0.057, 0.033),
}
"""Speed and heading lag of each model's stand-in (s)."""
DEFAULT_LAGS_S: Final = (0.5, 0.5)
"""Lags of a model without measured ones (s)."""
LEANING_MODELS: Final = frozenset({"bicycle"})
"""Models whose stand-in reports the roll of a steady turn (a bicycle leans into it)."""

_MOVING_M_S: Final = 0.05
"""Below this speed an articulated robot's heading of motion is its body's yaw."""


class StandIns:
    """The stand-in state of every robot of a plant.

    Rows of robots that are articulated are kept but not used.

    Args:
        spec: The plant's spec: each robot's model picks its lags, its limits bound the
            motion.
    """

    def __init__(self, spec: PlantSpec) -> None:
        n = spec.n_robots
        lags = np.array([LAGS_S.get(robot.model, DEFAULT_LAGS_S) for robot in spec.robots])
        self._speed_lag_s = lags[:, 0].copy() if n else np.zeros(0)
        self._heading_lag_s = lags[:, 1].copy() if n else np.zeros(0)
        self._max_speed = np.asarray(spec.max_speed_m_s, dtype=np.float64)
        self._max_accel = np.asarray(spec.max_accel_m_s2, dtype=np.float64)
        self._max_turn = np.array([robot.limits.max_turn_rate_rad_s for robot in spec.robots])
        self.x_m = np.zeros(n)
        self.y_m = np.zeros(n)
        self.heading_rad = np.zeros(n)
        self.speed_m_s = np.zeros(n)
        self.yaw_rate_rad_s = np.zeros(n)
        self.goal_heading_rad = np.zeros(n)
        self.goal_speed_m_s = np.zeros(n)
        self.braking: BoolArray = np.ones(n, dtype=np.bool_)

    def place(
        self,
        robots: BoolArray,
        *,
        x_m: FloatArray,
        y_m: FloatArray,
        yaw_rad: FloatArray,
        velocity_xy_m_s: FloatArray,
    ) -> None:
        """Start the stand-ins of ``robots`` where and as their articulated models were.

        The heading is that of the horizontal velocity (a moving robot) or the body's yaw;
        the speed is the horizontal speed, within the robot's limit. Their goal is to
        stop until the next :meth:`set_goals`.

        Args:
            robots: (N,) which rows to set.
            x_m: (N,) x of every robot (rows outside ``robots`` are not read).
            y_m: (N,) y of every robot.
            yaw_rad: (N,) body yaw of every robot.
            velocity_xy_m_s: (N, 2) horizontal world velocity of every robot.
        """
        speed = np.hypot(velocity_xy_m_s[:, 0], velocity_xy_m_s[:, 1])
        heading = np.where(
            speed > _MOVING_M_S,
            np.arctan2(velocity_xy_m_s[:, 1], velocity_xy_m_s[:, 0]),
            yaw_rad,
        )
        self.x_m[robots] = x_m[robots]
        self.y_m[robots] = y_m[robots]
        self.heading_rad[robots] = heading[robots]
        self.speed_m_s[robots] = np.minimum(speed, self._max_speed)[robots]
        self.yaw_rate_rad_s[robots] = 0.0
        self.goal_heading_rad[robots] = self.heading_rad[robots]
        self.goal_speed_m_s[robots] = 0.0
        self.braking[robots] = True

    def set_goals(self, heading_rad: FloatArray, speed_m_s: FloatArray, robots: BoolArray) -> None:
        """Desired heading and speed for the stand-ins of ``robots``.

        A non-finite pair stops its stand-in (heading kept); speeds are taken as at least 0.
        """
        finite = np.isfinite(heading_rad) & np.isfinite(speed_m_s)
        go = robots & finite
        stop = robots & ~finite
        self.goal_heading_rad[go] = heading_rad[go]
        self.goal_speed_m_s[go] = np.maximum(speed_m_s[go], 0.0)
        self.braking[go] = False
        self.stop(stop)

    def stop(self, robots: BoolArray | slice) -> None:
        """Stop ``robots``: they brake at their acceleration limit to a standstill."""
        self.goal_speed_m_s[robots] = 0.0
        self.goal_heading_rad[robots] = self.heading_rad[robots]
        self.braking[robots] = True

    def advance(self, dt_s: float, robots: BoolArray) -> None:
        """Move the stand-ins of ``robots`` on by ``dt_s`` (the module docstring's rules)."""
        if not (dt_s > 0.0 and robots.any()):
            return
        rows = np.flatnonzero(robots)
        speed = self.speed_m_s[rows]
        heading = self.heading_rad[rows]
        goal_speed = np.minimum(self.goal_speed_m_s[rows], self._max_speed[rows])
        new_speed = goal_speed + (speed - goal_speed) * np.exp(-dt_s / self._speed_lag_s[rows])
        reach = self._max_accel[rows] * dt_s
        new_speed = np.clip(new_speed, speed - reach, speed + reach)
        braking = self.braking[rows]
        new_speed[braking] = np.maximum(speed[braking] - reach[braking], 0.0)
        new_speed = np.clip(new_speed, 0.0, self._max_speed[rows])
        error = np.remainder(self.goal_heading_rad[rows] - heading + math.pi, 2.0 * math.pi)
        error -= math.pi
        turn = error * -np.expm1(-dt_s / self._heading_lag_s[rows])
        limit = self._max_turn[rows] * dt_s
        turn = np.clip(turn, -limit, limit)
        mean_heading = heading + 0.5 * turn
        mean_speed = 0.5 * (speed + new_speed)
        self.x_m[rows] += dt_s * mean_speed * np.cos(mean_heading)
        self.y_m[rows] += dt_s * mean_speed * np.sin(mean_heading)
        new_heading = np.remainder(heading + turn + math.pi, 2.0 * math.pi) - math.pi
        self.heading_rad[rows] = new_heading
        self.speed_m_s[rows] = new_speed
        self.yaw_rate_rad_s[rows] = turn / dt_s

    def velocity_xy_m_s(self) -> FloatArray:
        """(N, 2) horizontal world velocity of every stand-in."""
        return np.stack(
            (self.speed_m_s * np.cos(self.heading_rad), self.speed_m_s * np.sin(self.heading_rad)),
            axis=1,
        )
