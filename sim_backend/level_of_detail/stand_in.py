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
the time shift that best aligns the realised with the requested speed and heading), but
for a bicycle's speed lag, calibrated against an all-articulated peloton
(:data:`LAGS_S`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray, PlantSpec
from herdsman.sim_backend.level_of_detail import _kernels as _k

__all__ = ["DEFAULT_LAGS_S", "GRAVITY_M_S2", "LAGS_S", "LEANING_MODELS", "StandIns"]

LAGS_S: Final[Mapping[str, tuple[float, float]]] = {
    # (speed lag, heading lag), s: hoppers change velocity only in flight (about one hop);
    # bicycles lean before they turn. A bicycle's speed loop has integral action, so in a
    # group it holds its speed more tightly than its step response (1.0 s) suggests: a
    # 12-rider peloton with 6 stand-ins (benchmarks/level_of_detail.py, three seeds) rides
    # at 5.80 m/s with 0.5 s and at 5.70 m/s with 1.0 s; all-articulated at 5.82 m/s.
    "hopper": (0.48, 0.41),
    "bicycle": (0.5, 0.77),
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

    Rows of robots that are articulated are kept but not used. The state lives in one
    table the compiled step updates in place (:mod:`._kernels`); the attributes are views
    of its rows.

    Args:
        spec: The plant's spec: each robot's model picks its lags, its limits bound the
            motion.

    Attributes:
        x_m, y_m: (N,) position (m).
        heading_rad: (N,) heading of motion (rad).
        speed_m_s: (N,) speed along it (m/s).
        yaw_rate_rad_s: (N,) turn rate in the last step (rad/s).
        mean_speed_m_s: (N,) mean speed over the last step (m/s).
        goal_heading_rad, goal_speed_m_s: (N,) the goal.
        braking: (N,) stand-ins braking to a standstill.
    """

    def __init__(self, spec: PlantSpec) -> None:
        n = spec.n_robots
        lags = np.array([LAGS_S.get(robot.model, DEFAULT_LAGS_S) for robot in spec.robots])
        parameters = np.zeros((_k.N_PARAMETERS, n))
        if n:
            parameters[_k.SPEED_LAG] = lags[:, 0]
            parameters[_k.HEADING_LAG] = lags[:, 1]
        parameters[_k.MAX_SPEED] = spec.max_speed_m_s
        parameters[_k.MAX_ACCEL] = spec.max_accel_m_s2
        parameters[_k.MAX_TURN] = [robot.limits.max_turn_rate_rad_s for robot in spec.robots]
        self._parameters = parameters
        self.state = np.zeros((_k.N_STATE, n))
        self.goal = np.zeros((2, n))
        self.x_m: FloatArray = self.state[_k.X]
        self.y_m: FloatArray = self.state[_k.Y]
        self.heading_rad: FloatArray = self.state[_k.HEADING]
        self.speed_m_s: FloatArray = self.state[_k.SPEED]
        self.yaw_rate_rad_s: FloatArray = self.state[_k.YAW_RATE]
        self.mean_speed_m_s: FloatArray = self.state[_k.MEAN_SPEED]
        self.goal_heading_rad: FloatArray = self.goal[_k.GOAL_HEADING]
        self.goal_speed_m_s: FloatArray = self.goal[_k.GOAL_SPEED]
        self.braking: BoolArray = np.ones(n, dtype=np.bool_)
        self._no_pull = np.zeros(n)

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
        self.speed_m_s[robots] = np.minimum(speed, self._parameters[_k.MAX_SPEED])[robots]
        self.yaw_rate_rad_s[robots] = 0.0
        self.mean_speed_m_s[robots] = 0.0
        self.stop(robots)

    def set_goals(self, heading_rad: FloatArray, speed_m_s: FloatArray, robots: BoolArray) -> None:
        """Desired heading and speed for the stand-ins of ``robots``.

        A non-finite pair stops its stand-in (heading kept); speeds are taken as at least 0.
        """
        _k.set_goals(
            np.ascontiguousarray(heading_rad, dtype=np.float64),
            np.ascontiguousarray(speed_m_s, dtype=np.float64),
            robots,
            self.state,
            self.goal,
            self.braking,
        )

    def stop(self, robots: BoolArray | IntArray | slice) -> None:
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
        if not dt_s > 0.0:
            return
        pull = self._no_pull if slope_sin is None else GRAVITY_M_S2 * slope_sin
        _k.advance(float(dt_s), robots, self.state, self.goal, self.braking, self._parameters, pull)

    def velocity_xy_m_s(self) -> FloatArray:
        """(N, 2) horizontal world velocity of every stand-in."""
        return np.stack(
            (self.speed_m_s * np.cos(self.heading_rad), self.speed_m_s * np.sin(self.heading_rad)),
            axis=1,
        )
