"""Data that crosses the HAL seam: the plant's spec, its batched state and joint commands.

Everything is batched over the whole group. Robots are indexed ``0 … N-1`` in the order of
``PlantSpec.robots``; joints of every robot are laid end to end in one flat axis of length
``J`` (``PlantSpec.joints``), so robots with different joint layouts share one set of arrays
and a controller selects "the left wheel of every differential-drive robot" with one index
array (:meth:`PlantSpec.joint_indices`).

Units are SI throughout: metres, radians, seconds, newtons, newton-metres. A revolute joint's
position is in rad, its velocity in rad/s, its effort in N·m; a prismatic joint's in m, m/s
and N. Device units exist only inside drivers.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property, partial
from types import MappingProxyType
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.errors import SpecError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]
Int8Array = npt.NDArray[np.int8]
_ArrayT = TypeVar("_ArrayT", bound=np.ndarray[Any, Any])


def _frozen(array: _ArrayT) -> _ArrayT:
    """Make a spec's cached array read-only: it is shared by every caller."""
    array.setflags(write=False)
    return array


class Health(enum.IntEnum):
    """A robot's health as the plant reports it."""

    OK = 0
    """Readings are fresh and the robot accepts commands."""
    STALE = 1
    """The last reading is older than the plant allows; values are the last good ones."""
    FAULT = 2
    """The robot is isolated: its commands are not sent until it is re-armed."""


class CommandMode(enum.IntEnum):
    """What a joint command's value means."""

    DISABLED = 0
    """No command: the actuator is torque-off (or holds zero goal, per backend)."""
    POSITION = 1
    """Value is a goal position (rad or m)."""
    VELOCITY = 2
    """Value is a goal velocity (rad/s or m/s)."""
    EFFORT = 3
    """Value is a goal effort (N·m or N)."""


class JointKind(enum.StrEnum):
    """Whether a joint turns (rad) or slides (m)."""

    REVOLUTE = "revolute"
    PRISMATIC = "prismatic"


@dataclass(frozen=True, kw_only=True)
class JointSpec:
    """One actuated joint of one robot.

    Attributes:
        name: Joint name inside its robot, e.g. ``"wheel_left"``.
        robot_index: Index of the robot the joint belongs to.
        kind: Revolute (rad) or prismatic (m).
        modes: Command modes the joint accepts.
        velocity_limit: Largest goal velocity magnitude (rad/s or m/s).
        effort_limit: Largest goal effort magnitude (N·m or N).
        position_min: Lowest goal position (rad or m); ``-inf`` if unbounded.
        position_max: Highest goal position (rad or m); ``+inf`` if unbounded.
    """

    name: str
    robot_index: int
    kind: JointKind
    modes: frozenset[CommandMode]
    velocity_limit: float
    effort_limit: float
    position_min: float = -np.inf
    position_max: float = np.inf


@dataclass(frozen=True, kw_only=True)
class MobilityLimits:
    """What a robot type can physically do; navigation never asks for more.

    Attributes:
        max_speed_m_s: Largest forward speed.
        max_accel_m_s2: Largest change of speed per second.
        max_turn_rate_rad_s: Largest yaw rate.
    """

    max_speed_m_s: float
    max_accel_m_s2: float
    max_turn_rate_rad_s: float

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "max_accel_m_s2", "max_turn_rate_rad_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise SpecError(f"MobilityLimits.{name} must be positive and finite, got {value}")


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """One robot of the group.

    Attributes:
        name: Unique robot name, e.g. ``"scouts-03"``.
        robot_type: Name of the robot type in the team file, e.g. ``"diff_drive"``.
        model: Kinematic model the type uses (``"diff_drive"``, ``"point_mass"``,
            ``"hopper"`` or ``"bicycle"``; see :mod:`herdsman.controller.robot_models`).
        group: Name of the group the robot came from in the team file.
        backend: Name of the backend that drives it (``"sim"``, ``"hardware"``, …).
        radius_m: Radius of the robot's footprint, for contact detection.
        limits: Mobility limits.
        wheel_radius_m: Wheel radius (differential drive only, else 0).
        track_width_m: Distance between the wheels (differential drive only, else 0).
        motor_time_constant_s: First-order lag of the drive motors.
        mass_kg: Robot mass.
        drive_effort_limit: Largest wheel torque (N·m, differential drive) or drive force
            (N, point mass); for an articulated model (hopper, bicycle), the limit of every
            effort joint not named in ``joint_effort_limits``.
        joint_effort_limits: Largest effort of individual joints, by joint name (N·m for a
            revolute joint, N for a prismatic one), e.g. ``{"leg": 1200.0}``; joints not
            named use ``drive_effort_limit``. Read-only; empty by default.
    """

    name: str
    robot_type: str
    model: str
    group: str
    backend: str
    radius_m: float
    limits: MobilityLimits
    wheel_radius_m: float = 0.0
    track_width_m: float = 0.0
    motor_time_constant_s: float = 0.05
    mass_kg: float = 1.0
    drive_effort_limit: float = 1.0
    # Not hashed: a mapping has no hash, and the other fields identify a robot already.
    joint_effort_limits: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType({}), hash=False
    )

    def __post_init__(self) -> None:
        limits = dict(self.joint_effort_limits)
        for joint, limit in limits.items():
            if not (isinstance(joint, str) and joint):
                raise SpecError(f"robot {self.name!r}: joint_effort_limits has key {joint!r}")
            if not (np.isfinite(limit) and limit > 0):
                raise SpecError(
                    f"robot {self.name!r}: joint_effort_limits[{joint!r}] must be positive "
                    f"and finite, got {limit}"
                )
        # A private read-only copy: the caller's dict cannot change a frozen spec later.
        object.__setattr__(self, "joint_effort_limits", MappingProxyType(limits))
        positive = ["radius_m", "motor_time_constant_s", "mass_kg", "drive_effort_limit"]
        if self.model == "diff_drive":
            positive += ["wheel_radius_m", "track_width_m"]
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise SpecError(
                    f"robot {self.name!r}: {name} must be positive and finite, got {value}"
                )

    def __reduce__(self) -> tuple[Any, ...]:
        # A mappingproxy cannot be pickled: rebuild from the fields, the limits as a dict.
        values = {item.name: getattr(self, item.name) for item in fields(self)}
        values["joint_effort_limits"] = dict(self.joint_effort_limits)
        return (partial(RobotSpec, **values), ())


@dataclass(frozen=True)
class PlantSpec:
    """The robots and joints a plant drives, with their limits and units.

    Build one with :meth:`build`, which lays joints out and checks that names are unique.
    The per-joint and per-robot arrays below are derived once and cached.
    """

    robots: tuple[RobotSpec, ...]
    joints: tuple[JointSpec, ...]

    @classmethod
    def build(cls, robots: Sequence[RobotSpec], joints: Sequence[JointSpec]) -> PlantSpec:
        """Check and freeze a spec.

        Raises:
            SpecError: duplicate robot names, a joint pointing at a missing robot, joints
                not grouped by robot in robot order, or a joint name repeated in one robot.
        """
        names = [robot.name for robot in robots]
        seen: set[str] = set()
        for name in names:
            if name in seen:
                raise SpecError(f"robot name {name!r} is used twice")
            seen.add(name)
        last_robot = -1
        per_robot: set[tuple[int, str]] = set()
        for joint in joints:
            if not 0 <= joint.robot_index < len(robots):
                raise SpecError(f"joint {joint.name!r} names robot index {joint.robot_index}")
            if joint.robot_index < last_robot:
                raise SpecError("joints must be grouped by robot, in robot order")
            last_robot = joint.robot_index
            key = (joint.robot_index, joint.name)
            if key in per_robot:
                raise SpecError(
                    f"robot {names[joint.robot_index]!r} has joint {joint.name!r} twice"
                )
            per_robot.add(key)
        return cls(tuple(robots), tuple(joints))

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return len(self.robots)

    @property
    def n_joints(self) -> int:
        """Number of joints J over all robots."""
        return len(self.joints)

    @cached_property
    def robot_names(self) -> tuple[str, ...]:
        """Robot names in index order."""
        return tuple(robot.name for robot in self.robots)

    @cached_property
    def _robot_index_by_name(self) -> dict[str, int]:
        return {name: index for index, name in enumerate(self.robot_names)}

    def robot_index(self, name: str) -> int:
        """Index of the robot called ``name``; raises :class:`SpecError` if there is none."""
        try:
            return self._robot_index_by_name[name]
        except KeyError:
            raise SpecError(f"no robot called {name!r}") from None

    @cached_property
    def joint_robot_index(self) -> IntArray:
        """(J,) index of the robot each joint belongs to."""
        return _frozen(np.array([joint.robot_index for joint in self.joints], dtype=np.intp))

    @cached_property
    def joint_velocity_limit(self) -> FloatArray:
        """(J,) velocity limits."""
        return _frozen(np.array([joint.velocity_limit for joint in self.joints], dtype=np.float64))

    @cached_property
    def joint_effort_limit(self) -> FloatArray:
        """(J,) effort limits."""
        return _frozen(np.array([joint.effort_limit for joint in self.joints], dtype=np.float64))

    @cached_property
    def joint_position_min(self) -> FloatArray:
        """(J,) lowest goal positions."""
        return _frozen(np.array([joint.position_min for joint in self.joints], dtype=np.float64))

    @cached_property
    def joint_position_max(self) -> FloatArray:
        """(J,) highest goal positions."""
        return _frozen(np.array([joint.position_max for joint in self.joints], dtype=np.float64))

    @cached_property
    def joint_mode_allowed(self) -> BoolArray:
        """(J, 4) whether joint j accepts :class:`CommandMode` m (column m)."""
        allowed = np.zeros((self.n_joints, len(CommandMode)), dtype=np.bool_)
        allowed[:, CommandMode.DISABLED] = True
        for index, joint in enumerate(self.joints):
            for mode in joint.modes:
                allowed[index, mode] = True
        return _frozen(allowed)

    @cached_property
    def joint_command_bounds(self) -> tuple[FloatArray, FloatArray]:
        """(J·4,) lowest and highest value of joint j in mode m, at index ``4·j + m``.

        DISABLED is bounded to [0, 0], POSITION to [min, max], VELOCITY and EFFORT to
        ±limit; the safety filter clamps with one gather instead of a mask per mode.
        """
        n_modes = len(CommandMode)
        lower = np.zeros((self.n_joints, n_modes))
        upper = np.zeros((self.n_joints, n_modes))
        lower[:, CommandMode.POSITION] = self.joint_position_min
        upper[:, CommandMode.POSITION] = self.joint_position_max
        lower[:, CommandMode.VELOCITY] = -self.joint_velocity_limit
        upper[:, CommandMode.VELOCITY] = self.joint_velocity_limit
        lower[:, CommandMode.EFFORT] = -self.joint_effort_limit
        upper[:, CommandMode.EFFORT] = self.joint_effort_limit
        return _frozen(lower.ravel()), _frozen(upper.ravel())

    @cached_property
    def velocity_command_limit(self) -> FloatArray | None:
        """(J,) each joint's VELOCITY bound ``L``, or ``None``.

        The safety filter clamps a VELOCITY command to ``[−L, L]``: these are the upper
        VELOCITY entries of :attr:`joint_command_bounds`, whose lower ones are their
        negations to the bit, as one contiguous array for the filter's fast path (one
        array read instead of two strided ones). ``None`` unless every joint accepts
        VELOCITY and every lower bound is exactly ``−L``.
        """
        velocity = int(CommandMode.VELOCITY)
        if not bool(self.joint_mode_allowed[:, velocity].all()):
            return None
        lower, upper = self.joint_command_bounds
        n_modes = len(CommandMode)
        limit = np.ascontiguousarray(upper[velocity::n_modes])
        negated = np.ascontiguousarray(lower[velocity::n_modes])
        if not np.array_equal(negated.view(np.uint64), (-limit).view(np.uint64)):
            return None
        return _frozen(limit)

    def joint_indices(self, joint_name: str) -> IntArray:
        """(N,) flat index of the joint called ``joint_name`` in each robot, ``-1`` if absent.

        Filter the ``-1`` entries before indexing: as an index, -1 means the last joint.
        """
        out = np.full(self.n_robots, -1, dtype=np.intp)
        for index, joint in enumerate(self.joints):
            if joint.name == joint_name:
                out[joint.robot_index] = index
        return out

    def robots_with_model(self, model: str) -> IntArray:
        """Indices of the robots whose kinematic model is ``model``."""
        return np.array(
            [index for index, robot in enumerate(self.robots) if robot.model == model],
            dtype=np.intp,
        )

    @cached_property
    def radius_m(self) -> FloatArray:
        """(N,) footprint radii."""
        return _frozen(np.array([robot.radius_m for robot in self.robots], dtype=np.float64))

    @cached_property
    def max_speed_m_s(self) -> FloatArray:
        """(N,) speed limits."""
        return _frozen(np.array([r.limits.max_speed_m_s for r in self.robots], dtype=np.float64))

    @cached_property
    def max_accel_m_s2(self) -> FloatArray:
        """(N,) acceleration limits."""
        return _frozen(np.array([r.limits.max_accel_m_s2 for r in self.robots], dtype=np.float64))

    @cached_property
    def max_turn_rate_rad_s(self) -> FloatArray:
        """(N,) yaw-rate limits."""
        return _frozen(
            np.array([r.limits.max_turn_rate_rad_s for r in self.robots], dtype=np.float64)
        )


@dataclass(frozen=True, kw_only=True)
class PlantState:
    """Every robot's state at one instant, as arrays.

    Attributes:
        time_s: Plant time of the reading.
        position_world_m: (N, 3) position of each robot's reference point in the world frame.
        attitude_rpy_rad: (N, 3) roll, pitch, yaw (Z-Y-X) of each robot's body frame. A
            robot without a body heading of its own (a point mass) reports as yaw the
            direction it travels in, turned at most at its turn-rate limit, because
            navigation uses yaw as every robot's current heading.
        velocity_world_m_s: (N, 3) linear velocity in the world frame.
        angular_velocity_world_rad_s: (N, 3) angular velocity in the world frame.
        joint_position: (J,) joint positions (rad or m).
        joint_velocity: (J,) joint velocities (rad/s or m/s).
        joint_effort: (J,) joint efforts (N·m or N).
        health: (N,) :class:`Health` codes.
        health_reason: (N,) why a robot is not OK (empty string when it is).
        last_good_time_s: (N,) plant time of each robot's last good reading.
        contact_pairs: (K, 2) robot index pairs ``i < j`` whose footprints overlap now.
    """

    time_s: float
    position_world_m: FloatArray
    attitude_rpy_rad: FloatArray
    velocity_world_m_s: FloatArray
    angular_velocity_world_rad_s: FloatArray
    joint_position: FloatArray
    joint_velocity: FloatArray
    joint_effort: FloatArray
    health: Int8Array
    health_reason: tuple[str, ...]
    last_good_time_s: FloatArray
    contact_pairs: IntArray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp))

    @classmethod
    def assemble(
        cls,
        *,
        time_s: float,
        position_world_m: FloatArray,
        attitude_rpy_rad: FloatArray,
        velocity_world_m_s: FloatArray,
        angular_velocity_world_rad_s: FloatArray,
        joint_position: FloatArray,
        joint_velocity: FloatArray,
        joint_effort: FloatArray,
        health: Int8Array,
        health_reason: tuple[str, ...],
        last_good_time_s: FloatArray,
        contact_pairs: IntArray,
    ) -> PlantState:
        """The state ``PlantState(...)`` builds from the same fields, built faster.

        For a backend that makes a state every tick: a frozen dataclass's ``__init__``
        sets each of the 12 fields through ``object.__setattr__``; this fills the instance
        dictionary directly, in one step. The result is the same object
        (the same fields in the same order, nothing converted or checked, as ``__init__``
        checks nothing); ``tests/hal/test_hal.py`` compares the two, so a field added to
        the class without being added here fails there.
        """
        state = object.__new__(cls)
        values = state.__dict__
        values["time_s"] = time_s
        values["position_world_m"] = position_world_m
        values["attitude_rpy_rad"] = attitude_rpy_rad
        values["velocity_world_m_s"] = velocity_world_m_s
        values["angular_velocity_world_rad_s"] = angular_velocity_world_rad_s
        values["joint_position"] = joint_position
        values["joint_velocity"] = joint_velocity
        values["joint_effort"] = joint_effort
        values["health"] = health
        values["health_reason"] = health_reason
        values["last_good_time_s"] = last_good_time_s
        values["contact_pairs"] = contact_pairs
        return state

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return int(self.position_world_m.shape[0])

    @property
    def yaw_rad(self) -> FloatArray:
        """(N,) heading about the world z axis."""
        return self.attitude_rpy_rad[:, 2]

    @property
    def position_xy_m(self) -> FloatArray:
        """(N, 2) position in the ground plane."""
        return self.position_world_m[:, :2]

    @property
    def velocity_xy_m_s(self) -> FloatArray:
        """(N, 2) velocity in the ground plane."""
        return self.velocity_world_m_s[:, :2]

    @property
    def speed_m_s(self) -> FloatArray:
        """(N,) horizontal speed."""
        return np.hypot(self.velocity_world_m_s[:, 0], self.velocity_world_m_s[:, 1])

    @property
    def ok(self) -> BoolArray:
        """(N,) whether each robot's health is OK."""
        return np.asarray(self.health == Health.OK, dtype=np.bool_)

    def check(self, spec: PlantSpec) -> None:
        """Raise :class:`SpecError` unless every array has the shape ``spec`` implies."""
        n, j = spec.n_robots, spec.n_joints
        expected = {
            "position_world_m": (n, 3),
            "attitude_rpy_rad": (n, 3),
            "velocity_world_m_s": (n, 3),
            "angular_velocity_world_rad_s": (n, 3),
            "joint_position": (j,),
            "joint_velocity": (j,),
            "joint_effort": (j,),
            "health": (n,),
            "last_good_time_s": (n,),
        }
        for name, shape in expected.items():
            actual = getattr(self, name).shape
            if actual != shape:
                raise SpecError(f"PlantState.{name} has shape {actual}, expected {shape}")
        if len(self.health_reason) != n:
            raise SpecError(
                f"PlantState.health_reason has {len(self.health_reason)} entries, expected {n}"
            )
        if self.contact_pairs.ndim != 2 or self.contact_pairs.shape[1] != 2:
            raise SpecError(
                f"PlantState.contact_pairs has shape {self.contact_pairs.shape}, expected (K, 2)"
            )


@dataclass(frozen=True)
class JointCommands:
    """One command per joint: a mode and a value in that mode's SI unit.

    Attributes:
        mode: (J,) :class:`CommandMode` codes as int8.
        value: (J,) goal positions, velocities or efforts.
    """

    mode: Int8Array
    value: FloatArray

    @classmethod
    def disabled(cls, spec: PlantSpec) -> JointCommands:
        """Commands that disable every joint."""
        n = spec.n_joints
        # DISABLED is 0 (tests/hal/test_hal.py checks it): np.zeros is one calloc, where
        # np.full of the enum member would go through the enum machinery every call.
        return cls(np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.float64))

    def copy(self) -> JointCommands:
        """A deep copy, so a caller may change the arrays."""
        return JointCommands(self.mode.copy(), self.value.copy())

    def check(self, spec: PlantSpec) -> None:
        """Raise :class:`SpecError` unless both arrays have shape (J,)."""
        shape = (spec.n_joints,)
        if self.mode.shape != shape or self.value.shape != shape:
            raise SpecError(
                f"JointCommands have shapes {self.mode.shape} and {self.value.shape}, "
                f"expected {shape}"
            )


def compact_index(indices: IntArray) -> slice | IntArray:
    """``indices`` as an equivalent slice if they are evenly spaced and increasing.

    A group of one model (every robot a differential drive, say) has its robots at
    ``0, 1, 2, …`` and its left wheels at ``0, 2, 4, …``: as slices, reading and writing them
    costs no copy. Any other pattern is returned unchanged.

    Args:
        indices: (K,) non-negative indices.

    Returns:
        A slice selecting the same elements in the same order, or ``indices`` itself.
    """
    if indices.size == 0:
        return slice(0, 0)
    start = int(indices[0])
    if indices.size == 1:
        return slice(start, start + 1)
    step = int(indices[1] - indices[0])
    if step <= 0 or not np.array_equal(np.diff(indices), np.full(indices.size - 1, step)):
        return indices
    return slice(start, start + step * (indices.size - 1) + 1, step)
