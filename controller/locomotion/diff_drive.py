"""Differential drive: desired heading and speed → left and right wheel speeds.

For every differential-drive robot at once:

* heading error ``e = wrap(heading_d − yaw)`` (into [−π, π));
* yaw rate ``ω = clip(heading_gain · e, ±max_turn_rate)`` (a proportional heading loop; the
  gain is one for all robots or one per robot);
* forward speed ``v = clip(speed_d, 0, max_speed) · max(cos e, 0)``: the part of the desired
  velocity along the robot's heading, so a robot facing away turns on the spot instead of
  driving off the wrong way;
* wheel speeds ``ω_L = (v − ω · track / 2) / r`` and ``ω_R = (v + ω · track / 2) / r``;
* if a wheel would exceed its joint velocity limit, both are scaled down by the same
  factor, which keeps the ratio ``ω_L / ω_R`` and so the curvature ``ω / v`` of the path
  driven.

A robot whose desired heading, desired speed or yaw is not finite gets zero wheel speeds.

Cost
----

:meth:`DiffDriveLocomotion.write` and :meth:`DiffDriveLocomotion.wheel_speeds` run the law
in one compiled call (numba, :mod:`herdsman.controller.locomotion._diff_drive_kernel`, which says
how it is split into loops and why): ``write`` reads each robot's yaw, desired heading and
speed straight from the group's arrays and stores its two VELOCITY commands in place, with
no numpy gathers, scatters or temporaries: a fraction of the cost of the whole-array
numpy formulation, which ``tests/locomotion/references.py`` keeps and the tests compare
against.

The results are the numpy formulation's to the last bit for each robot taken alone. Taken
as a group they may differ in the last bits of a heading error: the array wrap
(:func:`~herdsman.controller.compiled.wrap_angles`) picks its formula from the largest
angle of the whole array, the compiled pass (:func:`~herdsman.controller.compiled.wrap_angle`)
from each robot's own angles, so a robot's commands depend on its own inputs only.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    FloatArray,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.locomotion import _diff_drive_kernel as kernel
from herdsman.controller.locomotion._indexing import model_joints
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import DIFF_DRIVE, WHEEL_LEFT, WHEEL_RIGHT


def _first_pair_joint(left: IntArray, right: IntArray) -> int:
    """``f`` if robot r's wheels are joints ``f + 2r`` and ``f + 2r + 1``, else −1.

    That is the joint layout of a group of differential drives alone; the compiled pass
    has a faster store for it.
    """
    if left.size == 0:
        return -1
    first = int(left[0])
    pairs = first + 2 * np.arange(left.size)
    return first if np.array_equal(left, pairs) and np.array_equal(right, pairs + 1) else -1


def _robot_array(values: npt.ArrayLike, shape: tuple[int]) -> FloatArray:
    """``values`` as a contiguous float64 array of ``shape``, broadcast as numpy would.

    Contiguous float64 arrays of that shape pass through uncopied; anything else is
    converted once, so the kernel sees few argument types (each is a compiled
    specialisation).

    Raises:
        ValueError: ``values`` does not broadcast to ``shape``.
    """
    array = np.asarray(values, dtype=np.float64)
    if array.shape != shape:
        array = np.broadcast_to(array, shape)
    contiguous: FloatArray = np.ascontiguousarray(array)
    return contiguous


def heading_gains_per_s(
    spec: PlantSpec, robots: IntArray, heading_gain_per_s: float | npt.ArrayLike
) -> FloatArray:
    """(R,) heading gain of each of ``robots`` from one gain or an (N,) array of them.

    Args:
        spec: The plant's spec.
        robots: (R,) indices of the differential-drive robots.
        heading_gain_per_s: One gain (1/s) for every robot, or one per robot of the spec.

    Returns:
        (R,) contiguous float64 gains, in the order of ``robots``.

    Raises:
        ValueError: an array without one entry per robot of the spec, or a gain of one of
            ``robots`` that is not positive and finite.
    """
    values = np.asarray(heading_gain_per_s, dtype=np.float64)
    if values.ndim == 0:
        gain = float(values)
        if not (math.isfinite(gain) and gain > 0.0):
            raise ValueError(f"heading_gain_per_s must be positive and finite, got {gain}")
        shared: FloatArray = np.full(robots.size, gain)
        return shared
    if values.shape != (spec.n_robots,):
        raise ValueError(
            f"heading_gain_per_s needs one gain per robot of the spec ({spec.n_robots}), "
            f"got an array of shape {values.shape}"
        )
    gains: FloatArray = np.ascontiguousarray(values[robots])
    bad = robots[~(np.isfinite(gains) & (gains > 0.0))]
    if bad.size:
        robot = int(bad[0])
        raise ValueError(
            f"heading_gain_per_s[{robot}] (robot {spec.robots[robot].name!r}) must be "
            f"positive and finite, got {float(values[robot])}"
        )
    return gains


@functools.cache
def _warm_kernels() -> None:
    """Load the compiled kernels once per process (not in the first control tick)."""
    kernel.warm_kernels()


class DiffDriveLocomotion:
    """Wheel velocity commands for the differential-drive robots of a spec.

    One compiled pass over the robots per call (numba; the first use after installing or
    editing the kernel module compiles it, later processes load it from ``__pycache__``).

    Args:
        spec: The plant's spec; its ``diff_drive`` robots are driven.
        heading_gain_per_s: Proportional gain from heading error (rad) to yaw rate (rad/s):
            one for every robot, or an (N,) array with one per robot of the spec (the
            entries of robots that are not differential drives are not read).

    Raises:
        ValueError: a gain of a differential drive that is not positive and finite, or
            an array of gains without one entry per robot of the spec.
        SpecError: a differential-drive robot without both wheel joints, or with a
            non-positive wheel radius, track width or wheel velocity limit.
    """

    def __init__(self, spec: PlantSpec, *, heading_gain_per_s: float | npt.ArrayLike) -> None:
        robots = spec.robots_with_model(DIFF_DRIVE)
        self._robots = robots
        # (R,): each driven robot's gain.
        self._heading_gain_per_s = heading_gains_per_s(spec, robots, heading_gain_per_s)
        left = model_joints(spec, robots, WHEEL_LEFT, DIFF_DRIVE)
        right = model_joints(spec, robots, WHEEL_RIGHT, DIFF_DRIVE)
        wheel_radius_m = np.array([spec.robots[i].wheel_radius_m for i in robots], float)
        track_width_m = np.array([spec.robots[i].track_width_m for i in robots], float)
        for values, what in (
            (wheel_radius_m, "a positive wheel_radius_m"),
            (track_width_m, "a positive track_width_m"),
            (spec.joint_velocity_limit[left], "positive wheel velocity limits"),
            (spec.joint_velocity_limit[right], "positive wheel velocity limits"),
        ):
            bad = robots[~(np.isfinite(values) & (values > 0.0))]
            if bad.size:
                name = spec.robots[int(bad[0])].name
                raise SpecError(f"{DIFF_DRIVE} robot {name!r} needs {what}")
        self._max_speed_m_s = spec.max_speed_m_s[robots]
        self._max_turn_rate_rad_s = spec.max_turn_rate_rad_s[robots]
        self._half_track_m = track_width_m / 2.0
        self._inverse_wheel_radius_per_m = 1.0 / wheel_radius_m
        self._inverse_left_limit_s_rad = 1.0 / spec.joint_velocity_limit[left]
        self._inverse_right_limit_s_rad = 1.0 / spec.joint_velocity_limit[right]
        # The compiled pass's tables (row orders: the kernel module's I_* and P_*).
        self._index = np.ascontiguousarray(np.stack((robots, left, right)), np.uintp)
        rows = {
            kernel.P_MAX_SPEED_M_S: self._max_speed_m_s,
            kernel.P_MAX_TURN_RATE_RAD_S: self._max_turn_rate_rad_s,
            kernel.P_HALF_TRACK_M: self._half_track_m,
            kernel.P_INVERSE_WHEEL_RADIUS_PER_M: self._inverse_wheel_radius_per_m,
            kernel.P_INVERSE_LEFT_LIMIT_S_RAD: self._inverse_left_limit_s_rad,
            kernel.P_INVERSE_RIGHT_LIMIT_S_RAD: self._inverse_right_limit_s_rad,
            kernel.P_HEADING_GAIN_PER_S: self._heading_gain_per_s,
        }
        self._parameters = np.empty((kernel.N_PARAMETERS, robots.size))
        for row, values in rows.items():
            self._parameters[row] = values
        self._first_pair_joint = _first_pair_joint(left, right)
        self._commanded_joints = np.concatenate((left, right))
        self._commanded_joints.setflags(write=False)
        # What write checks before the unchecked compiled pass (shapes of the whole group).
        self._attitude_shape = (spec.n_robots, 3)
        self._robot_shape = (spec.n_robots,)
        self._joint_shape = (spec.n_joints,)
        _warm_kernels()

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots this controller drives."""
        return self._robots

    @property
    def heading_gain_per_s(self) -> FloatArray:
        """(R,) heading gain of each robot (1/s), in the order of :attr:`robot_indices`; a copy."""
        gains: FloatArray = self._heading_gain_per_s.copy()
        return gains

    @property
    def commanded_joint_indices(self) -> IntArray:
        """(2R,) flat indices of the wheel joints: :meth:`write` sets each one, every call.

        Left wheels first, then right wheels, in robot order.
        """
        return self._commanded_joints

    def wheel_speeds(
        self, yaw_rad: FloatArray, heading_rad: FloatArray, speed_m_s: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Left and right wheel speeds of this controller's robots.

        Args:
            yaw_rad: (R,) current yaw of each of the R robots, in rad.
            heading_rad: (R,) desired heading, in rad.
            speed_m_s: (R,) desired speed, in m/s.

        Returns:
            ``(left, right)``, each (R,) in rad/s, finite and within the joint limits;
            each robot's are those of the whole-array formulation for that robot alone.

        Raises:
            ValueError: an input that does not broadcast to (R,).
        """
        shape = (self._robots.size,)
        yaw, heading, speed = (
            _robot_array(values, shape) for values in (yaw_rad, heading_rad, speed_m_s)
        )
        left = np.empty(shape)
        right = np.empty(shape)
        kernel.wheel_speeds_kernel(yaw, heading, speed, self._parameters, left, right)
        return left, right

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write VELOCITY commands for this controller's wheels into ``commands``.

        Args:
            state: State of the whole group (each robot's yaw is read).
            desired: Desired velocity of every robot of the spec.
            commands: Commands of the whole plant, (J,), modified in place.

        Raises:
            SpecError: ``state``, ``desired`` or ``commands`` do not have the spec's robots
                and joints (the compiled pass does not check bounds).
        """
        attitude = state.attitude_rpy_rad
        heading, speed = desired.heading_rad, desired.speed_m_s
        mode, value = commands.mode, commands.value
        if (
            attitude.shape != self._attitude_shape
            or heading.shape != self._robot_shape
            or speed.shape != self._robot_shape
            or mode.shape != self._joint_shape
            or value.shape != self._joint_shape
        ):
            raise SpecError(
                f"{DIFF_DRIVE} locomotion needs the state, desired velocities and commands "
                f"of {self._robot_shape[0]} robots and {self._joint_shape[0]} joints"
            )
        kernel.write_velocity_kernel(
            attitude,
            heading,
            speed,
            self._index,
            self._first_pair_joint,
            self._parameters,
            mode,
            value,
        )
