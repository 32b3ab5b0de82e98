"""Compiled per-tick passes of the stand-ins (numba).

Used by :mod:`herdsman.sim_backend.level_of_detail.stand_in` and ``.plant``. Nothing here
is public. A control tick moves every stand-in and reports its state; as whole-array numpy
operations on the rows of the stand-ins that is some thirty small passes, each with its
temporaries, which at control rates of 100-500 Hz cost more than the articulated robots'
physics. Each pass here is one loop over the robots with the arithmetic of the numpy
formulation the tests keep (``tests/sim_backend/stand_in_reference.py``), in the same
order. The kernels do not check bounds: the stand-ins size every array from the spec.
"""

from __future__ import annotations

import math
from typing import Final

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray

# Rows of the stand-ins' state table and of their parameter table.
X, Y, HEADING, SPEED, YAW_RATE, MEAN_SPEED = range(6)
N_STATE: Final = 6
GOAL_HEADING, GOAL_SPEED = range(2)
SPEED_LAG, HEADING_LAG, MAX_SPEED, MAX_ACCEL, MAX_TURN = range(5)
N_PARAMETERS: Final = 5


@compiled
def advance(
    dt_s: float,
    moving: BoolArray,
    state: FloatArray,
    goal: FloatArray,
    braking: BoolArray,
    parameters: FloatArray,
    pull_m_s2: FloatArray,
) -> None:
    """Move the stand-ins where ``moving`` is set on by ``dt_s`` (the stand-in rules).

    Args:
        dt_s: Time to advance (s), > 0.
        moving: (N,) which stand-ins move.
        state: (6, N) x, y, heading, speed, yaw rate and the step's mean speed; updated.
        goal: (2, N) goal heading and speed.
        braking: (N,) stand-ins braking to a standstill.
        parameters: (5, N) speed lag, heading lag, top speed, acceleration and turn-rate
            limits.
        pull_m_s2: (N,) gravity's pull along each heading, g sin θ (0 on level ground).
    """
    two_pi = 2.0 * math.pi
    for i in range(moving.shape[0]):
        if not moving[i]:
            continue
        speed = state[SPEED, i]
        heading = state[HEADING, i]
        top = parameters[MAX_SPEED, i]
        limit = parameters[MAX_ACCEL, i]
        goal_speed = min(goal[GOAL_SPEED, i], top)
        lag_accel = (goal_speed - speed) * -math.expm1(-dt_s / parameters[SPEED_LAG, i]) / dt_s
        pull = pull_m_s2[i]
        drive = min(max(lag_accel + pull, -limit), limit)
        new_speed = speed + (drive - pull) * dt_s
        if braking[i]:
            new_speed = max(speed - limit * dt_s, 0.0)
        new_speed = min(max(new_speed, 0.0), top)
        error = (goal[GOAL_HEADING, i] - heading + math.pi) % two_pi - math.pi
        turn = error * -math.expm1(-dt_s / parameters[HEADING_LAG, i])
        turn_limit = parameters[MAX_TURN, i] * dt_s
        turn = min(max(turn, -turn_limit), turn_limit)
        mean_heading = heading + 0.5 * turn
        mean_speed = 0.5 * (speed + new_speed)
        state[X, i] += dt_s * mean_speed * math.cos(mean_heading)
        state[Y, i] += dt_s * mean_speed * math.sin(mean_heading)
        state[HEADING, i] = (heading + turn + math.pi) % two_pi - math.pi
        state[SPEED, i] = new_speed
        state[YAW_RATE, i] = turn / dt_s
        state[MEAN_SPEED, i] = mean_speed


@compiled
def set_goals(
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
    robots: BoolArray,
    state: FloatArray,
    goal: FloatArray,
    braking: BoolArray,
) -> None:
    """Goals for the stand-ins of ``robots``; a non-finite pair stops its stand-in."""
    for i in range(robots.shape[0]):
        if not robots[i]:
            continue
        heading, speed = heading_rad[i], speed_m_s[i]
        if math.isfinite(heading) and math.isfinite(speed):
            goal[GOAL_HEADING, i] = heading
            goal[GOAL_SPEED, i] = max(speed, 0.0)
            braking[i] = False
        else:
            goal[GOAL_HEADING, i] = state[HEADING, i]
            goal[GOAL_SPEED, i] = 0.0
            braking[i] = True


@compiled
def roll_joints(
    dt_s: float,
    moving: BoolArray,
    state: FloatArray,
    joint_robot: IntArray,
    rolling_rate_per_m: FloatArray,
    joint_position: FloatArray,
) -> None:
    """Turn the rolling joints of the moving stand-ins by their step's travel."""
    for j in range(joint_robot.shape[0]):
        rate = rolling_rate_per_m[j]
        robot = joint_robot[j]
        if rate != 0.0 and moving[robot]:
            joint_position[j] += dt_s * rate * state[MEAN_SPEED, robot]


@compiled
def fill_state(
    state: FloatArray,
    ground_m: FloatArray,
    root_height_m: FloatArray,
    leans: BoolArray,
    lying: BoolArray,
    lying_z_m: FloatArray,
    lying_rpy_rad: FloatArray,
    gravity_m_s2: float,
    joint_robot: IntArray,
    rolling_rate_per_m: FloatArray,
    joint_position: FloatArray,
    root_out: FloatArray,
    joint_out: FloatArray,
) -> None:
    """Every stand-in's reported state (rows of articulated robots are overwritten after).

    Args:
        state: (6, N) the stand-ins' state table.
        ground_m: (N,) ground height under each robot.
        root_height_m: (N,) each model's root height above the ground at rest.
        leans: (N,) robots that lean into turns (roll of a steady turn).
        lying: (N,) robots lying as they fell, at ``lying_z_m`` and ``lying_rpy_rad``.
        lying_z_m: (N,) their height.
        lying_rpy_rad: (N, 3) their attitude.
        gravity_m_s2: Gravity, for the roll of a steady turn.
        joint_robot: (J,) robot of each joint.
        rolling_rate_per_m: (J,) each joint's rate per metre travelled (rolling joints).
        joint_position: (J,) the stand-ins' joint positions.
        root_out: (4, N, 3) written: position, roll-pitch-yaw, velocity, angular velocity.
        joint_out: (3, J) written: joint position, velocity, effort (0).
    """
    for i in range(state.shape[1]):
        speed, heading, yaw_rate = state[SPEED, i], state[HEADING, i], state[YAW_RATE, i]
        root_out[0, i, 0] = state[X, i]
        root_out[0, i, 1] = state[Y, i]
        root_out[0, i, 2] = ground_m[i] + root_height_m[i]
        root_out[1, i, 0] = -math.atan(speed * yaw_rate / gravity_m_s2) if leans[i] else 0.0
        root_out[1, i, 1] = 0.0
        root_out[1, i, 2] = heading
        if lying[i]:
            root_out[0, i, 2] = lying_z_m[i]
            root_out[1, i, 0] = lying_rpy_rad[i, 0]
            root_out[1, i, 1] = lying_rpy_rad[i, 1]
            root_out[1, i, 2] = lying_rpy_rad[i, 2]
        root_out[2, i, 0] = speed * math.cos(heading)
        root_out[2, i, 1] = speed * math.sin(heading)
        root_out[2, i, 2] = 0.0
        root_out[3, i, 0] = 0.0
        root_out[3, i, 1] = 0.0
        root_out[3, i, 2] = yaw_rate
    for j in range(joint_robot.shape[0]):
        joint_out[0, j] = joint_position[j]
        joint_out[1, j] = rolling_rate_per_m[j] * state[SPEED, joint_robot[j]]
        joint_out[2, j] = 0.0
