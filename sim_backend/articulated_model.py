"""Options, physics step and model layout of the articulated plant.

What :class:`~herdsman.sim_backend.articulated.ArticulatedPlant` settles before its first
physics step: the options of a team file, the physics step it runs at, whether explicit
damping is as accurate as ``implicitfast`` for a compiled model, and where each robot's and
joint's numbers live in that model. The plant's own per-tick work is in
:mod:`herdsman.sim_backend.articulated`, its compiled passes in
:mod:`herdsman.sim_backend._articulated_kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import mujoco
import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import CommandMode, FloatArray, IntArray, JointKind, PlantSpec
from herdsman.sim_backend.characters.base import VELOCITY_ACTUATOR_SUFFIX

__all__ = [
    "DEFAULT_PHYSICS_STEP_S",
    "EXPLICIT_DAMPING_LIMIT",
    "MAX_PHYSICS_STEP_S",
    "ModelLayout",
    "Snapshot",
    "checked_start_velocities",
    "dof_of",
    "explicit_damping_is_accurate",
    "physics_step_for",
    "rpy_from_quaternion",
]

DEFAULT_PHYSICS_STEP_S: Final = 0.001
"""Physics step used when the setup asks for more than :data:`MAX_PHYSICS_STEP_S`."""
MAX_PHYSICS_STEP_S: Final = 0.002
"""Longest physics step the characters are stable at."""


EXPLICIT_DAMPING_LIMIT: Final = 0.05
"""Largest h·b/m (physics step × joint damping × the dof's inverse mass at rest) integrated
explicitly. Per step, explicit and implicit damping differ by about (h·b/m)² of the
velocity, which is h·b/m of the damper's own effect: at this limit like a damper 5 % off
(the hopper's leg: 0.023, about 2 %). Explicit damping alone is stable up to h·b/m = 2."""

_STEP_TOLERANCE: Final = 1e-9
"""Relative tolerance under which a time counts as a whole number of physics steps."""


def physics_step_for(requested_s: float) -> float:
    """The physics step the plant uses for a requested ``physics_step_s``.

    Args:
        requested_s: The setup's physics step (s), > 0.

    Returns:
        ``requested_s`` if it is at most :data:`MAX_PHYSICS_STEP_S`, else ``requested_s / k``
        with the smallest integer k that makes it at most :data:`DEFAULT_PHYSICS_STEP_S`.
    """
    if requested_s <= MAX_PHYSICS_STEP_S * (1.0 + _STEP_TOLERANCE):
        return float(requested_s)
    return float(requested_s / math.ceil(requested_s / DEFAULT_PHYSICS_STEP_S - _STEP_TOLERANCE))


def rpy_from_quaternion(quat: FloatArray) -> FloatArray:
    """Roll, pitch, yaw (Z-Y-X) of unit quaternions.

    Args:
        quat: (N, 4) quaternions (w, x, y, z).

    Returns:
        (N, 3) angles in rad; yaw in (−π, π] (adding 0.0 turns a −0.0 sine into +0.0).
    """
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    rpy = np.empty((quat.shape[0], 3))
    rpy[:, 0] = np.arctan2(2.0 * (w * x + y * z) + 0.0, 1.0 - 2.0 * (x * x + y * y))
    rpy[:, 1] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    rpy[:, 2] = np.arctan2(2.0 * (w * z + x * y) + 0.0, 1.0 - 2.0 * (y * y + z * z))
    return rpy


def explicit_damping_is_accurate(model: mujoco.MjModel) -> bool:
    """Whether semi-implicit Euler with explicit damping integrates ``model`` as accurately.

    True when no force but joint damping depends on velocity (no actuator with a velocity
    term in its gain or bias, no tendon damping, no fluid) and every damped dof has h·b/m
    at most :data:`EXPLICIT_DAMPING_LIMIT`; ``implicitfast`` then computes the same update
    but for the damping force.

    Args:
        model: A compiled model (its ``opt.timestep`` is used).
    """
    gain, bias = model.actuator_gaintype, model.actuator_biastype
    affine_gain = gain == mujoco.mjtGain.mjGAIN_AFFINE
    affine_bias = bias == mujoco.mjtBias.mjBIAS_AFFINE
    if not np.all(affine_gain | (gain == mujoco.mjtGain.mjGAIN_FIXED)):
        return False  # muscles and user gains may depend on velocity
    if not np.all(affine_bias | (bias == mujoco.mjtBias.mjBIAS_NONE)):
        return False
    if np.any(affine_gain & (model.actuator_gainprm[:, 2] != 0)):
        return False
    if np.any(affine_bias & (model.actuator_biasprm[:, 2] != 0)):
        return False
    if np.any(model.tendon_damping) or model.opt.density or model.opt.viscosity:
        return False
    ratio = model.opt.timestep * model.dof_damping * model.dof_invweight0
    return bool(np.max(ratio, initial=0.0) <= EXPLICIT_DAMPING_LIMIT)


@dataclass
class Snapshot:
    """The part of the MuJoCo state a step changes (enough to undo it)."""

    time: float
    qpos: FloatArray
    qvel: FloatArray
    act: FloatArray
    warmstart: FloatArray


class ModelLayout:
    """Where each robot's and joint's numbers live in a compiled model of the group.

    A model holds all of the group's robots or some of them (``robots``, the spec indices
    of those it holds, ascending; see :mod:`herdsman.sim_backend.articulated_section`).
    Attributes use MuJoCo's addresses: ``qpos`` index, ``qvel`` (dof) index, actuator id.
    Per-robot arrays (``root_*``) follow ``robots``, per-joint arrays (``joint_qpos``,
    ``joint_dof``) follow ``joints``; ``effort_joint`` and ``velocity_joint`` are spec joint
    indices, and the robot of each body part (``geom_robot``, ``qpos_robot``, ``dof_robot``,
    ``actuator_robot``, ``act_robot``) is its spec index (−1: the world), so commands and
    contacts of the whole group's arrays apply to the model as they are.

    Args:
        spec: The group's spec.
        model: The compiled model.
        prefixes: Every robot's name prefix, by spec index.
        robots: Spec indices of the robots the model holds, ascending; None: all.
    """

    def __init__(
        self,
        spec: PlantSpec,
        model: mujoco.MjModel,
        prefixes: tuple[str, ...],
        robots: IntArray | None = None,
    ) -> None:
        held = np.arange(spec.n_robots, dtype=np.intp) if robots is None else robots
        self.robots: IntArray = np.ascontiguousarray(held, dtype=np.intp)
        n = self.robots.size
        self.root_body = np.empty(n, dtype=np.intp)
        for local, index in enumerate(self.robots.tolist()):
            name = f"{prefixes[index]}root"
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            robot = spec.robots[index].name
            if body < 0:
                raise SpecError(f"robot {robot!r}: its character made no body {name!r}")
            free = int(model.body_jntadr[body])
            if free < 0 or model.jnt_type[free] != mujoco.mjtJoint.mjJNT_FREE:
                raise SpecError(f"robot {robot!r}: body {name!r} needs a <freejoint/> first")
            if model.body_parentid[body] != 0:
                raise SpecError(f"robot {robot!r}: body {name!r} must be a top-level body")
            self.root_body[local] = body
        root_joint = model.body_jntadr[self.root_body]
        self.root_qpos = model.jnt_qposadr[root_joint].astype(np.intp)
        self.root_dof = model.jnt_dofadr[root_joint].astype(np.intp)
        self.root_mass_kg = model.body_subtreemass[self.root_body].astype(np.float64)

        held_mask = np.zeros(spec.n_robots, dtype=np.bool_)
        held_mask[self.robots] = True
        self.joints: IntArray = np.flatnonzero(held_mask[spec.joint_robot_index]).astype(np.intp)
        j = self.joints.size
        self.joint_qpos = np.empty(j, dtype=np.intp)
        self.joint_dof = np.empty(j, dtype=np.intp)
        effort_actuator = np.full(j, -1, dtype=np.intp)
        velocity_actuator = np.full(j, -1, dtype=np.intp)
        expected_type = {
            JointKind.REVOLUTE: mujoco.mjtJoint.mjJNT_HINGE,
            JointKind.PRISMATIC: mujoco.mjtJoint.mjJNT_SLIDE,
        }
        for local, index in enumerate(self.joints.tolist()):
            spec_joint = spec.joints[index]
            prefix = prefixes[spec_joint.robot_index]
            where = f"robot {spec.robots[spec_joint.robot_index].name!r}, joint {spec_joint.name!r}"
            name = f"{prefix}{spec_joint.name}"
            joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if joint_id < 0:
                raise SpecError(f"{where}: the model has no joint {name!r}")
            if model.jnt_type[joint_id] != expected_type[spec_joint.kind]:
                raise SpecError(f"{where}: MuJoCo joint {name!r} is not a {spec_joint.kind} joint")
            self.joint_qpos[local] = model.jnt_qposadr[joint_id]
            self.joint_dof[local] = model.jnt_dofadr[joint_id]
            for mode, suffix, table in (
                (CommandMode.EFFORT, "", effort_actuator),
                (CommandMode.VELOCITY, VELOCITY_ACTUATOR_SUFFIX, velocity_actuator),
            ):
                actuator_name = f"{name}{suffix}"
                actuator = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator_name)
                if mode not in spec_joint.modes:
                    if actuator >= 0 and mode is CommandMode.EFFORT:
                        raise SpecError(
                            f"{where}: takes no effort but has an actuator {actuator_name!r}"
                        )
                    continue
                if actuator < 0:
                    raise SpecError(f"{where}: accepts {mode.name} but has no {actuator_name!r}")
                if (
                    model.actuator_trntype[actuator] != mujoco.mjtTrn.mjTRN_JOINT
                    or model.actuator_trnid[actuator, 0] != joint_id
                ):
                    raise SpecError(f"{where}: actuator {actuator_name!r} does not drive it")
                table[local] = actuator
        effort_local = np.flatnonzero(effort_actuator >= 0)
        self.effort_joint = self.joints[effort_local]
        self.effort_actuator = effort_actuator[effort_local]
        velocity_local = np.flatnonzero(velocity_actuator >= 0)
        self.velocity_joint = self.joints[velocity_local]
        self.velocity_actuator = velocity_actuator[velocity_local]
        self.velocity_act = model.actuator_actadr[self.velocity_actuator].astype(np.intp)
        if np.any(self.velocity_act < 0):
            raise SpecError("every velocity servo needs a first-order filter (dyntype)")
        self.velocity_gain = model.actuator_gainprm[self.velocity_actuator, 0].copy()
        self.velocity_dof = self.joint_dof[velocity_local]

        # Robot (spec index) of every body, geom, qpos, dof and activation (−1: the world).
        robot_of_root = np.full(model.nbody, -1, dtype=np.intp)
        robot_of_root[self.root_body] = self.robots
        body_robot = robot_of_root[model.body_rootid]
        self.geom_robot = body_robot[model.geom_bodyid]
        joint_robot = body_robot[model.jnt_bodyid]
        self.qpos_robot = np.full(model.nq, -1, dtype=np.intp)
        for joint_id in range(model.njnt):
            start = int(model.jnt_qposadr[joint_id])
            end = int(model.jnt_qposadr[joint_id + 1]) if joint_id + 1 < model.njnt else model.nq
            self.qpos_robot[start:end] = joint_robot[joint_id]
        self.dof_robot = body_robot[model.dof_bodyid]
        self.actuator_robot = np.full(model.nu, -1, dtype=np.intp)
        joint_actuators = model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
        self.actuator_robot[joint_actuators] = joint_robot[model.actuator_trnid[joint_actuators, 0]]
        self.act_robot = np.full(model.na, -1, dtype=np.intp)
        for actuator in np.flatnonzero(model.actuator_actadr >= 0).tolist():
            address = int(model.actuator_actadr[actuator])
            count = int(model.actuator_actnum[actuator])
            self.act_robot[address : address + count] = self.actuator_robot[actuator]
        # Every geom that collides, with its robot's place in ``robots`` (for the bounds
        # of each robot's reach: where another model's robots must keep away from).
        colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        local_of_root = np.full(model.nbody, -1, dtype=np.intp)
        local_of_root[self.root_body] = np.arange(n)
        geom_local = local_of_root[model.body_rootid[model.geom_bodyid]]
        self.reach_geom: IntArray = np.flatnonzero(colliding & (geom_local >= 0)).astype(np.intp)
        self.reach_geom_robot: IntArray = geom_local[self.reach_geom]


def checked_start_velocities(spec: PlantSpec, velocity: FloatArray | None) -> FloatArray | None:
    """The robots' start velocities as a finite (N, 2) array, or None.

    Raises:
        SpecError: not a finite (N, 2) array.
    """
    if velocity is None:
        return None
    checked = np.array(velocity, dtype=np.float64)
    if checked.shape != (spec.n_robots, 2) or not np.isfinite(checked).all():
        raise SpecError(
            f"initial velocities must be a finite ({spec.n_robots}, 2) array, "
            f"got shape {checked.shape}"
        )
    return checked


def dof_of(model: mujoco.MjModel, name: str) -> int:
    """The dof address of a character's ``initial_qvel`` name.

    ``name`` is a joint's full name, or ``f"{body}:{k}"`` for component k of the free
    joint of a body.

    Raises:
        SpecError: no such joint in the model.
    """
    joint_name, _, component = name.partition(":")
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name)
    if joint_id < 0 and component:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, joint_name)
        joint_id = int(model.body_jntadr[body]) if body >= 0 else -1
    if joint_id < 0:
        raise SpecError(f"initial_qvel names {name!r}, which is not a joint of the model")
    offset = int(component) if component else 0
    return int(model.jnt_dofadr[joint_id]) + offset
