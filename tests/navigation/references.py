"""The O(N²) numpy formulation of navigation's neighbour search: the test oracle.

:func:`~herdsman.controller.navigation.neighbours.find_neighbours` and the
:class:`~herdsman.controller.navigation.neighbours.NeighbourTracker` must agree with
:func:`find_neighbours_reference` exactly (same arithmetic, same tie-break); the tests and
``benchmarks/navigation.py`` compare them.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation.neighbours import Neighbourhood, _validated

# Pairs per chunk (a few 8 MB temporaries).
_PAIRS_PER_CHUNK: Final = 1 << 20


def find_neighbours_reference(
    position_xy_m: FloatArray,
    *,
    k: int,
    view_radius_m: float,
    heading_rad: FloatArray | None = None,
    fov_rad: float = 2.0 * math.pi,
    active: BoolArray | None = None,
) -> Neighbourhood:
    """``find_neighbours`` computed over every pair of robots, O(N²), in numpy.

    The straightforward formulation of the same visibility, for tests and benchmarks:
    every pair's distance and cone test, in chunks of rows so that memory stays bounded,
    then each row's visible robots sorted by (distance, index). Results are identical to
    ``find_neighbours`` (the same arithmetic in the same order).

    Takes the arguments of ``find_neighbours``, and returns and raises as it does.
    """
    query = _validated(position_xy_m, k, view_radius_m, heading_rad, fov_rad, active)
    result = query.empty()
    n = query.n_robots
    x, y = query.x, query.y
    rows_per_chunk = max(1, _PAIRS_PER_CHUNK // max(n, 1))
    for first in range(0, n, rows_per_chunk):
        rows = np.arange(first, min(n, first + rows_per_chunk))
        dx = x[None, :] - x[rows, None]
        dy = y[None, :] - y[rows, None]
        with np.errstate(over="ignore"):  # robots ~1e154 m apart: inf, i.e. not visible
            distance = np.sqrt(dx * dx + dy * dy)
        visible = distance <= query.view_radius_m
        visible[np.arange(rows.size), rows] = False  # never itself
        visible &= query.active[rows, None]
        if query.limited_view:
            along = dx * query.forward_x[rows, None] + dy * query.forward_y[rows, None]
            visible &= along >= query.cos_half_fov * distance - 1e-12
        row, column = np.nonzero(visible)
        seen_m = distance[row, column]
        order = np.lexsort((column, seen_m, row))  # by row, then distance, then index
        row, column, seen_m = row[order], column[order], seen_m[order]
        rank = np.arange(row.size) - np.searchsorted(row, row, side="left")
        kept = rank < query.k
        result.index[rows[row[kept]], rank[kept]] = column[kept]
        result.distance_m[rows[row[kept]], rank[kept]] = seen_m[kept]
    return result
