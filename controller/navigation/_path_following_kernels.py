"""Compiled path following, for :mod:`~herdsman.controller.navigation.path_following`.

From the robots' projections onto the path to their directions, speeds and track
velocities, in one pass per robot (:func:`follow_path`, :func:`follow_targets`).
"""

from __future__ import annotations

import math
from typing import Any

from numba import prange

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation._path_kernels import (
    SEGMENT_X,
    SEGMENT_Y,
    VERTEX_X,
    VERTEX_Y,
    bring_onto_path,
    locate_one,
    tangent_one,
)
from herdsman.controller.navigation._split_kernels import chunk_rows
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM


@compiled
def follow_path(
    lo: int,
    hi: int,
    position: FloatArray,
    velocity: FloatArray,
    s: FloatArray,
    lateral: FloatArray,
    tangent: FloatArray,
    braking_decel_m_s2: FloatArray,
    lookahead_m: FloatArray,
    return_lead_m: FloatArray,
    half_width_m: float,
    edge_margin_m: float,
    keep_lane: bool,
    lane_limit_m: float,
    nominal_speed_m_s: float,
    wrap: int,
    closed: bool,
    length_m: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
    out_urgency: FloatArray,
    out_outside: BoolArray,
    out_target: FloatArray,
    out_direction: FloatArray,
    out_remaining: FloatArray,
    out_limit: FloatArray,
    out_speed: FloatArray,
    out_along: FloatArray,
    out_across: FloatArray,
) -> bool:
    """``PathFollowing.compute`` after the projection, one robot at a time, in one pass.

    Per robot, the operations of that method's numpy steps in their order: the edge
    urgency and whether the robot is outside; the look-ahead point (:func:`point_at`;
    shifted to the robot's lane, by :func:`tangent_at`'s tangent there, with
    ``keep_lane``); its slide toward the return point where the urgency is positive; then
    :func:`follow_targets`. Robots ``[lo, hi)`` only. ``lookahead_m`` and
    ``return_lead_m`` are (N,), each robot's own.

    Returns:
        False (outputs unusable) if an arc length could not be brought onto the path by
        the fast wrap: the caller then takes the numpy steps, which wrap exactly.
    """
    inner_m = half_width_m - edge_margin_m
    for a in range(lo, hi):
        offset = lateral[a]
        distance = abs(offset)
        if edge_margin_m == 0.0:
            urgency = 1.0 if distance >= half_width_m else 0.0
        else:
            urgency = min(max((distance - inner_m) / edge_margin_m, 0.0), 1.0)
        out_urgency[a] = urgency
        out_outside[a] = distance > half_width_m
        here = s[a]
        on_path, ok = bring_onto_path(here + lookahead_m[a], wrap, length_m)
        if not ok:
            return False
        j, fraction = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        tx = table[j, VERTEX_X] + fraction * table[j, SEGMENT_X]
        ty = table[j, VERTEX_Y] + fraction * table[j, SEGMENT_Y]
        if keep_lane:
            lane = min(max(offset, -lane_limit_m), lane_limit_m)
            ux, uy = tangent_one(table, j, fraction)
            tx -= uy * lane
            ty += ux * lane
        if urgency > 0.0:
            on_path, ok = bring_onto_path(here + return_lead_m[a], wrap, length_m)
            if not ok:
                return False
            j, fraction = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
            back_x = table[j, VERTEX_X] + fraction * table[j, SEGMENT_X]
            back_y = table[j, VERTEX_Y] + fraction * table[j, SEGMENT_Y]
            tx = (1.0 - urgency) * tx + urgency * back_x
            ty = (1.0 - urgency) * ty + urgency * back_y
        out_target[a, 0] = tx
        out_target[a, 1] = ty
    follow_targets(
        lo,
        hi,
        out_target,
        position,
        tangent,
        velocity,
        s,
        braking_decel_m_s2,
        closed,
        length_m,
        nominal_speed_m_s,
        out_direction,
        out_remaining,
        out_limit,
        out_speed,
        out_along,
        out_across,
    )
    return True


@compiled(parallel=True)
def follow_path_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`follow_path` over robots ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        failed += 0 if follow_path(lo, hi, *args) else 1
    return failed == 0


@compiled
def follow_targets(
    lo: int,
    hi: int,
    target: FloatArray,
    position: FloatArray,
    tangent: FloatArray,
    velocity: FloatArray,
    s: FloatArray,
    braking_decel_m_s2: FloatArray,
    closed: bool,
    length_m: float,
    nominal_speed_m_s: float,
    out_direction: FloatArray,
    out_remaining: FloatArray,
    out_limit: FloatArray,
    out_speed: FloatArray,
    out_along: FloatArray,
    out_across: FloatArray,
) -> None:
    """The per-robot arithmetic of ``PathFollowing.compute`` after the targets, in one pass.

    Per robot: the unit vector to the target (the tangent where the robot stands within
    ``MIN_VECTOR_NORM`` of it); the arc length left and the braking profile
    ``sqrt(2 · a_brake · remaining)`` on an open path (``inf`` on a closed one); the
    speed ``min(nominal, limit)``; the velocity's components along and across the tangent.

    Args:
        lo: First robot computed.
        hi: One past the last robot computed.
        target: (N, 2) each robot's target point.
        position: (N, 2) robot positions.
        tangent: (N, 2) unit path tangents at the projections.
        velocity: (N, 2) robot velocities.
        s: (N,) arc lengths of the projections.
        braking_decel_m_s2: (N,) braking decelerations (> 0).
        closed: Whether the path is closed.
        length_m: The path's length.
        nominal_speed_m_s: The nominal speed.
        out_direction: (N, 2) receives the unit directions.
        out_remaining: (N,) receives the arc length left.
        out_limit: (N,) receives the braking profile.
        out_speed: (N,) receives the speeds.
        out_along: (N,) receives the along-track velocities.
        out_across: (N,) receives the lateral velocities (positive to the left).
    """
    for a in range(lo, hi):
        tx = target[a, 0] - position[a, 0]
        ty = target[a, 1] - position[a, 1]
        distance = math.sqrt(tx**2 + ty**2)
        ux = tangent[a, 0]
        uy = tangent[a, 1]
        if distance >= MIN_VECTOR_NORM:
            out_direction[a, 0] = tx / distance
            out_direction[a, 1] = ty / distance
        else:
            out_direction[a, 0] = ux
            out_direction[a, 1] = uy
        if closed:
            remaining = math.inf
            limit = math.inf
        else:
            remaining = max(length_m - s[a], 0.0)
            limit = math.sqrt(2.0 * braking_decel_m_s2[a] * remaining)
        out_remaining[a] = remaining
        out_limit[a] = limit
        out_speed[a] = min(nominal_speed_m_s, limit)
        vx = velocity[a, 0]
        vy = velocity[a, 1]
        out_along[a] = vx * ux + vy * uy
        out_across[a] = ux * vy - uy * vx
