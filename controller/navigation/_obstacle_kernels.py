"""Compiled obstacle-avoidance passes, for :mod:`~herdsman.controller.navigation.obstacles`.

:func:`close_mates` finds the herd mates near contact among the neighbourhoods.
"""

from __future__ import annotations

from herdsman.controller.compiled import compiled, vector_length
from herdsman.controller.hal.types import FloatArray, IntArray


@compiled
def close_mates(
    index: IntArray,
    distance_m: FloatArray,
    velocity: FloatArray,
    radius_m: FloatArray,
    group_rank: IntArray,
    position: FloatArray,
    reading: FloatArray,
    lookahead_s: float,
    probe_cap_m: float,
    clearance_m: float,
    out_robot: IntArray,
    out_them: IntArray,
    out_relative: FloatArray,
) -> int:
    """The (robot, mate) pairs of a neighbourhood that are, or are about to be, near contact.

    For each entry ``b = index[a, j]`` (``-1``: none) of a mate (same ``group_rank``) whose
    position is its reading: the relative probe ``p = (v_a − v_b) · lookahead_s``, shortened to
    ``probe_cap_m`` (as ``obstacles._clip_length``, lengths by
    :func:`~herdsman.controller.compiled.vector_length`), and the gap between the footprints,
    ``d − r_a − r_b``; the pair is kept where ``gap − |p| < clearance_m``. One pass over the
    (N, k) entries, the cheap tests first: a fraction of the cost of numpy passes over every
    pair, for the few pairs kept.

    Args:
        index: (N, k) neighbours, −1 padded.
        distance_m: (N, k) their distances, in metres.
        velocity: (N, 2) velocities, in m/s.
        radius_m: (N,) footprint radii, in metres.
        group_rank: (N,) group of each robot.
        position: (N, 2) the positions navigation uses, in metres.
        reading: (N, 2) the plant's readings: a robot whose position differs has none
            (the controller put it somewhere), and is not there to avoid.
        lookahead_s: Horizon of the probe, in s.
        probe_cap_m: Longest probe, in metres.
        clearance_m: Gap below which a pair is kept, in metres.
        out_robot: (M,) receives the robots of the first M kept pairs.
        out_them: (M,) receives their mates.
        out_relative: (M, 2) receives the probes, in metres.

    Returns:
        The number of pairs kept: if more than M, only the first M were written (the
        caller runs the pass again with room for all).
    """
    n, k = index.shape
    count = 0
    for a in range(n):
        for j in range(k):
            b = index[a, j]
            if b < 0:
                continue
            gap = distance_m[a, j] - radius_m[a] - radius_m[b]
            if gap - probe_cap_m >= clearance_m:  # no probe can bring it within the clearance
                continue
            x = (velocity[a, 0] - velocity[b, 0]) * lookahead_s
            y = (velocity[a, 1] - velocity[b, 1]) * lookahead_s
            length = vector_length(x, y)
            if length > probe_cap_m:
                scale = probe_cap_m / length
                x *= scale
                y *= scale
                length = vector_length(x, y)
            if gap - length >= clearance_m or group_rank[b] != group_rank[a]:
                continue
            if position[b, 0] != reading[b, 0] or position[b, 1] != reading[b, 1]:
                continue  # a stand-in for a reading the controller could not use
            if count < out_robot.size:
                out_robot[count] = a
                out_them[count] = b
                out_relative[count, 0] = x
                out_relative[count, 1] = y
            count += 1
    return count
