"""How far behind what navigation asks a robot's realised velocity runs.

:func:`cross_correlation_lag` estimates the time shift that best lines up a realised signal
with the requested one: the shift maximising their (Pearson) cross-correlation, pooled over
robots, refined between samples by a parabola through the peak. A pure delay of τ gives a
peak at exactly τ; a first-order lag of time constant T on a request slow against T (its
frequencies ω with ωT ≪ 1) gives a peak near T.

:class:`VelocityTracking` is a loop observer that records, at a fixed sample rate, every
robot's requested heading and speed (the loop's :class:`DesiredVelocity`) and its realised
planar velocity, and for hoppers the apex of every hop (the top of each flight, once per
stance/flight cycle), so the lag can also be told in hops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import FloatArray, Health, PlantSpec
from herdsman.controller.robot_models import HOPPER
from herdsman.controller.runtime.loop import CycleRecord

__all__ = ["LagEstimate", "VelocityTracking", "cross_correlation_lag", "hop_period_s"]

_MIN_PAIRS: Final = 20
"""Fewest sample pairs a shift needs before its correlation counts."""

# A hop's apex counts only if the body rose at least this much since its last low point:
# the body's small bobbing in stance is not a hop (as in CharacterMetrics).
_MIN_HOP_RISE_M: Final = 0.02

_MOVING_FRACTION: Final = 0.3
"""Heading samples count only while both the requested and the realised speed exceed this
fraction of the nominal speed: the direction of a (nearly) standing robot means nothing."""


@dataclass(frozen=True)
class LagEstimate:
    """The shift that best lines up realised with requested.

    Attributes:
        lag_s: Time by which the realised signal follows the requested one, in s (negative:
            it leads); NaN when there was too little data or no variation to correlate.
        correlation: Pooled Pearson correlation at that shift (1: a perfect, shifted copy).
        pairs: Sample pairs the peak's correlation was computed over.
    """

    lag_s: float
    correlation: float
    pairs: int


def cross_correlation_lag(
    requested: npt.ArrayLike,
    realised: npt.ArrayLike,
    *,
    sample_period_s: float,
    max_lag_s: float,
    valid: npt.ArrayLike | None = None,
) -> LagEstimate:
    """The time shift maximising the cross-correlation of ``realised`` with ``requested``.

    For each shift k (in samples, -K … K), the Pearson correlation of ``requested[t]`` with
    ``realised[t + k]`` over every t where both samples are valid is computed per robot
    (column), with that robot's own means over those pairs; the robots' correlations are
    averaged, weighted by their pair counts. The best shift is refined by a parabola
    through it and its two neighbours.

    Args:
        requested: (T,) or (T, N) requested signal, one column per robot, at a fixed rate.
        realised: Realised signal of the same shape.
        sample_period_s: Time between samples, in s.
        max_lag_s: Largest shift tried either way, in s.
        valid: Boolean mask of the same shape (None: every sample); a pair counts only when
            both of its samples are valid.

    Returns:
        The estimate; ``lag_s`` NaN when no shift had enough pairs with variation.

    Raises:
        ValueError: shapes differ, or the period or the largest shift is not positive.
    """
    d = np.asarray(requested, dtype=np.float64)
    a = np.asarray(realised, dtype=np.float64)
    if d.ndim == 1:
        d, a = d[:, None], a[:, None]
    ok = np.ones(d.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if ok.ndim == 1:
        ok = ok[:, None]
    if d.shape != a.shape or d.shape != ok.shape or d.ndim != 2:
        raise ValueError(
            f"requested, realised and valid must have one shape (T,) or (T, N); got "
            f"{d.shape}, {a.shape} and {ok.shape}"
        )
    if not (sample_period_s > 0 and max_lag_s > 0):
        raise ValueError("sample_period_s and max_lag_s must be positive")
    ok = ok & np.isfinite(d) & np.isfinite(a)
    t = d.shape[0]
    k_max = min(math.floor(max_lag_s / sample_period_s), t - 1)
    shifts = np.arange(-k_max, k_max + 1)
    correlation = np.full(shifts.size, np.nan)
    pairs = np.zeros(shifts.size, dtype=np.int64)
    for index, k in enumerate(shifts):
        if k >= 0:
            x, y, m = d[: t - k], a[k:], ok[: t - k] & ok[k:]
        else:
            x, y, m = d[-k:], a[: t + k], ok[-k:] & ok[: t + k]
        correlation[index], pairs[index] = _pooled_correlation(x, y, m)
    if not np.isfinite(correlation).any():
        return LagEstimate(math.nan, math.nan, 0)
    best = int(np.nanargmax(correlation))
    offset = 0.0
    if 0 < best < shifts.size - 1:
        left, peak, right = correlation[best - 1 : best + 2]
        curvature = left - 2.0 * peak + right
        if np.isfinite(curvature) and curvature < 0:
            offset = float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))
    lag_s = (float(shifts[best]) + offset) * sample_period_s
    return LagEstimate(lag_s, float(correlation[best]), int(pairs[best]))


def _pooled_correlation(x: FloatArray, y: FloatArray, mask: np.ndarray) -> tuple[float, int]:
    """Pair-count-weighted mean of the per-column Pearson correlations of x and y."""
    n = mask.sum(axis=0)
    weights = np.where(n >= _MIN_PAIRS, n, 0).astype(np.float64)
    safe = np.maximum(n, 1)
    mean_x = np.where(mask, x, 0.0).sum(axis=0) / safe
    mean_y = np.where(mask, y, 0.0).sum(axis=0) / safe
    dx = np.where(mask, x - mean_x, 0.0)
    dy = np.where(mask, y - mean_y, 0.0)
    sxy = (dx * dy).sum(axis=0)
    sxx = (dx * dx).sum(axis=0)
    syy = (dy * dy).sum(axis=0)
    denominator = np.sqrt(sxx * syy)
    usable = (weights > 0) & (denominator > 1e-12)
    if not usable.any():
        return math.nan, 0
    r = sxy[usable] / denominator[usable]
    w = weights[usable]
    return float((r * w).sum() / w.sum()), int(n[usable].sum())


def hop_period_s(apex_times_s: list[list[float]]) -> float:
    """Median time between consecutive hop apexes of the same hopper, in s (NaN: none)."""
    intervals = [np.diff(np.asarray(times)) for times in apex_times_s if len(times) >= 2]
    if not intervals:
        return math.nan
    return float(np.median(np.concatenate(intervals)))


def _wrap(angle_rad: FloatArray) -> FloatArray:
    return np.asarray((angle_rad + math.pi) % (2.0 * math.pi) - math.pi, dtype=np.float64)


class VelocityTracking:
    """Loop observer of requested against realised velocity, and of hoppers' hops.

    Args:
        spec: The plant's spec.
        sample_every_cycles: Control cycles between two samples of the velocities (hop
            apexes are looked for at every cycle: a hop is too quick for the samples).
        nominal_speed_m_s: The team's nominal speed (heading samples count only while the
            robot and its request move faster than a fraction of it).
        control_period_s: Time between control cycles, in s.
    """

    def __init__(
        self,
        spec: PlantSpec,
        *,
        sample_every_cycles: int,
        nominal_speed_m_s: float,
        control_period_s: float,
    ) -> None:
        self._every = max(1, sample_every_cycles)
        self.sample_period_s = self._every * control_period_s
        self._nominal_speed_m_s = nominal_speed_m_s
        self._max_accel_m_s2 = np.asarray(spec.max_accel_m_s2, dtype=np.float64)
        self.time_s: list[float] = []
        self._desired_heading: list[FloatArray] = []
        self._desired_speed: list[FloatArray] = []
        self._velocity_xy: list[FloatArray] = []
        self._ok: list[np.ndarray] = []
        self.hoppers = spec.robots_with_model(HOPPER)
        h = self.hoppers.size
        self._previous_z_m = np.full(h, np.nan)
        self._rising = np.zeros(h, dtype=bool)
        self._low_z_m = np.full(h, np.inf)
        self.apex_times_s: list[list[float]] = [[] for _ in range(h)]

    def on_cycle(self, record: CycleRecord) -> None:
        """Look for hop apexes every cycle; sample the velocities every few cycles."""
        state = record.state
        if self.hoppers.size:
            self._track_hops(
                state.time_s, state.position_world_m[self.hoppers, 2], state.health[self.hoppers]
            )
        if record.index % self._every:
            return
        self.time_s.append(state.time_s)
        self._desired_heading.append(record.desired.heading_rad.copy())
        self._desired_speed.append(record.desired.speed_m_s.copy())
        self._velocity_xy.append(state.velocity_world_m_s[:, :2].copy())
        self._ok.append(state.health != Health.FAULT)

    def _track_hops(self, time_s: float, z_m: FloatArray, health: np.ndarray) -> None:
        previous = self._previous_z_m
        rising_now = z_m > previous
        apex = self._rising & ~rising_now & (previous - self._low_z_m >= _MIN_HOP_RISE_M)
        apex &= health != Health.FAULT
        for robot in np.flatnonzero(apex):
            self.apex_times_s[robot].append(time_s)
        self._low_z_m = np.where(apex, np.inf, np.minimum(self._low_z_m, z_m))
        self._rising = rising_now
        self._previous_z_m = z_m.copy()

    def _arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray]:
        return (
            np.asarray(self._desired_heading),
            np.asarray(self._desired_speed),
            np.asarray(self._velocity_xy),
            np.asarray(self._ok, dtype=bool),
        )

    def heading_lag(self, max_lag_s: float) -> LagEstimate:
        """Lag of the realised direction of travel behind the requested heading.

        Both headings are unwrapped along time; the realised one is kept within half a turn
        of the requested one, so a 2π jump of either never counts as a turn.
        """
        if len(self.time_s) < 2:
            return LagEstimate(math.nan, math.nan, 0)
        heading, speed, velocity, ok = self._arrays()
        requested = np.unwrap(heading, axis=0)
        actual = np.arctan2(velocity[..., 1], velocity[..., 0])
        realised = requested + _wrap(actual - requested)
        moving = _MOVING_FRACTION * self._nominal_speed_m_s
        valid = ok & (speed > moving) & (np.hypot(velocity[..., 0], velocity[..., 1]) > moving)
        return cross_correlation_lag(
            requested,
            realised,
            sample_period_s=self.sample_period_s,
            max_lag_s=max_lag_s,
            valid=valid,
        )

    def speed_lag(self, max_lag_s: float) -> LagEstimate:
        """Lag of the realised planar speed behind the requested speed."""
        if len(self.time_s) < 2:
            return LagEstimate(math.nan, math.nan, 0)
        _, speed, velocity, ok = self._arrays()
        realised = np.hypot(velocity[..., 0], velocity[..., 1])
        return cross_correlation_lag(
            speed, realised, sample_period_s=self.sample_period_s, max_lag_s=max_lag_s, valid=ok
        )

    def velocity_error(self) -> tuple[float, float]:
        """Mean |v_desired − v| over robots and samples, in m/s and in s.

        The second is the error over the robot's acceleration limit: the time full
        acceleration would take to remove it.
        """
        if not self.time_s:
            return math.nan, math.nan
        heading, speed, velocity, ok = self._arrays()
        wanted = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        error = np.hypot(*(wanted - velocity).transpose(2, 0, 1))
        if not ok.any():
            return math.nan, math.nan
        seconds = error / np.maximum(self._max_accel_m_s2, 1e-9)[None, :]
        return float(error[ok].mean()), float(seconds[ok].mean())

    def hop_period_s(self) -> float:
        """Median hop period of the hoppers, in s (NaN without hoppers or hops)."""
        return hop_period_s(self.apex_times_s)
