"""Compiled path queries, for :class:`~herdsman.controller.navigation.path.CatmullRomPath`.

Arc-length lookups (:func:`locate`, :func:`point_at`, :func:`tangent_at`), projection hints
(:func:`hint_segments`) and the projection of points onto the path (:func:`project`), over
a table holding one row per segment (the ``VERTEX_*`` … ``SEGMENT_END_S`` columns).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from numba import prange

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation._split_kernels import chunk_rows

ArcLengthKernel = Callable[..., bool]
"""A compiled query over arc lengths (:func:`point_at`, :func:`tangent_at`):
``(s, wrap, length_m, table, bucket_per_m, bucket_segment, buckets_exact, *outputs)``;
:func:`locate` takes a row range ``(lo, hi)`` before these."""

# Columns of a path's segment table (one row per dense sample; the segment columns of the
# last row are padding). One row holds everything a query reads about a segment, so a
# query touches one or two cache lines per segment instead of one per quantity.
VERTEX_X: Final = 0
VERTEX_Y: Final = 1
VERTEX_Z: Final = 2
SEGMENT_X: Final = 3
SEGMENT_Y: Final = 4
SEGMENT_Z: Final = 5
SEGMENT_LENGTH: Final = 6
INVERSE_LENGTH_SQ: Final = 7
TANGENT_X: Final = 8
TANGENT_Y: Final = 9
DIRECTION_X: Final = 10
DIRECTION_Y: Final = 11
SAMPLE_S: Final = 12
SEGMENT_START_S: Final = 13  # −inf for the first segment, so a step back stops there
SEGMENT_END_S: Final = 14  # +inf for the last
N_COLUMNS: Final = 15

# How the arc-length queries bring arc lengths onto the path.
WRAP_NONE: Final = 0  # already wrapped or clamped
WRAP_CLOSED: Final = 1  # modulo the length (fast form; gives up where it cannot, see wrap_s)
WRAP_OPEN: Final = 2  # clamped to [0, length]

# Below this a direction vector has no usable direction (the path module's constant).
_MIN_VECTOR_NORM: Final = 1e-12


@compiled
def wrap_closed(s: FloatArray, length_m: float, out: FloatArray) -> bool:
    """Arc lengths modulo a closed path's length, the fast form of ``CatmullRomPath.wrap_s``.

    Args:
        s: (n,) arc lengths, in metres.
        length_m: The path's length, in metres.
        out: (n,) receives the wrapped arc lengths.

    Returns:
        False if some result falls outside [0, length) (huge or non-finite input): the
        caller then applies the exact ``np.mod`` to the whole array.
    """
    inside = True
    for m in range(s.size):
        out[m], ok = bring_onto_path(s[m], WRAP_CLOSED, length_m)
        inside &= ok
    return inside


@compiled(inline=True)
def locate_one(
    s: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
) -> tuple[int, float]:
    """Polyline segment and fraction along it of one wrapped arc length (see _locate)."""
    bucket = min(int(s * bucket_per_m), bucket_segment.size - 1)
    segment = bucket_segment[bucket]
    while True:
        segment += 1 if s >= table[segment, SEGMENT_END_S] else 0
        segment -= 1 if s < table[segment, SEGMENT_START_S] else 0
        if buckets_exact or not (
            s >= table[segment, SEGMENT_END_S] or s < table[segment, SEGMENT_START_S]
        ):
            break
    fraction = (s - table[segment, SAMPLE_S]) / table[segment, SEGMENT_LENGTH]
    return segment, min(max(fraction, 0.0), 1.0)


@compiled(inline=True)
def bring_onto_path(s: float, wrap: int, length_m: float) -> tuple[float, bool]:
    """One arc length wrapped (closed) or clamped (open); False if it needs the fallback.

    ``s − L·floor(s/L)`` is several times faster than ``np.mod``; the corrections keep
    rounding inside [0, L), e.g. a tiny negative s that would round up to exactly L. They
    add ``L · 0.0`` where no correction is due, as the vectorised form did, so even the
    sign of a zero is the same.
    """
    if wrap == WRAP_CLOSED:
        wrapped = s - length_m * np.floor(s * (1.0 / length_m))
        wrapped -= length_m * (1.0 if wrapped >= length_m else 0.0)
        wrapped += length_m * (1.0 if wrapped < 0.0 else 0.0)
        return wrapped, wrapped >= 0.0 and wrapped < length_m
    if wrap == WRAP_OPEN:
        return min(max(s, 0.0), length_m), math.isfinite(s)
    return s, math.isfinite(s)


@compiled
def locate(
    lo: int,
    hi: int,
    s: FloatArray,
    wrap: int,
    length_m: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
    out_segment: IntArray,
    out_fraction: FloatArray,
) -> bool:
    """Polyline segment and fraction along it of arc lengths ``[lo, hi)``.

    Returns False (outputs unusable) if one could not be brought onto the path: the caller
    then wraps exactly, or raises.
    """
    for m in range(lo, hi):
        on_path, ok = bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        segment, fraction = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out_segment[m] = segment
        out_fraction[m] = fraction
    return True


@compiled(parallel=True)
def locate_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`locate` over arc lengths ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        failed += 0 if locate(lo, hi, *args) else 1
    return failed == 0


@compiled
def point_at(
    s: FloatArray,
    wrap: int,
    length_m: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
    out: FloatArray,
) -> bool:
    """(n, 3) polyline points at arc lengths ``s``; False as for :func:`locate`."""
    for m in range(s.size):
        on_path, ok = bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        j, fraction = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out[m, 0] = table[j, VERTEX_X] + fraction * table[j, SEGMENT_X]
        out[m, 1] = table[j, VERTEX_Y] + fraction * table[j, SEGMENT_Y]
        out[m, 2] = table[j, VERTEX_Z] + fraction * table[j, SEGMENT_Z]
    return True


@compiled(inline=True)
def tangent_one(table: FloatArray, j: int, fraction: float) -> tuple[float, float]:
    """The exact tangents at the segment's two samples, interpolated and renormalised."""
    tx = table[j, TANGENT_X] + fraction * (table[j + 1, TANGENT_X] - table[j, TANGENT_X])
    ty = table[j, TANGENT_Y] + fraction * (table[j + 1, TANGENT_Y] - table[j, TANGENT_Y])
    norm = math.sqrt(tx * tx + ty * ty)
    if norm > _MIN_VECTOR_NORM:
        return tx / norm, ty / norm
    # Only round-off can get here (the centripetal spline has no cusps): the chord.
    return float(table[j, DIRECTION_X]), float(table[j, DIRECTION_Y])


@compiled
def tangent_at(
    s: FloatArray,
    wrap: int,
    length_m: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
    out: FloatArray,
) -> bool:
    """(n, 2) unit tangents at arc lengths ``s``; False as for :func:`locate`."""
    for m in range(s.size):
        on_path, ok = bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        j, fraction = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out[m, 0], out[m, 1] = tangent_one(table, j, fraction)
    return True


@compiled(inline=True)
def _foot_one(table: FloatArray, j: int, x: float, y: float) -> float:
    """Where on segment j the interpolated tangent is perpendicular to the offset.

    The root of ``a t² − q t + c = 0`` near ``c / q`` in the form that stays exact as
    ``a → 0`` (see ``CatmullRomPath._feet``); unclipped: outside [0, 1] the foot is on a
    neighbour.
    """
    ex = table[j, SEGMENT_X]
    ey = table[j, SEGMENT_Y]
    tx0 = table[j, TANGENT_X]
    ty0 = table[j, TANGENT_Y]
    bx = table[j + 1, TANGENT_X] - tx0
    by = table[j + 1, TANGENT_Y] - ty0
    wx = x - table[j, VERTEX_X]
    wy = y - table[j, VERTEX_Y]
    a = -(ex * bx + ey * by)
    q = (ex * tx0 + ey * ty0) - (wx * bx + wy * by)
    c = wx * tx0 + wy * ty0
    denominator = q + math.sqrt(max(q * q - 4.0 * a * c, 0.0))
    # Beyond the bend's centre of curvature (q ≤ 0) the plain projection is used.
    if denominator > 1e-12 * table[j, SEGMENT_LENGTH]:
        return float(2.0 * c / denominator)
    return float((wx * ex + wy * ey) * table[j, INVERSE_LENGTH_SQ])


PROJECTION_FALLBACK: Final = -1.0
"""What :func:`project` returns when a point is not finite (its outputs are unusable);
a distance is never negative."""

NO_START: Final = -1
"""A walk's start segment meaning "no start": the point has no hint (see :func:`project`)."""


@compiled
def hint_segments(
    lo: int,
    hi: int,
    hint: FloatArray,
    wrap: int,
    length_m: float,
    table: FloatArray,
    bucket_per_m: float,
    bucket_segment: IntArray,
    buckets_exact: bool,
    out_segment: IntArray,
) -> bool:
    """Segment each hinted walk of hints ``[lo, hi)`` starts from, in one pass.

    The segment of each hint as :func:`locate` finds it, and :data:`NO_START` where the
    hint is not finite (no hint): the finiteness test of the hints is folded in here
    instead of numpy passes before. A pass of its own rather than fused into
    :func:`project`: measured, the two passes are faster than one fused (the walk's
    branches keep the processor from overlapping the table look-ups of many hints).

    Returns:
        False (outputs unusable) if a finite hint could not be brought onto the path by
        the fast wrap: the caller then wraps exactly (see ``CatmullRomPath._locate``).
    """
    for m in range(lo, hi):
        h = hint[m]
        if not math.isfinite(h):
            out_segment[m] = NO_START
            continue
        on_path, ok = bring_onto_path(h, wrap, length_m)
        if not ok:
            return False
        segment, _ = locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out_segment[m] = segment
    return True


@compiled(parallel=True)
def hint_segments_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`hint_segments` over hints ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        failed += 0 if hint_segments(lo, hi, *args) else 1
    return failed == 0


@compiled
def project(
    lo: int,
    hi: int,
    points: FloatArray,
    start_segment: IntArray,
    max_steps: int,
    closed: bool,
    length_m: float,
    table: FloatArray,
    before: IntArray,
    after: IntArray,
    out_s: FloatArray,
    out_lateral: FloatArray,
    out_closest: FloatArray,
    out_tangent: FloatArray,
    out_distance: FloatArray,
) -> float:
    """Walk from each start segment to the nearest local minimum, then project there.

    Per point, exactly the steps of ``CatmullRomPath._walk`` followed by ``_feet`` (see
    there): step to the neighbouring segment while the point projects off the current
    one's end toward it, stop inside a segment, where steps reverse, at an open path's end
    or after ``max_steps``; then the foot on that segment or the neighbour it leads to.
    Points ``[lo, hi)`` of the (n, 2) ``points`` only, read in place (any strides).

    A point whose start is :data:`NO_START` (no hint) gets an infinite distance, so the
    global search replaces its row (its other outputs are NaN until then). The walk's
    body is written out here rather than in an inlined helper: measured, a helper taking
    this many arrays made the pass several times slower.

    Returns:
        The largest distance of a point from its foot (+inf if a point has no start, 0
        for no points), so the caller looks for points beyond the half width only if
        there are any (a running maximum costs the pass far less than a count); or
        :data:`PROJECTION_FALLBACK` (outputs unusable) if a point is not finite, which
        spares the caller a numpy pass over the points.
    """
    farthest_m = 0.0
    for m in range(lo, hi):
        px = points[m, 0]
        py = points[m, 1]
        if not (math.isfinite(px) and math.isfinite(py)):
            return PROJECTION_FALLBACK
        j = start_segment[m]
        if j == NO_START:
            out_s[m] = math.nan
            out_lateral[m] = math.nan
            out_closest[m, 0] = math.nan
            out_closest[m, 1] = math.nan
            out_tangent[m, 0] = math.nan
            out_tangent[m, 1] = math.nan
            out_distance[m] = math.inf
            farthest_m = math.inf
            continue
        previous = 0
        for taken in range(max_steps + 1):
            raw = (
                (px - table[j, VERTEX_X]) * table[j, SEGMENT_X]
                + (py - table[j, VERTEX_Y]) * table[j, SEGMENT_Y]
            ) * table[j, INVERSE_LENGTH_SQ]
            step = (1 if raw > 1.0 else 0) - (1 if raw < 0.0 else 0)
            target = j if step == 0 else (after[j] if step > 0 else before[j])
            if not closed:
                step = target - j  # an open path's end segments have no neighbour outward
            done = step == 0 or (taken > 0 and step == -previous)
            if taken == max_steps or done:
                break
            j = target
            previous = step
        t = _foot_one(table, j, px, py)
        if t < 0.0 and before[j] != j:
            j = before[j]
            t = _foot_one(table, j, px, py)
        elif t > 1.0 and after[j] != j:
            j = after[j]
            t = _foot_one(table, j, px, py)
        t = min(max(t, 0.0), 1.0)
        cx = table[j, VERTEX_X] + t * table[j, SEGMENT_X]
        cy = table[j, VERTEX_Y] + t * table[j, SEGMENT_Y]
        s = table[j, SAMPLE_S] + t * table[j, SEGMENT_LENGTH]
        if closed:
            s -= length_m * (1.0 if s >= length_m else 0.0)
        tx, ty = tangent_one(table, j, t)
        ox = px - cx
        oy = py - cy
        distance = math.sqrt(ox * ox + oy * oy)
        out_s[m] = s
        out_lateral[m] = tx * oy - ty * ox
        out_closest[m, 0] = cx
        out_closest[m, 1] = cy
        out_tangent[m, 0] = tx
        out_tangent[m, 1] = ty
        out_distance[m] = distance
        farthest_m = max(farthest_m, distance)
    return farthest_m


@compiled(parallel=True)
def project_split(chunks: int, n: int, *args: Any) -> float:
    """:func:`project` over robots ``[0, n)`` in ``chunks`` chunks: the same result."""
    farthest_m = np.empty(chunks)
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        farthest_m[chunk] = project(lo, hi, *args)
    if (farthest_m < 0.0).any():
        return PROJECTION_FALLBACK
    return float(farthest_m.max())
