"""The whole-array numpy formulation of differential-drive locomotion: the test oracle.

:class:`~herdsman.controller.locomotion.diff_drive.DiffDriveLocomotion` runs the law as
compiled loops; these functions are the numpy code it replaced, kept as the formulation the
compiled pass is tested against (``tests/locomotion/test_diff_drive_kernel.py``) and that
``benchmarks`` may measure it against. They read the controller's parameters, so both see
the same gains and limits.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import (
    CommandMode,
    FloatArray,
    JointCommands,
    PlantState,
    compact_index,
)
from herdsman.controller.locomotion.diff_drive import DiffDriveLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity


def wheel_speeds_reference(
    locomotion: DiffDriveLocomotion,
    yaw_rad: FloatArray,
    heading_rad: FloatArray,
    speed_m_s: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """``locomotion.wheel_speeds`` as whole-array numpy operations.

    ``wrap_angles`` picks its formula from the largest angle of the whole array, the compiled
    pass from each robot's own angles: on a group the two may differ in the last bits of a
    heading error; for each robot taken alone they agree to the bit.

    Args:
        locomotion: The controller whose gains and limits apply.
        yaw_rad: (R,) current yaw of each of the R robots, in rad.
        heading_rad: (R,) desired heading, in rad.
        speed_m_s: (R,) desired speed, in m/s.

    Returns:
        ``(left, right)``, each (R,) in rad/s, finite and within the joint limits.
    """
    finite = np.isfinite(yaw_rad) & np.isfinite(heading_rad) & np.isfinite(speed_m_s)
    if not finite.all():
        # Zero heading error and zero speed: zero wheel speeds, by the formulas below.
        yaw_rad = np.where(finite, yaw_rad, 0.0)
        heading_rad = np.where(finite, heading_rad, 0.0)
        speed_m_s = np.where(finite, speed_m_s, 0.0)
    # Wrapped before subtracting: the difference of two huge finite angles may overflow.
    error = wrap_angles(wrap_angles(heading_rad) - wrap_angles(yaw_rad))
    max_turn_rate_rad_s = locomotion._max_turn_rate_rad_s
    turn = np.clip(
        locomotion._heading_gain_per_s * error, -max_turn_rate_rad_s, max_turn_rate_rad_s
    )
    forward = np.clip(speed_m_s, 0.0, locomotion._max_speed_m_s) * np.maximum(np.cos(error), 0.0)
    rim = turn * locomotion._half_track_m
    left = (forward - rim) * locomotion._inverse_wheel_radius_per_m
    right = (forward + rim) * locomotion._inverse_wheel_radius_per_m
    # The larger fraction of its limit either wheel asks for; above 1, both are scaled.
    over = np.maximum(
        np.abs(left) * locomotion._inverse_left_limit_s_rad,
        np.abs(right) * locomotion._inverse_right_limit_s_rad,
    )
    scale = 1.0 / np.maximum(over, 1.0)
    return left * scale, right * scale


def write_reference(
    locomotion: DiffDriveLocomotion,
    state: PlantState,
    desired: DesiredVelocity,
    commands: JointCommands,
) -> None:
    """``locomotion.write`` through :func:`wheel_speeds_reference` (gathers and scatters).

    Args:
        locomotion: The controller whose robots, wheels, gains and limits apply.
        state: State of the whole group (each robot's yaw is read).
        desired: Desired velocity of every robot of the spec.
        commands: Commands of the whole plant, (J,), modified in place.
    """
    robots = compact_index(locomotion.robot_indices)
    wheels = locomotion.commanded_joint_indices  # left wheels, then right wheels
    n_robots = wheels.size // 2
    left_joints = compact_index(wheels[:n_robots])
    right_joints = compact_index(wheels[n_robots:])
    left, right = wheel_speeds_reference(
        locomotion, state.yaw_rad[robots], desired.heading_rad[robots], desired.speed_m_s[robots]
    )
    commands.mode[left_joints] = CommandMode.VELOCITY
    commands.mode[right_joints] = CommandMode.VELOCITY
    commands.value[left_joints] = left
    commands.value[right_joints] = right
