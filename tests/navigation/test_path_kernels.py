"""The compiled path queries against the numpy implementation they replaced.

``_NumpyReference`` is the vectorised numpy formulation of :class:`CatmullRomPath`'s
arc-length queries and projection, kept verbatim (docstrings dropped) and run on a path's
own tables. The compiled queries must agree with
it to 1e-9 (in practice, bit for bit) on every input, hints, fallbacks and edge cases
included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation import _path_kernels, _split
from herdsman.controller.navigation.path import (
    DEFAULT_HINT_WINDOW_M,
    CatmullRomPath,
    PathProjection,
)
from tests.navigation.courses import circle_points, hairpin_points, hill_points, loop_points

_MIN_VECTOR_NORM = 1e-12


class _NumpyReference:
    """The pre-compilation numpy queries, reading ``path``'s private tables."""

    def __init__(self, path: CatmullRomPath) -> None:
        self.__dict__.update(
            {name: value for name, value in vars(path).items() if name.startswith("_")}
        )
        self._path = path

    def __getattr__(self, name: str) -> Any:  # the path's tables, copied in __init__
        raise AttributeError(name)

    def wrap_s(self, s_m: npt.ArrayLike) -> FloatArray:
        s = np.asarray(s_m, dtype=np.float64)
        length = self._length_m
        if not self._closed:
            return np.clip(s, 0.0, length)
        # floor instead of np.mod (three times faster); the corrections keep rounding inside
        # [0, length), e.g. a tiny negative s that would round up to exactly the length.
        wrapped: FloatArray = s - length * np.floor(s * (1.0 / length))
        wrapped -= length * (wrapped >= length)
        wrapped += length * (wrapped < 0.0)
        with np.errstate(invalid="ignore"):
            inside = bool(((wrapped >= 0.0) & (wrapped < length)).all())
        if not inside:  # huge or non-finite arc lengths: exact fmod, NaN stays NaN
            with np.errstate(invalid="ignore"):
                exact = np.mod(s, length)
                wrapped = np.where(exact >= length, 0.0, exact)
        return wrapped

    def _locate(self, s_m: npt.ArrayLike) -> tuple[IntArray, FloatArray, tuple[int, ...]]:
        s = self.wrap_s(s_m)
        shape = s.shape
        s = s.ravel()
        if not np.isfinite(s).all():
            raise ValueError("arc lengths s_m must be finite")
        bucket = np.minimum((s * self._bucket_per_m).astype(np.intp), self._bucket_segment.size - 1)
        segment = self._bucket_segment[bucket]
        # Buckets are at most half the shortest segment, so even with the bucket off by one
        # through rounding, the segment is the table's or a neighbour: one step each way.
        # The padded start/end tables (−inf before the first, +inf after the last) keep
        # those steps on the path. A capped table may need more steps.
        while True:
            segment += s >= self._segment_end_s_m[segment]
            segment -= s < self._segment_start_s_m[segment]
            if self._buckets_exact or not (
                (s >= self._segment_end_s_m[segment]).any()
                or (s < self._segment_start_s_m[segment]).any()
            ):
                break
        fraction = np.clip(
            (s - self._sample_s_m[segment]) / self._segment_length_m[segment], 0.0, 1.0
        )
        return segment, fraction, shape

    def point_at(self, s_m: npt.ArrayLike) -> FloatArray:
        segment, fraction, shape = self._locate(s_m)
        out = np.empty((segment.size, 3))
        for axis, (vertex, step) in enumerate(
            (
                (self._vertex_x, self._segment_x),
                (self._vertex_y, self._segment_y),
                (self._vertex_z, self._segment_z),
            )
        ):
            out[:, axis] = vertex[segment] + fraction * step[segment]
        return out.reshape(*shape, 3)

    def _tangent(self, segment: IntArray, fraction: FloatArray) -> tuple[FloatArray, FloatArray]:
        # The exact spline tangents at the two samples, interpolated and renormalised: smooth
        # along the path, unlike the polyline's piecewise-constant directions.
        tx = self._tangent_x[segment] + fraction * (
            self._tangent_x[segment + 1] - self._tangent_x[segment]
        )
        ty = self._tangent_y[segment] + fraction * (
            self._tangent_y[segment + 1] - self._tangent_y[segment]
        )
        norm = np.sqrt(tx * tx + ty * ty)  # not hypot: several times faster in numpy
        good = norm > _MIN_VECTOR_NORM
        if good.all():
            return tx / norm, ty / norm
        return (
            np.where(good, tx / np.where(good, norm, 1.0), self._direction_x[segment]),
            np.where(good, ty / np.where(good, norm, 1.0), self._direction_y[segment]),
        )

    def tangent_at(self, s_m: npt.ArrayLike) -> FloatArray:
        segment, fraction, shape = self._locate(s_m)
        tx, ty = self._tangent(segment, fraction)
        return np.stack([tx, ty], axis=-1).reshape(*shape, 2)

    def _walk(
        self, x: FloatArray, y: FloatArray, start_segment: IntArray, window_m: float
    ) -> IntArray:
        max_steps = max(1, math.ceil(window_m / self._sample_spacing_m))
        segment = np.empty(x.size, dtype=np.intp)
        # The points still walking, compacted every step: their indices, segments,
        # coordinates and last step (to spot a reversal).
        index = np.arange(x.size)
        j = start_segment.astype(np.intp, copy=True)
        px, py = x, y
        previous = np.zeros(0, dtype=np.intp)
        for taken in range(max_steps + 1):
            raw = (
                (px - self._vertex_x[j]) * self._segment_x[j]
                + (py - self._vertex_y[j]) * self._segment_y[j]
            ) * self._inverse_length_sq[j]
            step = (raw > 1.0).astype(np.intp)
            step -= raw < 0.0
            target = self._neighbour_segment[step + 1, j]
            if not self._closed:
                step = target - j  # an open path's end segments have no neighbour outward
            done = step == 0
            if taken:
                done |= step == -previous
            if taken == max_steps or done.all():
                if not taken:
                    return j
                segment[index] = j
                break
            # Index arrays, not boolean masks: numpy gathers by index much faster.
            segment[index[np.flatnonzero(done)]] = j[done]
            walking = np.flatnonzero(~done)
            index = index[walking]
            j = target[walking]
            px = px[walking]
            py = py[walking]
            previous = step[walking]
        return segment

    def project(
        self,
        points_xy: npt.ArrayLike,
        *,
        hint_s_m: npt.ArrayLike | None = None,
        hint_window_m: float = DEFAULT_HINT_WINDOW_M,
    ) -> PathProjection:
        points = np.asarray(points_xy, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f"points_xy must have shape (N, 2), got {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError("points_xy must be finite")
        if not hint_window_m > 0.0:
            raise ValueError(f"hint_window_m must be positive, got {hint_window_m}")
        n = points.shape[0]
        x = np.ascontiguousarray(points[:, 0])
        y = np.ascontiguousarray(points[:, 1])
        feet: _Feet | None = None
        if hint_s_m is not None:
            hint = np.asarray(hint_s_m, dtype=np.float64)
            if hint.shape != (n,):
                raise ValueError(f"hint_s_m must have shape ({n},), got {hint.shape}")
            finite = np.isfinite(hint)
            if finite.any():
                start = np.zeros(n, dtype=np.intp)
                hinted = slice(None) if finite.all() else np.flatnonzero(finite)
                start[hinted], _, _ = self._locate(hint[hinted])
                feet = self._feet(x, y, self._walk(x, y, start, hint_window_m))
                feet.distance_m[~finite] = np.inf
        if feet is None:
            searched = np.arange(n)
            if not n:
                feet = self._feet(x, y, searched)
        else:
            searched = np.flatnonzero(feet.distance_m > self._half_width_m)
        if searched.size:
            _, nearest = self._path._tree().query(points[searched])
            start = np.minimum(np.asarray(nearest, dtype=np.intp), self._segment_length_m.size - 1)
            # The nearest sample starts a segment and the closest point is on it or on the
            # one before: a window of a few segments is all the descent needs.
            xs, ys = x[searched], y[searched]
            found = self._feet(xs, ys, self._walk(xs, ys, start, 4.0 * self._sample_spacing_m))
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
            closest_xy_m=np.column_stack([feet.closest_x_m, feet.closest_y_m]),
            tangent_xy=np.column_stack([feet.tangent_x, feet.tangent_y]),
        )

    def _foot(self, x: FloatArray, y: FloatArray, segment: IntArray) -> FloatArray:
        ex = self._segment_x[segment]
        ey = self._segment_y[segment]
        tx0 = self._tangent_x[segment]
        ty0 = self._tangent_y[segment]
        bx = self._tangent_x[segment + 1] - tx0
        by = self._tangent_y[segment + 1] - ty0
        wx = x - self._vertex_x[segment]
        wy = y - self._vertex_y[segment]
        a = -(ex * bx + ey * by)
        q = (ex * tx0 + ey * ty0) - (wx * bx + wy * by)
        c = wx * tx0 + wy * ty0
        denominator = q + np.sqrt(np.maximum(q * q - 4.0 * a * c, 0.0))
        # A non-positive q means the point lies beyond the bend's centre of curvature,
        # where the normals cross; the plain projection onto the segment is used there.
        usable = denominator > 1e-12 * self._segment_length_m[segment]
        if usable.all():
            foot: FloatArray = 2.0 * c / denominator
            return foot
        plain = (wx * ex + wy * ey) * self._inverse_length_sq[segment]
        return np.where(usable, 2.0 * c / np.where(usable, denominator, 1.0), plain)

    def _feet(self, x: FloatArray, y: FloatArray, segment: IntArray) -> _Feet:
        t = self._foot(x, y, segment)
        for row, outside in ((0, t < 0.0), (2, t > 1.0)):
            moved = np.flatnonzero(outside & (self._neighbour_segment[row, segment] != segment))
            if moved.size:
                neighbour = self._neighbour_segment[row, segment[moved]]
                segment[moved] = neighbour
                t[moved] = self._foot(x[moved], y[moved], neighbour)
        t = np.clip(t, 0.0, 1.0)
        cx = self._vertex_x[segment] + t * self._segment_x[segment]
        cy = self._vertex_y[segment] + t * self._segment_y[segment]
        s = self._sample_s_m[segment] + t * self._segment_length_m[segment]
        if self._closed:
            s -= self._length_m * (s >= self._length_m)
        tx, ty = self._tangent(segment, t)
        ox = x - cx
        oy = y - cy
        # Offset across the path: the signed distance, as the offset is perpendicular to the
        # tangent; beyond an open path's end, only the part across the path (the part along
        # it is not a lateral error).
        return _Feet(
            s_m=s,
            lateral_m=tx * oy - ty * ox,
            closest_x_m=cx,
            closest_y_m=cy,
            tangent_x=tx,
            tangent_y=ty,
            distance_m=np.sqrt(ox * ox + oy * oy),
        )


@dataclass
class _Feet:
    """The reference's projection results, as separate 1-D arrays."""

    s_m: FloatArray
    lateral_m: FloatArray
    closest_x_m: FloatArray
    closest_y_m: FloatArray
    tangent_x: FloatArray
    tangent_y: FloatArray
    distance_m: FloatArray

    def replace(self, index: IntArray, other: _Feet, other_index: IntArray) -> None:
        """Overwrite entries ``index`` with ``other``'s entries ``other_index``."""
        for name in (
            "s_m",
            "lateral_m",
            "closest_x_m",
            "closest_y_m",
            "tangent_x",
            "tangent_y",
            "distance_m",
        ):
            getattr(self, name)[index] = getattr(other, name)[other_index]


def _courses() -> list[CatmullRomPath]:
    return [
        CatmullRomPath(loop_points(), closed=True),
        CatmullRomPath(hill_points(), closed=False),
        CatmullRomPath(hairpin_points(), closed=False),
        CatmullRomPath(circle_points(16.0), closed=True, half_width_m=3.0),
        CatmullRomPath([[0.0, 0.0], [10.0, 0.0]], closed=False),
        # Very uneven spacing: capped bucket table (a segment far shorter than the rest).
        CatmullRomPath([[0.0, 0.0], [1e-6, 0.0], [5000.0, 0.0]], closed=False),
    ]


COURSES = _courses()
COURSE_IDS = ["loop", "hill", "hairpin", "circle", "straight", "uneven"]


def _assert_same_projection(got: PathProjection, want: Any) -> None:
    np.testing.assert_allclose(got.s_m, want.s_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.lateral_m, want.lateral_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.closest_xy_m, want.closest_xy_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.tangent_xy, want.tangent_xy, rtol=0, atol=1e-9)


def _scatter(path: CatmullRomPath, n: int, seed: int, spread_m: float) -> FloatArray:
    """Points around the course, up to ``spread_m`` from it, plus some far away."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, path.length_m, n)
    centre = path.point_at(s)[:, :2]
    points = centre + rng.normal(0.0, spread_m, (n, 2))
    points[: n // 10] = rng.uniform(-3 * path.length_m, 3 * path.length_m, (n // 10, 2))
    return points


@pytest.mark.parametrize("path", COURSES, ids=COURSE_IDS)
def test_arc_length_queries_match_the_numpy_implementation(path: CatmullRomPath) -> None:
    reference = _NumpyReference(path)
    rng = np.random.default_rng(3)
    s = np.concatenate(
        [
            rng.uniform(-2 * path.length_m, 3 * path.length_m, 2000),
            path.samples_s_m,  # exactly on every sample
            np.nextafter(path.samples_s_m, -np.inf),
            [0.0, -0.0, path.length_m, -1e-18, 1e-300, -1e-300],
        ]
    )
    for query in ("wrap_s", "point_at", "tangent_at"):
        got = getattr(path, query)(s)
        want = getattr(reference, query)(s)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=query)
    segment, fraction, shape = path._locate(s[:2000].reshape(4, -1))
    want_segment, want_fraction, want_shape = reference._locate(s[:2000].reshape(4, -1))
    assert shape == want_shape
    np.testing.assert_array_equal(segment, want_segment)
    np.testing.assert_allclose(fraction, want_fraction, rtol=0, atol=1e-12)


@pytest.mark.parametrize("path", COURSES[:2], ids=COURSE_IDS[:2])
def test_huge_and_non_finite_arc_lengths_take_the_same_fallback(path: CatmullRomPath) -> None:
    reference = _NumpyReference(path)
    huge = np.array([1e300, -1e300, 3.5, 1e17, -7.25])
    np.testing.assert_array_equal(path.wrap_s(huge), reference.wrap_s(huge))
    np.testing.assert_array_equal(path.point_at(huge), reference.point_at(huge))
    np.testing.assert_array_equal(path.tangent_at(huge), reference.tangent_at(huge))
    with_nan = np.array([1.0, np.nan])
    np.testing.assert_array_equal(path.wrap_s(with_nan), reference.wrap_s(with_nan))
    for query in ("point_at", "tangent_at", "curvature_at", "elevation_at"):
        with pytest.raises(ValueError, match="finite"):
            getattr(path, query)(with_nan)
    infinite = np.array([np.inf, -np.inf])
    if path.closed:
        with pytest.raises(ValueError, match="finite"):
            path.point_at(infinite)
    else:  # an open path clamps infinities onto its ends
        np.testing.assert_array_equal(path.point_at(infinite), reference.point_at(infinite))


def test_scalar_arc_lengths_keep_their_shape() -> None:
    path = COURSES[0]
    reference = _NumpyReference(path)
    for s in (12.5, np.float64(-3.0), np.array(400.0)):
        assert np.shape(path.wrap_s(s)) == np.shape(reference.wrap_s(s)) == ()
        assert float(path.wrap_s(s)) == float(reference.wrap_s(s))
        assert path.point_at(s).shape == (3,)
        np.testing.assert_array_equal(path.point_at(s), reference.point_at(s))
        np.testing.assert_array_equal(path.tangent_at(s), reference.tangent_at(s))


@pytest.mark.parametrize("path", COURSES, ids=COURSE_IDS)
def test_projection_without_hint_matches_the_numpy_implementation(path: CatmullRomPath) -> None:
    points = _scatter(path, 3000, seed=1, spread_m=2.0 * path.half_width_m)
    _assert_same_projection(path.project(points), _NumpyReference(path).project(points))


@pytest.mark.parametrize("path", COURSES, ids=COURSE_IDS)
def test_hinted_projection_matches_the_numpy_implementation(path: CatmullRomPath) -> None:
    reference = _NumpyReference(path)
    rng = np.random.default_rng(2)
    points = _scatter(path, 3000, seed=2, spread_m=path.half_width_m)
    exact = reference.project(points).s_m
    # Good hints, hints off by up to a window and more, a few missing ones.
    for error_m in (0.0, 0.3, 3.0, 2.0 * DEFAULT_HINT_WINDOW_M):
        hint = exact + rng.uniform(-error_m, error_m, exact.size)
        hint[::97] = np.nan
        for window_m in (DEFAULT_HINT_WINDOW_M, 0.5):
            got = path.project(points, hint_s_m=hint, hint_window_m=window_m)
            want = reference.project(points, hint_s_m=hint, hint_window_m=window_m)
            _assert_same_projection(got, want)


def test_projection_of_edge_cases_matches_the_numpy_implementation() -> None:
    path = COURSES[2]  # the hairpin: two branches 4 m apart
    reference = _NumpyReference(path)
    empty = np.zeros((0, 2))
    _assert_same_projection(
        path.project(empty, hint_s_m=np.zeros(0)), reference.project(empty, hint_s_m=np.zeros(0))
    )
    points = np.array([[15.0, 2.0], [33.0, 2.0], [-5.0, 0.0], [0.0, 4.0], [16.0, 1.9]])
    for hint in (None, np.full(5, np.nan), np.array([5.0, 36.0, 0.0, 1e9, -4.0])):
        _assert_same_projection(
            path.project(points, hint_s_m=hint), reference.project(points, hint_s_m=hint)
        )
    # Exactly on samples and control points.
    on_path = path.samples_xyz_m[:, :2]
    _assert_same_projection(path.project(on_path), reference.project(on_path))


@settings(max_examples=60, deadline=None)
@given(
    course=st.sampled_from(range(len(COURSES))),
    points=st.lists(
        st.tuples(
            st.floats(-400.0, 400.0, allow_nan=False, allow_subnormal=False),
            st.floats(-400.0, 400.0, allow_nan=False, allow_subnormal=False),
        ),
        min_size=1,
        max_size=30,
    ),
    hint=st.one_of(st.none(), st.just(math.nan), st.floats(-1e4, 1e4, allow_subnormal=False)),
)
def test_projection_matches_the_numpy_implementation_anywhere(
    course: int, points: list[tuple[float, float]], hint: float | None
) -> None:
    path = COURSES[course]
    xy = np.array(points, dtype=np.float64)
    hint_s = None if hint is None else np.full(xy.shape[0], hint)
    _assert_same_projection(
        path.project(xy, hint_s_m=hint_s), _NumpyReference(path).project(xy, hint_s_m=hint_s)
    )


def test_the_reference_is_not_the_compiled_code() -> None:
    # Guard against the reference silently calling back into the compiled methods.
    for name in ("wrap_s", "_locate", "point_at", "tangent_at", "project", "_feet"):
        assert "_kernels" not in getattr(_NumpyReference, name).__code__.co_names
        assert "_on_path" not in getattr(_NumpyReference, name).__code__.co_names
    assert math.isfinite(_NumpyReference(COURSES[0]).point_at(np.array([1.0]))[0, 0])


@pytest.mark.parametrize("path", [COURSES[0], COURSES[3]], ids=[COURSE_IDS[0], COURSE_IDS[3]])
def test_huge_hints_on_a_closed_path_take_the_exact_wrap(path: CatmullRomPath) -> None:
    # The compiled pass gives up on a hint its fast wrap cannot bring onto the path; every
    # hint is then wrapped exactly, as the numpy implementation does.
    reference = _NumpyReference(path)
    points = _scatter(path, 500, seed=5, spread_m=path.half_width_m)
    hint = reference.project(points).s_m + 3.0 * path.length_m
    hint[7] = 1e17
    hint[11] = -1e300
    hint[13] = np.nan
    _assert_same_projection(
        path.project(points, hint_s_m=hint), reference.project(points, hint_s_m=hint)
    )


def _split_or_skip() -> None:
    _split.set_threads(2, adaptive=False)
    if _split.split_threads() < 2:
        pytest.skip("no thread-safe numba threading layer (OpenMP or TBB) on this machine")


@pytest.mark.parametrize("path", COURSES[:3], ids=COURSE_IDS[:3])
def test_split_projection_passes_give_the_serial_bits(path: CatmullRomPath) -> None:
    try:
        _split_or_skip()
        n = 3001
        points = _scatter(path, n, seed=6, spread_m=path.half_width_m)
        hint = _NumpyReference(path).project(points).s_m + 0.3
        hint[::13] = np.nan  # no start: the projection's placeholders and infinite distance
        arc_tables = (
            path._wrap_mode,
            path._length_m,
            path._table,
            path._bucket_per_m,
            path._bucket_segment_i64,
            path._buckets_exact,
        )
        walk_tables = (
            path._max_walk_steps(DEFAULT_HINT_WINDOW_M),
            path._closed,
            path._length_m,
            path._table,
            path._before_segment,
            path._after_segment,
        )
        start = np.empty(n, dtype=np.int64)
        assert _path_kernels.hint_segments(0, n, hint, *arc_tables, start)
        assert (start[::13] == _path_kernels.NO_START).all()
        serial = _feet_outputs(n)
        farthest_m = _path_kernels.project(0, n, points, start, *walk_tables, *serial)
        assert farthest_m == np.inf
        hinted = np.flatnonzero(start != _path_kernels.NO_START)
        hinted_points, hinted_start = points[hinted], start[hinted]
        hinted_feet = _feet_outputs(hinted.size)
        hinted_farthest_m = _path_kernels.project(
            0, hinted.size, hinted_points, hinted_start, *walk_tables, *hinted_feet
        )
        assert 0.0 < hinted_farthest_m == hinted_feet[-1].max() < np.inf
        not_finite = points.copy()
        not_finite[n - 5, 0] = np.nan
        for chunks in (2, 3, 5):
            split_start = np.empty(n, dtype=np.int64)
            assert _path_kernels.hint_segments_split(chunks, n, hint, *arc_tables, split_start)
            np.testing.assert_array_equal(split_start, start)
            split = _feet_outputs(n)
            assert _path_kernels.project_split(chunks, n, points, start, *walk_tables, *split) == (
                farthest_m
            )
            for got, expected in zip(split, serial, strict=True):
                assert got.tobytes() == expected.tobytes()
            # Without the unhinted points the largest distance is finite, and the same.
            assert (
                _path_kernels.project_split(
                    chunks, hinted.size, hinted_points, hinted_start, *walk_tables, *hinted_feet
                )
                == hinted_farthest_m
            )
            # A point that is not finite: both give up.
            assert (
                _path_kernels.project_split(chunks, n, not_finite, start, *walk_tables, *split)
                == _path_kernels.PROJECTION_FALLBACK
            )
        assert (
            _path_kernels.project(0, n, not_finite, start, *walk_tables, *serial)
            == _path_kernels.PROJECTION_FALLBACK
        )
    finally:
        _split.set_threads(None)


def _feet_outputs(n: int) -> tuple[FloatArray, ...]:
    return (np.empty(n), np.empty(n), np.empty((n, 2)), np.empty((n, 2)), np.empty(n))
