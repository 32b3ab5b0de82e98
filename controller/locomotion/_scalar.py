"""Pieces the compiled per-robot controllers share (hopper, bicycle).

The compiled-code options and the angle wrap are :mod:`herdsman.controller.compiled`'s.

* :func:`clip` — scalar ``np.clip``, with the same results (NaN included).
* :func:`pd_effort` — the joint controller of :mod:`herdsman.controller.joint` for one joint.
"""

from __future__ import annotations

import math

from herdsman.controller.compiled import compiled

__all__ = ["clip", "pd_effort"]


@compiled
def clip(value: float, low: float, high: float) -> float:
    """``np.clip`` of one value, NaN included (both comparisons fail and NaN comes back)."""
    if value < low:
        return low
    if value > high:
        return high
    return value


@compiled
def pd_effort(
    stiffness: float,
    damping: float,
    limit: float,
    target: float,
    position: float,
    velocity: float,
    target_velocity: float,
) -> float:
    """``pd_efforts`` (:mod:`herdsman.controller.joint`) for one joint; 0 if not finite."""
    ok = (
        math.isfinite(target)
        and math.isfinite(position)
        and math.isfinite(velocity)
        and math.isfinite(target_velocity)
    )
    effort = stiffness * (target - position) + damping * (target_velocity - velocity)
    if not (ok and math.isfinite(effort)):
        return 0.0
    return clip(effort, -limit, limit)
