"""What a person watching the paper's characters wants to see: lean, pedalling, hopping.

:class:`CharacterMetrics` is a loop observer. For bicycles it records each rider's lean
(the frame's roll), crank speed (the ``crank`` joint's velocity), position, speed and the
crank effort of the legs (below); for hoppers, the body height above the start height and
each hop's apex. The series go into the run's plot, the summary into ``metrics.json``:

* ``bicycle_lean_max_deg``: the largest |roll| any bicycle reached;
* ``bicycle_crank_mean_rpm``: mean crank speed over the run (pedalling cadence);
* ``hopper_apex_mean_m`` / ``hopper_apex_std_m``: mean and spread of the hops' apex heights
  (the body's height above the ground at the top of each flight);
* ``hopper_hops``: hops counted over every hopper.

A team with neither model records nothing and adds nothing to the summary.

Crank effort
------------

The legs drive the crank through their pushes on the pedals: their power is
``P = f_l ℓ̇_l + f_r ℓ̇_r`` (each leg's force, its joint effort, times its extension rate,
its joint velocity), and the mean crank torque they deliver over a stretch of riding is
``⟨P⟩ / ⟨ω_c⟩`` (ω_c the crank speed). The power swings through every crank turn, so both
means are taken over every control cycle between two samples (``leg_power_w``,
``crank_rate_rad_s``) and a plot averages them further before dividing (see
:func:`crank_torque_n_m`).
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health, PlantSpec
from herdsman.controller.robot_models import BICYCLE, HOPPER
from herdsman.controller.runtime.loop import CycleRecord

__all__ = ["CharacterMetrics", "crank_torque_n_m"]

_CRANK: Final = "crank"
_LEGS: Final = ("leg_left", "leg_right")
_RAD_S_TO_RPM: Final = 60.0 / (2.0 * math.pi)
# A hop's apex counts only if the body rose at least this much above the lowest point
# before it: the body's small bobbing in stance is not a hop.
_MIN_HOP_RISE_M: Final = 0.02
_MIN_CRANK_RATE_RAD_S: Final = 0.5
"""Below this mean crank speed the legs' crank torque is not computed (NaN)."""
TRACED_HOPPERS: Final = 3
"""Hoppers whose body height is kept at every control cycle for the plot."""


class CharacterMetrics:
    """Loop observer of bicycles' lean and cadence and hoppers' hop heights.

    Args:
        spec: The plant's spec.
        cycles_per_sample: Control cycles between two samples of the plotted series (apex
            detection looks at every cycle).
    """

    def __init__(self, spec: PlantSpec, *, cycles_per_sample: int) -> None:
        self._every = max(1, cycles_per_sample)
        self.bicycles = spec.robots_with_model(BICYCLE)
        self.hoppers = spec.robots_with_model(HOPPER)
        crank = spec.joint_indices(_CRANK)
        none = np.zeros(0, dtype=np.intp)
        self._crank = crank[self.bicycles] if self.bicycles.size else none
        self._legs = tuple(
            spec.joint_indices(leg)[self.bicycles] if self.bicycles.size else none for leg in _LEGS
        )
        self.time_s: list[float] = []
        self.lean_deg: list[FloatArray] = []
        self.crank_rpm: list[FloatArray] = []
        self.position_xy_m: list[FloatArray] = []
        """(B, 2) position of each bicycle at each sample."""
        self.speed_m_s: list[FloatArray] = []
        """(B,) speed of each bicycle at each sample."""
        self.leg_power_w: list[FloatArray] = []
        """(B,) mean power of each rider's legs on the pedals since the previous sample."""
        self.crank_rate_rad_s: list[FloatArray] = []
        """(B,) mean crank speed of each bicycle since the previous sample."""
        b = self.bicycles.size
        self._power_sum_w = np.zeros(b)
        self._crank_rate_sum_rad_s = np.zeros(b)
        self._cycles_summed = 0
        self.hop_height_m: list[FloatArray] = []
        self.traced_time_s: list[float] = []
        self.traced_height_m: list[FloatArray] = []
        """Body height of the first few hoppers at every cycle (hops are too quick for the
        sampled series)."""
        h = self.hoppers.size
        self.traced = self.hoppers[:TRACED_HOPPERS]
        self._previous_z_m = np.full(h, np.nan)
        self._rising = np.zeros(h, dtype=bool)
        self._low_z_m = np.full(h, np.inf)
        self.apexes_m: list[float] = []
        self._lean_max_deg = 0.0
        self._crank_sum_rpm = 0.0
        self._crank_samples = 0

    @property
    def active(self) -> bool:
        """Whether the team has bicycles or hoppers."""
        return bool(self.bicycles.size or self.hoppers.size)

    def on_cycle(self, record: CycleRecord) -> None:
        """Update apex detection every cycle, the plotted series every ``cycles_per_sample``."""
        if not self.active:
            return
        state = record.state
        if self.hoppers.size:
            self._track_hops(state.position_world_m[self.hoppers, 2], state.health[self.hoppers])
            self.traced_time_s.append(state.time_s)
            self.traced_height_m.append(state.position_world_m[self.traced, 2].copy())
        if self.bicycles.size:
            effort, rate = state.joint_effort, state.joint_velocity
            left, right = self._legs
            self._power_sum_w += effort[left] * rate[left] + effort[right] * rate[right]
            self._crank_rate_sum_rad_s += rate[self._crank]
            self._cycles_summed += 1
        if record.index % self._every:
            return
        self.time_s.append(state.time_s)
        if self.bicycles.size:
            lean = np.degrees(state.attitude_rpy_rad[self.bicycles, 0])
            rpm = state.joint_velocity[self._crank] * _RAD_S_TO_RPM
            ok = state.health[self.bicycles] != Health.FAULT
            self.lean_deg.append(lean)
            self.crank_rpm.append(rpm)
            self.position_xy_m.append(state.position_xy_m[self.bicycles].copy())
            self.speed_m_s.append(state.speed_m_s[self.bicycles])
            self.leg_power_w.append(self._power_sum_w / self._cycles_summed)
            self.crank_rate_rad_s.append(self._crank_rate_sum_rad_s / self._cycles_summed)
            self._power_sum_w = np.zeros(self.bicycles.size)
            self._crank_rate_sum_rad_s = np.zeros(self.bicycles.size)
            self._cycles_summed = 0
            if ok.any():
                self._lean_max_deg = max(self._lean_max_deg, float(np.abs(lean[ok]).max()))
                self._crank_sum_rpm += float(np.abs(rpm[ok]).mean())
                self._crank_samples += 1
        if self.hoppers.size:
            self.hop_height_m.append(state.position_world_m[self.hoppers, 2].copy())

    def _track_hops(self, z_m: FloatArray, health: np.ndarray) -> None:
        previous = self._previous_z_m
        rising_now = z_m > previous
        # An apex: the body was rising and now falls, high enough above its last low.
        apex = self._rising & ~rising_now & (previous - self._low_z_m >= _MIN_HOP_RISE_M)
        apex &= health != Health.FAULT
        for robot in np.flatnonzero(apex):
            self.apexes_m.append(float(previous[robot]))
        self._low_z_m = np.where(apex, np.inf, np.minimum(self._low_z_m, z_m))
        self._rising = rising_now
        self._previous_z_m = z_m.copy()

    def summary(self) -> dict[str, Any]:
        """The figures for ``metrics.json`` (empty for a team without characters)."""
        out: dict[str, Any] = {}
        if self.bicycles.size:
            out["bicycle_lean_max_deg"] = round(self._lean_max_deg, 2)
            mean_rpm = self._crank_sum_rpm / self._crank_samples if self._crank_samples else 0.0
            out["bicycle_crank_mean_rpm"] = round(mean_rpm, 1)
        if self.hoppers.size:
            apexes = np.asarray(self.apexes_m)
            out["hopper_hops"] = int(apexes.size)
            out["hopper_apex_mean_m"] = round(float(apexes.mean()), 4) if apexes.size else None
            out["hopper_apex_std_m"] = round(float(apexes.std()), 4) if apexes.size else None
        return out


def crank_torque_n_m(
    leg_power_w: FloatArray, crank_rate_rad_s: FloatArray, *, window: int
) -> FloatArray:
    """Mean crank torque the legs delivered: running ⟨P⟩ / ⟨ω_c⟩ over ``window`` samples.

    Args:
        leg_power_w: (T, B) the legs' mean power per sample (W).
        crank_rate_rad_s: (T, B) the mean crank speed per sample (rad/s).
        window: Samples in each running mean (centred; fewer at the ends).

    Returns:
        (T, B) torque (N·m); NaN where the crank barely turns (below 0.5 rad/s, about
        5 rpm), where the ratio means nothing.
    """
    power = np.asarray(leg_power_w, dtype=np.float64)
    rate = np.asarray(crank_rate_rad_s, dtype=np.float64)
    if power.size == 0:
        return np.zeros_like(power)
    # Never wider than the series: numpy's "same" convolution returns the longer length.
    width = max(1, min(int(window), power.shape[0]))
    kernel = np.ones(width)
    counts = np.convolve(np.ones(power.shape[0]), kernel, mode="same")[:, None]
    mean_power = np.apply_along_axis(np.convolve, 0, power, kernel, mode="same") / counts
    mean_rate = np.apply_along_axis(np.convolve, 0, rate, kernel, mode="same") / counts
    turning = mean_rate > _MIN_CRANK_RATE_RAD_S
    torque: FloatArray = np.where(turning, mean_power / np.where(turning, mean_rate, 1.0), np.nan)
    return torque
