"""Compiled passes of the navigation controller (``navigation.controller``).

The reading checks and projection hints before the terms run (:func:`usable_readings`,
:func:`advance_hints`), and after them the vote combination and the mobility clamp
(:func:`accumulate_vote`, :func:`wanted_headings`, :func:`steer_and_clamp`), the compiled
form of :mod:`~herdsman.controller.navigation.limits`.
"""

from __future__ import annotations

import math
from typing import Any, Final

from numba import prange

from herdsman.controller.compiled import (
    LARGEST_SQUARE,
    SMALLEST_SQUARE,
    compiled,
    vector_length,
    wrap_angle,
)
from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation._path_kernels import bring_onto_path
from herdsman.controller.navigation._split_kernels import chunk_rows
from herdsman.controller.navigation._trig import atan2_rows, sin_cos_rows
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM


@compiled
def usable_readings(
    position: FloatArray,
    velocity: FloatArray,
    yaw_rad: FloatArray,
    active: BoolArray,
    position_limit_m: float,
    speed_limit_m_s: float,
    out_usable: BoolArray,
    out_enabled: BoolArray,
) -> bool:
    """Which readings navigation can use, and which robots it navigates.

    A reading is usable when both position components are within ``position_limit_m`` of
    the origin, both velocity components within ``speed_limit_m_s`` and the yaw finite
    (a NaN fails every comparison): ``NavigationController.update``'s numpy test.

    Args:
        position: (N, 2) positions, in metres.
        velocity: (N, 2) velocities, in m/s.
        yaw_rad: (N,) yaws, in rad.
        active: (N,) robots to navigate (may be ``out_usable`` itself: every robot).
        position_limit_m: Largest plausible coordinate, in metres.
        speed_limit_m_s: Largest plausible velocity component, in m/s.
        out_usable: (N,) receives whether each reading is usable.
        out_enabled: (N,) receives ``active & usable``.

    Returns:
        Whether every reading is usable.
    """
    every = True
    for a in range(yaw_rad.size):
        usable = (
            abs(position[a, 0]) <= position_limit_m
            and abs(position[a, 1]) <= position_limit_m
            and abs(velocity[a, 0]) <= speed_limit_m_s
            and abs(velocity[a, 1]) <= speed_limit_m_s
            and math.isfinite(yaw_rad[a])
        )
        out_usable[a] = usable
        out_enabled[a] = active[a] and usable
        every &= usable
    return every


@compiled
def advance_hints(
    s: FloatArray,
    along_track_speed_m_s: FloatArray,
    period_s: float,
    limit_m: float,
    usable: BoolArray,
    wrap: int,
    length_m: float,
    hint: FloatArray,
    out_hint: FloatArray,
) -> bool:
    """Next projection hints: ``s`` advanced by the along-track speed times the period.

    Per robot, ``NavigationController.update``'s numpy steps: the advance clipped to
    ``± limit_m``, the sum wrapped (closed) or clamped (open) onto the path, kept where
    the reading is usable (else the old hint).

    Returns:
        False (outputs unusable) if a sum was too large for the fast wrap (or not
        finite): the caller then takes the numpy steps, which wrap exactly.
    """
    for a in range(s.size):
        advance = min(max(along_track_speed_m_s[a] * period_s, -limit_m), limit_m)
        wrapped, ok = bring_onto_path(s[a] + advance, wrap, length_m)
        if not ok:
            return False
        out_hint[a] = wrapped if usable[a] else hint[a]
    return True


# Squared lengths that decide ``hypot(x, y) ≥ MIN_VECTOR_NORM`` without the hypot:
# both it and the square root of the rounded square are within a few ulps of the true
# length, far inside this relative band around the threshold's square.
_NO_DIRECTION_SQUARE_BELOW: Final = MIN_VECTOR_NORM**2 * (1.0 - 1e-9)
_NO_DIRECTION_SQUARE_ABOVE: Final = MIN_VECTOR_NORM**2 * (1.0 + 1e-9)


@compiled(inline=True)
def has_direction(x: float, y: float) -> bool:
    """``isfinite(hypot(x, y)) and hypot(x, y) ≥ MIN_VECTOR_NORM``, exactly.

    The hypot (a libm call as costly as the rest of the clamp) only decides squares near
    the threshold, or ones that may under- or overflow.
    """
    square = x * x + y * y
    if _NO_DIRECTION_SQUARE_ABOVE <= square < LARGEST_SQUARE:
        return True
    if SMALLEST_SQUARE < square <= _NO_DIRECTION_SQUARE_BELOW:
        return False
    length = math.hypot(x, y)
    return math.isfinite(length) and length >= MIN_VECTOR_NORM


@compiled(inline=True)
def add_vote(
    x: float, y: float, length: float, w: float, gate: float, gated: bool
) -> tuple[float, float, float]:
    """One robot's vote as :func:`accumulate_vote` adds it: ``(scale·x, scale·y, w)``.

    ``length`` is :func:`~herdsman.controller.compiled.vector_length` of ``(x, y)``, ``w``
    the vote's weight (maybe not finite), ``gate`` the robot's ``1 − edge_urgency`` (used
    only when ``gated``). The fused herding pass adds its votes by this too, so both sums
    agree to the bit.
    """
    counts = math.isfinite(length) and length >= MIN_VECTOR_NORM
    if not (math.isfinite(w) and w > 0.0):
        w = 0.0
    if gated:
        w = w * gate
    if counts:
        scale = w / length
    else:
        scale = 0.0
        x = 0.0
        y = 0.0
    return scale * x, scale * y, w


@compiled
def accumulate_vote(
    direction: FloatArray,
    weight: FloatArray,
    gate: FloatArray,
    gated: bool,
    speed: FloatArray,
    has_speed: bool,
    dx: FloatArray,
    dy: FloatArray,
    speed_sum: FloatArray,
    speed_weight: FloatArray,
) -> None:
    """Add one term's vote to the running sums of ``NavigationController._combine``.

    Per robot: the vote's direction counts where its length is finite and at least
    ``MIN_VECTOR_NORM``; its weight where finite and positive (else 0), times the gate
    when the vote is edge-gated. ``d += w · u / |u|``; where the vote asks for a speed and
    it is finite, ``speed_weight += w`` and ``speed_sum += w · max(speed, 0)``.

    Args:
        direction: (N, 2) the vote's directions (any length, maybe not finite).
        weight: (N,) the vote's weights (maybe not finite).
        gate: (N,) ``1 − edge_urgency``; read only when ``gated``.
        gated: Whether the vote is faded near the edges.
        speed: (N,) the vote's speeds; read only when ``has_speed``.
        has_speed: Whether the vote asks for a speed.
        dx: (N,) running sum of x components, updated in place.
        dy: (N,) running sum of y components, updated in place.
        speed_sum: (N,) running weighted sum of speeds, updated in place.
        speed_weight: (N,) running sum of speed weights, updated in place.
    """
    for a in range(direction.shape[0]):
        x = direction[a, 0]
        y = direction[a, 1]
        length = vector_length(x, y)
        vote_x, vote_y, w = add_vote(x, y, length, weight[a], gate[a] if gated else 1.0, gated)
        dx[a] += vote_x
        dy[a] += vote_y
        if has_speed:
            s = speed[a]
            if math.isfinite(s):
                speed_weight[a] += w
                speed_sum[a] += w * max(s, 0.0)
            else:
                speed_weight[a] += 0.0
                speed_sum[a] += 0.0


@compiled
def wanted_headings(
    lo: int,
    hi: int,
    x: FloatArray,
    y: FloatArray,
    yaw_rad: FloatArray,
    out_wanted_rad: FloatArray,
    out_error_rad: FloatArray,
    out_sin_error: FloatArray,
    out_cos_error: FloatArray,
) -> None:
    """The heading of ``(x, y)`` and the cosine of its difference from the yaw, rows ``[lo, hi)``.

    ``out_wanted_rad = atan2(y, x)`` (``_trig.atan2_rows``, within three ulps of libm),
    ``out_error_rad = out_wanted_rad − yaw_rad`` and its sine and cosine
    (``_trig.sin_cos_rows``, within two ulps): SIMD loops, for :func:`steer_and_clamp`'s
    ``wanted_rad`` and ``wanted_cos_error``. NaN where ``(x, y)`` is not finite (the pass
    does not read it there).

    Args:
        lo: First row computed.
        hi: One past the last.
        x: (N,) abscissae (any strides).
        y: (N,) ordinates.
        yaw_rad: (N,) current headings, in rad.
        out_wanted_rad: (N,) receives the headings, in rad.
        out_error_rad: (N,) receives their differences from the yaw, in rad.
        out_sin_error: (N,) receives the sines of those.
        out_cos_error: (N,) receives their cosines.
    """
    atan2_rows(lo, hi, y, x, out_wanted_rad)
    for i in range(lo, hi):
        out_error_rad[i] = out_wanted_rad[i] - yaw_rad[i]
    sin_cos_rows(lo, hi, out_error_rad, out_sin_error, out_cos_error)


@compiled(parallel=True)
def wanted_headings_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`wanted_headings` over rows ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        wanted_headings(lo, hi, *args)


@compiled
def steer_and_clamp(
    lo: int,
    hi: int,
    direction: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    speed_sum: FloatArray,
    speed_weight: FloatArray,
    has_terms: bool,
    wanted_rad: FloatArray,
    wanted_cos_error: FloatArray,
    path_speed_m_s: FloatArray,
    speed_limit_m_s: FloatArray,
    nominal_speed_m_s: float,
    yaw_rad: FloatArray,
    velocity: FloatArray,
    enabled: BoolArray,
    max_speed_m_s: FloatArray,
    max_accel_m_s2: FloatArray,
    max_turn_rate_rad_s: FloatArray,
    period_s: float,
    out_heading: FloatArray,
    out_speed: FloatArray,
) -> None:
    """The end of ``NavigationController.update`` in one pass: heading, speed, clamps.

    Per robot, the operations of ``_combine`` after the votes (heading of ``d``, else of
    the path direction; speed ``speed_sum / speed_weight``, else nominal, capped by the
    braking profile), the ``max(cos e, 0)`` factor, ``limits.clamp_to_mobility`` with the
    current speed ``|velocity|`` and heading ``yaw``, and the substitution for robots not
    enabled (speed 0, heading the wrapped yaw).

    Args:
        lo: First robot computed.
        hi: One past the last robot computed.
        direction: (N, 2) the path term's unit directions.
        dx: (N,) summed x components of the votes; read only when ``has_terms``.
        dy: (N,) summed y components; read only when ``has_terms``.
        speed_sum: (N,) weighted sum of speeds; read only when ``has_terms``.
        speed_weight: (N,) sum of speed weights; read only when ``has_terms``.
        has_terms: Whether any term besides path following voted.
        wanted_rad: (N,) the ``atan2`` of ``(dy, dx)`` with terms, else of the path
            direction (:func:`wanted_headings`: a SIMD loop, many times as fast as libm's
            ``atan2`` and within three ulps of it). Where ``d`` has no direction the pass
            takes libm's ``atan2`` of the path direction itself.
        wanted_cos_error: (N,) ``cos(wanted_rad − yaw_rad)`` (:func:`wanted_headings`), the
            factor on the requested speed; where ``d`` has no direction the pass takes
            libm's cosine of its own heading error.
        path_speed_m_s: (N,) the path term's speeds (used without terms).
        speed_limit_m_s: (N,) the braking profile.
        nominal_speed_m_s: The nominal speed.
        yaw_rad: (N,) current headings (finite or not).
        velocity: (N, 2) current velocities.
        enabled: (N,) robots navigated.
        max_speed_m_s: (N,) speed limits (≥ 0 or +inf).
        max_accel_m_s2: (N,) acceleration limits (≥ 0 or +inf).
        max_turn_rate_rad_s: (N,) yaw-rate limits (≥ 0 or +inf).
        period_s: The navigation period, in s (> 0).
        out_heading: (N,) receives the desired headings, in [−π, π).
        out_speed: (N,) receives the desired speeds.
    """
    for a in range(lo, hi):
        yaw = yaw_rad[a]
        if not enabled[a]:
            out_heading[a] = wrap_angle(yaw)
            out_speed[a] = 0.0
            continue
        if has_terms:
            x = dx[a]
            y = dy[a]
            request = speed_sum[a] / speed_weight[a]
            if has_direction(x, y):
                wanted = wanted_rad[a]
                cos_error = wanted_cos_error[a]
            else:
                wanted = math.atan2(direction[a, 1], direction[a, 0])
                cos_error = math.cos(wrap_angle(wanted - yaw))
            if not math.isfinite(request):
                request = nominal_speed_m_s
            request = min(request, speed_limit_m_s[a])
        else:
            wanted = wanted_rad[a]
            cos_error = wanted_cos_error[a]
            request = path_speed_m_s[a]
        request = request * max(cos_error, 0.0)
        # limits.clamp_to_mobility, one robot.
        max_speed = max_speed_m_s[a] if max_speed_m_s[a] > 0.0 else 0.0
        accel = max_accel_m_s2[a] if max_accel_m_s2[a] > 0.0 else 0.0
        turn = max_turn_rate_rad_s[a] if max_turn_rate_rad_s[a] > 0.0 else 0.0
        max_speed_change = accel * period_s
        max_heading_change = turn * period_s
        vx = velocity[a, 0]
        vy = velocity[a, 1]
        current_speed = math.sqrt(vx**2 + vy**2)
        if not math.isfinite(current_speed):
            current_speed = 0.0
        speed = request if math.isfinite(request) else 0.0
        speed = min(max(speed, current_speed - max_speed_change), current_speed + max_speed_change)
        out_speed[a] = min(max(speed, 0.0), max_speed)
        current_known = math.isfinite(yaw)
        reference = wrap_angle(yaw if current_known else 0.0)
        wanted = wrap_angle(wanted) if math.isfinite(wanted) else reference
        if not current_known:
            reference = wanted
        change = wrap_angle(wanted - reference)
        change = min(max(change, -max_heading_change), max_heading_change)
        out_heading[a] = wrap_angle(reference + change)


@compiled(parallel=True)
def steer_and_clamp_split(chunks: int, n: int, *args: Any) -> None:
    """:func:`steer_and_clamp` over robots ``[0, n)`` in ``chunks`` chunks."""
    for chunk in prange(chunks):
        lo, hi = chunk_rows(chunk, chunks, n, 1)
        steer_and_clamp(lo, hi, *args)
