"""Compiled per-tick passes of the articulated plant (numba).

Used by :mod:`herdsman.sim_backend.articulated`.

Nothing here is public. Each control tick the plant reads every robot's state out of
MuJoCo's arrays, checks the physics stayed finite, looks for falls and for contacts between
robots. As whole-array numpy operations these would be a dozen gathers and temporaries
each, a sizeable share of the physics time for large groups; as one loop each they cost
little. Around every ``mj_step`` call the guard uses two fused passes
(:func:`snapshot_if_sound` before, :func:`sound_and_falls` after), since each compiled call
costs a dispatch per argument and, right after a physics step, more for cold caches. The
arithmetic is that of the numpy formulation
(:func:`herdsman.sim_backend.articulated_model.rpy_from_quaternion`, and the rotation to
the world frame the tests keep as an oracle) in the same order; ``atan2`` and ``asin`` come
from the C library here and from numpy's own vectorised routines there, which may differ in
the last bit.

The kernels are compiled with :func:`herdsman.controller.compiled.compiled` (no
``fastmath``). They do not check bounds: the plant builds every index array from the
compiled model.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import BoolArray, FloatArray, Health, Int8Array, IntArray

_FAULT: Final = int(Health.FAULT)


@compiled
def read_state(
    qpos: FloatArray,
    qvel: FloatArray,
    qfrc_actuator: FloatArray,
    root_qpos: IntArray,
    root_dof: IntArray,
    joint_qpos: IntArray,
    joint_dof: IntArray,
    root_out: FloatArray,
    joint_out: FloatArray,
) -> None:
    """Every robot's root pose and velocity and every joint's state, out of MuJoCo's arrays.

    Args:
        qpos: (nq,) MuJoCo positions.
        qvel: (nv,) MuJoCo velocities.
        qfrc_actuator: (nv,) actuator forces.
        root_qpos: (N,) qpos address of each root's free joint.
        root_dof: (N,) dof address of each root's free joint.
        joint_qpos: (J,) qpos address of each spec joint.
        joint_dof: (J,) dof address of each spec joint.
        root_out: (4, N, 3) written: position (m), roll-pitch-yaw (rad), linear velocity
            (m/s) and angular velocity in the world frame (rad/s).
        joint_out: (3, J) written: joint position, velocity and actuator effort.
    """
    for i in range(root_qpos.size):
        a = root_qpos[i]
        root_out[0, i, 0] = qpos[a]
        root_out[0, i, 1] = qpos[a + 1]
        root_out[0, i, 2] = qpos[a + 2]
        w, x, y, z = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
        # Adding 0.0 turns a −0.0 sine into +0.0, so yaw stays in (−π, π].
        root_out[1, i, 0] = math.atan2(2.0 * (w * x + y * z) + 0.0, 1.0 - 2.0 * (x * x + y * y))
        sine_pitch = 2.0 * (w * y - z * x)
        root_out[1, i, 1] = math.asin(min(max(sine_pitch, -1.0), 1.0))
        root_out[1, i, 2] = math.atan2(2.0 * (w * z + x * y) + 0.0, 1.0 - 2.0 * (y * y + z * z))
        d = root_dof[i]
        root_out[2, i, 0] = qvel[d]
        root_out[2, i, 1] = qvel[d + 1]
        root_out[2, i, 2] = qvel[d + 2]
        # Body-frame angular velocity v rotated to the world: v + w t + u × t, t = 2 u × v.
        vx, vy, vz = qvel[d + 3], qvel[d + 4], qvel[d + 5]
        tx = 2.0 * (y * vz - z * vy)
        ty = 2.0 * (z * vx - x * vz)
        tz = 2.0 * (x * vy - y * vx)
        root_out[3, i, 0] = vx + w * tx + (y * tz - z * ty)
        root_out[3, i, 1] = vy + w * ty + (z * tx - x * tz)
        root_out[3, i, 2] = vz + w * tz + (x * ty - y * tx)
    for j in range(joint_qpos.size):
        joint_out[0, j] = qpos[joint_qpos[j]]
        joint_out[1, j] = qvel[joint_dof[j]]
        joint_out[2, j] = qfrc_actuator[joint_dof[j]]


@compiled
def state_is_sound(
    qpos: FloatArray,
    qvel: FloatArray,
    act: FloatArray,
    warmstart: FloatArray,
    runaway_speed: float,
) -> bool:
    """Whether the state is sound (the fast path of the plant's stability guard).

    Sound: every position, activation and solver warm start finite, every speed below
    ``runaway_speed`` (a NaN speed is not below it).
    """
    sound = True
    for k in range(qvel.size):
        sound &= abs(qvel[k]) < runaway_speed and math.isfinite(warmstart[k])
    for k in range(qpos.size):
        sound &= math.isfinite(qpos[k])
    for k in range(act.size):
        sound &= math.isfinite(act[k])
    return sound


@compiled
def find_falls(
    qpos: FloatArray, root_qpos: IntArray, health: Int8Array, cos_fall_tilt: float, out: BoolArray
) -> bool:
    """Mark robots not yet faulted whose root's up axis tilted beyond the fall angle.

    Args:
        qpos: (nq,) MuJoCo positions.
        root_qpos: (N,) qpos address of each root's free joint.
        health: (N,) health codes; faulted robots are skipped.
        cos_fall_tilt: Cosine of the fall angle.
        out: (N,) written: True where a robot fell.

    Returns:
        Whether any robot fell.
    """
    any_fell = False
    for i in range(root_qpos.size):
        a = root_qpos[i]
        x, y = qpos[a + 4], qpos[a + 5]
        fell = (1.0 - 2.0 * (x * x + y * y)) < cos_fall_tilt and health[i] != _FAULT
        out[i] = fell
        any_fell |= fell
    return any_fell


@compiled
def contact_keys(contact_geom: IntArray, geom_robot: IntArray, n_robots: int) -> IntArray:
    """Sorted, unique ``low · N + high`` keys of the robot pairs with a contact.

    Args:
        contact_geom: (ncon, 2) the geoms of each MuJoCo contact.
        geom_robot: (ngeom,) robot of each geom, −1 for the world.
        n_robots: N.

    Returns:
        (K,) int64 keys, ascending.
    """
    keys = np.empty(contact_geom.shape[0], dtype=np.int64)
    count = 0
    for c in range(contact_geom.shape[0]):
        first = geom_robot[contact_geom[c, 0]]
        second = geom_robot[contact_geom[c, 1]]
        if first >= 0 and second >= 0 and first != second:
            low, high = min(first, second), max(first, second)
            keys[count] = np.int64(low) * n_robots + high
            count += 1
    if count == 0:
        return keys[:0]
    return np.unique(keys[:count])


@compiled
def apply_efforts(
    mode: Int8Array,
    value: FloatArray,
    effort_joint: IntArray,
    effort_actuator: IntArray,
    effort_mode: int,
    ctrl: FloatArray,
) -> None:
    """Effort actuators' controls: a joint's effort where its mode is EFFORT, else 0.

    Args:
        mode: (J,) command modes.
        value: (J,) command values.
        effort_joint: (E,) joints with an effort actuator.
        effort_actuator: (E,) their actuators.
        effort_mode: ``CommandMode.EFFORT``.
        ctrl: (nu,) MuJoCo controls, written at ``effort_actuator``.
    """
    for k in range(effort_joint.size):
        joint = effort_joint[k]
        ctrl[effort_actuator[k]] = value[joint] if mode[joint] == effort_mode else 0.0


@compiled
def snapshot_if_sound(
    qpos: FloatArray,
    qvel: FloatArray,
    act: FloatArray,
    warmstart: FloatArray,
    runaway_speed: float,
    qpos_out: FloatArray,
    qvel_out: FloatArray,
    act_out: FloatArray,
    warmstart_out: FloatArray,
) -> bool:
    """Copy the state a step changes into preallocated buffers, checking it on the way.

    One pass instead of :func:`state_is_sound` and four array copies (the guard's check
    and snapshot before every ``mj_step`` call). The buffers are written whatever the
    outcome; the caller takes a fresh snapshot after repairing an unsound state.

    Returns:
        :func:`state_is_sound` of the state.
    """
    sound = True
    for k in range(qvel.size):
        speed, warm = qvel[k], warmstart[k]
        qvel_out[k] = speed
        warmstart_out[k] = warm
        sound &= abs(speed) < runaway_speed and math.isfinite(warm)
    for k in range(qpos.size):
        position = qpos[k]
        qpos_out[k] = position
        sound &= math.isfinite(position)
    for k in range(act.size):
        activation = act[k]
        act_out[k] = activation
        sound &= math.isfinite(activation)
    return sound


@compiled
def sound_and_falls(
    qpos: FloatArray,
    qvel: FloatArray,
    act: FloatArray,
    warmstart: FloatArray,
    runaway_speed: float,
    root_qpos: IntArray,
    health: Int8Array,
    cos_fall_tilt: float,
    fallen_out: BoolArray,
) -> int:
    """:func:`state_is_sound` and :func:`find_falls` in one call (after every ``mj_step``).

    Returns:
        0: unsound (``fallen_out`` not written: falls are looked for after the repair);
        1: sound, nobody fell; 2: sound and some robot fell (marked in ``fallen_out``).
    """
    if not state_is_sound(qpos, qvel, act, warmstart, runaway_speed):
        return 0
    if find_falls(qpos, root_qpos, health, cos_fall_tilt, fallen_out):
        return 2
    return 1


@compiled
def any_robot_pair(contact_geom: IntArray, geom_robot: IntArray) -> bool:
    """Whether any contact is between two robots (the usual answer, no, without allocating).

    Args:
        contact_geom: (ncon, 2) the geoms of each MuJoCo contact.
        geom_robot: (ngeom,) robot of each geom, −1 for the world.
    """
    for c in range(contact_geom.shape[0]):
        first = geom_robot[contact_geom[c, 0]]
        second = geom_robot[contact_geom[c, 1]]
        if first >= 0 and second >= 0 and first != second:
            return True
    return False
