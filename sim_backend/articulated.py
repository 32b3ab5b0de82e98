r"""Articulated rigid-body plant on MuJoCo: hoppers, bicyclists and wheeled robots in one model.

Backend ``"mujoco"`` of :func:`herdsman.controller.hal.create_plant`. The group's MuJoCo model is
generated at ``configure`` from the spec: every robot's character
(:mod:`herdsman.sim_backend.characters`, chosen by ``robot.model``) writes an MJCF fragment, and
:func:`herdsman.sim_backend.articulated_mjcf.group_mjcf` splices them with a ground plane into one
document. No model is written by hand for any group size.

A large group is simulated in several models stepped side by side, one per core (below,
"Models side by side"); a small one, or any group with ``parallel_models = 1``, in one.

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
  nstep=k)`` calls per model as possible (split only where a scheduled fault is due). Plant time is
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
group), hence this repair. Each model of a group split into several has its own guard
(:class:`~herdsman.sim_backend.articulated_section.ModelSection`).

Models side by side
-------------------

One MuJoCo model steps on one core. A group whose physics is large enough
(:data:`AUTO_SPLIT_MIN_WEIGHT`: about 20 hoppers or 4 bicyclists) is split, with the
default ``parallel_models = "auto"``, into two models (``parallel_models = k``: into k,
``1``: never), stepped at once on worker threads (MuJoCo's step runs without Python's
global interpreter lock; :mod:`herdsman.sim_backend.articulated_threads`). While the
machine's other core is busy with other work, stepping the models in turn on one thread
is faster, and the plant does that instead (it times both ways as it goes); the results
are the same either way.

* **Who shares a model.** Robots of different models share no contact solver and cannot
  touch, so the group is cut only between robots that are apart: robots whose boxes
  (their colliding geoms' bounding spheres, grown by :data:`PARTITION_MARGIN_M`) overlap,
  and transitively those near them, always share a model; those clusters are ordered along
  the group's long axis and cut into runs of about equal physics work
  (:func:`~herdsman.sim_backend.articulated_section.partition_robots`).
* **Keeping apart.** Before every ``advance`` the plant checks whether two robots of
  different models may touch before it ends: their boxes, each grown by
  :data:`SAFETY_MARGIN_M` plus the distance its fastest part (the root's speed plus its
  rotation rate times its reach) covers in the advance, overlap. If so, the group is cut
  anew and each model whose robots changed is compiled again, every robot carrying its
  whole MuJoCo state across (:mod:`herdsman.sim_backend.articulated_transfer`: joints,
  actuator states and controls, the solver's warm start), with its servos' gains and
  held forces. Every :data:`BALANCE_PERIOD_S` of plant time the plant also cuts the
  group anew if that makes the heaviest model at least :data:`BALANCE_GAIN` lighter (a
  group that starts as one cluster splits once it spreads). All of this depends on the
  state only: a seed gives the same run, on any number of cores (with one core the models
  are stepped one after another).
* **The same physics?** Not to the bit. A robot in a model of its own solves the same
  constraints as in the model of the whole group, but MuJoCo's solvers do not treat a
  model's parts wholly apart: PGS on constraint islands (hoppers, wheeled robots) gives
  results that differ in the last bits depending on the model around them, and where it
  stops before converging (the wheels' frictional contacts) a model of one island takes
  another path through it; Newton without islands (any group with closed loops: the
  bicyclists) solves a model's constraints as one system with one convergence test. So
  a split group's trajectories differ from those of one model at rounding level at first,
  then as a chaotic system's do (``benchmarks/characters.py`` prints the drift of the
  group figures; in 10 s the 105 hoppers end some millimetres from where they do in one
  model). A group in one cluster is one model, the model of ``parallel_models = 1``, and
  runs as it does to the bit.
* ``model``, ``data`` are those of a group in one model (a split group raises
  :class:`~herdsman.controller.hal.SpecError`; :attr:`ArticulatedPlant.sections` gives
  every model); names (``robot_prefix``), ``robot_physics_state``,
  ``set_robot_physics_state``, ``apply_impulse`` and faults work the same either way.

Cost per tick
-------------

Reading the state, applying efforts, the stability and fall checks and the contact scan
are compiled passes over MuJoCo's arrays (:mod:`herdsman.sim_backend._articulated_kernels`,
numba), small beside the physics steps themselves. ``physics_wall_s`` counts the time
spent inside MuJoCo's step (for a split group, the wall time from the start to the end of
the models' steps side by side, their guards' passes included).

A split group does more of its per-tick work beside the physics: each model's thread
reads its robots' state into the next ``read``'s arrays, scans its contacts and measures
its robots' bounds for the next check, right after its last step of an ``advance``.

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
* ``parallel_models`` (default ``"auto"``): how many models the group is split into
  (above, "Models side by side"); ``1`` keeps every robot in one model.

Unknown keys raise :class:`~herdsman.controller.hal.SpecError`. The setup's scheduled faults
(``PlantSetup.scheduled_faults``) each fire at the first physics step at or after their
time, as the reduced-order plant's do.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from typing import ClassVar, Final, NamedTuple

import mujoco
import numpy as np

from herdsman.config.backends import BackendOptions, MujocoOptions
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import LifecycleState, PlantSetup
from herdsman.controller.hal.types import (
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
    checked_start_velocities,
    dof_of,
    explicit_damping_is_accurate,
    physics_step_for,
)
from herdsman.sim_backend.articulated_section import (
    BOUNDS_COLUMNS,
    RUNAWAY_SPEED,
    ModelSection,
    heaviest_part,
    partition_robots,
    robot_weights,
)
from herdsman.sim_backend.articulated_threads import SideBySideOrInTurn
from herdsman.sim_backend.articulated_transfer import RobotPhysicsState
from herdsman.sim_backend.characters.base import Character, CharacterFragment, load_character
from herdsman.sim_backend.faults import (
    FaultingPlant,
    checked_robot_index,
    resolve_scheduled_faults,
)
from herdsman.sim_backend.terrain import HeightGrid, height_grid, load_heights, start_heights_m

__all__ = [
    "AUTO_SPLIT_MIN_WEIGHT",
    "BALANCE_GAIN",
    "BALANCE_PERIOD_S",
    "PARTITION_MARGIN_M",
    "RUNAWAY_SPEED",
    "SAFETY_MARGIN_M",
    "UNSTABLE_REASON",
    "ArticulatedPlant",
    "SimulatedModel",
]

UNSTABLE_REASON: Final = "physics unstable (non-finite or runaway state)"
AUTO_SPLIT_MIN_WEIGHT: Final = 200.0
"""Least physics work (degrees of freedom plus 5 per equality-constraint row, summed over
the group: a hopper 10, a bicyclist 50) of a group that ``parallel_models = "auto"`` splits
into two models. Handing a model to the other core and back costs some 40–60 µs per
``advance`` (measured on a 2-core virtual machine); below this a split saves little more."""
SAFETY_MARGIN_M: Final = 0.1
"""Distance by which each robot's box is grown, besides its motion, when the plant checks
that robots of different models stay apart (room for the joints' own motion)."""
PARTITION_MARGIN_M: Final = 0.25
"""The same growth when the group is cut: wider than :data:`SAFETY_MARGIN_M`, so that a
cut is not undone by the next check."""
BALANCE_PERIOD_S: Final = 1.0
"""Plant time between two looks at whether cutting the group anew balances it better."""
BALANCE_GAIN: Final = 0.85
"""A new cut is made when its heaviest model has at most this share of the weight of the
heaviest model now."""

_NO_PAIRS: Final = np.zeros((0, 2), dtype=np.intp)
_NO_KEYS: Final = np.zeros(0, dtype=np.int64)


class SimulatedModel(NamedTuple):
    """One of the MuJoCo models a group is simulated in (:attr:`ArticulatedPlant.sections`).

    Attributes:
        robots: (R,) spec indices of the robots it holds, ascending.
        model: The compiled model.
        data: Its data. Writing to it bypasses the safety filter.
    """

    robots: IntArray
    model: mujoco.MjModel
    data: mujoco.MjData


def _advance_section(
    section: ModelSection,
    n_steps: int,
    health: Int8Array,
    cos_fall_tilt: float,
    finish: bool,
    root_out: FloatArray,
    joint_out: FloatArray,
    bounds_out: FloatArray,
) -> bool:
    """One model's part of an advance, on the thread that steps it; whether any fell."""
    fell = section.step(n_steps, health, cos_fall_tilt)
    if finish:
        section.finish_advance(root_out, joint_out, bounds_out)
    return fell


class ArticulatedPlant(FaultingPlant):
    """A group of articulated characters simulated on MuJoCo, in one model or side by side.

    Backend ``"mujoco"`` of :func:`herdsman.controller.hal.create_plant`; the module docstring gives
    the physics, the meaning of commands and state, the stability guard, how a large group
    is split into models stepped side by side, and the options. ``configure`` builds the
    models (so it may take a moment for a large group) and puts every robot at its start
    pose at time 0.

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
        unstable_repairs: How many times the stability guard isolated a robot.
        model_rebuilds: How many times a split group was cut anew (models compiled again).
        split_steps: How many times a split group's models were stepped (each ``advance``
            steps them once, or more where a scheduled fault falls inside it).
        split_steps_side_by_side: How many of those stepped them side by side (the others:
            in turn on one thread, see "Models side by side").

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
        self._initial_velocity = checked_start_velocities(spec, initial_velocity_world_m_s)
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
        n = spec.n_robots
        self._prefixes = tuple(f"r{index}/" for index in range(n))
        self._sections: list[ModelSection] = []
        self._section_of: IntArray = np.zeros(n, dtype=np.intp)
        self._section_count = 1
        self._fragments: list[CharacterFragment] = []
        self._physics_options: PhysicsOptions | None = None
        self._grid: HeightGrid | None = None
        self._level_m = 0.0
        # The solver options decided on the model of the whole group, given to every model.
        self._model_options: tuple[int, int, int, int] | None = None
        self._weights: FloatArray = np.ones(n)
        self._time_s = 0.0
        self._steps = 0
        self._next_fault = 0
        self._fault_steps = np.zeros(0, dtype=np.int64)
        self._contact_pairs = _NO_PAIRS
        self._contact_keys = np.zeros(0, dtype=np.int64)
        self._disturbance_n: FloatArray = np.zeros((n, 2))
        # A split group's threads read the next state and bounds after their last step;
        # anything that changes the MuJoCo state from outside drops them.
        self._prefetched: tuple[FloatArray, FloatArray] | None = None
        self._bounds: FloatArray = np.zeros((n, BOUNDS_COLUMNS))
        self._bounds_current = False
        self._next_balance_s = BALANCE_PERIOD_S
        self._threads = SideBySideOrInTurn()
        self.contact_events = 0
        self.unstable_repairs = 0
        self.model_rebuilds = 0
        self.split_steps = 0
        self.split_steps_side_by_side = 0
        self.physics_wall_s = 0.0
        self._rng = np.random.default_rng(setup.seed)
        self._cos_fall_tilt = math.cos(self._options.fall_tilt_rad)

    # ---- access for inspection ----------------------------------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (after ``configure``), for viewers and tests.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: the group is simulated in several models (see :attr:`sections`).
        """
        self._require("model", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        return self._only_section("model").model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (after ``configure``). Writing to it bypasses the safety filter.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: the group is simulated in several models (see :attr:`sections`).
        """
        self._require("data", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        return self._only_section("data").data

    @property
    def sections(self) -> tuple[SimulatedModel, ...]:
        """Every MuJoCo model the group is simulated in now, with its robots (one or more).

        A model and its robots change when a split group is cut anew (at an ``advance``).

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
        """
        self._require("sections", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        self._state_changed()  # the caller may write to the data
        return tuple(
            SimulatedModel(section.robots.copy(), section.model, section.data)
            for section in self._sections
        )

    def robot_prefix(self, robot_index: int) -> str:
        """Prefix of every MuJoCo name of robot ``robot_index`` (e.g. ``"r3/"``), in any model."""
        return self._prefixes[checked_robot_index(self.spec, robot_index)]

    def _only_section(self, what: str) -> ModelSection:
        if len(self._sections) != 1:
            raise SpecError(
                f"{what}: the group is simulated in {len(self._sections)} MuJoCo models side "
                "by side; see sections, or give the backend parallel_models = 1"
            )
        self._state_changed()
        return self._sections[0]

    def _state_changed(self) -> None:
        """The MuJoCo state may change from outside: the prefetched state and bounds go."""
        self._prefetched = None
        self._bounds_current = False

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
        self._fragments = [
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
        self._physics_options = PhysicsOptions(
            timestep_s=self.physics_step_s,
            solver_iterations=options.solver_iterations,
            explicit_damping=explicit,
        )
        self._grid, self._level_m = grid, level_m
        self._model_options = None
        everyone = np.arange(n, dtype=np.intp)
        model = self._compile(everyone)
        whole = ModelSection(spec, self._prefixes, everyone, model)
        for fragment in self._fragments:
            for name, speed in fragment.initial_qvel.items():
                whole.data.qvel[dof_of(model, name)] = speed
        self._sections = [whole]
        self._section_of = np.zeros(n, dtype=np.intp)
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
        self._disturbance_n = np.zeros((n, 2))
        self._state_changed()
        self._disable_all()
        mujoco.mj_forward(model, whole.data)
        whole.take_snapshots()
        self._weights = robot_weights(spec, whole.layout, model)
        self._section_count = self._models_wanted()
        self._next_balance_s = BALANCE_PERIOD_S
        if self._section_count > 1:
            whole.bounds_into(self._bounds)
            self._bounds_current = True
            parts = partition_robots(
                self._bounds,
                self._weights,
                self._section_count,
                horizon_s=0.0,
                margin_m=PARTITION_MARGIN_M,
            )
            if len(parts) > 1:
                self._rebuild(parts)
        self._update_contacts()
        self._fire_due_faults()
        self._warm_kernels()

    def _models_wanted(self) -> int:
        """How many models the group is to be split into (the option, resolved)."""
        wanted = self._options.parallel_models
        if wanted == "auto":
            return 2 if float(self._weights.sum()) >= AUTO_SPLIT_MIN_WEIGHT else 1
        return min(int(wanted), self.spec.n_robots)

    def _compile(self, robots: IntArray) -> mujoco.MjModel:
        """The model of some of the group's robots, with the group's solver options.

        The first model compiled after ``configure`` began (the whole group's) decides
        those options; every later one gets the same.
        """
        assert self._physics_options is not None
        xml = group_mjcf(
            [self._fragments[index] for index in robots.tolist()],
            self._physics_options,
            terrain=self._grid,
            level_m=self._level_m,
        )
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as err:
            raise SpecError(f"MuJoCo refused the group's model: {err}") from err
        if self._grid is not None:
            load_heights(model, self._grid)
        if self._model_options is None:
            self._model_options = self._solver_options(model)
        integrator, solver, disabled, enabled = self._model_options
        model.opt.integrator = integrator
        model.opt.solver = solver
        model.opt.disableflags = disabled
        model.opt.enableflags = enabled
        return model

    def _solver_options(self, model: mujoco.MjModel) -> tuple[int, int, int, int]:
        """Integrator, solver and flags for the group, decided on the whole group's model."""
        assert self._physics_options is not None
        if self._physics_options.explicit_damping and not explicit_damping_is_accurate(model):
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
        return (
            int(model.opt.integrator),
            int(model.opt.solver),
            int(model.opt.disableflags),
            int(model.opt.enableflags),
        )

    def _rebuild(self, parts: Sequence[IntArray]) -> None:
        """Simulate the group in one model per part, carrying every robot's state across.

        A model whose robots stay the same is kept as it is; every other is compiled for
        its part, and each of its robots continues from its state in the model it was in
        (joints, actuators, warm start, the servos' gains, the force held on it).
        """
        old = self._sections
        kept = {tuple(section.robots.tolist()): section for section in old}
        sections: list[ModelSection] = []
        for part in parts:
            same = kept.get(tuple(part.tolist()))
            if same is not None:
                sections.append(same)
                continue
            section = ModelSection(self.spec, self._prefixes, part, self._compile(part))
            sources = sorted({int(self._section_of[robot]) for robot in part.tolist()})
            gains: dict[int, tuple[float, float]] = {}
            for source in sources:
                gains.update(old[source].servo_gains())
            section.set_servo_gains(gains)
            section.data.time = old[sources[0]].data.time
            section.set_root_forces(self._disturbance_n)
            section.set_states(
                {
                    robot: old[int(self._section_of[robot])].state_of(robot)
                    for robot in part.tolist()
                }
            )
            sections.append(section)
        self._sections = sections
        for place, section in enumerate(sections):
            self._section_of[section.robots] = place
        self.model_rebuilds += 1
        self._state_changed()

    def _warm_kernels(self) -> None:
        """Load every compiled pass now, so that the first ticks of a run do not pay for it.

        Called with the argument types of the control ticks; compiles only the first time
        after an edit of :mod:`herdsman.sim_backend._articulated_kernels`.
        """
        n = self.spec.n_robots
        self._on_read()
        for section in self._sections:
            data, layout = section.data, section.layout
            section.unstable_robots()
            spare = section.snapshot()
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
            scratch = np.zeros(section.robots.size, np.bool_)
            health = self._health[section.robots]
            kernels.find_falls(data.qpos, layout.root_qpos, health, self._cos_fall_tilt, scratch)
            kernels.sound_and_falls(
                data.qpos,
                data.qvel,
                data.act,
                data.qacc_warmstart,
                RUNAWAY_SPEED,
                layout.root_qpos,
                health,
                self._cos_fall_tilt,
                scratch,
            )
            kernels.contact_keys(data.contact.geom[:0], layout.geom_robot, n)
            kernels.any_robot_pair(data.contact.geom[:0], layout.geom_robot)
            if self._section_count > 1:
                section.bounds_into(np.zeros((n, BOUNDS_COLUMNS)))
        if self._section_count > 1:
            kernels.any_near_across(self._bounds, self._section_of, 0.0, SAFETY_MARGIN_M)
            kernels.near_pairs(self._bounds[:0], 0.0, PARTITION_MARGIN_M)

    def _on_activate(self) -> None:
        # Zero goals: reactivation never jumps to targets written before a deactivate.
        self._disable_all()

    def _on_deactivate(self) -> None:
        self._disable_all()

    def _on_shutdown(self) -> None:
        # MuJoCo's models and data hold memory only: drop them.
        self._sections = []
        self._fragments = []
        self._prefetched = None

    # ---- commands ---------------------------------------------------------------------------

    def _disable_all(self) -> None:
        n_joints = self.spec.n_joints
        self._apply(np.full(n_joints, CommandMode.DISABLED, dtype=np.int8), np.zeros(n_joints))

    def _apply(self, mode: Int8Array, value: FloatArray) -> None:
        for section in self._sections:
            section.apply(mode, value)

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
        for place in np.unique(self._section_of[robots]).tolist():
            self._sections[place].disable(robots)

    # ---- state ------------------------------------------------------------------------------

    def _on_read(self) -> PlantState:
        n = self.spec.n_robots
        if self._prefetched is not None:
            # Read by the models' threads after their last step; handed out once.
            root, joint = self._prefetched
            self._prefetched = None
        else:
            # Two allocations and one compiled pass per model; every field is a
            # C-contiguous block.
            root = np.empty((4, n, 3))
            joint = np.empty((3, self.spec.n_joints))
            for section in self._sections:
                section.read_into(root, joint)
        health = self._health.copy()
        last_good = self._last_good_times_s(self._time_s)
        return PlantState.assemble(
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
        """The contacts of every model now (outside ``advance``: after a change of state)."""
        for section in self._sections:
            section.contact_keys = section.current_contact_keys()
        self._merge_contacts()

    def _merge_contacts(self) -> None:
        """The group's contact pairs from its models' keys; new pairs count as events."""
        n = self.spec.n_robots
        found = [section.contact_keys for section in self._sections if section.contact_keys.size]
        pairs, keys = _NO_PAIRS, _NO_KEYS
        if found:
            # Robots touch only within a model: the models' keys never overlap.
            keys = found[0] if len(found) == 1 else np.sort(np.concatenate(found))
            pairs = np.stack(np.divmod(keys, n), axis=1).astype(np.intp)
            self.contact_events += int(np.setdiff1d(keys, self._contact_keys).size)
        self._contact_pairs, self._contact_keys = pairs, keys

    # ---- time -------------------------------------------------------------------------------

    def _on_advance(self, until_s: float) -> None:
        if until_s < self._time_s:
            raise SpecError(
                f"advance({until_s!r}) would go back in time: the plant is at {self._time_s!r} s"
            )
        exact = until_s / self.physics_step_s
        due = math.floor(exact + _STEP_TOLERANCE * max(1.0, exact))
        if due > self._steps:
            if self._options.disturbance_force_std_n > 0.0:
                self._disturbance_n = self._rng.normal(
                    0.0, self._options.disturbance_force_std_n, (self.spec.n_robots, 2)
                )
                for section in self._sections:
                    section.set_root_forces(self._disturbance_n)
            if self._section_count > 1:
                self._keep_apart((due - self._steps + 1) * self.physics_step_s)
        stepped = False
        while self._steps < due:
            self._fire_due_faults()
            chunk_end = due
            if self._next_fault < self._fault_steps.size:
                chunk_end = min(due, max(int(self._fault_steps[self._next_fault]), self._steps + 1))
            # Repairs are faulted at the time the chunk started from, falls at its end.
            repair_time_s = max(self._time_s, self._steps * self.physics_step_s)
            sections = self._sections
            if len(sections) == 1:
                # One model: stepped here, with no list of outcomes (the usual group).
                section = sections[0]
                before_s = section.physics_wall_s
                any_fell = section.step(chunk_end - self._steps, self._health, self._cos_fall_tilt)
                self.physics_wall_s += section.physics_wall_s - before_s
                if chunk_end == due:
                    section.finish_advance()
                self._steps = chunk_end
                if section.repaired or any_fell:
                    self._fault_stepped(section, any_fell, repair_time_s)
            else:
                fell = self._step_side_by_side(chunk_end - self._steps, finish=chunk_end == due)
                self._steps = chunk_end
                for section, any_fell in zip(sections, fell, strict=True):
                    if section.repaired or any_fell:
                        self._fault_stepped(section, any_fell, repair_time_s)
            stepped = True
        self._time_s = float(until_s)
        self._fire_due_faults()
        if stepped:
            self._merge_contacts()

    def _fault_stepped(self, section: ModelSection, any_fell: bool, repair_time_s: float) -> None:
        """Fault the robots a model's last steps isolated (at ``repair_time_s``) or saw fall."""
        if section.repaired:
            self.unstable_repairs += len(section.repaired)
            for robot in section.repaired:
                self._set_fault(robot, UNSTABLE_REASON, repair_time_s)
            section.repaired.clear()
        if any_fell:
            for robot, reason in section.fall_reasons():
                self._set_fault(robot, reason, self._fault_time_now_s())

    def _step_side_by_side(self, n_steps: int, *, finish: bool) -> list[bool]:
        """Step a split group's models ``n_steps`` under their guards; whether any fell in each.

        ``finish``: the last steps of the advance, after which each model scans its
        contacts and reads its robots' state and bounds.
        """
        health, cos_fall_tilt = self._health, self._cos_fall_tilt
        n = self.spec.n_robots
        root = np.empty((4, n, 3))
        joint = np.empty((3, self.spec.n_joints))
        tasks = [
            functools.partial(
                _advance_section,
                section,
                n_steps,
                health,
                cos_fall_tilt,
                finish,
                root,
                joint,
                self._bounds,
            )
            for section in self._sections
        ]
        start_s = time.perf_counter()
        fell = self._threads.run(tasks, work=n_steps)
        self.physics_wall_s += time.perf_counter() - start_s
        self.split_steps += 1
        self.split_steps_side_by_side = self._threads.side_by_side_calls
        if finish:
            self._prefetched = (root, joint)
            self._bounds_current = True
        else:
            self._state_changed()
        return fell

    def _keep_apart(self, horizon_s: float) -> None:
        """Before an advance: cut the group anew if robots of two models may touch in it.

        Also, every :data:`BALANCE_PERIOD_S`, if a new cut balances the models better.

        Args:
            horizon_s: The advance's length plus one physics step (s): the bounds are
                those of the bodies' places one step before the state.
        """
        if not self._bounds_current:
            for section in self._sections:
                section.bounds_into(self._bounds)
            self._bounds_current = True
        parts: list[IntArray] | None = None
        if len(self._sections) > 1 and kernels.any_near_across(
            self._bounds, self._section_of, horizon_s, SAFETY_MARGIN_M
        ):
            parts = self._cut(horizon_s)
        elif self._time_s >= self._next_balance_s:
            self._next_balance_s = self._time_s + BALANCE_PERIOD_S
            heaviest = heaviest_part([section.robots for section in self._sections], self._weights)
            # No cut is lighter than an even share: only look when one could be enough so.
            share = float(self._weights.sum()) / self._section_count
            if BALANCE_GAIN * heaviest >= share:
                candidate = self._cut(horizon_s)
                if heaviest_part(candidate, self._weights) <= BALANCE_GAIN * heaviest:
                    parts = candidate
        if parts is not None:
            self._rebuild(parts)
        # The steps will move the robots.
        self._bounds_current = False

    def _cut(self, horizon_s: float) -> list[IntArray]:
        return partition_robots(
            self._bounds,
            self._weights,
            self._section_count,
            horizon_s=horizon_s,
            margin_m=PARTITION_MARGIN_M,
        )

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
        section = self._sections[int(self._section_of[index])]
        section.add_velocity(index, impulse / section.root_mass_kg(index))
        self._state_changed()

    def robot_physics_state(self, robot_index: int) -> RobotPhysicsState:
        """A copy of one robot's MuJoCo state, to carry it into another model of the group.

        Raises:
            LifecycleError: the plant is not configured (or is shut down).
            SpecError: no such robot.
        """
        self._require("robot_physics_state()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = checked_robot_index(self.spec, robot_index)
        return self._sections[int(self._section_of[index])].state_of(index)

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
        by_section: dict[int, dict[int, RobotPhysicsState]] = {}
        for robot_index, state in states.items():
            index = checked_robot_index(self.spec, robot_index)
            by_section.setdefault(int(self._section_of[index]), {})[index] = state
        for place, part in by_section.items():
            self._sections[place].set_states(part)
        self._state_changed()
        self._update_contacts()
