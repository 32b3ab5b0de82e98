"""The reduced-order plant: a group of diff drives and point masses behind the Plant seam."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from herdsman.config.backends import BackendOptions, SimOptions
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import PlantSetup
from herdsman.controller.hal.types import (
    CommandMode,
    Health,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS
from herdsman.sim_backend.faults import FaultingPlant, resolve_scheduled_faults
from herdsman.sim_backend.reduced_order.contacts import ContactTracker
from herdsman.sim_backend.reduced_order.diff_drive import _DiffDriveGroup
from herdsman.sim_backend.reduced_order.group import _ModelGroup, _PlantRecords, _StateArrays
from herdsman.sim_backend.reduced_order.options import _STEP_TOLERANCE, _check_spec
from herdsman.sim_backend.reduced_order.point_mass import _PointMassGroup
from herdsman.sim_backend.terrain import HeightGrid, height_grid


class ReducedOrderPlant(FaultingPlant):
    """A group of differential-drive robots and point masses, integrated as arrays.

    Backend ``"sim"`` of :func:`herdsman.controller.hal.create_plant`. The module docstring lists
    the equations, the order of the mobility limits and what each state field means.
    Time starts at 0 on ``configure``; ``advance`` integrates with fixed steps of
    ``setup.physics_step_s`` (the last one shorter when ``until_s`` is not a whole number
    of steps away). The plant holds no threads, files or sockets.

    Args:
        spec: Robots and joints; every robot's model must be ``diff_drive`` or
            ``point_mass`` with the joints :func:`herdsman.controller.robot_models.build_spec` lays
            out.
        setup: Initial poses, seed, physics step and options (see the module docstring).

    Raises:
        SpecError: the spec has a robot this plant cannot simulate, the setup does not
            match the spec, or an option is unknown or invalid. Later, ``advance`` raises
            it for a time earlier than the plant's.

    Attributes:
        contact_events: Number of times a pair of robots came into contact (see
            :class:`~herdsman.sim_backend.reduced_order.contacts.ContactTracker`); overlaps
            present at ``configure`` count once.

    Example:
        >>> from herdsman.controller.hal import create_plant
        >>> plant = create_plant("sim", spec, setup)  # doctest: +SKIP
        >>> with plant:  # doctest: +SKIP
        ...     plant.configure(); plant.activate()
        ...     plant.write(commands); plant.advance(0.01); state = plant.read()
    """

    options_model: ClassVar[type[BackendOptions]] = SimOptions
    """The model of this backend's options."""

    _GROUP_CLASSES: tuple[tuple[str, type[_ModelGroup]], ...] = (
        (DIFF_DRIVE, _DiffDriveGroup),
        (POINT_MASS, _PointMassGroup),
    )
    """The group class of each model, in the order the groups are built."""

    def __init__(self, spec: PlantSpec, setup: PlantSetup) -> None:
        super().__init__(spec)
        setup.check(spec)
        _check_spec(spec)
        options = setup.options_as(SimOptions)
        self._setup = setup
        self._physics_step_s = float(setup.physics_step_s)
        self._noise_std_m_s = options.velocity_noise_std_m_s
        self._scheduled_faults = resolve_scheduled_faults(spec, setup.scheduled_faults)
        self._next_fault = 0

        n = spec.n_robots
        # The spec is frozen: its sizes, read every tick, are kept as plain ints.
        self._n_robots = n
        self._n_joints = spec.n_joints
        models = np.array([robot.model for robot in spec.robots], dtype=object)
        self._groups: list[_ModelGroup] = []
        self._group_of_robot = np.zeros(n, dtype=np.intp)
        self._row_in_group = np.zeros(n, dtype=np.intp)
        for model, group_class in self._GROUP_CLASSES:
            robots = np.flatnonzero(models == model).astype(np.intp)
            if robots.size:
                self._group_of_robot[robots] = len(self._groups)
                self._row_in_group[robots] = np.arange(robots.size)
                self._groups.append(group_class(spec, robots, self._physics_step_s))

        self._time_s = 0.0
        self._rng = np.random.default_rng(setup.seed)
        self._x_m = np.zeros(n)
        self._y_m = np.zeros(n)
        self._z_m = np.zeros(n)
        self._grid: HeightGrid | None = None  # the ground of a course with elevation
        self._faulted_joints = np.zeros(0, dtype=np.intp)  # joints of FAULT robots
        self._contacts = self._make_contact_tracker(spec)
        self.contact_events = 0

    @staticmethod
    def _make_contact_tracker(spec: PlantSpec) -> ContactTracker:
        """The tracker of the robots' footprint contacts."""
        return ContactTracker(spec.radius_m)

    # ---- lifecycle hooks ------------------------------------------------------------------

    def _on_configure(self) -> None:
        initial = self._setup.initial_position_world_m
        self._time_s = 0.0
        self._rng = np.random.default_rng(self._setup.seed)
        self._x_m = initial[:, 0].astype(np.float64, copy=True)
        self._y_m = initial[:, 1].astype(np.float64, copy=True)
        self._z_m = initial[:, 2].astype(np.float64, copy=True)
        yaw_rad = np.asarray(self._setup.initial_yaw_rad, dtype=np.float64)
        self._grid = height_grid(self._setup.terrain)
        for group in self._groups:
            rows = group.robots
            group.bind_positions(self._x_m, self._y_m)
            group.reset(self._x_m[rows], self._y_m[rows], yaw_rad[rows])
            group.set_terrain(self._grid)
        self._follow_ground()
        self._check_contacts()
        self._fire_due_faults(self._time_s)

    def _on_activate(self) -> None:
        # Zero goals: reactivation never jumps to targets written before a deactivate.
        for group in self._groups:
            group.disable(slice(None))

    def _on_deactivate(self) -> None:
        for group in self._groups:
            group.disable(slice(None))

    def _on_shutdown(self) -> None:
        # Nothing to release: no threads, files or devices. Drop the commands so a
        # lingering reference to the plant holds no live goals.
        for group in self._groups:
            group.disable(slice(None))

    # ---- read / write / advance -----------------------------------------------------------

    def _on_read(self) -> PlantState:
        n, n_joints = self._n_robots, self._n_joints
        # Fresh arrays every read (the state must not alias what the plant mutates later);
        # the group passes write every element, so none needs zeroing first. Positional,
        # in _StateArrays's field order: keywords cost more, every read.
        out = _StateArrays(
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty(n_joints),
            np.empty(n_joints),
            np.empty(n_joints),
            np.empty(n, dtype=np.int8),
            np.empty(n),
        )
        records = _PlantRecords(
            self._time_s, self._x_m, self._y_m, self._z_m, self._health, self._fault_time_s
        )
        for group in self._groups:
            group.read_into(records, out)
        if self._grid is not None:
            for group in self._groups:
                group.add_gravity_efforts(out.joint_effort)
        return PlantState.assemble(
            time_s=self._time_s,
            position_world_m=out.position_world_m,
            attitude_rpy_rad=out.attitude_rpy_rad,
            velocity_world_m_s=out.velocity_world_m_s,
            angular_velocity_world_rad_s=out.angular_velocity_world_rad_s,
            joint_position=out.joint_position,
            joint_velocity=out.joint_velocity,
            joint_effort=out.joint_effort,
            health=out.health,
            health_reason=self._reasons_tuple,
            last_good_time_s=out.last_good_time_s,
            contact_pairs=self._contacts.pairs,
        )

    def _on_write(self, commands: JointCommands) -> None:
        if self._n_faulted:
            # A robot may have faulted after the reading the safety filter used. Disable it
            # here too, in place: these arrays are the filter's fresh output, which write()
            # returns, so the caller sees what was really sent.
            commands.mode[self._faulted_joints] = CommandMode.DISABLED
            commands.value[self._faulted_joints] = 0.0
        for group in self._groups:
            group.set_commands(commands.mode, commands.value)

    def _on_advance(self, until_s: float) -> None:
        start_s = self._time_s
        if until_s < start_s:
            raise SpecError(
                f"advance({until_s!r}) would go back in time: the plant is at {start_s!r} s"
            )
        step_s = self._physics_step_s
        exact_steps = (until_s - start_s) / step_s
        n_steps = round(exact_steps)
        if abs(exact_steps - n_steps) > _STEP_TOLERANCE * max(1.0, exact_steps):
            n_steps = math.ceil(exact_steps)  # the last step is shorter
        for k in range(n_steps):
            step_start_s = start_s + k * step_s
            if self._next_fault < len(self._scheduled_faults):  # mostly none left: no call
                self._fire_due_faults(step_start_s)
            dt_s = step_s if k < n_steps - 1 else until_s - step_start_s
            if abs(dt_s - step_s) <= _STEP_TOLERANCE * step_s:
                dt_s = step_s  # reuse the cached coefficients despite rounding
            if dt_s <= 0.0:
                break
            for group in self._groups:
                noise = None
                if self._noise_std_m_s > 0.0:
                    noise = self._rng.standard_normal((2, group.size)) * self._noise_std_m_s
                group.step(dt_s, noise, last=k == n_steps - 1)
        self._time_s = float(until_s)
        if self._next_fault < len(self._scheduled_faults):
            self._fire_due_faults(self._time_s)
        if n_steps:
            for group in self._groups:
                group.finish_advance(until_s - start_s, self._x_m, self._y_m)
            self._follow_ground()
            self._check_contacts()

    def _follow_ground(self) -> None:
        """On a course with elevation, every robot's z is the ground's height under it."""
        if self._grid is not None:
            self._z_m[:] = self._grid.height_at(self._x_m, self._y_m)

    def _check_contacts(self) -> None:
        self._contacts.update(self._x_m, self._y_m)
        self.contact_events = self._contacts.events

    # ---- health -----------------------------------------------------------------------------

    def _update_faulted_joints(self) -> None:
        self._faulted_joints = np.flatnonzero(
            self._health[self.spec.joint_robot_index] == Health.FAULT
        )

    def _fire_due_faults(self, time_s: float) -> None:
        tolerance_s = _STEP_TOLERANCE * self._physics_step_s
        faults = self._scheduled_faults
        while self._next_fault < len(faults) and faults[self._next_fault].at_s <= (
            time_s + tolerance_s
        ):
            fault = faults[self._next_fault]
            self._set_fault(fault.robot_index, fault.reason, time_s)
            self._next_fault += 1

    def _fault_time_now_s(self) -> float:
        return self._time_s

    def _on_health_changed(self, robot_index: int) -> None:
        # Zero goals: a faulted robot coasts to a stop through the motor lag, a re-armed
        # one holds still until the next write.
        self._update_faulted_joints()
        group = self._groups[self._group_of_robot[robot_index]]
        group.disable(np.array([self._row_in_group[robot_index]]))
