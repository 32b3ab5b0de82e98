"""What a person watching the paper's characters wants to see: lean, pedalling, hopping.

:class:`CharacterMetrics` is a loop observer. For bicycles it records each rider's lean
(the frame's roll) and crank speed (the ``crank`` joint's velocity); for hoppers, the body
height above the start height and each hop's apex. The series go into the run's plot, the
summary into ``metrics.json``:

* ``bicycle_lean_max_deg``: the largest |roll| any bicycle reached;
* ``bicycle_crank_mean_rpm``: mean crank speed over the run (pedalling cadence);
* ``hopper_apex_mean_m`` / ``hopper_apex_std_m``: mean and spread of the hops' apex heights
  (the body's height above the ground at the top of each flight);
* ``hopper_hops``: hops counted over every hopper.

A team with neither model records nothing and adds nothing to the summary.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health, PlantSpec
from herdsman.controller.robot_models import BICYCLE, HOPPER
from herdsman.controller.runtime.loop import CycleRecord

__all__ = ["CharacterMetrics"]

_CRANK: Final = "crank"
_RAD_S_TO_RPM: Final = 60.0 / (2.0 * math.pi)
# A hop's apex counts only if the body rose at least this much above the lowest point
# before it: the body's small bobbing in stance is not a hop.
_MIN_HOP_RISE_M: Final = 0.02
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
        self._crank = crank[self.bicycles] if self.bicycles.size else np.zeros(0, dtype=np.intp)
        self.time_s: list[float] = []
        self.lean_deg: list[FloatArray] = []
        self.crank_rpm: list[FloatArray] = []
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
        if record.index % self._every:
            return
        self.time_s.append(state.time_s)
        if self.bicycles.size:
            lean = np.degrees(state.attitude_rpy_rad[self.bicycles, 0])
            rpm = state.joint_velocity[self._crank] * _RAD_S_TO_RPM
            ok = state.health[self.bicycles] != Health.FAULT
            self.lean_deg.append(lean)
            self.crank_rpm.append(rpm)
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
