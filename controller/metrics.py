"""Group metrics of a run, accumulated online by a loop observer.

Sampled at navigation updates (the cycles where the path projection is fresh), over the
robots that are OK at that moment:

* ``speed_error_mean_m_s`` — mean |v − v_desired|: how well the group does the speed
  navigation asks for (locomotion and plant tracking).
* ``nominal_speed_error_mean_m_s`` — mean |v − v_nominal|: how far the group is from the
  user's nominal speed (includes intended slow-downs in turns and at the end of a path).
* ``path_outside_fraction`` — fraction of robot-samples farther than the half width from
  the centre line.
* ``collisions`` — contact *events*: a pair of robots whose footprints start to overlap
  (a pair staying in contact counts once), checked every control cycle.
* ``obstacle_penetrations`` — the same for a robot and an obstacle (static, or a
  character): events where a robot's footprint starts to overlap an obstacle, checked
  every :data:`PENETRATION_CHECK_PERIOD_S` of plant time (at most every control cycle);
  0 when the team has no obstacles.

Per robot: distance travelled, progress along the path, mean speed, its own outside
fraction and speed error, collisions and obstacle penetrations it took part in, final health
and reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health, IntArray, PlantSpec
from herdsman.controller.navigation.obstacle_shapes import Obstacles
from herdsman.controller.navigation.path import PathProjection
from herdsman.controller.runtime.loop import CycleRecord

PENETRATION_CHECK_PERIOD_S: Final = 0.02
"""Plant time between two obstacle-penetration checks (50 Hz)."""


class ProjectionSource(Protocol):
    """Anything that exposes the navigation's latest path projection."""

    @property
    def last_projection(self) -> PathProjection | None:
        """Projection of every robot onto the path at the latest navigation update."""
        ...


@dataclass
class GroupTimeSeries:
    """Group figures over time, one entry per navigation update."""

    time_s: list[float] = field(default_factory=list)
    speed_mean_m_s: list[float] = field(default_factory=list)
    desired_speed_mean_m_s: list[float] = field(default_factory=list)
    speed_error_mean_m_s: list[float] = field(default_factory=list)
    outside_fraction: list[float] = field(default_factory=list)
    lateral_abs_mean_m: list[float] = field(default_factory=list)
    collisions_cumulative: list[int] = field(default_factory=list)
    robots_ok: list[int] = field(default_factory=list)


class GroupMetrics:
    """Loop observer that accumulates the run's metrics.

    Args:
        spec: The plant's spec.
        navigation: The navigation controller (source of path projections).
        nominal_speed_m_s: The user's nominal speed.
        path_length_m: Length of the course, to express progress in laps.
        half_width_m: Distance from the centre line to either edge.
        obstacles: The team's obstacles, for ``obstacle_penetrations`` (None: none).
    """

    def __init__(
        self,
        spec: PlantSpec,
        navigation: ProjectionSource,
        *,
        nominal_speed_m_s: float,
        path_length_m: float,
        half_width_m: float,
        obstacles: Obstacles | None = None,
    ) -> None:
        n = spec.n_robots
        self._spec = spec
        self._navigation = navigation
        self._nominal_speed_m_s = nominal_speed_m_s
        self._path_length_m = path_length_m
        self._half_width_m = half_width_m
        self.series = GroupTimeSeries()
        self.collisions = 0
        self._collisions_per_robot = np.zeros(n, dtype=np.int64)
        self._contact_keys: IntArray = np.zeros(0, dtype=np.intp)
        self._collision_points: list[FloatArray] = []
        self._obstacles = obstacles if obstacles is not None and obstacles.n_obstacles else None
        self.obstacle_penetrations = 0
        self._penetrations_per_robot = np.zeros(n, dtype=np.int64)
        self._penetration_keys: IntArray = np.zeros(0, dtype=np.intp)
        self._penetration_points: list[FloatArray] = []
        self._next_penetration_check_s = -math.inf
        self._distance_m = np.zeros(n)
        self._last_xy: FloatArray | None = None
        self._samples = np.zeros(n, dtype=np.int64)
        self._outside = np.zeros(n, dtype=np.int64)
        self._speed_sum = np.zeros(n)
        self._speed_error_sum = np.zeros(n)
        self._nominal_error_sum = np.zeros(n)
        self._progress_m = np.zeros(n)
        self._last_s: FloatArray | None = None
        self._health = np.zeros(n, dtype=np.int8)
        self._reasons: tuple[str, ...] = ("",) * n
        self._joint_robot = spec.joint_robot_index
        self._filtered_per_robot = np.zeros(n, dtype=np.int64)
        self.cycles = 0

    def on_cycle(self, record: CycleRecord) -> None:
        """Count contact events every cycle; sample the rest at navigation updates."""
        state = record.state
        self.cycles += 1
        requested, sent = record.requested, record.sent
        changed = (requested.mode != sent.mode) | ~np.equal(requested.value, sent.value)
        if changed.any():
            np.add.at(self._filtered_per_robot, self._joint_robot[changed], 1)
        self._count_contacts(state.contact_pairs, state.position_world_m)
        if self._obstacles is not None and state.time_s >= self._next_penetration_check_s:
            # Checked at PENETRATION_CHECK_PERIOD_S, not every control cycle: at 500 Hz
            # control the check was the run's dearest observer, and a robot moves at most a
            # few centimetres between two checks.
            self._next_penetration_check_s = state.time_s + PENETRATION_CHECK_PERIOD_S - 1e-9
            self._count_penetrations(self._obstacles, state.position_xy_m, state.time_s)
        self._health = state.health
        self._reasons = state.health_reason
        xy = state.position_xy_m
        if self._last_xy is not None:
            self._distance_m += np.hypot(*(xy - self._last_xy).T)
        self._last_xy = xy.copy()
        if not record.navigated:
            return
        projection = self._navigation.last_projection
        if projection is None:
            return
        ok = state.health == Health.OK
        speed = state.speed_m_s
        desired_speed = record.desired.speed_m_s
        outside = np.abs(projection.lateral_m) > self._half_width_m
        self._track_progress(projection.s_m)
        self._samples += ok
        self._outside += ok & outside
        self._speed_sum += np.where(ok, speed, 0.0)
        speed_error = np.abs(speed - desired_speed)
        self._speed_error_sum += np.where(ok, speed_error, 0.0)
        self._nominal_error_sum += np.where(ok, np.abs(speed - self._nominal_speed_m_s), 0.0)

        n_ok = int(np.count_nonzero(ok))
        series = self.series
        series.time_s.append(record.time_s)
        series.robots_ok.append(n_ok)
        series.collisions_cumulative.append(self.collisions)
        if n_ok:
            series.speed_mean_m_s.append(float(speed[ok].mean()))
            series.desired_speed_mean_m_s.append(float(desired_speed[ok].mean()))
            series.speed_error_mean_m_s.append(float(speed_error[ok].mean()))
            series.outside_fraction.append(float(outside[ok].mean()))
            series.lateral_abs_mean_m.append(float(np.abs(projection.lateral_m[ok]).mean()))
        else:
            for values in (
                series.speed_mean_m_s,
                series.desired_speed_mean_m_s,
                series.speed_error_mean_m_s,
                series.outside_fraction,
                series.lateral_abs_mean_m,
            ):
                values.append(float("nan"))

    def _track_progress(self, s_m: FloatArray) -> None:
        # Arc length wraps on a closed course: unwrap steps larger than half a lap.
        if self._last_s is not None:
            step = s_m - self._last_s
            half = self._path_length_m / 2.0
            step = np.where(step > half, step - self._path_length_m, step)
            step = np.where(step < -half, step + self._path_length_m, step)
            self._progress_m += step
        self._last_s = s_m.copy()

    def _count_contacts(self, pairs: IntArray, position_world_m: FloatArray) -> None:
        n = self._spec.n_robots
        keys = (
            np.sort(pairs[:, 0].astype(np.intp) * n + pairs[:, 1]) if len(pairs) else pairs[:0, 0]
        )
        new = np.setdiff1d(keys, self._contact_keys, assume_unique=True)
        if new.size:
            first, second = np.divmod(new, n)
            self.collisions += int(new.size)
            np.add.at(self._collisions_per_robot, first, 1)
            np.add.at(self._collisions_per_robot, second, 1)
            midpoint = (position_world_m[first, :2] + position_world_m[second, :2]) / 2.0
            self._collision_points.append(midpoint)
        self._contact_keys = keys.astype(np.intp)

    def _count_penetrations(self, obstacles: Obstacles, xy_m: FloatArray, time_s: float) -> None:
        pairs = obstacles.overlapping(xy_m, self._spec.radius_m, time_s)
        keys = pairs[:, 0] * obstacles.n_obstacles + pairs[:, 1]
        new = np.setdiff1d(keys, self._penetration_keys, assume_unique=True)
        if new.size:
            robot = new // obstacles.n_obstacles
            self.obstacle_penetrations += int(new.size)
            np.add.at(self._penetrations_per_robot, robot, 1)
            self._penetration_points.append(xy_m[robot].copy())
        self._penetration_keys = keys

    @property
    def penetration_points_xy_m(self) -> FloatArray:
        """(P, 2) where each obstacle penetration event started (the robot's position)."""
        if not self._penetration_points:
            return np.zeros((0, 2))
        return np.concatenate(self._penetration_points)

    @property
    def collision_points_xy_m(self) -> FloatArray:
        """(C, 2) where each contact event happened (midpoint of the two robots)."""
        if not self._collision_points:
            return np.zeros((0, 2))
        return np.concatenate(self._collision_points)

    def summary(self) -> dict[str, Any]:
        """Group and per-robot figures, ready for ``metrics.json``."""
        samples = np.maximum(self._samples, 1)
        robots = []
        for index, robot in enumerate(self._spec.robots):
            robots.append(
                {
                    "name": robot.name,
                    "group": robot.group,
                    "type": robot.robot_type,
                    "distance_m": round(float(self._distance_m[index]), 3),
                    "progress_m": round(float(self._progress_m[index]), 3),
                    "laps": round(float(self._progress_m[index] / self._path_length_m), 4),
                    "speed_mean_m_s": round(float(self._speed_sum[index] / samples[index]), 4),
                    "speed_error_mean_m_s": round(
                        float(self._speed_error_sum[index] / samples[index]), 4
                    ),
                    "path_outside_fraction": round(float(self._outside[index] / samples[index]), 4),
                    "collisions": int(self._collisions_per_robot[index]),
                    "obstacle_penetrations": int(self._penetrations_per_robot[index]),
                    "health": Health(int(self._health[index])).name.lower(),
                    "health_reason": self._reasons[index],
                }
            )
        summary = self.summary_of(np.arange(self._spec.n_robots))
        summary["collisions"] = self.collisions
        summary["obstacle_penetrations"] = self.obstacle_penetrations
        summary["robots"] = robots
        return summary

    def summary_of(self, robots: IntArray) -> dict[str, Any]:
        """The group figures of :meth:`summary` for some robots only (no per-robot list).

        For side-by-side copies of a scenario in one plant, each copy's own figures:
        contact events count when both robots are among ``robots`` (copies far apart never
        touch), obstacle penetrations when the robot is.

        Args:
            robots: Indices of the robots.
        """
        chosen = np.asarray(robots, dtype=np.intp)
        total = int(self._samples[chosen].sum())
        denominator = max(total, 1)
        return {
            "n_robots": int(chosen.size),
            "collisions": int(self._collisions_per_robot[chosen].sum()) // 2,
            "obstacle_penetrations": int(self._penetrations_per_robot[chosen].sum()),
            "path_outside_fraction": round(float(self._outside[chosen].sum() / denominator), 5),
            "speed_error_mean_m_s": round(
                float(self._speed_error_sum[chosen].sum() / denominator), 5
            ),
            "nominal_speed_m_s": self._nominal_speed_m_s,
            "nominal_speed_error_mean_m_s": round(
                float(self._nominal_error_sum[chosen].sum() / denominator), 5
            ),
            "speed_mean_m_s": round(float(self._speed_sum[chosen].sum() / denominator), 5),
            "distance_mean_m": round(float(self._distance_m[chosen].mean()), 3)
            if chosen.size
            else 0.0,
            "robots_faulted": int(np.count_nonzero(self._health[chosen] == Health.FAULT)),
            "commands_filtered": int(self._filtered_per_robot[chosen].sum()),
            "cycles": self.cycles,
        }
