"""One robot's MuJoCo state, carried from one compiled model of the group to another.

A group's model is compiled for the robots it holds (:mod:`herdsman.sim_backend.articulated`).
When the set of simulated robots changes, a new model is compiled, and every robot that
was already simulated carries its state across: the positions and velocities of all its
joints (the free joint included), its actuators' activations and controls, and the
solver's warm start of its dofs. The state is keyed by the robot's names without the
model's prefix (``"r3/leg"`` is ``"leg"``), so the robot may have another prefix in the
new model. Carried this way a robot's next step starts from exactly the state it had;
only what MuJoCo keeps for the whole model (the contacts' solver state) starts afresh.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import mujoco
import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import FloatArray

__all__ = ["RobotPhysicsState", "read_robot_state", "write_robot_state"]

_QPOS_SIZE = {
    int(mujoco.mjtJoint.mjJNT_FREE): 7,
    int(mujoco.mjtJoint.mjJNT_BALL): 4,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}
_QVEL_SIZE = {
    int(mujoco.mjtJoint.mjJNT_FREE): 6,
    int(mujoco.mjtJoint.mjJNT_BALL): 3,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}


@dataclass(frozen=True)
class JointState:
    """Position, velocity and solver warm start of one MuJoCo joint.

    Attributes:
        qpos: The joint's generalised position (7 for a free joint: position and unit
            quaternion; 1 for a hinge or slide).
        qvel: Its generalised velocity (6 for a free joint, 1 for a hinge or slide).
        warmstart: The solver's warm-start acceleration of its dofs.
    """

    qpos: FloatArray
    qvel: FloatArray
    warmstart: FloatArray


@dataclass(frozen=True)
class RobotPhysicsState:
    """A robot's state in a MuJoCo model, keyed by its unprefixed names.

    Attributes:
        joints: Joint name (without prefix) → its :class:`JointState`.
        actuators: Actuator name (without prefix) → (activations, control): the filter
            state of an actuator with dynamics (empty for a plain motor) and its ``ctrl``.
    """

    joints: Mapping[str, JointState]
    actuators: Mapping[str, tuple[FloatArray, float]]


def _names(model: mujoco.MjModel, kind: mujoco.mjtObj, count: int, prefix: str) -> list[int]:
    """Ids of the objects of ``kind`` whose name starts with ``prefix``."""
    return [
        index
        for index in range(count)
        if (mujoco.mj_id2name(model, kind, index) or "").startswith(prefix)
    ]


def _robot_joints(model: mujoco.MjModel, prefix: str) -> dict[str, int]:
    """The robot's joints by key.

    The key is the joint's name without prefix, or for an unnamed joint (a
    ``<freejoint/>``) its body's name without prefix, ``#`` and its place in the body.
    """
    joints: dict[str, int] = {}
    for body in _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody, prefix):
        body_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)[len(prefix) :]
        first = int(model.body_jntadr[body])
        for place in range(int(model.body_jntnum[body])):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, first + place)
            key = name[len(prefix) :] if name else f"{body_name}#{place}"
            joints[key] = first + place
    return joints


def read_robot_state(model: mujoco.MjModel, data: mujoco.MjData, prefix: str) -> RobotPhysicsState:
    """The state of the robot whose names start with ``prefix``, as copies.

    Raises:
        SpecError: the model has no joint with that prefix.
    """
    joints: dict[str, JointState] = {}
    for name, joint in _robot_joints(model, prefix).items():
        kind = int(model.jnt_type[joint])
        qpos_at, qvel_at = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        qvel = slice(qvel_at, qvel_at + _QVEL_SIZE[kind])
        joints[name] = JointState(
            qpos=data.qpos[qpos_at : qpos_at + _QPOS_SIZE[kind]].copy(),
            qvel=data.qvel[qvel].copy(),
            warmstart=data.qacc_warmstart[qvel].copy(),
        )
    if not joints:
        raise SpecError(f"the model has no joint of a robot with prefix {prefix!r}")
    actuators: dict[str, tuple[FloatArray, float]] = {}
    for actuator in _names(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu, prefix):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)[len(prefix) :]
        act_at = int(model.actuator_actadr[actuator])
        act_count = int(model.actuator_actnum[actuator])
        activation = data.act[act_at : act_at + act_count].copy() if act_at >= 0 else np.zeros(0)
        actuators[name] = (activation, float(data.ctrl[actuator]))
    return RobotPhysicsState(joints=joints, actuators=actuators)


def write_robot_state(
    model: mujoco.MjModel, data: mujoco.MjData, prefix: str, state: RobotPhysicsState
) -> None:
    """Put ``state`` into the robot whose names start with ``prefix``.

    The caller runs ``mujoco.mj_forward`` afterwards, once for all robots it changed.

    Raises:
        SpecError: a joint or actuator of the state is missing from the robot, or has
            another size (the state is of another kind of robot).
    """
    joints = _robot_joints(model, prefix)
    for name, joint_state in state.joints.items():
        joint = joints.get(name, -1)
        if joint < 0:
            raise SpecError(f"robot {prefix!r} has no joint {name!r} to carry a state into")
        kind = int(model.jnt_type[joint])
        if joint_state.qpos.size != _QPOS_SIZE[kind]:
            raise SpecError(f"joint {prefix + name!r} is of another kind than the state's")
        qpos_at, qvel_at = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        data.qpos[qpos_at : qpos_at + joint_state.qpos.size] = joint_state.qpos
        data.qvel[qvel_at : qvel_at + joint_state.qvel.size] = joint_state.qvel
        data.qacc_warmstart[qvel_at : qvel_at + joint_state.qvel.size] = joint_state.warmstart
    for name, (activation, control) in state.actuators.items():
        actuator = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, prefix + name)
        if actuator < 0:
            raise SpecError(f"robot {prefix!r} has no actuator {name!r} to carry a state into")
        act_at = int(model.actuator_actadr[actuator])
        act_count = int(model.actuator_actnum[actuator])
        if activation.size != max(act_count, 0):
            raise SpecError(f"actuator {prefix + name!r} has another filter than the state's")
        if activation.size:
            data.act[act_at : act_at + act_count] = activation
        data.ctrl[actuator] = control
