"""The safety filter's rules as whole-array numpy operations: the oracle for the compiled passes."""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    JointCommands,
    PlantSpec,
)


def filter_commands_reference(
    spec: PlantSpec,
    commands: JointCommands,
    *,
    measured_position: FloatArray,
    robot_enabled: BoolArray,
) -> JointCommands:
    """:func:`filter_commands` as whole-array numpy operations (the tests' oracle).

    Args:
        spec: The plant's spec (limits and accepted modes).
        commands: Requested commands, shape (J,).
        measured_position: (J,) last measured joint positions, used to hold a joint.
        robot_enabled: (N,) robots whose joints may be commanded.

    Returns:
        New commands, the same as :func:`filter_commands`'s.
    """
    n_modes = len(CommandMode)
    mode = commands.mode.astype(np.intp)
    value = commands.value.astype(np.float64)
    flat_base = np.arange(spec.n_joints, dtype=np.intp) * n_modes

    known = (mode >= 0) & (mode < n_modes)
    mode = np.where(known, mode, CommandMode.DISABLED)
    allowed = spec.joint_mode_allowed.ravel()[flat_base + mode]
    allowed &= known & robot_enabled[spec.joint_robot_index]
    mode = np.where(allowed, mode, CommandMode.DISABLED)

    # A non-finite position goal holds the measured position; if that is not finite
    # either, the joint is disabled. Any other non-finite value becomes 0.
    hold = (mode == CommandMode.POSITION) & ~np.isfinite(value)
    value = np.where(hold, measured_position, value)
    finite = np.isfinite(value)
    mode = np.where(hold & ~finite, CommandMode.DISABLED, mode)
    value = np.where(finite, value, 0.0)

    # Clamp to the bounds of each joint's mode (DISABLED is bounded to [0, 0]).
    lower, upper = spec.joint_command_bounds
    index = flat_base + mode
    value = np.clip(value, lower[index], upper[index])
    return JointCommands(mode.astype(np.int8), value)
