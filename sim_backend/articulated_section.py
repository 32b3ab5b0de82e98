"""One compiled MuJoCo model of some of a group's robots, and how a group is split into such.

:class:`~herdsman.sim_backend.articulated.ArticulatedPlant` simulates its group in one model
or, for a large group, in several (:class:`ModelSection`), stepped side by side on the
machine's cores: MuJoCo's step runs without Python's global interpreter lock, and one model
steps on one core. Robots of different models share no contact solver and cannot touch,
so a group is split only between robots that are apart (:func:`partition_robots`), and
robots that come near a robot of another model are moved into one model with it (the plant
checks before every ``advance``, with the bounds of :func:`ModelSection.bounds_into`).

Each section keeps its own stability guard: the same checks, snapshots and repairs as the
plant's module docstring describes for one model, on its own arrays. Everything here runs
on the thread that steps the section; what belongs to the whole plant (health, faults,
contacts of the group) is handed back and done by the plant on its own thread:
:attr:`ModelSection.repaired` lists the robots a step isolated, :attr:`ModelSection.fallen`
marks those that fell.

Nothing here is public beyond the package.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Final

import mujoco
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    Health,
    Int8Array,
    IntArray,
    PlantSpec,
)
from herdsman.sim_backend import _articulated_kernels as kernels
from herdsman.sim_backend.articulated_model import ModelLayout, Snapshot, rpy_from_quaternion
from herdsman.sim_backend.articulated_transfer import (
    RobotPhysicsState,
    read_robot_state,
    write_robot_state,
)

__all__ = [
    "BOUNDS_COLUMNS",
    "RUNAWAY_SPEED",
    "ModelSection",
    "heaviest_part",
    "partition_robots",
    "robot_weights",
]

RUNAWAY_SPEED: Final = 1.0e3
"""A joint or body faster than this (m/s or rad/s) is a simulation that has blown up."""
BOUNDS_COLUMNS: Final = 5
"""Columns of a bounds table: x min, x max, y min, y max (m), speed bound (m/s)."""

_NO_ROBOTS: Final = np.zeros(0, dtype=np.intp)
_NO_KEYS: Final = np.zeros(0, dtype=np.int64)
_EFFORT: Final = int(CommandMode.EFFORT)
# What the guard's check after a step found (kernels.sound_and_falls).
_CHECKED_UNSOUND: Final = 0
_CHECKED_FELL: Final = 2
# Rows of an equality constraint of each MuJoCo type (connect, weld, joint, tendon,
# flex, distance): a rough share of the solver's work.
_EQUALITY_ROWS: Final = {0: 3, 1: 6, 2: 1, 3: 1, 4: 1, 5: 1}
_EQUALITY_ROW_WEIGHT: Final = 5.0
"""Weight of one equality-constraint row against one degree of freedom in
:func:`robot_weights` (a rider's closed leg loops cost the solver more than its joints)."""


class ModelSection:
    """A compiled MuJoCo model holding some of the group's robots, with its stability guard.

    The model holds ``robots`` (spec indices, ascending) under their plant-wide prefixes
    (``r3/`` is robot 3 in any section). The caller runs ``mj_forward`` (or steps) before
    the first snapshot: :meth:`take_snapshots` after it.

    Args:
        spec: The group's spec.
        prefixes: Every robot's name prefix, by spec index.
        robots: Spec indices of the robots the model holds, ascending.
        model: The compiled model, its options set.

    Attributes:
        model: The compiled model.
        data: Its data.
        layout: Where the robots' numbers live in it.
        robots: (R,) spec indices of its robots.
        joints: (K,) spec indices of its robots' joints.
        repaired: Robots (spec indices) the last :meth:`step` isolated as unstable, in the
            order it did; the plant faults them and clears the list.
        fallen: (R,) the robots the last :meth:`step` found fallen (not yet faulted).
        contact_keys: Sorted ``low · N + high`` keys of the robot pairs touching after the
            last :meth:`finish_advance`.
        physics_wall_s: Wall-clock time spent inside MuJoCo's step (s).
    """

    def __init__(
        self, spec: PlantSpec, prefixes: tuple[str, ...], robots: IntArray, model: mujoco.MjModel
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.layout = ModelLayout(spec, model, prefixes, robots)
        self.robots: IntArray = self.layout.robots
        self.joints: IntArray = self.layout.joints
        self._n_group = spec.n_robots
        self._prefixes = prefixes
        self.repaired: list[int] = []
        self.fallen: BoolArray = np.zeros(self.robots.size, dtype=np.bool_)
        # The guard's copy of its robots' health: it marks the robots it isolates there,
        # so a fall check in the same call skips them, without touching the plant's.
        self._health: Int8Array = np.zeros(self.robots.size, dtype=np.int8)
        self._step_health: Int8Array = self._health
        self._holds_group = self.robots.size == spec.n_robots
        self.contact_keys: IntArray = _NO_KEYS
        self.physics_wall_s = 0.0
        self._last_good: Snapshot | None = None
        # The buffer the next "before" snapshot is copied into (never ``_last_good``
        # itself): the two are swapped after a sound step, so no step allocates.
        self._spare: Snapshot | None = None

    # ---- snapshots ----------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        """A copy of the part of the state a step changes."""
        data = self.data
        return Snapshot(
            time=float(data.time),
            qpos=data.qpos.copy(),
            qvel=data.qvel.copy(),
            act=data.act.copy(),
            warmstart=data.qacc_warmstart.copy(),
        )

    def take_snapshots(self) -> None:
        """Make the current state the guard's last good one (after a change from outside)."""
        self._last_good = self.snapshot()
        if self._spare is None:
            self._spare = self.snapshot()

    def _restore(self, snapshot: Snapshot) -> None:
        data = self.data
        data.time = snapshot.time
        data.qpos[:] = snapshot.qpos
        data.qvel[:] = snapshot.qvel
        data.act[:] = snapshot.act
        data.qacc_warmstart[:] = snapshot.warmstart

    # ---- stepping under the guard -------------------------------------------------------

    def unstable_robots(self) -> IntArray:
        """Robots (spec indices) whose state is non-finite or running away (usually none)."""
        data, layout = self.data, self.layout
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

    def step(self, n_steps: int, health: Int8Array, cos_fall_tilt: float) -> bool:
        """``mj_step(nstep=n_steps)`` under the stability guard, then the fall check.

        Robots that go bad are isolated (:meth:`quarantine`) and listed in
        :attr:`repaired`; robots not faulted in ``health`` whose tilt passed the fall angle
        are marked in :attr:`fallen`.

        Args:
            n_steps: Physics steps to take.
            health: (N,) the group's health codes (read, not written).
            cos_fall_tilt: Cosine of the fall angle.

        Returns:
            Whether any robot fell.
        """
        model, data, layout = self.model, self.data, self.layout
        if self._holds_group:
            # Read as it is, until a repair has to mark a robot in a copy.
            self._step_health = health
        else:
            self._step_health = np.take(health, self.robots, out=self._health)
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
            bad = self.unstable_robots()
            if bad.size:
                # Someone wrote a bad state between advances: repair from the last good one.
                assert self._last_good is not None
                self.quarantine(bad, self._last_good)
            before = self.snapshot()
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
                self._step_health,
                cos_fall_tilt,
                self.fallen,
            )
        )
        if checked != _CHECKED_UNSOUND:
            self._spare, self._last_good = self._last_good, before
            return checked == _CHECKED_FELL
        # Undo the call and replay it step by step, to find and isolate the robots that
        # went bad before they contaminate the others through contacts or the solver.
        self._restore(before)
        for _ in range(n_steps):
            step_start = self.snapshot()
            mujoco.mj_step(model, data)
            bad = self.unstable_robots()
            if bad.size:
                self.quarantine(bad, step_start)
        self._last_good = self.snapshot()
        # The bodies' places as the repaired state has them (the last step computed them
        # from the state before its repair); positions only, the state is untouched.
        mujoco.mj_kinematics(model, data)
        return bool(
            kernels.find_falls(
                data.qpos, layout.root_qpos, self._step_health, cos_fall_tilt, self.fallen
            )
        )

    def quarantine(self, robots: IntArray, good: Snapshot) -> None:
        """Put ``robots`` back at their pose in ``good``, at rest, actuators off.

        They are appended to :attr:`repaired` (and marked faulted in the guard's copy of
        the health) for the plant to fault them.
        """
        data, layout = self.data, self.layout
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
        self.disable(robots)
        if self._step_health is not self._health:
            self._health[:] = self._step_health
            self._step_health = self._health
        self._health[np.isin(self.robots, robots)] = Health.FAULT
        self.repaired.extend(int(robot) for robot in robots.tolist())

    def fall_reasons(self) -> list[tuple[int, str]]:
        """The robots marked in :attr:`fallen` (spec indices), each with its tilt as reason."""
        local = np.flatnonzero(self.fallen)
        quat = self.data.qpos[self.layout.root_qpos[local, None] + np.arange(3, 7)]
        rpy = rpy_from_quaternion(quat)
        reasons = []
        for robot, (roll, pitch, _) in zip(self.robots[local].tolist(), rpy.tolist(), strict=True):
            axis, angle = ("roll", roll) if abs(roll) >= abs(pitch) else ("pitch", pitch)
            reasons.append((int(robot), f"fell over ({axis} {angle:.2f} rad)"))
        return reasons

    def finish_advance(
        self,
        root_out: FloatArray | None = None,
        joint_out: FloatArray | None = None,
        bounds_out: FloatArray | None = None,
    ) -> None:
        """What follows the last step of an advance: contacts, and optionally the state.

        Args:
            root_out: (4, N, 3) the group's root state, written at this model's robots
                (:meth:`read_into`); None: not read.
            joint_out: (3, J) the group's joint state, written with ``root_out``.
            bounds_out: (N, 5) the group's bounds, written at this model's robots
                (:meth:`bounds_into`); None: not computed.
        """
        self.contact_keys = self.current_contact_keys()
        if root_out is not None and joint_out is not None:
            self.read_into(root_out, joint_out)
        if bounds_out is not None:
            self.bounds_into(bounds_out)

    # ---- state ----------------------------------------------------------------------------

    def read_into(self, root_out: FloatArray, joint_out: FloatArray) -> None:
        """Write this model's robots' root state and joints into the group's arrays.

        Args:
            root_out: (4, N, 3) position, roll-pitch-yaw, velocity, world angular velocity.
            joint_out: (3, J) joint position, velocity and actuator effort.
        """
        data, layout = self.data, self.layout
        kernels.read_state(
            data.qpos,
            data.qvel,
            data.qfrc_actuator,
            layout.root_qpos,
            layout.root_dof,
            layout.joint_qpos,
            layout.joint_dof,
            self.robots,
            self.joints,
            root_out,
            joint_out,
        )

    def bounds_into(self, bounds_out: FloatArray) -> None:
        """Write this model's robots' bounds into the group's (N, 5) table.

        Each robot's horizontal box and speed bound (see
        :func:`herdsman.sim_backend._articulated_kernels.robot_bounds`), from the body
        places of the last step or ``mj_forward``.
        """
        data, layout = self.data, self.layout
        kernels.robot_bounds(
            data.qvel,
            data.xpos,
            data.geom_xpos,
            self.model.geom_rbound,
            layout.root_body,
            layout.root_dof,
            layout.reach_geom,
            layout.reach_geom_robot,
            self.robots,
            bounds_out,
        )

    def current_contact_keys(self) -> IntArray:
        """Sorted keys ``low · N + high`` of the robot pairs touching in the last step."""
        data, layout = self.data, self.layout
        if not data.ncon:
            return _NO_KEYS
        geom = data.contact.geom[: data.ncon]
        # Most steps have contacts with the ground only: answered without an array.
        if not kernels.any_robot_pair(geom, layout.geom_robot):
            return _NO_KEYS
        keys: IntArray = kernels.contact_keys(geom, layout.geom_robot, self._n_group)
        return keys

    def state_of(self, robot: int) -> RobotPhysicsState:
        """A copy of one of its robots' MuJoCo state (spec index ``robot``)."""
        return read_robot_state(self.model, self.data, self._prefixes[robot])

    def set_states(self, states: Mapping[int, RobotPhysicsState]) -> None:
        """Put states into some of its robots (spec index → state), then ``mj_forward``.

        The guard's last good state is taken afresh from the result.
        """
        for robot, state in states.items():
            write_robot_state(self.model, self.data, self._prefixes[robot], state)
        mujoco.mj_forward(self.model, self.data)
        self.take_snapshots()

    def add_velocity(self, robot: int, velocity_world_m_s: FloatArray) -> None:
        """Add a world-frame linear velocity to every body of one robot (spec index)."""
        local = int(np.searchsorted(self.robots, robot))
        dof = int(self.layout.root_dof[local])
        self.data.qvel[dof : dof + 3] += velocity_world_m_s

    def root_mass_kg(self, robot: int) -> float:
        """Total mass of one robot (spec index) (kg)."""
        return float(self.layout.root_mass_kg[int(np.searchsorted(self.robots, robot))])

    def set_root_forces(self, force_xy_n: FloatArray) -> None:
        """Hold horizontal forces on its robots' roots: rows of the group's (N, 2) forces."""
        self.data.xfrc_applied[self.layout.root_body, :2] = force_xy_n[self.robots]

    # ---- commands -------------------------------------------------------------------------

    def apply(self, mode: Int8Array, value: FloatArray) -> None:
        """Its joints' part of the group's commands (modes and values of all J joints)."""
        model, data, layout = self.model, self.data, self.layout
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

    def disable(self, robots: IntArray) -> None:
        """Torque off (and brakes on) for some robots (spec indices), leaving the others'."""
        model, data, layout = self.model, self.data, self.layout
        mine = np.isin(layout.actuator_robot, robots)
        effort = mine[layout.effort_actuator]
        data.ctrl[layout.effort_actuator[effort]] = 0.0
        if layout.velocity_actuator.size:
            servo = mine[layout.velocity_actuator]
            actuators = layout.velocity_actuator[servo]
            data.ctrl[actuators] = 0.0
            model.actuator_gainprm[actuators, 0] = layout.velocity_gain[servo]
            model.actuator_biasprm[actuators, 2] = -layout.velocity_gain[servo]

    def servo_gains(self) -> dict[int, tuple[float, float]]:
        """The velocity servos' gain and velocity bias now, by spec joint.

        Commands switch them, so a robot carried into another model takes them along.
        """
        layout = self.layout
        gains = self.model.actuator_gainprm[layout.velocity_actuator, 0].tolist()
        biases = self.model.actuator_biasprm[layout.velocity_actuator, 2].tolist()
        return dict(
            zip(layout.velocity_joint.tolist(), zip(gains, biases, strict=True), strict=True)
        )

    def set_servo_gains(self, gains: Mapping[int, tuple[float, float]]) -> None:
        """Set velocity servos' gain and bias (spec joint → values from :meth:`servo_gains`)."""
        layout = self.layout
        for actuator, joint in zip(
            layout.velocity_actuator.tolist(), layout.velocity_joint.tolist(), strict=True
        ):
            if joint in gains:
                gain, bias = gains[joint]
                self.model.actuator_gainprm[actuator, 0] = gain
                self.model.actuator_biasprm[actuator, 2] = bias


def robot_weights(spec: PlantSpec, layout: ModelLayout, model: mujoco.MjModel) -> FloatArray:
    """A rough share of the physics work of each robot of a model of the whole group.

    Its degrees of freedom plus :data:`_EQUALITY_ROW_WEIGHT` per row of its equality
    constraints: what :func:`partition_robots` balances between models.

    Args:
        spec: The group's spec.
        layout: The layout of a model that holds every robot.
        model: That model.

    Returns:
        (N,) weights, by spec index.
    """
    weights = np.bincount(layout.dof_robot[layout.dof_robot >= 0], minlength=spec.n_robots).astype(
        np.float64
    )
    robot_of_root = np.full(model.nbody, -1, dtype=np.intp)
    robot_of_root[layout.root_body] = layout.robots
    body_robot = robot_of_root[model.body_rootid]
    for constraint in range(model.neq):
        kind = int(model.eq_type[constraint])
        first = int(model.eq_obj1id[constraint])
        if kind == int(mujoco.mjtEq.mjEQ_JOINT):
            robot = int(body_robot[model.jnt_bodyid[first]])
        elif kind in (int(mujoco.mjtEq.mjEQ_CONNECT), int(mujoco.mjtEq.mjEQ_WELD)):
            objtype = int(model.eq_objtype[constraint])
            if objtype == int(mujoco.mjtObj.mjOBJ_SITE):
                robot = int(body_robot[model.site_bodyid[first]])
            else:
                robot = int(body_robot[first])
        else:
            continue
        if robot >= 0:
            weights[robot] += _EQUALITY_ROW_WEIGHT * _EQUALITY_ROWS.get(kind, 1)
    return weights


def partition_robots(
    bounds: FloatArray,
    weights: FloatArray,
    count: int,
    *,
    horizon_s: float,
    margin_m: float,
) -> list[IntArray]:
    """Split a group into at most ``count`` parts that cannot touch within the horizon.

    Robots near each other (their boxes grown by ``margin_m`` and their speed bound over
    ``horizon_s`` overlap, :func:`herdsman.sim_backend._articulated_kernels.near_pairs`)
    and, transitively, robots near those, form a cluster that is never split. The clusters
    are ordered along the group's long axis (the principal axis of the robots' places,
    weighted) and cut into runs of nearly equal weight: compact parts with short borders.
    Deterministic: the same bounds give the same parts.

    Args:
        bounds: (N, 5) the robots' bounds.
        weights: (N,) each robot's share of the work (:func:`robot_weights`).
        count: Largest number of parts (≥ 1).
        horizon_s: Time ahead (s).
        margin_m: Distance every box is grown by besides its motion (m).

    Returns:
        The non-empty parts, each the ascending spec indices of its robots, in order
        along the axis.
    """
    n = bounds.shape[0]
    everyone = [np.arange(n, dtype=np.intp)]
    if count <= 1 or n <= 1:
        return everyone
    pairs = kernels.near_pairs(bounds, horizon_s, margin_m)
    graph = scipy.sparse.coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n)
    )
    n_clusters, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    if n_clusters <= 1:
        return everyone
    centre = np.stack(
        (0.5 * (bounds[:, 0] + bounds[:, 1]), 0.5 * (bounds[:, 2] + bounds[:, 3])), axis=1
    )
    centre = np.where(np.isfinite(centre), centre, 0.0)
    total = float(weights.sum())
    mean = (weights[:, None] * centre).sum(axis=0) / total
    offset = centre - mean
    covariance = (weights[:, None, None] * offset[:, :, None] * offset[:, None, :]).sum(axis=0)
    _, vectors = np.linalg.eigh(covariance)
    axis = vectors[:, -1]
    if axis[np.argmax(np.abs(axis))] < 0.0:
        axis = -axis  # one direction whatever the eigen solver's sign
    along = offset @ axis
    cluster_weight = np.bincount(label, weights=weights, minlength=n_clusters)
    cluster_along = np.bincount(label, weights=weights * along, minlength=n_clusters) / np.maximum(
        cluster_weight, 1e-300
    )
    first_robot = np.full(n_clusters, n, dtype=np.intp)
    np.minimum.at(first_robot, label, np.arange(n, dtype=np.intp))
    order = np.lexsort((first_robot, cluster_along))
    cumulative = np.cumsum(cluster_weight[order])
    cuts = [0]
    for part in range(1, count):
        wanted = total * part / count
        # The number of clusters before the cut: the one whose running weight is
        # nearest the part's share, never before the previous cut.
        best = int(np.argmin(np.abs(cumulative - wanted))) + 1
        cuts.append(max(best, cuts[-1]))
    cuts.append(n_clusters)
    part_of_cluster = np.empty(n_clusters, dtype=np.intp)
    for part in range(count):
        part_of_cluster[order[cuts[part] : cuts[part + 1]]] = part
    part_of_robot = part_of_cluster[label]
    parts = [np.flatnonzero(part_of_robot == part).astype(np.intp) for part in range(count)]
    return [part for part in parts if part.size]


def heaviest_part(parts: Sequence[IntArray], weights: FloatArray) -> float:
    """The weight of the heaviest of some parts (0 for none)."""
    return max((float(weights[part].sum()) for part in parts), default=0.0)
