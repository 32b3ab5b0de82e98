"""Mobility clamps: navigation never asks a robot for a velocity change it cannot make.

The paper tuned its herding gains automatically, then added "manual adjustments" so the
navigation controller never asks the locomotion controller for unreasonable velocities.
:func:`clamp_to_mobility` is the systematic version: every robot's desired velocity is
limited, per robot, by the :class:`~herdsman.controller.hal.types.MobilityLimits` of its type (the
per-robot arrays :attr:`PlantSpec.max_speed_m_s <controller.hal.types.PlantSpec.max_speed_m_s>`
and friends), over one navigation period.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.desired import DesiredVelocity


def _per_robot(values: npt.ArrayLike, n: int, name: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    try:
        return np.broadcast_to(array, (n,))
    except ValueError:
        raise ValueError(
            f"{name} must be a scalar or have shape ({n},), got {array.shape}"
        ) from None


def _limit(values: npt.ArrayLike, n: int, name: str) -> FloatArray:
    # A NaN or negative limit allows nothing (the conservative reading); +inf is no limit.
    limit = _per_robot(values, n, name)
    return np.where(limit > 0.0, limit, 0.0)


def clamp_to_mobility(
    desired: DesiredVelocity,
    *,
    current_heading_rad: npt.ArrayLike,
    current_speed_m_s: npt.ArrayLike,
    max_speed_m_s: npt.ArrayLike,
    max_accel_m_s2: npt.ArrayLike,
    max_turn_rate_rad_s: npt.ArrayLike,
    period_s: float,
) -> DesiredVelocity:
    """Limit desired velocities to what each robot can reach within one period.

    Per robot:

    * speed is brought within ``current ± max_accel · period``, then within
      ``[0, max_speed]``; where the two disagree (a robot already faster than its limit),
      the speed limit wins;
    * heading may change by at most ``max_turn_rate · period`` from the current heading,
      the short way round (angles are wrapped, so −179° to 179° is a 2° turn); the result
      is wrapped into [−π, π).

    Non-finite inputs never produce non-finite outputs: a non-finite desired speed counts
    as 0, a non-finite desired heading as the current heading, a non-finite current
    heading as "no turn limit" (the desired heading, or 0), a non-finite current speed as
    0, and a NaN or negative limit as 0 (+inf means unlimited).

    Args:
        desired: Requested velocities, N robots.
        current_heading_rad: (N,) or scalar current heading of each robot, in rad.
        current_speed_m_s: (N,) or scalar current speed, in m/s.
        max_speed_m_s: (N,) or scalar largest speed, in m/s.
        max_accel_m_s2: (N,) or scalar largest change of speed per second, in m/s².
        max_turn_rate_rad_s: (N,) or scalar largest yaw rate, in rad/s.
        period_s: Time until the next navigation update, in s.

    Returns:
        The clamped desired velocities; finite.

    Raises:
        ValueError: ``period_s`` not positive and finite, or an array of the wrong shape.

    Example:
        >>> out = clamp_to_mobility(
        ...     DesiredVelocity(np.array([np.pi / 2]), np.array([3.0])),
        ...     current_heading_rad=0.0, current_speed_m_s=1.0, max_speed_m_s=2.0,
        ...     max_accel_m_s2=5.0, max_turn_rate_rad_s=1.0, period_s=0.1,
        ... )
        >>> out.heading_rad.round(6).tolist(), out.speed_m_s.round(6).tolist()
        ([0.1], [1.5])
    """
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"period_s must be positive and finite, got {period_s}")
    n = desired.n_robots
    max_speed = _limit(max_speed_m_s, n, "max_speed_m_s")
    max_speed_change = _limit(max_accel_m_s2, n, "max_accel_m_s2") * period_s
    max_heading_change = _limit(max_turn_rate_rad_s, n, "max_turn_rate_rad_s") * period_s

    current_speed = _per_robot(current_speed_m_s, n, "current_speed_m_s")
    current_speed = np.where(np.isfinite(current_speed), current_speed, 0.0)
    speed = np.where(np.isfinite(desired.speed_m_s), desired.speed_m_s, 0.0)
    speed = np.minimum(
        np.maximum(speed, current_speed - max_speed_change), current_speed + max_speed_change
    )
    speed = np.minimum(np.maximum(speed, 0.0), max_speed)

    heading_finite = np.isfinite(desired.heading_rad)
    current_heading = _per_robot(current_heading_rad, n, "current_heading_rad")
    current_known = np.isfinite(current_heading)
    # Wrap before subtracting: the difference of two huge finite angles may overflow.
    reference = wrap_angles(np.where(current_known, current_heading, 0.0))
    wanted = np.where(
        heading_finite, wrap_angles(np.where(heading_finite, desired.heading_rad, 0.0)), reference
    )
    reference = np.where(current_known, reference, wanted)
    change = wrap_angles(wanted - reference)
    change = np.minimum(np.maximum(change, -max_heading_change), max_heading_change)
    heading = wrap_angles(reference + change)
    return DesiredVelocity(heading, speed)
