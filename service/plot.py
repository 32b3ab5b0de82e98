"""The run's PNG: the course with every trajectory, and the group's figures over time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no screen on these machines; select before pyplot is imported

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle as MplCircle
from matplotlib.patches import Polygon as MplPolygon

from herdsman.controller.character_metrics import CharacterMetrics, crank_torque_n_m
from herdsman.controller.corral_metrics import CorralMetrics
from herdsman.controller.formation_metrics import FormationSeries
from herdsman.controller.hal.types import FloatArray, Health, IntArray, PlantSpec
from herdsman.controller.metrics import GroupTimeSeries
from herdsman.controller.navigation.obstacle_shapes import (
    MovingObstacle,
    Obstacles,
    OperatedCharacter,
)
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.runtime.loop import CycleRecord
from herdsman.controller.runtime.status import CycleStatusLog
from herdsman.service.resources import PLOTTED_ROBOTS, TRACK_SAMPLES

MAX_PLOTTED_ROBOTS = PLOTTED_ROBOTS
MAX_TRACK_SAMPLES = TRACK_SAMPLES
"""Samples of each track kept; beyond them every other sample is dropped (bounded memory)."""
WIDE_COURSE_ASPECT = 3.0
"""A course this many times wider than tall is drawn across the top of the figure."""


class TrajectoryRecorder:
    """Loop observer keeping the ground-plane track of up to ``MAX_PLOTTED_ROBOTS`` robots.

    With more robots than that, every k-th robot is kept so the picture stays readable
    and memory stays bounded for very large groups. A run long enough to fill
    ``max_samples`` samples drops every other one and samples half as often from then on,
    so memory stays bounded however long the run.

    Args:
        spec: The plant's spec.
        cycles_per_sample: Control cycles between samples.
        max_samples: Most samples kept (see above).
    """

    def __init__(
        self, spec: PlantSpec, *, cycles_per_sample: int, max_samples: int = MAX_TRACK_SAMPLES
    ) -> None:
        if max_samples < 2:
            raise ValueError(f"max_samples must be at least 2; got {max_samples}")
        stride = max(1, -(-spec.n_robots // MAX_PLOTTED_ROBOTS))
        self.robot_indices = np.arange(0, spec.n_robots, stride)
        self._every = max(1, cycles_per_sample)
        self._max_samples = max_samples
        self._xy: list[FloatArray] = []
        self.final_health = np.zeros(spec.n_robots, dtype=np.int8)

    def on_cycle(self, record: CycleRecord) -> None:
        """Keep a sample every ``cycles_per_sample`` cycles."""
        self.final_health = record.state.health
        if record.index % self._every == 0:
            if len(self._xy) >= self._max_samples:
                # Kept samples are at multiples of the period; the even ones are multiples
                # of twice the period, the new one.
                del self._xy[1::2]
                self._every *= 2
                if record.index % self._every:
                    return
            self._xy.append(record.state.position_xy_m[self.robot_indices].copy())

    @property
    def xy_m(self) -> FloatArray:
        """(T, R, 2) recorded positions of the kept robots."""
        if not self._xy:
            return np.zeros((0, len(self.robot_indices), 2))
        return np.stack(self._xy)


def plot_run(
    path_png: Path,
    *,
    title: str,
    spec: PlantSpec,
    course: CatmullRomPath,
    trajectories: TrajectoryRecorder,
    series: GroupTimeSeries,
    formation: FormationSeries,
    spacing_m: float | None,
    status: CycleStatusLog,
    control_period_s: float,
    nominal_speed_m_s: float,
    collision_points_xy_m: FloatArray,
    obstacles: Obstacles | None = None,
    penetration_points_xy_m: FloatArray | None = None,
    characters: CharacterMetrics | None = None,
    herding: CorralMetrics | None = None,
) -> None:
    """Draw the run's figure and save it as a PNG.

    Left: the course (edges shaded, centre dashed) with each kept robot's track coloured
    by group, start as a dot, end as a triangle, faulted robots' ends as red crosses and
    contact events as red rings; static obstacles filled dark grey, each character's track
    dashed with its footprint at the start, and where robots entered an obstacle as orange
    crosses. Right, over time: speed against desired and nominal,
    the fraction of robots outside the edges with the mean lateral offset, cumulative
    contact events with robots OK, and the loop's compute time against its period. Also the
    mean distance to the nearest robot of the same group (against the spacing D, if the
    team herds) and the mean heading tracking error. With bicycles or hoppers in the team,
    one more row: each bicycle's lean angle and crank speed, each hopper's body height (the
    hops, over the start height). Bicycles on a course with elevation also get, under the
    map, the course's elevation profile against distance along it, with each rider's speed
    and crank torque over it. With ``herding``, the corral's outline and each herder's
    track on the map (:func:`draw_herding`).
    """
    figure = plt.figure(figsize=(16, 9), dpi=100)
    # A long, thin course (a corridor) gets the full width on top, the figures below in two
    # columns; any other course sits on the left of a column of figures.
    left, right = course.edges_xy(400)
    extent = np.ptp(np.concatenate([left, right]), axis=0)
    wide = extent[0] > WIDE_COURSE_ASPECT * max(extent[1], 1e-9)
    show_characters = characters is not None and characters.active and bool(characters.time_s)
    # Riders on a course with hills: their speed and crank effort against the profile.
    profile = (
        show_characters
        and characters is not None
        and characters.bicycles.size > 0
        and float(np.ptp(course.control_points_m[:, 2])) > 0.0
    )
    profile_cells: tuple[Any, Any] | None = None
    if wide:
        if profile:
            # One more row at the bottom: the riders' speed and crank effort over the profile.
            figure.set_size_inches(16, 11.5)
            grid = figure.add_gridspec(
                5, 2, height_ratios=(1.4, 1, 1, 1, 1.2), hspace=0.5, wspace=0.4
            )
            profile_cells = (grid[4, 0], grid[4, 1])
        else:
            grid = figure.add_gridspec(4, 2, height_ratios=(1.4, 1, 1, 1), hspace=0.5, wspace=0.4)
        ax_map = figure.add_subplot(grid[0, :])
        cells = [grid[1, 0], grid[1, 1], grid[2, 0], grid[2, 1], grid[3, 0], grid[3, 1]]
    else:
        rows = 6 if show_characters else 5
        figure.set_size_inches(16, 9 if rows == 5 else 10.5)
        # Room between the columns for the profile panels' right-hand axis labels.
        wspace = 0.3 if profile else 0.18
        grid = figure.add_gridspec(rows, 2, width_ratios=(1.6, 1.0), hspace=0.55, wspace=wspace)
        if profile:
            # The map over the riders' elevation profile: speed, then crank effort.
            figure.set_size_inches(16, 14)
            left_column = grid[:, 0].subgridspec(3, 1, height_ratios=(2.2, 1, 1), hspace=0.3)
            ax_map = figure.add_subplot(left_column[0])
            profile_cells = (left_column[1], left_column[2])
        else:
            ax_map = figure.add_subplot(grid[:, 0])
        cells = [grid[row, 1] for row in range(rows)]
    _draw_course(ax_map, course)
    if profile_cells is not None and characters is not None:
        _draw_profile(figure, profile_cells, spec, course, characters)
    if obstacles is not None:
        _draw_obstacles(ax_map, obstacles, penetration_points_xy_m)
    _draw_tracks(ax_map, spec, trajectories, collision_points_xy_m)
    if herding is not None:
        draw_herding(ax_map, herding)
    _zoom_to_tracks(ax_map, trajectories, course_extent_m=float(extent.max()))
    ax_map.set_title(title, fontsize=11, loc="left")

    time_s = np.asarray(series.time_s)
    ax_speed = figure.add_subplot(cells[0])
    ax_speed.plot(time_s, series.speed_mean_m_s, label="mean speed")
    ax_speed.plot(time_s, series.desired_speed_mean_m_s, label="mean desired", linestyle="--")
    ax_speed.axhline(nominal_speed_m_s, color="0.4", linewidth=0.8, label="nominal")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.legend(fontsize=7, loc="lower right")

    ax_spacing = figure.add_subplot(cells[1], sharex=ax_speed)
    formation_time_s = np.asarray(formation.time_s)
    ax_spacing.plot(formation_time_s, formation.nearest_neighbour_mean_m, color="tab:blue")
    if spacing_m is not None:
        ax_spacing.axhline(spacing_m, color="0.4", linewidth=0.8)
    ax_spacing.set_ylabel("nearest (m)", color="tab:blue")
    ax_heading = ax_spacing.twinx()
    ax_heading.plot(
        formation_time_s, np.degrees(formation.heading_error_mean_rad), color="tab:orange"
    )
    ax_heading.set_ylabel("heading err (°)", color="tab:orange")

    ax_path = figure.add_subplot(cells[2], sharex=ax_speed)
    ax_path.plot(time_s, np.asarray(series.outside_fraction) * 100.0, color="tab:red")
    ax_path.set_ylabel("outside edges (%)", color="tab:red")
    outside_max = np.nanmax(series.outside_fraction, initial=0.0) * 100.0
    ax_path.set_ylim(bottom=0.0, top=max(5.0, outside_max * 1.1))
    ax_lateral = ax_path.twinx()
    ax_lateral.plot(time_s, series.lateral_abs_mean_m, color="tab:purple")
    ax_lateral.set_ylabel("mean |lateral| (m)", color="tab:purple")

    ax_events = figure.add_subplot(cells[3], sharex=ax_speed)
    ax_events.step(time_s, series.collisions_cumulative, where="post", color="tab:red")
    ax_events.set_ylabel("contact events", color="tab:red")
    ax_ok = ax_events.twinx()
    ax_ok.step(time_s, series.robots_ok, where="post", color="tab:green")
    ax_ok.set_ylabel("robots OK", color="tab:green")
    ax_ok.set_ylim(bottom=0, top=max(spec.n_robots, 1) * 1.05)

    ax_loop = figure.add_subplot(cells[4], sharex=ax_speed)
    ax_loop.plot(status.time_s, status.compute_s * 1e3, linewidth=0.6, label="compute")
    ax_loop.axhline(control_period_s * 1e3, color="tab:red", linewidth=0.8, label="period")
    ax_loop.set_ylabel("cycle (ms)")
    if len(status):
        # A few slow cycles (a cold numba cache compiles at the first updates) must not
        # flatten the rest: clip the axis and say what was clipped.
        compute_ms = status.compute_s * 1e3
        top_ms = max(2.0 * control_period_s * 1e3, float(np.percentile(compute_ms, 99)) * 1.5)
        worst = int(np.argmax(compute_ms))
        if compute_ms[worst] > top_ms:
            ax_loop.set_ylim(0.0, top_ms)
            ax_loop.annotate(
                f"max {compute_ms[worst]:.0f} ms at t={status.time_s[worst]:.1f} s",
                xy=(0.01, 0.92),
                xycoords="axes fraction",
                fontsize=7,
                verticalalignment="top",
            )
    ax_loop.legend(fontsize=7, loc="upper right")
    if show_characters and characters is not None:
        ax_characters = figure.add_subplot(cells[5], sharex=ax_speed)
        _draw_characters(ax_characters, spec, characters)
        ax_characters.set_xlabel("time (s)")
    else:
        ax_loop.set_xlabel("time (s)")

    figure.savefig(path_png, bbox_inches="tight")
    plt.close(figure)


def _draw_characters(ax: Axes, spec: PlantSpec, characters: CharacterMetrics) -> None:
    """Lean (°) and crank speed (rpm) of each bicycle; body height of the hoppers."""
    time_s = np.asarray(characters.time_s)
    if characters.bicycles.size:
        lean = np.stack(characters.lean_deg)
        shown = shown_columns(characters.bicycles.size)
        if shown.size < characters.bicycles.size:
            # A large field: the band of every rider behind, a few riders traced.
            ax.fill_between(time_s, lean.min(axis=1), lean.max(axis=1), color="0.85", linewidth=0)
        for column in shown:
            robot = characters.bicycles[column]
            ax.plot(time_s, lean[:, column], linewidth=0.8, label=spec.robots[robot].name)
        ax.set_ylabel("lean (°)")
        ax.legend(fontsize=6, loc="upper left", ncol=3)
        ax_crank = ax.twinx()
        crank = np.stack(characters.crank_rpm)
        ax_crank.plot(time_s, np.abs(crank).mean(axis=1), color="0.3", linestyle="--")
        ax_crank.set_ylabel("crank (rpm)", color="0.3")
        if characters.hoppers.size:
            ax.set_title("bicycles (hoppers: see metrics.json)", fontsize=8, loc="right")
        return
    heights = np.stack(characters.hop_height_m)
    # The band of every hopper behind (sampled), a few hoppers traced at every cycle.
    ax.fill_between(time_s, heights.min(axis=1), heights.max(axis=1), color="0.85", linewidth=0)
    traced = np.stack(characters.traced_height_m)
    for column, robot in enumerate(characters.traced):
        ax.plot(
            characters.traced_time_s,
            traced[:, column],
            linewidth=0.7,
            label=spec.robots[robot].name,
        )
    ax.set_ylabel("body height (m)")
    ax.legend(fontsize=6, loc="upper left", ncol=3)


MOST_TRACED = 12
"""Most robots drawn one by one in a panel (and named in its legend); a larger group is
drawn as a band with this many of its robots, evenly spread over it, traced."""


def shown_columns(count: int) -> IntArray:
    """Which of ``count`` robots a panel traces: all, or :data:`MOST_TRACED` spread evenly."""
    if count <= MOST_TRACED:
        return np.arange(count, dtype=np.intp)
    return np.unique(np.linspace(0, count - 1, MOST_TRACED).round().astype(np.intp))


PROFILE_TORQUE_WINDOW_S = 3.0
"""The riders' crank torque in the profile is averaged over this long (a few crank turns)."""


def _draw_profile(
    figure: Figure,
    cells: tuple[Any, Any],
    spec: PlantSpec,
    course: CatmullRomPath,
    characters: CharacterMetrics,
) -> None:
    """Two panels against distance along the course, over the shaded elevation profile.

    The first shows each rider's speed, the second each rider's crank torque (the legs'
    mean power over the mean crank speed,
    :func:`~herdsman.controller.character_metrics.crank_torque_n_m`).
    """
    xy = np.stack(characters.position_xy_m)
    samples, riders = xy.shape[:2]
    distance_m = course.project(xy.reshape(-1, 2)).s_m.reshape(samples, riders)
    if course.closed:
        # A rider crossing the start line keeps counting up instead of jumping back.
        distance_m = np.unwrap(distance_m, period=course.length_m, axis=0)
    time_s = np.asarray(characters.time_s)
    period_s = float(np.median(np.diff(time_s))) if time_s.size > 1 else 1.0
    window = max(1, round(PROFILE_TORQUE_WINDOW_S / max(period_s, 1e-9)))
    torque = crank_torque_n_m(
        np.stack(characters.leg_power_w), np.stack(characters.crank_rate_rad_s), window=window
    )
    speed = np.stack(characters.speed_m_s)
    low, high = float(distance_m.min()), float(distance_m.max())
    margin = max(0.02 * (high - low), 5.0)
    along = np.linspace(low - margin, high + margin, 800)
    elevation = course.elevation_at(course.wrap_s(along) if course.closed else along)
    floor = float(elevation.min()) - max(1.0, 0.1 * float(np.ptp(elevation)))
    names = [spec.robots[robot].name for robot in characters.bicycles]
    colours = plt.get_cmap("tab10")
    first: Axes | None = None
    for cell, values, label in (
        (cells[0], speed, "speed (m/s)"),
        (cells[1], torque, f"crank torque (N·m, {PROFILE_TORQUE_WINDOW_S:.0f} s mean)"),
    ):
        ax = figure.add_subplot(cell, sharex=first)
        first = first or ax
        ax.fill_between(along, floor, elevation, color="0.86", linewidth=0, zorder=0)
        ax.plot(along, elevation, color="0.45", linewidth=1.0)
        ax.set_ylim(bottom=floor)
        ax.set_xlim(along[0], along[-1])
        ax.set_ylabel("elevation (m)", color="0.35")
        values_axis = ax.twinx()
        for shade, column in enumerate(shown_columns(len(names))):
            name = names[column]
            values_axis.plot(
                distance_m[:, column],
                values[:, column],
                color=colours(shade % 10),
                linewidth=0.9,
                label=name,
            )
        values_axis.set_ylabel(label)
        ax.set_xlabel("distance along the course (m)")
        if label.startswith("speed"):
            ax.set_title("riders over the course profile (shaded)", fontsize=9, loc="right")
            values_axis.legend(
                fontsize=7,
                loc="lower left",
                bbox_to_anchor=(0.0, 1.0),
                ncol=min(6, len(shown_columns(len(names)))),
                frameon=False,
            )
        else:
            # Below zero the legs brake the fixed gear (downhill).
            values_axis.axhline(0.0, color="0.3", linewidth=0.6, linestyle=":")


def _draw_course(ax: Axes, course: CatmullRomPath) -> None:
    left, right = course.edges_xy(2000)
    if course.closed:
        # Shade the outer ring, then blank the inner one; which edge is outer depends on
        # the direction of travel, so compare the enclosed areas.
        outer, inner = sorted((left, right), key=_enclosed_area_m2, reverse=True)
        ax.fill(outer[:, 0], outer[:, 1], color="0.88", zorder=0)
        ax.fill(inner[:, 0], inner[:, 1], color="white", zorder=0)
    else:
        outline = np.concatenate([left, right[::-1]])
        ax.fill(outline[:, 0], outline[:, 1], color="0.88", zorder=0)
    ax.plot(left[:, 0], left[:, 1], color="0.45", linewidth=0.8)
    ax.plot(right[:, 0], right[:, 1], color="0.45", linewidth=0.8)
    centre = course.point_at(np.linspace(0.0, course.length_m, 2000))
    ax.plot(centre[:, 0], centre[:, 1], color="0.3", linewidth=0.6, linestyle="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _enclosed_area_m2(polygon_xy_m: FloatArray) -> float:
    x, y = polygon_xy_m[:, 0], polygon_xy_m[:, 1]
    return abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))) / 2.0


def _draw_obstacles(
    ax: Axes, obstacles: Obstacles, penetration_points_xy_m: FloatArray | None
) -> None:
    # Above the course's shading (zorder 0), below the robots' tracks (zorder 2).
    label: str | None = "obstacle"
    for circle in obstacles.static.circles:
        ax.add_patch(
            MplCircle(circle.centre_xy_m, circle.radius_m, color="0.25", zorder=1, label=label)
        )
        label = None
    for polygon in obstacles.static.polygons:
        ax.add_patch(MplPolygon(polygon.vertices_xy_m, color="0.25", zorder=1, label=label))
        label = None
    label = "character track"
    for character in obstacles.characters:
        # An operated character draws the script it started on, if any.
        scripted = character.script if isinstance(character, OperatedCharacter) else character
        if not isinstance(scripted, MovingObstacle):
            continue  # no script (a pursuing herder's track is drawn by draw_herding)
        track = scripted.track_xy_m
        ax.plot(track[:, 0], track[:, 1], color="0.2", linestyle="--", linewidth=1.0, label=label)
        ax.add_patch(
            MplCircle(tuple(track[0]), character.radius_m, fill=False, color="0.2", zorder=1)
        )
        label = None
    if penetration_points_xy_m is not None and len(penetration_points_xy_m):
        ax.scatter(
            penetration_points_xy_m[:, 0],
            penetration_points_xy_m[:, 1],
            s=40,
            marker="x",
            color="tab:orange",
            linewidths=1.5,
            label="obstacle penetration",
            zorder=5,
        )


def draw_herding(ax: Axes, herding: CorralMetrics) -> None:
    """The corral's outline (green, dotted) and each herder's track (brown, start to end)."""
    corral = herding.corral
    if corral is not None:
        ax.add_patch(
            MplPolygon(
                corral.vertices_xy_m,
                fill=False,
                edgecolor="tab:green",
                linestyle=":",
                linewidth=1.5,
                zorder=3,
                label=corral.name,
            )
        )
    if not herding.herder_xy_m:
        ax.legend(fontsize=8, loc="upper right")
        return
    tracks = np.stack(herding.herder_xy_m)  # (T, H, 2)
    for column, herder in enumerate(herding.herders):
        track = tracks[:, column]
        ax.plot(
            track[:, 0],
            track[:, 1],
            color="saddlebrown",
            linewidth=1.8,
            zorder=4,
            label=f"herder '{herder.name}'",
        )
        ax.plot(*track[0], marker="o", color="saddlebrown", zorder=4)
        ax.plot(*track[-1], marker="s", color="saddlebrown", zorder=4)
    ax.legend(fontsize=8, loc="upper right")  # again, with the corral and the herders


ZOOM_BELOW_FRACTION = 0.1
"""Tracks spanning less than this fraction of the course are shown zoomed in."""


def _zoom_to_tracks(ax: Axes, trajectories: TrajectoryRecorder, *, course_extent_m: float) -> None:
    """On a long course a group covers a small part of, frame the tracks, not the course.

    (6 bicyclists over the first kilometre of a 13 km loop would otherwise be one dot.)
    """
    xy = trajectories.xy_m.reshape(-1, 2)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if not len(xy):
        return
    low, high = xy.min(axis=0), xy.max(axis=0)
    span = float(np.max(high - low))
    if span >= ZOOM_BELOW_FRACTION * course_extent_m:
        return
    margin = max(0.2 * span, 10.0)
    centre = (low + high) / 2.0
    half = span / 2.0 + margin
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.annotate(
        f"zoomed to the tracks (the course spans {course_extent_m:.0f} m)",
        xy=(0.01, 0.01),
        xycoords="axes fraction",
        fontsize=7,
        color="0.3",
    )


def _draw_tracks(
    ax: Axes,
    spec: PlantSpec,
    trajectories: TrajectoryRecorder,
    collision_points_xy_m: FloatArray,
) -> None:
    xy = trajectories.xy_m
    if xy.shape[0] == 0:
        return
    groups = sorted({robot.group for robot in spec.robots})
    colours = plt.get_cmap("tab10")
    colour_of = {group: colours(i % 10) for i, group in enumerate(groups)}
    labelled: set[str] = set()
    for column, index in enumerate(trajectories.robot_indices):
        robot = spec.robots[index]
        colour = colour_of[robot.group]
        label = None if robot.group in labelled else f"{robot.group} ({robot.robot_type})"
        labelled.add(robot.group)
        draw_track(
            ax,
            xy[:, column],
            colour=colour,
            label=label,
            faulted=bool(trajectories.final_health[index] == Health.FAULT),
        )
    draw_contact_points(ax, collision_points_xy_m)
    ax.legend(fontsize=8, loc="upper right")


def draw_track(
    ax: Axes,
    track_xy_m: FloatArray,
    *,
    colour: Any,
    label: str | None,
    faulted: bool,
    linewidth: float = 0.7,
) -> None:
    """One robot's (T, 2) track: a line, a dot at its start, a triangle at its end.

    The end is a red cross instead when the robot ended faulted.
    """
    ax.plot(
        track_xy_m[:, 0],
        track_xy_m[:, 1],
        color=colour,
        linewidth=linewidth,
        alpha=0.8,
        label=label,
    )
    ax.plot(*track_xy_m[0], marker="o", markersize=3, color=colour)
    if faulted:
        ax.plot(*track_xy_m[-1], marker="x", markersize=9, color="red", markeredgewidth=2)
    else:
        ax.plot(*track_xy_m[-1], marker="^", markersize=4, color=colour)


def draw_contact_points(ax: Axes, points_xy_m: FloatArray) -> None:
    """Red rings where two robots came into contact (nothing for no points)."""
    if not len(points_xy_m):
        return
    ax.scatter(
        points_xy_m[:, 0],
        points_xy_m[:, 1],
        s=40,
        facecolors="none",
        edgecolors="red",
        linewidths=1.0,
        label="contact event",
        zorder=5,
    )
