"""Footprint contacts of the reduced-order plant, found over a sorted cell grid in O(N log N).

Two robots ``i < j`` are *in contact* when their centres are closer than the sum of their
footprint radii, ``|p_i − p_j| < r_i + r_j`` (strict: touching footprints are not in
contact). The plant reports the current pairs and counts *contact events*: a pair that was
not in contact at the previous check and is now.

Method (no O(N²) step, no Python loop over robots): the ground plane is cut into square
cells of side ``2·max(r)``, so any two robots in contact sit in the same or in adjacent
cells. Robots are sorted by cell key (the previous check's order is reused as a warm start,
which makes the stable sort nearly linear while robots move little between checks); each
occupied cell is then paired with itself and with four of its eight neighbours
(``(+1, −1)``, ``(+1, 0)``, ``(+1, +1)``, ``(0, +1)``), which visits every unordered pair
of neighbouring cells exactly once. When the occupied area is compact, neighbours are
looked up in a dense table from cell to occupied cell (kept between checks); otherwise by
binary search over the occupied cells. Robots spread over more than 2³⁰ cells per axis
fall back to :class:`scipy.spatial.cKDTree`. Candidate pairs are finally filtered by the
exact distance test, with the same arithmetic wherever they came from.

:func:`find_contact_pairs` runs that grid as one compiled pass (numba: two counting sorts
into cells, the coordinates gathered in cell order, then a sweep that pairs each cell
with the same four neighbours, one finger per neighbour column);
:func:`find_contact_pairs_numpy` is the numpy formulation above, which it falls back
on for groups spread over more than 2³⁰ cells per axis and which the tests compare it
with (the same pairs: the test on a pair does not depend on which robot comes first).

:class:`ContactTracker` keeps a Verlet list on top (the pairs within the contact distance
plus a skin), so most checks only re-test those pairs and the grid is rebuilt only after
some robot has moved by half the skin. A check is two compiled passes (the movement test,
then the exact test on the candidates merged with the previous pairs to count the new
ones); the same check as numpy passes is a test oracle
(``tests/sim_backend/reduced_order_reference.py``), which the tests compare it with. The
adaptive skin (see :class:`ContactTracker`) trades rarer rebuilds for more candidates to
re-test while robots cross each other. A k-d tree (``cKDTree.query_pairs``) for every
check is slower than one control period for large groups, hence the grid and the list.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from herdsman.controller.compiled import compiled
from herdsman.controller.hal.types import FloatArray, IntArray

_EMPTY_PAIRS_SHAPE = (0, 2)
_DENSE_TABLE_CELLS_PER_ROBOT = 16
"""A dense cell table is used while it has at most this many cells per robot."""
_DENSE_TABLE_MIN_CELLS = 1 << 16
"""…or at most this many cells, whichever is larger (small groups spread out a little)."""
_MAX_CELL_SPAN = 1 << 30
"""Cells per axis beyond which int64 cell keys could overflow: use the k-d tree instead."""
_SKIN_SHRINK_CHECKS = 8
"""An adaptive skin halves (toward its start) once a Verlet list has lasted this many checks."""
_SKIN_GROW_CHECKS = 32
"""…unless it holds few candidates: then it doubles while lists last fewer checks than this."""
_FEW_CANDIDATES_PER_ROBOT = 1
"""A list of at most this many candidate pairs per robot is cheap to re-test: grow the skin."""
_MANY_CANDIDATES_PER_ROBOT = 4
"""Only a list of more candidate pairs per robot than this shrinks the skin."""


def _empty_pairs() -> IntArray:
    return np.zeros(_EMPTY_PAIRS_SHAPE, dtype=np.intp)


def _expand_cell_pairs(
    start_a: IntArray, count_a: IntArray, start_b: IntArray, count_b: IntArray
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Every (member of cell a, member of cell b) combination, for many cell pairs at once.

    Args:
        start_a: (P,) first sorted position of each pair's first cell.
        count_a: (P,) number of robots in it.
        start_b: (P,) first sorted position of each pair's second cell.
        count_b: (P,) number of robots in it.

    Returns:
        Sorted positions of the two robots of every combination and their ranks inside
        their cells (the ranks let the caller keep one ordering of a same-cell pair).
    """
    combinations = count_a * count_b
    total = int(combinations.sum())
    pair_of = np.repeat(np.arange(combinations.size, dtype=np.intp), combinations)
    first = np.cumsum(combinations) - combinations
    local = np.arange(total, dtype=np.intp) - first[pair_of]
    size_b = count_b[pair_of]
    rank_a = local // size_b
    rank_b = local - rank_a * size_b
    return start_a[pair_of] + rank_a, start_b[pair_of] + rank_b, rank_a, rank_b


class ContactWorkspace:
    """Buffers that one group's checks reuse: the last sort order and the cell table.

    Attributes:
        order: Permutation that sorted robots by cell at the last check, or ``None``.
    """

    def __init__(self) -> None:
        self.order: IntArray | None = None
        self._cell_table = np.zeros(0, dtype=np.int32)

    def cell_table(self, n_cells: int) -> npt.NDArray[np.int32]:
        """A table of at least ``n_cells`` entries, all −1; callers leave it all −1."""
        if self._cell_table.size < n_cells:
            self._cell_table = np.full(n_cells, -1, dtype=np.int32)
        return self._cell_table


def _grid_candidates(
    x_m: FloatArray, y_m: FloatArray, cell_size_m: float, workspace: ContactWorkspace
) -> tuple[IntArray, IntArray] | None:
    """Candidate pairs from the cell grid.

    Args:
        x_m: (N,) finite centre x positions, N ≥ 2.
        y_m: (N,) finite centre y positions.
        cell_size_m: Cell side, at least the largest contact distance.
        workspace: Buffers kept between checks; its order is updated.

    Returns:
        Robot indices ``i``, ``j`` of every candidate pair (each unordered pair once), or
        ``None`` when the group spreads over too many cells for int64 keys.
    """
    n = x_m.shape[0]
    x_low, y_low = float(x_m.min()), float(y_m.min())
    per_cell = 1.0 / cell_size_m
    # Python floats round exactly as numpy's float64 below, so these are the largest cells.
    x_span = (float(x_m.max()) - x_low) * per_cell
    y_span = (float(y_m.max()) - y_low) * per_cell
    if not (x_span <= _MAX_CELL_SPAN and y_span <= _MAX_CELL_SPAN):  # also NaN: 0 · inf
        return None
    n_columns = int(x_span) + 3
    row_width = int(y_span) + 3
    # Offsets from the minimum are ≥ 0, so truncation is floor. One padding cell on each
    # side keeps the (dx, dy) = (+1, ±1) neighbours of a row from aliasing into the next
    # or previous column, and every neighbour key inside [0, n_columns · row_width).
    column = ((x_m - x_low) * per_cell).astype(np.int64)
    row = ((y_m - y_low) * per_cell).astype(np.int64)
    keys = (column + 1) * row_width + (row + 1)

    hint = workspace.order
    if hint is not None and hint.shape == (n,):
        order = hint[np.argsort(keys[hint], kind="stable")]
    else:
        order = np.argsort(keys, kind="stable")
    workspace.order = order
    sorted_keys = keys[order]

    new_cell = np.empty(n, dtype=np.bool_)
    new_cell[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new_cell[1:])
    cell_start = np.flatnonzero(new_cell)
    cell_count: IntArray = np.diff(np.append(cell_start, n)).astype(np.intp, copy=False)
    cell_key = sorted_keys[cell_start]

    offsets = (1, row_width - 1, row_width, row_width + 1)
    cells_a: list[IntArray] = []
    cells_b: list[IntArray] = []
    n_cells = n_columns * row_width
    if n_cells <= max(_DENSE_TABLE_CELLS_PER_ROBOT * n, _DENSE_TABLE_MIN_CELLS):
        # Compact group: a table from cell key to occupied-cell number, kept between
        # checks and left all −1 after each, answers every neighbour lookup in one gather.
        table = workspace.cell_table(n_cells)
        table[cell_key] = np.arange(cell_key.size, dtype=np.int32)
        for offset in offsets:
            neighbour = table[offset:][cell_key]
            hit = np.flatnonzero(neighbour >= 0)
            cells_a.append(hit)
            cells_b.append(neighbour[hit].astype(np.intp))
        table[cell_key] = -1
    else:
        # Occupied cells are unique and sorted. The (0, +1) neighbour can only be the next
        # occupied cell; the three cells of the next column are consecutive keys, so one
        # binary search finds the first and each next one is at most one position further.
        hit = np.flatnonzero(cell_key[1:] == cell_key[:-1] + 1)
        cells_a.append(hit)
        cells_b.append(hit + 1)
        last = cell_key.size - 1
        lower = np.searchsorted(cell_key, cell_key + offsets[1])
        for offset in offsets[1:]:
            found_at = np.minimum(lower, last)
            match = cell_key[found_at] == cell_key + offset
            hit = np.flatnonzero(match)
            cells_a.append(hit)
            cells_b.append(found_at[hit])
            lower += match  # the first position of a key ≥ the next offset's
    cell_a = np.concatenate(cells_a)
    cell_b = np.concatenate(cells_b)
    # Most occupied cells hold one robot: such pairs of cells are one pair of robots.
    count_a, count_b = cell_count[cell_a], cell_count[cell_b]
    single = (count_a == 1) & (count_b == 1)
    several = ~single
    across_a, across_b, _, _ = _expand_cell_pairs(
        cell_start[cell_a[several]],
        count_a[several],
        cell_start[cell_b[several]],
        count_b[several],
    )

    crowded = np.flatnonzero(cell_count >= 2)
    within_a, within_b, rank_a, rank_b = _expand_cell_pairs(
        cell_start[crowded], cell_count[crowded], cell_start[crowded], cell_count[crowded]
    )
    once = rank_a < rank_b
    position_a = np.concatenate([cell_start[cell_a[single]], across_a, within_a[once]])
    position_b = np.concatenate([cell_start[cell_b[single]], across_b, within_b[once]])
    return order[position_a], order[position_b]


@compiled
def _counting_sort(key: Any, n_keys: int, order: Any) -> None:
    """Stable counting sort: reorders ``order`` by ``key[order]``; keys in [0, n_keys)."""
    start = np.zeros(n_keys + 1, dtype=np.intp)
    for i in range(order.size):
        start[key[order[i]] + 1] += 1
    for c in range(n_keys):
        start[c + 1] += start[c]
    result = np.empty_like(order)
    for i in range(order.size):
        c = key[order[i]]
        result[start[c]] = order[i]
        start[c] += 1
    order[:] = result


@compiled
def _compiled_pairs(x_m: Any, y_m: Any, radius_m: Any, cell_size_m: float) -> Any:
    """Every pair in contact, over a cell grid, in one compiled pass (``find_contact_pairs``).

    The same grid as :func:`_grid_candidates` (cells of side ``cell_size_m``, each cell
    paired with itself and four neighbours), the same exact test on each candidate, and
    the pairs sorted by (i, j): a counting sort by ``i``, then each ``i``'s few partners.
    The caller has checked that the span fits int64 cell numbers.
    """
    n = x_m.size
    x_low = x_m.min()
    y_low = y_m.min()
    per_cell = 1.0 / cell_size_m
    column = np.empty(n, dtype=np.int64)
    row = np.empty(n, dtype=np.int64)
    for i in range(n):
        column[i] = np.int64((x_m[i] - x_low) * per_cell)
        row[i] = np.int64((y_m[i] - y_low) * per_cell)
    n_columns = column.max() + 1
    n_rows = row.max() + 1
    order = np.arange(n)
    if n_columns <= 4 * n + 4096 and n_rows <= 4 * n + 4096:
        _counting_sort(row, n_rows, order)  # least significant first: a radix sort
        _counting_sort(column, n_columns, order)
    else:
        key = column * n_rows + row
        order = np.argsort(key, kind="mergesort")
    sorted_key = np.empty(n, dtype=np.int64)
    for p in range(n):
        sorted_key[p] = column[order[p]] * n_rows + row[order[p]]
    n_cells = 1
    for p in range(1, n):
        n_cells += sorted_key[p] != sorted_key[p - 1]
    cell_key = np.empty(n_cells, dtype=np.int64)
    cell_start = np.empty(n_cells + 1, dtype=np.intp)
    m = 0
    for p in range(n):
        if p == 0 or sorted_key[p] != sorted_key[p - 1]:
            cell_key[m] = sorted_key[p]
            cell_start[m] = p
            m += 1
    cell_start[n_cells] = n
    # The robots' coordinates in cell order: the tests below read them in sequence.
    sorted_x = np.empty(n)
    sorted_y = np.empty(n)
    sorted_r = np.empty(n)
    for p in range(n):
        sorted_x[p] = x_m[order[p]]
        sorted_y[p] = y_m[order[p]]
        sorted_r[p] = radius_m[order[p]]
    # Pairs found, as (i, j) with i < j; grown when full.
    low = np.empty(max(n, 16), dtype=np.intp)
    high = np.empty(max(n, 16), dtype=np.intp)
    found = 0
    # The four neighbour cells of cell (a, b): (a, b + 1) and (a + 1, b − 1 … b + 1). One
    # finger per neighbour column: cells come in increasing order, so they only advance.
    finger_same = 0
    finger_next = 0
    for c in range(n_cells):
        a = cell_key[c] // n_rows
        b = cell_key[c] - a * n_rows
        first_same = cell_key[c] + 1 if b + 1 < n_rows else cell_key[c]
        while finger_same < n_cells and cell_key[finger_same] < first_same:
            finger_same += 1
        next_low = (a + 1) * n_rows + max(b - 1, 0)
        next_high = (a + 1) * n_rows + min(b + 1, n_rows - 1)
        while finger_next < n_cells and cell_key[finger_next] < next_low:
            finger_next += 1
        # (a, b + 1), when occupied, is the next cell in cell order: the rest of this cell
        # and that cell are one run of positions. The three cells of the next column have
        # consecutive keys: another run.
        run_end = cell_start[c + 1]
        if b + 1 < n_rows and finger_same < n_cells and cell_key[finger_same] == cell_key[c] + 1:
            run_end = cell_start[finger_same + 1]
        stop = finger_next
        while stop < n_cells and cell_key[stop] <= next_high:
            stop += 1
        for p in range(cell_start[c], cell_start[c + 1]):
            i = order[p]
            for part in range(2):
                begin = p + 1 if part == 0 else cell_start[finger_next]
                end = run_end if part == 0 else cell_start[stop]
                for q in range(begin, end):
                    gap_x = sorted_x[p] - sorted_x[q]
                    gap_y = sorted_y[p] - sorted_y[q]
                    reach = sorted_r[p] + sorted_r[q]
                    if gap_x * gap_x + gap_y * gap_y < reach * reach:
                        if found == low.size:
                            wider_low = np.empty(2 * found, dtype=np.intp)
                            wider_high = np.empty(2 * found, dtype=np.intp)
                            wider_low[:found] = low[:found]
                            wider_high[:found] = high[:found]
                            low = wider_low
                            high = wider_high
                        j = order[q]
                        low[found] = min(i, j)
                        high[found] = max(i, j)
                        found += 1
    # Sorted by (i, j): counting sort by i, then insertion among each i's partners.
    start = np.zeros(n + 1, dtype=np.intp)
    for f in range(found):
        start[low[f] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    pairs = np.empty((found, 2), dtype=np.intp)
    fill = start[:-1].copy()
    for f in range(found):
        i = low[f]
        position = fill[i]
        fill[i] += 1
        while position > start[i] and pairs[position - 1, 1] > high[f]:
            pairs[position, 1] = pairs[position - 1, 1]
            position -= 1
        pairs[position, 1] = high[f]
    for i in range(n):
        for position in range(start[i], start[i + 1]):
            pairs[position, 0] = i
    return pairs


@compiled
def _moved_within(x_m: Any, y_m: Any, built_x_m: Any, built_y_m: Any, largest_sq_m2: float) -> bool:
    """Whether no robot moved farther than ``√largest_sq_m2`` since the list was built.

    The numpy formulation's test, the same arithmetic per robot (a NaN move fails it, as
    it fails the numpy test). It counts the robots that moved too far rather than stopping at
    the first: a loop without an exit vectorises, and is faster even when one fails early.
    """
    too_far = 0
    for i in range(x_m.size):
        dx_m = x_m[i] - built_x_m[i]
        dy_m = y_m[i] - built_y_m[i]
        too_far += not dx_m * dx_m + dy_m * dy_m <= largest_sq_m2
    return too_far == 0


@compiled
def _reach_sq(candidates: Any, radius_m: Any, out_reach_sq_m2: Any) -> None:
    """Each candidate pair's squared contact distance ``(r_i + r_j)²``, in one pass.

    The operations of the numpy formulation (a gather of both radii, a sum, a square),
    without its gathers through strided index columns and its temporaries.
    """
    for f in range(candidates.shape[0]):
        reach_m = radius_m[candidates[f, 0]] + radius_m[candidates[f, 1]]
        out_reach_sq_m2[f] = reach_m * reach_m


@compiled
def _retest_candidates(
    x_m: Any,
    y_m: Any,
    candidates: Any,
    reach_sq_m2: Any,
    n: int,
    previous_keys: Any,
    out_pairs: Any,
    out_keys: Any,
) -> tuple[int, int]:
    """The exact test on every Verlet candidate, and the pairs that are new.

    The arithmetic of the numpy formulation (the tests' oracle). Candidates are sorted with
    ``i < j``, so the touching pairs and their keys ``i·n + j`` come out sorted, and one
    merge with the previous check's sorted keys finds the new ones (the reference's
    binary search gives the same count).

    Returns:
        The number of pairs in contact (the first rows of ``out_pairs`` and ``out_keys``)
        and how many of them were not in contact at the previous check.
    """
    found = 0
    new_events = 0
    p = 0
    n_previous = previous_keys.size
    for f in range(candidates.shape[0]):
        i = candidates[f, 0]
        j = candidates[f, 1]
        gap_x_m = x_m[i] - x_m[j]
        gap_y_m = y_m[i] - y_m[j]
        if gap_x_m * gap_x_m + gap_y_m * gap_y_m < reach_sq_m2[f]:
            key = np.int64(i) * n + j
            out_pairs[found, 0] = i
            out_pairs[found, 1] = j
            out_keys[found] = key
            found += 1
            while p < n_previous and previous_keys[p] < key:
                p += 1
            if p == n_previous or previous_keys[p] != key:
                new_events += 1
    return found, new_events


def find_contact_pairs(
    x_m: FloatArray,
    y_m: FloatArray,
    radius_m: FloatArray,
    *,
    workspace: ContactWorkspace | None = None,
) -> IntArray:
    """Every pair of robots whose footprints overlap.

    Args:
        x_m: (N,) finite centre x positions in the ground plane.
        y_m: (N,) finite centre y positions.
        radius_m: (N,) non-negative footprint radii.
        workspace: Buffers from the previous check of the same group (a warm start), or
            ``None`` for a one-off check.

    Returns:
        (K, 2) intp pairs with ``i < j`` in each row, rows sorted lexicographically.

    Example:
        >>> x = np.array([0.0, 0.5, 5.0])
        >>> find_contact_pairs(x, np.zeros(3), np.full(3, 0.3)).tolist()
        [[0, 1]]
    """
    n = x_m.shape[0]
    if n < 2:
        return _empty_pairs()
    max_radius_m = float(radius_m.max())
    if not max_radius_m > 0.0:
        return _empty_pairs()
    cell_size_m = 2.0 * max_radius_m
    x_low, y_low = float(x_m.min()), float(y_m.min())
    per_cell = 1.0 / cell_size_m
    x_span = (float(x_m.max()) - x_low) * per_cell
    y_span = (float(y_m.max()) - y_low) * per_cell
    if x_span <= _MAX_CELL_SPAN and y_span <= _MAX_CELL_SPAN:  # also NaN: 0 · inf
        pairs: IntArray = _compiled_pairs(
            np.ascontiguousarray(x_m, dtype=np.float64),
            np.ascontiguousarray(y_m, dtype=np.float64),
            np.ascontiguousarray(radius_m, dtype=np.float64),
            cell_size_m,
        )
        return pairs
    return find_contact_pairs_numpy(x_m, y_m, radius_m, workspace=workspace)


def find_contact_pairs_numpy(
    x_m: FloatArray,
    y_m: FloatArray,
    radius_m: FloatArray,
    *,
    workspace: ContactWorkspace | None = None,
) -> IntArray:
    """:func:`find_contact_pairs` by whole-array numpy operations (tests, huge spans).

    The grid of :func:`_grid_candidates` (or a k-d tree when the group spreads over more
    than 2³⁰ cells per axis), the exact test, a sort of the pair keys. The same pairs as
    :func:`find_contact_pairs`, which runs this for such spread-out groups.

    Args:
        x_m: (N,) finite centre x positions in the ground plane.
        y_m: (N,) finite centre y positions.
        radius_m: (N,) non-negative footprint radii.
        workspace: Buffers from the previous check of the same group, or ``None``.

    Returns:
        (K, 2) intp pairs with ``i < j`` in each row, rows sorted lexicographically.
    """
    n = x_m.shape[0]
    if n < 2:
        return _empty_pairs()
    max_radius_m = float(radius_m.max())
    if not max_radius_m > 0.0:
        return _empty_pairs()
    cell_size_m = 2.0 * max_radius_m

    found = _grid_candidates(x_m, y_m, cell_size_m, workspace or ContactWorkspace())
    if found is None:
        tree = cKDTree(np.stack([x_m, y_m], axis=1))
        candidates = np.asarray(tree.query_pairs(cell_size_m, output_type="ndarray"), np.intp)
        found = candidates[:, 0], candidates[:, 1]
    first, second = found

    gap_x_m = x_m[first] - x_m[second]
    gap_y_m = y_m[first] - y_m[second]
    reach_m = radius_m[first] + radius_m[second]
    touching = gap_x_m * gap_x_m + gap_y_m * gap_y_m < reach_m * reach_m
    low = np.minimum(first[touching], second[touching])
    high = np.maximum(first[touching], second[touching])
    pair_key = np.sort(low.astype(np.int64) * n + high)
    pairs = np.empty((pair_key.size, 2), dtype=np.intp)
    pairs[:, 0], pairs[:, 1] = np.divmod(pair_key, n)
    return pairs


class ContactTracker:
    """Current contact pairs of a group and the number of contact events so far.

    Between rebuilds the tracker only re-tests a *Verlet list*: the pairs closer than
    ``r_i + r_j + skin`` when the list was built. While no robot has moved more than
    ``skin / 2`` since then, no other pair can have come closer than ``r_i + r_j``, so the
    answer is exact; the list is rebuilt over the cell grid as soon as one has.

    Args:
        radius_m: (N,) footprint radii; copied.
        skin_m: Margin of the Verlet list (m), ≥ 0; default adaptive: it starts at half the
            largest radius (the best balance of mean and worst-case cost for large groups
            crossing each other), doubles (up to twice the largest
            radius) whenever a list is rebuilt at the very next check, as when checks are
            far apart, and halves back toward its start once a list has lasted
            :data:`_SKIN_SHRINK_CHECKS` checks, if it held more than
            :data:`_MANY_CANDIDATES_PER_ROBOT` candidate pairs per robot. A list of at most
            :data:`_FEW_CANDIDATES_PER_ROBOT` per robot is cheaper to re-test than the
            rebuilds a small skin costs: then the skin doubles instead, while lists last
            fewer than :data:`_SKIN_GROW_CHECKS` checks: a herd that drives apart and then
            crowds together rebuilds rarely while apart and re-tests few pairs when
            crowded. Larger means
            fewer rebuilds but more pairs to re-test and slower rebuilds. The pairs found
            never depend on the skin.

    Attributes:
        events: Pairs that came into contact since the tracker was made (a pair counts
            again each time it separates and touches again). The first check counts the
            pairs that already overlap.
        rebuilds: Number of times the Verlet list was rebuilt.
    """

    def __init__(self, radius_m: FloatArray, *, skin_m: float | None = None) -> None:
        self._radius_m = np.array(radius_m, dtype=np.float64)
        largest_m = float(self._radius_m.max()) if self._radius_m.size else 0.0
        self._skin_m = 0.5 * largest_m if skin_m is None else float(skin_m)
        if not 0.0 <= self._skin_m < np.inf:
            raise ValueError(f"skin_m must be finite and ≥ 0, got {skin_m}")
        self._adaptive = skin_m is None
        self._smallest_skin_m = self._skin_m
        self._largest_skin_m = 4.0 * self._skin_m
        self._checks_since_build = 0
        self._workspace = ContactWorkspace()
        self._built_x_m: FloatArray | None = None
        self._built_y_m = np.zeros(0)
        self._candidates = _empty_pairs()
        self._candidate_reach_sq_m2 = np.zeros(0)
        self._pairs = _empty_pairs()
        self._pair_keys = np.zeros(0, dtype=np.int64)
        # Where the compiled update writes, sized for the candidates at each rebuild: the
        # pairs (handed out only as copies) and two key buffers, since each check reads
        # the previous keys while it writes its own.
        self._pair_buffer = _empty_pairs()
        self._key_buffers = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self.events = 0
        self.rebuilds = 0

    @property
    def pairs(self) -> IntArray:
        """(K, 2) pairs in contact at the last check, ``i < j``, sorted; a copy."""
        return self._pairs.copy()

    @property
    def in_contact(self) -> bool:
        """Whether any pair was in contact at the last check (no copy made)."""
        return bool(self._pairs.shape[0])

    def _adapt_skin(self) -> None:
        """Grow the adaptive skin after a list that lasted one check, shrink it after many.

        Only a list of many candidates per robot shrinks it; one of few grows it while
        lists last fewer than :data:`_SKIN_GROW_CHECKS` checks (see the class docstring).
        """
        if not self._adaptive or self._built_x_m is None:
            return
        lasted = self._checks_since_build
        candidates = self._candidates.shape[0]
        n = self._radius_m.size
        few = candidates <= _FEW_CANDIDATES_PER_ROBOT * n
        if lasted <= 1 or (few and lasted < _SKIN_GROW_CHECKS):
            self._skin_m = min(2.0 * self._skin_m, self._largest_skin_m)
        elif lasted >= _SKIN_SHRINK_CHECKS and candidates > _MANY_CANDIDATES_PER_ROBOT * n:
            self._skin_m = max(0.5 * self._skin_m, self._smallest_skin_m)

    def _rebuild(self, x_m: FloatArray, y_m: FloatArray) -> None:
        self._adapt_skin()
        self._checks_since_build = 0
        # Inflating every radius by skin/2 inflates every pair's reach by the skin.
        self._candidates = find_contact_pairs(
            x_m, y_m, self._radius_m + 0.5 * self._skin_m, workspace=self._workspace
        )
        self._candidate_reach_sq_m2 = np.empty(self._candidates.shape[0])
        _reach_sq(self._candidates, self._radius_m, self._candidate_reach_sq_m2)
        self._built_x_m = x_m.copy()
        self._built_y_m = y_m.copy()
        self.rebuilds += 1
        n_candidates = self._candidates.shape[0]
        if self._pair_buffer.shape[0] < n_candidates:
            self._pair_buffer = np.empty((n_candidates, 2), dtype=np.intp)
            # The previous keys keep their old buffer alive until they are replaced.
            self._key_buffers = (
                np.empty(n_candidates, dtype=np.int64),
                np.empty(n_candidates, dtype=np.int64),
            )

    def update(self, x_m: FloatArray, y_m: FloatArray) -> int:
        """Check contacts at new positions.

        Compiled passes (the movement test, then the exact test on the Verlet candidates
        merged with the previous pairs), with the answer of the numpy formulation.

        Args:
            x_m: (N,) finite centre x positions in the ground plane.
            y_m: (N,) finite centre y positions.

        Returns:
            Number of new contact events in this check.
        """
        x_m = np.asarray(x_m, dtype=np.float64)
        y_m = np.asarray(y_m, dtype=np.float64)
        n = x_m.shape[0]
        built_x_m = self._built_x_m
        if (
            built_x_m is None
            or built_x_m.shape != x_m.shape
            or not _moved_within(x_m, y_m, built_x_m, self._built_y_m, self._largest_move_sq_m2())
        ):
            self._rebuild(x_m, y_m)
        self._checks_since_build += 1
        # The buffer the last check did not write: the previous keys are in the other one
        # (or in a buffer of their own, after a rebuild).
        spare_keys, other_keys = self._key_buffers
        found, new_events = _retest_candidates(
            x_m,
            y_m,
            self._candidates,
            self._candidate_reach_sq_m2,
            n,
            self._pair_keys,
            self._pair_buffer,
            spare_keys,
        )
        self._pairs = self._pair_buffer[:found]
        self._pair_keys = spare_keys[:found]
        self._key_buffers = (other_keys, spare_keys)
        self.events += new_events
        return int(new_events)

    def _largest_move_sq_m2(self) -> float:
        """Square of the largest move (m²) that keeps the Verlet list exact."""
        return (0.5 * self._skin_m) ** 2
