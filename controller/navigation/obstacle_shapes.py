"""Obstacles: static circles and polygons, moving characters, and a team's set of them.

Geometry
--------
For a point p and an obstacle, :class:`SurfacePoint` holds the *signed distance* ``sd``
(negative inside), the closest point ``c`` of the obstacle's boundary and the outward unit
normal ``n``, so that ``p = c + sd · n``. A robot's *clearance* is ``sd − r`` with ``r`` its
footprint radius (:attr:`PlantSpec.radius_m <controller.hal.types.PlantSpec.radius_m>`):
negative clearance is penetration. Circles are exact; polygons (simple, either winding,
convex or not) take the nearest of their edges, and the even-odd crossing rule for the
sign. Degenerate places have a normal too: at a circle's centre a caller-given fallback
(the avoidance term uses the left of the path), on a polygon's boundary the outward normal
of the nearest edge. Nothing here returns NaN for finite input.

Static obstacles sit in a uniform grid of their bounding boxes grown by a reach (built once
per reach, cells about one grown box wide), so each point is tested exactly only against
the obstacles whose grown box holds it: O(N + pairs) whatever the number of obstacles.
Polygons are padded to the same number of edges and evaluated together. Characters
(:class:`MovingObstacle`) are few: one vectorised distance pass over the robots each. No
Python loop runs over robots.

:class:`~herdsman.controller.navigation.obstacles.ObstacleTerm` steers robots around them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM

LARGEST_EXTENT_M: Final = 1e9
"""Obstacle coordinates, radii and speeds are at most this large (the navigation controller
treats positions beyond it as missing readings), so no product of them overflows."""

# Most cells of an obstacle grid (its table holds this many rows).
_GRID_MAX_CELLS: Final = 1 << 18


# --- geometry --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfacePoint:
    """Where points are relative to an obstacle's surface.

    Attributes:
        signed_distance_m: (…,) distance to the boundary, negative inside.
        closest_xy_m: (…, 2) closest boundary point.
        normal_xy: (…, 2) outward unit normal: ``point = closest + signed_distance · normal``.
    """

    signed_distance_m: FloatArray
    closest_xy_m: FloatArray
    normal_xy: FloatArray


def _points(values: npt.ArrayLike, name: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {array.shape}")
    return array


def _unit_x(n: int) -> FloatArray:
    fallback = np.zeros((n, 2))
    fallback[:, 0] = 1.0
    return fallback


def circle_surface(
    points_xy_m: npt.ArrayLike,
    centre_xy_m: npt.ArrayLike,
    radius_m: npt.ArrayLike,
    *,
    fallback_normal_xy: npt.ArrayLike | None = None,
) -> SurfacePoint:
    """Signed distance, closest point and normal of points to circles.

    Args:
        points_xy_m: (N, 2) points.
        centre_xy_m: (2,) one centre, or (N, 2) one per point.
        radius_m: Scalar or (N,) radii (> 0).
        fallback_normal_xy: (N, 2) or (2,) unit normals for points exactly at a centre;
            default +x.

    Returns:
        (N,) results; ``signed_distance = |p − centre| − radius``.

    Example:
        >>> s = circle_surface([[3.0, 4.0]], [0.0, 0.0], 2.0)
        >>> float(s.signed_distance_m[0]), s.normal_xy[0].tolist()
        (3.0, [0.6, 0.8])
    """
    points = _points(points_xy_m, "points_xy_m")
    n = points.shape[0]
    centre = np.broadcast_to(np.asarray(centre_xy_m, dtype=np.float64), (n, 2))
    radius = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), (n,))
    offset = points - centre
    distance = np.hypot(offset[:, 0], offset[:, 1])
    apart = distance >= MIN_VECTOR_NORM
    if fallback_normal_xy is None:
        fallback = _unit_x(n)
    else:
        fallback = np.broadcast_to(np.asarray(fallback_normal_xy, dtype=np.float64), (n, 2))
    normal = np.where(apart[:, None], offset / np.where(apart, distance, 1.0)[:, None], fallback)
    return SurfacePoint(distance - radius, centre + radius[:, None] * normal, normal)


def _signed_area_m2(vertices: FloatArray) -> float:
    x, y = vertices[:, 0], vertices[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0


class Polygon:
    """A simple polygon obstacle (convex or not, vertices in either winding).

    The last vertex joins the first; do not repeat the first vertex at the end. That the
    polygon does not cross itself is the caller's promise (the team-file schema checks it);
    a crossing polygon still gives finite results, with the even-odd rule for inside.

    Args:
        vertices_xy_m: (V, 2) vertices, V ≥ 3, finite, consecutive vertices (and the last
            and the first) at least :data:`~herdsman.controller.navigation.desired.MIN_VECTOR_NORM`
            apart.
        name: Label for logs and plots.

    Raises:
        ValueError: fewer than 3 vertices, a vertex not finite or beyond
            :data:`LARGEST_EXTENT_M`, a repeated vertex, or no area.
    """

    def __init__(self, vertices_xy_m: npt.ArrayLike, *, name: str = "") -> None:
        vertices = np.array(vertices_xy_m, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
            raise ValueError(f"a polygon needs (V, 2) vertices with V ≥ 3, got {vertices.shape}")
        if not (np.abs(vertices) <= LARGEST_EXTENT_M).all():
            raise ValueError(f"polygon vertices must be finite and within ±{LARGEST_EXTENT_M:g} m")
        step = np.roll(vertices, -1, axis=0) - vertices
        if (np.hypot(step[:, 0], step[:, 1]) < MIN_VECTOR_NORM).any():
            raise ValueError(
                "consecutive polygon vertices (and the last and first) must differ, by at "
                f"least {MIN_VECTOR_NORM} m"
            )
        area = _signed_area_m2(vertices)
        if area == 0.0:
            raise ValueError("a polygon must enclose an area (its vertices lie on one line)")
        vertices.setflags(write=False)
        self.vertices_xy_m: FloatArray = vertices
        """(V, 2) vertices as given."""
        self.name = name
        """Label for logs and plots."""
        self.counter_clockwise: bool = area > 0.0
        """Whether the vertices as given wind counter-clockwise."""

    def __repr__(self) -> str:
        return f"Polygon({self.vertices_xy_m.tolist()!r}, name={self.name!r})"


@dataclass(frozen=True)
class Circle:
    """A circular obstacle.

    Attributes:
        centre_xy_m: Centre (x, y).
        radius_m: Radius (> 0).
        name: Label for logs and plots.

    Raises:
        ValueError: a centre not finite or beyond :data:`LARGEST_EXTENT_M`, or a radius
            not in (0, :data:`LARGEST_EXTENT_M`].
    """

    centre_xy_m: tuple[float, float]
    radius_m: float
    name: str = ""

    def __post_init__(self) -> None:
        if not all(abs(value) <= LARGEST_EXTENT_M for value in self.centre_xy_m):
            raise ValueError(
                f"circle centre must be finite and within ±{LARGEST_EXTENT_M:g} m, "
                f"got {self.centre_xy_m}"
            )
        if not 0.0 < self.radius_m <= LARGEST_EXTENT_M:
            raise ValueError(
                f"circle radius must be in (0, {LARGEST_EXTENT_M:g}] m, got {self.radius_m}"
            )


def polygon_surface(points_xy_m: npt.ArrayLike, polygon: Polygon) -> SurfacePoint:
    """Signed distance, closest point and outward normal of points to one polygon.

    Args:
        points_xy_m: (N, 2) points.
        polygon: The polygon.

    Returns:
        (N,) results; negative distances inside. (For many queries build one
        :class:`StaticObstacles` and use it instead: this builds one per call.)

    Example:
        >>> square = Polygon([[0, 0], [2, 0], [2, 2], [0, 2]])
        >>> s = polygon_surface([[1.0, 0.5], [3.0, 1.0]], square)
        >>> s.signed_distance_m.tolist(), s.normal_xy.tolist()
        ([-0.5, 1.0], [[0.0, -1.0], [1.0, 0.0]])
    """
    points = _points(points_xy_m, "points_xy_m")
    return StaticObstacles(polygons=[polygon]).surface(points).flat(0)


class StaticObstacles:
    """Circles and polygons that do not move, evaluated together.

    Obstacles are numbered circles first, then polygons, in the order given.

    Args:
        circles: Circle obstacles.
        polygons: Polygon obstacles.
    """

    def __init__(self, circles: Sequence[Circle] = (), polygons: Sequence[Polygon] = ()) -> None:
        self.circles: tuple[Circle, ...] = tuple(circles)
        """The circles, obstacles ``0 … C-1``."""
        self.polygons: tuple[Polygon, ...] = tuple(polygons)
        """The polygons, obstacles ``C …``."""
        n_circles = len(self.circles)
        self._n_circles = n_circles
        self._centre = np.array([c.centre_xy_m for c in self.circles], dtype=np.float64).reshape(
            -1, 2
        )
        self._radius = np.array([c.radius_m for c in self.circles], dtype=np.float64)
        n_edges = max((p.vertices_xy_m.shape[0] for p in self.polygons), default=1)
        n_polygons = len(self.polygons)
        start = np.zeros((n_polygons, n_edges, 2))
        end = np.zeros((n_polygons, n_edges, 2))
        valid = np.zeros((n_polygons, n_edges), dtype=np.bool_)
        for k, polygon in enumerate(self.polygons):
            # Counter-clockwise, so every edge's outward normal is on its right.
            vertices = polygon.vertices_xy_m
            if not polygon.counter_clockwise:
                vertices = vertices[::-1]
            v = vertices.shape[0]
            start[k, :v] = vertices
            end[k, :v] = np.roll(vertices, -1, axis=0)
            valid[k, :v] = True
            # Padding repeats the first edge: harmless for the nearest edge; the crossing
            # count ignores it.
            start[k, v:] = vertices[0]
            end[k, v:] = vertices[1]
        step = end - start
        length = np.hypot(step[..., 0], step[..., 1])
        length = np.where(length > 0.0, length, 1.0)
        self._edge_start = start
        self._edge_end = end
        self._edge_step = step
        self._edge_length2 = np.sum(step * step, axis=-1)
        self._edge_normal = np.stack([step[..., 1], -step[..., 0]], axis=-1) / length[..., None]
        self._edge_valid = valid
        lower = [np.subtract(c.centre_xy_m, c.radius_m) for c in self.circles]
        upper = [np.add(c.centre_xy_m, c.radius_m) for c in self.circles]
        lower += [p.vertices_xy_m.min(axis=0) for p in self.polygons]
        upper += [p.vertices_xy_m.max(axis=0) for p in self.polygons]
        self._lower = np.array(lower, dtype=np.float64).reshape(-1, 2)
        self._upper = np.array(upper, dtype=np.float64).reshape(-1, 2)
        self._grids: dict[float, _Grid] = {}

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles."""
        return self._n_circles + len(self.polygons)

    @property
    def names(self) -> tuple[str, ...]:
        """Each obstacle's label, in obstacle order."""
        return tuple(c.name for c in self.circles) + tuple(p.name for p in self.polygons)

    def surface(self, points_xy_m: npt.ArrayLike) -> DenseSurface:
        """Every point against every obstacle (for small cases and tests).

        Args:
            points_xy_m: (N, 2) points.

        Returns:
            Results of shape (N, O); ``.flat(k)`` gives obstacle k's (N,) results.
        """
        points = _points(points_xy_m, "points_xy_m")
        n, o = points.shape[0], self.n_obstacles
        result = self.surface_of(
            np.repeat(points, o, axis=0), np.tile(np.arange(o, dtype=np.intp), n)
        )
        return DenseSurface(
            result.signed_distance_m.reshape(n, o),
            result.closest_xy_m.reshape(n, o, 2),
            result.normal_xy.reshape(n, o, 2),
        )

    def surface_of(
        self,
        points_xy_m: FloatArray,
        obstacle_index: IntArray,
        *,
        fallback_normal_xy: FloatArray | None = None,
    ) -> SurfacePoint:
        """Point ``m`` against obstacle ``obstacle_index[m]``, for M pairs at once.

        Args:
            points_xy_m: (M, 2) points.
            obstacle_index: (M,) obstacle numbers.
            fallback_normal_xy: (M, 2) normals for points exactly at a circle's centre;
                default +x.

        Returns:
            (M,) results.

        Raises:
            ValueError: arrays of the wrong shape.
            IndexError: an obstacle number out of range.
        """
        points = _points(points_xy_m, "points_xy_m")
        index = np.asarray(obstacle_index, dtype=np.intp)
        m = points.shape[0]
        if index.shape != (m,):
            raise ValueError(f"obstacle_index must have shape ({m},), got {index.shape}")
        if m and (index.min() < 0 or index.max() >= self.n_obstacles):
            raise IndexError(f"obstacle numbers must be in [0, {self.n_obstacles})")
        distance = np.empty(m)
        closest = np.empty((m, 2))
        normal = np.empty((m, 2))
        on_circle = index < self._n_circles
        if on_circle.any():
            rows = np.flatnonzero(on_circle)
            fallback = None if fallback_normal_xy is None else fallback_normal_xy[rows]
            circle = circle_surface(
                points[rows],
                self._centre[index[rows]],
                self._radius[index[rows]],
                fallback_normal_xy=fallback,
            )
            distance[rows] = circle.signed_distance_m
            closest[rows] = circle.closest_xy_m
            normal[rows] = circle.normal_xy
        if not on_circle.all():
            rows = np.flatnonzero(~on_circle)
            polygon = self._polygon_pairs(points[rows], index[rows] - self._n_circles)
            distance[rows] = polygon.signed_distance_m
            closest[rows] = polygon.closest_xy_m
            normal[rows] = polygon.normal_xy
        return SurfacePoint(distance, closest, normal)

    def _polygon_pairs(self, points: FloatArray, polygon_index: IntArray) -> SurfacePoint:
        start = self._edge_start[polygon_index]  # (M, E, 2)
        step = self._edge_step[polygon_index]
        valid = self._edge_valid[polygon_index]
        relative = points[:, None, :] - start
        # Nearest point of each edge: the projection clamped to the segment.
        along = np.clip(
            np.sum(relative * step, axis=-1) / self._edge_length2[polygon_index], 0.0, 1.0
        )
        foot = start + along[..., None] * step
        offset = points[:, None, :] - foot
        distance2 = np.sum(offset * offset, axis=-1)
        nearest = np.argmin(distance2, axis=1)
        rows = np.arange(points.shape[0])
        closest = foot[rows, nearest]
        gap = offset[rows, nearest]
        distance = np.sqrt(distance2[rows, nearest])
        # Even-odd rule: count the edges a ray towards +x crosses.
        # The stored end points, not start + step: an edge's end must be bit for bit the
        # next edge's start, or a ray through a vertex could count it twice or not at all.
        end = self._edge_end[polygon_index]
        y = points[:, None, 1]
        y0 = start[..., 1]
        y1 = end[..., 1]
        straddles = (y0 > y) != (y1 > y)
        rise = np.where(straddles, y1 - y0, 1.0)
        x_cross = start[..., 0] + (y - y0) * (end[..., 0] - start[..., 0]) / rise
        crossings = np.count_nonzero(straddles & valid & (points[:, None, 0] < x_cross), axis=1)
        sign = np.where(crossings % 2 == 1, -1.0, 1.0)
        apart = distance >= MIN_VECTOR_NORM
        normal = np.where(
            apart[:, None],
            sign[:, None] * gap / np.where(apart, distance, 1.0)[:, None],
            self._edge_normal[polygon_index, nearest],
        )
        # + 0.0 turns the −0.0 of sign flips into 0.0.
        return SurfacePoint(sign * distance, closest, normal + 0.0)

    def candidate_pairs(self, points_xy_m: FloatArray, reach_m: float) -> tuple[IntArray, IntArray]:
        """Point–obstacle pairs that may lie within ``reach_m`` of each other.

        Every pair closer than ``reach_m`` is returned (and some farther ones): a point is
        paired with every obstacle whose bounding box, grown by ``reach_m``, holds the
        point (found through a grid of such boxes, built once per reach). Non-finite
        points have no pairs.

        Args:
            points_xy_m: (N, 2) points.
            reach_m: Distance of interest (finite, ≥ 0).

        Returns:
            ``(point_index, obstacle_index)``, two (M,) arrays.

        Raises:
            ValueError: ``reach_m`` negative or not finite.
        """
        if not (math.isfinite(reach_m) and reach_m >= 0.0):
            raise ValueError(f"reach_m must be finite and ≥ 0, got {reach_m}")
        points = _points(points_xy_m, "points_xy_m")
        if self.n_obstacles == 0 or points.shape[0] == 0:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty.copy()
        key = float(reach_m)
        grid = self._grids.get(key)
        if grid is None:
            grid = _Grid(self._lower - key, self._upper + key)
            self._grids[key] = grid
        return grid.candidates(points)


@dataclass(frozen=True)
class DenseSurface(SurfacePoint):
    """:class:`SurfacePoint` of shape (N, O): every point against every obstacle.

    Attributes are (N, O) and (N, O, 2) arrays.
    """

    def flat(self, obstacle: int) -> SurfacePoint:
        """Obstacle ``obstacle``'s (N,) results."""
        return SurfacePoint(
            self.signed_distance_m[:, obstacle],
            self.closest_xy_m[:, obstacle],
            self.normal_xy[:, obstacle],
        )


class _Grid:
    """Uniform grid over boxes: which boxes cover the cell of each point."""

    def __init__(self, lower: FloatArray, upper: FloatArray) -> None:
        n_boxes = lower.shape[0]
        self._lower = lower
        self._upper = upper
        self._origin = lower.min(axis=0)
        size = upper.max(axis=0) - self._origin
        # Cells about the size of a typical (grown) box: a point then meets few boxes
        # besides those it is really near. Far-apart obstacles would make that many
        # cells: then cells grow until there are at most _GRID_MAX_CELLS.
        typical = float(np.median(np.max(upper - lower, axis=1)))
        area = float(size[0]) * float(size[1])
        self._cell_m = max(typical, math.sqrt(area / _GRID_MAX_CELLS), MIN_VECTOR_NORM)
        while np.prod(np.ceil(size / self._cell_m)) > _GRID_MAX_CELLS:  # long thin extents
            self._cell_m *= 1.5
        self._shape = np.maximum(np.ceil(size / self._cell_m).astype(np.intp), 1)
        first = np.clip(np.floor((lower - self._origin) / self._cell_m), 0, self._shape - 1)
        last = np.clip(np.floor((upper - self._origin) / self._cell_m), 0, self._shape - 1)
        first, last = first.astype(np.intp), last.astype(np.intp)
        cells: list[IntArray] = []
        owners: list[IntArray] = []
        # Once per grid, over obstacles (not robots).
        for box in range(n_boxes):
            ix = np.arange(first[box, 0], last[box, 0] + 1)
            iy = np.arange(first[box, 1], last[box, 1] + 1)
            covered = (ix[:, None] * self._shape[1] + iy[None, :]).ravel()
            cells.append(covered)
            owners.append(np.full(covered.shape, box, dtype=np.intp))
        cell = np.concatenate(cells)
        owner = np.concatenate(owners)
        order = np.argsort(cell, kind="stable")
        cell, owner = cell[order], owner[order]
        n_cells = int(self._shape[0] * self._shape[1])
        count = np.bincount(cell, minlength=n_cells)
        rank = np.arange(cell.shape[0]) - (np.cumsum(count) - count)[cell]
        self._table = np.full((n_cells, int(count.max())), -1, dtype=np.intp)
        self._table[cell, rank] = owner

    def candidates(self, points: FloatArray) -> tuple[IntArray, IntArray]:
        with np.errstate(invalid="ignore", over="ignore"):
            scaled = (points - self._origin) / self._cell_m
            inside = np.all((scaled >= 0.0) & (scaled < self._shape), axis=1)
        rows = np.flatnonzero(inside)
        cell_ij = scaled[rows].astype(np.intp)
        boxes = self._table[cell_ij[:, 0] * self._shape[1] + cell_ij[:, 1]]
        hit_row, hit_column = np.nonzero(boxes >= 0)
        point, box = rows[hit_row], boxes[hit_row, hit_column]
        # A cell is coarser than a box's edge: keep the pairs whose point is in the box.
        within = np.all(
            (points[point] >= self._lower[box]) & (points[point] <= self._upper[box]), axis=1
        )
        return point[within], box[within]


# --- moving obstacles ----------------------------------------------------------------------


class Character(Protocol):
    """Anything a team avoids that moves: scripted, driven by an operator, or herding.

    What the avoidance term, the flee term and the metrics read of it: where it is and how
    fast it goes at a plant time, its footprint and top speed, and its name.

    Attributes:
        name: Label for logs, plots and the API.
        radius_m: Radius of its footprint (> 0).
        speed_m_s: Top speed (> 0): bounds how far it can come within a look-ahead.
    """

    name: str
    radius_m: float
    speed_m_s: float

    def position_at(self, time_s: float) -> FloatArray:
        """(2,) centre at plant time ``time_s``."""
        ...

    def velocity_at(self, time_s: float) -> FloatArray:
        """(2,) velocity at plant time ``time_s``."""
        ...


@runtime_checkable
class ReactiveCharacter(Protocol):
    """A character whose motion depends on the group's: told the group's state each update.

    The navigation controller's flee term
    (:class:`~herdsman.controller.navigation.flee.FleeTerm`) calls :meth:`observe` at every
    navigation update, before any term reads the character, so that between two updates
    its position stays a pure function of plant time.
    """

    def observe(
        self, position_xy_m: FloatArray, active: BoolArray, time_s: float, period_s: float
    ) -> None:
        """Choose the motion until the next update from the robots' positions.

        Args:
            position_xy_m: (N, 2) robot positions.
            active: (N,) robots that count (the others are ignored).
            time_s: Plant time of the update.
            period_s: Time until the next update.
        """
        ...


class MovingObstacle:
    """A circle driving along waypoints at a constant speed: a scripted character.

    Its position is a pure function of plant time: it starts at the first waypoint at time
    0 and drives straight from waypoint to waypoint; with ``loop`` it goes on from the last
    waypoint back to the first, round and round (a last waypoint equal to the first
    already closes the loop); without, it stops at the last one.

    Args:
        waypoints_xy_m: (W, 2) waypoints, W ≥ 2, consecutive ones distinct.
        radius_m: Radius of its footprint (> 0).
        speed_m_s: Speed along the track (> 0).
        loop: Whether to drive round the closed track forever.
        name: Label for logs and plots.

    Raises:
        ValueError: fewer than 2 waypoints, a repeated waypoint, one not finite or beyond
            :data:`LARGEST_EXTENT_M`, or a radius or speed not in
            (0, :data:`LARGEST_EXTENT_M`].

    Example:
        >>> walker = MovingObstacle([[0, 0], [4, 0], [4, 3]], radius_m=0.5, speed_m_s=1.0)
        >>> walker.position_at(5.0).tolist(), walker.velocity_at(5.0).tolist()
        ([4.0, 1.0], [0.0, 1.0])
    """

    def __init__(
        self,
        waypoints_xy_m: npt.ArrayLike,
        *,
        radius_m: float,
        speed_m_s: float,
        loop: bool = True,
        name: str = "",
    ) -> None:
        waypoints = np.array(waypoints_xy_m, dtype=np.float64)
        if waypoints.ndim != 2 or waypoints.shape[1] != 2 or waypoints.shape[0] < 2:
            raise ValueError(f"waypoints must be (W, 2) with W ≥ 2, got {waypoints.shape}")
        if not (np.abs(waypoints) <= LARGEST_EXTENT_M).all():
            raise ValueError(f"waypoints must be finite and within ±{LARGEST_EXTENT_M:g} m")
        for name_, value in (("radius_m", radius_m), ("speed_m_s", speed_m_s)):
            if not 0.0 < value <= LARGEST_EXTENT_M:
                raise ValueError(f"{name_} must be in (0, {LARGEST_EXTENT_M:g}], got {value}")
        closed = bool(np.array_equal(waypoints[-1], waypoints[0]))
        track = np.vstack([waypoints, waypoints[:1]]) if loop and not closed else waypoints
        step = np.diff(track, axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        if (length == 0.0).any():
            raise ValueError("consecutive waypoints must differ")
        track.setflags(write=False)
        self.track_xy_m: FloatArray = track
        """(K, 2) the polyline driven: the waypoints, closed back to the first with ``loop``."""
        self.radius_m = float(radius_m)
        """Footprint radius."""
        self.speed_m_s = float(speed_m_s)
        """Speed along the track."""
        self.loop = loop
        """Whether it drives round and round."""
        self.name = name
        """Label for logs and plots."""
        self._direction = step / length[:, None]
        self._start_m = np.concatenate([[0.0], np.cumsum(length)])
        self._length_m = float(self._start_m[-1])

    @property
    def track_length_m(self) -> float:
        """Length of the track (one lap with ``loop``)."""
        return self._length_m

    def _locate(self, time_s: float) -> tuple[int, float, bool]:
        travelled = self.speed_m_s * max(time_s, 0.0) if math.isfinite(time_s) else 0.0
        if self.loop:
            travelled = math.fmod(travelled, self._length_m)
        elif travelled >= self._length_m:
            return self._direction.shape[0] - 1, self._length_m, True
        segment = int(np.searchsorted(self._start_m, travelled, side="right")) - 1
        segment = min(max(segment, 0), self._direction.shape[0] - 1)
        return segment, travelled, False

    def position_at(self, time_s: float) -> FloatArray:
        """(2,) centre at plant time ``time_s`` (s); before 0 it waits at the start."""
        segment, travelled, _ = self._locate(time_s)
        into = travelled - self._start_m[segment]
        position: FloatArray = self.track_xy_m[segment] + into * self._direction[segment]
        return position

    def velocity_at(self, time_s: float) -> FloatArray:
        """(2,) velocity at plant time ``time_s`` (m/s); zero once stopped at the end."""
        segment, _, stopped = self._locate(time_s)
        if stopped or time_s < 0.0 or not math.isfinite(time_s):
            return np.zeros(2)
        velocity: FloatArray = self.speed_m_s * self._direction[segment]
        return velocity


class OperatedCharacter:
    """A character an operator drives live (the console's keyboard or mouse).

    It follows ``script`` (a :class:`MovingObstacle` or any other :class:`Character`, or
    stays at ``start_xy_m`` without one) until the operator first commands it; from then
    on it moves at the velocity last commanded, or towards the target last given at its
    top speed, stopping there. Motion is integrated on plant time from the moment of each
    command, so the loop's thread sees
    a pure function of time between two commands; a command from another thread replaces
    one immutable record at once.

    Args:
        start_xy_m: (2,) where it starts (ignored with a script: it starts on the script).
        radius_m: Radius of its footprint (> 0).
        speed_m_s: Top speed (> 0): commanded velocities are clamped to it.
        name: Label for logs, plots and the API.
        script: The scripted motion it follows until the operator takes over.

    Raises:
        ValueError: a radius or speed not in (0, :data:`LARGEST_EXTENT_M`], or a start
            that is not finite.
    """

    def __init__(
        self,
        start_xy_m: npt.ArrayLike = (0.0, 0.0),
        *,
        radius_m: float,
        speed_m_s: float,
        name: str = "",
        script: Character | None = None,
    ) -> None:
        for label, value in (("radius_m", radius_m), ("speed_m_s", speed_m_s)):
            if not 0.0 < value <= LARGEST_EXTENT_M:
                raise ValueError(f"{label} must be in (0, {LARGEST_EXTENT_M:g}], got {value}")
        start = np.array(start_xy_m, dtype=np.float64).reshape(2)
        if not np.isfinite(start).all():
            raise ValueError(f"start_xy_m must be finite, got {start.tolist()}")
        self.radius_m = float(radius_m)
        """Footprint radius."""
        self.speed_m_s = float(speed_m_s)
        """Top speed."""
        self.name = name
        """Label for logs, plots and the API."""
        self.script = script
        """The scripted motion followed until the operator takes over (or ``None``)."""
        # (from plant time, position then, velocity, target or None); None: not taken over.
        self._motion: tuple[float, FloatArray, FloatArray, FloatArray | None] | None = None
        self._start = start

    @property
    def operated(self) -> bool:
        """Whether the operator has taken over."""
        return self._motion is not None

    def observe(
        self, position_xy_m: FloatArray, active: BoolArray, time_s: float, period_s: float
    ) -> None:
        """Pass the group's state on to a script that reacts to it, until taken over.

        See :meth:`ReactiveCharacter.observe`.
        """
        if self._motion is None and isinstance(self.script, ReactiveCharacter):
            self.script.observe(position_xy_m, active, time_s, period_s)

    def command_velocity(self, velocity_xy_m_s: npt.ArrayLike, time_s: float) -> None:
        """Move at ``velocity_xy_m_s`` (clamped to the top speed) from plant time ``time_s``.

        Raises:
            ValueError: a velocity or time that is not finite.
        """
        velocity = np.array(velocity_xy_m_s, dtype=np.float64).reshape(2)
        if not (np.isfinite(velocity).all() and math.isfinite(time_s)):
            raise ValueError("a commanded velocity and its time must be finite")
        speed = float(np.hypot(*velocity))
        if speed > self.speed_m_s:
            velocity *= self.speed_m_s / speed
        self._motion = (time_s, self.position_at(time_s), velocity, None)

    def command_target(self, target_xy_m: npt.ArrayLike, time_s: float) -> None:
        """Head for ``target_xy_m`` at the top speed from plant time ``time_s``; stop there.

        Raises:
            ValueError: a target or time that is not finite or beyond the largest extent.
        """
        target = np.array(target_xy_m, dtype=np.float64).reshape(2)
        if not (np.abs(target) <= LARGEST_EXTENT_M).all() or not math.isfinite(time_s):
            raise ValueError(f"a target must be finite and within ±{LARGEST_EXTENT_M:g} m")
        here = self.position_at(time_s)
        offset = target - here
        distance = float(np.hypot(*offset))
        velocity = offset * (self.speed_m_s / distance) if distance > 0.0 else np.zeros(2)
        self._motion = (time_s, here, velocity, target)

    def position_at(self, time_s: float) -> FloatArray:
        """(2,) centre at plant time ``time_s``."""
        motion = self._motion
        if motion is None:
            if self.script is not None:
                return self.script.position_at(time_s)
            return self._start.copy()
        since_s, origin, velocity, target = motion
        elapsed = max(time_s - since_s, 0.0) if math.isfinite(time_s) else 0.0
        if target is not None:
            distance = float(np.hypot(*(target - origin)))
            if self.speed_m_s * elapsed >= distance:
                return target.copy()
        position: FloatArray = origin + velocity * elapsed
        return position

    def velocity_at(self, time_s: float) -> FloatArray:
        """(2,) velocity at plant time ``time_s``; zero once at its target."""
        motion = self._motion
        if motion is None:
            return self.script.velocity_at(time_s) if self.script is not None else np.zeros(2)
        since_s, origin, velocity, target = motion
        if target is not None:
            elapsed = max(time_s - since_s, 0.0) if math.isfinite(time_s) else 0.0
            if self.speed_m_s * elapsed >= float(np.hypot(*(target - origin))):
                return np.zeros(2)
        return velocity.copy()


# --- the set of a team's obstacles ------------------------------------------------------------


class Obstacles:
    """Everything a team avoids besides other robots: static obstacles and characters.

    Obstacles are numbered static ones first (circles, then polygons), then characters.

    Args:
        circles: Static circles.
        polygons: Static polygons.
        characters: Moving obstacles (scripted, driven by an operator, or herding).
        herder_names: Names of the characters robots flee from (herders), besides
            avoiding them like every character.

    Raises:
        ValueError: a herder name that is no character's.
    """

    def __init__(
        self,
        *,
        circles: Sequence[Circle] = (),
        polygons: Sequence[Polygon] = (),
        characters: Sequence[Character] = (),
        herder_names: Sequence[str] = (),
    ) -> None:
        self.static = StaticObstacles(circles, polygons)
        """The obstacles that do not move."""
        self.characters: tuple[Character, ...] = tuple(characters)
        """The moving obstacles: scripted characters and ones an operator drives."""
        known = {character.name for character in self.characters}
        unknown = [name for name in herder_names if name not in known]
        if unknown:
            raise ValueError(f"herders {unknown!r} are not characters ({sorted(known)!r})")
        self.herder_names: tuple[str, ...] = tuple(dict.fromkeys(herder_names))
        """Names of the characters robots flee from."""

    @property
    def herders(self) -> tuple[Character, ...]:
        """The characters robots flee from, in character order."""
        return tuple(c for c in self.characters if c.name in self.herder_names)

    def translated(self, offset_xy_m: npt.ArrayLike) -> Obstacles:
        """The same obstacles moved by ``offset_xy_m`` (a copy of a scene elsewhere).

        Raises:
            ValueError: the offset not two finite numbers, or an operated character
                (an operator drives one character, not copies of it).
        """
        offset = np.array(offset_xy_m, dtype=np.float64).reshape(-1)
        if offset.shape != (2,) or not np.isfinite(offset).all():
            raise ValueError(f"offset_xy_m must be two finite numbers, got {offset_xy_m!r}")
        dx, dy = float(offset[0]), float(offset[1])
        circles = [
            Circle((c.centre_xy_m[0] + dx, c.centre_xy_m[1] + dy), c.radius_m, c.name)
            for c in self.static.circles
        ]
        polygons = [Polygon(p.vertices_xy_m + offset, name=p.name) for p in self.static.polygons]
        characters: list[Character] = []
        for character in self.characters:
            if not isinstance(character, MovingObstacle):
                raise ValueError(
                    f"character {character.name!r} is operated or reacts to the group: "
                    "it cannot be copied"
                )
            characters.append(
                MovingObstacle(
                    character.track_xy_m + offset,
                    radius_m=character.radius_m,
                    speed_m_s=character.speed_m_s,
                    loop=character.loop,
                    name=character.name,
                )
            )
        return Obstacles(
            circles=circles,
            polygons=polygons,
            characters=characters,
            herder_names=self.herder_names,
        )

    @staticmethod
    def combined(parts: Sequence[Obstacles]) -> Obstacles:
        """All obstacles of ``parts`` as one set.

        Static ones of each part in order come first, then the characters of each part.
        """
        return Obstacles(
            circles=[c for part in parts for c in part.static.circles],
            polygons=[p for part in parts for p in part.static.polygons],
            characters=[c for part in parts for c in part.characters],
            herder_names=[name for part in parts for name in part.herder_names],
        )

    @property
    def n_obstacles(self) -> int:
        """Static obstacles plus characters."""
        return self.static.n_obstacles + len(self.characters)

    @property
    def names(self) -> tuple[str, ...]:
        """Each obstacle's label, in obstacle order."""
        return self.static.names + tuple(c.name for c in self.characters)

    def overlapping(
        self, points_xy_m: npt.ArrayLike, radius_m: npt.ArrayLike, time_s: float
    ) -> IntArray:
        """Footprints that overlap an obstacle at plant time ``time_s``.

        Args:
            points_xy_m: (N, 2) robot positions; non-finite ones overlap nothing.
            radius_m: (N,) or scalar footprint radii.
            time_s: Plant time (places the characters).

        Returns:
            (K, 2) rows ``[robot index, obstacle number]``, sorted.
        """
        points = _points(points_xy_m, "points_xy_m")
        n = points.shape[0]
        radius = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), (n,))
        found: list[IntArray] = []
        if self.static.n_obstacles and n:
            reach = float(radius.max())
            robot, obstacle = self.static.candidate_pairs(points, reach)
            if robot.size:
                surface = self.static.surface_of(points[robot], obstacle)
                hit = surface.signed_distance_m < radius[robot]
                found.append(np.column_stack([robot[hit], obstacle[hit]]))
        with np.errstate(invalid="ignore"):
            for k, character in enumerate(self.characters):
                offset = points - character.position_at(time_s)
                hit = np.hypot(offset[:, 0], offset[:, 1]) < radius + character.radius_m
                robot = np.flatnonzero(hit)
                number = np.full(robot.shape, self.static.n_obstacles + k, dtype=np.intp)
                found.append(np.column_stack([robot, number]))
        if not found:
            return np.zeros((0, 2), dtype=np.intp)
        pairs = np.concatenate(found).astype(np.intp)
        order = np.lexsort((pairs[:, 1], pairs[:, 0]))
        return np.asarray(pairs[order], dtype=np.intp)
