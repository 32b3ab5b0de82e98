"""Compiled inner loops of navigation (numba), behind typed wrappers in their modules.

Nothing here is public: :mod:`herdsman.controller.navigation.neighbours` and
:mod:`herdsman.controller.navigation.path` validate inputs, allocate outputs and call these kernels.
Each kernel is a plain loop over robots doing the floating-point operations of the numpy
code it replaces (or of the O(N²) reference it must agree with) in the same order, so the
results are the same to the last bit: numba neither reassociates nor contracts
multiply-adds unless ``fastmath`` is asked for, and it is not.

Why numba: the kernels are branchy per-robot loops (a walk along the path, a search over
cells with early exits) that numpy can only express as many passes over the group with
masks and compactions; numba compiles them at run time from a wheel (no C toolchain in the
build), on every platform numpy supports. ``cache=True`` keeps the machine code in
``__pycache__``, so only the first use after installing or editing this file compiles
(measured: about 11 s, 8.5 s of it the neighbour search); later processes load the cache
in about 0.2 s.

The kernels are serial loops. Those a navigation update spends most of its time in take a
row range ``(lo, hi)`` first and have a ``*_split(chunks, n, *args)`` companion that runs
the range in chunks over threads (numba ``parallel=True`` and ``prange``);
:mod:`herdsman.controller.navigation._split` decides per call whether splitting pays and guards
against numba's thread-pool hazards (a thread-unsafe layer, ``fork``, a busy core).
Because a robot's row depends only on the inputs, both give the same bits.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final, TypeVar, cast

import numpy as np
import numpy.typing as npt
from numba import njit, prange

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray

_Function = TypeVar("_Function", bound=Callable[..., Any])
Int32Array = npt.NDArray[np.int32]
"""32-bit indices (candidate lists: half the memory traffic of ``IntArray``)."""


def _compiled(*, inline: bool = False) -> Callable[[_Function], _Function]:
    """``numba.njit`` with this module's options, typed so that a kernel keeps its signature.

    ``cache=True`` keeps the machine code in ``__pycache__``; ``nogil=True`` lets other
    Python threads (a service's API, telemetry) run while a kernel does;
    ``error_model="numpy"`` drops the zero-divisor check Python semantics put before every
    division (no kernel divides by zero: lengths and norms are bounded away from it).
    ``inline`` inlines a small helper into its callers at numba's IR level, so it costs no
    call.
    """
    options: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}
    if inline:
        options["inline"] = "always"
    return cast(Callable[[_Function], _Function], njit(**options))


def _split_compiled() -> Callable[[_Function], _Function]:
    """``numba.njit`` for a ``*_split`` driver: this module's options and ``parallel=True``.

    Compiled at its first call, which :mod:`herdsman.controller.navigation._split` makes only once a
    thread-safe threading layer has loaded.
    """
    options: dict[str, Any] = {
        "cache": True,
        "nogil": True,
        "error_model": "numpy",
        "parallel": True,
    }
    return cast(Callable[[_Function], _Function], njit(**options))


@_compiled(inline=True)
def _chunk_rows(chunk: int, chunks: int, n: int, align: int) -> tuple[int, int]:
    """Rows ``[lo, hi)`` of chunk ``chunk`` of ``chunks`` over n rows.

    Chunks are cut at multiples of ``align`` (the block size of a blocked kernel), so a
    blocked kernel works on the same blocks split or not.
    """
    per_chunk = (n + chunks - 1) // chunks
    per_chunk = (per_chunk + align - 1) // align * align
    lo = min(n, chunk * per_chunk)
    return lo, min(n, lo + per_chunk)


@_split_compiled()
def split_probe(chunks: int) -> int:
    """A trivial parallel loop: its first call starts numba's thread pool (or raises)."""
    total = 0
    for chunk in prange(chunks):
        total += chunk
    return total


# --- neighbour search: a cell list ------------------------------------------------------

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


@_compiled()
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


@_compiled()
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


@_compiled()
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


@_compiled(inline=True)
def _cells_between(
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


@_compiled()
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
    best_distance = np.empty(k)
    best_index = np.empty(k, dtype=np.intp)
    # One finger per column offset da in [−max_ring, max_ring]: the first occupied cell at
    # or after row cj − max_ring of column ci + da. Robots come in cell order, so the
    # fingers only move forward: finding a robot's cells is a sweep, not a search.
    n_fingers = 2 * max_ring + 1
    finger = np.zeros(n_fingers, dtype=np.intp)
    if first > 0:  # a later chunk of robots: start the fingers where the sweep has them
        ci = math.floor(fraction_x[first])
        cj = math.floor(fraction_y[first])
        for offset in range(n_fingers):
            target = (ci + offset - max_ring) * n_y + cj - max_ring
            finger[offset] = np.searchsorted(cell_key, target)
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
        for offset in range(n_fingers):
            target = (ci + offset - max_ring) * n_y + cj - max_ring
            while finger[offset] < cell_key.size and cell_key[finger[offset]] < target:
                finger[offset] += 1
        count = 0
        worst = np.inf  # the k-th best distance so far (inf until k are found)
        worst_index = -1
        limit_sq = radius_sq
        settled = False
        for ring in range(max_ring + 1):
            low_a = ci - ring
            high_a = ci + ring
            low_b = cj - ring
            high_b = cj + ring
            for a in range(max(low_a, 0), min(high_a, max_a) + 1):
                # A ring's first and last columns are new in full; in between, only its
                # bottom and top cells are.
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
                    begin, stop = _cells_between(
                        cell_key,
                        cell_start,
                        finger[a - ci + max_ring],
                        a * n_y + first_b,
                        a * n_y + last_b,
                    )
                    for q in range(begin, stop):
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
                        # Insert, keeping the best sorted by (distance, index).
                        if count < k:
                            position = count
                            count += 1
                        else:
                            position = k - 1
                        while position > 0:
                            before = best_distance[position - 1]
                            if before < d or (before == d and best_index[position - 1] < j):
                                break
                            best_distance[position] = before
                            best_index[position] = best_index[position - 1]
                            position -= 1
                        best_distance[position] = d
                        best_index[position] = j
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
            if settled:
                break
            # Nearest point outside the rings searched so far: the distance from the
            # robot to the border of the (2·ring + 1)² block of cells around it.
            outside_m = (
                min(
                    fraction_x[p] - low_a,
                    high_a + 1 - fraction_x[p],
                    fraction_y[p] - low_b,
                    high_b + 1 - fraction_y[p],
                )
                * cell_m
                - slack_m
            )
            if outside_m > view_radius_m or worst < outside_m:
                break
            if low_a <= 0 and low_b <= 0 and high_a >= max_a and high_b >= max_b:
                break  # every occupied cell searched
        for m in range(count):
            out_index[i, m] = best_index[m]
            out_distance[i, m] = best_distance[m]


@_split_compiled()
def search_cells_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`search_cells` over positions ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        search_cells(lo, hi, *args)


# --- the neighbour search reused between updates: a Verlet candidate list ---------------
#
# ``neighbours.NeighbourTracker`` keeps, for every robot, the robots that could be among
# its k nearest visible ones as long as no two robots have moved more than a skin
# relative to each other since the list was built, its k nearest at the build first.
# Each update then only scans that short list (skipping every candidate whose build
# distance, less what the two robots may have moved, is beyond the k-th best found): the
# exact answer of :func:`search_cells`, at a fraction of its cost, until robots have
# moved too far and the list is rebuilt with one ring search over the cell list.


@_compiled()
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
    n_fingers = 2 * max_ring + 1
    finger = np.zeros(n_fingers, dtype=np.intp)
    if lo > 0:  # each finger where a pass from position 0 would have left it
        ci = math.floor(fraction_x[lo])
        cj = math.floor(fraction_y[lo])
        for offset in range(n_fingers):
            target = (ci + offset - max_ring) * n_y + cj - max_ring
            finger[offset] = np.searchsorted(cell_key, target)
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
        for offset in range(n_fingers):
            target = (ci + offset - max_ring) * n_y + cj - max_ring
            while finger[offset] < cell_key.size and cell_key[finger[offset]] < target:
                finger[offset] += 1
        count = 0
        bound_m = widest_m
        bound_sq = bound_m * bound_m * loose
        ring_first = 0
        for ring in range(max_ring + 1):
            low_a = ci - ring
            high_a = ci + ring
            low_b = cj - ring
            high_b = cj + ring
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
                    begin, stop = _cells_between(
                        cell_key,
                        cell_start,
                        finger[a - ci + max_ring],
                        a * n_y + first_b,
                        a * n_y + last_b,
                    )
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
            outside_m = (
                min(
                    fraction_x[p] - low_a,
                    high_a + 1 - fraction_x[p],
                    fraction_y[p] - low_b,
                    high_b + 1 - fraction_y[p],
                )
                * cell_m
                - border_slack_m
            )
            if outside_m > bound_m:
                break
            if low_a <= 0 and low_b <= 0 and high_a >= max_a and high_b >= max_b:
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


@_compiled()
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


@_split_compiled()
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
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        ends[chunk] = collect_candidates(lo, hi, chunk * share, (chunk + 1) * share, *args)
    if (ends < 0).any():
        return collect_candidates_range(0, n, *args)
    total = int(ends[0])
    for chunk in range(1, chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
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


@_compiled()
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


@_compiled()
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


@_compiled()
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


@_compiled()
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
            if count < k:
                position = count
                count += 1
            else:
                position = k - 1
            while position > 0:
                before = best_distance[position - 1]
                if before < d or (before == d and best_index[position - 1] < j):
                    break
                best_distance[position] = before
                best_index[position] = best_index[position - 1]
                position -= 1
            best_distance[position] = d
            best_index[position] = j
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


@_split_compiled()
def scan_candidates_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`scan_candidates` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        scan_candidates(lo, hi, *args)


# --- path queries ------------------------------------------------------------------------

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


@_compiled()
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
        out[m], ok = _bring_onto_path(s[m], WRAP_CLOSED, length_m)
        inside &= ok
    return inside


@_compiled(inline=True)
def _locate_one(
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


@_compiled(inline=True)
def _bring_onto_path(s: float, wrap: int, length_m: float) -> tuple[float, bool]:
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


@_compiled()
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
        on_path, ok = _bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        segment, fraction = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out_segment[m] = segment
        out_fraction[m] = fraction
    return True


@_split_compiled()
def locate_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`locate` over arc lengths ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        failed += 0 if locate(lo, hi, *args) else 1
    return failed == 0


@_compiled()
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
        on_path, ok = _bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        j, fraction = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out[m, 0] = table[j, VERTEX_X] + fraction * table[j, SEGMENT_X]
        out[m, 1] = table[j, VERTEX_Y] + fraction * table[j, SEGMENT_Y]
        out[m, 2] = table[j, VERTEX_Z] + fraction * table[j, SEGMENT_Z]
    return True


@_compiled(inline=True)
def _tangent_one(table: FloatArray, j: int, fraction: float) -> tuple[float, float]:
    """The exact tangents at the segment's two samples, interpolated and renormalised."""
    tx = table[j, TANGENT_X] + fraction * (table[j + 1, TANGENT_X] - table[j, TANGENT_X])
    ty = table[j, TANGENT_Y] + fraction * (table[j + 1, TANGENT_Y] - table[j, TANGENT_Y])
    norm = math.sqrt(tx * tx + ty * ty)
    if norm > _MIN_VECTOR_NORM:
        return tx / norm, ty / norm
    # Only round-off can get here (the centripetal spline has no cusps): the chord.
    return float(table[j, DIRECTION_X]), float(table[j, DIRECTION_Y])


@_compiled()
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
        on_path, ok = _bring_onto_path(s[m], wrap, length_m)
        if not ok:
            return False
        j, fraction = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out[m, 0], out[m, 1] = _tangent_one(table, j, fraction)
    return True


@_compiled(inline=True)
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


@_compiled()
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
        on_path, ok = _bring_onto_path(h, wrap, length_m)
        if not ok:
            return False
        segment, _ = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        out_segment[m] = segment
    return True


@_split_compiled()
def hint_segments_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`hint_segments` over hints ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        failed += 0 if hint_segments(lo, hi, *args) else 1
    return failed == 0


@_compiled()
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
        tx, ty = _tangent_one(table, j, t)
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


@_split_compiled()
def project_split(chunks: int, n: int, *args: Any) -> float:
    """:func:`project` over robots ``[0, n)`` in ``chunks`` chunks: the same result."""
    farthest_m = np.empty(chunks)
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        farthest_m[chunk] = project(lo, hi, *args)
    if (farthest_m < 0.0).any():
        return PROJECTION_FALLBACK
    return float(farthest_m.max())


# --- herding ----------------------------------------------------------------------------
#
# Per robot, a loop over its k neighbour slots replaces numpy's passes over (N, k) arrays
# (gathers, masks, temporaries): the herding arithmetic is a handful of operations per
# (robot, neighbour), so numpy's cost was memory traffic, not arithmetic. A robot's
# neighbours are read from memory once (their offsets into (k,) scratch rows), which matters
# because neighbours are scattered over the arrays (robot indices say nothing of where a
# robot stands). The operations are those of the numpy code in
# ``controller.navigation.herding`` as it was before, in the same order (sums run over the
# slots in order, as numpy's do for k < 8), and ``tests/navigation/test_herding_kernels.py``
# keeps that code as the reference.

# Below this a neighbour counts as standing on the robot (herding's ``MIN_VECTOR_NORM``).
_COINCIDENT_M: Final = 1e-9
# Between these a square of a distance is neither subnormal nor infinite, so its square root
# is the distance to within an ulp.
_SMALLEST_SQUARE: Final = 1e-290
_LARGEST_SQUARE: Final = 1e290


@_compiled(inline=True)
def _row_offsets(
    position: FloatArray, index: IntArray, a: int, rx: FloatArray, ry: FloatArray, sq: FloatArray
) -> None:
    """Offsets ``r = x_i − x_a`` of robot a's listed neighbours and ``|r|²``; 0 on padding."""
    ax = position[a, 0]
    ay = position[a, 1]
    for j in range(index.shape[1]):
        b = index[a, j]
        if b < 0:
            rx[j] = 0.0
            ry[j] = 0.0
        else:
            rx[j] = position[b, 0] - ax
            ry[j] = position[b, 1] - ay
        sq[j] = rx[j] * rx[j] + ry[j] * ry[j]


@_compiled(inline=True)
def _is_hidden(rx: FloatArray, ry: FloatArray, sq: FloatArray, j: int) -> bool:
    """The Gabriel-graph test of ``herding.hidden_neighbours`` for slot j of one row.

    Slot j is hidden when some listed neighbour i has ``r_i · r_j > |r_i|²``. Slot j itself,
    padding and a neighbour standing on the robot (``r_i = 0``) never pass it.
    """
    for i in range(rx.size):  # noqa: SIM110 (any() over a generator does not compile)
        if rx[i] * rx[j] + ry[i] * ry[j] > sq[i]:
            return True
    return False


@_compiled()
def hidden_mask(position: FloatArray, index: IntArray, out_hidden: BoolArray) -> None:
    """Mark the hidden neighbours of every robot (:func:`_is_hidden`).

    Args:
        position: (N, 2) finite positions, in metres.
        index: (N, k) neighbour indices, −1 padded (anywhere in a row).
        out_hidden: (N, k) False prefilled; receives True where a real neighbour is hidden.
    """
    n, k = index.shape
    rx = np.empty(k)
    ry = np.empty(k)
    sq = np.empty(k)
    for a in range(n):
        _row_offsets(position, index, a, rx, ry, sq)
        for j in range(k):
            if index[a, j] >= 0 and _is_hidden(rx, ry, sq, j):
                out_hidden[a, j] = True


@_compiled(inline=True)
def _herd_target(
    position: FloatArray,
    a: int,
    b: int,
    away_x: float,
    away_y: float,
    square: float,
    spacing_m: float,
    floor_m: float,
    normal: FloatArray,
) -> tuple[float, float, float]:
    """Eq. 3 for neighbour b of robot a (``away = x_a − x_b``): ``(p_x, p_y, raw weight)``.

    ``p = x_b + D u`` with ``u = away / |away|``, or ``± normal[a]`` (``+`` when ``a > b``,
    the tie-break of herding's module docstring) where ``|away|`` is below the coincidence
    threshold; raw weight ``1 / max(|away|, floor_m)``. ``square`` is ``|away|²`` as
    computed by the caller: ``|away|`` is its square root (within an ulp of ``hypot``, which
    costs 15 times as much, about 8 ms per 100,000 robots at k = 6), and ``hypot`` only
    where the square under- or overflows.
    """
    if _SMALLEST_SQUARE < square < _LARGEST_SQUARE:
        distance = math.sqrt(square)
    else:
        distance = math.hypot(away_x, away_y)
    if distance >= _COINCIDENT_M:
        inverse = 1.0 / distance
        unit_x = away_x * inverse
        unit_y = away_y * inverse
    else:
        sign = 1.0 if a > b else -1.0
        unit_x = sign * normal[a, 0]
        unit_y = sign * normal[a, 1]
    target_x = position[b, 0] + spacing_m * unit_x
    target_y = position[b, 1] + spacing_m * unit_y
    return target_x, target_y, 1.0 / max(distance, floor_m)


@_compiled()
def herd_positions(
    position: FloatArray,
    index: IntArray,
    spacing_m: float,
    floor_m: float,
    normal: FloatArray,
    out_herd: FloatArray,
    out_target: FloatArray,
    out_weight: FloatArray,
    out_has: BoolArray,
) -> None:
    """Eq. 3 for every robot: per-neighbour points, normalised weights, herding position.

    Args:
        position: (N, 2) finite positions, in metres.
        index: (N, k) neighbour indices, −1 padded; a robot must not list itself.
        spacing_m: The spacing D, in metres.
        floor_m: Distance below which a neighbour weighs as if that far, in metres (> 0).
        normal: (N, 2) direction used for a coincident neighbour (see :func:`_herd_target`).
        out_herd: (N, 2) receives h; the robot's own position without neighbours.
        out_target: (N, k, 2) receives the points ``p_i`` (own position on padding).
        out_weight: (N, k) receives the normalised weights (0 on padding).
        out_has: (N,) receives whether a robot has a neighbour.
    """
    n, k = index.shape
    raw = np.empty(k)
    for a in range(n):
        ax = position[a, 0]
        ay = position[a, 1]
        total = 0.0
        for j in range(k):
            b = index[a, j]
            if b < 0:
                raw[j] = 0.0
                out_target[a, j, 0] = ax
                out_target[a, j, 1] = ay
                continue
            away_x = ax - position[b, 0]
            away_y = ay - position[b, 1]
            square = away_x * away_x + away_y * away_y
            out_target[a, j, 0], out_target[a, j, 1], raw[j] = _herd_target(
                position, a, b, away_x, away_y, square, spacing_m, floor_m, normal
            )
            total += raw[j]
        has = total > 0.0
        scale = total if has else 1.0
        herd_x = 0.0
        herd_y = 0.0
        for j in range(k):
            weight = raw[j] / scale
            out_weight[a, j] = weight
            herd_x += weight * out_target[a, j, 0]
            herd_y += weight * out_target[a, j, 1]
        out_has[a] = has
        out_herd[a, 0] = herd_x if has else ax
        out_herd[a, 1] = herd_y if has else ay


@_compiled()
def herd_neighbourhood_rows(
    first: int,
    end: int,
    position: FloatArray,
    velocity: FloatArray,
    found_index: IntArray,
    spacing_m: float,
    floor_m: float,
    normal: FloatArray,
    out_visible: BoolArray,
    out_herd: FloatArray,
    out_error: FloatArray,
    out_error_rate: FloatArray,
    out_mean_velocity: FloatArray,
    out_has: BoolArray,
) -> None:
    """Everything herding needs per (robot, neighbour), one robot's row at a time.

    The per-robot formulation of :func:`herd_neighbourhood`, for robots ``first`` to
    ``end − 1``: what that kernel falls back to for a block with an unusual row (a
    coincident neighbour, a square distance out of range), and its reference in the tests.

    For robot a: mark which neighbours of its row of ``found_index`` are visible (real
    and not hidden, :func:`_is_hidden`); then, over the visible ones in their order,
    eq. 3's herding position h with its normalised weights w (:func:`_herd_target`), the
    position error ``e = h − x_a``, the error rate ``ė = Σ w_i v_i − v_a`` and the plain
    mean velocity ``v̄`` of the neighbours (velocity matching). A robot without a visible
    neighbour gets ``h = x_a`` and ``e = ė = v̄ = 0``.

    Args:
        first: First robot to compute.
        end: One past the last.
        position: (N, 2) finite positions, in metres.
        velocity: (N, 2) finite velocities, in m/s.
        found_index: (N, k) neighbours from the search, −1 padded.
        spacing_m: The spacing D, in metres.
        floor_m: Distance below which a neighbour weighs as if that far, in metres (> 0).
        normal: (N, 2) direction used for a coincident neighbour.
        out_visible: (N, k) receives which entries of ``found_index`` are visible
            (:func:`compact_visible` makes the neighbourhood of them).
        out_herd: (N, 2) receives h, in metres.
        out_error: (N, 2) receives e, in metres.
        out_error_rate: (N, 2) receives ė, in m/s.
        out_mean_velocity: (N, 2) receives v̄, in m/s.
        out_has: (N,) receives whether a robot has a visible neighbour.
    """
    k = found_index.shape[1]
    rx = np.empty(k)
    ry = np.empty(k)
    sq = np.empty(k)
    raw = np.empty(k)
    target_x = np.empty(k)
    target_y = np.empty(k)
    neighbour_vx = np.empty(k)
    neighbour_vy = np.empty(k)
    for a in range(first, end):
        _row_offsets(position, found_index, a, rx, ry, sq)
        count = 0
        total = 0.0
        for j in range(k):
            b = found_index[a, j]
            visible = not (b < 0 or _is_hidden(rx, ry, sq, j))
            out_visible[a, j] = visible
            if not visible:
                continue
            # x_a − x_b is exactly −(x_b − x_a): rounding to nearest is symmetric.
            target_x[count], target_y[count], raw[count] = _herd_target(
                position, a, b, -rx[j], -ry[j], sq[j], spacing_m, floor_m, normal
            )
            total += raw[count]
            neighbour_vx[count] = velocity[b, 0]
            neighbour_vy[count] = velocity[b, 1]
            count += 1
        has = total > 0.0
        out_has[a] = has
        if not has:
            out_herd[a, 0] = position[a, 0]
            out_herd[a, 1] = position[a, 1]
            out_error[a, 0] = 0.0
            out_error[a, 1] = 0.0
            out_error_rate[a, 0] = 0.0
            out_error_rate[a, 1] = 0.0
            out_mean_velocity[a, 0] = 0.0
            out_mean_velocity[a, 1] = 0.0
            continue
        share = 1.0 / count
        herd_x = 0.0
        herd_y = 0.0
        herd_vx = 0.0
        herd_vy = 0.0
        mean_vx = 0.0
        mean_vy = 0.0
        for j in range(count):
            weight = raw[j] / total
            herd_x += weight * target_x[j]
            herd_y += weight * target_y[j]
            herd_vx += weight * neighbour_vx[j]
            herd_vy += weight * neighbour_vy[j]
            mean_vx += share * neighbour_vx[j]
            mean_vy += share * neighbour_vy[j]
        out_herd[a, 0] = herd_x
        out_herd[a, 1] = herd_y
        out_error[a, 0] = herd_x - position[a, 0]
        out_error[a, 1] = herd_y - position[a, 1]
        out_error_rate[a, 0] = herd_vx - velocity[a, 0]
        out_error_rate[a, 1] = herd_vy - velocity[a, 1]
        out_mean_velocity[a, 0] = mean_vx
        out_mean_velocity[a, 1] = mean_vy


# Robots per block of :func:`herd_neighbourhood`: its (k, block) scratch rows stay in L1.
_HERD_BLOCK: Final = 64


@_compiled()
def herd_neighbourhood(
    lo: int,
    hi: int,
    position: FloatArray,
    velocity: FloatArray,
    found_index: IntArray,
    spacing_m: float,
    floor_m: float,
    normal: FloatArray,
    out_visible: BoolArray,
    out_herd: FloatArray,
    out_error: FloatArray,
    out_error_rate: FloatArray,
    out_mean_velocity: FloatArray,
    out_has: BoolArray,
) -> None:
    """Everything herding needs per (robot, neighbour), for blocks of robots at once.

    For each robot a of ``[lo, hi)``: mark which neighbours of its row of ``found_index``
    are visible (real and not hidden, :func:`_is_hidden`); then, over the visible ones in
    their order, eq. 3's herding position h with its normalised weights w
    (:func:`_herd_target`), the position error ``e = h − x_a``, the error rate
    ``ė = Σ w_i v_i − v_a`` and the plain mean velocity ``v̄`` of the neighbours (velocity
    matching). A robot without a visible neighbour gets ``h = x_a`` and ``e = ė = v̄ = 0``.

    The operations are those of :func:`herd_neighbourhood_rows`, one robot at a time, and
    so are the results, to the bit; only their layout differs. The neighbours of a block
    of ``_HERD_BLOCK`` robots are gathered once into (k, block) rows, slot by slot, and
    every later step is a branch-free loop over the block's robots for one slot (or one
    pair of slots, for the hidden test), which the compiler turns into SIMD square roots,
    divisions and comparisons. The per-robot code spent most of its time waiting on
    unpredictable branches (hidden or not) in front of a chain of square root and two
    divisions per neighbour: 1.3 ms against 0.5 ms for 10,000 robots at k = 6. A dropped
    slot adds ``-0.0`` to the sums, which leaves every sum as it was, so summing over all
    slots in order is summing over the kept ones in order. A block with a row the fast
    formulas do not cover (a neighbour within ``floor_m``, a square distance that under-
    or overflows) is computed by :func:`herd_neighbourhood_rows` instead.

    Args:
        lo: First robot computed.
        hi: One past the last robot computed.
        position: (N, 2) finite positions, in metres.
        velocity: (N, 2) finite velocities, in m/s.
        found_index: (N, k) neighbours from the search, −1 padded.
        spacing_m: The spacing D, in metres.
        floor_m: Distance below which a neighbour weighs as if that far, in metres (> 0).
        normal: (N, 2) direction used for a coincident neighbour.
        out_visible: (N, k) receives which entries of ``found_index`` are visible. The
            neighbourhood they make (:func:`compact_visible`) is built only when asked
            for: writing it here, 16 bytes per entry, was a sixth of the pass.
        out_herd: (N, 2) receives h, in metres.
        out_error: (N, 2) receives e, in metres.
        out_error_rate: (N, 2) receives ė, in m/s.
        out_mean_velocity: (N, 2) receives v̄, in m/s.
        out_has: (N,) receives whether a robot has a visible neighbour.
    """
    k = found_index.shape[1]
    size = _HERD_BLOCK
    rx = np.empty((k, size))
    ry = np.empty((k, size))
    sq = np.empty((k, size))
    bx = np.empty((k, size))  # neighbour positions and velocities
    by = np.empty((k, size))
    bvx = np.empty((k, size))
    bvy = np.empty((k, size))
    keep = np.empty((k, size), dtype=np.bool_)
    raw = np.empty((k, size))
    target_x = np.empty((k, size))
    target_y = np.empty((k, size))
    total = np.empty(size)
    count = np.empty(size)
    ax = np.empty(size)
    ay = np.empty(size)
    share = np.empty(size)
    divisor = np.empty(size)
    herd_x = np.empty(size)
    herd_y = np.empty(size)
    herd_vx = np.empty(size)
    herd_vy = np.empty(size)
    mean_vx = np.empty(size)
    mean_vy = np.empty(size)
    for first in range(lo, hi, size):
        end = min(first + size, hi)
        m = end - first
        # Gather: each robot's neighbours, slot by slot (padding: zero offsets).
        for r in range(m):
            a = first + r
            px = position[a, 0]
            py = position[a, 1]
            ax[r] = px
            ay[r] = py
            for j in range(k):
                b = found_index[a, j]
                if b < 0:
                    x = 0.0
                    y = 0.0
                    bx[j, r] = px
                    by[j, r] = py
                    bvx[j, r] = 0.0
                    bvy[j, r] = 0.0
                else:
                    nx = position[b, 0]
                    ny = position[b, 1]
                    x = nx - px
                    y = ny - py
                    bx[j, r] = nx
                    by[j, r] = ny
                    bvx[j, r] = velocity[b, 0]
                    bvy[j, r] = velocity[b, 1]
                rx[j, r] = x
                ry[j, r] = y
                sq[j, r] = x * x + y * y
                keep[j, r] = b >= 0
        # The hidden test (_is_hidden) for every pair of slots, across the block.
        for j in range(k):
            for i in range(k):
                for r in range(m):
                    keep[j, r] &= not (rx[i, r] * rx[j, r] + ry[i, r] * ry[j, r] > sq[i, r])
        # Eq. 3 per slot (_herd_target where the square is in range and d ≥ floor_m).
        usual = True
        for j in range(k):
            for r in range(m):
                square = sq[j, r]
                distance = math.sqrt(square)
                inverse = 1.0 / distance
                # 1 / max(d, floor_m) is 1 / d wherever it is read: a block in which a kept
                # neighbour is nearer than floor_m is computed by the per-robot code.
                raw[j, r] = inverse
                target_x[j, r] = bx[j, r] + spacing_m * (-rx[j, r] * inverse)
                target_y[j, r] = by[j, r] + spacing_m * (-ry[j, r] * inverse)
                fits = _SMALLEST_SQUARE < square < _LARGEST_SQUARE and distance >= floor_m
                usual &= fits or not keep[j, r]
        if not (usual and floor_m >= _COINCIDENT_M):
            herd_neighbourhood_rows(
                first,
                end,
                position,
                velocity,
                found_index,
                spacing_m,
                floor_m,
                normal,
                out_visible,
                out_herd,
                out_error,
                out_error_rate,
                out_mean_velocity,
                out_has,
            )
            continue
        for r in range(m):
            total[r] = 0.0
            count[r] = 0.0
        for j in range(k):
            for r in range(m):
                total[r] += raw[j, r] if keep[j, r] else -0.0
                count[r] += 1.0 if keep[j, r] else 0.0
        for r in range(m):
            a = first + r
            for j in range(k):
                out_visible[a, j] = keep[j, r]
        # Weighted sums over the slots in order; a dropped slot adds −0.0.
        for r in range(m):
            has = total[r] > 0.0
            share[r] = 1.0 / count[r] if has else 0.0
            divisor[r] = total[r] if has else 1.0
            herd_x[r] = 0.0
            herd_y[r] = 0.0
            herd_vx[r] = 0.0
            herd_vy[r] = 0.0
            mean_vx[r] = 0.0
            mean_vy[r] = 0.0
        for j in range(k):
            for r in range(m):
                kept = keep[j, r]
                weight = raw[j, r] / divisor[r]
                herd_x[r] += weight * target_x[j, r] if kept else -0.0
                herd_y[r] += weight * target_y[j, r] if kept else -0.0
                herd_vx[r] += weight * bvx[j, r] if kept else -0.0
                herd_vy[r] += weight * bvy[j, r] if kept else -0.0
                mean_vx[r] += share[r] * bvx[j, r] if kept else -0.0
                mean_vy[r] += share[r] * bvy[j, r] if kept else -0.0
        for r in range(m):
            a = first + r
            has = total[r] > 0.0
            out_has[a] = has
            out_herd[a, 0] = herd_x[r] if has else ax[r]
            out_herd[a, 1] = herd_y[r] if has else ay[r]
            out_error[a, 0] = herd_x[r] - ax[r] if has else 0.0
            out_error[a, 1] = herd_y[r] - ay[r] if has else 0.0
            out_error_rate[a, 0] = herd_vx[r] - velocity[a, 0] if has else 0.0
            out_error_rate[a, 1] = herd_vy[r] - velocity[a, 1] if has else 0.0
            out_mean_velocity[a, 0] = mean_vx[r] if has else 0.0
            out_mean_velocity[a, 1] = mean_vy[r] if has else 0.0


@_split_compiled()
def herd_neighbourhood_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`herd_neighbourhood` over robots ``[0, n)`` in ``chunks`` chunks of blocks."""
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, _HERD_BLOCK)
        herd_neighbourhood(lo, hi, *args)


@_compiled()
def compact_visible(
    found_index: IntArray,
    found_distance: FloatArray,
    visible: BoolArray,
    out_index: IntArray,
    out_distance: FloatArray,
) -> None:
    """The visible entries of each row moved to its front in their order, then padding.

    Args:
        found_index: (N, k) neighbours from the search, −1 padded.
        found_distance: (N, k) their distances, in metres.
        visible: (N, k) which entries are visible (from :func:`herd_neighbourhood`).
        out_index: (N, k) receives the visible neighbours, compacted, −1 padded.
        out_distance: (N, k) receives their distances, in metres, inf padded.
    """
    n, k = found_index.shape
    for a in range(n):
        count = 0
        for j in range(k):
            if visible[a, j]:
                out_index[a, count] = found_index[a, j]
                out_distance[a, count] = found_distance[a, j]
                count += 1
        for j in range(count, k):
            out_index[a, j] = -1
            out_distance[a, j] = math.inf


@_compiled()
def herding_votes(
    velocity: FloatArray,
    error: FloatArray,
    error_rate: FloatArray,
    heading_sin: FloatArray,
    heading_cos: FloatArray,
    reference_speed_m_s: FloatArray,
    kp_per_s: float,
    kd: float,
    speed_gain_per_s: float,
    out_direction: FloatArray,
    out_speed: FloatArray,
) -> None:
    """The PD vector of eq. 4–5 and the herding speed of every robot, in one pass.

    ``b = v + k_p e + k_d ė`` and ``max(v_ref + k_v (e · f), 0)`` with ``f`` the unit vector
    along the heading: ``herding.herd_direction_xy`` and ``herding.herd_speed_m_s`` without
    their (N, 2) temporaries.

    Args:
        velocity: (N, 2) robot velocities, in m/s.
        error: (N, 2) position errors e, in metres.
        error_rate: (N, 2) error rates ė, in m/s.
        heading_sin: (N,) sines of the headings (``_trig.sin_cos_into``).
        heading_cos: (N,) their cosines.
        reference_speed_m_s: (N,) the path term's speeds v_ref, in m/s.
        kp_per_s: k_p, in 1/s.
        kd: k_d, dimensionless.
        speed_gain_per_s: k_v, in 1/s.
        out_direction: (N, 2) receives b, in m/s.
        out_speed: (N,) receives the speeds, in m/s.
    """
    for a in range(velocity.shape[0]):
        out_direction[a, 0] = velocity[a, 0] + kp_per_s * error[a, 0] + kd * error_rate[a, 0]
        out_direction[a, 1] = velocity[a, 1] + kp_per_s * error[a, 1] + kd * error_rate[a, 1]
        along = error[a, 0] * heading_cos[a] + error[a, 1] * heading_sin[a]
        out_speed[a] = max(reference_speed_m_s[a] + speed_gain_per_s * along, 0.0)


@_compiled(inline=True)
def _vector_length(x: float, y: float) -> float:
    """``|(x, y)|``: the square root of the square, ``hypot`` only where it under- or overflows.

    As in :func:`_herd_target`: within an ulp of ``hypot``, which is a libm call costing
    several times as much; every vote's length is taken here, so the fused passes and the
    vote loop agree to the bit.
    """
    square = x * x + y * y
    if _SMALLEST_SQUARE < square < _LARGEST_SQUARE:
        return math.sqrt(square)
    return math.hypot(x, y)


@_compiled()
def vote_weights(
    vector: FloatArray,
    reference_speed_m_s: FloatArray,
    votes: BoolArray,
    active: BoolArray,
    weight: float,
    min_reference_speed_m_s: float,
    out_weight: FloatArray,
) -> None:
    """``weight · min(1, |vector| / max(v_ref, floor))`` where a robot votes, else 0.

    Herding's vote confidence (``herding._confidence``) and the mask, without temporaries.

    Args:
        vector: (N, 2) the vote's vectors, in m/s.
        reference_speed_m_s: (N,) the path term's speeds v_ref, in m/s.
        votes: (N,) robots with neighbours.
        active: (N,) robots being navigated.
        weight: The term's weight.
        min_reference_speed_m_s: Floor of v_ref, in m/s (> 0).
        out_weight: (N,) receives the weights.
    """
    for a in range(vector.shape[0]):
        if votes[a] and active[a]:
            length = _vector_length(vector[a, 0], vector[a, 1])
            reference = max(reference_speed_m_s[a], min_reference_speed_m_s)
            out_weight[a] = weight * min(length / reference, 1.0)
        else:
            out_weight[a] = 0.0


@_compiled(inline=True)
def _vote_weight(
    length: float,
    reference_speed_m_s: float,
    votes: bool,
    weight: float,
    min_reference_speed_m_s: float,
) -> float:
    """One robot of :func:`vote_weights` (``votes``: has neighbours and is active).

    ``length`` is :func:`_vector_length` of the vote's vector.
    """
    if not votes:
        return 0.0
    reference = max(reference_speed_m_s, min_reference_speed_m_s)
    return float(weight * min(length / reference, 1.0))


@_compiled(inline=True)
def _add_vote(
    x: float, y: float, length: float, w: float, gate: float, gated: bool
) -> tuple[float, float, float]:
    """One robot's vote as :func:`accumulate_vote` adds it: ``(scale·x, scale·y, w)``.

    ``length`` is :func:`_vector_length` of ``(x, y)``.
    """
    counts = math.isfinite(length) and length >= _NO_DIRECTION_NORM
    if not (math.isfinite(w) and w > 0.0):
        w = 0.0
    if gated:
        w = w * gate
    if counts:
        scale = w / length
    else:
        scale = 0.0
        x = 0.0
        y = 0.0
    return scale * x, scale * y, w


@_compiled()
def herding_vote_sums(
    lo: int,
    hi: int,
    path_direction: FloatArray,
    edge_urgency: FloatArray,
    nominal_speed_m_s: float,
    velocity: FloatArray,
    error: FloatArray,
    error_rate: FloatArray,
    mean_velocity: FloatArray,
    has_neighbours: BoolArray,
    active: BoolArray,
    heading_sin: FloatArray,
    heading_cos: FloatArray,
    reference_speed_m_s: FloatArray,
    kp_per_s: float,
    kd: float,
    speed_gain_per_s: float,
    herding_weight: float,
    matching: bool,
    matching_weight: float,
    min_reference_speed_m_s: float,
    out_dx: FloatArray,
    out_dy: FloatArray,
    out_speed_sum: FloatArray,
    out_speed_weight: FloatArray,
) -> None:
    """The vote sums of path following, herding and velocity matching, in one pass.

    Per robot, what ``NavigationController._vote_sums`` computes when its terms start
    with a herding term and (``matching``) its velocity-matching term, in the same order
    and with the same operations: the sums start from the path term's direction, the
    nominal speed and weight 1; then herding's vote (:func:`herding_votes`, its weight by
    :func:`vote_weights`) is added as :func:`accumulate_vote` adds it, edge-gated with a
    speed; then velocity matching's (the neighbours' mean velocity, no speed). Further
    terms add theirs to the outputs afterwards.

    Args:
        lo: First robot computed.
        hi: One past the last robot computed.
        path_direction: (N, 2) the path term's unit directions.
        edge_urgency: (N,) the path term's edge urgency (the gate is ``1 − urgency``).
        nominal_speed_m_s: The nominal speed.
        velocity: (N, 2) robot velocities, in m/s.
        error: (N, 2) herding position errors e, in metres.
        error_rate: (N, 2) their rates ė, in m/s.
        mean_velocity: (N, 2) the neighbours' mean velocities, in m/s.
        has_neighbours: (N,) robots with a visible neighbour.
        active: (N,) robots being navigated.
        heading_sin: (N,) sines of the headings (``_trig.sin_cos_into``).
        heading_cos: (N,) their cosines.
        reference_speed_m_s: (N,) the path term's speeds v_ref, in m/s.
        kp_per_s: k_p, in 1/s.
        kd: k_d, dimensionless.
        speed_gain_per_s: k_v, in 1/s.
        herding_weight: Weight of the herding vote.
        matching: Whether the velocity-matching vote is added.
        matching_weight: Weight of the velocity-matching vote.
        min_reference_speed_m_s: Floor of v_ref in the vote weights, in m/s (> 0).
        out_dx: (N,) receives the summed x components.
        out_dy: (N,) receives the summed y components.
        out_speed_sum: (N,) receives the weighted sum of speeds.
        out_speed_weight: (N,) receives the sum of speed weights.
    """
    for a in range(lo, hi):
        dx = path_direction[a, 0]
        dy = path_direction[a, 1]
        speed_sum = nominal_speed_m_s
        speed_weight = 1.0
        gate = 1.0 - edge_urgency[a]
        votes = has_neighbours[a] and active[a]
        reference = reference_speed_m_s[a]
        ex = error[a, 0]
        ey = error[a, 1]
        bx = velocity[a, 0] + kp_per_s * ex + kd * error_rate[a, 0]
        by = velocity[a, 1] + kp_per_s * ey + kd * error_rate[a, 1]
        along = ex * heading_cos[a] + ey * heading_sin[a]
        herd_speed = max(reference + speed_gain_per_s * along, 0.0)
        length = _vector_length(bx, by)
        w = _vote_weight(length, reference, votes, herding_weight, min_reference_speed_m_s)
        x, y, w = _add_vote(bx, by, length, w, gate, True)
        dx += x
        dy += y
        if math.isfinite(herd_speed):
            speed_weight += w
            speed_sum += w * max(herd_speed, 0.0)
        else:
            speed_weight += 0.0
            speed_sum += 0.0
        if matching:
            mx = mean_velocity[a, 0]
            my = mean_velocity[a, 1]
            length = _vector_length(mx, my)
            w = _vote_weight(length, reference, votes, matching_weight, min_reference_speed_m_s)
            x, y, w = _add_vote(mx, my, length, w, gate, True)
            dx += x
            dy += y
        out_dx[a] = dx
        out_dy[a] = dy
        out_speed_sum[a] = speed_sum
        out_speed_weight[a] = speed_weight


@_split_compiled()
def herding_vote_sums_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`herding_vote_sums` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        herding_vote_sums(lo, hi, *args)


# --- the navigation controller's reading checks and projection hints ------------------


@_compiled()
def usable_readings(
    position: FloatArray,
    velocity: FloatArray,
    yaw_rad: FloatArray,
    active: BoolArray,
    position_limit_m: float,
    speed_limit_m_s: float,
    out_usable: BoolArray,
    out_enabled: BoolArray,
) -> bool:
    """Which readings navigation can use, and which robots it navigates.

    A reading is usable when both position components are within ``position_limit_m`` of
    the origin, both velocity components within ``speed_limit_m_s`` and the yaw finite
    (a NaN fails every comparison): ``NavigationController.update``'s numpy test.

    Args:
        position: (N, 2) positions, in metres.
        velocity: (N, 2) velocities, in m/s.
        yaw_rad: (N,) yaws, in rad.
        active: (N,) robots to navigate (may be ``out_usable`` itself: every robot).
        position_limit_m: Largest plausible coordinate, in metres.
        speed_limit_m_s: Largest plausible velocity component, in m/s.
        out_usable: (N,) receives whether each reading is usable.
        out_enabled: (N,) receives ``active & usable``.

    Returns:
        Whether every reading is usable.
    """
    every = True
    for a in range(yaw_rad.size):
        usable = (
            abs(position[a, 0]) <= position_limit_m
            and abs(position[a, 1]) <= position_limit_m
            and abs(velocity[a, 0]) <= speed_limit_m_s
            and abs(velocity[a, 1]) <= speed_limit_m_s
            and math.isfinite(yaw_rad[a])
        )
        out_usable[a] = usable
        out_enabled[a] = active[a] and usable
        every &= usable
    return every


@_compiled()
def advance_hints(
    s: FloatArray,
    along_track_speed_m_s: FloatArray,
    period_s: float,
    limit_m: float,
    usable: BoolArray,
    wrap: int,
    length_m: float,
    hint: FloatArray,
    out_hint: FloatArray,
) -> bool:
    """Next projection hints: ``s`` advanced by the along-track speed times the period.

    Per robot, ``NavigationController.update``'s numpy steps: the advance clipped to
    ``± limit_m``, the sum wrapped (closed) or clamped (open) onto the path, kept where
    the reading is usable (else the old hint).

    Returns:
        False (outputs unusable) if a sum was too large for the fast wrap (or not
        finite): the caller then takes the numpy steps, which wrap exactly.
    """
    for a in range(s.size):
        advance = min(max(along_track_speed_m_s[a] * period_s, -limit_m), limit_m)
        wrapped, ok = _bring_onto_path(s[a] + advance, wrap, length_m)
        if not ok:
            return False
        out_hint[a] = wrapped if usable[a] else hint[a]
    return True


# --- the navigation controller's vote combination and mobility clamp --------------------

_PI: Final = math.pi
_TWO_PI: Final = 2.0 * math.pi
# desired._FAST_WRAP_LIMIT_RAD: above it, wrap_angle uses the exact (modulo) formula.
_FAST_WRAP_LIMIT_RAD: Final = 1e9
# desired.MIN_VECTOR_NORM: shorter vectors have no direction.
_NO_DIRECTION_NORM: Final = 1e-9


@_compiled(inline=True)
def _wrap_one(angle: float) -> float:
    """One angle wrapped into [−π, π), by the formula ``desired.wrap_angle`` uses for it.

    ``wrap_angle`` picks its formula from the largest magnitude in the whole array; this
    picks it from the angle's own. The two agree to rounding (below 1e-6 rad for angles
    under 1e9 rad, exactly for angles under 2π).
    """
    magnitude = abs(angle)
    if magnitude < _PI:
        return angle
    if not magnitude < _FAST_WRAP_LIMIT_RAD:
        if not math.isfinite(angle):
            return math.nan
        exact = (angle + _PI) % _TWO_PI - _PI
        return -_PI if exact >= _PI else exact
    wrapped = angle - _TWO_PI * math.floor((angle + _PI) * (1.0 / _TWO_PI))
    if wrapped >= _PI:
        wrapped -= _TWO_PI
    if wrapped < -_PI:
        wrapped += _TWO_PI
    return wrapped


# Squared lengths that decide ``hypot(x, y) ≥ _NO_DIRECTION_NORM`` without the hypot:
# both it and the square root of the rounded square are within a few ulps of the true
# length, far inside this relative band around the threshold's square.
_NO_DIRECTION_SQUARE_BELOW: Final = _NO_DIRECTION_NORM**2 * (1.0 - 1e-9)
_NO_DIRECTION_SQUARE_ABOVE: Final = _NO_DIRECTION_NORM**2 * (1.0 + 1e-9)


@_compiled(inline=True)
def _has_direction(x: float, y: float) -> bool:
    """``isfinite(hypot(x, y)) and hypot(x, y) ≥ _NO_DIRECTION_NORM``, exactly.

    The hypot (a libm call as costly as the rest of the clamp) only decides squares near
    the threshold, or ones that may under- or overflow.
    """
    square = x * x + y * y
    if _NO_DIRECTION_SQUARE_ABOVE <= square < _LARGEST_SQUARE:
        return True
    if _SMALLEST_SQUARE < square <= _NO_DIRECTION_SQUARE_BELOW:
        return False
    length = math.hypot(x, y)
    return math.isfinite(length) and length >= _NO_DIRECTION_NORM


@_compiled()
def accumulate_vote(
    direction: FloatArray,
    weight: FloatArray,
    gate: FloatArray,
    gated: bool,
    speed: FloatArray,
    has_speed: bool,
    dx: FloatArray,
    dy: FloatArray,
    speed_sum: FloatArray,
    speed_weight: FloatArray,
) -> None:
    """Add one term's vote to the running sums of ``NavigationController._combine``.

    Per robot: the vote's direction counts where its length is finite and at least
    ``MIN_VECTOR_NORM``; its weight where finite and positive (else 0), times the gate
    when the vote is edge-gated. ``d += w · u / |u|``; where the vote asks for a speed and
    it is finite, ``speed_weight += w`` and ``speed_sum += w · max(speed, 0)``.

    Args:
        direction: (N, 2) the vote's directions (any length, maybe not finite).
        weight: (N,) the vote's weights (maybe not finite).
        gate: (N,) ``1 − edge_urgency``; read only when ``gated``.
        gated: Whether the vote is faded near the edges.
        speed: (N,) the vote's speeds; read only when ``has_speed``.
        has_speed: Whether the vote asks for a speed.
        dx: (N,) running sum of x components, updated in place.
        dy: (N,) running sum of y components, updated in place.
        speed_sum: (N,) running weighted sum of speeds, updated in place.
        speed_weight: (N,) running sum of speed weights, updated in place.
    """
    for a in range(direction.shape[0]):
        x = direction[a, 0]
        y = direction[a, 1]
        length = _vector_length(x, y)
        counts = math.isfinite(length) and length >= _NO_DIRECTION_NORM
        w = weight[a]
        if not (math.isfinite(w) and w > 0.0):
            w = 0.0
        if gated:
            w = w * gate[a]
        if counts:
            scale = w / length
        else:
            scale = 0.0
            x = 0.0
            y = 0.0
        dx[a] += scale * x
        dy[a] += scale * y
        if has_speed:
            s = speed[a]
            if math.isfinite(s):
                speed_weight[a] += w
                speed_sum[a] += w * max(s, 0.0)
            else:
                speed_weight[a] += 0.0
                speed_sum[a] += 0.0


@_compiled()
def steer_and_clamp(
    lo: int,
    hi: int,
    direction: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    speed_sum: FloatArray,
    speed_weight: FloatArray,
    has_terms: bool,
    wanted_rad: FloatArray,
    wanted_cos_error: FloatArray,
    path_speed_m_s: FloatArray,
    speed_limit_m_s: FloatArray,
    nominal_speed_m_s: float,
    yaw_rad: FloatArray,
    velocity: FloatArray,
    enabled: BoolArray,
    max_speed_m_s: FloatArray,
    max_accel_m_s2: FloatArray,
    max_turn_rate_rad_s: FloatArray,
    period_s: float,
    out_heading: FloatArray,
    out_speed: FloatArray,
) -> None:
    """The end of ``NavigationController.update`` in one pass: heading, speed, clamps.

    Per robot, the operations of ``_combine`` after the votes (heading of ``d``, else of
    the path direction; speed ``speed_sum / speed_weight``, else nominal, capped by the
    braking profile), the ``max(cos e, 0)`` factor, ``limits.clamp_to_mobility`` with the
    current speed ``|velocity|`` and heading ``yaw``, and the substitution for robots not
    enabled (speed 0, heading the wrapped yaw).

    Args:
        lo: First robot computed.
        hi: One past the last robot computed.
        direction: (N, 2) the path term's unit directions.
        dx: (N,) summed x components of the votes; read only when ``has_terms``.
        dy: (N,) summed y components; read only when ``has_terms``.
        speed_sum: (N,) weighted sum of speeds; read only when ``has_terms``.
        speed_weight: (N,) sum of speed weights; read only when ``has_terms``.
        has_terms: Whether any term besides path following voted.
        wanted_rad: (N,) numpy's ``arctan2`` of ``(dy, dx)`` with terms, else of the path
            direction: its SIMD loop is about 9 times as fast as libm's ``atan2`` and
            differs from it by at most an ulp. Where ``d`` has no direction the pass takes
            libm's ``atan2`` of the path direction itself.
        wanted_cos_error: (N,) ``cos(wanted_rad − yaw_rad)`` (``_trig.sin_cos_into``), the
            factor on the requested speed; where ``d`` has no direction the pass takes
            libm's cosine of its own heading error.
        path_speed_m_s: (N,) the path term's speeds (used without terms).
        speed_limit_m_s: (N,) the braking profile.
        nominal_speed_m_s: The nominal speed.
        yaw_rad: (N,) current headings (finite or not).
        velocity: (N, 2) current velocities.
        enabled: (N,) robots navigated.
        max_speed_m_s: (N,) speed limits (≥ 0 or +inf).
        max_accel_m_s2: (N,) acceleration limits (≥ 0 or +inf).
        max_turn_rate_rad_s: (N,) yaw-rate limits (≥ 0 or +inf).
        period_s: The navigation period, in s (> 0).
        out_heading: (N,) receives the desired headings, in [−π, π).
        out_speed: (N,) receives the desired speeds.
    """
    for a in range(lo, hi):
        yaw = yaw_rad[a]
        if not enabled[a]:
            out_heading[a] = _wrap_one(yaw)
            out_speed[a] = 0.0
            continue
        if has_terms:
            x = dx[a]
            y = dy[a]
            request = speed_sum[a] / speed_weight[a]
            if _has_direction(x, y):
                wanted = wanted_rad[a]
                cos_error = wanted_cos_error[a]
            else:
                wanted = math.atan2(direction[a, 1], direction[a, 0])
                cos_error = math.cos(_wrap_one(wanted - yaw))
            if not math.isfinite(request):
                request = nominal_speed_m_s
            request = min(request, speed_limit_m_s[a])
        else:
            wanted = wanted_rad[a]
            cos_error = wanted_cos_error[a]
            request = path_speed_m_s[a]
        request = request * max(cos_error, 0.0)
        # limits.clamp_to_mobility, one robot.
        max_speed = max_speed_m_s[a] if max_speed_m_s[a] > 0.0 else 0.0
        accel = max_accel_m_s2[a] if max_accel_m_s2[a] > 0.0 else 0.0
        turn = max_turn_rate_rad_s[a] if max_turn_rate_rad_s[a] > 0.0 else 0.0
        max_speed_change = accel * period_s
        max_heading_change = turn * period_s
        vx = velocity[a, 0]
        vy = velocity[a, 1]
        current_speed = math.sqrt(vx**2 + vy**2)
        if not math.isfinite(current_speed):
            current_speed = 0.0
        speed = request if math.isfinite(request) else 0.0
        speed = min(max(speed, current_speed - max_speed_change), current_speed + max_speed_change)
        out_speed[a] = min(max(speed, 0.0), max_speed)
        current_known = math.isfinite(yaw)
        reference = _wrap_one(yaw if current_known else 0.0)
        wanted = _wrap_one(wanted) if math.isfinite(wanted) else reference
        if not current_known:
            reference = wanted
        change = _wrap_one(wanted - reference)
        change = min(max(change, -max_heading_change), max_heading_change)
        out_heading[a] = _wrap_one(reference + change)


@_split_compiled()
def steer_and_clamp_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`steer_and_clamp` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        steer_and_clamp(lo, hi, *args)


# --- path following: from the targets to directions, speeds and track velocities --------


@_compiled()
def follow_path(
    lo: int,
    hi: int,
    position: FloatArray,
    velocity: FloatArray,
    s: FloatArray,
    lateral: FloatArray,
    tangent: FloatArray,
    braking_decel_m_s2: FloatArray,
    half_width_m: float,
    edge_margin_m: float,
    lookahead_m: float,
    return_lead_m: float,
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
    :func:`follow_targets`. Robots ``[lo, hi)`` only.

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
        on_path, ok = _bring_onto_path(here + lookahead_m, wrap, length_m)
        if not ok:
            return False
        j, fraction = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
        tx = table[j, VERTEX_X] + fraction * table[j, SEGMENT_X]
        ty = table[j, VERTEX_Y] + fraction * table[j, SEGMENT_Y]
        if keep_lane:
            lane = min(max(offset, -lane_limit_m), lane_limit_m)
            ux, uy = _tangent_one(table, j, fraction)
            tx -= uy * lane
            ty += ux * lane
        if urgency > 0.0:
            on_path, ok = _bring_onto_path(here + return_lead_m, wrap, length_m)
            if not ok:
                return False
            j, fraction = _locate_one(on_path, table, bucket_per_m, bucket_segment, buckets_exact)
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


@_split_compiled()
def follow_path_split(chunks: int, n: int, *args: Any) -> bool:
    """:func:`follow_path` over robots ``[0, n)`` in ``chunks`` chunks: True if all were."""
    failed = 0
    for chunk in prange(chunks):
        lo, hi = _chunk_rows(chunk, chunks, n, 1)
        failed += 0 if follow_path(lo, hi, *args) else 1
    return failed == 0


@_compiled()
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
        if distance >= _NO_DIRECTION_NORM:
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


# --- obstacle avoidance: herd mates near contact -----------------------------------------


@_compiled()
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
    ``probe_cap_m`` (as ``obstacles._clip_length``, lengths by :func:`_vector_length`), and
    the gap between the footprints,
    ``d − r_a − r_b``; the pair is kept where ``gap − |p| < clearance_m``. One pass over the
    (N, k) entries, the cheap tests first: ≈ 0.25 ms per update at 10,000 robots, k = 6,
    where the numpy passes over every pair cost 3.7 ms, for the few pairs kept.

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
            length = _vector_length(x, y)
            if length > probe_cap_m:
                scale = probe_cap_m / length
                x *= scale
                y *= scale
                length = _vector_length(x, y)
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
