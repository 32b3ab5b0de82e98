"""The reduced-order stand-in of an articulated robot: a unicycle with its model's lags.

A stand-in is what Brogan & Hodgins (2002, "Simulation level of detail for multiagent
control") call a simplified simulation: it answers a desired velocity the way the
articulated robot does on average, without its legs, wheels or balance. Per robot
(arrays over every robot of the plant; ``dt`` the time advanced)::

    speed     a = clip((s − u)(1 − e^(−dt/τ_u)) / dt + g sin θ,  ±a_max)
              u ← u + (a − g sin θ) dt,  then  0 ≤ u ≤ v_max
    heading   ψ ← ψ + clip(wrap(h − ψ) (1 − e^(−dt/τ_ψ)), ±ω_max dt)
    position  p ← p + dt ū (cos ψ̄, sin ψ̄)       (ū, ψ̄: the step's mean speed and heading)

with (h, s) the desired heading and speed, a_max, v_max, ω_max the robot's mobility limits,
τ_u, τ_ψ its model's speed and heading lags (:data:`LAGS_S`), and θ the ground's grade
along the heading (θ > 0 uphill). The drive a follows the goal with the lag and holds it
against the slope, within the acceleration limit (the articulated models' speed loops
have integral action and a bicycle's ``max_accel_m_s2`` is what its legs give uphill): on
level ground the speed is the lag's, on a climb steeper than a_max / g the stand-in slows
and on such a descent it speeds up. A stopped stand-in (no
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

__all__ = ["DEFAULT_LAGS_S", "GRAVITY_M_S2", "LAGS_S", "LEANING_MODELS", "StandIns"]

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
GRAVITY_M_S2: Final = 9.81
"""Gravity (m/s²), for the pull of a slope and a leaning stand-in's roll."""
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

    def advance(
        self, dt_s: float, robots: BoolArray, *, slope_sin: FloatArray | None = None
    ) -> None:
        """Move the stand-ins of ``robots`` on by ``dt_s`` (the module docstring's rules).

        Args:
            dt_s: Time to advance (s).
            robots: (N,) which stand-ins move.
            slope_sin: (N,) sine of the ground's grade along each heading (> 0 uphill);
                None: level ground.
        """
        if not (dt_s > 0.0 and robots.any()):
            return
        rows = np.flatnonzero(robots)
        speed = self.speed_m_s[rows]
        heading = self.heading_rad[rows]
        goal_speed = np.minimum(self.goal_speed_m_s[rows], self._max_speed[rows])
        lag_accel = (goal_speed - speed) * -np.expm1(-dt_s / self._speed_lag_s[rows]) / dt_s
        pull = GRAVITY_M_S2 * slope_sin[rows] if slope_sin is not None else 0.0
        limit = self._max_accel[rows]
        new_speed = speed + (np.clip(lag_accel + pull, -limit, limit) - pull) * dt_s
        braking = self.braking[rows]
        new_speed[braking] = np.maximum(speed[braking] - limit[braking] * dt_s, 0.0)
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
