"""Compiled herding, for :mod:`~herdsman.controller.navigation.herding`.

Per robot, a loop over its k neighbour slots replaces numpy's passes over (N, k) arrays
(gathers, masks, temporaries): the herding arithmetic is a handful of operations per
(robot, neighbour), so numpy's cost was memory traffic, not arithmetic. A robot's
neighbours are read from memory once (their offsets into (k,) scratch rows), which matters
because neighbours are scattered over the arrays (robot indices say nothing of where a
robot stands). The operations are those of the numpy formulation of herding, in the same
order (sums run over the slots in order, as numpy's do for k < 8);
``tests/navigation/test_herding_kernels.py`` keeps that formulation as the reference.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np
from numba import prange

from herdsman.controller.compiled import LARGEST_SQUARE, SMALLEST_SQUARE, compiled, vector_length
from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation._split_kernels import chunk_rows
from herdsman.controller.navigation._steering_kernels import add_vote

# Below this a neighbour counts as standing on the robot (herding's ``MIN_VECTOR_NORM``).
_COINCIDENT_M: Final = 1e-9


@compiled(inline=True)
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


@compiled(inline=True)
def _is_hidden(rx: FloatArray, ry: FloatArray, sq: FloatArray, j: int) -> bool:
    """The Gabriel-graph test of ``herding.hidden_neighbours`` for slot j of one row.

    Slot j is hidden when some listed neighbour i has ``r_i · r_j > |r_i|²``. Slot j itself,
    padding and a neighbour standing on the robot (``r_i = 0``) never pass it.
    """
    for i in range(rx.size):  # noqa: SIM110 (any() over a generator does not compile)
        if rx[i] * rx[j] + ry[i] * ry[j] > sq[i]:
            return True
    return False


@compiled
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


@compiled(inline=True)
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
    costs many times as much), and ``hypot`` only where the square under- or overflows.
    """
    if SMALLEST_SQUARE < square < LARGEST_SQUARE:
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


@compiled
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


@compiled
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


@compiled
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
    divisions per neighbour, several times the blocked pass's time. A dropped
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
        # The hidden test (_is_hidden) for every pair of slots, across the block. The
        # loops over the block's robots read one slot's row at a time (a 1-D view):
        # indexed as [slot, robot] in the loop, numba's 2-D indexing kept LLVM from
        # vectorising them on AVX2 (a third of the pass's time went to eq. 3's scalar
        # square roots and divisions).
        for j in range(k):
            keep_j = keep[j]
            rx_j = rx[j]
            ry_j = ry[j]
            for i in range(k):
                rx_i = rx[i]
                ry_i = ry[i]
                sq_i = sq[i]
                for r in range(m):
                    keep_j[r] &= not (rx_i[r] * rx_j[r] + ry_i[r] * ry_j[r] > sq_i[r])
        # Eq. 3 per slot (_herd_target where the square is in range and d ≥ floor_m),
        # with & and | rather than and/or: no branch in the loop.
        unusual = False
        for j in range(k):
            sq_j = sq[j]
            rx_j = rx[j]
            ry_j = ry[j]
            bx_j = bx[j]
            by_j = by[j]
            keep_j = keep[j]
            raw_j = raw[j]
            target_x_j = target_x[j]
            target_y_j = target_y[j]
            for r in range(m):
                square = sq_j[r]
                distance = math.sqrt(square)
                inverse = 1.0 / distance
                # 1 / max(d, floor_m) is 1 / d wherever it is read: a block in which a kept
                # neighbour is nearer than floor_m is computed by the per-robot code.
                raw_j[r] = inverse
                target_x_j[r] = bx_j[r] + spacing_m * (-rx_j[r] * inverse)
                target_y_j[r] = by_j[r] + spacing_m * (-ry_j[r] * inverse)
                fits = (
                    (square > SMALLEST_SQUARE) & (square < LARGEST_SQUARE) & (distance >= floor_m)
                )
                unusual |= keep_j[r] & ~fits
        if unusual or not floor_m >= _COINCIDENT_M:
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
            keep_j = keep[j]
            raw_j = raw[j]
            for r in range(m):
                total[r] += raw_j[r] if keep_j[r] else -0.0
                count[r] += 1.0 if keep_j[r] else 0.0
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
            keep_j = keep[j]
            raw_j = raw[j]
            target_x_j = target_x[j]
            target_y_j = target_y[j]
            bvx_j = bvx[j]
            bvy_j = bvy[j]
            for r in range(m):
                kept = keep_j[r]
                weight = raw_j[r] / divisor[r]
                herd_x[r] += weight * target_x_j[r] if kept else -0.0
                herd_y[r] += weight * target_y_j[r] if kept else -0.0
                herd_vx[r] += weight * bvx_j[r] if kept else -0.0
                herd_vy[r] += weight * bvy_j[r] if kept else -0.0
                mean_vx[r] += share[r] * bvx_j[r] if kept else -0.0
                mean_vy[r] += share[r] * bvy_j[r] if kept else -0.0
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


@compiled(parallel=True)
def herd_neighbourhood_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`herd_neighbourhood` over robots ``[0, n)`` in ``chunks`` chunks of blocks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, _HERD_BLOCK)
        herd_neighbourhood(lo, hi, *args)


@compiled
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


@compiled
def herding_votes(
    velocity: FloatArray,
    error: FloatArray,
    error_rate: FloatArray,
    heading_sin: FloatArray,
    heading_cos: FloatArray,
    reference_speed_m_s: FloatArray,
    kp_per_s: FloatArray,
    kd: FloatArray,
    speed_gain_per_s: FloatArray,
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
        kp_per_s: (N,) k_p of each robot, in 1/s.
        kd: (N,) k_d of each robot, dimensionless.
        speed_gain_per_s: (N,) k_v of each robot, in 1/s.
        out_direction: (N, 2) receives b, in m/s.
        out_speed: (N,) receives the speeds, in m/s.
    """
    for a in range(velocity.shape[0]):
        kp = kp_per_s[a]
        kd_a = kd[a]
        out_direction[a, 0] = velocity[a, 0] + kp * error[a, 0] + kd_a * error_rate[a, 0]
        out_direction[a, 1] = velocity[a, 1] + kp * error[a, 1] + kd_a * error_rate[a, 1]
        along = error[a, 0] * heading_cos[a] + error[a, 1] * heading_sin[a]
        out_speed[a] = max(reference_speed_m_s[a] + speed_gain_per_s[a] * along, 0.0)


@compiled
def vote_weights(
    vector: FloatArray,
    reference_speed_m_s: FloatArray,
    votes: BoolArray,
    active: BoolArray,
    weight: FloatArray,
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
        weight: (N,) the term's weight for each robot.
        min_reference_speed_m_s: Floor of v_ref, in m/s (> 0).
        out_weight: (N,) receives the weights.
    """
    for a in range(vector.shape[0]):
        if votes[a] and active[a]:
            length = vector_length(vector[a, 0], vector[a, 1])
            reference = max(reference_speed_m_s[a], min_reference_speed_m_s)
            out_weight[a] = weight[a] * min(length / reference, 1.0)
        else:
            out_weight[a] = 0.0


@compiled(inline=True)
def _vote_weight(
    length: float,
    reference_speed_m_s: float,
    votes: bool,
    weight: float,
    min_reference_speed_m_s: float,
) -> float:
    """One robot of :func:`vote_weights` (``votes``: has neighbours and is active).

    ``length`` is :func:`vector_length` of the vote's vector.
    """
    if not votes:
        return 0.0
    reference = max(reference_speed_m_s, min_reference_speed_m_s)
    return float(weight * min(length / reference, 1.0))


@compiled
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
    kp_per_s: FloatArray,
    kd: FloatArray,
    speed_gain_per_s: FloatArray,
    herding_weight: FloatArray,
    matching: bool,
    matching_weight: FloatArray,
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
        kp_per_s: (N,) k_p of each robot, in 1/s.
        kd: (N,) k_d of each robot, dimensionless.
        speed_gain_per_s: (N,) k_v of each robot, in 1/s.
        herding_weight: (N,) weight of each robot's herding vote.
        matching: Whether the velocity-matching vote is added.
        matching_weight: (N,) weight of each robot's velocity-matching vote.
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
        kp = kp_per_s[a]
        kd_a = kd[a]
        bx = velocity[a, 0] + kp * ex + kd_a * error_rate[a, 0]
        by = velocity[a, 1] + kp * ey + kd_a * error_rate[a, 1]
        along = ex * heading_cos[a] + ey * heading_sin[a]
        herd_speed = max(reference + speed_gain_per_s[a] * along, 0.0)
        length = vector_length(bx, by)
        w = _vote_weight(length, reference, votes, herding_weight[a], min_reference_speed_m_s)
        x, y, w = add_vote(bx, by, length, w, gate, True)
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
            length = vector_length(mx, my)
            w = _vote_weight(length, reference, votes, matching_weight[a], min_reference_speed_m_s)
            x, y, w = add_vote(mx, my, length, w, gate, True)
            dx += x
            dy += y
        out_dx[a] = dx
        out_dy[a] = dy
        out_speed_sum[a] = speed_sum
        out_speed_weight[a] = speed_weight


@compiled(parallel=True)
def herding_vote_sums_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`herding_vote_sums` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        herding_vote_sums(lo, hi, *args)
