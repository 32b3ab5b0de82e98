"""Compiled Verlet candidate lists, for the neighbour tracker of ``neighbours``.

The neighbour search reused between updates: :func:`collect_candidates` builds the list
with one ring walk over the cell list (the helpers of ``_neighbour_kernels``),
:func:`query_candidates` and :func:`scan_candidates` answer each update from it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import prange

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation._neighbour_kernels import (
    advance_fingers,
    insert_nearest,
    outside_rings_m,
    ring_spans,
    rings_cover_all,
    start_ring_walk,
)
from herdsman.controller.navigation._split_kernels import chunk_rows

Int32Array = npt.NDArray[np.int32]
"""32-bit indices (candidate lists: half the memory traffic of ``IntArray``)."""


# ``neighbours.NeighbourTracker`` keeps, for every robot, the robots that could be among
# its k nearest visible ones as long as no two robots have moved more than a skin
# relative to each other since the list was built, its k nearest at the build first.
# Each update then only scans that short list (skipping every candidate whose build
# distance, less what the two robots may have moved, is beyond the k-th best found): the
# exact answer of :func:`search_cells`, at a fraction of its cost, until robots have
# moved too far and the list is rebuilt with one ring search over the cell list.


@compiled
def collect_candidates(
    lo: int,
    hi: int,
    base: int,
    limit: int,
    order: IntArray,
    fraction_x: FloatArray,
    fraction_y: FloatArray,
    cell_key: IntArray,
    cell_start: IntArray,
    n_y: int,
    sorted_x: FloatArray,
    sorted_y: FloatArray,
    k: int,
    use_kth: bool,
    view_radius_m: float,
    skin_m: float,
    cell_m: float,
    slack_m: float,
    out_start: IntArray,
    out_candidate: Int32Array,
    out_distance: FloatArray,
) -> int:
    """Every robot's candidates: the robots within ``min(R, d_k + s) + s`` of it.

    ``R`` is the view radius, ``s`` the skin and ``d_k`` the distance of the robot's k-th
    nearest robot within ``R`` (``use_kth``, a full field of view; without it, or with
    fewer than k within ``R``, the bound is ``R + s``). While no robot has moved more than
    ``s / 2`` since (more generally: while no two moved more than ``s`` relative to each
    other), every robot of the robot's exact answer is among them: its distance now is at
    most ``min(R, d_k')``, with ``d_k' ≤ d_k + s`` the k-th nearest distance now, so it was
    at most ``min(R, d_k + s) + s`` at the build. Rings of cells are searched as
    in :func:`search_cells`, until the block searched covers the bound (which shrinks as
    ``d_k`` is found); the candidates collected beyond the final bound are dropped.

    Args:
        lo: First position (in cell order) whose candidates are collected.
        hi: One past the last.
        base: Where in the outputs the first position's candidates go.
        limit: Where in the outputs they must end by (at most their size).
        order: (N,) robots in cell order (from :func:`build_cell_list`).
        fraction_x: (N,) positions in cell units, in cell order.
        fraction_y: (N,) likewise.
        cell_key: Numbers of the occupied cells, increasing.
        cell_start: First position of each occupied cell, N appended.
        n_y: Number of rows.
        sorted_x: (N,) positions x in cell order, in metres.
        sorted_y: (N,) likewise y.
        k: Neighbours wanted.
        use_kth: Whether the bound may use ``d_k`` (a full field of view).
        view_radius_m: Largest visible distance R, in metres.
        skin_m: The skin s, in metres (≥ 0).
        cell_m: Cell side, in metres.
        slack_m: Added to every bound: more than rounding can make any distance wrong by.
        out_start: (N + 1,) receives where each position of ``[lo, hi)`` has its
            candidates start (the caller writes where the last one's end).
        out_candidate: Receives the candidates (positions in cell order), by position,
            each position's k nearest first (sorted), then the others.
        out_distance: Receives their distances at the build, in metres.

    Returns:
        Where the candidates written end (``base`` plus their number), or −1 when they
        do not fit before ``limit``.
    """
    capacity = limit
    max_a = math.floor(fraction_x[-1])
    max_b = n_y - 1
    widest_m = view_radius_m + skin_m + slack_m
    max_ring = math.ceil(widest_m / cell_m) + 1
    extent_m = max(np.abs(sorted_x).max(), np.abs(sorted_y).max())
    border_slack_m = 1e-12 * (extent_m + cell_m)
    loose = 1.0 + 1e-12
    best = np.empty(k)
    finger, span_begin, span_stop = start_ring_walk(
        lo, fraction_x, fraction_y, cell_key, n_y, max_ring
    )
    total = base
    found_q = np.empty(256, dtype=np.int32)
    found_d = np.empty(256)
    for p in range(lo, hi):
        out_start[p] = total
        m = 0
        xi = sorted_x[p]
        yi = sorted_y[p]
        ci = math.floor(fraction_x[p])
        cj = math.floor(fraction_y[p])
        advance_fingers(ci, cj, cell_key, n_y, max_ring, finger)
        count = 0
        bound_m = widest_m
        bound_sq = bound_m * bound_m * loose
        ring_first = 0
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
                begin = span_begin[span]
                stop = span_stop[span]
                if total + m + (stop - begin) > capacity:  # cannot fit: give up
                    return -1
                if m + (stop - begin) > found_q.size:  # a crowd: more room
                    size = 2 * (m + (stop - begin))
                    wider_q = np.empty(size, dtype=np.int32)
                    wider_d = np.empty(size)
                    wider_q[:m] = found_q[:m]
                    wider_d[:m] = found_d[:m]
                    found_q = wider_q
                    found_d = wider_d
                # Every robot of the cells is written; only those within the bound
                # advance m. No branch on the outcome: it is unpredictable, and
                # mispredicting it cost more than the arithmetic.
                for q in range(begin, stop):
                    dx = sorted_x[q] - xi
                    dy = sorted_y[q] - yi
                    d_sq = dx * dx + dy * dy
                    found_q[m] = q
                    found_d[m] = d_sq
                    m += (d_sq <= bound_sq) & (q != p)
            # The square roots of this ring's finds, and the k nearest so far (which
            # narrow the bound for the next rings).
            for c in range(ring_first, m):
                d = math.sqrt(found_d[c])
                found_d[c] = d
                if d <= view_radius_m and (count < k or d < best[k - 1]):
                    position = count if count < k else k - 1
                    count = min(count + 1, k)
                    while position > 0 and best[position - 1] > d:
                        best[position] = best[position - 1]
                        position -= 1
                    best[position] = d
                    if use_kth and count == k:
                        bound_m = min(view_radius_m, best[k - 1] + skin_m)
                        bound_m += skin_m + slack_m
                        bound_sq = bound_m * bound_m * loose
            ring_first = m
            outside_m = outside_rings_m(
                fraction_x[p], fraction_y[p], ci, cj, ring, cell_m, border_slack_m
            )
            if outside_m > bound_m:
                break
            if rings_cover_all(ci, cj, ring, max_a, max_b):
                break
        # Keep those within the final bound: first the k nearest (and their ties) sorted
        # by distance, then the others in the order found. A query scanning them in this
        # order has its k-th best distance after the first few, and skips most of the
        # rest at one comparison each; sorting all of them (insertion, 20–40 of them at
        # a skin of a few tenths of the view radius) cost more than the ring search.
        split_m = best[k - 1] if count == k else np.inf
        kept = 0
        for c in range(m):
            kept += found_d[c] <= bound_m
        if total + kept > capacity:
            return -1
        first_kept = total
        for c in range(m):
            d = found_d[c]
            if d <= bound_m and d <= split_m:
                position = total
                while position > first_kept and out_distance[position - 1] > d:
                    out_distance[position] = out_distance[position - 1]
                    out_candidate[position] = out_candidate[position - 1]
                    position -= 1
                out_distance[position] = d
                out_candidate[position] = found_q[c]
                total += 1
        for c in range(m):
            d = found_d[c]
            if d <= bound_m and d > split_m:
                out_candidate[total] = found_q[c]
                out_distance[total] = d
                total += 1
    return total


@compiled
def collect_candidates_range(lo: int, hi: int, *args: Any) -> int:
    """:func:`collect_candidates` of positions ``[lo, hi)`` into the whole outputs.

    ``args`` are those of the serial form after ``limit`` (the form
    :func:`~herdsman.controller.navigation._split.run_rows` calls; it always passes ``lo = 0``).
    """
    out_start = args[-3]
    end = collect_candidates(lo, hi, 0, args[-2].size, *args)
    if end >= 0:
        out_start[hi] = end
    return end


@compiled(parallel=True)
def collect_candidates_split(
    chunks: int,
    n: int,
    *args: Any,
) -> int:
    """:func:`collect_candidates` over positions ``[0, n)`` in ``chunks`` chunks.

    ``args`` are those of the serial form after ``limit``. Each chunk writes into its own
    share of the outputs; the shares are then moved together and the starts shifted with
    them, so the lists are those of one serial pass. Where a chunk's share is too small (a
    crowd in one part of the group), the whole pass runs serially instead, so the outcome
    is the serial pass's, overflow included.

    Returns:
        The number of candidates, or −1 when they do not fit the output arrays.
    """
    out_start, out_candidate, out_distance = args[-3], args[-2], args[-1]
    capacity = out_candidate.size
    share = capacity // chunks
    ends = np.empty(chunks, dtype=np.int64)
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        ends[chunk] = collect_candidates(lo, hi, chunk * share, (chunk + 1) * share, *args)
    if (ends < 0).any():
        return collect_candidates_range(0, n, *args)
    total = int(ends[0])
    for chunk in range(1, chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        begin = chunk * share
        shift = begin - total
        for c in range(ends[chunk] - begin):  # forward: total ≤ begin
            out_candidate[total + c] = out_candidate[begin + c]
            out_distance[total + c] = out_distance[begin + c]
        for p in range(lo, hi):
            out_start[p] -= shift
        total += ends[chunk] - begin
    out_start[n] = total
    return total


@compiled
def candidates_by_robot(
    order: IntArray,
    start: IntArray,
    candidate: Int32Array,
    distance: FloatArray,
    out_start: IntArray,
    out_candidate: Int32Array,
    out_distance: FloatArray,
) -> None:
    """Reorder :func:`collect_candidates`' lists from cell order to robot order.

    The lists of robot ``order[p]`` (at position p) become those of row ``order[p]``, and
    each candidate position q becomes the robot ``order[q]``: queries then read
    positions, lists and outputs in robot order, front to back.

    Args:
        order: (N,) robots in cell order.
        start: (N + 1,) where each position's candidates start.
        candidate: Candidates as positions in cell order.
        distance: Their distances at the build.
        out_start: (N + 1,) receives where each robot's candidates start.
        out_candidate: Receives the candidates as robot indices, by robot.
        out_distance: Receives their distances, by robot.
    """
    n = order.size
    rank = np.empty(n, dtype=np.intp)  # position in cell order of each robot
    for p in range(n):
        rank[order[p]] = p
    # Robot by robot, gathering each one's list: scattered reads of a few cache lines
    # overlap better than scattered writes.
    out_start[0] = 0
    to = 0
    for i in range(n):
        p = rank[i]
        for c in range(start[p], start[p + 1]):
            out_candidate[to] = order[candidate[c]]
            out_distance[to] = distance[c]
            to += 1
        out_start[i + 1] = to


@compiled
def tile_neighbours(cell_key: IntArray, n_y: int, out_adjacent: IntArray) -> None:
    """The occupied tiles around each occupied tile of a cell list (see ``build_cell_list``).

    Args:
        cell_key: Numbers ``a · n_y + b`` of the occupied tiles, increasing.
        n_y: Number of rows.
        out_adjacent: (tiles, 9) receives, per tile, the index (into ``cell_key``) of
            each of the 3 × 3 tiles centred on it, −1 where it is empty or off the grid.
    """
    for t in range(cell_key.size):
        a, b = divmod(cell_key[t], n_y)
        slot = 0
        for da in range(-1, 2):
            for db in range(-1, 2):
                out_adjacent[t, slot] = -1
                if 0 <= b + db < n_y and a + da >= 0:
                    key = (a + da) * n_y + b + db
                    found = np.searchsorted(cell_key, key)
                    if found < cell_key.size and cell_key[found] == key:
                        out_adjacent[t, slot] = found
                slot += 1


@compiled
def query_candidates(
    x: FloatArray,
    y: FloatArray,
    build_x: FloatArray,
    build_y: FloatArray,
    tile: IntArray,
    tile_reference: IntArray,
    tile_adjacent: IntArray,
    largest_move_m: float,
    skin_m: float,
    slack_m: float,
    scratch: FloatArray,
    out_moved: FloatArray,
) -> bool:
    """Whether the candidate lists still hold every robot's k nearest visible neighbours.

    What matters is how far robots moved *relative to each other* since the build. With
    ``Δ_r`` the displacement of robot r, each tile τ (a square of the build's tiling)
    takes the displacement of its reference robot as ``c_τ`` and
    ``E_τ = max |Δ_r − c_τ|`` over its robots, so two robots i and j in tiles τ and τ′
    moved relative to each other by at most ``E_τ + E_τ′ + |c_τ − c_τ′|``; for i, the
    largest such bound over the 3 × 3 tiles around its own is ``B_i``. A robot that can
    be among i's neighbours now stood in those tiles at the build as long as nobody moved
    more than ``largest_move_m`` (the caller's tiling is sized for it), and was then
    within ``min(R, d_k + B_i) + B_i`` of i: in i's list while ``B_i`` is at most the
    skin. If any robot moved farther, or some ``B_i`` exceeds the skin (less the slack),
    the lists may be stale (the caller rebuilds). Otherwise :func:`scan_candidates`, given
    the bounds this leaves in ``scratch[:, 3]``, has each active robot scan its
    candidates (its k nearest at the build first) with the visibility tests and
    insertion of :func:`search_cells` (the same arithmetic on the same coordinates, so
    the same distances and order), skipping every candidate whose build distance less
    ``B_i + slack`` exceeds the k-th best found so far (or the view radius): it is
    farther now than that. The smaller bound ``2 · moved`` replaces ``B_i`` where it is
    smaller (it holds for any two robots).

    Args:
        x: (N,) positions x now, in metres.
        y: (N,) likewise y.
        build_x: (N,) positions x at the build, in metres.
        build_y: (N,) likewise y.
        tile: (N,) tile of each robot at the build.
        tile_reference: (tiles,) a robot of each tile.
        tile_adjacent: (tiles, 9) the 3 × 3 tiles around each (−1: none).
        largest_move_m: Largest displacement the tiling allows, in metres.
        skin_m: The skin the lists were built with, in metres.
        slack_m: More than rounding can make a distance wrong by, in metres.
        scratch: (tiles, 4) scratch; column 3 receives each tile's bound ``B``.
        out_moved: (2,) receives the largest displacement and the largest ``B_i``.

    Returns:
        False when the lists may be stale.
    """
    n = x.size
    n_tiles = tile_reference.size
    for t in range(n_tiles):
        r = tile_reference[t]
        scratch[t, 0] = x[r] - build_x[r]
        scratch[t, 1] = y[r] - build_y[r]
        scratch[t, 2] = 0.0
    largest_sq = 0.0
    for i in range(n):
        ex = x[i] - build_x[i]
        ey = y[i] - build_y[i]
        largest_sq = max(largest_sq, ex * ex + ey * ey)
        t = tile[i]
        rx = ex - scratch[t, 0]
        ry = ey - scratch[t, 1]
        scratch[t, 2] = max(scratch[t, 2], rx * rx + ry * ry)
    moved = math.sqrt(largest_sq)
    out_moved[0] = moved
    for t in range(n_tiles):
        scratch[t, 2] = math.sqrt(scratch[t, 2])
    widest = 0.0
    for t in range(n_tiles):
        bound = 0.0
        for slot in range(9):
            u = tile_adjacent[t, slot]
            if u >= 0:
                gx = scratch[u, 0] - scratch[t, 0]
                gy = scratch[u, 1] - scratch[t, 1]
                bound = max(bound, scratch[u, 2] + math.sqrt(gx * gx + gy * gy))
        # The plain bound 2 · moved holds too (for any two robots): the smaller one counts.
        scratch[t, 3] = min(scratch[t, 2] + bound, 2.0 * moved)
        widest = max(widest, scratch[t, 3])
    out_moved[1] = widest
    return moved <= largest_move_m and widest <= skin_m - slack_m


@compiled
def scan_candidates(
    lo: int,
    hi: int,
    x: FloatArray,
    y: FloatArray,
    tile: IntArray,
    tile_bound: FloatArray,
    slack_m: float,
    candidate_start: IntArray,
    candidate: Int32Array,
    candidate_distance: FloatArray,
    forward_x: FloatArray,
    forward_y: FloatArray,
    limited_view: bool,
    cos_half_fov: float,
    active: BoolArray,
    view_radius_m: float,
    out_index: IntArray,
    out_distance: FloatArray,
) -> None:
    """The k nearest visible neighbours of robots ``[lo, hi)`` from the candidate lists.

    The scan of :func:`query_candidates` (its docstring says why it is exact), once that
    has found the lists still valid.

    Args:
        lo: First robot searched for.
        hi: One past the last.
        x: (N,) positions x now, in metres.
        y: (N,) likewise y.
        tile: (N,) tile of each robot at the build.
        tile_bound: (tiles,) each tile's bound ``B`` from :func:`query_candidates`.
        slack_m: More than rounding can make a distance wrong by, in metres.
        candidate_start: (N + 1,) where each robot's candidates start.
        candidate: Candidates (robot indices), each robot's k nearest at the build first.
        candidate_distance: Their distances at the build, in metres.
        forward_x: (N,) heading unit vectors x (with a limited view).
        forward_y: (N,) likewise y.
        limited_view: Whether the field-of-view test applies.
        cos_half_fov: Cosine of half the field of view.
        active: (N,) robots that look.
        view_radius_m: Largest visible distance, in metres.
        out_index: (N, k) receives neighbour indices, nearest first, −1 padded (every
            element of rows ``[lo, hi)`` is written).
        out_distance: (N, k) receives their distances, in metres, inf padded.
    """
    k = out_index.shape[1]
    loose = 1.0 + 1e-12
    radius_sq = view_radius_m * view_radius_m * loose
    best_distance = np.empty(k)
    best_index = np.empty(k, dtype=np.intp)
    for i in range(lo, hi):
        if not active[i]:
            for m in range(k):
                out_index[i, m] = -1
                out_distance[i, m] = np.inf
            continue
        reach_m = tile_bound[tile[i]] + slack_m
        xi = x[i]
        yi = y[i]
        fxi = forward_x[i]
        fyi = forward_y[i]
        count = 0
        worst = np.inf
        worst_index = -1
        limit_sq = radius_sq
        horizon_m = view_radius_m + reach_m
        for c in range(candidate_start[i], candidate_start[i + 1]):
            if candidate_distance[c] > horizon_m:
                continue
            j = candidate[c]
            dx = x[j] - xi
            dy = y[j] - yi
            d_sq = dx * dx + dy * dy
            if d_sq > limit_sq:
                continue
            d = math.sqrt(d_sq)
            if d > view_radius_m or d > worst:
                continue
            if d == worst and j > worst_index:
                continue
            if limited_view and dx * fxi + dy * fyi < cos_half_fov * d - 1e-12:
                continue
            count = insert_nearest(d, j, count, best_distance, best_index)
            if count == k:
                worst = best_distance[k - 1]
                worst_index = best_index[k - 1]
                limit_sq = min(radius_sq, worst * worst * loose)
                horizon_m = worst + reach_m
        for m in range(count):
            out_index[i, m] = best_index[m]
            out_distance[i, m] = best_distance[m]
        for m in range(count, k):
            out_index[i, m] = -1
            out_distance[i, m] = np.inf


@compiled(parallel=True)
def scan_candidates_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`scan_candidates` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        scan_candidates(lo, hi, *args)
