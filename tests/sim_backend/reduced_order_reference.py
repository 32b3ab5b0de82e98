"""Whole-array numpy formulations of the reduced-order plant's compiled passes: test oracles.

The plant runs ``read``, ``write``, the diff drives' physics step, the end of an advance
and the contact check as compiled passes that fuse numpy passes with the same operations
in the same order. The numpy passes live here, not in the product: :class:`ReferencePlant`
is a plant that runs all of them (its groups are :class:`ReferenceDiffDriveGroup` and
:class:`ReferencePointMassGroup`, its contact tracker a :class:`ReferenceContactTracker`),
and the functions take any group, so a test can read a compiled group's state the numpy
way. ``tests/sim_backend/test_reduced_order_fused.py`` compares both, bit for bit.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import numpy as np

from herdsman.controller.hal.types import (
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS
from herdsman.sim_backend.reduced_order import ROLLING_DAMPING_1_S, ReducedOrderPlant
from herdsman.sim_backend.reduced_order.contacts import ContactTracker
from herdsman.sim_backend.reduced_order.diff_drive import _DiffDriveGroup
from herdsman.sim_backend.reduced_order.group import _ModelGroup, _StepCoefficients, heading_yaw_rad
from herdsman.sim_backend.reduced_order.point_mass import _PointMassGroup

_Group = TypeVar("_Group", bound=_ModelGroup)


# ---- groups ---------------------------------------------------------------------------------


def set_commands_numpy(group: _ModelGroup, mode: Int8Array, value: FloatArray) -> None:
    """``set_commands`` as numpy passes (the reference of the compiled pass)."""
    first, second = group.joint_index
    group.mode = np.stack((mode[first], mode[second]))
    group.value = np.stack((value[first], value[second]))
    group._refresh_commands()


def renormalise_heading(group: _ModelGroup) -> None:
    """Undo the rounding drift of the heading vectors' length (once per advance)."""
    length = np.sqrt(group.heading_cos * group.heading_cos + group.heading_sin * group.heading_sin)
    group.heading_cos /= length
    group.heading_sin /= length


def _joint_effort(group: _ModelGroup, estimate: FloatArray) -> FloatArray:
    """(2, M) reported efforts: commanded in EFFORT, ``estimate`` in VELOCITY, else 0."""
    # effort_goal is already 0 on every joint that is not in EFFORT mode.
    effort: FloatArray = np.where(group.is_velocity, estimate, group.effort_goal)
    return effort


def _scatter_joints(group: _ModelGroup, flat: FloatArray, per_joint: FloatArray) -> None:
    """Write (2, M) values into a flat (J,) joint array."""
    first, second = group.joint_index
    flat[first] = per_joint[0]
    flat[second] = per_joint[1]


def fill_pose(
    group: _ModelGroup, attitude_rpy_rad: FloatArray, angular_velocity: FloatArray
) -> None:
    """Write yaw and yaw rate into the plant-wide (N, 3) arrays."""
    rows = group.robot_index
    if isinstance(rows, slice):  # straight into the plant-wide arrays (views)
        np.arctan2(group.heading_sin + 0.0, group.heading_cos, out=attitude_rpy_rad[rows, 2])
    else:
        attitude_rpy_rad[rows, 2] = heading_yaw_rad(group.heading_cos, group.heading_sin)
    angular_velocity[rows, 2] = group.yaw_rate_rad_s


def _scatter_wheels(
    group: _DiffDriveGroup, flat: FloatArray, along: FloatArray, turn: FloatArray
) -> None:
    """Write wheel values (rad, rad/s) of body values (m and rad, or m/s and rad/s)."""
    rim = turn * group.half_track_m
    _scatter(group, flat, along, rim, estimate=False)


def _scatter(
    group: _DiffDriveGroup,
    flat: FloatArray,
    middle: FloatArray,
    offset: FloatArray,
    *,
    estimate: bool,
) -> None:
    """Write ``middle ∓ offset`` into the (J,) array's left and right wheel joints.

    Wheel values (``estimate`` false) are divided by the wheel radius; efforts
    (``estimate`` true) are taken where a wheel is in VELOCITY mode, the commanded
    effort elsewhere.
    """
    for joint, combine in zip(group.joint_index, (np.subtract, np.add), strict=True):
        row = 0 if combine is np.subtract else 1
        direct = isinstance(joint, slice)
        out = flat[joint] if direct else np.empty(group.size)
        combine(middle, offset, out=out)
        if not estimate:
            out *= group._per_wheel_radius
        elif not group.all_velocity:
            np.copyto(out, group.effort_goal[row], where=~group.is_velocity[row])
        if not direct:
            flat[joint] = out


def _fill_diff_drive_state(
    group: _DiffDriveGroup,
    velocity_world_m_s: FloatArray,
    joint_position: FloatArray,
    joint_velocity: FloatArray,
    joint_effort: FloatArray,
) -> None:
    """Body velocity along the heading; wheel angles, speeds and torques."""
    rows = group.robot_index
    if isinstance(rows, slice):  # write straight into the plant-wide array (a view)
        np.multiply(group.speed_m_s, group.heading_cos, out=velocity_world_m_s[rows, 0])
        np.multiply(group.speed_m_s, group.heading_sin, out=velocity_world_m_s[rows, 1])
    else:
        velocity_world_m_s[rows, 0] = group.speed_m_s * group.heading_cos
        velocity_world_m_s[rows, 1] = group.speed_m_s * group.heading_sin
    _scatter_wheels(group, joint_position, group.distance_m, group.turned_rad)
    _scatter_wheels(group, joint_velocity, group.speed_m_s, group.yaw_rate_rad_s)
    # Inverse dynamics of the last physics step: the force and yaw torque that produced
    # its change of speed and yaw rate against the rolling damping, split over the wheels.
    per_step = 1.0 / group._last_step_s
    half_torque_n_m = group.speed_m_s - group._speed_before_m_s
    half_torque_n_m *= per_step
    scratch = ROLLING_DAMPING_1_S * group.speed_m_s
    half_torque_n_m += scratch  # now the acceleration against the damping
    half_torque_n_m *= group._half_torque_per_accel
    rim_torque_n_m = group.yaw_rate_rad_s - group._yaw_rate_before_rad_s
    rim_torque_n_m *= per_step
    np.multiply(ROLLING_DAMPING_1_S, group.yaw_rate_rad_s, out=scratch)
    rim_torque_n_m += scratch  # now the yaw acceleration against the damping
    rim_torque_n_m *= group._rim_torque_per_yaw_accel
    _scatter(group, joint_effort, half_torque_n_m, rim_torque_n_m, estimate=True)


def _fill_point_mass_state(
    group: _PointMassGroup,
    velocity_world_m_s: FloatArray,
    joint_position: FloatArray,
    joint_velocity: FloatArray,
    joint_effort: FloatArray,
) -> None:
    """World velocity; drive joints at the world position, velocity and force."""
    rows = group.robot_index
    velocity_world_m_s[rows, 0] = group.velocity_m_s[0]
    velocity_world_m_s[rows, 1] = group.velocity_m_s[1]
    _scatter_joints(group, joint_position, np.stack((group.x_m, group.y_m)))
    _scatter_joints(group, joint_velocity, group.velocity_m_s)
    accel_m_s2 = (group.velocity_m_s - group._velocity_before_m_s) / group._last_step_s
    estimate = group.mass_kg * (accel_m_s2 + ROLLING_DAMPING_1_S * group.velocity_m_s)
    _scatter_joints(group, joint_effort, _joint_effort(group, estimate))


def fill_state(
    group: _ModelGroup,
    velocity_world_m_s: FloatArray,
    joint_position: FloatArray,
    joint_velocity: FloatArray,
    joint_effort: FloatArray,
) -> None:
    """Write a group's velocities and joint arrays into the plant-wide arrays."""
    if isinstance(group, _DiffDriveGroup):
        _fill_diff_drive_state(
            group, velocity_world_m_s, joint_position, joint_velocity, joint_effort
        )
    else:
        assert isinstance(group, _PointMassGroup)
        _fill_point_mass_state(
            group, velocity_world_m_s, joint_position, joint_velocity, joint_effort
        )


class ReferenceDiffDriveGroup(_DiffDriveGroup):
    """Diff drives whose every pass is the numpy formulation."""

    def bind_positions(self, plant_x_m: FloatArray, plant_y_m: FloatArray) -> None:
        """Keep positions of their own (the numpy passes copy them out)."""
        del plant_x_m, plant_y_m
        self._positions_bound = False

    def set_commands(self, mode: Int8Array, value: FloatArray) -> None:
        """Take commands by numpy passes."""
        set_commands_numpy(self, mode, value)

    def _step(
        self,
        dt_s: float,
        coefficients: _StepCoefficients,
        noise: FloatArray | None,
        last: bool = False,
    ) -> None:
        del last
        self._step_numpy(dt_s, coefficients, noise)

    def finish_advance(
        self, elapsed_s: float, plant_x_m: FloatArray, plant_y_m: FloatArray
    ) -> None:
        """Renormalise the headings and copy the positions out, as numpy passes."""
        del elapsed_s
        self._heading_renormalised = False
        renormalise_heading(self)
        plant_x_m[self.robot_index] = self.x_m
        plant_y_m[self.robot_index] = self.y_m


class ReferencePointMassGroup(_PointMassGroup):
    """Point masses whose every pass is the numpy formulation."""

    def bind_positions(self, plant_x_m: FloatArray, plant_y_m: FloatArray) -> None:
        """Keep positions of their own (the numpy passes copy them out)."""
        del plant_x_m, plant_y_m
        self._positions_bound = False

    def set_commands(self, mode: Int8Array, value: FloatArray) -> None:
        """Take commands by numpy passes."""
        set_commands_numpy(self, mode, value)

    def finish_advance(
        self, elapsed_s: float, plant_x_m: FloatArray, plant_y_m: FloatArray
    ) -> None:
        """Turn the headings and copy the positions out, as numpy passes."""
        self._turn_heading(elapsed_s)
        plant_x_m[self.robot_index] = self.x_m
        plant_y_m[self.robot_index] = self.y_m


REFERENCE_GROUPS: dict[type[_ModelGroup], type[_ModelGroup]] = {
    _DiffDriveGroup: ReferenceDiffDriveGroup,
    _PointMassGroup: ReferencePointMassGroup,
}
"""The reference class of each group class."""


def as_reference(group: _Group) -> _Group:
    """A deep copy of a group that runs the numpy formulations from now on."""
    reference = copy.deepcopy(group)
    reference.__class__ = REFERENCE_GROUPS[type(group)]
    return reference


# ---- contacts -------------------------------------------------------------------------------


class ReferenceContactTracker(ContactTracker):
    """A contact tracker whose checks are whole-array numpy passes."""

    def _list_is_valid(self, x_m: FloatArray, y_m: FloatArray) -> bool:
        if self._built_x_m is None or self._built_x_m.shape != x_m.shape:
            return False
        dx_m = x_m - self._built_x_m
        dy_m = y_m - self._built_y_m
        moved_sq_m2 = dx_m * dx_m + dy_m * dy_m
        return bool(moved_sq_m2.max(initial=0.0) <= (0.5 * self._skin_m) ** 2)

    def _rebuild(self, x_m: FloatArray, y_m: FloatArray) -> None:
        super()._rebuild(x_m, y_m)
        first, second = self._candidates[:, 0], self._candidates[:, 1]
        reach_m = self._radius_m[first] + self._radius_m[second]
        self._candidate_reach_sq_m2 = reach_m * reach_m

    def update(self, x_m: FloatArray, y_m: FloatArray) -> int:
        """``ContactTracker.update`` as whole-array numpy passes.

        Returns:
            Number of new contact events in this check.
        """
        n = x_m.shape[0]
        if not self._list_is_valid(x_m, y_m):
            self._rebuild(x_m, y_m)
        self._checks_since_build += 1
        first, second = self._candidates[:, 0], self._candidates[:, 1]
        gap_x_m = x_m[first] - x_m[second]
        gap_y_m = y_m[first] - y_m[second]
        touching = gap_x_m * gap_x_m + gap_y_m * gap_y_m < self._candidate_reach_sq_m2
        pairs = self._candidates[touching]  # candidates are sorted, so the pairs are too
        keys = pairs[:, 0].astype(np.int64) * n + pairs[:, 1]
        previous = self._pair_keys
        if previous.size == 0:
            new_events = int(keys.size)
        else:
            found_at = np.minimum(np.searchsorted(previous, keys), previous.size - 1)
            new_events = int(np.count_nonzero(previous[found_at] != keys))
        self._pairs = pairs
        self._pair_keys = keys
        self.events += new_events
        return new_events


# ---- the plant ------------------------------------------------------------------------------


def read_numpy(plant: ReducedOrderPlant) -> PlantState:
    """``read`` as whole-array numpy passes: the reference of the compiled read."""
    n, n_joints = plant.spec.n_robots, plant.spec.n_joints
    position = np.empty((n, 3))
    position[:, 0] = plant._x_m
    position[:, 1] = plant._y_m
    position[:, 2] = plant._z_m
    attitude = np.zeros((n, 3))
    velocity = np.zeros((n, 3))
    angular_velocity = np.zeros((n, 3))
    joint_position = np.empty(n_joints)
    joint_velocity = np.empty(n_joints)
    joint_effort = np.empty(n_joints)
    for group in plant._groups:
        fill_pose(group, attitude, angular_velocity)
        fill_state(group, velocity, joint_position, joint_velocity, joint_effort)
    health = plant._health.copy()
    last_good = np.where(health == Health.OK, plant._time_s, plant._fault_time_s)
    return PlantState(
        time_s=plant._time_s,
        position_world_m=position,
        attitude_rpy_rad=attitude,
        velocity_world_m_s=velocity,
        angular_velocity_world_rad_s=angular_velocity,
        joint_position=joint_position,
        joint_velocity=joint_velocity,
        joint_effort=joint_effort,
        health=health,
        health_reason=plant._reasons_tuple,
        last_good_time_s=last_good,
        contact_pairs=plant._contacts.pairs,
    )


class ReferencePlant(ReducedOrderPlant):
    """A reduced-order plant that runs every pass as its numpy formulation."""

    _GROUP_CLASSES = (
        (DIFF_DRIVE, ReferenceDiffDriveGroup),
        (POINT_MASS, ReferencePointMassGroup),
    )

    @staticmethod
    def _make_contact_tracker(spec: PlantSpec) -> ContactTracker:
        return ReferenceContactTracker(spec.radius_m)

    def _on_read(self) -> PlantState:
        return read_numpy(self)

    def _on_write(self, commands: JointCommands) -> None:
        if self._n_faulted:
            # A robot may have faulted after the reading the safety filter used.
            faulted = self._health[self.spec.joint_robot_index] == Health.FAULT
            commands.mode[faulted] = CommandMode.DISABLED
            commands.value[faulted] = 0.0
        for group in self._groups:
            set_commands_numpy(group, commands.mode, commands.value)
