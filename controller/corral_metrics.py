"""The Border Collie scene's figures: robots penned in a corral, and the herders' tracks.

:class:`CorralMetrics` is a loop observer. Every navigation-rate sample it checks which
robots' centres are inside the corral (a polygon; even-odd rule) and records where each
herder is. Its summary goes into ``metrics.json``:

* ``corral_robots_inside``: robots inside the corral at the end of the run (faulted ones
  count where they are);
* ``corral_robots``: robots in the team, for comparison;
* ``corral_last_entry_s``: when the last of the robots inside at the end entered it (each
  robot's latest entry; 0 for one that started inside), or ``None`` with none inside;
* ``corral_all_inside_s``: the first time every robot was inside at once, or ``None``.

A team without a corral records only the herders' tracks (for the plot) and adds nothing
to the summary.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.obstacle_shapes import Character, Polygon, StaticObstacles
from herdsman.controller.runtime.loop import CycleRecord

__all__ = ["CorralMetrics"]


class CorralMetrics:
    """Loop observer of the robots in a corral and of the herders' tracks.

    Args:
        n_robots: N.
        corral: The region, or None.
        herders: Characters whose tracks are kept.
        cycles_per_sample: Control cycles between two samples.
    """

    def __init__(
        self,
        n_robots: int,
        *,
        corral: Polygon | None,
        herders: tuple[Character, ...] = (),
        cycles_per_sample: int,
    ) -> None:
        self.corral = corral
        """The region, or None."""
        self.herders = herders
        """The characters whose tracks are kept."""
        self._every = max(1, cycles_per_sample)
        self._n = n_robots
        self._geometry = StaticObstacles(polygons=[corral]) if corral is not None else None
        self._inside = np.zeros(n_robots, dtype=np.bool_)
        self._entered_s = np.full(n_robots, np.nan)
        self._all_inside_s = math.nan
        self._started = False
        self.herder_time_s: list[float] = []
        """Sample times of the herders' tracks, in s."""
        self.herder_xy_m: list[FloatArray] = []
        """(H, 2) the herders' positions at each sample."""

    @property
    def inside(self) -> np.ndarray:
        """(N,) which robots were inside at the latest sample (a copy)."""
        return self._inside.copy()

    def on_cycle(self, record: CycleRecord) -> None:
        """Sample every ``cycles_per_sample`` cycles."""
        if record.index % self._every:
            return
        state = record.state
        time_s = state.time_s
        if self.herders:
            self.herder_time_s.append(time_s)
            self.herder_xy_m.append(
                np.array([herder.position_at(time_s) for herder in self.herders], dtype=float)
            )
        if self._geometry is None:
            return
        xy = np.asarray(state.position_xy_m, dtype=np.float64)
        finite = np.isfinite(xy).all(axis=1)
        inside = np.zeros(self._n, dtype=np.bool_)
        if finite.any():
            surface = self._geometry.surface(xy[finite])
            inside[finite] = surface.signed_distance_m[:, 0] < 0.0
        # A robot whose reading is missing stays where it was last seen.
        inside = np.where(finite, inside, self._inside)
        entered = inside & ~self._inside
        if not self._started:
            entered = inside
            self._started = True
        self._entered_s = np.where(entered, time_s, self._entered_s)
        self._inside = inside
        if inside.all() and math.isnan(self._all_inside_s):
            self._all_inside_s = time_s

    def summary(self) -> dict[str, Any]:
        """The figures for ``metrics.json`` (empty without a corral)."""
        if self._geometry is None:
            return {}
        inside = self._inside
        last = float(self._entered_s[inside].max()) if inside.any() else None
        all_s = None if math.isnan(self._all_inside_s) else round(self._all_inside_s, 3)
        return {
            "corral_robots_inside": int(inside.sum()),
            "corral_robots": self._n,
            "corral_last_entry_s": None if last is None else round(last, 3),
            "corral_all_inside_s": all_s,
        }
