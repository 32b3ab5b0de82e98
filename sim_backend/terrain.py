r"""The ground of a course with elevation: a height grid both simulated plants stand on.

A :class:`~herdsman.controller.hal.plant.Terrain` (a course's control points with elevation)
becomes a :class:`HeightGrid`: heights on a uniform grid over the course and its
surroundings. The MuJoCo plant makes it a height field (``hfield``) asset, one geom per
copy of the course (:func:`ground_mjcf`, :func:`load_heights`); the reduced-order plant
reads heights and slopes from it (:meth:`HeightGrid.height_at`,
:meth:`HeightGrid.slope_at`). A course whose points all have the same elevation is level:
no grid is built and the plants keep their plane (:func:`height_grid` returns None).

The surface
-----------

* **On and near the road** (within ``half_width + EXACT_BAND_M`` of the centre line) the
  height of a point is the elevation of the centre line at the point's nearest centre-line
  point, found with the course's own projection
  (:meth:`~herdsman.controller.navigation.path.CatmullRomPath.project`, hinted): the road is
  level across and follows the course's profile along it.
* **The surroundings** take the elevation of the nearest centre-line sample (a Euclidean
  distance transform over the grid, cheap for millions of nodes), which is discontinuous
  where two parts of the course are equally near (far from the road, between two legs of
  a loop). That field is smoothed (a Gaussian of ``SMOOTHING_M`` = 25 m), and the surface blends
  from the exact road (weight 0 up to ``SHOULDER_M`` beyond the edge) to the smoothed
  surroundings (weight 1 from ``EXACT_BAND_M`` beyond the edge) with a smoothstep, so it
  has no step anywhere.
* **Beyond the grid** (``MARGIN_M`` beyond the road's edges on every side) the MuJoCo plant
  has a level floor ``FLOOR_DEPTH_M`` below the lowest point of the field, and the
  reduced-order plant takes the height of the grid's nearest border node.

Resolution
----------

The cell is ``MAX_CELL_M`` = 2 m unless the grid would have more than ``MAX_NODES`` (4.2
million, 17 MB of MuJoCo's float32 heights) nodes; then it grows until it fits. For the
13 km Atlanta loop (5.2 × 3.0 km with margins) that is 2 m: about 3.9 million nodes.
Why 2 m is enough: MuJoCo triangulates the grid, so a smooth profile is represented by
facets. Road grades change slowly (the Atlanta profile's vertical curvature is below
about 1e-3 1/m), so a 2 m facet departs from the smooth profile by h²κ/8 ≈ 0.5 mm and its
slope from its neighbour's by hκ ≈ 0.002 rad, far below what a wheel of 0.3 m radius
feels; a constant grade is represented exactly. A 1 m grid would take four times the
memory and the build time for nothing a rider can feel. The road is level across, so the
sideways resolution needs nothing finer either.

Copies
------

Side-by-side copies of a scenario (tuning batches) each lie at their own offset: the MuJoCo
plant places one geom per copy on the one height-field asset, and a height query at a
point reads the copy whose rectangle is nearest the point.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import Terrain
from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation.path import CatmullRomPath

__all__ = [
    "EXACT_BAND_M",
    "FLOOR_DEPTH_M",
    "HFIELD_NAME",
    "MARGIN_M",
    "MAX_CELL_M",
    "MAX_NODES",
    "HeightGrid",
    "ground_mjcf",
    "height_grid",
    "load_heights",
    "start_heights_m",
]

MAX_CELL_M: Final = 2.0
"""Largest grid cell (m): see the module docstring's "Resolution"."""
MAX_NODES: Final = 1 << 22
"""Most grid nodes; a larger course gets larger cells."""
MARGIN_M: Final = 50.0
"""How far the grid reaches beyond the road's edges (m)."""
SHOULDER_M: Final = 2.0
"""Beyond the road's edge, the surface is the exact road profile this far (m)."""
EXACT_BAND_M: Final = 15.0
"""Beyond the road's edge, heights are exact projections this far (m); from there on the
surface is the smoothed surroundings."""
SMOOTHING_M: Final = 25.0
"""Standard deviation of the Gaussian that smooths the surroundings (m)."""
FLOOR_DEPTH_M: Final = 1.0
"""The MuJoCo plant's floor beyond the grid lies this far below the field's lowest point (m)."""
HFIELD_NAME: Final = "terrain"
"""Name of the height-field asset in the group's MJCF."""
_HFIELD_BASE_M: Final = 0.5
# MuJoCo's solid base under the field's lowest point (m): above the floor.


@dataclass(frozen=True, eq=False)
class HeightGrid:
    """Ground heights on a uniform grid, with the copies it is laid at.

    Node (i, j) is at ``x = origin_x + j·cell``, ``y = origin_y + i·cell`` (rows run along
    y, as MuJoCo's height-field rows do), before a copy's offset is added. Between nodes the
    height is bilinear.

    Attributes:
        origin_xy_m: (2,) position of node (0, 0), the grid's lowest x and y (m).
        cell_m: Grid spacing (m).
        heights_m: (rows, cols) heights (m).
        copies_offset_xy_m: (K, 2) offset of each copy of the grid (m).
    """

    origin_xy_m: FloatArray
    cell_m: float
    heights_m: FloatArray
    copies_offset_xy_m: FloatArray

    @property
    def n_rows(self) -> int:
        """Number of rows (nodes along y)."""
        return int(self.heights_m.shape[0])

    @property
    def n_cols(self) -> int:
        """Number of columns (nodes along x)."""
        return int(self.heights_m.shape[1])

    @property
    def size_xy_m(self) -> FloatArray:
        """(2,) extent of the grid along x and y (m)."""
        return np.array([(self.n_cols - 1) * self.cell_m, (self.n_rows - 1) * self.cell_m])

    @property
    def min_height_m(self) -> float:
        """Lowest height of the grid (m)."""
        return float(self.heights_m.min())

    @property
    def max_height_m(self) -> float:
        """Highest height of the grid (m)."""
        return float(self.heights_m.max())

    def with_copies(self, copies_offset_xy_m: FloatArray) -> HeightGrid:
        """The same heights laid at other offsets ((K, 2), m)."""
        return HeightGrid(
            self.origin_xy_m, self.cell_m, self.heights_m, np.asarray(copies_offset_xy_m)
        )

    def _local(self, x_m: FloatArray, y_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Points in the frame of the copy whose rectangle is nearest each point."""
        offsets = self.copies_offset_xy_m
        if len(offsets) == 1:
            return x_m - offsets[0, 0], y_m - offsets[0, 1]
        low = self.origin_xy_m
        high = low + self.size_xy_m
        local_x = x_m[None, :] - offsets[:, 0, None]
        local_y = y_m[None, :] - offsets[:, 1, None]
        gap_x = np.maximum(np.maximum(low[0] - local_x, local_x - high[0]), 0.0)
        gap_y = np.maximum(np.maximum(low[1] - local_y, local_y - high[1]), 0.0)
        copy = np.argmin(gap_x * gap_x + gap_y * gap_y, axis=0)
        columns = np.arange(x_m.size)
        return local_x[copy, columns], local_y[copy, columns]

    def _cells(
        self, x_m: FloatArray, y_m: FloatArray
    ) -> tuple[IntArray, IntArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Each point's cell (row, column), fractions in it, and whether it is inside."""
        local_x, local_y = self._local(x_m, y_m)
        fx = (local_x - self.origin_xy_m[0]) / self.cell_m
        fy = (local_y - self.origin_xy_m[1]) / self.cell_m
        inside_x = (fx >= 0.0) & (fx <= self.n_cols - 1)
        inside_y = (fy >= 0.0) & (fy <= self.n_rows - 1)
        fx = np.clip(fx, 0.0, self.n_cols - 1)
        fy = np.clip(fy, 0.0, self.n_rows - 1)
        column = np.minimum(fx.astype(np.intp), self.n_cols - 2)
        row = np.minimum(fy.astype(np.intp), self.n_rows - 2)
        return (
            row,
            column,
            fx - column,
            fy - row,
            inside_x.astype(np.float64),
            inside_y.astype(np.float64),
        )

    def height_at(self, x_m: FloatArray, y_m: FloatArray) -> FloatArray:
        """Ground height at points (bilinear between nodes; beyond the grid, its border).

        Args:
            x_m: (N,) x of each point (m).
            y_m: (N,) y of each point (m).

        Returns:
            (N,) heights (m).
        """
        row, column, t, u, _, _ = self._cells(np.asarray(x_m, float), np.asarray(y_m, float))
        h = self.heights_m
        low = h[row, column] + t * (h[row, column + 1] - h[row, column])
        high = h[row + 1, column] + t * (h[row + 1, column + 1] - h[row + 1, column])
        height: FloatArray = low + u * (high - low)
        return height

    def slope_at(self, x_m: FloatArray, y_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Gradient (∂h/∂x, ∂h/∂y) of the bilinear surface at points (0 beyond the grid).

        Args:
            x_m: (N,) x of each point (m).
            y_m: (N,) y of each point (m).

        Returns:
            ``(dh_dx, dh_dy)``, each (N,), dimensionless (rise over run).
        """
        row, column, t, u, inside_x, inside_y = self._cells(
            np.asarray(x_m, float), np.asarray(y_m, float)
        )
        h = self.heights_m
        h00, h01 = h[row, column], h[row, column + 1]
        h10, h11 = h[row + 1, column], h[row + 1, column + 1]
        per_cell = 1.0 / self.cell_m
        dh_dx = ((1.0 - u) * (h01 - h00) + u * (h11 - h10)) * per_cell * inside_x
        dh_dy = ((1.0 - t) * (h10 - h00) + t * (h11 - h01)) * per_cell * inside_y
        return dh_dx, dh_dy


def start_heights_m(grid: HeightGrid, xy_m: FloatArray, radius_m: FloatArray) -> FloatArray:
    """Where robots start: the highest ground under each robot's footprint.

    The ground is sampled at the footprint's centre and at eight points on its rim, so a
    robot placed level at that height does not start inside a slope (on a 7 % grade a
    robot of 1 m radius starts at most 7 cm above the ground downhill of it, and drops).

    Args:
        grid: The ground.
        xy_m: (N, 2) footprint centres (m).
        radius_m: (N,) footprint radii (m).

    Returns:
        (N,) heights (m).
    """
    angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    ring = np.concatenate([[[0.0, 0.0]], np.column_stack([np.cos(angles), np.sin(angles)])])
    points = xy_m[:, None, :] + radius_m[:, None, None] * ring[None, :, :]
    heights = grid.height_at(points[..., 0].ravel(), points[..., 1].ravel())
    top: FloatArray = heights.reshape(points.shape[:2]).max(axis=1)
    return top


def height_grid(terrain: Terrain | None) -> HeightGrid | None:
    """The grid of a terrain, or None for no terrain or a level one (the plants' plane).

    Grids are cached per course (the build takes a second or two for a 13 km course), so
    the many plants of a tuning run share one.

    Raises:
        SpecError: a course the path cannot be built from.
    """
    if terrain is None or terrain.level_height_m is not None:
        return None
    points = terrain.course_points_xyz_m
    grid = _course_grid(
        points.tobytes(), points.shape[0], terrain.closed, float(terrain.half_width_m)
    )
    return grid.with_copies(terrain.copies_offset_xy_m)


@functools.lru_cache(maxsize=4)
def _course_grid(
    points_bytes: bytes, n_points: int, closed: bool, half_width_m: float
) -> HeightGrid:
    """The grid of one course at the origin (see the module docstring)."""
    from scipy import ndimage

    points = np.frombuffer(points_bytes, dtype=np.float64).reshape(n_points, 3)
    try:
        path = CatmullRomPath(points, closed=closed, half_width_m=half_width_m)
    except ValueError as err:
        raise SpecError(f"terrain: {err}") from err
    samples = path.samples_xyz_m
    samples_s = path.samples_s_m
    reach_m = half_width_m + MARGIN_M
    low = samples[:, :2].min(axis=0) - reach_m
    extent = samples[:, :2].max(axis=0) + reach_m - low
    cell_m = max(MAX_CELL_M, math.sqrt(float(extent[0] * extent[1]) / MAX_NODES))
    while (math.ceil(extent[0] / cell_m) + 1) * (math.ceil(extent[1] / cell_m) + 1) > MAX_NODES:
        cell_m *= 1.01
    n_cols = math.ceil(extent[0] / cell_m) + 1
    n_rows = math.ceil(extent[1] / cell_m) + 1

    # The centre line rasterised: each node a sample falls nearest to holds that sample.
    seed = np.full((n_rows, n_cols), -1, dtype=np.int64)
    columns = np.rint((samples[:, 0] - low[0]) / cell_m).astype(np.intp)
    rows = np.rint((samples[:, 1] - low[1]) / cell_m).astype(np.intp)
    seed[rows, columns] = np.arange(samples.shape[0])
    distance_cells, nearest = ndimage.distance_transform_edt(
        seed < 0, return_distances=True, return_indices=True
    )
    nearest_sample = seed[nearest[0], nearest[1]]
    del nearest
    distance_m = distance_cells * cell_m
    heights = samples[nearest_sample, 2]

    # The road and its band: exact projections, hinted by the nearest sample.
    band_rows, band_columns = np.nonzero(distance_m <= half_width_m + EXACT_BAND_M + cell_m)
    band_xy = np.column_stack([low[0] + band_columns * cell_m, low[1] + band_rows * cell_m])
    hint_s = np.ascontiguousarray(samples_s[nearest_sample[band_rows, band_columns]])
    projection = path.project(band_xy, hint_s_m=hint_s)
    heights[band_rows, band_columns] = path.elevation_at(projection.s_m)

    smooth = ndimage.gaussian_filter(heights, sigma=SMOOTHING_M / cell_m, mode="nearest")
    ramp = np.clip((distance_m - half_width_m - SHOULDER_M) / (EXACT_BAND_M - SHOULDER_M), 0, 1)
    weight = ramp * ramp * (3.0 - 2.0 * ramp)
    heights += weight * (smooth - heights)
    heights.setflags(write=False)
    return HeightGrid(low, cell_m, heights, np.zeros((1, 2)))


def ground_mjcf(
    grid: HeightGrid | None, *, friction: str, contype: int, conaffinity: int
) -> tuple[str, str]:
    """The MJCF of the ground: the plane z = 0, or a height field over a level floor.

    Args:
        grid: The terrain's grid, or None for the plane.
        friction: The ground's ``friction`` attribute.
        contype: Its ``contype`` bits.
        conaffinity: Its ``conaffinity`` bits.

    Returns:
        ``(asset_xml, worldbody_xml)``: the height-field asset (empty for the plane) and the
        ground geoms (``ground``; with a field, one geom per copy, ``ground``, ``ground/1``,
        …, and the ``floor`` plane below them).
    """
    bits = f'friction="{friction}" contype="{contype}" conaffinity="{conaffinity}"'
    if grid is None:
        return "", f'<geom name="ground" type="plane" size="0 0 1" {bits}/>'
    half = 0.5 * grid.size_xy_m
    low_m = grid.min_height_m
    rise_m = max(grid.max_height_m - low_m, 1e-6)
    asset = (
        f'<hfield name="{HFIELD_NAME}" nrow="{grid.n_rows}" ncol="{grid.n_cols}" '
        f'size="{float(half[0])!r} {float(half[1])!r} {rise_m!r} {_HFIELD_BASE_M!r}"/>'
    )
    geoms = []
    for index, offset in enumerate(grid.copies_offset_xy_m):
        centre = grid.origin_xy_m + half + offset
        name = "ground" if index == 0 else f"ground/{index}"
        geoms.append(
            f'<geom name="{name}" type="hfield" hfield="{HFIELD_NAME}" '
            f'pos="{float(centre[0])!r} {float(centre[1])!r} {low_m!r}" {bits}/>'
        )
    floor_m = low_m - FLOOR_DEPTH_M
    geoms.append(f'<geom name="floor" type="plane" size="0 0 1" pos="0 0 {floor_m!r}" {bits}/>')
    return asset, "".join(geoms)


def load_heights(model: object, grid: HeightGrid) -> None:
    """Write the grid's heights into a compiled model's height field (MuJoCo's 0…1 scale).

    Args:
        model: The ``mujoco.MjModel`` compiled from :func:`ground_mjcf`'s asset.
        grid: The same grid.

    Raises:
        SpecError: the model has no height field of the grid's size.
    """
    import mujoco

    assert isinstance(model, mujoco.MjModel)
    index = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, HFIELD_NAME)
    if index < 0 or (int(model.hfield_nrow[index]), int(model.hfield_ncol[index])) != (
        grid.n_rows,
        grid.n_cols,
    ):
        raise SpecError(f"the model has no {grid.n_rows}×{grid.n_cols} height field")
    start = int(model.hfield_adr[index])
    rise_m = float(model.hfield_size[index, 2])
    scaled = (grid.heights_m - grid.min_height_m) / rise_m
    model.hfield_data[start : start + scaled.size] = scaled.ravel()
