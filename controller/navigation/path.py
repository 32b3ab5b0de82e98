"""A course's centre line: an arc-length parametrised centripetal Catmull-Rom spline.

The paper's path "lies on a plane and may twist left and right; its centre is a Catmull-Rom
spline, its edges 5.0 m to either side". :class:`CatmullRomPath` builds that centre line
through user control points ``(x, y[, z])`` and answers, for whole groups at once, where a
path point is, which way the path runs there, how it bends, and where each robot is relative
to it (:meth:`CatmullRomPath.project`).

Geometry
--------
* **Centripetal parametrisation** (alpha = 0.5, Yuksel, Schaefer & Keyser 2011, "Parameter-
  ization and applications of Catmull-Rom curves"): knot intervals are the square root of
  the chord lengths. Unlike the uniform spline, it never forms a cusp or a self-intersection
  inside a segment, even where control points are unevenly spaced. Each segment is stored
  as the equivalent cubic Hermite polynomial in a local parameter ``u`` in [0, 1].
* **The path is planar with an elevation attached.** Knots come from the horizontal
  (x, y) chord lengths and arc length is measured in the ground plane, so the horizontal
  shape does not depend on z, and arc length matches the horizontal speeds navigation
  works with. z is interpolated by the same spline, parameter for parameter.
* **Ends.** A closed path wraps (its last control point joins its first). An open path gets
  a phantom point before its first and after its last control point, each the reflection
  of the neighbouring point through the end point, so the spline runs straight out of its
  ends and a two-point path is the straight segment between them.

Arc length
----------
Each segment is first sampled finely (4 samples per ``sample_spacing_m``, refined in tight
bends) to tabulate arc length and turning against ``u``; that table is inverted to place
*dense samples* adaptively: at most ``sample_spacing_m`` (default 0.2 m) apart, and about
0.05 rad of turning apart at most, so bends much tighter than the spacing get more samples.
Every control point is a dense sample, stored exactly.

The polyline through the dense samples, with its cumulative length, *is* the arc-length
parametrisation: :meth:`~CatmullRomPath.point_at` interpolates along it (so it is exactly
uniform in arc length, and consistent with :meth:`~CatmullRomPath.project`), and it lies
within ``h²κ/8`` of the spline (0.3 mm for ``h = 0.2 m`` on a 16 m radius bend). Tangents
are the exact spline tangents at the samples, interpolated between them, so headings turn
smoothly rather than in steps; curvature is evaluated on the exact spline.

Projection
----------
Each robot's segment is found by a k-d tree over the samples (no hint) or by a short walk
along the polyline from a hint (its previous arc length); the foot of the robot on the path
is then where the smooth tangent is perpendicular to its offset, so arc length and lateral
offset vary smoothly with position (see :meth:`~CatmullRomPath.project`).

Speed
-----
The queries navigation makes every tick (:meth:`~CatmullRomPath.project` with hints,
:meth:`~CatmullRomPath.point_at`, :meth:`~CatmullRomPath.tangent_at`,
:meth:`~CatmullRomPath.wrap_s`) run as compiled per-robot loops
(``_path_kernels``) over a table holding each segment's quantities in
one row, with the same arithmetic as the vectorised numpy formulation they replace (its
results are reproduced to the bit; ``tests/navigation/test_path_kernels.py`` keeps that
formulation as the reference); each query costs a fraction of its numpy formulation.

A hinted projection is two compiled passes, the hints' segments and the walks from them,
and they check the inputs as they go (finite points, which hints are missing, whether any
point is beyond the edge), so no numpy pass over the points precedes them. The two passes
stay separate: fused, they are slower (see ``_path_kernels.hint_segments``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation import _path_kernels
from herdsman.controller.navigation._split import run_rows

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

KNOT_ALPHA: Final = 0.5
"""Catmull-Rom knot exponent: 0.5 is the centripetal parametrisation."""

DEFAULT_HINT_WINDOW_M: Final = 10.0
"""How far a hinted projection may walk from its hint (see :meth:`CatmullRomPath.project`).

A robot at 5 m/s moves 0.5 m in a 10 Hz navigation tick, so this is twenty ticks of travel:
ample for tracking, short enough that a robot never walks round a bend onto another branch.
"""

# Control points closer than this (horizontally) count as duplicates: the knot interval
# would be zero and the segment undefined.
_MIN_CONTROL_POINT_SPACING_M: Final = 1e-9
# Fine samples per dense sample spacing, for the arc-length table.
_FINE_SAMPLES_PER_SPACING: Final = 4
_MIN_FINE_SAMPLES_PER_SEGMENT: Final = 8
# Largest turning between consecutive dense samples: keeps the polyline close to the spline
# in bends much tighter than the sample spacing.
_MAX_TURN_PER_SAMPLE_RAD: Final = 0.05
# Refinements of the fine table in tight bends (each doubles a segment's fine samples).
_MAX_FINE_REFINEMENTS: Final = 8
# Cap of the arc-length bucket table (8 MB of indices).
_MAX_BUCKETS: Final = 1 << 20
# Below this, a direction vector has no usable direction.
_MIN_VECTOR_NORM: Final = 1e-12


@dataclass(frozen=True)
class PathProjection:
    """Where each robot is relative to the path.

    Attributes:
        s_m: (N,) arc length of the closest path point, in [0, length) on a closed path
            and [0, length] on an open one.
        lateral_m: (N,) signed offset from the centre line, positive to the left of the
            direction of travel (perpendicular to the path at the closest point).
        closest_xy_m: (N, 2) the closest point of the centre line.
        tangent_xy: (N, 2) unit tangent of the path at the closest point.
    """

    s_m: FloatArray
    lateral_m: FloatArray
    closest_xy_m: FloatArray
    tangent_xy: FloatArray

    @property
    def n_robots(self) -> int:
        """Number of projected points N."""
        return int(self.s_m.shape[0])


def _validated_points(points_m: npt.ArrayLike, *, closed: bool) -> FloatArray:
    """Control points as an (M, 3) float array, or ValueError saying what is wrong."""
    try:
        points = np.array(points_m, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"path points must be an (M, 2) or (M, 3) array of numbers: {err}"
        ) from err
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"path points must have shape (M, 2) or (M, 3), got {points.shape}")
    needed = 3 if closed else 2
    if points.shape[0] < needed:
        kind = "closed" if closed else "open"
        raise ValueError(f"a {kind} path needs at least {needed} points, got {points.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if bad.size:
        raise ValueError(f"path point {int(bad[0])} is not finite: {points[bad[0]].tolist()}")
    step_m = np.hypot(*np.diff(points[:, :2], axis=0).T)
    repeated = np.flatnonzero(step_m < _MIN_CONTROL_POINT_SPACING_M)
    if repeated.size:
        index = int(repeated[0])
        raise ValueError(
            f"path points {index} and {index + 1} are at the same place in the ground plane "
            f"({points[index, :2].tolist()}); consecutive points must differ"
        )
    if closed and math.hypot(*(points[-1, :2] - points[0, :2])) < _MIN_CONTROL_POINT_SPACING_M:
        raise ValueError(
            "the last point of a closed path repeats its first; a closed path joins its last "
            "point to its first by itself, so leave the repeat out"
        )
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(points.shape[0])])
    return points


def _segment_coefficients(points: FloatArray, *, closed: bool) -> FloatArray:
    """(K, 4, 3) polynomial coefficients ``c0 + c1 u + c2 u² + c3 u³`` of each segment."""
    if closed:
        extended = np.concatenate([points[-1:], points, points[:2]])
    else:
        first = 2.0 * points[0] - points[1]
        last = 2.0 * points[-1] - points[-2]
        extended = np.concatenate([first[None], points, last[None]])
    chord_m = np.hypot(*np.diff(extended[:, :2], axis=0).T)
    interval = (chord_m**KNOT_ALPHA)[:, None]
    p0, p1, p2, p3 = extended[:-3], extended[1:-2], extended[2:-1], extended[3:]
    d01, d12, d23 = interval[:-2], interval[1:-1], interval[2:]
    # Derivatives of the Barry-Goldman pyramid at the segment's two knots, scaled from knot
    # time to the local parameter u (multiply by the segment's knot interval d12).
    slope_start = ((p1 - p0) / d01 - (p2 - p0) / (d01 + d12) + (p2 - p1) / d12) * d12
    slope_end = ((p2 - p1) / d12 - (p3 - p1) / (d12 + d23) + (p3 - p2) / d23) * d12
    c2 = -3.0 * p1 + 3.0 * p2 - 2.0 * slope_start - slope_end
    c3 = 2.0 * p1 - 2.0 * p2 + slope_start + slope_end
    return np.stack([p1, slope_start, c2, c3], axis=1)


class CatmullRomPath:
    """A course's centre line and edges, arc-length parametrised.

    Args:
        points_m: (M, 2) or (M, 3) control points ``(x, y[, z])`` in the world frame; the
            spline passes through every one of them. Missing z is 0.
        closed: Whether the path is a loop (the last point joins the first).
        half_width_m: Distance from the centre line to either edge.
        sample_spacing_m: Largest arc-length spacing of the dense samples.

    Raises:
        ValueError: fewer than 2 points (open) or 3 (closed), a non-finite point, two
            consecutive points at the same place in the ground plane (including the last
            and first of a closed path), or a non-positive width or spacing.

    Example:
        >>> path = CatmullRomPath([[0, 0], [10, 0]], closed=False)
        >>> round(path.length_m, 9)
        10.0
        >>> path.point_at(np.array([2.5])).round(9).tolist()
        [[2.5, 0.0, 0.0]]
    """

    def __init__(
        self,
        points_m: npt.ArrayLike,
        *,
        closed: bool,
        half_width_m: float = 5.0,
        sample_spacing_m: float = 0.2,
    ) -> None:
        if not (math.isfinite(half_width_m) and half_width_m > 0.0):
            raise ValueError(f"half_width_m must be positive and finite, got {half_width_m}")
        if not (math.isfinite(sample_spacing_m) and sample_spacing_m > 0.0):
            raise ValueError(
                f"sample_spacing_m must be positive and finite, got {sample_spacing_m}"
            )
        self._closed = bool(closed)
        self._half_width_m = float(half_width_m)
        self._sample_spacing_m = float(sample_spacing_m)
        self._control_points_m = _validated_points(points_m, closed=self._closed)
        self._control_points_m.setflags(write=False)
        self._coefficients = _segment_coefficients(self._control_points_m, closed=self._closed)
        self._build_samples()

    # --- construction -------------------------------------------------------------------

    def _build_samples(self) -> None:
        n_segments = self._coefficients.shape[0]
        spacing_m = self._sample_spacing_m

        # Fine, uniform-in-u table of every segment, sized by its Bezier control polygon
        # (never shorter than the segment), then refined where one fine step turns more
        # than half the dense samples' turning budget (the apex of a tight bend).
        c = self._coefficients[:, :, :2]
        bezier_polygon_m = (
            np.hypot(*(c[:, 1] / 3.0).T)
            + np.hypot(*(c[:, 1] / 3.0 + c[:, 2] / 3.0).T)
            + np.hypot(*((c[:, 1] + 2.0 * c[:, 2] + 3.0 * c[:, 3]) / 3.0).T)
        )
        n_fine = np.maximum(
            np.ceil(bezier_polygon_m * _FINE_SAMPLES_PER_SPACING / spacing_m),
            _MIN_FINE_SAMPLES_PER_SEGMENT,
        ).astype(np.intp)
        for _ in range(_MAX_FINE_REFINEMENTS):
            fine_start = np.cumsum(n_fine) - n_fine
            fine_segment = np.repeat(np.arange(n_segments), n_fine)
            fine_u = (np.arange(int(n_fine.sum())) - fine_start[fine_segment]) / n_fine[
                fine_segment
            ]
            fine_param = np.append(fine_segment + fine_u, float(n_segments))
            fine_velocity = self._evaluate(fine_param, order=1)[:, :2]
            fine_heading = np.arctan2(fine_velocity[:, 1], fine_velocity[:, 0])
            # The exact wrap, also below π: the sampling was made with it.
            fine_turn_rad = np.abs(wrap_angles(np.diff(fine_heading), exact=True))
            coarse = np.maximum.reduceat(fine_turn_rad, fine_start) > _MAX_TURN_PER_SAMPLE_RAD / 2
            if not coarse.any():
                break
            n_fine = np.where(coarse, 2 * n_fine, n_fine)
        fine_xy = self._evaluate(fine_param, order=0)[:, :2]
        fine_step_m = np.hypot(*np.diff(fine_xy, axis=0).T)
        # Sampling "cost": one unit per spacing of arc length or per turning budget, so that
        # samples even in cost are at most one spacing and about one budget apart.
        fine_cost = np.concatenate(
            [[0.0], np.cumsum(fine_step_m / spacing_m + fine_turn_rad / _MAX_TURN_PER_SAMPLE_RAD)]
        )
        segment_start_cost = fine_cost[fine_start]
        segment_cost = np.append(segment_start_cost[1:], fine_cost[-1]) - segment_start_cost

        # Dense samples, even in cost inside each segment; every segment starts on a
        # sample, so every control point is one.
        n_dense = np.maximum(np.ceil(segment_cost), 1).astype(np.intp)
        dense_start = np.cumsum(n_dense) - n_dense
        dense_segment = np.repeat(np.arange(n_segments), n_dense)
        dense_fraction = (np.arange(int(n_dense.sum())) - dense_start[dense_segment]) / n_dense[
            dense_segment
        ]
        target_cost = (
            segment_start_cost[dense_segment] + segment_cost[dense_segment] * dense_fraction
        )
        param = np.interp(target_cost, fine_cost, fine_param)
        param[dense_start] = np.arange(n_segments, dtype=np.float64)  # exact control points
        param = np.append(param, float(n_segments))
        xyz = self._evaluate(param, order=0)
        # The end of the last segment is a control point; store it exactly, not rounded.
        xyz[-1] = self._control_points_m[0 if self._closed else -1]

        vertex_xy = xyz[:, :2]
        segment_vector = np.diff(vertex_xy, axis=0)
        segment_length_m = np.maximum(np.hypot(*segment_vector.T), _MIN_VECTOR_NORM)
        sample_s_m = np.concatenate([[0.0], np.cumsum(segment_length_m)])
        tangent = self._unit_tangent_from_param(param)
        if self._closed:
            tangent[-1] = tangent[0]
        self._length_m = float(sample_s_m[-1])
        self._sample_param = param
        self._sample_xyz_m = xyz
        self._sample_s_m = sample_s_m
        # Per-tick queries gather from 1-D arrays (faster than rows of 2-D ones).
        self._vertex_x = np.ascontiguousarray(vertex_xy[:, 0])
        self._vertex_y = np.ascontiguousarray(vertex_xy[:, 1])
        self._vertex_z = np.ascontiguousarray(xyz[:, 2])
        self._segment_x = np.ascontiguousarray(segment_vector[:, 0])
        self._segment_y = np.ascontiguousarray(segment_vector[:, 1])
        self._segment_z = np.diff(self._vertex_z)
        self._segment_length_m = segment_length_m
        self._inverse_length_sq = 1.0 / segment_length_m**2
        self._direction_x = self._segment_x / segment_length_m
        self._direction_y = self._segment_y / segment_length_m
        self._tangent_x = np.ascontiguousarray(tangent[:, 0])
        self._tangent_y = np.ascontiguousarray(tangent[:, 1])
        # Neighbours of every segment: row 0 the one before, row 1 itself, row 2 the one
        # after (wrapping on a closed path, the segment itself at an open path's ends).
        index = np.arange(segment_length_m.size)
        if self._closed:
            before, after = np.roll(index, 1), np.roll(index, -1)
        else:
            before = np.maximum(index - 1, 0)
            after = np.minimum(index + 1, index.size - 1)
        self._neighbour_segment = np.stack([before, index, after]).astype(np.intp)
        # Bucket table from arc length to segment, so locating an arc length costs a gather
        # and two comparisons instead of a binary search (see _locate). The count is capped
        # for pathological inputs (segments far shorter than the spacing).
        wanted_buckets = 2 * math.ceil(self._length_m / float(segment_length_m.min())) + 1
        n_buckets = min(wanted_buckets, _MAX_BUCKETS)
        self._buckets_exact = n_buckets == wanted_buckets
        self._bucket_per_m = n_buckets / self._length_m
        bucket_s_m = np.arange(n_buckets) / self._bucket_per_m
        self._bucket_segment = np.clip(
            np.searchsorted(sample_s_m, bucket_s_m, side="right") - 1,
            0,
            segment_length_m.size - 1,
        ).astype(np.intp)
        self._segment_start_s_m = np.concatenate([[-np.inf], sample_s_m[1:-1]])
        self._segment_end_s_m = np.concatenate([sample_s_m[1:-1], [np.inf]])
        # A closed path's last sample repeats its first: keep it out of the tree, so the
        # nearest-sample index always starts a segment. The tree is built at the first
        # search that needs it: validating a team builds its path but never searches it.
        self._tree_xy = vertex_xy[:-1] if self._closed else vertex_xy
        self._tree_built: cKDTree | None = None
        for array in (self._sample_param, self._sample_xyz_m, self._sample_s_m):
            array.setflags(write=False)
        self._build_kernel_tables()

    def _build_kernel_tables(self) -> None:
        # The compiled queries read one row per sample with every quantity of its segment
        # (the ``_path_kernels`` columns); the segment columns of the last row, which
        # starts no segment, are padding.
        n_samples = self._vertex_x.size
        table = np.zeros((n_samples, _path_kernels.N_COLUMNS))
        for column, values in (
            (_path_kernels.VERTEX_X, self._vertex_x),
            (_path_kernels.VERTEX_Y, self._vertex_y),
            (_path_kernels.VERTEX_Z, self._vertex_z),
            (_path_kernels.TANGENT_X, self._tangent_x),
            (_path_kernels.TANGENT_Y, self._tangent_y),
            (_path_kernels.SAMPLE_S, self._sample_s_m),
            (_path_kernels.SEGMENT_X, self._segment_x),
            (_path_kernels.SEGMENT_Y, self._segment_y),
            (_path_kernels.SEGMENT_Z, self._segment_z),
            (_path_kernels.SEGMENT_LENGTH, self._segment_length_m),
            (_path_kernels.INVERSE_LENGTH_SQ, self._inverse_length_sq),
            (_path_kernels.DIRECTION_X, self._direction_x),
            (_path_kernels.DIRECTION_Y, self._direction_y),
            (_path_kernels.SEGMENT_START_S, self._segment_start_s_m),
            (_path_kernels.SEGMENT_END_S, self._segment_end_s_m),
        ):
            table[: values.size, column] = values
        table.setflags(write=False)
        self._table = table
        self._before_segment = np.ascontiguousarray(self._neighbour_segment[0], dtype=np.int64)
        self._after_segment = np.ascontiguousarray(self._neighbour_segment[2], dtype=np.int64)
        self._bucket_segment_i64 = np.ascontiguousarray(self._bucket_segment, dtype=np.int64)
        self._wrap_mode = _path_kernels.WRAP_CLOSED if self._closed else _path_kernels.WRAP_OPEN

    def _evaluate(self, param: FloatArray, *, order: int) -> FloatArray:
        """(n, 3) position (order 0) or derivative d/du (1) or d²/du² (2) at global params."""
        n_segments = self._coefficients.shape[0]
        segment = np.clip(np.floor(param).astype(np.intp), 0, n_segments - 1)
        u = (param - segment)[:, None]
        c = self._coefficients[segment]
        if order == 0:
            return c[:, 0] + u * (c[:, 1] + u * (c[:, 2] + u * c[:, 3]))
        if order == 1:
            return c[:, 1] + u * (2.0 * c[:, 2] + 3.0 * u * c[:, 3])
        return 2.0 * c[:, 2] + 6.0 * u * c[:, 3]

    def _unit_tangent_from_param(self, param: FloatArray) -> FloatArray:
        velocity = self._evaluate(param, order=1)[:, :2]
        norm = np.hypot(velocity[:, 0], velocity[:, 1])
        good = norm > _MIN_VECTOR_NORM
        tangent = velocity / np.where(good, norm, 1.0)[:, None]
        if not good.all():
            # The centripetal spline has no cusps, so this only guards against round-off:
            # use the segment's chord direction there.
            segment = np.clip(np.floor(param).astype(np.intp), 0, self._coefficients.shape[0] - 1)
            chord = self._coefficients[segment, 1:, :2].sum(axis=1)
            chord /= np.maximum(np.hypot(*chord.T), _MIN_VECTOR_NORM)[:, None]
            tangent[~good] = chord[~good]
        return tangent

    # --- properties ---------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Whether the path is a loop."""
        return self._closed

    @property
    def half_width_m(self) -> float:
        """Distance from the centre line to either edge."""
        return self._half_width_m

    @property
    def sample_spacing_m(self) -> float:
        """Largest arc-length spacing of the dense samples."""
        return self._sample_spacing_m

    @property
    def length_m(self) -> float:
        """Arc length of the centre line (a closed path: one lap)."""
        return self._length_m

    @property
    def control_points_m(self) -> FloatArray:
        """(M, 3) control points (read-only), z = 0 where none was given."""
        return self._control_points_m

    @property
    def samples_xyz_m(self) -> FloatArray:
        """(S + 1, 3) dense samples (read-only); a closed path's last repeats its first."""
        return self._sample_xyz_m

    @property
    def samples_s_m(self) -> FloatArray:
        """(S + 1,) arc length of each dense sample (read-only)."""
        return self._sample_s_m

    @property
    def wrap_mode(self) -> int:
        """How the compiled queries bring arc lengths onto this path (``_path_kernels.WRAP_*``)."""
        return int(self._wrap_mode)

    @property
    def arc_length_tables(self) -> tuple[FloatArray, float, IntArray, bool]:
        """What the compiled arc-length queries read about this path.

        ``(table, bucket_per_m, bucket_segment, buckets_exact)``, as
        ``_path_kernels`` takes them.
        """
        return self._table, self._bucket_per_m, self._bucket_segment_i64, self._buckets_exact

    # --- arc-length queries ---------------------------------------------------------------

    def wrap_s(self, s_m: npt.ArrayLike) -> FloatArray:
        """Arc lengths brought onto the path.

        Args:
            s_m: Arc lengths (any shape), in metres.

        Returns:
            Same shape: modulo the length on a closed path (in [0, length)), clamped to
            [0, length] on an open one.
        """
        s = np.asarray(s_m, dtype=np.float64)
        length = self._length_m
        if not self._closed:
            return np.clip(s, 0.0, length)
        # s − L·floor(s/L) instead of np.mod (several times faster), compiled; corrections
        # keep rounding inside [0, length), e.g. a tiny negative s that would round up to
        # exactly the length.
        flat = np.ascontiguousarray(s.reshape(-1))
        wrapped = np.empty_like(flat)
        if _path_kernels.wrap_closed(flat, length, wrapped):
            return wrapped[0] if s.ndim == 0 else wrapped.reshape(s.shape)
        # Huge or non-finite arc lengths: exact fmod, NaN stays NaN.
        with np.errstate(invalid="ignore"):
            exact = np.mod(s, length)
            result: FloatArray = np.where(exact >= length, 0.0, exact)
        return result

    def _on_path(
        self,
        kernel: _path_kernels.ArcLengthKernel,
        s_m: npt.ArrayLike,
        *outputs: npt.NDArray[np.float64] | npt.NDArray[np.int64],
        split: _path_kernels.ArcLengthKernel | None = None,
    ) -> None:
        """Run a compiled arc-length query, wrapping exactly where the fast wrap cannot.

        With ``split``, ``kernel`` takes a row range first and ``split`` is its split form
        (:func:`~herdsman.controller.navigation._split.run_rows`).

        The kernel brings each arc length onto the path itself (see :meth:`wrap_s`); if
        one is huge or not finite it gives up, and the exact :meth:`wrap_s` is applied to
        all of them first, as the numpy formulation does.

        Raises:
            ValueError: an arc length that is NaN (or infinite, on a closed path).
        """
        s = np.ascontiguousarray(np.asarray(s_m, dtype=np.float64).reshape(-1))
        tables = (self._length_m, self._table, self._bucket_per_m)
        lookup = (self._bucket_segment_i64, self._buckets_exact)

        def query(wrap: int) -> bool:
            if split is None:
                return bool(kernel(s, wrap, *tables, *lookup, *outputs))
            return bool(run_rows(kernel, split, s.size, s, wrap, *tables, *lookup, *outputs))

        if query(self._wrap_mode):
            return
        s = np.ascontiguousarray(self.wrap_s(s))
        if not np.isfinite(s).all():
            raise ValueError("arc lengths s_m must be finite")
        query(_path_kernels.WRAP_NONE)

    def _locate(self, s_m: npt.ArrayLike) -> tuple[IntArray, FloatArray, tuple[int, ...]]:
        """Polyline segment and fraction along it of (wrapped) arc lengths, flattened.

        A bucket table from arc length to segment makes this a gather and two comparisons
        instead of a binary search: buckets are at most half the shortest segment, so even
        with the bucket off by one through rounding, the segment is the table's or a
        neighbour (a capped table may need more steps).
        """
        shape = np.shape(s_m)
        size = math.prod(shape)
        segment = np.empty(size, dtype=np.int64)
        fraction = np.empty(size)
        self._on_path(
            _path_kernels.locate, s_m, segment, fraction, split=_path_kernels.locate_split
        )
        return segment.astype(np.intp, copy=False), fraction, shape

    def point_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Centre-line points at arc lengths ``s_m`` (wrapped or clamped, see :meth:`wrap_s`).

        Points lie on the dense polyline, exactly arc-length parametrised and within
        ``h²κ/8`` of the spline; control points are exact.

        Args:
            s_m: Arc lengths, any shape (…), in metres.

        Returns:
            (…, 3) points ``(x, y, z)``, in metres.

        Raises:
            ValueError: a non-finite arc length.
        """
        shape = np.shape(s_m)
        out = np.empty((math.prod(shape), 3))
        self._on_path(_path_kernels.point_at, s_m, out)
        return out.reshape(*shape, 3)

    def tangent_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Unit horizontal tangents (direction of travel) at arc lengths ``s_m``.

        The exact spline tangents at the two samples around each arc length, interpolated
        and renormalised: smooth along the path, unlike the polyline's piecewise-constant
        directions.

        Args:
            s_m: Arc lengths, any shape (…), in metres.

        Returns:
            (…, 2) unit vectors.

        Raises:
            ValueError: a non-finite arc length.
        """
        shape = np.shape(s_m)
        out = np.empty((math.prod(shape), 2))
        self._on_path(_path_kernels.tangent_at, s_m, out)
        return out.reshape(*shape, 2)

    def heading_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Heading of the direction of travel at arc lengths ``s_m``.

        Args:
            s_m: Arc lengths, any shape (…), in metres.

        Returns:
            (…) headings in rad, in [−π, π], counter-clockwise from the world x axis.

        Raises:
            ValueError: a non-finite arc length.
        """
        tangent = self.tangent_at(s_m)
        return np.arctan2(tangent[..., 1], tangent[..., 0])

    def curvature_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Signed curvature of the horizontal centre line at arc lengths ``s_m``.

        Evaluated on the exact spline. Positive where the path turns left (counter-
        clockwise). The centripetal spline is C¹ at control points, so curvature may jump
        there; at a control point it is that of the segment starting there.

        Args:
            s_m: Arc lengths, any shape (…), in metres.

        Returns:
            (…) curvature in 1/m.

        Raises:
            ValueError: a non-finite arc length.
        """
        segment, fraction, shape = self._locate(s_m)
        param = self._sample_param[segment] + fraction * (
            self._sample_param[segment + 1] - self._sample_param[segment]
        )
        d1 = self._evaluate(param, order=1)[:, :2]
        d2 = self._evaluate(param, order=2)[:, :2]
        speed = np.hypot(d1[:, 0], d1[:, 1])
        cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        good = speed > _MIN_VECTOR_NORM
        curvature = np.where(good, cross / np.where(good, speed, 1.0) ** 3, 0.0)
        return curvature.reshape(shape)

    def elevation_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Elevation z of the centre line at arc lengths ``s_m``.

        Args:
            s_m: Arc lengths, any shape (…), in metres.

        Returns:
            (…) z in metres.

        Raises:
            ValueError: a non-finite arc length.
        """
        segment, fraction, shape = self._locate(s_m)
        z = self._vertex_z[segment] + fraction * (
            self._vertex_z[segment + 1] - self._vertex_z[segment]
        )
        return z.reshape(shape)

    def edges_xy(self, n_samples: int = 1000) -> tuple[FloatArray, FloatArray]:
        """Left and right edges, ``half_width_m`` either side of the centre line, for plots.

        Args:
            n_samples: Points per edge, evenly spaced in arc length from start to end (a
                closed path's last point repeats its first, so the polyline closes).

        Returns:
            ``(left, right)``, each (n_samples, 2) in metres; left is to the left of the
            direction of travel.

        Raises:
            ValueError: ``n_samples`` < 2.
        """
        if n_samples < 2:
            raise ValueError(f"n_samples must be at least 2, got {n_samples}")
        s = np.linspace(0.0, self._length_m, n_samples)
        if self._closed:
            s[-1] = 0.0  # wrap_s would map the length to 0 anyway; say so
        centre = self.point_at(s)[:, :2]
        tangent = self.tangent_at(s)
        left_normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
        offset = self._half_width_m * left_normal
        return centre + offset, centre - offset

    # --- projection ---------------------------------------------------------------------

    def project(
        self,
        points_xy: npt.ArrayLike,
        *,
        hint_s_m: npt.ArrayLike | None = None,
        hint_window_m: float = DEFAULT_HINT_WINDOW_M,
    ) -> PathProjection:
        """Closest centre-line point of every point, in one batched call.

        Without a hint, a k-d tree over the dense samples finds each point's nearest
        sample, and a short local descent along the polyline (see below) finds the nearest
        point on the segments next to it.

        With a hint (each robot's previous arc length), the search starts on the hint's
        segment and walks along the path toward decreasing distance, at most
        ``hint_window_m`` of arc length (default :data:`DEFAULT_HINT_WINDOW_M`), stopping at
        the first local minimum: a robot stays on its own branch where the path passes
        close to itself (a hairpin), instead of jumping to whichever branch is nearest. A
        hinted result is replaced by the global one only where the global one is closer by
        more than ``half_width_m`` (the robot really is nearer another part of the course,
        e.g. after being carried off). The global search runs only for points whose hinted
        distance exceeds the half width, as no other point can meet that condition.
        Non-finite hints mean "no hint".

        On the segment found, the foot is where the smooth (interpolated) tangent is
        perpendicular to the point's offset, looked for on that segment and the neighbour
        it leads to; ``lateral_m`` is then the signed length of that perpendicular offset.
        This differs from the polyline's nearest point by far less than the polyline differs
        from the spline, and it does not jump where a point on the inner side of a bend is
        equally near two segments.

        Args:
            points_xy: (N, 2) points in the ground plane, in metres; finite.
            hint_s_m: (N,) previous arc length of each point, or None.
            hint_window_m: Largest arc length a hinted search walks from its hint.

        Returns:
            The projection of every point.

        Raises:
            ValueError: points of the wrong shape or not finite, a hint of the wrong shape,
                or a non-positive window.
        """
        points = np.asarray(points_xy, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f"points_xy must have shape (N, 2), got {points.shape}")
        n = points.shape[0]
        hint: FloatArray | None = None
        if (
            type(hint_s_m) is np.ndarray
            and hint_s_m.dtype == np.float64
            and hint_s_m.shape == (n,)
            and hint_window_m > 0.0
        ):
            # A well-formed hinted call (every tick of navigation) leaves the finiteness of
            # the points to its compiled pass instead of a numpy pass over them.
            hint = hint_s_m
        else:  # the checks, in the order their errors are raised
            if not np.isfinite(points).all():
                raise ValueError("points_xy must be finite")
            if not hint_window_m > 0.0:
                raise ValueError(f"hint_window_m must be positive, got {hint_window_m}")
            if hint_s_m is not None:
                hint = np.asarray(hint_s_m, dtype=np.float64)
                if hint.shape != (n,):
                    raise ValueError(f"hint_s_m must have shape ({n},), got {hint.shape}")
        feet, farthest_m = (
            (None, math.inf) if hint is None else self._hinted_feet(points, hint, hint_window_m)
        )
        if feet is None:
            searched = np.arange(n)
            if not n:
                feet, _ = self._feet(points, searched, hint_window_m)
        elif farthest_m > self._half_width_m:
            searched = np.flatnonzero(feet.distance_m > self._half_width_m)
        else:  # every point within the half width of its hinted foot: nothing to search
            searched = np.zeros(0, dtype=np.intp)
        if searched.size:
            _, nearest = self._tree().query(points[searched])
            start = np.minimum(np.asarray(nearest, dtype=np.intp), self._segment_length_m.size - 1)
            # The nearest sample starts a segment and the closest point is on it or on the
            # one before: a window of a few segments is all the descent needs.
            found, _ = self._feet(points[searched], start, 4.0 * self._sample_spacing_m)
            if feet is None:
                feet = found
            else:
                take = feet.distance_m[searched] - found.distance_m > self._half_width_m
                feet.replace(searched[take], found, np.flatnonzero(take))
        if feet is None:  # unreachable: every branch above sets it
            raise AssertionError("projection without a result")
        return PathProjection(
            s_m=feet.s_m,
            lateral_m=feet.lateral_m,
            closest_xy_m=feet.closest_xy_m,
            tangent_xy=feet.tangent_xy,
        )

    def _hinted_feet(
        self, points: FloatArray, hint: FloatArray, window_m: float
    ) -> tuple[_Feet, float]:
        """The hinted search of :meth:`project`, and the largest distance it left.

        Two compiled passes: the segment of every hint
        (``_path_kernels.hint_segments``; none where a hint is not
        finite), then the walks from them (:meth:`_feet`), which check the points. A point
        without a hint gets an infinite distance, so the global search replaces it.

        Args:
            points: (n, 2) points, in metres.
            hint: (n,) previous arc lengths (non-finite: none).
            window_m: Largest arc length to walk.

        Returns:
            ``(feet, farthest_m)``: the hinted feet and the largest distance of a point from
            its foot (+inf if a point has no hint).

        Raises:
            ValueError: a point that is not finite.
        """
        n = hint.size
        start = np.empty(n, dtype=np.int64)
        if not run_rows(
            _path_kernels.hint_segments,
            _path_kernels.hint_segments_split,
            n,
            hint,
            self._wrap_mode,
            self._length_m,
            self._table,
            self._bucket_per_m,
            self._bucket_segment_i64,
            self._buckets_exact,
            start,
        ):
            # A hint the fast wrap cannot bring onto the path: every finite hint is wrapped
            # exactly, as _locate does for a query.
            start.fill(_path_kernels.NO_START)
            hinted = np.flatnonzero(np.isfinite(hint))
            start[hinted], _, _ = self._locate(hint[hinted])
        return self._feet(points, start, window_m)

    def _max_walk_steps(self, window_m: float) -> int:
        # Segments are never longer than the spacing, so this many steps stay in the window.
        return max(1, math.ceil(window_m / self._sample_spacing_m))

    def _tree(self) -> cKDTree:
        """The k-d tree of the path's samples (built on first use)."""
        if self._tree_built is None:
            from scipy.spatial import cKDTree

            self._tree_built = cKDTree(self._tree_xy)
        return self._tree_built

    def _feet(self, points: FloatArray, start: IntArray, window_m: float) -> tuple[_Feet, float]:
        """Walk from ``start`` to the nearest local minimum of distance and project there.

        The local descent steps to the neighbouring polyline segment while the point's
        projection falls off the current segment's end toward that neighbour, and stops on
        a segment it projects inside, at a vertex where the steps reverse (the outside of a
        bend), at an open path's end, or after ``window_m / sample_spacing_m`` steps
        (segments are never longer than the spacing, so it never walks farther than
        ``window_m``). On the segment found, the foot is where the interpolated tangent
        ``T(t) = (1 − t)·T_j + t·T_{j+1}`` is perpendicular to the offset from
        ``P(t) = v_j + t·e_j``: a quadratic ``a t² − q t + c = 0`` with
        ``a = −e·(T_{j+1} − T_j)`` tiny (the tangent turns little along one segment), whose
        root near ``c / q`` is taken in the form that stays exact as ``a → 0``; a foot
        outside [0, 1] moves to that neighbour. Beyond the bend's centre of curvature
        (``q ≤ 0``, where the normals cross) the plain projection onto the segment is used.
        The lateral offset is the signed length of the perpendicular offset; beyond an open
        path's end, only the part across the path.

        Compiled (``_path_kernels.project``): one pass per point.

        Args:
            points: (n, 2) points, in metres (any strides: the kernel reads them in place).
            start: (n,) segment each walk starts from (``_path_kernels.NO_START``: none, the
                point's distance is then infinite).
            window_m: Largest arc length to walk.

        Returns:
            ``(feet, farthest_m)``: the feet, and the largest distance of a point from its
            foot (+inf if a point has no start, 0 for no points).

        Raises:
            ValueError: a point that is not finite (the kernel checks them as it goes).
        """
        n = points.shape[0]
        feet = _Feet.empty(n)
        farthest_m = float(
            run_rows(
                _path_kernels.project,
                _path_kernels.project_split,
                n,
                points,
                np.ascontiguousarray(start, dtype=np.int64),
                self._max_walk_steps(window_m),
                self._closed,
                self._length_m,
                self._table,
                self._before_segment,
                self._after_segment,
                feet.s_m,
                feet.lateral_m,
                feet.closest_xy_m,
                feet.tangent_xy,
                feet.distance_m,
            )
        )
        if farthest_m == _path_kernels.PROJECTION_FALLBACK:
            raise ValueError("points_xy must be finite")
        return feet, farthest_m


@dataclass
class _Feet:
    """Projection results while :meth:`CatmullRomPath.project` works."""

    s_m: FloatArray
    lateral_m: FloatArray
    closest_xy_m: FloatArray
    tangent_xy: FloatArray
    distance_m: FloatArray

    @classmethod
    def empty(cls, n: int) -> _Feet:
        """Uninitialised results for n points (fresh arrays: a projection hands them out)."""
        return cls(
            s_m=np.empty(n),
            lateral_m=np.empty(n),
            closest_xy_m=np.empty((n, 2)),
            tangent_xy=np.empty((n, 2)),
            distance_m=np.empty(n),
        )

    def replace(self, index: IntArray, other: _Feet, other_index: IntArray) -> None:
        """Overwrite entries ``index`` with ``other``'s entries ``other_index``."""
        for name in ("s_m", "lateral_m", "closest_xy_m", "tangent_xy", "distance_m"):
            getattr(self, name)[index] = getattr(other, name)[other_index]
