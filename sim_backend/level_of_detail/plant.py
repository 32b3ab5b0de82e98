"""The level-of-detail plant: MuJoCo near the point of interest, stand-ins elsewhere.

The package docstring (:mod:`herdsman.sim_backend.level_of_detail`) has the whole picture.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import ClassVar, Final

import numpy as np

from herdsman.config.backends import BackendOptions, LevelOfDetailOptions, MujocoOptions
from herdsman.controller.hal.composite import split_spec
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import LifecycleState, PlantSetup
from herdsman.controller.hal.types import (
    BoolArray,
    FloatArray,
    Health,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.sim_backend.articulated import ArticulatedPlant
from herdsman.sim_backend.articulated_transfer import RobotPhysicsState
from herdsman.sim_backend.faults import FaultingPlant, resolve_scheduled_faults
from herdsman.sim_backend.level_of_detail import _kernels
from herdsman.sim_backend.level_of_detail.selection import DetailChoice
from herdsman.sim_backend.level_of_detail.stand_in import GRAVITY_M_S2, LEANING_MODELS, StandIns
from herdsman.sim_backend.reduced_order.contacts import ContactTracker
from herdsman.sim_backend.terrain import HeightGrid, height_grid

__all__ = ["LevelOfDetailPlant"]

_STEP_TOLERANCE: Final = 1e-9
_NO_PAIRS: Final = np.zeros((0, 2), dtype=np.intp)


class LevelOfDetailPlant(FaultingPlant):
    """Robots near a point of interest on MuJoCo, the others as reduced-order stand-ins.

    Backend ``"mujoco_lod"`` of :func:`herdsman.controller.hal.create_plant`; options
    :class:`~herdsman.config.backends.LevelOfDetailOptions`. Offers the
    :class:`~herdsman.controller.hal.capabilities.LevelOfDetail` capability (the locomotion
    hands it the stand-ins' desired velocities) and
    :class:`~herdsman.controller.hal.capabilities.FaultInjection`.

    Args:
        spec: Robots and joints; every robot's model needs a MuJoCo character.
        setup: Start poses, seed, physics step, options, scheduled faults, terrain.

    Raises:
        SpecError: a robot without a character, a setup that does not match the spec, or an
            invalid option; later, ``advance`` to a time earlier than the plant's.

    Attributes:
        builds: How many times the articulated model was compiled.
        switches: How many times a robot changed its level of detail.
        build_wall_s: Wall time spent compiling models and carrying states (s).
    """

    options_model: ClassVar[type[BackendOptions]] = LevelOfDetailOptions
    """The model of this backend's options."""

    def __init__(self, spec: PlantSpec, setup: PlantSetup) -> None:
        super().__init__(spec)
        setup.check(spec)
        options = setup.options_as(LevelOfDetailOptions)
        self._setup = setup
        self._options = options
        # The articulated robots' own options; their start noise is applied once, here, to
        # every robot (a model compiled later starts from where the robots are).
        mujoco_fields = set(MujocoOptions.model_fields)
        self._inner_options = MujocoOptions.model_validate(
            options.model_dump(include=mujoco_fields)
            | {"initial_position_noise_m": 0.0, "initial_yaw_noise_rad": 0.0}
        )
        # Checks every robot has a character with its joints (no model is compiled yet).
        ArticulatedPlant(spec, dataclasses.replace(setup, options=self._inner_options))
        self._choice = DetailChoice(
            capacity=options.articulated_robots,
            radius_m=options.articulated_radius_m,
            hysteresis_m=options.hysteresis_m,
        )
        self._scheduled_faults = resolve_scheduled_faults(spec, setup.scheduled_faults)
        self._next_fault = 0
        n = spec.n_robots
        self._joints_of = [
            np.flatnonzero(spec.joint_robot_index == robot).astype(np.intp) for robot in range(n)
        ]
        self._stand_ins = StandIns(spec)
        self._articulated: BoolArray = np.zeros(n, dtype=np.bool_)
        self._inner: ArticulatedPlant | None = None
        self._inner_state: PlantState | None = None
        self._inner_robots: IntArray = np.zeros(0, dtype=np.intp)
        self._inner_joints: IntArray = np.zeros(0, dtype=np.intp)
        self._inner_start_s = 0.0
        self._retired_physics_wall_s = 0.0
        self._retired_contact_events = 0
        self._time_s = 0.0
        self._next_review_s = 0.0
        self._point: tuple[float, float] | None = options.point_of_interest_xy_m
        self._grid: HeightGrid | None = None
        self._level_m = 0.0
        self._root_height_m = np.zeros(n)
        self._start_speed_m_s = np.zeros(n)
        # A stand-in's joints: at rest, but its rolling joints (unbounded travel: a
        # bicycle's crank) turn with its speed as its articulated model's do.
        self._stand_in_joint_position = np.zeros(spec.n_joints)
        self._rolling_rate_per_m = np.zeros(spec.n_joints)
        self._joint_robot = np.ascontiguousarray(spec.joint_robot_index, dtype=np.intp)
        self._ground_now_m = np.zeros(n)  # the ground under each stand-in, after each advance
        self._leans = np.array([robot.model in LEANING_MODELS for robot in spec.robots], bool)
        # Robots that fell while articulated and left the physics: they lie as they fell.
        self._lying: BoolArray = np.zeros(n, dtype=np.bool_)
        self._lying_z_m = np.zeros(n)
        self._lying_rpy_rad = np.zeros((n, 3))
        self._pending: tuple[FloatArray, FloatArray] | None = None
        self._tracker = ContactTracker(spec.radius_m)
        self._footprint_keys = np.zeros(0, dtype=np.int64)
        self._contact_pairs = _NO_PAIRS
        self._footprint_events = 0
        self.builds = 0
        self.switches = 0
        self.build_wall_s = 0.0

    # ---- the capability ---------------------------------------------------------------------

    @property
    def articulated_mask(self) -> BoolArray:
        """(N,) True where the robot runs its articulated model now; a copy."""
        return self._articulated.copy()

    def drive_stand_ins(self, heading_rad: FloatArray, speed_m_s: FloatArray) -> None:
        """Desired velocities for the stand-ins, taken up by the next ``write``.

        Raises:
            SpecError: the arrays are not (N,) each.
        """
        n = self.spec.n_robots
        heading = np.asarray(heading_rad, dtype=np.float64)
        speed = np.asarray(speed_m_s, dtype=np.float64)
        if heading.shape != (n,) or speed.shape != (n,):
            raise SpecError(
                f"stand-ins need a heading and a speed for each of {n} robots, got shapes "
                f"{heading.shape} and {speed.shape}"
            )
        self._pending = (heading.copy(), speed.copy())

    def set_point_of_interest(self, x_m: float, y_m: float) -> None:
        """Run the robots nearest (x, y) articulated, from the next ``advance`` on.

        Raises:
            SpecError: a coordinate that is not finite.
        """
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise SpecError(f"a point of interest is two finite numbers, got ({x_m}, {y_m})")
        self._point = (float(x_m), float(y_m))
        self._next_review_s = self._time_s

    @property
    def physics_wall_s(self) -> float:
        """Wall time spent inside MuJoCo's step, over every model compiled so far (s)."""
        current = self._inner.physics_wall_s if self._inner is not None else 0.0
        return self._retired_physics_wall_s + current

    @property
    def contact_events(self) -> int:
        """Contacts that began so far.

        MuJoCo's between articulated robots, and footprint overlaps involving a stand-in.
        """
        current = self._inner.contact_events if self._inner is not None else 0
        return self._retired_contact_events + current + self._footprint_events

    # ---- lifecycle hooks ------------------------------------------------------------------

    def _on_configure(self) -> None:
        setup, spec = self._setup, self.spec
        n = spec.n_robots
        self._time_s = 0.0
        self._next_review_s = self._options.review_period_s
        self._grid = height_grid(setup.terrain)
        level = setup.terrain.level_height_m if setup.terrain is not None else None
        self._level_m = level if level is not None else 0.0
        self._learn_rest_postures()
        position = setup.initial_position_world_m.astype(np.float64, copy=True)
        yaw = setup.initial_yaw_rad.astype(np.float64, copy=True)
        rng = np.random.default_rng(setup.seed)
        if self._options.initial_position_noise_m > 0.0:
            position[:, :2] += rng.normal(0.0, self._options.initial_position_noise_m, (n, 2))
        if self._options.initial_yaw_noise_rad > 0.0:
            yaw += rng.normal(0.0, self._options.initial_yaw_noise_rad, n)
        everyone = np.ones(n, dtype=np.bool_)
        # Every robot starts as its articulated model does (a bicycle already rolling).
        start_velocity = self._start_speed_m_s[:, None] * np.stack((np.cos(yaw), np.sin(yaw)), 1)
        self._stand_ins.place(
            everyone,
            x_m=position[:, 0],
            y_m=position[:, 1],
            yaw_rad=yaw,
            velocity_xy_m_s=start_velocity,
        )
        self._ground_now_m = self._ground_m(self._stand_ins.x_m, self._stand_ins.y_m)
        self._articulated[:] = False
        self._rebuild(self._chosen())
        self._update_contacts()
        self._fire_due_faults()

    def _learn_rest_postures(self) -> None:
        """Learn each robot type's root height, joint positions and speed at its start.

        A one-robot model of each type is compiled once (types of one model differ in
        mass and size: a rider's height): what a stand-in reports for its body and
        joints, and the speed a stand-in starts with (a bicycle starts rolling).
        """
        spec = self.spec
        for kind in dict.fromkeys(robot.robot_type for robot in spec.robots):
            robots = np.flatnonzero([robot.robot_type == kind for robot in spec.robots])
            probe = ArticulatedPlant(
                split_spec(spec, robots[:1]),
                PlantSetup(
                    initial_position_world_m=np.zeros((1, 3)),
                    initial_yaw_rad=np.zeros(1),
                    physics_step_s=self._setup.physics_step_s,
                    options=self._inner_options,
                ),
            )
            probe.configure()
            state = probe.read()
            probe.shutdown()
            speed = float(np.hypot(*state.velocity_world_m_s[0, :2]))
            self._root_height_m[robots] = state.position_world_m[0, 2]
            self._start_speed_m_s[robots] = speed
            joints = self._joints_of[int(robots[0])]
            rolling = np.isneginf(spec.joint_position_min[joints])
            per_m = np.where(rolling, state.joint_velocity / speed, 0.0) if speed > 0 else 0.0
            for robot in robots:
                self._stand_in_joint_position[self._joints_of[robot]] = state.joint_position
                self._rolling_rate_per_m[self._joints_of[robot]] = per_m

    def _on_activate(self) -> None:
        self._stand_ins.stop(slice(None))
        self._pending = None
        if self._inner is not None:
            self._inner.activate()

    def _on_deactivate(self) -> None:
        self._stand_ins.stop(slice(None))
        self._pending = None
        if self._inner is not None:
            self._inner.deactivate()

    def _on_emergency_stop(self, reason: str) -> None:
        self._stand_ins.stop(slice(None))
        self._pending = None
        if self._inner is not None:
            self._inner.emergency_stop(reason)

    def _on_release_emergency_stop(self) -> None:
        if self._inner is not None:
            self._inner.release_emergency_stop()

    def _on_shutdown(self) -> None:
        if self._inner is not None:
            self._retire(self._inner)
        self._inner = None
        self._inner_state = None

    # ---- read / write / advance -----------------------------------------------------------

    def _on_read(self) -> PlantState:
        n, n_joints = self.spec.n_robots, self.spec.n_joints
        # Two allocations and one compiled pass for every stand-in; the articulated
        # robots' rows are then taken from their model.
        root = np.empty((4, n, 3))
        joint = np.empty((3, n_joints))
        _kernels.fill_state(
            self._stand_ins.state,
            self._ground_now_m,
            self._root_height_m,
            self._leans,
            self._lying,
            self._lying_z_m,
            self._lying_rpy_rad,
            GRAVITY_M_S2,
            self._joint_robot,
            self._rolling_rate_per_m,
            self._stand_in_joint_position,
            root,
            joint,
        )
        position, attitude, velocity, angular = root[0], root[1], root[2], root[3]
        joint_position, joint_velocity, joint_effort = joint[0], joint[1], joint[2]
        inner = self._inner_state
        if inner is not None:
            robots, joints = self._inner_robots, self._inner_joints
            position[robots] = inner.position_world_m
            attitude[robots] = inner.attitude_rpy_rad
            velocity[robots] = inner.velocity_world_m_s
            angular[robots] = inner.angular_velocity_world_rad_s
            joint_position[joints] = inner.joint_position
            joint_velocity[joints] = inner.joint_velocity
            joint_effort[joints] = inner.joint_effort
        health = self._health.copy()
        last_good = self._last_good_times_s(self._time_s)
        return PlantState.assemble(
            time_s=float(self._time_s),
            position_world_m=position,
            attitude_rpy_rad=attitude,
            velocity_world_m_s=velocity,
            angular_velocity_world_rad_s=angular,
            joint_position=joint_position,
            joint_velocity=joint_velocity,
            joint_effort=joint_effort,
            health=health,
            health_reason=self._reasons_tuple,
            last_good_time_s=last_good,
            contact_pairs=self._contact_pairs.copy(),
        )

    def _on_write(self, commands: JointCommands) -> None:
        if self._inner is not None and self._inner.lifecycle_state is LifecycleState.ACTIVE:
            joints = self._inner_joints
            self._inner.write(JointCommands(commands.mode[joints], commands.value[joints]))
        standing = ~self._articulated
        moving = standing & (self._health != Health.FAULT)
        if self._pending is not None:
            heading, speed = self._pending
            self._stand_ins.set_goals(heading, speed, moving)
            self._pending = None
        self._stand_ins.stop(standing & ~moving)

    def _on_advance(self, until_s: float) -> None:
        until_s = float(until_s)
        if until_s < self._time_s - _STEP_TOLERANCE * max(1.0, abs(self._time_s)):
            raise SpecError(f"advance() to {until_s} s, before the plant's {self._time_s} s")
        dt_s = until_s - self._time_s
        standing = ~self._articulated
        if dt_s > 0.0:
            stand = self._stand_ins
            stand.advance(dt_s, standing, slope_sin=self._slope_sin())
            _kernels.roll_joints(
                dt_s,
                standing,
                stand.state,
                self._joint_robot,
                self._rolling_rate_per_m,
                self._stand_in_joint_position,
            )
            if self._grid is not None:
                self._ground_now_m = self._grid.height_at(stand.x_m, stand.y_m)
        if self._inner is not None:
            self._inner.advance(until_s - self._inner_start_s)
            self._inner_state = self._inner.read()
            self._take_inner_faults()
        self._time_s = until_s
        self._fire_due_faults()
        if self._time_s >= self._next_review_s - _STEP_TOLERANCE:
            period = self._options.review_period_s
            while self._next_review_s <= self._time_s + _STEP_TOLERANCE:
                self._next_review_s += period
            self._rebuild(self._chosen())
        self._update_contacts()

    # ---- level of detail ---------------------------------------------------------------------

    def _positions_xy(self) -> tuple[FloatArray, FloatArray]:
        """Every robot's current horizontal position (m)."""
        x, y = self._stand_ins.x_m.copy(), self._stand_ins.y_m.copy()
        if self._inner_state is not None:
            x[self._inner_robots] = self._inner_state.position_world_m[:, 0]
            y[self._inner_robots] = self._inner_state.position_world_m[:, 1]
        return x, y

    def _chosen(self) -> BoolArray:
        """The robots that should run articulated now."""
        x, y = self._positions_xy()
        faulted = self._health == Health.FAULT
        point = self._point
        if point is None:
            # The robot nearest the group's centre: on a curving column the centre itself
            # may lie off the road, far from every robot.
            counted = np.flatnonzero(~faulted) if (~faulted).any() else np.arange(x.size)
            cx, cy = float(np.mean(x[counted])), float(np.mean(y[counted]))
            middle = counted[int(np.argmin(np.hypot(x[counted] - cx, y[counted] - cy)))]
            point = (float(x[middle]), float(y[middle]))
        chosen = self._choice.choose(
            x_m=x, y_m=y, point_xy_m=point, articulated=self._articulated, faulted=faulted
        )
        # A stand-in passes through other robots; one that overlaps a robot of the model
        # would enter it interpenetrating, so it waits for the next review.
        entering = np.flatnonzero(chosen & ~self._articulated)
        if entering.size:
            members = np.flatnonzero(chosen)
            reach = self.spec.radius_m[entering][:, None] + self.spec.radius_m[members][None, :]
            gap = np.hypot(x[entering][:, None] - x[members], y[entering][:, None] - y[members])
            overlapping = (gap < reach) & (entering[:, None] != members[None, :])
            chosen[entering[overlapping.any(axis=1)]] = False
        return chosen

    def _rebuild(self, chosen: BoolArray) -> None:
        """Switch the robots whose level changes.

        Compiles a model of the ``chosen`` robots, carries the staying robots' MuJoCo
        states into it and sets the others going from their stand-ins; the robots that
        leave continue as stand-ins from their last state.
        """
        if np.array_equal(chosen, self._articulated):
            return
        started = time.perf_counter()
        carried: dict[int, RobotPhysicsState] = {}
        old, old_state = self._inner, self._inner_state
        if old is not None and old_state is not None:
            row_of = {int(robot): row for row, robot in enumerate(self._inner_robots)}
            for robot in np.flatnonzero(chosen & self._articulated):
                carried[int(robot)] = old.robot_physics_state(row_of[int(robot)])
            leaving = self._articulated & ~chosen
            n = self.spec.n_robots
            x, y, yaw = np.zeros(n), np.zeros(n), np.zeros(n)
            velocity = np.zeros((n, 2))
            rows = self._inner_robots
            x[rows] = old_state.position_world_m[:, 0]
            y[rows] = old_state.position_world_m[:, 1]
            yaw[rows] = old_state.attitude_rpy_rad[:, 2]
            velocity[rows] = old_state.velocity_world_m_s[:, :2]
            self._stand_ins.place(leaving, x_m=x, y_m=y, yaw_rad=yaw, velocity_xy_m_s=velocity)
            self._ground_now_m = self._ground_m(self._stand_ins.x_m, self._stand_ins.y_m)
            fallen = np.zeros(n, dtype=np.bool_)
            fallen[rows] = old_state.health == Health.FAULT
            fallen &= leaving
            if fallen.any():
                self._lying |= fallen
                z, rpy = np.zeros(n), np.zeros((n, 3))
                z[rows] = old_state.position_world_m[:, 2]
                rpy[rows] = old_state.attitude_rpy_rad
                self._lying_z_m[fallen] = z[fallen]
                self._lying_rpy_rad[fallen] = rpy[fallen]
                self._stand_ins.speed_m_s[fallen] = 0.0
            # Its joints stay where its articulated model left them (a crank keeps its angle).
            joints_now = np.zeros(self.spec.n_joints)
            joints_now[self._inner_joints] = old_state.joint_position
            left = leaving[self.spec.joint_robot_index]
            self._stand_in_joint_position[left] = joints_now[left]
            self._retire(old)
        self.switches += int(np.count_nonzero(chosen != self._articulated))
        self._articulated = chosen.copy()
        self._inner, self._inner_state = None, None
        robots = np.flatnonzero(chosen).astype(np.intp)
        self._inner_robots = robots
        self._inner_joints = (
            np.concatenate([self._joints_of[robot] for robot in robots])
            if robots.size
            else np.zeros(0, dtype=np.intp)
        )
        if robots.size:
            self._inner = self._compile(robots, carried)
            self._inner_state = self._inner.read()
        self.build_wall_s += time.perf_counter() - started

    def _compile(self, robots: IntArray, carried: dict[int, RobotPhysicsState]) -> ArticulatedPlant:
        """A configured (and, if this plant is, active) model of ``robots``.

        Started from their stand-ins, with the ``carried`` robots' states put back.
        """
        stand = self._stand_ins
        position = np.zeros((robots.size, 3))
        position[:, 0] = stand.x_m[robots]
        position[:, 1] = stand.y_m[robots]
        setup = PlantSetup(
            initial_position_world_m=position,
            initial_yaw_rad=stand.heading_rad[robots].copy(),
            seed=self._setup.seed + self.builds,
            physics_step_s=self._setup.physics_step_s,
            options=self._inner_options,
            terrain=self._setup.terrain,
        )
        inner = ArticulatedPlant(
            split_spec(self.spec, robots),
            setup,
            initial_velocity_world_m_s=stand.velocity_xy_m_s()[robots],
        )
        inner.configure()
        self.builds += 1
        self._inner_start_s = self._time_s
        reason = self.emergency_stop_reason
        if reason is not None:
            inner.emergency_stop(reason)
        elif self.lifecycle_state is LifecycleState.ACTIVE:
            inner.activate()
        row_of = {int(robot): row for row, robot in enumerate(robots)}
        if carried:
            inner.set_robot_physics_state(
                {row_of[robot]: state for robot, state in carried.items()}
            )
        reasons = self._reasons_tuple
        for robot in robots:
            if self._health[robot] == Health.FAULT:
                inner.inject_fault(row_of[int(robot)], reasons[robot])
        return inner

    def _retire(self, inner: ArticulatedPlant) -> None:
        """Keep a model's counters and release it."""
        self._retired_physics_wall_s += inner.physics_wall_s
        self._retired_contact_events += inner.contact_events
        inner.shutdown()

    # ---- faults, contacts, ground ------------------------------------------------------------

    def _take_inner_faults(self) -> None:
        """Faults the articulated model found (falls, unstable physics) become the robots'."""
        state = self._inner_state
        assert state is not None
        for row in np.flatnonzero(state.health == Health.FAULT):
            robot = int(self._inner_robots[row])
            if self._health[robot] != Health.FAULT:
                when = float(state.last_good_time_s[row]) + self._inner_start_s
                self._set_fault(robot, state.health_reason[row], when)

    def _fault_time_now_s(self) -> float:
        return self._time_s

    def _on_health_changed(self, robot_index: int) -> None:
        if self._articulated[robot_index] and self._inner is not None:
            row = int(np.searchsorted(self._inner_robots, robot_index))
            if self._health[robot_index] == Health.FAULT:
                self._inner.inject_fault(row, self._reasons_tuple[robot_index])
            else:
                self._inner.clear_fault(row)
        else:
            self._stand_ins.stop(np.array([robot_index], dtype=np.intp))
            if self._health[robot_index] != Health.FAULT:
                self._lying[robot_index] = False  # re-armed: a stand-in has no balance to lose

    def _fire_due_faults(self) -> None:
        faults = self._scheduled_faults
        while (
            self._next_fault < len(faults)
            and faults[self._next_fault].at_s <= self._time_s + _STEP_TOLERANCE
        ):
            fault = faults[self._next_fault]
            self._set_fault(fault.robot_index, fault.reason, self._time_s)
            self._next_fault += 1

    def _update_contacts(self) -> None:
        """Take the contacts after a change of positions.

        MuJoCo's between articulated robots, and footprint overlaps involving a stand-in
        (stand-ins have no collision response: they are counted, not pushed).
        """
        x, y = self._positions_xy()
        self._tracker.update(x, y)
        inner_pairs = self._inner_state.contact_pairs if self._inner_state is not None else None
        if not self._tracker.in_contact and (inner_pairs is None or not inner_pairs.size):
            self._footprint_keys = self._footprint_keys[:0]
            self._contact_pairs = _NO_PAIRS
            return
        n = self.spec.n_robots
        overlaps = self._tracker.pairs
        if overlaps.size:
            either = ~self._articulated[overlaps[:, 0]] | ~self._articulated[overlaps[:, 1]]
            overlaps = overlaps[either]
        keys = overlaps[:, 0].astype(np.int64) * n + overlaps[:, 1]
        self._footprint_events += int(np.count_nonzero(~np.isin(keys, self._footprint_keys)))
        self._footprint_keys = keys
        pairs = [overlaps]
        if self._inner_state is not None and self._inner_state.contact_pairs.size:
            pairs.append(self._inner_robots[self._inner_state.contact_pairs])
        merged = np.concatenate(pairs).astype(np.intp)
        if merged.size:
            merged = np.unique(np.sort(merged, axis=1), axis=0)
        self._contact_pairs = merged.reshape(-1, 2)

    def _slope_sin(self) -> FloatArray | None:
        """Sine of the ground's grade along each stand-in's heading; None on level ground."""
        if self._grid is None:
            return None
        stand = self._stand_ins
        dh_dx, dh_dy = self._grid.slope_at(stand.x_m, stand.y_m)
        grade = dh_dx * np.cos(stand.heading_rad) + dh_dy * np.sin(stand.heading_rad)
        sine: FloatArray = grade / np.sqrt(1.0 + grade * grade)
        return sine

    def _ground_m(self, x_m: FloatArray, y_m: FloatArray) -> FloatArray:
        """The ground's height under each point (m)."""
        if self._grid is None:
            return np.full(x_m.shape, self._level_m)
        heights: FloatArray = self._grid.height_at(x_m, y_m)
        return heights
