"""The stand-ins' step as whole-array numpy passes: the oracle of the compiled kernel.

:func:`herdsman.sim_backend.level_of_detail._kernels.advance` must move stand-ins as this
does (``tests/sim_backend/test_level_of_detail.py`` compares them on random groups).
"""

from __future__ import annotations

import math

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray


def advance_reference(
    dt_s: float,
    robots: BoolArray,
    state: dict[str, FloatArray],
    goal_heading_rad: FloatArray,
    goal_speed_m_s: FloatArray,
    braking: BoolArray,
    parameters: dict[str, FloatArray],
    pull_m_s2: FloatArray,
) -> None:
    """One step of the stand-ins of ``robots``; ``state`` (x, y, heading, speed, yaw_rate)
    is updated in place."""
    rows = np.flatnonzero(robots)
    speed = state["speed"][rows]
    heading = state["heading"][rows]
    goal_speed = np.minimum(goal_speed_m_s[rows], parameters["max_speed"][rows])
    lag_accel = (goal_speed - speed) * -np.expm1(-dt_s / parameters["speed_lag"][rows]) / dt_s
    pull = pull_m_s2[rows]
    limit = parameters["max_accel"][rows]
    new_speed = speed + (np.clip(lag_accel + pull, -limit, limit) - pull) * dt_s
    brake = braking[rows]
    new_speed[brake] = np.maximum(speed[brake] - limit[brake] * dt_s, 0.0)
    new_speed = np.clip(new_speed, 0.0, parameters["max_speed"][rows])
    error = np.remainder(goal_heading_rad[rows] - heading + math.pi, 2.0 * math.pi) - math.pi
    turn = error * -np.expm1(-dt_s / parameters["heading_lag"][rows])
    turn_limit = parameters["max_turn"][rows] * dt_s
    turn = np.clip(turn, -turn_limit, turn_limit)
    mean_heading = heading + 0.5 * turn
    mean_speed = 0.5 * (speed + new_speed)
    state["x"][rows] += dt_s * mean_speed * np.cos(mean_heading)
    state["y"][rows] += dt_s * mean_speed * np.sin(mean_heading)
    state["heading"][rows] = np.remainder(heading + turn + math.pi, 2.0 * math.pi) - math.pi
    state["speed"][rows] = new_speed
    state["yaw_rate"][rows] = turn / dt_s
