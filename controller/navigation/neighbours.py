"""Visibility: each robot's nearest visible neighbours.

A robot sees up to ``k`` other robots within ``view_radius_m`` (inclusive) and, optionally,
within a forward field of view of ``fov_rad`` centred on its heading. Inactive robots are
seen by others (they are still bodies in the way) but see nobody. Neighbours are ordered
by distance, ties by index, so the result is deterministic.

Method
------
:func:`find_neighbours` runs a compiled cell list (``_neighbour_kernels``,
numba): robots are counting-sorted into square cells, O(N), and each robot searches rings
of cells around its own, nearest first, until no unsearched cell can hold a closer visible
robot than the k it has. Cells are sized from the density the robots see, about the
distance of the k-th neighbour (never wider than the view radius), so a robot tests a few
times k candidates whatever the view radius; a group spread over a large area keeps only
its occupied cells, so memory stays O(N). A crowd of coincident robots costs O(k) per
robot; a crowd packed far tighter than an eighth of the view radius without coinciding
(all in one cell) costs what it would over every pair of that crowd.
The same visibility computed the straightforward way, every pair, O(N²), is kept in
``tests/navigation/references.py``: the tests and ``benchmarks/navigation.py`` compare the
two, and they agree exactly (same arithmetic, same tie-break).

The cost grows linearly with N. The search is about as fast as a k-d tree search (scipy's
cKDTree, compiled C++) on lanes of robots, and unlike it exact with a limited field of
view (a tree is asked for a multiple of k candidates and the cone applied after) and
deterministic on ties.

:class:`NeighbourTracker` gives the same answers for a group that moves a little between
calls, from candidate lists (a Verlet list) kept between calls and rebuilt only when the
robots may have moved too far relative to each other; the herding term uses it. It pays
where updates are frequent relative to how fast robots move relative to each other (lists
then last many calls); where they would not last long enough to pay for their builds, it
falls back to the fresh search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation import _background, _candidate_kernels, _neighbour_kernels
from herdsman.controller.navigation._split import (
    MIN_ROWS_TO_SPLIT,
    helper_threads_allowed,
    run_rows,
)

_FULL_VIEW_RAD: Final = 2.0 * math.pi
# A field of view this close to 2π is the full circle (no cone test).
_FULL_VIEW_TOLERANCE_RAD: Final = 1e-12


@dataclass(frozen=True)
class Neighbourhood:
    """Who each robot sees.

    Attributes:
        index: (N, k) indices of the visible neighbours, nearest first, ``-1`` padded.
        distance_m: (N, k) their distances, ``inf`` where padded.
    """

    index: IntArray
    distance_m: FloatArray

    @property
    def valid(self) -> BoolArray:
        """(N, k) which entries are real neighbours."""
        return np.asarray(self.index >= 0, dtype=np.bool_)

    @property
    def count(self) -> IntArray:
        """(N,) number of visible neighbours of each robot."""
        return np.asarray(np.count_nonzero(self.index >= 0, axis=1), dtype=np.intp)


@dataclass(frozen=True)
class _Query:
    """Validated inputs of a neighbour search."""

    x: FloatArray
    y: FloatArray
    k: int
    view_radius_m: float
    limited_view: bool
    forward_x: FloatArray
    forward_y: FloatArray
    cos_half_fov: float
    view_fraction: float
    active: BoolArray

    @property
    def n_robots(self) -> int:
        return int(self.x.shape[0])

    def empty(self) -> Neighbourhood:
        n = self.n_robots
        return Neighbourhood(np.full((n, self.k), -1, dtype=np.intp), np.full((n, self.k), np.inf))

    def unfilled(self) -> Neighbourhood:
        """Output arrays with garbage in them, for a pass that writes every element."""
        n = self.n_robots
        return Neighbourhood(np.empty((n, self.k), dtype=np.intp), np.empty((n, self.k)))


def _validated(
    position_xy_m: FloatArray,
    k: int,
    view_radius_m: float,
    heading_rad: FloatArray | None,
    fov_rad: float,
    active: BoolArray | None,
) -> _Query:
    """The inputs of both searches, checked and laid out as the kernel reads them."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise ValueError(f"k must be an integer of at least 1, got {k!r}")
    if not (math.isfinite(view_radius_m) and view_radius_m > 0):
        raise ValueError(f"view_radius_m must be positive and finite, got {view_radius_m}")
    if not (0 < fov_rad <= _FULL_VIEW_RAD + _FULL_VIEW_TOLERANCE_RAD):
        raise ValueError(f"fov_rad must be in (0, 2π], got {fov_rad}")
    position = np.asarray(position_xy_m, dtype=np.float64)
    if position.ndim != 2 or position.shape[1] != 2:
        raise ValueError(f"position_xy_m must have shape (N, 2), got {position.shape}")
    n = position.shape[0]
    x = np.ascontiguousarray(position[:, 0])
    y = np.ascontiguousarray(position[:, 1])
    # A finite spread (max − min) of both coordinates means every position is finite: a
    # NaN or an infinity makes it NaN or infinite. Only then is the full check needed.
    with np.errstate(over="ignore", invalid="ignore"):
        spread_m = (np.ptp(x), np.ptp(y)) if n else (0.0, 0.0)
    if not (math.isfinite(spread_m[0]) and math.isfinite(spread_m[1])):
        if not np.isfinite(position).all():
            raise ValueError("position_xy_m must be finite (sanitise readings first)")
        raise ValueError("position_xy_m spreads beyond the range of floats")
    limited_view = fov_rad < _FULL_VIEW_RAD - _FULL_VIEW_TOLERANCE_RAD
    # Without a limited view the kernel never reads the heading: x and y stand in, so no
    # arrays are allocated for nothing.
    forward_x, forward_y = x, y
    if limited_view:
        if heading_rad is None:
            raise ValueError("a field of view narrower than 2π needs heading_rad")
        heading = np.asarray(heading_rad, dtype=np.float64)
        if heading.shape != (n,):
            raise ValueError(f"heading_rad must have shape ({n},), got {heading.shape}")
        if not np.isfinite(heading).all():
            raise ValueError("heading_rad must be finite")
        forward_x = np.cos(heading)
        forward_y = np.sin(heading)
    if active is None:
        looking = np.ones(n, dtype=np.bool_)
    else:
        looking = np.ascontiguousarray(active, dtype=np.bool_)
        if looking.shape != (n,):
            raise ValueError(f"active must have shape ({n},), got {looking.shape}")
    return _Query(
        x=x,
        y=y,
        k=int(k),
        view_radius_m=float(view_radius_m),
        limited_view=limited_view,
        forward_x=forward_x,
        forward_y=forward_y,
        cos_half_fov=math.cos(fov_rad / 2.0),
        view_fraction=min(fov_rad / _FULL_VIEW_RAD, 1.0),
        active=looking,
    )


def find_neighbours(
    position_xy_m: FloatArray,
    *,
    k: int,
    view_radius_m: float,
    heading_rad: FloatArray | None = None,
    fov_rad: float = 2.0 * math.pi,
    active: BoolArray | None = None,
) -> Neighbourhood:
    """The ``k`` nearest visible neighbours of every robot.

    A robot j is visible to robot i ≠ j when ``d = sqrt(dx² + dy²) ≤ view_radius_m``
    (``dx, dy`` = j's position minus i's) and, with a field of view narrower than 2π,
    when the angle between i's heading and the direction to j is at most ``fov_rad / 2``
    (``dx cos h + dy sin h ≥ cos(fov/2)·d − 1e-12``, so a coincident robot is visible).

    Args:
        position_xy_m: (N, 2) finite positions, in metres.
        k: Most neighbours per robot (≥ 1).
        view_radius_m: Largest distance at which a robot sees another (> 0), in metres.
        heading_rad: (N,) finite headings, in rad; needed when ``fov_rad`` < 2π.
        fov_rad: Full angle of the forward field of view, in (0, 2π], in rad.
        active: (N,) robots that look; inactive robots see nobody but are seen.

    Returns:
        The neighbourhood: each row nearest first, ties by lower index, ``-1``/``inf``
        padded. A robot never sees itself; coincident robots see each other at distance 0.

    Raises:
        ValueError: bad ``k``, radius or field of view; positions not (N, 2), not finite
            or more than ~1.8e308 m apart; a missing or non-finite heading with a limited
            view; ``active`` of the wrong shape.

    Example:
        >>> line = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
        >>> find_neighbours(line, k=2, view_radius_m=2.5).index.tolist()
        [[1, -1], [0, 2], [1, -1]]
    """
    query = _validated(position_xy_m, k, view_radius_m, heading_rad, fov_rad, active)
    return _search_afresh(query, query.empty())


_NO_HINTS: Final = np.empty((0, 0), dtype=np.intp)


def _search_afresh(
    query: _Query, result: Neighbourhood, hint: IntArray = _NO_HINTS
) -> Neighbourhood:
    """:func:`find_neighbours` into prefilled ``result``: a cell list, then its ring search.

    The search (``_neighbour_kernels.search_cells``) may be split over threads. ``hint``:
    (N, h) robots for each robot to test first (its neighbours at an earlier call): the
    answer is the same, found in fewer cells where they are still near (other shapes:
    no hints).
    """
    n = query.n_robots
    if n < 2:
        return result
    cell_m = _neighbour_kernels.choose_cell_size(
        query.x, query.y, query.k / query.view_fraction, query.view_radius_m
    )
    order, fraction_x, fraction_y, cell_key, cell_start, n_y = _neighbour_kernels.build_cell_list(
        query.x, query.y, cell_m
    )
    run_rows(
        _neighbour_kernels.search_cells,
        _neighbour_kernels.search_cells_split,
        n,
        order,
        fraction_x,
        fraction_y,
        cell_key,
        cell_start,
        n_y,
        query.x[order],
        query.y[order],
        query.forward_x,
        query.forward_y,
        query.limited_view,
        query.cos_half_fov,
        query.active,
        query.view_radius_m,
        cell_m,
        query.x,
        query.y,
        hint,
        result.index,
        result.distance_m,
    )
    return result


# Candidate-list storage: first allocation, and the most kept, per robot (see
# NeighbourTracker). A group too crowded for that is searched afresh every update.
_CANDIDATES_PER_ROBOT: Final = 24
_MAX_CANDIDATES_PER_ROBOT: Final = 96
# After the lists did not fit, this many updates use the fresh search before trying again.
_FRESH_UPDATES_AFTER_OVERFLOW: Final = 32
# Lists expected to last fewer updates than this (robots moving fast relative to each
# other for the update rate, e.g. 0.2 m/s apart at 10 Hz) cost more than they save: a build
# costs about three fresh searches, a call from the lists about a fifth to a half of one.
# The next this many updates then search afresh.
_MIN_LIFETIME_UPDATES: Final = 8
_FRESH_UPDATES_WHEN_SHORT_LIVED: Final = 32
# The skin aims for lists that last this many updates at the speed robots moved during the
# last list's life, within these fractions of the view radius.
_TARGET_LIFETIME_UPDATES: Final = 16
_SKIN_RANGE_FRACTION: Final = (0.05, 0.25)
_INITIAL_SKIN_FRACTION: Final = 0.1
# With builds in the background, the next lists are started once the relative-motion
# bound has used this fraction of the current lists' skin: they are then ready (a build
# takes a few calls' time) before the current ones run out. Earlier starts mean more
# builds competing for the cores; later ones (0.9) often came late and the caller waited.
_BACKGROUND_START_FRACTION: Final = 0.75


class _ListStorage:
    """The arrays one build of candidate lists (by robot) lives in, kept between builds."""

    def __init__(self) -> None:
        self.candidate = np.empty(0, dtype=np.int32)
        self.distance = np.empty(0)

    def room_for(self, total: int, n: int) -> None:
        """Make room for ``total`` candidates of ``n`` robots (new arrays only if needed)."""
        if self.candidate.size < total or self.candidate.size > 2 * total + n:
            # Room to grow: a fresh array costs a page fault per 4 KiB on first use.
            room = total + total // 4 + n
            self.candidate = np.empty(room, dtype=np.int32)
            self.distance = np.empty(room)


class NeighbourTracker:
    """:func:`find_neighbours` reusing candidate lists (a Verlet list) between calls.

    For a group that moves a little between calls; the answers are the same.

    At a build, every robot gets the list of robots that could become one of its k nearest
    visible neighbours before the robots have moved a *skin* ``s`` relative to each other
    (``_candidate_kernels.collect_candidates``): with a full field of view
    those within ``min(R, d_k + s) + s`` (``R`` the view radius, ``d_k`` the robot's k-th
    nearest distance within R), else within ``R + s``, sorted by distance. Each later call
    bounds how far any two robots that matter may have moved relative to each other: the
    smaller of twice the largest displacement, and a bound from a tiling of the plane
    (each tile's robots compared with one of them, tiles with their neighbours:
    ``_candidate_kernels.query_candidates``), which stays small where
    robots move together. While that bound is at most ``s``, each robot scans only its
    list, nearest first, and stops at the first candidate that, however the two moved, is
    now farther than its k-th best. The tests on every candidate are those of the full
    search, on the same coordinates, so the answer is the same to the last bit (the tests
    compare it with the O(N²) reference over moving scenes). Otherwise the
    lists are rebuilt (one cell-list ring search, somewhat more than a full search). The lists
    depend only on positions: headings, the ``active`` mask, even which robot sits in
    which row may change between calls.

    The skin adapts: after each list's life it is set so that the next would last
    ``_TARGET_LIFETIME_UPDATES`` updates at the rate the bound grew during the last one
    (shrinking by at most half per build), between 5 % and 25 % of the view radius. Where
    even the largest skin would give lists that last fewer than ``_MIN_LIFETIME_UPDATES``
    calls (robots moving fast relative to each other for the call rate), the next
    ``_FRESH_UPDATES_WHEN_SHORT_LIVED`` calls use the fresh search, which is then cheaper,
    and the lists are tried again. A group so crowded that the lists do not fit
    ``_MAX_CANDIDATES_PER_ROBOT`` per robot (many robots nearly coincident) is searched
    afresh for the next ``_FRESH_UPDATES_AFTER_OVERFLOW`` calls.

    A fresh search starts from the latest answer: each robot first tests the neighbours it
    had then (``_neighbour_kernels.search_cells``'s hints) and, when k of them are still
    visible, searches only the cells within the k-th of those distances, a few cells
    instead of two or three rings of them. The answer is the same (hints only bound where
    it lies); where robots changed rows between calls the hints are poor and the search
    is the plain one.

    ``benchmarks/navigation.py`` measures the tracker against :func:`find_neighbours` on
    lanes of moving robots: at a 100 Hz call rate lists last many calls and a call costs a
    fraction of a fresh search; at 10 Hz they would last only a few calls, so the tracker
    falls back to fresh searches and costs what they cost.

    Builds in the background: for a large group (``MIN_ROWS_TO_SPLIT`` robots or more) on
    a machine with a second core, once the bound has used three quarters of the skin,
    the next lists are built on a helper thread (:mod:`herdsman.controller.navigation._background`)
    from a copy of that call's positions, while the current lists go on answering; the
    next call after the build takes them, and a call whose lists ran out first waits for
    them. A rebuild on the caller's thread costs several calls' time at once, enough for a
    100 Hz loop to miss its period at every rebuild; building from a snapshot before a
    list's end means somewhat more builds, all on the helper thread. Lists
    built from earlier positions are still exact: each call bounds the motion since
    *their* build. Off with one thread (:func:`~herdsman.controller.navigation._split.set_threads`
    ``(1)``, ``HERDSMAN_THREADS=1``).

    Args:
        k: Most neighbours per robot (≥ 1).
        view_radius_m: Largest distance at which a robot sees another (> 0), in metres.
        fov_rad: Full angle of the forward field of view, in (0, 2π], in rad.
        background: Whether to build lists on the helper thread; None (the default):
            for large groups where a helper thread is allowed, as above.

    Raises:
        ValueError: bad ``k``, radius or field of view.
    """

    def __init__(
        self,
        *,
        k: int,
        view_radius_m: float,
        fov_rad: float = _FULL_VIEW_RAD,
        background: bool | None = None,
    ) -> None:
        probe = np.zeros((0, 2))
        query = _validated(probe, k, view_radius_m, np.zeros(0), fov_rad, None)
        self._k = query.k
        self._view_radius_m = query.view_radius_m
        self._fov_rad = float(fov_rad)
        self._background = background
        self._skin_m = _INITIAL_SKIN_FRACTION * self._view_radius_m
        self._capacity_per_robot = _CANDIDATES_PER_ROBOT
        # Build scratch in cell order, kept between builds (one build runs at a time).
        # Positions in cell order fit 32 bits (N < 2³¹ robots): half the memory traffic.
        self._candidate = np.empty(0, dtype=np.int32)
        self._candidate_distance = np.empty(0)
        # Two stores for the lists by robot: the next build fills the one the lists in
        # use do not live in.
        self._storage = (_ListStorage(), _ListStorage())
        self._lists: _CandidateLists | None = None
        self._pending: _background.Pending[_CandidateLists | None] | None = None
        self._started_for: _CandidateLists | None = None  # lists a build was started from
        self._fresh_updates_left = 0
        # The latest answer's neighbours: where a fresh search looks first.
        self._hint: IntArray = _NO_HINTS
        self._builds = 0
        self._taken_from_background = 0
        self._moved = np.zeros(2)  # largest displacement, largest relative bound

    @property
    def skin_m(self) -> float:
        """The skin the next list is built with, in metres."""
        return self._skin_m

    @property
    def builds(self) -> int:
        """How many times the candidate lists were built (or a build started) so far."""
        return self._builds

    def reset(self) -> None:
        """Drop the candidate lists (the next call builds them) and the hints."""
        self._settle_pending()
        self._lists = None
        self._hint = _NO_HINTS

    def find(
        self,
        position_xy_m: FloatArray,
        *,
        heading_rad: FloatArray | None = None,
        active: BoolArray | None = None,
    ) -> Neighbourhood:
        """The ``k`` nearest visible neighbours of every robot, as :func:`find_neighbours`.

        Args:
            position_xy_m: (N, 2) finite positions, in metres.
            heading_rad: (N,) finite headings, in rad; needed with a limited view.
            active: (N,) robots that look; inactive robots see nobody but are seen.

        Returns:
            Exactly what :func:`find_neighbours` returns for the same arguments.

        Raises:
            ValueError: as :func:`find_neighbours`.
        """
        query = _validated(
            position_xy_m, self._k, self._view_radius_m, heading_rad, self._fov_rad, active
        )
        n = query.n_robots
        if n < 2:
            return query.empty()
        if self._fresh_updates_left > 0:
            self._fresh_updates_left -= 1
            return self._fresh(query, query.empty())
        if self._pending is not None and self._pending.done():
            self._take_pending()
        # The scan of the lists writes every element (padding included), so its output
        # needs no filling; the other paths get filled arrays.
        result = query.unfilled()
        if self._answer_from_lists(query, result):
            return self._remembered(result)
        if self._pending is not None:  # the next lists are on their way: wait for them
            self._take_pending()
            if self._answer_from_lists(query, result):
                return self._remembered(result)
        lists = self._lists
        result = query.empty()
        # How fast the bound grew over the list's life (the refused call included).
        if (
            lists is not None
            and lists.n_robots == n
            and not self._adapt_skin(float(self._moved[1]) / (lists.updates + 1))
        ):
            # Lists would not last long enough to pay for their build (a few fresh
            # searches): search afresh for a while, then measure again.
            self._lists = None
            self._fresh_updates_left = _FRESH_UPDATES_WHEN_SHORT_LIVED
            return self._fresh(query, result)
        self._builds += 1
        lists = self._build(*self._build_arguments(query, query.x, query.y), True)
        self._lists = lists
        if lists is None:
            self._fresh_updates_left = _FRESH_UPDATES_AFTER_OVERFLOW
            return self._fresh(query, result)
        if not lists.query(query, self._moved, result):  # cannot happen: nobody moved
            raise AssertionError("fresh candidate lists refused their own positions")
        return self._remembered(result)

    # --- helpers --------------------------------------------------------------------------

    def _fresh(self, query: _Query, result: Neighbourhood) -> Neighbourhood:
        hint = self._hint if self._hint.shape[0] == query.n_robots else _NO_HINTS
        return self._remembered(_search_afresh(query, result, hint))

    def _remembered(self, result: Neighbourhood) -> Neighbourhood:
        """``result``, kept as the next fresh search's hints (a reference, no copy)."""
        self._hint = result.index
        return result

    def _answer_from_lists(self, query: _Query, result: Neighbourhood) -> bool:
        """Fill ``result`` from the current lists if they are still valid."""
        lists = self._lists
        if lists is None or lists.n_robots != query.n_robots:
            return False
        if not lists.query(query, self._moved, result):
            return False
        lists.updates += 1
        self._start_next_build(query, lists)
        return True

    def _builds_in_background(self, n: int) -> bool:
        if self._background is not None:
            return self._background
        return n >= MIN_ROWS_TO_SPLIT and helper_threads_allowed()

    def _start_next_build(self, query: _Query, lists: _CandidateLists) -> None:
        """Start building the next lists on the helper thread, once these are mostly used.

        Their positions are a snapshot of this call's; the current lists answer until the
        new ones are taken (the next call after they are done), or until they run out
        (the call then waits for the new ones).
        """
        if (
            self._pending is not None
            or lists is self._started_for
            or self._moved[1] < _BACKGROUND_START_FRACTION * lists.skin_m
            or not self._builds_in_background(query.n_robots)
        ):
            return
        self._started_for = lists
        if not self._adapt_skin(float(self._moved[1]) / lists.updates):
            return  # short-lived lists: the refused call decides (fresh searches)
        self._builds += 1
        # The positions are copied: x may be a view of the caller's array, updated in place.
        arguments = self._build_arguments(query, query.x.copy(), query.y.copy())
        self._pending = _background.submit(self._build, *arguments, False)

    def _build_arguments(
        self, query: _Query, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray, int, bool, float, float, float, _ListStorage]:
        """:meth:`_build`'s arguments but ``split``: for ``query``, at positions ``x, y``."""
        return (
            x,
            y,
            query.k,
            not query.limited_view,
            query.k / query.view_fraction,
            query.view_radius_m,
            self._skin_m,
            self._free_storage(),
        )

    def _take_pending(self) -> None:
        """Make the background build's lists the current ones (if it gave any)."""
        pending = self._pending
        self._pending = None
        if pending is None or pending.lost():
            return
        lists = pending.result()  # re-raises what the build raised
        if lists is not None:
            self._lists = lists
            self._taken_from_background += 1

    def _settle_pending(self) -> None:
        """Forget a background build, once it has ended (it writes into a store)."""
        if self._pending is not None:
            self._pending.settle()
            self._pending = None

    def _free_storage(self) -> _ListStorage:
        """The store the current lists do not live in."""
        first, second = self._storage
        lists = self._lists
        return second if lists is not None and lists.storage is first else first

    def _adapt_skin(self, move_per_update_m: float) -> bool:
        """Set the next skin from how fast the bound grew; whether lists would last.

        False when even that skin gives lists shorter-lived than ``_MIN_LIFETIME_UPDATES``
        updates, which do not pay for their build.
        """
        low, high = _SKIN_RANGE_FRACTION
        # Shrinks at most by half per build: robots starting from rest move slowly at first.
        wanted = max(_TARGET_LIFETIME_UPDATES * move_per_update_m, 0.5 * self._skin_m)
        self._skin_m = min(max(wanted, low * self._view_radius_m), high * self._view_radius_m)
        return self._skin_m > _MIN_LIFETIME_UPDATES * move_per_update_m

    def _build(
        self,
        x: FloatArray,
        y: FloatArray,
        k: int,
        full_view: bool,
        k_effective: float,
        radius_m: float,
        skin_m: float,
        storage: _ListStorage,
        split: bool,
    ) -> _CandidateLists | None:
        """Candidate lists for positions ``x, y``, in ``storage``; None if they do not fit.

        Runs on the caller's thread or on the helper thread, never two at once; it reads
        only its arguments and writes only the build scratch, ``storage`` and
        ``_capacity_per_robot``. ``split``: the collection may be split over threads (not
        on the helper thread, which is to take one core only).
        """
        n = x.size
        cell_m = _neighbour_kernels.choose_cell_size(x, y, k_effective, radius_m)
        order, fraction_x, fraction_y, cell_key, cell_start, n_y = (
            _neighbour_kernels.build_cell_list(x, y, cell_m)
        )
        sorted_x = x[order]
        sorted_y = y[order]
        extent_m = max(float(np.abs(sorted_x).max()), float(np.abs(sorted_y).max()))
        # Rounding makes a computed distance wrong by a few ulps of the coordinates: far
        # less than this, which every bound is widened by.
        slack_m = 1e-12 * (extent_m + radius_m + 2.0 * skin_m)
        if not skin_m > 2.0 * slack_m:  # coordinates so large that rounding eats the skin
            return None
        start = np.empty(n + 1, dtype=np.intp)
        arguments = (
            order,
            fraction_x,
            fraction_y,
            cell_key,
            cell_start,
            n_y,
            sorted_x,
            sorted_y,
            k,
            full_view,
            radius_m,
            skin_m,
            cell_m,
            slack_m,
            start,
        )
        while True:
            capacity = n * self._capacity_per_robot
            if self._candidate.size < capacity or self._candidate.size > 2 * capacity:
                self._candidate = np.empty(capacity, dtype=np.int32)
                self._candidate_distance = np.empty(capacity)
            candidate = self._candidate
            distance = self._candidate_distance
            if not split:
                total = _candidate_kernels.collect_candidates_range(
                    0, n, *arguments, candidate, distance
                )
            else:
                total = run_rows(
                    _candidate_kernels.collect_candidates_range,
                    _candidate_kernels.collect_candidates_split,
                    n,
                    *arguments,
                    candidate,
                    distance,
                )
            if total >= 0:
                break
            if self._capacity_per_robot >= _MAX_CANDIDATES_PER_ROBOT:
                return None
            self._capacity_per_robot = min(2 * self._capacity_per_robot, _MAX_CANDIDATES_PER_ROBOT)
        by_robot_start = np.empty(n + 1, dtype=np.intp)
        storage.room_for(total, n)
        _candidate_kernels.candidates_by_robot(
            order,
            start,
            candidate,
            distance,
            by_robot_start,
            storage.candidate,
            storage.distance,
        )
        # Tiles twice the widest candidate radius: a robot that is a candidate of i, or can
        # be among its neighbours while nobody moved more than (T − R) / 2, stood in the
        # 3 × 3 tiles around i's at the build.
        tile_m = 2.0 * (radius_m + 2.0 * skin_m + slack_m)
        tile_order, _, _, tile_key, tile_start, tile_rows = _neighbour_kernels.build_cell_list(
            x, y, max(tile_m, cell_m)
        )
        n_tiles = tile_key.size
        tile = np.empty(n, dtype=np.intp)
        tile[tile_order] = np.repeat(np.arange(n_tiles), np.diff(tile_start))
        adjacent = np.empty((n_tiles, 9), dtype=np.intp)
        _candidate_kernels.tile_neighbours(tile_key, tile_rows, adjacent)
        return _CandidateLists(
            build_x=x.copy(),  # x may be a view of the caller's array, updated in place
            build_y=y.copy(),
            tile=tile,
            tile_reference=tile_order[tile_start[:-1]],
            tile_adjacent=adjacent,
            largest_move_m=0.5 * (max(tile_m, cell_m) - radius_m) - slack_m,
            skin_m=skin_m,
            slack_m=slack_m,
            start=by_robot_start,
            storage=storage,
        )


class _CandidateLists:
    """One build of :class:`NeighbourTracker`'s lists (by robot index) and its tiling."""

    def __init__(
        self,
        *,
        build_x: FloatArray,
        build_y: FloatArray,
        tile: IntArray,
        tile_reference: IntArray,
        tile_adjacent: IntArray,
        largest_move_m: float,
        skin_m: float,
        slack_m: float,
        start: IntArray,
        storage: _ListStorage,
    ) -> None:
        self.build_x = build_x
        self.build_y = build_y
        self.tile = tile
        self.tile_reference = tile_reference
        self.tile_adjacent = tile_adjacent
        self.largest_move_m = largest_move_m
        self.skin_m = skin_m
        self.slack_m = slack_m
        self.start = start
        self.storage = storage
        self.candidate = storage.candidate
        self.distance = storage.distance
        self.updates = 0
        self._scratch = np.empty((tile_reference.size, 4))

    @property
    def n_robots(self) -> int:
        return int(self.build_x.size)

    def query(self, query: _Query, moved: FloatArray, result: Neighbourhood) -> bool:
        """Fill ``result`` from the lists; False (``moved`` set) if they may be stale."""
        if not _candidate_kernels.query_candidates(
            query.x,
            query.y,
            self.build_x,
            self.build_y,
            self.tile,
            self.tile_reference,
            self.tile_adjacent,
            self.largest_move_m,
            self.skin_m,
            self.slack_m,
            self._scratch,
            moved,
        ):
            return False
        n = self.n_robots
        run_rows(
            _candidate_kernels.scan_candidates,
            _candidate_kernels.scan_candidates_split,
            n,
            query.x,
            query.y,
            self.tile,
            self._scratch[:, 3],
            self.slack_m,
            self.start,
            self.candidate,
            self.distance,
            query.forward_x,
            query.forward_y,
            query.limited_view,
            query.cos_half_fov,
            query.active,
            query.view_radius_m,
            result.index,
            result.distance_m,
        )
        return True
