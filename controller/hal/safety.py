"""The safety filter below every controller: what reaches a plant is finite and within limits.

Every backend passes commands through :func:`filter_commands` (the lifecycle base class
does it in ``write``), so NaN or inf never reaches an actuator whatever a controller
computes, and ``write`` can return what was really sent.

:func:`filter_commands` is one compiled pass over the joints: the filter runs every control
tick over every joint of the group, so it must cost little more than reading the arrays
once. The usual tick (every joint in VELOCITY mode with a finite value, every robot
enabled, on a spec whose joints all accept VELOCITY) first tries a branch-free pass that
the compiler vectorises; it gives the general pass's commands to the bit, and the general
pass runs only when it reports that the tick is not the usual one. The tests compare both
with the same rules written as whole-array numpy operations.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import numpy.typing as npt

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    IntArray,
    JointCommands,
    PlantSpec,
)

_N_MODES = len(CommandMode)
_DISABLED = int(CommandMode.DISABLED)
_POSITION = int(CommandMode.POSITION)
_VELOCITY = int(CommandMode.VELOCITY)
_FAULT = int(Health.FAULT)


@compiled
def _filter_kernel(
    mode_in: Any,
    value_in: Any,
    allowed_table: Any,
    joint_robot: Any,
    robot_flag: Any,
    off_code: int,
    measured_position: Any,
    lower: Any,
    upper: Any,
    out_mode: Any,
    out_value: Any,
) -> None:
    """The rules of :func:`filter_commands`, one joint at a time (see its docstring).

    A robot is enabled when its ``robot_flag`` differs from ``off_code``: the caller passes
    either ``robot_enabled`` (as uint8, off code 0) or a plant's health codes (off code
    FAULT), which spares the plant a whole-array comparison every tick. The operations
    and their order are those of the numpy statement of the rules the tests keep, so the results are
    the same values; only a zero's sign may differ, where a value ties with its bound
    (``min``/``max`` keep the value, ``np.clip`` returns the bound: a −0.0 sent to a
    DISABLED joint stays −0.0 here).
    """
    for j in range(mode_in.size):
        mode = int(mode_in[j])
        value = float(value_in[j])
        known = 0 <= mode < _N_MODES
        if not known:
            mode = _DISABLED
        if not (allowed_table[j, mode] and known and robot_flag[joint_robot[j]] != off_code):
            mode = _DISABLED
        hold = mode == _POSITION and not np.isfinite(value)
        if hold:
            value = measured_position[j]
        finite = np.isfinite(value)
        if hold and not finite:
            mode = _DISABLED
        if not finite:
            value = 0.0
        index = j * _N_MODES + mode
        value = min(max(value, lower[index]), upper[index])
        out_mode[j] = mode
        out_value[j] = value


@compiled
def _velocity_kernel(
    mode_in: Any,
    value_in: Any,
    robot_flag: Any,
    off_code: int,
    velocity_limit: Any,
    out_mode: Any,
    out_value: Any,
) -> bool:
    """:func:`_filter_kernel` for the usual tick, or False (outputs then undefined).

    The usual tick: every robot enabled, every joint in VELOCITY mode with a finite value,
    on a spec whose joints all accept VELOCITY (``PlantSpec.velocity_command_limit`` is
    not None; the caller checks). Then each joint keeps its mode and its value is clamped
    with the general kernel's expression to bounds whose bits are its bounds' (``−L`` is
    the lower bound exactly): the same bits. Branch-free passes without early exits, so
    the compiler vectorises them. The cheap tests on robots and modes come first, so a tick
    that leaves this path (a faulted robot, a joint in another mode) costs little more
    than the general kernel.
    """
    off = 0
    for r in range(robot_flag.size):
        off += robot_flag[r] == off_code
    if off:
        return False
    other_mode = 0
    for j in range(mode_in.size):
        other_mode += int(mode_in[j]) != _VELOCITY
    if other_mode:
        return False
    not_finite = 0
    for j in range(mode_in.size):
        value = float(value_in[j])
        not_finite += not np.isfinite(value)
        out_mode[j] = _VELOCITY
        limit = velocity_limit[j]
        out_value[j] = min(max(value, -limit), limit)
    return not_finite == 0


def filter_commands(
    spec: PlantSpec,
    commands: JointCommands,
    *,
    measured_position: FloatArray,
    robot_enabled: BoolArray,
) -> JointCommands:
    """Return the commands that are safe to send.

    Rules, per joint:

    * a robot that is not enabled (faulted, or isolated by the caller) gets ``DISABLED``;
    * a mode the joint does not accept, or an unknown mode code, becomes ``DISABLED``;
    * a non-finite velocity or effort becomes 0; a non-finite position goal becomes the
      measured position (hold), or ``DISABLED`` if that is not finite either;
    * velocities and efforts are clamped to ±limit, positions to [min, max].

    Args:
        spec: The plant's spec (limits and accepted modes).
        commands: Requested commands, shape (J,).
        measured_position: (J,) last measured joint positions, used to hold a joint.
        robot_enabled: (N,) robots whose joints may be commanded.

    Returns:
        New commands; the inputs are not modified.

    Raises:
        ValueError: arrays of the wrong shape (the compiled pass does not check bounds).
    """
    enabled = np.asarray(robot_enabled, dtype=np.bool_)
    measured = np.asarray(measured_position, dtype=np.float64)
    _check_shapes(spec, commands, measured, enabled.shape)
    # As uint8 (the same bytes), so one compiled specialisation tests both kinds of flags.
    return _filter(spec, commands, measured, enabled.view(np.uint8), 0)


def filter_commands_by_health(
    spec: PlantSpec,
    commands: JointCommands,
    *,
    measured_position: FloatArray,
    health: Int8Array,
) -> JointCommands:
    """:func:`filter_commands` with ``robot_enabled = health != Health.FAULT``.

    What :class:`~herdsman.controller.hal.plant.LifecyclePlant` sends: the compiled passes test
    each robot's health code themselves, so no (N,) mask is built every tick. The same
    commands as :func:`filter_commands` given that mask.

    Args:
        spec: The plant's spec (limits and accepted modes).
        commands: Requested commands, shape (J,).
        measured_position: (J,) last measured joint positions, used to hold a joint.
        health: (N,) :class:`~herdsman.controller.hal.types.Health` codes of the last reading.

    Returns:
        New commands; the inputs are not modified.

    Raises:
        ValueError: arrays of the wrong shape (the compiled pass does not check bounds).
    """
    measured = np.asarray(measured_position, dtype=np.float64)
    if isinstance(health, np.ndarray) and health.dtype == np.int8 and health.flags.c_contiguous:
        flags, off_code = health, _FAULT
    else:  # any other array: the mask, as filter_commands would be given it
        flags = np.asarray(np.asarray(health) != _FAULT, dtype=np.bool_).view(np.uint8)
        off_code = 0
    _check_shapes(spec, commands, measured, flags.shape)
    return _filter(spec, commands, measured, flags, off_code)


def _check_shapes(
    spec: PlantSpec,
    commands: JointCommands,
    measured: FloatArray,
    robot_shape: tuple[int, ...],
) -> None:
    """Raise ValueError unless the arrays fit ``spec`` (the compiled passes do not check)."""
    n = spec.n_joints
    if (
        commands.mode.shape != (n,)
        or commands.value.shape != (n,)
        or measured.shape != (n,)
        or robot_shape != (spec.n_robots,)
    ):
        raise ValueError(
            f"filter_commands needs ({n},) commands and measured positions and "
            f"({spec.n_robots},) robot_enabled, got {commands.mode.shape}, "
            f"{commands.value.shape}, {measured.shape} and {robot_shape}"
        )


def _filter(
    spec: PlantSpec,
    commands: JointCommands,
    measured: FloatArray,
    robot_flag: npt.NDArray[np.integer[Any]],
    off_code: int,
) -> JointCommands:
    """The compiled passes on checked arrays: the fast one when it applies, else the rules."""
    n = spec.n_joints
    mode = np.empty(n, dtype=np.int8)
    value = np.empty(n)
    mode_in = np.asarray(commands.mode)
    value_in = np.asarray(commands.value)
    velocity_limit = spec.velocity_command_limit
    if velocity_limit is None or not _velocity_kernel(
        mode_in, value_in, robot_flag, off_code, velocity_limit, mode, value
    ):
        lower, upper = spec.joint_command_bounds
        _filter_kernel(
            mode_in,
            value_in,
            spec.joint_mode_allowed,
            _joint_robot(spec),
            robot_flag,
            off_code,
            measured,
            lower,
            upper,
            mode,
            value,
        )
    return JointCommands(mode, value)


@functools.cache
def warm_kernels() -> None:
    """Load (or compile) both compiled passes for the argument types of a plant's tick.

    Once per process (cached). :class:`~herdsman.controller.hal.plant.LifecyclePlant` calls it on
    ``activate``: otherwise the general pass would be loaded from ``__pycache__`` (or
    compiled) in the first tick that leaves the fast path, such as the tick after a fault.
    """
    mode, value = np.zeros(0, dtype=np.int8), np.zeros(0)
    out_mode, out_value = np.zeros(0, dtype=np.int8), np.zeros(0)
    # The spec's tables are read-only (a type of their own to the compiler).
    spec_values = _read_only(np.zeros(0))
    allowed = _read_only(np.zeros((0, _N_MODES), dtype=np.bool_))
    joint_robot = _read_only(np.zeros(0, dtype=np.intp))
    # Health codes, as plants pass them; the masks of filter_commands are compiled on their
    # first use, which no plant's tick makes.
    flags = np.zeros(0, dtype=np.int8)
    _velocity_kernel(mode, value, flags, 0, spec_values, out_mode, out_value)
    _filter_kernel(
        mode,
        value,
        allowed,
        joint_robot,
        flags,
        0,
        value,
        spec_values,
        spec_values,
        out_mode,
        out_value,
    )


def _read_only(array: npt.NDArray[Any]) -> npt.NDArray[Any]:
    array.setflags(write=False)
    return array


def _joint_robot(spec: PlantSpec) -> IntArray:
    index: IntArray = np.asarray(spec.joint_robot_index, dtype=np.intp)
    return index
