"""Compiled neighbour search over a cell list, for ``navigation.neighbours``.

Robots are sorted into square cells (:func:`build_cell_list`, cells sized by
:func:`choose_cell_size`); :func:`search_cells` finds each robot's k nearest visible
neighbours by a ring walk over the cells around it: rings of cells at Chebyshev distance
0, 1, 2, … from the robot's cell, nearest first, until no unsearched cell can hold a closer
robot. The walk's pieces (:func:`start_ring_walk`, :func:`advance_fingers`,
:func:`ring_spans`, :func:`outside_rings_m`, :func:`rings_cover_all`) and the best-k
insertion (:func:`insert_nearest`) are shared with the candidate lists of
``_candidate_kernels``.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np
from numba import prange

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation._split_kernels import chunk_rows

MAX_CELLS_PER_AXIS: Final = 1 << 30
"""The caller keeps cells at least (group span) / this wide, so cell numbers fit an int64."""

# Counting sorts over rows and columns are used while there are at most this many of them
# per robot (plus a floor for small groups), so their tables stay O(N).
_DENSE_ENTRIES_PER_ROBOT: Final = 4
_DENSE_MIN_ENTRIES: Final = 4096
# Cells are about this multiple of the expected distance of a robot's k-th nearest
# neighbour (see choose_cell_size), and never finer than the view radius over this.
_CELL_PER_KTH_DISTANCE: Final = 1.2
_MAX_SUBDIVISIONS: Final = 8
# Fibonacci hashing multiplier (2**64 / golden ratio): spreads consecutive cell numbers
# over the whole table.
_HASH_MULTIPLIER: Final = np.uint64(0x9E3779B97F4A7C15)


@compiled
def choose_cell_size(
    x: FloatArray, y: FloatArray, k_effective: float, view_radius_m: float
) -> float:
    """Cell side for :func:`search_cells`: about the distance of the k-th neighbour.

    Cells as wide as the view radius make each robot test every robot within about 1.5
    view radii; when neighbours are much closer than the view radius that is far more
    candidates than the k needed, and cells that small would cost empty cells where the
    group is sparse. So the density a robot sees is measured first: robots are counted
    per cell of side ``view_radius_m`` (in a hashed table, O(N) whatever the spread;
    collisions only overestimate the density), the mean count of a robot's own cell gives
    the density ``ρ``, and the k-th nearest neighbour is expected at ``√(k / (π ρ))``.
    The cell is the view radius divided by a whole number from 1 to 8, so that the rings
    of cells searched end exactly at the view radius.

    Args:
        x: (N,) finite positions x, in metres (N ≥ 2).
        y: (N,) finite positions y, in metres.
        k_effective: Neighbours wanted, divided by the fraction of the full circle the
            field of view covers.
        view_radius_m: Largest visible distance, in metres.

    Returns:
        The cell side, in metres, at least the group's span over ``MAX_CELLS_PER_AXIS``.
    """
    n = x.size
    x_min = x.min()
    y_min = y.min()
    span_m = max(x.max() - x_min, y.max() - y_min)
    smallest_m = span_m / MAX_CELLS_PER_AXIS
    coarse_m = max(view_radius_m, smallest_m)
    bits = 4
    while (1 << bits) < 2 * n:
        bits += 1
    count = np.zeros(1 << bits, dtype=np.intp)
    inverse = 1.0 / coarse_m
    rows = np.intp(math.floor((y.max() - y_min) * inverse)) + 1
    for i in range(n):
        cell = np.intp(math.floor((x[i] - x_min) * inverse)) * rows + np.intp(
            math.floor((y[i] - y_min) * inverse)
        )
        slot = np.intp((np.uint64(cell) * _HASH_MULTIPLIER) >> np.uint64(64 - bits))
        count[slot] += 1
    crowding = 0.0  # Σ over robots of the robots in its cell, itself included
    for robots_in_cell in count:
        crowding += float(robots_in_cell) ** 2
    # ρ = crowding / (N · coarse²), so √(k / (π ρ)) is coarse · √(k N / (π crowding)):
    # written so, no square of a huge cell can overflow.
    kth_distance_m = coarse_m * math.sqrt(k_effective * n / (math.pi * crowding))
    subdivisions = round(view_radius_m / (_CELL_PER_KTH_DISTANCE * kth_distance_m))
    subdivisions = min(max(subdivisions, 1), _MAX_SUBDIVISIONS)
    # A hair wider than radius / subdivisions, so that the rings searched cover the radius
    # with room for the rounding slack of the stopping test.
    return float(max(view_radius_m / subdivisions * (1.0 + 2.0**-20), smallest_m))


@compiled
def _counting_sort(key: IntArray, n_keys: int, order: IntArray) -> None:
    """Stable counting sort: reorders ``order`` by ``key[order]``; keys in [0, n_keys)."""
    start = np.zeros(n_keys + 1, dtype=np.intp)
    for i in range(order.size):
        start[key[order[i]] + 1] += 1
    for c in range(n_keys):
        start[c + 1] += start[c]
    sorted_order = np.empty_like(order)
    for i in range(order.size):
        c = key[order[i]]
        sorted_order[start[c]] = order[i]
        start[c] += 1
    order[:] = sorted_order


@compiled
def build_cell_list(
    x: FloatArray, y: FloatArray, cell_m: float
) -> tuple[IntArray, FloatArray, FloatArray, IntArray, IntArray, int]:
    """Sort robots into square cells of side ``cell_m``, column by column, in O(N) memory.

    Cells are numbered ``a · n_y + b`` (``a``, ``b`` the cell's column and row, counted
    from the group's lower-left corner). Robots are sorted by row and then, stably, by
    column (a radix sort of two counting sorts, O(N + columns + rows); a merge sort when a
    group spread over a huge area has too many of either), so they end up by cell number
    and, inside a cell, by increasing index (the deterministic tie-break relies on it).
    Only occupied cells are kept, so memory is O(N) however the group is spread (a long
    course, groups far apart), which a table of every cell of the bounding box is not.

    Args:
        x: (N,) finite positions x, in metres (N ≥ 1).
        y: (N,) finite positions y, in metres.
        cell_m: Cell side, in metres, at least the span over ``MAX_CELLS_PER_AXIS``.

    Returns:
        ``(order, fraction_x, fraction_y, cell_key, cell_start, n_y)``: the robots in cell
        order; their positions in cell units in that order (a robot's cell is their
        floor); the numbers of the occupied cells, increasing; the first position in
        ``order`` of each occupied cell, with N appended; and the number of rows.
    """
    n = x.size
    x_min = x.min()
    y_min = y.min()
    inverse = 1.0 / cell_m
    fraction_x = np.empty(n)
    fraction_y = np.empty(n)
    column = np.empty(n, dtype=np.intp)
    row = np.empty(n, dtype=np.intp)
    for i in range(n):
        fraction_x[i] = (x[i] - x_min) * inverse
        fraction_y[i] = (y[i] - y_min) * inverse
        column[i] = math.floor(fraction_x[i])
        row[i] = math.floor(fraction_y[i])
    n_x = column.max() + 1
    n_y = row.max() + 1
    cell = column * n_y + row
    limit = max(_DENSE_ENTRIES_PER_ROBOT * n, _DENSE_MIN_ENTRIES)
    if n_x <= limit and n_y <= limit:
        order = np.arange(n)
        _counting_sort(row, n_y, order)  # least significant digit first: a radix sort
        _counting_sort(column, n_x, order)
    else:
        order = np.argsort(cell, kind="mergesort")
    sorted_cell = cell[order]
    n_occupied = 1
    for p in range(1, n):
        n_occupied += sorted_cell[p] != sorted_cell[p - 1]
    cell_key = np.empty(n_occupied, dtype=np.intp)
    cell_start = np.empty(n_occupied + 1, dtype=np.intp)
    m = 0
    for p in range(n):
        if p == 0 or sorted_cell[p] != sorted_cell[p - 1]:
            cell_key[m] = sorted_cell[p]
            cell_start[m] = p
            m += 1
    cell_start[n_occupied] = n
    return order, fraction_x[order], fraction_y[order], cell_key, cell_start, n_y


@compiled(inline=True)
def cells_between(
    cell_key: IntArray, cell_start: IntArray, finger: int, first_cell: int, last_cell: int
) -> tuple[int, int]:
    """Positions in cell order of the robots in cells ``first_cell…last_cell``.

    Scans forward from ``finger``, an occupied cell at or before ``first_cell``: the
    caller keeps one such finger per column near the robot, so this takes a few steps.
    """
    begin = finger
    while begin < cell_key.size and cell_key[begin] < first_cell:
        begin += 1
    end = begin
    while end < cell_key.size and cell_key[end] <= last_cell:
        end += 1
    return cell_start[begin], cell_start[end]


@compiled(inline=True)
def start_ring_walk(
    first: int,
    fraction_x: FloatArray,
    fraction_y: FloatArray,
    cell_key: IntArray,
    n_y: int,
    max_ring: int,
) -> tuple[IntArray, IntArray, IntArray]:
    """The scratch of a ring walk over the positions from ``first`` on (in cell order).

    The fingers: one per column offset ``da`` in ``[−max_ring, max_ring]``, the first
    occupied cell at or after row ``cj − max_ring`` of column ``ci + da``. Robots come in
    cell order, so the fingers only move forward (:func:`advance_fingers`): finding a
    robot's cells is a sweep, not a search. A walk that starts at a later position (a chunk
    of robots on another thread) starts each finger where a sweep from position 0 would
    have left it.

    Returns:
        ``(finger, span_begin, span_stop)``: the fingers, and room for the runs of cells of
        one ring (:func:`ring_spans`).
    """
    finger = np.zeros(2 * max_ring + 1, dtype=np.intp)
    if first > 0:
        ci = math.floor(fraction_x[first])
        cj = math.floor(fraction_y[first])
        for offset in range(finger.size):
            target = (ci + offset - max_ring) * n_y + cj - max_ring
            finger[offset] = np.searchsorted(cell_key, target)
    span_begin = np.empty(4 * max_ring + 2, dtype=np.intp)
    span_stop = np.empty(4 * max_ring + 2, dtype=np.intp)
    return finger, span_begin, span_stop


@compiled(inline=True)
def advance_fingers(
    ci: int, cj: int, cell_key: IntArray, n_y: int, max_ring: int, finger: IntArray
) -> None:
    """Move the fingers (:func:`start_ring_walk`) forward to a robot in cell ``(ci, cj)``."""
    for offset in range(finger.size):
        target = (ci + offset - max_ring) * n_y + cj - max_ring
        while finger[offset] < cell_key.size and cell_key[finger[offset]] < target:
            finger[offset] += 1


@compiled(inline=True)
def ring_spans(
    ring: int,
    ci: int,
    cj: int,
    max_a: int,
    max_b: int,
    n_y: int,
    cell_key: IntArray,
    cell_start: IntArray,
    finger: IntArray,
    max_ring: int,
    out_begin: IntArray,
    out_stop: IntArray,
) -> int:
    """The robots in the cells that ring ``ring`` around cell ``(ci, cj)`` adds to the walk.

    Ring r holds the cells at Chebyshev distance r from the robot's cell. Its first and
    last columns are new in full; in between, only its bottom and top cells are. The robots
    of each new run of cells of one column are positions ``out_begin[s]…out_stop[s] − 1``
    in cell order, in the walk's order (columns left to right, bottom before top).

    Args:
        ring: The ring, from 0.
        ci: Column of the robot's cell.
        cj: Row of the robot's cell.
        max_a: Last occupied column.
        max_b: Last row.
        n_y: Number of rows.
        cell_key: Numbers of the occupied cells, increasing.
        cell_start: First position of each occupied cell, N appended.
        finger: The fingers, advanced to the robot (:func:`advance_fingers`).
        max_ring: The largest ring of the walk (the fingers' reach).
        out_begin: (at least 4·ring + 2,) receives the first position of each run.
        out_stop: Likewise, one past the last.

    Returns:
        The number of runs written.
    """
    low_a = ci - ring
    high_a = ci + ring
    low_b = cj - ring
    high_b = cj + ring
    spans = 0
    for a in range(max(low_a, 0), min(high_a, max_a) + 1):
        full = a in (low_a, high_a)
        for part in range(1 if full else 2):
            if full:
                first_b = max(low_b, 0)
                last_b = min(high_b, max_b)
            else:
                first_b = low_b if part == 0 else high_b
                last_b = first_b
                if first_b < 0 or first_b > max_b:
                    continue
            begin, stop = cells_between(
                cell_key,
                cell_start,
                finger[a - ci + max_ring],
                a * n_y + first_b,
                a * n_y + last_b,
            )
            out_begin[spans] = begin
            out_stop[spans] = stop
            spans += 1
    return spans


@compiled(inline=True)
def outside_rings_m(
    x_cells: float, y_cells: float, ci: int, cj: int, ring: int, cell_m: float, slack_m: float
) -> float:
    """Distance from a robot to the nearest point outside rings ``0…ring`` around its cell.

    That is the distance to the border of the (2·ring + 1)² block of cells around it, less
    ``slack_m`` (more than the rounding of the robot's cell and of the cell borders).
    """
    return (
        min(
            x_cells - (ci - ring),
            ci + ring + 1 - x_cells,
            y_cells - (cj - ring),
            cj + ring + 1 - y_cells,
        )
        * cell_m
        - slack_m
    )


@compiled(inline=True)
def rings_cover_all(ci: int, cj: int, ring: int, max_a: int, max_b: int) -> bool:
    """Whether rings ``0…ring`` around cell ``(ci, cj)`` hold every occupied cell."""
    return ci - ring <= 0 and cj - ring <= 0 and ci + ring >= max_a and cj + ring >= max_b


@compiled(inline=True)
def insert_nearest(
    d: float, j: int, count: int, best_distance: FloatArray, best_index: IntArray
) -> int:
    """Insert neighbour ``j`` at distance ``d`` into a robot's best so far.

    The best (at most ``best_distance.size``) are kept sorted by (distance, index); with
    all places taken, the last one gives way (the caller only offers a neighbour that beats
    it).

    Returns:
        How many of the best are now held.
    """
    if count < best_distance.size:
        position = count
        count += 1
    else:
        position = count - 1
    while position > 0:
        before = best_distance[position - 1]
        if before < d or (before == d and best_index[position - 1] < j):
            break
        best_distance[position] = before
        best_index[position] = best_index[position - 1]
        position -= 1
    best_distance[position] = d
    best_index[position] = j
    return count


@compiled(inline=True)
def _visible_hints(
    i: int,
    xi: float,
    yi: float,
    fxi: float,
    fyi: float,
    x: FloatArray,
    y: FloatArray,
    hint: IntArray,
    limited_view: bool,
    cos_half_fov: float,
    view_radius_m: float,
    radius_sq: float,
    loose: float,
    best_distance: FloatArray,
    best_index: IntArray,
) -> tuple[int, float, int, float]:
    """Robot i's best so far from its hinted robots, with the tests of :func:`search_cells`.

    Hints (row i of ``hint``) are robot indices, any of them: −1, i itself and indices
    outside ``[0, N)`` are skipped; repeated ones are taken once. Every hint passing the
    visibility tests is a robot i sees now, at the distance the search computes.

    Returns:
        ``(count, worst, worst_index, limit_sq)``: how many of the best are held, the
        k-th best distance and its robot (inf and −1 below k), and the squared-distance
        screen that goes with it.
    """
    k = best_distance.size
    n = x.size
    count = 0
    worst = np.inf
    worst_index = -1
    limit_sq = radius_sq
    for h in range(hint.shape[1]):
        j = hint[i, h]
        if j < 0 or j >= n or j == i:
            continue
        dx = x[j] - xi
        dy = y[j] - yi
        d_sq = dx * dx + dy * dy
        if d_sq > limit_sq:
            continue
        d = math.sqrt(d_sq)
        if d > view_radius_m or d > worst or (d == worst and j > worst_index):
            continue
        if limited_view and dx * fxi + dy * fyi < cos_half_fov * d - 1e-12:
            continue
        held = False
        for m in range(count):
            held |= best_index[m] == j
        if held:
            continue
        count = insert_nearest(d, j, count, best_distance, best_index)
        if count == k:
            worst = best_distance[k - 1]
            worst_index = best_index[k - 1]
            limit_sq = min(radius_sq, worst * worst * loose)
    return count, worst, worst_index, limit_sq


@compiled
def search_cells(
    first: int,
    end: int,
    order: IntArray,
    fraction_x: FloatArray,
    fraction_y: FloatArray,
    cell_key: IntArray,
    cell_start: IntArray,
    n_y: int,
    sorted_x: FloatArray,
    sorted_y: FloatArray,
    forward_x: FloatArray,
    forward_y: FloatArray,
    limited_view: bool,
    cos_half_fov: float,
    active: BoolArray,
    view_radius_m: float,
    cell_m: float,
    x: FloatArray,
    y: FloatArray,
    hint: IntArray,
    out_index: IntArray,
    out_distance: FloatArray,
) -> None:
    """The k nearest visible neighbours of the robots at positions ``first…end − 1``.

    Robots are sorted into a cell list (:func:`build_cell_list`, cells sized by
    :func:`choose_cell_size`). For each robot, rings of cells (Chebyshev distance 0, 1,
    2, … from its cell) are searched until the nearest point outside the rings searched
    so far is beyond the view radius, or beyond the k-th best distance found. A robot's
    own cell comes first and its members in increasing index order, so a crowd of
    coincident robots costs O(k) per robot, not O(N): once k neighbours at distance 0 are
    found, nothing can displace them (an equal distance loses to a lower index).

    With hints (``hint``: a few robots per robot, typically its neighbours at the
    previous update), a robot first tests its hinted robots. When k of them are visible
    and the k-th is at a distance ``w > 0``, the robot's answer lies within ``w``: only
    the cells the square of half-width ``w`` (plus the rounding slack) overlaps are
    searched, in one run of cells per column, and robots already held are skipped. That
    is a few cells instead of a ring walk's two or three rings (a robot's neighbours move
    little between updates). Otherwise the ring walk runs as without hints. The answer
    does not depend on the hints: they only bound where it is.

    The visibility tests are those of the O(N²) reference, operation for operation:
    ``d = sqrt(dx² + dy²) ≤ view_radius_m`` and, with a limited view,
    ``dx·fx + dy·fy ≥ cos(fov/2)·d − 1e-12``; neighbours are ordered by (d, index).
    The caller builds the cell list; :func:`search_cells_split` splits the robots between
    threads.

    Args:
        first: First position in cell order to search for.
        end: One past the last.
        order: (N,) robots in cell order (from :func:`build_cell_list`).
        fraction_x: (N,) positions in cell units, in cell order.
        fraction_y: (N,) likewise.
        cell_key: Numbers of the occupied cells, increasing.
        cell_start: First position of each occupied cell, N appended.
        n_y: Number of rows.
        sorted_x: (N,) positions x in cell order, in metres (contiguous along a column of
            cells, so candidates are read from consecutive memory).
        sorted_y: (N,) likewise y.
        forward_x: (N,) heading unit vectors x by robot index (with a limited view).
        forward_y: (N,) likewise y.
        limited_view: Whether the field-of-view test applies.
        cos_half_fov: Cosine of half the field of view.
        active: (N,) robots that look, by robot index.
        view_radius_m: Largest visible distance, in metres.
        cell_m: Cell side, in metres.
        x: (N,) positions x by robot index, in metres (``sorted_x`` is ``x[order]``).
        y: (N,) likewise y.
        hint: (N, h) robots to test first, by robot index (see above); h may be 0.
        out_index: (N, k) −1 prefilled; receives neighbour indices, nearest first.
        out_distance: (N, k) inf prefilled; receives their distances, in metres.
    """
    k = out_index.shape[1]
    max_a = math.floor(fraction_x[-1])  # cell order is column-major: the last is farthest
    max_b = n_y - 1
    max_ring = math.ceil(view_radius_m / cell_m) + 1
    # A robot's cell and the cell borders are inexact through rounding by far less than
    # this: the stopping bound is lowered by it so that no visible robot is ever skipped.
    extent_m = max(np.abs(sorted_x).max(), np.abs(sorted_y).max())
    slack_m = 1e-12 * (extent_m + cell_m)
    # Squared-distance screens, looser (relative 1e-12) than rounding could ever make the
    # exact test on the square root: a candidate they reject fails that test too, and
    # most candidates are rejected without a square root.
    loose = 1.0 + 1e-12
    radius_sq = view_radius_m * view_radius_m * loose
    inverse_cell = 1.0 / cell_m
    hinted = hint.shape[1] > 0 and hint.shape[0] == x.size
    best_distance = np.empty(k)
    best_index = np.empty(k, dtype=np.intp)
    finger, span_begin, span_stop = start_ring_walk(
        first, fraction_x, fraction_y, cell_key, n_y, max_ring
    )
    for p in range(first, end):
        i = order[p]
        if not active[i]:
            continue
        xi = sorted_x[p]
        yi = sorted_y[p]
        fxi = forward_x[i]
        fyi = forward_y[i]
        ci = math.floor(fraction_x[p])
        cj = math.floor(fraction_y[p])
        count = 0
        worst = np.inf  # the k-th best distance so far (inf until k are found)
        worst_index = -1
        limit_sq = radius_sq
        if hinted:
            count, worst, worst_index, limit_sq = _visible_hints(
                i,
                xi,
                yi,
                fxi,
                fyi,
                x,
                y,
                hint,
                limited_view,
                cos_half_fov,
                view_radius_m,
                radius_sq,
                loose,
                best_distance,
                best_index,
            )
        if count == k and worst > 0.0:
            # Within `worst` of the robot (in cell units, widened by the slack): the
            # columns and rows of cells that square overlaps, all within the fingers'
            # reach (worst ≤ view radius).
            reach = (worst + slack_m) * inverse_cell
            first_b = max(math.floor(fraction_y[p] - reach), 0)
            last_b = min(math.floor(fraction_y[p] + reach), max_b)
            for a in range(
                max(math.floor(fraction_x[p] - reach), 0),
                min(math.floor(fraction_x[p] + reach), max_a) + 1,
            ):
                offset = a - ci + max_ring
                target = a * n_y + cj - max_ring  # where advance_fingers would put it
                while finger[offset] < cell_key.size and cell_key[finger[offset]] < target:
                    finger[offset] += 1
                begin, stop = cells_between(
                    cell_key, cell_start, finger[offset], a * n_y + first_b, a * n_y + last_b
                )
                for q in range(begin, stop):
                    dx = sorted_x[q] - xi
                    dy = sorted_y[q] - yi
                    d_sq = dx * dx + dy * dy
                    if d_sq > limit_sq or q == p:
                        continue
                    d = math.sqrt(d_sq)
                    if d > worst:
                        continue
                    j = order[q]
                    if d == worst and j > worst_index:
                        continue
                    if limited_view and dx * fxi + dy * fyi < cos_half_fov * d - 1e-12:
                        continue
                    held = False
                    for m in range(k):
                        held |= best_index[m] == j
                    if held:
                        continue
                    insert_nearest(d, j, k, best_distance, best_index)
                    worst = best_distance[k - 1]
                    worst_index = best_index[k - 1]
                    limit_sq = min(radius_sq, worst * worst * loose)
        else:
            count = 0  # the hints did not bound the answer: the ring walk, from nothing
            worst = np.inf
            worst_index = -1
            limit_sq = radius_sq
            advance_fingers(ci, cj, cell_key, n_y, max_ring, finger)
            settled = False
            for ring in range(max_ring + 1):
                spans = ring_spans(
                    ring,
                    ci,
                    cj,
                    max_a,
                    max_b,
                    n_y,
                    cell_key,
                    cell_start,
                    finger,
                    max_ring,
                    span_begin,
                    span_stop,
                )
                for span in range(spans):
                    for q in range(span_begin[span], span_stop[span]):
                        dx = sorted_x[q] - xi
                        dy = sorted_y[q] - yi
                        d_sq = dx * dx + dy * dy
                        if d_sq > limit_sq or q == p:
                            continue
                        d = math.sqrt(d_sq)
                        if d > view_radius_m or d > worst:
                            continue
                        j = order[q]
                        if d == worst and j > worst_index:
                            continue
                        if limited_view and dx * fxi + dy * fyi < cos_half_fov * d - 1e-12:
                            continue
                        count = insert_nearest(d, j, count, best_distance, best_index)
                        if count == k:
                            worst = best_distance[k - 1]
                            worst_index = best_index[k - 1]
                            limit_sq = min(radius_sq, worst * worst * loose)
                            # k neighbours at distance 0: only coincident robots, all in
                            # this (the robot's own, searched first) cell and met in
                            # increasing index order, could compete; none can win.
                            if worst == 0.0:
                                settled = True
                                break
                    if settled:
                        break
                if settled:
                    break
                outside_m = outside_rings_m(
                    fraction_x[p], fraction_y[p], ci, cj, ring, cell_m, slack_m
                )
                if outside_m > view_radius_m or worst < outside_m:
                    break
                if rings_cover_all(ci, cj, ring, max_a, max_b):
                    break  # every occupied cell searched
        for m in range(count):
            out_index[i, m] = best_index[m]
            out_distance[i, m] = best_distance[m]


@compiled(parallel=True)
def search_cells_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`search_cells` over positions ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        search_cells(lo, hi, *args)
