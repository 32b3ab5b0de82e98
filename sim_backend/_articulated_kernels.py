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
    robots: IntArray,
    joints: IntArray,
    root_out: FloatArray,
    joint_out: FloatArray,
) -> None:
    """The root pose and velocity of a model's robots and their joints' state.

    Args:
        qpos: (nq,) MuJoCo positions.
        qvel: (nv,) MuJoCo velocities.
        qfrc_actuator: (nv,) actuator forces.
        root_qpos: (R,) qpos address of each root's free joint.
        root_dof: (R,) dof address of each root's free joint.
        joint_qpos: (K,) qpos address of each of the model's spec joints.
        joint_dof: (K,) dof address of each of them.
        robots: (R,) the robots' rows in ``root_out`` (their spec indices).
        joints: (K,) the joints' columns in ``joint_out`` (their spec indices).
        root_out: (4, N, 3) written at ``robots``: position (m), roll-pitch-yaw (rad),
            linear velocity (m/s) and angular velocity in the world frame (rad/s).
        joint_out: (3, J) written at ``joints``: joint position, velocity and actuator
            effort.
    """
    for i in range(root_qpos.size):
        a = root_qpos[i]
        row = robots[i]
        root_out[0, row, 0] = qpos[a]
        root_out[0, row, 1] = qpos[a + 1]
        root_out[0, row, 2] = qpos[a + 2]
        w, x, y, z = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
        # Adding 0.0 turns a −0.0 sine into +0.0, so yaw stays in (−π, π].
        root_out[1, row, 0] = math.atan2(2.0 * (w * x + y * z) + 0.0, 1.0 - 2.0 * (x * x + y * y))
        sine_pitch = 2.0 * (w * y - z * x)
        root_out[1, row, 1] = math.asin(min(max(sine_pitch, -1.0), 1.0))
        root_out[1, row, 2] = math.atan2(2.0 * (w * z + x * y) + 0.0, 1.0 - 2.0 * (y * y + z * z))
        d = root_dof[i]
        root_out[2, row, 0] = qvel[d]
        root_out[2, row, 1] = qvel[d + 1]
        root_out[2, row, 2] = qvel[d + 2]
        # Body-frame angular velocity v rotated to the world: v + w t + u × t, t = 2 u × v.
        vx, vy, vz = qvel[d + 3], qvel[d + 4], qvel[d + 5]
        tx = 2.0 * (y * vz - z * vy)
        ty = 2.0 * (z * vx - x * vz)
        tz = 2.0 * (x * vy - y * vx)
        root_out[3, row, 0] = vx + w * tx + (y * tz - z * ty)
        root_out[3, row, 1] = vy + w * ty + (z * tx - x * tz)
        root_out[3, row, 2] = vz + w * tz + (x * ty - y * tx)
    for j in range(joint_qpos.size):
        column = joints[j]
        joint_out[0, column] = qpos[joint_qpos[j]]
        joint_out[1, column] = qvel[joint_dof[j]]
        joint_out[2, column] = qfrc_actuator[joint_dof[j]]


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


# Columns of the robot bounds table (robot_bounds, any_near_across, near_pairs).
_X_MIN, _X_MAX, _Y_MIN, _Y_MAX, _SPEED = range(5)


@compiled
def robot_bounds(
    qvel: FloatArray,
    xpos: FloatArray,
    geom_xpos: FloatArray,
    geom_rbound: FloatArray,
    root_body: IntArray,
    root_dof: IntArray,
    reach_geom: IntArray,
    reach_geom_robot: IntArray,
    robots: IntArray,
    bounds_out: FloatArray,
) -> None:
    """Each robot's horizontal extent and a bound on how fast any of its parts moves.

    The extent is the box, in x and y, of the bounding spheres of the robot's colliding
    geoms; the speed bound is its root's speed plus its root's rotation rate times its
    farthest geom's reach from the root (the joints' own motion is left to the caller's
    margin).

    Args:
        qvel: (nv,) MuJoCo velocities.
        xpos: (nbody, 3) body positions.
        geom_xpos: (ngeom, 3) geom positions.
        geom_rbound: (ngeom,) geom bounding-sphere radii.
        root_body: (R,) each robot's root body.
        root_dof: (R,) dof address of each root's free joint.
        reach_geom: (G,) the colliding geoms of the robots.
        reach_geom_robot: (G,) each one's robot, as a place in ``robots``.
        robots: (R,) the robots' rows in ``bounds_out``.
        bounds_out: (N, 5) written at ``robots``: x min, x max, y min, y max (m) and the
            speed bound (m/s). A robot without colliding geoms gets an empty box at its
            root.
    """
    for i in range(robots.size):
        row = robots[i]
        body = root_body[i]
        bounds_out[row, _X_MIN] = xpos[body, 0]
        bounds_out[row, _X_MAX] = xpos[body, 0]
        bounds_out[row, _Y_MIN] = xpos[body, 1]
        bounds_out[row, _Y_MAX] = xpos[body, 1]
        bounds_out[row, _SPEED] = 0.0
    for k in range(reach_geom.size):
        geom = reach_geom[k]
        i = reach_geom_robot[k]
        row = robots[i]
        radius = geom_rbound[geom]
        x, y = geom_xpos[geom, 0], geom_xpos[geom, 1]
        bounds_out[row, _X_MIN] = min(bounds_out[row, _X_MIN], x - radius)
        bounds_out[row, _X_MAX] = max(bounds_out[row, _X_MAX], x + radius)
        bounds_out[row, _Y_MIN] = min(bounds_out[row, _Y_MIN], y - radius)
        bounds_out[row, _Y_MAX] = max(bounds_out[row, _Y_MAX], y + radius)
        body = root_body[i]
        dx = geom_xpos[geom, 0] - xpos[body, 0]
        dy = geom_xpos[geom, 1] - xpos[body, 1]
        dz = geom_xpos[geom, 2] - xpos[body, 2]
        reach = math.sqrt(dx * dx + dy * dy + dz * dz) + radius
        bounds_out[row, _SPEED] = max(bounds_out[row, _SPEED], reach)
    for i in range(robots.size):
        row = robots[i]
        d = root_dof[i]
        speed = math.sqrt(qvel[d] ** 2 + qvel[d + 1] ** 2 + qvel[d + 2] ** 2)
        rate = math.sqrt(qvel[d + 3] ** 2 + qvel[d + 4] ** 2 + qvel[d + 5] ** 2)
        # Until here the column held the reach. A state that is not finite gives bounds
        # that are not, which the checks take as near everything.
        bounds_out[row, _SPEED] = speed + rate * bounds_out[row, _SPEED]


@compiled(inline=True)
def _bounds_finite(bounds: FloatArray, row: int) -> bool:
    """Whether every entry of a robot's bounds is finite."""
    finite = True
    for column in range(5):
        finite &= math.isfinite(bounds[row, column])
    return finite


@compiled(inline=True)
def _boxes_near(
    bounds: FloatArray, first: int, second: int, horizon_s: float, margin_m: float
) -> bool:
    """Whether two robots' boxes, each grown by its margin over the horizon, overlap."""
    grow_first = margin_m + horizon_s * bounds[first, _SPEED]
    grow_second = margin_m + horizon_s * bounds[second, _SPEED]
    grow = grow_first + grow_second
    apart = (
        bounds[second, _X_MIN] - bounds[first, _X_MAX] > grow
        or bounds[first, _X_MIN] - bounds[second, _X_MAX] > grow
        or bounds[second, _Y_MIN] - bounds[first, _Y_MAX] > grow
        or bounds[first, _Y_MIN] - bounds[second, _Y_MAX] > grow
    )
    return not apart


@compiled
def any_near_across(
    bounds: FloatArray, section_of: IntArray, horizon_s: float, margin_m: float
) -> bool:
    """Whether two robots of different models may come into contact within the horizon.

    Each robot's box (:func:`robot_bounds`) is grown by ``margin_m`` plus its speed bound
    times ``horizon_s``; two robots are near when their grown boxes overlap. A sweep over
    the boxes sorted by their lower x edge, so a large group costs little more than its
    sort.

    Args:
        bounds: (N, 5) the robots' bounds.
        section_of: (N,) the model each robot is in.
        horizon_s: Time ahead (s).
        margin_m: Distance every box is grown by besides its motion (m).
    """
    n = section_of.size
    low = np.empty(n)
    reach = 0.0
    for i in range(n):
        if not _bounds_finite(bounds, i):
            return True  # a robot whose state is not finite may be anywhere
        grow = margin_m + horizon_s * bounds[i, _SPEED]
        low[i] = bounds[i, _X_MIN] - grow
        reach = max(reach, bounds[i, _X_MAX] + grow - low[i])
    order = np.argsort(low)
    for a in range(n):
        first = order[a]
        for b in range(a + 1, n):
            second = order[b]
            if low[second] - low[first] > reach:
                break
            if section_of[first] != section_of[second] and _boxes_near(
                bounds, first, second, horizon_s, margin_m
            ):
                return True
    return False


@compiled
def near_pairs(bounds: FloatArray, horizon_s: float, margin_m: float) -> IntArray:
    """Every pair of robots near each other (:func:`any_near_across`'s test), any models.

    Returns:
        (K, 2) pairs ``i < j``, in no particular order.
    """
    n = bounds.shape[0]
    low = np.empty(n)
    reach = 0.0
    for i in range(n):
        # A robot whose bounds are not finite is near everything: sorted first, and its
        # sweep does not stop.
        if not _bounds_finite(bounds, i):
            low[i] = -math.inf
            continue
        grow = margin_m + horizon_s * bounds[i, _SPEED]
        low[i] = bounds[i, _X_MIN] - grow
        reach = max(reach, bounds[i, _X_MAX] + grow - low[i])
    order = np.argsort(low)
    pairs = np.empty((n * (n - 1) // 2, 2), dtype=np.intp)
    count = 0
    for a in range(n):
        first = order[a]
        for b in range(a + 1, n):
            second = order[b]
            if math.isfinite(low[first]) and low[second] - low[first] > reach:
                break
            if not math.isfinite(low[first]) or _boxes_near(
                bounds, first, second, horizon_s, margin_m
            ):
                pairs[count, 0] = min(first, second)
                pairs[count, 1] = max(first, second)
                count += 1
    return pairs[:count].copy()
