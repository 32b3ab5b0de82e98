"""Which robots run their articulated model: the nearest to the point of interest.

At every review, the robots within the radius of the point of interest are ranked by
distance, an articulated robot's distance counted ``hysteresis`` shorter (so it keeps its
model until it is that much beyond the radius, and is displaced only by a stand-in that
much nearer: robots near the boundary do not switch back and forth), and at most
``capacity`` of them, the nearest first (ties: the lower index), run articulated. A
faulted robot is never made articulated. One that faulted while articulated (a fall)
stays in the physics where it lies, keeping its place in the count, as long as it would
keep its model; then it leaves the physics for good.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray

__all__ = ["DetailChoice"]


@dataclass(frozen=True, kw_only=True)
class DetailChoice:
    """The rule that picks the articulated robots.

    Attributes:
        capacity: Most robots articulated at once (≥ 0).
        radius_m: Robots within this distance of the point of interest are candidates.
        hysteresis_m: Head start of a robot that is articulated already (m, ≥ 0).
    """

    capacity: int
    radius_m: float
    hysteresis_m: float

    def choose(
        self,
        *,
        x_m: FloatArray,
        y_m: FloatArray,
        point_xy_m: tuple[float, float],
        articulated: BoolArray,
        faulted: BoolArray,
    ) -> BoolArray:
        """(N,) True for the robots that run articulated from now on.

        Args:
            x_m: (N,) robot x positions.
            y_m: (N,) robot y positions.
            point_xy_m: The point of interest.
            articulated: (N,) which robots are articulated now.
            faulted: (N,) which robots are faulted.
        """
        distance = np.hypot(x_m - point_xy_m[0], y_m - point_xy_m[1])
        ranked = np.where(articulated, distance - self.hysteresis_m, distance)
        # Fallen robots stay in the physics while they are near.
        chosen = articulated & faulted & (ranked <= self.radius_m)
        room = self.capacity - int(np.count_nonzero(chosen))
        candidates = np.flatnonzero(~faulted & (ranked <= self.radius_m))
        if room > 0 and candidates.size:
            order = candidates[np.argsort(ranked[candidates], kind="stable")]
            chosen[order[:room]] = True
        return chosen
