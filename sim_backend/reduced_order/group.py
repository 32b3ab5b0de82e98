"""The robots of one model as arrays: the base of the diff-drive and point-mass groups.

Holds what both models share: the per-robot parameters, the pose, the commands (taken
from the flat joint axis by one compiled pass), the step coefficients and the end of an
advance. Each model's group adds its own state, step and read pass.
"""

from __future__ import annotations

import abc
import math
from typing import Any, Final, NamedTuple

import numpy as np

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    IntArray,
    PlantSpec,
    compact_index,
)
from herdsman.sim_backend.terrain import HeightGrid

Index = slice | IntArray
"""Robots or joints of one model: a slice when they are evenly spaced (fast), else indices."""
_NO_ROBOTS: Final = np.zeros(0, dtype=np.intp)
"""No rows: ``_finish_kernel`` then copies no positions out."""
# Plain ints for the compiled passes (numba freezes globals when it compiles).
_OK_CODE: Final = int(Health.OK)
_VELOCITY_CODE: Final = int(CommandMode.VELOCITY)
_EFFORT_CODE: Final = int(CommandMode.EFFORT)


@compiled
def _finish_kernel(
    robots: Any,
    renormalise: bool,
    heading_cos: Any,
    heading_sin: Any,
    x_m: Any,
    y_m: Any,
    plant_x_m: Any,
    plant_y_m: Any,
) -> None:
    """End of an advance: the headings renormalised (optional), then the positions out.

    The heading pass divides each heading vector by its length, as the numpy formulation
    does;
    it is a loop of its own so that the compiler can vectorise it. The positions go to
    the plant-wide arrays at the group's rows, as ``plant_x_m[robots] = x_m`` does (an
    empty ``robots`` skips it: the group's positions are views of the plant's).
    """
    if renormalise:
        for a in range(heading_cos.size):
            length = math.sqrt(heading_cos[a] * heading_cos[a] + heading_sin[a] * heading_sin[a])
            heading_cos[a] /= length
            heading_sin[a] /= length
    for a in range(robots.size):
        row = robots[a]
        plant_x_m[row] = x_m[a]
        plant_y_m[row] = y_m[a]


@compiled
def _count_modes(mode: Any) -> tuple[int, int]:
    """The number of joints of (M, 2) C-ordered modes in VELOCITY mode and in EFFORT mode."""
    n_velocity = 0
    n_effort = 0
    flat = mode.reshape(-1)  # one flat loop: the compiler vectorises it
    for joint in range(flat.size):
        n_velocity += flat[joint] == _VELOCITY_CODE
        n_effort += flat[joint] == _EFFORT_CODE
    return n_velocity, n_effort


@compiled(inline=True)
def _body_goals_of(
    left_mode: int,
    right_mode: int,
    left_value: float,
    right_value: float,
    wheel_radius_m: float,
    per_track: float,
) -> tuple[float, float]:
    """One robot's (v*, ω*_z) from its wheel commands: the operations of ``_refresh_commands``.

    With the wheel goals ω* (the value in VELOCITY mode, else 0): ``0.5 (r ω*_L + r ω*_R)``
    and ``(r ω*_R − r ω*_L) / b``. One formulation for every compiled pass that takes
    commands, so they give the same bits.
    """
    left_goal = left_value if left_mode == _VELOCITY_CODE else 0.0
    right_goal = right_value if right_mode == _VELOCITY_CODE else 0.0
    rim_left_m_s = left_goal * wheel_radius_m
    rim_right_m_s = right_goal * wheel_radius_m
    return 0.5 * (rim_left_m_s + rim_right_m_s), (rim_right_m_s - rim_left_m_s) * per_track


@compiled(inline=True)
def _take_command_row(a: int, row: int, body_goals: bool, arrays: Any) -> tuple[int, int]:
    """Robot ``a`` (plant row ``row``) of :func:`_take_commands_kernel`.

    Returns how many of its two joints are in VELOCITY mode and how many in EFFORT mode.
    """
    (
        mode,
        value,
        mode_pairs,
        value_pairs,
        wheel_radius_m,
        per_track,
        speed_goal_m_s,
        yaw_rate_goal_rad_s,
    ) = arrays
    left_mode = mode[2 * row]
    right_mode = mode[2 * row + 1]
    left_value = value[2 * row]
    right_value = value[2 * row + 1]
    mode_pairs[a, 0] = left_mode
    mode_pairs[a, 1] = right_mode
    value_pairs[a, 0] = left_value
    value_pairs[a, 1] = right_value
    if body_goals:
        speed_goal_m_s[a], yaw_rate_goal_rad_s[a] = _body_goals_of(
            left_mode, right_mode, left_value, right_value, wheel_radius_m[a], per_track[a]
        )
    n_velocity = (left_mode == _VELOCITY_CODE) + (right_mode == _VELOCITY_CODE)
    n_effort = (left_mode == _EFFORT_CODE) + (right_mode == _EFFORT_CODE)
    return n_velocity, n_effort


@compiled
def _take_commands_kernel(
    robots: Any,
    contiguous: bool,
    mode: Any,
    value: Any,
    mode_pairs: Any,
    value_pairs: Any,
    body_goals: bool,
    wheel_radius_m: Any,
    per_track: Any,
    speed_goal_m_s: Any,
    yaw_rate_goal_rad_s: Any,
) -> tuple[int, int]:
    """A compiled ``set_commands`` in one pass: the group's rows of flat (J,) commands.

    What the block copy into ``mode_pairs`` and ``value_pairs``, :func:`_count_modes`
    and (with ``body_goals``, for the diff drives) :func:`_body_goals_kernel` do, fused:
    the same values, each robot's commands read once. ``contiguous``: the group's rows
    are ``robots[0] + a`` (the loop then indexes views by its counter, and vectorises).

    Returns:
        The number of the group's joints in VELOCITY mode and in EFFORT mode.
    """
    m = robots.size
    n_velocity = 0
    n_effort = 0
    if not contiguous:
        arrays = (
            mode,
            value,
            mode_pairs,
            value_pairs,
            wheel_radius_m,
            per_track,
            speed_goal_m_s,
            yaw_rate_goal_rad_s,
        )
        for a in range(m):
            velocity, effort = _take_command_row(a, robots[a], body_goals, arrays)
            n_velocity += velocity
            n_effort += effort
        return n_velocity, n_effort
    # Consecutive rows: flat loops over views from the group's first joint, each simple
    # enough to vectorise (one loop per robot, with its branches, does not).
    first = robots[0] if m else 0
    pairs = slice(2 * first, 2 * (first + m))
    group_mode = mode[pairs]
    group_value = value[pairs]
    flat_mode = mode_pairs.reshape(-1)
    flat_value = value_pairs.reshape(-1)
    for joint in range(2 * m):
        code = group_mode[joint]
        flat_mode[joint] = code
        n_velocity += code == _VELOCITY_CODE
        n_effort += code == _EFFORT_CODE
    for joint in range(2 * m):
        flat_value[joint] = group_value[joint]
    if body_goals:
        for a in range(m):
            speed_goal_m_s[a], yaw_rate_goal_rad_s[a] = _body_goals_of(
                group_mode[2 * a],
                group_mode[2 * a + 1],
                group_value[2 * a],
                group_value[2 * a + 1],
                wheel_radius_m[a],
                per_track[a],
            )
    return n_velocity, n_effort


def _rotate(
    cos_a: FloatArray, sin_a: FloatArray, cos_b: FloatArray, sin_b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(cos, sin) of a + b from those of a and b."""
    # In place where possible: at 100,000 robots these passes are bound by memory traffic.
    new_cos = cos_a * cos_b
    product = sin_a * sin_b
    new_cos -= product
    new_sin = sin_a * cos_b
    np.multiply(cos_a, sin_b, out=product)
    new_sin += product
    return new_cos, new_sin


def heading_yaw_rad(heading_cos: FloatArray, heading_sin: FloatArray) -> FloatArray:
    """Yaw in (−π, π] of heading vectors.

    Args:
        heading_cos: (M,) cos ψ.
        heading_sin: (M,) sin ψ.

    Returns:
        (M,) ψ; adding 0.0 turns a sine of −0.0 into +0.0, so −π never appears.
    """
    yaw: FloatArray = np.arctan2(heading_sin + 0.0, heading_cos)
    return yaw


class _StepCoefficients(NamedTuple):
    """Per-robot constants of one physics step of length dt."""

    lag_fraction: FloatArray
    """1 − e^(−dt/τ): the share of the gap to the goal a motor closes in one step."""
    max_speed_change_m_s: FloatArray
    """max_accel · dt."""
    max_speed_change_floor_m_s: FloatArray
    """The same, but never 0, so it can divide."""
    shared: bool
    """Whether every robot has the same coefficients, bit for bit (see :func:`_same_bits`)."""


def _same_bits(*arrays: FloatArray) -> bool:
    """Whether each array holds one value, bit for bit: then a kernel may read element 0.

    Compared as bits, not as numbers: 0.0 and −0.0 are equal numbers, but a limit of −0.0
    can give a result of the other sign. The coefficients of a step are compared after
    they are computed, not inferred from equal parameters: numpy's SIMD loops and their
    scalar tails need not round a transcendental function alike.
    """
    for array in arrays:
        bits = np.ascontiguousarray(array, dtype=np.float64).view(np.uint64)
        if bits.size and not bool(np.all(bits == bits[0])):
            return False
    return True


class _PlantRecords(NamedTuple):
    """The plant-wide arrays a group's ``read_into`` copies into its rows."""

    time_s: float
    x_m: FloatArray
    y_m: FloatArray
    z_m: FloatArray
    health: Int8Array
    fault_time_s: FloatArray


class _StateArrays(NamedTuple):
    """The fresh arrays of one ``read``, in the order of the read kernels' outputs."""

    position_world_m: FloatArray
    attitude_rpy_rad: FloatArray
    velocity_world_m_s: FloatArray
    angular_velocity_world_rad_s: FloatArray
    joint_position: FloatArray
    joint_velocity: FloatArray
    joint_effort: FloatArray
    health: Int8Array
    last_good_time_s: FloatArray


class _ModelGroup(abc.ABC):
    """The robots of one model: their parameters, state and current commands.

    Per-joint arrays have shape (2, M): row 0 is the model's first joint (left wheel,
    drive x), row 1 the second, so each row is contiguous. Headings are kept as unit
    vectors (cos ψ, sin ψ): rotating them needs no wrap and no trigonometry per step, and
    yaw is computed once per ``read``.

    The per-tick work (``set_commands``, ``read_into``, ``finish_advance`` and the diff
    drive's ``step``) runs as compiled passes that write into the group's own arrays in
    place. They fuse whole-array numpy formulations with the same operations in the same
    order, so they leave the same state to the bit; those formulations are kept as test
    oracles (``tests/sim_backend/reduced_order_reference.py``), which the tests compare
    the passes with.

    Args:
        spec: The plant's spec.
        robots: (M,) indices of the robots of this model.
        physics_step_s: Nominal physics step, whose coefficients are cached.
    """

    def __init__(self, spec: PlantSpec, robots: IntArray, physics_step_s: float) -> None:
        self.robots = np.ascontiguousarray(robots, dtype=np.intp)
        self.size = int(robots.size)
        self.robot_index: Index = compact_index(robots)
        # Consecutive robots: compiled passes then address rows as robots[0] + a.
        rows = self.robot_index
        self._contiguous = isinstance(rows, slice) and rows.step == 1
        # The flat commands a compiled set_commands reads unchecked (see set_commands).
        self._joint_shape = (spec.n_joints,)
        # _check_spec verified the layout: two joints per robot, in robot order.
        self.joint_index = (compact_index(2 * robots), compact_index(2 * robots + 1))
        members = [spec.robots[int(i)] for i in robots]
        self.radius_m = np.array([robot.radius_m for robot in members], dtype=np.float64)
        self.mass_kg = np.array([robot.mass_kg for robot in members], dtype=np.float64)
        self.time_constant_s = np.array(
            [robot.motor_time_constant_s for robot in members], dtype=np.float64
        )
        self.max_speed_m_s = spec.max_speed_m_s[robots]
        self.max_accel_m_s2 = spec.max_accel_m_s2[robots]
        self.max_turn_rate_rad_s = spec.max_turn_rate_rad_s[robots]
        self._nominal_step_s = physics_step_s
        self._nominal_coefficients = self._compute_coefficients(physics_step_s)
        self._last_step_s = physics_step_s

        m = self.size
        self.x_m = np.zeros(m)
        self.y_m = np.zeros(m)
        self.heading_cos = np.ones(m)
        self.heading_sin = np.zeros(m)
        self.yaw_rate_rad_s = np.zeros(m)
        # The commands robot by robot, (M, 2), as the flat (J,) joint axis lays them out:
        # a compiled set_commands is then one block copy. ``mode`` and ``value`` are their
        # (2, M) transposes, the layout of every other per-joint array.
        self._mode_pairs = np.full((m, 2), CommandMode.DISABLED, dtype=np.int8)
        self._value_pairs = np.zeros((m, 2))
        self.any_effort = False
        self.all_velocity = False
        # Follow from mode and value (_refresh_commands); the compiled passes read mode and
        # value only, so after a compiled set_commands these are made when first asked for.
        self._velocity_goal = np.zeros((2, m))
        self._effort_goal = np.zeros((2, m))
        self._is_velocity = np.zeros((2, m), dtype=np.bool_)
        self._is_effort = np.zeros((2, m), dtype=np.bool_)
        self._joint_arrays_stale = False
        # Scratch of read_into: never handed out, so reused by every read.
        self._sin_plus_zero = np.empty(m)
        self._yaw_rad = np.empty(m)
        # Whether the last physics step already renormalised the headings (see step).
        self._heading_renormalised = False
        # Whether x_m and y_m are views of the plant-wide arrays (see bind_positions).
        self._positions_bound = False
        # The ground's heights and slopes, for a course with elevation (see set_terrain).
        self.terrain: HeightGrid | None = None

    def set_terrain(self, grid: HeightGrid | None) -> None:
        """Stand on ``grid`` (a course with elevation), or on level ground (None)."""
        self.terrain = grid

    @abc.abstractmethod
    def add_gravity_efforts(self, joint_effort: FloatArray) -> None:
        """Add to a read's efforts what the drives supply against gravity on a slope.

        For the joints in VELOCITY mode, whose efforts are the inverse dynamics of the
        velocity loop (``m (dv/dt + c v)``), the term ``m g sin θ`` of holding the speed on
        the slope (split over the joints as the inverse dynamics is). Call only with a
        terrain.

        Args:
            joint_effort: (J,) the read's joint efforts, modified in place.
        """

    def bind_positions(self, plant_x_m: FloatArray, plant_y_m: FloatArray) -> None:
        """Keep the positions in the plant-wide arrays when the group's rows allow it.

        A group whose robots are consecutive makes ``x_m`` and ``y_m`` views of
        the plant's rows (every pass updates them in place), so ``finish_advance`` has
        nothing to copy out. Call before :meth:`reset`.

        Args:
            plant_x_m: (N,) plant-wide x positions.
            plant_y_m: (N,) plant-wide y positions.
        """
        rows = self.robot_index
        self._positions_bound = isinstance(rows, slice) and rows.step == 1 and self.size > 0
        if self._positions_bound:
            self.x_m = plant_x_m[rows]
            self.y_m = plant_y_m[rows]

    def _coefficients(self, dt_s: float) -> _StepCoefficients:
        if dt_s == self._nominal_step_s:
            return self._nominal_coefficients
        return self._compute_coefficients(dt_s)

    def _compute_coefficients(self, dt_s: float) -> _StepCoefficients:
        ratio = np.divide(
            dt_s,
            self.time_constant_s,
            out=np.full(self.size, np.inf),
            where=self.time_constant_s > 0,
        )
        max_change_m_s = self.max_accel_m_s2 * dt_s
        lag_fraction = -np.expm1(-ratio)  # τ = 0: no lag, fraction 1
        return _StepCoefficients(
            lag_fraction=lag_fraction,
            max_speed_change_m_s=max_change_m_s,
            max_speed_change_floor_m_s=np.maximum(max_change_m_s, np.finfo(np.float64).tiny),
            shared=_same_bits(lag_fraction, max_change_m_s),
        )

    def reset(self, x_m: FloatArray, y_m: FloatArray, yaw_rad: FloatArray) -> None:
        """Put every robot at rest at the given pose with disabled joints."""
        if self._positions_bound:
            self.x_m[...] = x_m
            self.y_m[...] = y_m
        else:
            self.x_m = x_m.copy()
            self.y_m = y_m.copy()
        self.heading_cos = np.cos(yaw_rad)
        self.heading_sin = np.sin(yaw_rad)
        self.yaw_rate_rad_s = np.zeros(self.size)
        self._last_step_s = self._nominal_step_s
        self.disable(slice(None))
        self._reset_motion()

    @property
    def mode(self) -> Int8Array:
        """(2, M) command modes (a view: assigning into it changes the commands)."""
        return self._mode_pairs.T

    @mode.setter
    def mode(self, mode: Int8Array) -> None:
        self._mode_pairs[...] = mode.T

    @property
    def value(self) -> FloatArray:
        """(2, M) command values (a view: assigning into it changes the commands)."""
        return self._value_pairs.T

    @value.setter
    def value(self, value: FloatArray) -> None:
        self._value_pairs[...] = value.T

    def set_commands(self, mode: Int8Array, value: FloatArray) -> None:
        """Take this model's joints from flat, already filtered (J,) commands.

        Contiguous int8 modes and float64 values of the plant's J joints (what ``write``
        passes) take one compiled pass (:func:`_take_commands_kernel`); anything else the
        numpy copies it fuses.

        Args:
            mode: (J,) command modes of every joint of the plant.
            value: (J,) command values.
        """
        if (
            type(mode) is np.ndarray
            and type(value) is np.ndarray
            and mode.dtype == np.int8
            and value.dtype == np.float64
            and mode.shape == self._joint_shape
            and value.shape == self._joint_shape
            and mode.flags.c_contiguous
            and value.flags.c_contiguous
        ):
            # What the plant's write passes (the safety filter's fresh arrays): one pass.
            n_velocity, n_effort = self._take_commands(mode, value)
        else:
            # Anything else as numpy would take it (casts, broadcasting, its errors).
            # A robot's two joints are neighbours in the flat axis (_check_spec): as (N, 2)
            # pairs, the group's rows are one block copy (a gather for scattered robots).
            rows = self.robot_index
            mode_pairs = np.reshape(mode, (-1, 2))
            value_pairs = np.reshape(value, (-1, 2))
            self._mode_pairs[...] = mode_pairs[rows]
            self._value_pairs[...] = value_pairs[rows]
            n_velocity, n_effort = _count_modes(self._mode_pairs)
            self._derive_body_goals()
        self.all_velocity = n_velocity == 2 * self.size
        self.any_effort = n_effort > 0
        self._joint_arrays_stale = True

    @abc.abstractmethod
    def _derive_body_goals(self) -> None:
        """Derive what the model's compiled steps need from new commands, if anything."""

    @abc.abstractmethod
    def _take_commands(self, mode: Int8Array, value: FloatArray) -> tuple[int, int]:
        """Take flat (J,) commands in one compiled pass (:func:`_take_commands_kernel`).

        The block copy, the mode counts and :meth:`_derive_body_goals`'s work at once;
        returns the number of the group's joints in VELOCITY mode and in EFFORT mode.
        """

    @property
    def is_velocity(self) -> BoolArray:
        """(2, M) joints in VELOCITY mode."""
        self._update_joint_arrays()
        return self._is_velocity

    @property
    def is_effort(self) -> BoolArray:
        """(2, M) joints in EFFORT mode."""
        self._update_joint_arrays()
        return self._is_effort

    @property
    def velocity_goal(self) -> FloatArray:
        """(2, M) velocity goals: the value in VELOCITY mode, else 0."""
        self._update_joint_arrays()
        return self._velocity_goal

    @property
    def effort_goal(self) -> FloatArray:
        """(2, M) effort goals: the value in EFFORT mode, else 0."""
        self._update_joint_arrays()
        return self._effort_goal

    def _update_joint_arrays(self) -> None:
        """Make the per-joint arrays of the last compiled ``set_commands`` (numpy passes)."""
        if self._joint_arrays_stale:
            self._joint_arrays_stale = False
            self._refresh_joint_arrays()

    def disable(self, rows: Index) -> None:
        """Zero goals for some robots (faulted, deactivated, or just re-armed)."""
        self.mode[:, rows] = CommandMode.DISABLED
        self.value[:, rows] = 0.0
        self._refresh_commands()

    def _refresh_commands(self) -> None:
        self._joint_arrays_stale = False
        self._refresh_joint_arrays()
        self.any_effort = bool(self._is_effort.any())
        self.all_velocity = bool(self._is_velocity.all())

    def _refresh_joint_arrays(self) -> None:
        self._is_velocity = self.mode == CommandMode.VELOCITY
        self._is_effort = self.mode == CommandMode.EFFORT
        # A disabled joint has velocity goal 0, so the lag brings it to rest.
        self._velocity_goal = np.where(self._is_velocity, self.value, 0.0)
        self._effort_goal = np.where(self._is_effort, self.value, 0.0)

    def step(self, dt_s: float, noise: FloatArray | None, *, last: bool = False) -> None:
        """Integrate one physics step.

        Args:
            dt_s: Step length (s), > 0.
            noise: (2, M) perturbations (m/s) of each wheel's rim speed (diff drive) or of
                each world velocity component (point mass), or ``None``.
            last: The last step of an advance: a compiled step may then renormalise the
                headings on the way (``finish_advance`` does it otherwise).
        """
        self._heading_renormalised = False
        self._step(dt_s, self._coefficients(dt_s), noise, last)
        self._last_step_s = dt_s

    def finish_advance(
        self, elapsed_s: float, plant_x_m: FloatArray, plant_y_m: FloatArray
    ) -> None:
        """Work done once per ``advance`` rather than every physics step.

        Renormalises the headings (unless the last step did) and writes the group's
        positions into the plant-wide arrays at its rows.

        Args:
            elapsed_s: Plant time the advance covered (s), > 0.
            plant_x_m: (N,) plant-wide x positions, written at this group's rows.
            plant_y_m: (N,) plant-wide y positions, written at this group's rows.
        """
        renormalise = not self._heading_renormalised
        self._heading_renormalised = False
        # Still views of these very arrays? (A copied plant's are copies: they go out.)
        bound = self._positions_bound and self.x_m.base is plant_x_m and self.y_m.base is plant_y_m
        if renormalise or not bound:
            _finish_kernel(
                _NO_ROBOTS if bound else self.robots,
                renormalise,
                self.heading_cos,
                self.heading_sin,
                self.x_m,
                self.y_m,
                plant_x_m,
                plant_y_m,
            )

    def read_into(self, records: _PlantRecords, out: _StateArrays) -> None:
        """Write every field of this group's rows of a ``read`` into fresh arrays.

        One compiled pass (the plant-wide copies, the pose and the model's velocities and
        joints), after the yaw. numpy's ``arctan2`` (its SIMD loop) differs from libm's
        ``atan2``, which a compiled pass would call, by an ulp on some angles, and is
        faster: the yaw stays the numpy pass of :func:`heading_yaw_rad`.

        Args:
            records: The plant-wide time, positions and health.
            out: The arrays of the state being read (from ``np.empty``): every element of
                this group's rows is written.
        """
        # Into a contiguous buffer first: the read pass then writes whole attitude rows.
        np.add(self.heading_sin, 0.0, out=self._sin_plus_zero)  # −0.0 → 0.0: never −π
        np.arctan2(self._sin_plus_zero, self.heading_cos, out=self._yaw_rad)
        self._read_kernel(records, out)

    @abc.abstractmethod
    def _read_kernel(self, records: _PlantRecords, out: _StateArrays) -> None:
        """Run this model's compiled read pass (see :meth:`read_into`)."""

    @abc.abstractmethod
    def _reset_motion(self) -> None:
        """Zero every velocity and joint position."""

    @abc.abstractmethod
    def _step(
        self,
        dt_s: float,
        coefficients: _StepCoefficients,
        noise: FloatArray | None,
        last: bool = False,
    ) -> None:
        """Integrate one physics step with precomputed coefficients (``last``: see step)."""
