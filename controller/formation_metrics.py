"""How well a group holds its formation: spacing, heading tracking, oscillation, settling.

Sampled at navigation updates over the robots that are OK, as a loop observer:

* ``spacing_error_mean_m`` — mean |d_nn − D| where d_nn is each robot's distance to its
  nearest neighbour of the same group (robots alone in their group are skipped) and D the
  herding spacing. Without a spacing (herding off) the nearest-neighbour distance is still
  reported, the error is not.
* ``heading_error_mean_rad`` — mean |wrap(heading_desired − yaw)|: heading tracking.
* ``heading_oscillation_rad_s`` — RMS of the yaw rate's deviation from its own running mean
  over the last second: turning back and forth faster than about 1 Hz, which steady
  turning on a curved course does not produce.
* ``settle_time_s`` — first time from which, to the end of the run, the group's spacing
  error stays within ``SETTLE_SPACING_FRACTION`` · D (when there is a D) and its mean speed
  error within ``SETTLE_SPEED_FRACTION`` · nominal speed, both as running means over the
  last ``SETTLE_WINDOW_S``; ``None`` if it never settles. The running mean is what makes
  it a settling time: a hopping or weaving group's speed error crosses the band for a
  sample now and then, and the last such crossing (22.8 s or 43.2 s for the default team,
  from differences in the last bits of the run) decided the unsmoothed figure.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import BoolArray, FloatArray, Health, IntArray, PlantSpec
from herdsman.controller.navigation.neighbours import find_neighbours
from herdsman.controller.runtime.loop import CycleRecord

SETTLE_SPACING_FRACTION = 0.25
SETTLE_SPEED_FRACTION = 0.10
SETTLE_WINDOW_S = 1.0
OSCILLATION_WINDOW_S = 1.0
# Nearest neighbours farther than this many spacings apart are not "in formation".
_NEIGHBOUR_SEARCH_SPACINGS = 4.0
_DEFAULT_SEARCH_RADIUS_M = 20.0


@dataclass
class FormationSeries:
    """Formation figures over time, one entry per navigation update (NaN: no sample)."""

    time_s: list[float] = field(default_factory=list)
    nearest_neighbour_mean_m: list[float] = field(default_factory=list)
    spacing_error_mean_m: list[float] = field(default_factory=list)
    heading_error_mean_rad: list[float] = field(default_factory=list)
    speed_error_mean_m_s: list[float] = field(default_factory=list)


class FormationMetrics:
    """Loop observer accumulating the formation figures of a run.

    Args:
        spec: The plant's spec (groups come from each robot's ``group``).
        spacing_m: The herding spacing D, or ``None`` when herding is off.
        nominal_speed_m_s: The user's nominal speed (for the settling band).
        navigation_period_s: Time between navigation updates.
        partition: (N,) part of each robot, 0 … K−1: side-by-side copies of a scenario in
            one plant, whose figures :meth:`summary_of` gives part by part. None: one part,
            :meth:`summary` only.

    Raises:
        ValueError: ``partition`` not (N,) integers from 0.
    """

    def __init__(
        self,
        spec: PlantSpec,
        *,
        spacing_m: float | None,
        nominal_speed_m_s: float,
        navigation_period_s: float,
        partition: IntArray | None = None,
    ) -> None:
        self._spacing_m = spacing_m
        self._nominal_speed_m_s = nominal_speed_m_s
        names = sorted({robot.group for robot in spec.robots})
        code = {name: index for index, name in enumerate(names)}
        self._group: IntArray = np.array([code[r.group] for r in spec.robots], dtype=np.intp)
        self._radius_m = (
            _NEIGHBOUR_SEARCH_SPACINGS * spacing_m
            if spacing_m is not None
            else _DEFAULT_SEARCH_RADIUS_M
        )
        window = max(2, round(OSCILLATION_WINDOW_S / navigation_period_s))
        self._yaw_rates: deque[FloatArray] = deque(maxlen=window)
        self._settle_window = max(1, round(SETTLE_WINDOW_S / navigation_period_s))
        self._oscillation_square_sum = 0.0
        self._oscillation_samples = 0
        self.series = FormationSeries()
        self._partition: IntArray | None = None
        self._parts = 0
        if partition is not None:
            part = np.asarray(partition)
            if part.shape != (spec.n_robots,) or not np.issubdtype(part.dtype, np.integer):
                raise ValueError(f"partition must be ({spec.n_robots},) integers")
            if part.size and int(part.min()) < 0:
                raise ValueError("partition must number the parts from 0")
            self._partition = part.astype(np.intp)
            self._parts = int(part.max()) + 1 if part.size else 0
            self._part_series: dict[str, list[FloatArray]] = {
                "nearest": [],
                "spacing": [],
                "heading": [],
                "speed": [],
            }
            self._part_square_sum = np.zeros(self._parts)
            self._part_samples = np.zeros(self._parts, dtype=np.int64)

    def on_cycle(self, record: CycleRecord) -> None:
        """Sample at navigation updates."""
        if not record.navigated:
            return
        state = record.state
        ok = np.asarray(state.health == Health.OK, dtype=np.bool_)
        position = state.position_xy_m
        nearest = self._nearest_same_group_m(position, ok)
        has_neighbour = np.isfinite(nearest)
        heading_error = np.abs(wrap_angles(record.desired.heading_rad - state.yaw_rad))
        speed_error = np.abs(state.speed_m_s - record.desired.speed_m_s)
        yaw_rate = state.angular_velocity_world_rad_s[:, 2]
        self._track_oscillation(np.where(ok, yaw_rate, np.nan))

        series = self.series
        series.time_s.append(record.time_s)
        series.nearest_neighbour_mean_m.append(_mean(nearest[has_neighbour]))
        if self._spacing_m is not None:
            spacing_error = np.abs(nearest[has_neighbour] - self._spacing_m)
            series.spacing_error_mean_m.append(_mean(spacing_error))
        else:
            series.spacing_error_mean_m.append(math.nan)
        series.heading_error_mean_rad.append(_mean(heading_error[ok]))
        series.speed_error_mean_m_s.append(_mean(speed_error[ok]))
        if self._partition is not None:
            self._sample_parts(nearest, has_neighbour, heading_error, speed_error, ok)

    def _part_means(self, values: FloatArray, where: BoolArray) -> FloatArray:
        """(K,) mean of ``values`` over each part's robots in ``where`` (NaN: none)."""
        assert self._partition is not None
        part = self._partition[where]
        total = np.bincount(part, weights=values[where], minlength=self._parts)
        count = np.bincount(part, minlength=self._parts)
        means: FloatArray = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        return means

    def _sample_parts(
        self,
        nearest: FloatArray,
        has_neighbour: BoolArray,
        heading_error: FloatArray,
        speed_error: FloatArray,
        ok: BoolArray,
    ) -> None:
        series = self._part_series
        series["nearest"].append(self._part_means(nearest, has_neighbour))
        if self._spacing_m is not None:
            spacing_error = np.abs(np.where(has_neighbour, nearest, 0.0) - self._spacing_m)
            series["spacing"].append(self._part_means(spacing_error, has_neighbour))
        else:
            series["spacing"].append(np.full(self._parts, math.nan))
        series["heading"].append(self._part_means(heading_error, ok))
        series["speed"].append(self._part_means(speed_error, ok))

    def _nearest_same_group_m(self, position_xy_m: FloatArray, ok: BoolArray) -> FloatArray:
        """(N,) distance to the nearest OK robot of the same group (inf if none in reach)."""
        # A few candidates, so that a nearest robot of another group does not hide one's own.
        neighbourhood = find_neighbours(position_xy_m, k=4, view_radius_m=self._radius_m, active=ok)
        index = neighbourhood.index
        safe = np.where(index >= 0, index, 0)
        same = (index >= 0) & (self._group[safe] == self._group[:, None]) & ok[safe]
        distance = np.where(same, neighbourhood.distance_m, np.inf)
        return np.asarray(distance.min(axis=1), dtype=np.float64)

    def _track_oscillation(self, yaw_rate_rad_s: FloatArray) -> None:
        self._yaw_rates.append(yaw_rate_rad_s)
        if len(self._yaw_rates) < self._yaw_rates.maxlen:  # type: ignore[operator]
            return
        window = np.stack(self._yaw_rates)
        # Robots not OK are NaN; a robot counts only when every sample of its window is OK
        # (np.nanmean would warn on robots faulted for the whole window).
        complete = np.isfinite(window).all(axis=0)
        deviation = window[-1, complete] - window[:, complete].mean(axis=0)
        self._oscillation_square_sum += float(np.sum(deviation**2))
        self._oscillation_samples += int(deviation.size)
        if self._partition is not None:
            part = self._partition[complete]
            self._part_square_sum += np.bincount(part, weights=deviation**2, minlength=self._parts)
            self._part_samples += np.bincount(part, minlength=self._parts)

    def settle_time_s(self) -> float | None:
        """First time from which the group stays within the settling bands to the end."""
        series = self.series
        return self._settle_time_s(series.speed_error_mean_m_s, series.spacing_error_mean_m)

    def _settle_time_s(
        self, speed_error_m_s: list[float], spacing_error_m: list[float]
    ) -> float | None:
        times = self.series.time_s
        if not times:
            return None
        window = self._settle_window
        speed = _trailing_mean(speed_error_m_s, window)
        within = ~(speed > SETTLE_SPEED_FRACTION * self._nominal_speed_m_s)  # NaN passes
        if self._spacing_m is not None:
            spacing = _trailing_mean(spacing_error_m, window)
            within &= ~(spacing > SETTLE_SPACING_FRACTION * self._spacing_m)
        if not within[-1]:
            return None
        outside = np.flatnonzero(~within)
        first = 0 if outside.size == 0 else int(outside[-1]) + 1
        return float(times[first])

    def summary_of(self, part: int) -> dict[str, Any]:
        """The figures of :meth:`summary` for the robots of one part of ``partition``.

        Raises:
            ValueError: the metrics were built without a partition, or no such part.
        """
        if self._partition is None or not 0 <= part < self._parts:
            raise ValueError(f"no part {part}: the metrics have {self._parts} parts")
        column = {
            name: [float(values[part]) for values in samples]
            for name, samples in self._part_series.items()
        }
        samples = int(self._part_samples[part])
        oscillation = math.sqrt(float(self._part_square_sum[part]) / samples) if samples else 0.0
        settle = self._settle_time_s(column["speed"], column["spacing"])
        return {
            "spacing_target_m": self._spacing_m,
            "nearest_neighbour_mean_m": _rounded(_nanmean(column["nearest"])),
            "spacing_error_mean_m": _rounded(_nanmean(column["spacing"])),
            "heading_error_mean_rad": _rounded(_nanmean(column["heading"])),
            "heading_oscillation_rad_s": round(oscillation, 5),
            "settle_time_s": None if settle is None else round(settle, 3),
        }

    def summary(self) -> dict[str, Any]:
        """The formation figures for ``metrics.json`` (means over the whole run)."""
        series = self.series
        oscillation = (
            math.sqrt(self._oscillation_square_sum / self._oscillation_samples)
            if self._oscillation_samples
            else 0.0
        )
        settle = self.settle_time_s()
        return {
            "spacing_target_m": self._spacing_m,
            "nearest_neighbour_mean_m": _rounded(_nanmean(series.nearest_neighbour_mean_m)),
            "spacing_error_mean_m": _rounded(_nanmean(series.spacing_error_mean_m)),
            "heading_error_mean_rad": _rounded(_nanmean(series.heading_error_mean_rad)),
            "heading_oscillation_rad_s": round(oscillation, 5),
            "settle_time_s": None if settle is None else round(settle, 3),
        }


def _mean(values: FloatArray) -> float:
    return float(values.mean()) if values.size else math.nan


def _nanmean(values: list[float]) -> float:
    array = np.asarray(values, dtype=np.float64)
    finite = array[np.isfinite(array)]
    return float(finite.mean()) if finite.size else math.nan


def _rounded(value: float) -> float | None:
    """JSON has no NaN: a figure without samples is ``null``."""
    return None if not math.isfinite(value) else round(value, 5)


def _trailing_mean(values: list[float], window: int) -> FloatArray:
    """Mean of each sample and the ``window − 1`` before it, NaN samples left out.

    NaN where the window holds no sample (the samples before the first have none).
    """
    array = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(array)
    total = np.concatenate([[0.0], np.cumsum(np.where(finite, array, 0.0))])
    count = np.concatenate([[0], np.cumsum(finite)])
    end = np.arange(1, array.size + 1)
    start = np.maximum(end - window, 0)
    counted = count[end] - count[start]
    mean: FloatArray = np.where(
        counted > 0, (total[end] - total[start]) / np.maximum(counted, 1), np.nan
    )
    return mean
