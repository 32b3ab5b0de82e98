r"""Articulated rigid-body plant on MuJoCo: hoppers, bicyclists and wheeled robots in one model.

Backend ``"mujoco"`` of :func:`herdsman.controller.hal.create_plant`. The whole group is ONE MuJoCo
model, generated at ``configure`` from the spec: every robot's character
(:mod:`herdsman.sim_backend.characters`, chosen by ``robot.model``) writes an MJCF fragment, and
:func:`herdsman.sim_backend.articulated_mjcf.group_mjcf` splices them with a ground plane into one
document. No model is written by hand for any group size.

Physics
-------

* Fixed step ``dt``: ``setup.physics_step_s`` when it is at most :data:`MAX_PHYSICS_STEP_S`
  (2 ms); a longer step (the 5 ms default of team files written for the reduced-order
  plant) is split into equal steps of at most :data:`DEFAULT_PHYSICS_STEP_S` (1 ms), the
  step at which the characters' contacts and servos are known to be stable.
* Integrator ``implicitfast``, elliptic friction cones, PGS solver, constraint islands
  (robots that do not touch are solved independently). A model with equality constraints
  (the bicycles' closed leg loops) uses Newton instead, without islands and without warm
  start (faster for it, see ``_on_configure``). MuJoCo's auto-reset on a bad state
  is disabled: this plant isolates the robot instead of resetting the whole group.
* A group whose characters all declare ``explicit_damping = True`` (the hopper and the
  bicycle: no velocity-dependent actuator force, only light joint dampers) is integrated with
  semi-implicit ``Euler`` and explicit joint damping instead, if the compiled model
  confirms it (:func:`explicit_damping_is_accurate`). For such a model the two integrators
  differ only in the damping force, taken at the start of the step instead of its end: a
  relative difference of order h·b/m (0.02 for the hopper's leg) in a small force. It
  saves the factorisation of M + h·D in every step, a noticeable share of the physics
  time of a large group.
* The ground is the plane z = 0, or for a course with elevation (``PlantSetup.terrain``)
  a height field built from the course's profile, over a level floor
  (:mod:`herdsman.sim_backend.terrain`: the road level across and following the profile
  along it, a 2 m grid). Every robot starts on the highest ground under its footprint
  (:func:`~herdsman.sim_backend.terrain.start_heights_m`). The field's geoms carry the
  ground's contype/conaffinity bits, so feet, wheels and fallen bodies touch it as they
  touch the plane; a flat course builds exactly the model it built without terrain.
* ``advance(until_s)`` runs whole physics steps, in as few ``mujoco.mj_step(model, data,
  nstep=k)`` calls as possible (split only where a scheduled fault is due). Plant time is
  set to ``until_s`` exactly; physics time is the last whole step at or before it (the
  step count is an integer, so neither drifts), so the state may be up to one step older
  than ``time_s`` when ``until_s`` is not a whole number of steps away.

Commands (``write``)
--------------------

* EFFORT: the joint's effort actuator ``{prefix}{joint}`` gets the effort as ``ctrl``.
* VELOCITY (joints with a velocity servo, the wheels of a differential drive): the servo
  ``{prefix}{joint}__velocity`` gets the goal speed; its activation follows the goal
  through the motor's first-order lag and its torque is clipped to the effort limit.
* DISABLED, a faulted robot, ``deactivate``: effort actuators get 0 (torque off). A joint
  with a velocity servo is braked by it toward 0 through the same lag, as a drive that
  holds zero speed when its goal stream stops (the reduced-order plant's wheels also stop
  through the motor lag). Joints that accept no command (a bicycle's crank) have no
  actuator and are always free.

State (``read``)
----------------

* ``position_world_m``, ``attitude_rpy_rad``: pose of each robot's root body
  ``{prefix}root`` (its free joint), roll-pitch-yaw Z-Y-X, yaw in (−π, π].
* ``velocity_world_m_s``: the root's linear velocity in the world frame;
  ``angular_velocity_world_rad_s``: its angular velocity, rotated into the world frame.
* ``joint_position`` / ``joint_velocity``: the MuJoCo joints ``{prefix}{joint}`` in spec
  order; ``joint_effort``: the actuator force on that joint (``qfrc_actuator``), 0 for a
  joint without actuator.
* ``contact_pairs``: pairs of robots with a MuJoCo contact between their geoms in the last
  physics step (real collisions: the robots push each other).
* ``health``: OK, or FAULT with a reason: a scheduled or injected fault, a fall (the root's
  up axis tilted more than ``fall_tilt_rad`` from the vertical: ``"fell over (roll 1.23
  rad)"``), or an unstable simulation (below).

An unstable simulation never propagates
---------------------------------------

After every ``mj_step`` call the plant checks that every robot's positions, velocities and
actuator states are finite and its velocities below :data:`RUNAWAY_SPEED` (m/s or rad/s).
If not, it restores the state from before the call and replays it one step at a time; a
robot that goes bad in a step is put back where it was before that step, at rest, with its
actuators off and its solver warm start cleared, and is faulted with the reason
``"physics unstable (non-finite or runaway state)"``. The other robots keep the result of
the step. A single robot cannot be reset in a shared model (``mj_resetData`` resets the
group), hence this repair.

Cost per tick
-------------

Reading the state, applying efforts, the stability and fall checks and the contact scan
are compiled passes over MuJoCo's arrays (:mod:`herdsman.sim_backend._articulated_kernels`,
numba), small beside the physics steps themselves. ``physics_wall_s`` counts the time
spent inside MuJoCo's step.

Around each ``mj_step`` call the guard makes two compiled calls: before it, one pass that
checks the state and copies it into a preallocated snapshot (two buffers, swapped after a
sound step, so no step allocates); after it, one pass that checks the state again and
looks for falls. Falls are still checked after every ``mj_step`` call, so a fallen robot
is faulted before the ``advance`` that saw it fall returns (within one control period of
the fall), and ``contact_pairs`` are those of the last physics step. The contact scan
first asks, without allocating, whether any contact is between two robots (usually only
the ground is touched). Fusing the check with the snapshot and with the fall test saves
the dispatch and the cold-cache cost of separate passes; the trajectories are the same to
the bit either way.

Options (``PlantSetup.options``: :class:`~herdsman.config.backends.MujocoOptions`)
------------------------------------------------------------------------------------

* ``fall_tilt_rad`` (default 1.0): tilt of a root body beyond which its robot has fallen.
* ``initial_position_noise_m``, ``initial_yaw_noise_rad`` (default 0): standard deviation
  of a seeded Gaussian perturbation of each start pose (horizontal position, heading).
* ``disturbance_force_std_n`` (default 0): each ``advance`` applies to every root body a
  seeded Gaussian horizontal force of this standard deviation (N, per axis), held for the
  call: gusts and ground unevenness, for robustness runs.
* ``solver_iterations`` (default 20): most constraint-solver iterations per step.

Unknown keys raise :class:`~herdsman.controller.hal.SpecError`. The setup's scheduled faults
(``PlantSetup.scheduled_faults``) each fire at the first physics step at or after their
time, as the reduced-order plant's do.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import ClassVar, Final

import mujoco
import numpy as np

from herdsman.config.backends import BackendOptions, MujocoOptions
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import LifecycleState, PlantSetup
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.sim_backend import _articulated_kernels as kernels
from herdsman.sim_backend.articulated_mjcf import PhysicsOptions, group_mjcf
from herdsman.sim_backend.articulated_model import (
    _STEP_TOLERANCE,
    ModelLayout,
    Snapshot,
    explicit_damping_is_accurate,
    physics_step_for,
    rpy_from_quaternion,
)
from herdsman.sim_backend.articulated_transfer import (
    RobotPhysicsState,
    read_robot_state,
    write_robot_state,
)
from herdsman.sim_backend.characters.base import Character, load_character
from herdsman.sim_backend.faults import (
    FaultingPlant,
    checked_robot_index,
    resolve_scheduled_faults,
)
from herdsman.sim_backend.terrain import height_grid, load_heights, start_heights_m

__all__ = ["RUNAWAY_SPEED", "UNSTABLE_REASON", "ArticulatedPlant"]

RUNAWAY_SPEED: Final = 1.0e3
"""A joint or body faster than this (m/s or rad/s) is a simulation that has blown up."""
UNSTABLE_REASON: Final = "physics unstable (non-finite or runaway state)"

_NO_ROBOTS: Final = np.zeros(0, dtype=np.intp)
_NO_PAIRS: Final = np.zeros((0, 2), dtype=np.intp)
_NO_KEYS: Final = np.zeros(0, dtype=np.int64)
_EFFORT: Final = int(CommandMode.EFFORT)
# What the stability guard's check after a step found (kernels.sound_and_falls).
_CHECKED_UNSOUND: Final = 0
_CHECKED_OK: Final = 1
_CHECKED_FELL: Final = 2


class ArticulatedPlant(FaultingPlant):
    """A group of articulated characters simulated in one MuJoCo model.

    Backend ``"mujoco"`` of :func:`herdsman.controller.hal.create_plant`; the module docstring gives
    the physics, the meaning of commands and state, the stability guard and the options.
    ``configure`` builds the model (so it may take a moment for a large group) and puts
    every robot at its start pose at time 0.

    Args:
        spec: Robots and joints; every robot's model needs a character in
            :data:`herdsman.sim_backend.characters.base.CHARACTERS` whose joints are the robot's
            spec joints, in order.
        setup: Start poses (ground points), seed, physics step and options.
        initial_velocity_world_m_s: (N, 2) horizontal world velocity each robot starts
            with, upright and going straight (each character's ``velocity_world_m_s``:
            a hopper drops toward its landing point at it, a bicycle rolls at its
            component along the heading); None: each character's own start.

    Raises:
        SpecError: a robot without a character or with other joints than its character's,
            an invalid option, start velocities that are not a finite (N, 2) array, or
            (from ``configure``) a model MuJoCo refuses.

    Attributes:
        contact_events: Number of times a pair of robots came into contact.
        physics_step_s: The fixed physics step in use (s).
        physics_wall_s: Wall-clock time spent inside MuJoCo's step so far (s), to tell the
            physics' share of a run from the controllers'.

    Example:
        >>> from herdsman.controller.hal import create_plant
        >>> with create_plant("mujoco", spec, setup) as plant:  # doctest: +SKIP
        ...     plant.configure(); plant.activate()
        ...     plant.write(commands); plant.advance(0.002); state = plant.read()
    """

    options_model: ClassVar[type[BackendOptions]] = MujocoOptions
    """The model of this backend's options."""

    def __init__(
        self,
        spec: PlantSpec,
        setup: PlantSetup,
        *,
        initial_velocity_world_m_s: FloatArray | None = None,
    ) -> None:
        super().__init__(spec)
        setup.check(spec)
        self._setup = setup
        self._initial_velocity = self._checked_velocities(spec, initial_velocity_world_m_s)
        self._options = setup.options_as(MujocoOptions)
        self._scheduled_faults = resolve_scheduled_faults(spec, setup.scheduled_faults)
        self.physics_step_s = physics_step_for(setup.physics_step_s)
        self._characters: dict[str, Character] = {}
        for robot in spec.robots:
            if robot.model not in self._characters:
                self._characters[robot.model] = load_character(robot.model)
        for index, robot in enumerate(spec.robots):
            names = tuple(joint.name for joint in spec.joints if joint.robot_index == index)
            wanted = self._characters[robot.model].joint_names
            if names != wanted:
                raise SpecError(
                    f"robot {robot.name!r}: joints {names} do not match model {robot.model!r}, "
                    f"which needs {wanted}; build the spec with robot_models.build_spec"
                )
        self._prefixes = tuple(f"r{index}/" for index in range(spec.n_robots))
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._layout: ModelLayout | None = None
        n = spec.n_robots
        self._time_s = 0.0
        self._steps = 0
        self._next_fault = 0
        self._fault_steps = np.zeros(0, dtype=np.int64)
        self._contact_pairs = _NO_PAIRS
        self._contact_keys = np.zeros(0, dtype=np.int64)
        self.contact_events = 0
        self.unstable_repairs = 0
        self.physics_wall_s = 0.0
        self._rng = np.random.default_rng(setup.seed)
        self._last_good: Snapshot | None = None
        # The buffer the next "before" snapshot is copied into (never ``_last_good``
        # itself): the two are swapped after a sound step, so no step allocates.
        self._spare: Snapshot | None = None
        self._fallen: BoolArray = np.zeros(n, dtype=np.bool_)
        self._cos_fall_tilt = math.cos(self._options.fall_tilt_rad)

    # ---- access for inspection ----------------------------------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (after ``configure``), for viewers and tests."""
        self._require("model", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        assert self._model is not None
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (after ``configure``). Writing to it bypasses the safety filter."""
        self._require("data", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        assert self._data is not None
        return self._data

    def robot_prefix(self, robot_index: int) -> str:
        """Prefix of every MuJoCo name of robot ``robot_index`` (e.g. ``"r3/"``)."""
        return self._prefixes[checked_robot_index(self.spec, robot_index)]

    # ---- lifecycle hooks ------------------------------------------------------------------

    def _on_configure(self) -> None:
        spec, setup, options = self.spec, self._setup, self._options
        n = spec.n_robots
        self._rng = np.random.default_rng(setup.seed)
        position = setup.initial_position_world_m.astype(np.float64, copy=True)
        yaw = setup.initial_yaw_rad.astype(np.float64, copy=True)
        if options.initial_position_noise_m > 0.0:
            position[:, :2] += self._rng.normal(0.0, options.initial_position_noise_m, (n, 2))
        if options.initial_yaw_noise_rad > 0.0:
            yaw += self._rng.normal(0.0, options.initial_yaw_noise_rad, n)
        # Every robot stands on the ground below its start point: the level plane, or the
        # highest point of the terrain under its footprint.
        grid = height_grid(setup.terrain)
        level_m = 0.0
        if grid is not None:
            position[:, 2] = start_heights_m(grid, position[:, :2], spec.radius_m)
        else:
            if setup.terrain is not None and setup.terrain.level_height_m is not None:
                level_m = setup.terrain.level_height_m
            position[:, 2] = level_m
        robot_rngs = self._rng.spawn(n)
        fragments = [
            self._characters[robot.model].fragment(
                robot,
                prefix=self._prefixes[index],
                position_world_m=position[index],
                yaw_rad=float(yaw[index]),
                rng=robot_rngs[index],
                velocity_world_m_s=(
                    None if self._initial_velocity is None else self._initial_velocity[index]
                ),
            )
            for index, robot in enumerate(spec.robots)
        ]
        explicit = all(
            getattr(character, "explicit_damping", False) for character in self._characters.values()
        )
        xml = group_mjcf(
            fragments,
            PhysicsOptions(
                timestep_s=self.physics_step_s,
                solver_iterations=options.solver_iterations,
                explicit_damping=explicit,
            ),
            terrain=grid,
            level_m=level_m,
        )
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as err:
            raise SpecError(f"MuJoCo refused the group's model: {err}") from err
        if grid is not None:
            load_heights(model, grid)
        if explicit and not explicit_damping_is_accurate(model):
            # A character's claim the model does not bear out: integrate implicitly.
            model.opt.integrator = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
            model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        if model.neq:
            # Closed kinematic loops (a rider's feet pinned to the pedals) never let PGS
            # converge: it spends its whole iteration budget every step. Newton converges
            # in one iteration there, so it is much faster for such a group.
            model.opt.solver = int(mujoco.mjtSolver.mjSOL_NEWTON)
            # For such small systems (the peloton: 6 islands of 15 dofs) Newton is cheaper
            # on the whole sparse system than island by island, and cheaper from a cold
            # start than from the warm start it would first evaluate. Island discovery
            # changes no result here (beyond rounding); without the warm start Newton
            # converges to the same tolerance in one more iteration.
            model.opt.disableflags |= int(
                mujoco.mjtDisableBit.mjDSBL_ISLAND | mujoco.mjtDisableBit.mjDSBL_WARMSTART
            )
        # Repair one robot instead of MuJoCo resetting the whole group on a bad state.
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        data = mujoco.MjData(model)
        for fragment in fragments:
            for name, speed in fragment.initial_qvel.items():
                data.qvel[self._dof_of(model, name)] = speed
        self._model, self._data = model, data
        self._layout = ModelLayout(spec, model, self._prefixes)
        self._time_s = 0.0
        self._steps = 0
        tolerance = _STEP_TOLERANCE * self.physics_step_s
        self._fault_steps = np.array(
            [
                max(0, math.ceil((fault.at_s - tolerance) / self.physics_step_s))
                for fault in self._scheduled_faults
            ],
            dtype=np.int64,
        )
        self._disable_all()
        mujoco.mj_forward(model, data)
        self._last_good = self._snapshot()
        self._spare = self._snapshot()
        self._update_contacts()
        self._fire_due_faults()
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Load every compiled pass now, so that the first ticks of a run do not pay for it.

        Called with the argument types of the control ticks; compiles only the first time
        after an edit of :mod:`herdsman.sim_backend._articulated_kernels`.
        """
        _, data, layout = self._parts()
        n = self.spec.n_robots
        self._on_read()
        self._unstable_robots()
        spare = self._spare
        assert spare is not None  # its contents are overwritten before any use
        kernels.snapshot_if_sound(
            data.qpos,
            data.qvel,
            data.act,
            data.qacc_warmstart,
            RUNAWAY_SPEED,
            spare.qpos,
            spare.qvel,
            spare.act,
            spare.warmstart,
        )
        # Into a scratch mask: falls are checked after physics steps only.
        scratch = np.zeros(n, np.bool_)
        kernels.find_falls(data.qpos, layout.root_qpos, self._health, self._cos_fall_tilt, scratch)
        kernels.sound_and_falls(
            data.qpos,
            data.qvel,
            data.act,
            data.qacc_warmstart,
            RUNAWAY_SPEED,
            layout.root_qpos,
            self._health,
            self._cos_fall_tilt,
            scratch,
        )
        kernels.contact_keys(data.contact.geom[:0], layout.geom_robot, n)
        kernels.any_robot_pair(data.contact.geom[:0], layout.geom_robot)

    @staticmethod
    def _checked_velocities(spec: PlantSpec, velocity: FloatArray | None) -> FloatArray | None:
        """The start velocities as a finite (N, 2) array, or None."""
        if velocity is None:
            return None
        checked = np.array(velocity, dtype=np.float64)
        if checked.shape != (spec.n_robots, 2) or not np.isfinite(checked).all():
            raise SpecError(
                f"initial velocities must be a finite ({spec.n_robots}, 2) array, "
                f"got shape {checked.shape}"
            )
        return checked

    @staticmethod
    def _dof_of(model: mujoco.MjModel, name: str) -> int:
        joint_name, _, component = name.partition(":")
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name)
        if joint_id < 0 and component:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, joint_name)
            joint_id = int(model.body_jntadr[body]) if body >= 0 else -1
        if joint_id < 0:
            raise SpecError(f"initial_qvel names {name!r}, which is not a joint of the model")
        offset = int(component) if component else 0
        return int(model.jnt_dofadr[joint_id]) + offset

    def _on_activate(self) -> None:
        # Zero goals: reactivation never jumps to targets written before a deactivate.
        self._disable_all()

    def _on_deactivate(self) -> None:
        self._disable_all()

    def _on_shutdown(self) -> None:
        # MuJoCo's model and data hold memory only: drop them.
        self._model = None
        self._data = None
        self._layout = None
        self._last_good = None
        self._spare = None

    # ---- commands ---------------------------------------------------------------------------

    def _parts(self) -> tuple[mujoco.MjModel, mujoco.MjData, ModelLayout]:
        assert self._model is not None
        assert self._data is not None
        assert self._layout is not None
        return self._model, self._data, self._layout

    def _disable_all(self) -> None:
        n_joints = self.spec.n_joints
        self._apply(np.full(n_joints, CommandMode.DISABLED, dtype=np.int8), np.zeros(n_joints))

    def _apply(self, mode: Int8Array, value: FloatArray) -> None:
        model, data, layout = self._parts()
        kernels.apply_efforts(
            mode, value, layout.effort_joint, layout.effort_actuator, _EFFORT, data.ctrl
        )
        if layout.velocity_joint.size:
            servo_mode = mode[layout.velocity_joint]
            servo_on = servo_mode != CommandMode.EFFORT
            data.ctrl[layout.velocity_actuator] = np.where(
                servo_mode == CommandMode.VELOCITY, value[layout.velocity_joint], 0.0
            )
            gain = np.where(servo_on, layout.velocity_gain, 0.0)
            model.actuator_gainprm[layout.velocity_actuator, 0] = gain
            model.actuator_biasprm[layout.velocity_actuator, 2] = -gain
            # A servo that is off tracks the measured speed, so turning it on starts there.
            off = ~servo_on
            if off.any():
                data.act[layout.velocity_act[off]] = data.qvel[layout.velocity_dof[off]]

    def _on_write(self, commands: JointCommands) -> None:
        if self._n_faulted:
            # A robot may have faulted after the reading the safety filter used. Disable it
            # here too, in place: these arrays are the filter's output, which write()
            # returns, so the caller sees what was really sent.
            faulted = self._health[self.spec.joint_robot_index] == Health.FAULT
            commands.mode[faulted] = CommandMode.DISABLED
            commands.value[faulted] = 0.0
        self._apply(commands.mode, commands.value)

    def _disable_robots(self, robots: IntArray) -> None:
        """Torque off (and brakes on) for some robots, leaving the others' commands."""
        model, data, layout = self._parts()
        mine = np.isin(layout.actuator_robot, robots)
        effort = mine[layout.effort_actuator]
        data.ctrl[layout.effort_actuator[effort]] = 0.0
        if layout.velocity_actuator.size:
            servo = mine[layout.velocity_actuator]
            actuators = layout.velocity_actuator[servo]
            data.ctrl[actuators] = 0.0
            model.actuator_gainprm[actuators, 0] = layout.velocity_gain[servo]
            model.actuator_biasprm[actuators, 2] = -layout.velocity_gain[servo]

    # ---- state ------------------------------------------------------------------------------

    def _on_read(self) -> PlantState:
        _, data, layout = self._parts()
        n, j = self.spec.n_robots, self.spec.n_joints
        # Two allocations and one compiled pass; every field is a C-contiguous block.
        root = np.empty((4, n, 3))
        joint = np.empty((3, j))
        kernels.read_state(
            data.qpos,
            data.qvel,
            data.qfrc_actuator,
            layout.root_qpos,
            layout.root_dof,
            layout.joint_qpos,
            layout.joint_dof,
            root,
            joint,
        )
        health = self._health.copy()
        if self._n_faulted:
            last_good = np.where(health == Health.OK, self._time_s, self._fault_time_s)
        else:
            last_good = np.full(n, self._time_s)
        return PlantState(
            time_s=float(self._time_s),
            position_world_m=root[0],
            attitude_rpy_rad=root[1],
            velocity_world_m_s=root[2],
            angular_velocity_world_rad_s=root[3],
            joint_position=joint[0],
            joint_velocity=joint[1],
            joint_effort=joint[2],
            health=health,
            health_reason=self._reasons_tuple,
            last_good_time_s=last_good,
            contact_pairs=self._contact_pairs.copy(),
        )

    def _update_contacts(self) -> None:
        _, data, layout = self._parts()
        n = self.spec.n_robots
        pairs, keys = _NO_PAIRS, _NO_KEYS
        if data.ncon:
            geom = data.contact.geom[: data.ncon]
            # Most steps have contacts with the ground only: answered without an array.
            if kernels.any_robot_pair(geom, layout.geom_robot):
                keys = kernels.contact_keys(geom, layout.geom_robot, n)
                pairs = np.stack(np.divmod(keys, n), axis=1).astype(np.intp)
        if keys.size:
            self.contact_events += int(np.setdiff1d(keys, self._contact_keys).size)
        self._contact_pairs, self._contact_keys = pairs, keys

    # ---- time -------------------------------------------------------------------------------

    def _on_advance(self, until_s: float) -> None:
        if until_s < self._time_s:
            raise SpecError(
                f"advance({until_s!r}) would go back in time: the plant is at {self._time_s!r} s"
            )
        _, data, layout = self._parts()
        exact = until_s / self.physics_step_s
        due = math.floor(exact + _STEP_TOLERANCE * max(1.0, exact))
        if due > self._steps and self._options.disturbance_force_std_n > 0.0:
            force = self._rng.normal(
                0.0, self._options.disturbance_force_std_n, (self.spec.n_robots, 2)
            )
            data.xfrc_applied[layout.root_body, :2] = force
        stepped = False
        while self._steps < due:
            self._fire_due_faults()
            chunk_end = due
            if self._next_fault < self._fault_steps.size:
                chunk_end = min(due, max(int(self._fault_steps[self._next_fault]), self._steps + 1))
            checked = self._step_guarded(chunk_end - self._steps)
            self._steps = chunk_end
            # The fall check after the step ran inside the guard's check unless it repaired.
            if checked == _CHECKED_UNSOUND:
                self._check_falls()
            elif checked == _CHECKED_FELL:
                self._fault_fallen()
            stepped = True
        self._time_s = float(until_s)
        self._fire_due_faults()
        if stepped:
            self._update_contacts()

    def _snapshot(self) -> Snapshot:
        _, data, _ = self._parts()
        return Snapshot(
            time=float(data.time),
            qpos=data.qpos.copy(),
            qvel=data.qvel.copy(),
            act=data.act.copy(),
            warmstart=data.qacc_warmstart.copy(),
        )

    def _restore(self, snapshot: Snapshot) -> None:
        _, data, _ = self._parts()
        data.time = snapshot.time
        data.qpos[:] = snapshot.qpos
        data.qvel[:] = snapshot.qvel
        data.act[:] = snapshot.act
        data.qacc_warmstart[:] = snapshot.warmstart

    def _unstable_robots(self) -> IntArray:
        """Robots whose state is non-finite or running away (usually none: fast path)."""
        _, data, layout = self._parts()
        qpos, qvel, act = data.qpos, data.qvel, data.act
        if kernels.state_is_sound(qpos, qvel, act, data.qacc_warmstart, RUNAWAY_SPEED):
            return _NO_ROBOTS
        with np.errstate(invalid="ignore"):
            bad_dof = ~(np.abs(qvel) < RUNAWAY_SPEED) | ~np.isfinite(data.qacc_warmstart)
        robots = np.concatenate(
            (
                layout.qpos_robot[~np.isfinite(qpos)],
                layout.dof_robot[bad_dof],
                layout.act_robot[~np.isfinite(act)],
            )
        )
        return np.unique(robots[robots >= 0])

    def _step_guarded(self, n_steps: int) -> int:
        """``mj_step(nstep=n_steps)`` under the stability guard.

        Returns:
            :data:`_CHECKED_OK` or :data:`_CHECKED_FELL`: the step was sound and the robots
            that fell in it are marked in ``_fallen`` (not yet faulted);
            :data:`_CHECKED_UNSOUND`: it was repaired, falls are not yet looked for.
        """
        model, data, layout = self._parts()
        before = self._spare
        assert before is not None
        # Fast path: the check and the copy of the state from before the step in one pass.
        if not kernels.snapshot_if_sound(
            data.qpos,
            data.qvel,
            data.act,
            data.qacc_warmstart,
            RUNAWAY_SPEED,
            before.qpos,
            before.qvel,
            before.act,
            before.warmstart,
        ):
            bad = self._unstable_robots()
            if bad.size:
                # Someone wrote a bad state between advances: repair from the last good one.
                assert self._last_good is not None
                self._quarantine(bad, self._last_good)
            before = self._snapshot()
        before.time = float(data.time)
        start_s = time.perf_counter()
        mujoco.mj_step(model, data, nstep=n_steps)
        self.physics_wall_s += time.perf_counter() - start_s
        checked = int(
            kernels.sound_and_falls(
                data.qpos,
                data.qvel,
                data.act,
                data.qacc_warmstart,
                RUNAWAY_SPEED,
                layout.root_qpos,
                self._health,
                self._cos_fall_tilt,
                self._fallen,
            )
        )
        if checked != _CHECKED_UNSOUND:
            self._spare, self._last_good = self._last_good, before
            return checked
        # Undo the call and replay it step by step, to find and isolate the robots that
        # went bad before they contaminate the others through contacts or the solver.
        self._restore(before)
        for _ in range(n_steps):
            step_start = self._snapshot()
            mujoco.mj_step(model, data)
            bad = self._unstable_robots()
            if bad.size:
                self._quarantine(bad, step_start)
        self._last_good = self._snapshot()
        return _CHECKED_UNSOUND

    def _quarantine(self, robots: IntArray, good: Snapshot) -> None:
        """Put ``robots`` back at their pose in ``good``, at rest, actuators off; fault them."""
        _, data, layout = self._parts()
        qpos_mask = np.isin(layout.qpos_robot, robots)
        dof_mask = np.isin(layout.dof_robot, robots)
        act_mask = np.isin(layout.act_robot, robots)
        restored = good.qpos[qpos_mask]
        if not np.isfinite(restored).all():
            assert self._last_good is not None
            restored = self._last_good.qpos[qpos_mask]
        data.qpos[qpos_mask] = restored
        data.qvel[dof_mask] = 0.0
        data.act[act_mask] = 0.0
        data.qacc_warmstart[dof_mask] = 0.0
        # Anything else non-finite (a solver warm start fed by the bad robot) restarts cold.
        data.qacc_warmstart[~np.isfinite(data.qacc_warmstart)] = 0.0
        self.unstable_repairs += int(robots.size)
        for robot in robots.tolist():
            self._set_fault(int(robot), UNSTABLE_REASON, self._fault_time_now_s())

    def _check_falls(self) -> None:
        _, data, layout = self._parts()
        fallen = self._fallen
        if kernels.find_falls(
            data.qpos, layout.root_qpos, self._health, self._cos_fall_tilt, fallen
        ):
            self._fault_fallen()

    def _fault_fallen(self) -> None:
        """Fault the robots marked in ``_fallen``, each with its tilt as the reason."""
        _, data, layout = self._parts()
        robots = np.flatnonzero(self._fallen)
        quat = data.qpos[layout.root_qpos[robots, None] + np.arange(3, 7)]
        rpy = rpy_from_quaternion(quat)
        for robot, (roll, pitch, _) in zip(robots.tolist(), rpy.tolist(), strict=True):
            axis, angle = ("roll", roll) if abs(roll) >= abs(pitch) else ("pitch", pitch)
            self._set_fault(robot, f"fell over ({axis} {angle:.2f} rad)", self._fault_time_now_s())

    # ---- health -----------------------------------------------------------------------------

    def _fault_time_now_s(self) -> float:
        # Inside advance() the physics step is ahead of the plant time; between calls the
        # plant time is (it may be up to one step past the last physics step).
        return max(self._time_s, self._steps * self.physics_step_s)

    def _on_health_changed(self, robot_index: int) -> None:
        # Actuators off (wheels braked) for a faulted robot, and until the next write for
        # a re-armed one.
        self._disable_robots(np.array([robot_index], dtype=np.intp))

    def _fire_due_faults(self) -> None:
        faults = self._scheduled_faults
        while self._next_fault < len(faults) and self._fault_steps[self._next_fault] <= self._steps:
            fault = faults[self._next_fault]
            self._set_fault(fault.robot_index, fault.reason, self._fault_time_now_s())
            self._next_fault += 1

    def apply_impulse(self, robot_index: int, impulse_world_n_s: FloatArray) -> None:
        """Push a robot: an impulse through its centre of mass, applied now.

        Every body of the robot gains the velocity ``impulse / m`` (m its total mass), which
        is the exact response of a free articulated body to an impulse through its centre
        of mass: its joints' relative motion is unchanged. For recovery tests and demos (a
        sheepdog's nudge).

        Args:
            robot_index: Index of the robot.
            impulse_world_n_s: (3,) impulse in the world frame (N·s).

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot, or an impulse that is not three finite numbers.
        """
        self._require("apply_impulse()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = checked_robot_index(self.spec, robot_index)
        impulse = np.asarray(impulse_world_n_s, dtype=np.float64)
        if impulse.shape != (3,) or not np.isfinite(impulse).all():
            raise SpecError(f"an impulse is three finite numbers (N·s), got {impulse_world_n_s}")
        _, data, layout = self._parts()
        dof = int(layout.root_dof[index])
        data.qvel[dof : dof + 3] += impulse / layout.root_mass_kg[index]

    def robot_physics_state(self, robot_index: int) -> RobotPhysicsState:
        """A copy of one robot's MuJoCo state, to carry it into another model of the group.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot.
        """
        self._require("robot_physics_state()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        model, data, _ = self._parts()
        return read_robot_state(model, data, self.robot_prefix(robot_index))

    def set_robot_physics_state(self, states: Mapping[int, RobotPhysicsState]) -> None:
        """Put robots' states (from :meth:`robot_physics_state` of another model) into theirs.

        The robots continue from exactly those states; the stability guard's last good
        state and the contacts are taken afresh from the result.

        Args:
            states: Robot index → its state.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot, or a state of another kind of robot.
        """
        self._require("set_robot_physics_state()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        model, data, _ = self._parts()
        for robot_index, state in states.items():
            write_robot_state(model, data, self.robot_prefix(robot_index), state)
        mujoco.mj_forward(model, data)
        self._last_good = self._snapshot()
        self._update_contacts()
