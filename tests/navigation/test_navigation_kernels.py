"""The compiled vote combination and mobility clamp against the numpy code they replaced.

``_reference_vote_sums`` and ``_reference_steer`` are the numpy code of
``NavigationController._combine`` and of the end of ``NavigationController.update``, the
formulation compiled into ``_steering_kernels.accumulate_vote`` and
``_steering_kernels.steer_and_clamp`` (kept verbatim, but for the split at the votes);
:func:`~herdsman.controller.navigation.limits.clamp_to_mobility` and
:func:`~herdsman.controller.compiled.wrap_angles` are unchanged and serve as their own
reference. The compiled code must agree to 1e-9 (angles compared modulo 2π) on random
inputs: robots exactly on their targets (path direction = tangent), zero and non-finite
votes, votes cancelling the path term, headings on ±π, zero and infinite limits,
disabled robots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation import _path_following_kernels, _steering_kernels
from herdsman.controller.navigation.controller import wanted_heading
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM, DesiredVelocity
from herdsman.controller.navigation.limits import clamp_to_mobility

TOLERANCE = 1e-9


@dataclass(frozen=True)
class _Vote:
    direction_xy: FloatArray
    weight: FloatArray
    edge_gated: bool
    speed_m_s: FloatArray | None


# --- the numpy reference --------------------------------------------------------------------


def _reference_vote_sums(
    path_direction: FloatArray, edge_urgency: FloatArray, nominal: float, votes: list[_Vote]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    n = path_direction.shape[0]
    gate = 1.0 - edge_urgency
    dx = path_direction[:, 0].copy()
    dy = path_direction[:, 1].copy()
    speed_sum = np.full(n, nominal)
    speed_weight = np.ones(n)
    with np.errstate(invalid="ignore", over="ignore"):
        for vote in votes:
            direction = np.asarray(vote.direction_xy, dtype=np.float64)
            weight = np.asarray(vote.weight, dtype=np.float64)
            length = np.hypot(direction[:, 0], direction[:, 1])
            counts = np.isfinite(length) & (length >= MIN_VECTOR_NORM)
            weight = np.where(np.isfinite(weight) & (weight > 0.0), weight, 0.0)
            if vote.edge_gated:
                weight = weight * gate
            scale = np.where(counts, weight / np.where(counts, length, 1.0), 0.0)
            dx += scale * np.where(counts, direction[:, 0], 0.0)
            dy += scale * np.where(counts, direction[:, 1], 0.0)
            if vote.speed_m_s is not None:
                speed = np.asarray(vote.speed_m_s, dtype=np.float64)
                valid = np.isfinite(speed)
                speed_weight += np.where(valid, weight, 0.0)
                speed_sum += np.where(valid, weight * np.maximum(speed, 0.0), 0.0)
    return dx, dy, speed_sum, speed_weight


def _reference_steer(
    path_direction: FloatArray,
    sums: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None,
    path_speed: FloatArray,
    speed_limit: FloatArray,
    nominal: float,
    yaw: FloatArray,
    velocity: FloatArray,
    enabled: BoolArray,
    limits: tuple[FloatArray, FloatArray, FloatArray],
    period_s: float,
) -> DesiredVelocity:
    path_heading = np.arctan2(path_direction[:, 1], path_direction[:, 0])
    if sums is None:
        heading_wanted, speed_request = path_heading, path_speed
    else:
        dx, dy, speed_sum, speed_weight = sums
        with np.errstate(invalid="ignore", over="ignore"):
            length = np.hypot(dx, dy)
            request = speed_sum / speed_weight
        has_direction = np.isfinite(length) & (length >= MIN_VECTOR_NORM)
        heading_wanted = np.where(has_direction, np.arctan2(dy, dx), path_heading)
        request = np.where(np.isfinite(request), request, nominal)
        speed_request = np.minimum(request, speed_limit)
    speed_now = np.sqrt(velocity[:, 0] ** 2 + velocity[:, 1] ** 2)
    error = wrap_angles(heading_wanted - yaw)
    speed_request = speed_request * np.maximum(np.cos(error), 0.0)
    clamped = clamp_to_mobility(
        DesiredVelocity(heading_wanted, speed_request),
        current_heading_rad=yaw,
        current_speed_m_s=speed_now,
        max_speed_m_s=limits[0],
        max_accel_m_s2=limits[1],
        max_turn_rate_rad_s=limits[2],
        period_s=period_s,
    )
    if bool(enabled.all()):
        return clamped
    return DesiredVelocity(
        np.where(enabled, clamped.heading_rad, wrap_angles(yaw)),
        np.where(enabled, clamped.speed_m_s, 0.0),
    )


# --- the compiled version, called as NavigationController calls it -------------------------


def _compiled_vote_sums(
    path_direction: FloatArray, edge_urgency: FloatArray, nominal: float, votes: list[_Vote]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    n = path_direction.shape[0]
    gate = 1.0 - edge_urgency
    dx = path_direction[:, 0].copy()
    dy = path_direction[:, 1].copy()
    speed_sum = np.full(n, nominal)
    speed_weight = np.ones(n)
    for vote in votes:
        speed = vote.weight if vote.speed_m_s is None else vote.speed_m_s
        _steering_kernels.accumulate_vote(
            np.ascontiguousarray(vote.direction_xy),
            np.ascontiguousarray(vote.weight),
            gate,
            vote.edge_gated,
            np.ascontiguousarray(speed),
            vote.speed_m_s is not None,
            dx,
            dy,
            speed_sum,
            speed_weight,
        )
    return dx, dy, speed_sum, speed_weight


def _compiled_steer(
    path_direction: FloatArray,
    sums: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None,
    path_speed: FloatArray,
    speed_limit: FloatArray,
    nominal: float,
    yaw: FloatArray,
    velocity: FloatArray,
    enabled: BoolArray,
    limits: tuple[FloatArray, FloatArray, FloatArray],
    period_s: float,
) -> DesiredVelocity:
    n = yaw.shape[0]
    heading = np.empty(n)
    speed = np.empty(n)
    dx, dy, speed_sum, speed_weight = sums if sums is not None else (yaw,) * 4
    _steering_kernels.steer_and_clamp(
        0,
        n,
        path_direction,
        dx,
        dy,
        speed_sum,
        speed_weight,
        sums is not None,
        *wanted_heading(path_direction, sums, yaw),
        path_speed,
        speed_limit,
        nominal,
        yaw,
        velocity,
        enabled,
        limits[0],
        limits[1],
        limits[2],
        period_s,
        heading,
        speed,
    )
    return DesiredVelocity(heading, speed)


# --- random inputs ----------------------------------------------------------------------------

_SPECIAL_ANGLES = (0.0, math.pi, -math.pi, math.pi / 2, -math.pi / 2, 2 * math.pi, 3 * math.pi)


@dataclass(frozen=True)
class _Scene:
    path_direction: FloatArray
    edge_urgency: FloatArray
    path_speed: FloatArray
    speed_limit: FloatArray
    nominal: float
    yaw: FloatArray
    velocity: FloatArray
    enabled: BoolArray
    limits: tuple[FloatArray, FloatArray, FloatArray]
    period_s: float
    votes: list[_Vote]


def _pick(rng: np.random.Generator, n: int, values: tuple[float, ...], p: float) -> FloatArray:
    """(N,) random entries of ``values`` where a coin with probability p falls, else NaN."""
    chosen = rng.choice(np.asarray(values, dtype=np.float64), size=n)
    return np.where(rng.random(n) < p, chosen, np.nan)


def _with_specials(
    rng: np.random.Generator, base: FloatArray, values: tuple[float, ...], p: float
) -> FloatArray:
    special = _pick(rng, base.shape[0], values, p)
    return np.where(np.isnan(special), base, special)


def _scene(seed: int, n: int, n_votes: int, closed: bool) -> _Scene:
    rng = np.random.default_rng(seed)
    # Path directions are unit vectors (to the target, or the tangent on the target),
    # sometimes exactly along an axis (angle ±π: direction (−1, ±0)).
    angle = _with_specials(rng, rng.uniform(-math.pi, math.pi, n), _SPECIAL_ANGLES, 0.2)
    path_direction = np.column_stack([np.cos(angle), np.sin(angle)])
    path_direction[rng.random(n) < 0.05] = [-1.0, -0.0]
    urgency = _with_specials(rng, rng.uniform(0.0, 1.0, n), (0.0, 1.0), 0.4)
    nominal = float(rng.choice([0.0, 1.2, 3.0]))
    if closed:
        speed_limit = np.full(n, np.inf)
    else:
        speed_limit = _with_specials(rng, rng.uniform(0.0, 3.0, n), (0.0,), 0.2)
    path_speed = np.minimum(nominal, speed_limit)
    yaw = _with_specials(rng, rng.uniform(-10.0, 10.0, n), _SPECIAL_ANGLES, 0.3)
    velocity = rng.normal(0.0, 1.5, (n, 2))
    velocity[rng.random(n) < 0.2] = 0.0
    enabled = rng.random(n) < 0.85
    limits = (
        _with_specials(rng, rng.uniform(0.0, 3.0, n), (0.0, np.inf), 0.2),
        _with_specials(rng, rng.uniform(0.0, 5.0, n), (0.0, np.inf), 0.2),
        _with_specials(rng, rng.uniform(0.0, 4.0, n), (0.0, np.inf), 0.2),
    )
    votes: list[_Vote] = []
    for _ in range(n_votes):
        direction = rng.normal(0.0, 1.0, (n, 2)) * rng.choice([1e-12, 1e-3, 1.0, 1e3], (n, 1))
        direction[rng.random(n) < 0.1] = 0.0
        # Sometimes exactly cancelling the path term.
        cancel = rng.random(n) < 0.1
        direction[cancel] = -path_direction[cancel]
        direction[rng.random(n) < 0.05, 0] = rng.choice([np.inf, -np.inf, np.nan])
        weight = _with_specials(
            rng, rng.uniform(0.0, 2.0, n), (0.0, -1.0, 1.0, np.inf, np.nan), 0.2
        )
        weight[cancel] = 1.0
        speed: FloatArray | None = None
        if rng.random() < 0.7:
            speed = _with_specials(
                rng, rng.uniform(-1.0, 4.0, n), (0.0, np.inf, -np.inf, np.nan), 0.15
            )
        votes.append(_Vote(direction, weight, bool(rng.random() < 0.6), speed))
    return _Scene(
        path_direction=path_direction,
        edge_urgency=urgency,
        path_speed=path_speed,
        speed_limit=speed_limit,
        nominal=nominal,
        yaw=yaw,
        velocity=velocity,
        enabled=enabled,
        limits=limits,
        period_s=float(rng.choice([0.01, 0.1, 1.0])),
        votes=votes,
    )


def _assert_same_sums(got: tuple[FloatArray, ...], expected: tuple[FloatArray, ...]) -> None:
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE, equal_nan=True)


def _assert_same_velocity(got: DesiredVelocity, expected: DesiredVelocity) -> None:
    assert np.isfinite(got.heading_rad).all()
    assert np.isfinite(got.speed_m_s).all()
    assert ((got.heading_rad >= -math.pi) & (got.heading_rad < math.pi)).all()
    np.testing.assert_allclose(got.speed_m_s, expected.speed_m_s, rtol=TOLERANCE, atol=TOLERANCE)
    # Headings modulo 2π: −π and π (just below it) are the same direction.
    np.testing.assert_allclose(
        wrap_angles(got.heading_rad - expected.heading_rad), 0.0, atol=TOLERANCE
    )


# --- tests ------------------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    n_votes=st.integers(0, 3),
    closed=st.booleans(),
)
def test_compiled_combination_and_clamp_match_numpy(
    seed: int, n: int, n_votes: int, closed: bool
) -> None:
    scene = _scene(seed, n, n_votes, closed)
    if n_votes:
        expected_sums = _reference_vote_sums(
            scene.path_direction, scene.edge_urgency, scene.nominal, scene.votes
        )
        got_sums = _compiled_vote_sums(
            scene.path_direction, scene.edge_urgency, scene.nominal, scene.votes
        )
        _assert_same_sums(got_sums, expected_sums)
    arguments = (
        scene.path_speed,
        scene.speed_limit,
        scene.nominal,
        scene.yaw,
        scene.velocity,
        scene.enabled,
        scene.limits,
        scene.period_s,
    )
    expected = _reference_steer(
        scene.path_direction, expected_sums if n_votes else None, *arguments
    )
    got = _compiled_steer(scene.path_direction, got_sums if n_votes else None, *arguments)
    _assert_same_velocity(got, expected)


@pytest.mark.parametrize("yaw", [math.pi, -math.pi, 3 * math.pi, -7.0, 0.0])
@pytest.mark.parametrize("direction_angle", [math.pi, -math.pi, 0.0, math.pi / 2])
def test_headings_on_the_wrap_match_numpy(yaw: float, direction_angle: float) -> None:
    # Robots exactly on their targets point along the tangent; at ±π the two wrap formulas
    # must agree.
    direction = np.array([[math.cos(direction_angle), math.sin(direction_angle)]])
    arguments = (
        np.array([1.0]),
        np.array([np.inf]),
        1.0,
        np.array([yaw]),
        np.zeros((1, 2)),
        np.array([True]),
        (np.array([2.0]), np.array([np.inf]), np.array([np.inf])),
        0.1,
    )
    expected = _reference_steer(direction, None, *arguments)
    got = _compiled_steer(direction, None, *arguments)
    _assert_same_velocity(got, expected)


def test_cancelling_votes_fall_back_to_the_path_heading() -> None:
    direction = np.array([[0.0, 1.0], [-1.0, -0.0]])
    vote = _Vote(-direction, np.ones(2), False, None)
    sums = _compiled_vote_sums(direction, np.zeros(2), 1.0, [vote])
    np.testing.assert_array_equal(sums[0], 0.0)
    np.testing.assert_array_equal(sums[1], 0.0)
    unlimited = np.full(2, np.inf)
    got = _compiled_steer(
        direction,
        sums,
        np.ones(2),
        unlimited,
        1.0,
        np.array([math.pi / 2, -math.pi]),
        np.zeros((2, 2)),
        np.ones(2, dtype=np.bool_),
        (unlimited, unlimited, unlimited),
        0.1,
    )
    np.testing.assert_allclose(got.heading_rad, [math.pi / 2, -math.pi])
    np.testing.assert_allclose(got.speed_m_s, [1.0, 1.0])


# --- path following after the targets ---------------------------------------------------------


def _reference_follow_targets(
    target: FloatArray,
    position: FloatArray,
    tangent: FloatArray,
    velocity: FloatArray,
    s: FloatArray,
    decel: FloatArray,
    closed: bool,
    length_m: float,
    nominal: float,
) -> tuple[FloatArray, ...]:
    # The numpy code of PathFollowing.compute after the targets, before it was compiled.
    n = target.shape[0]
    to_target = target - position
    distance = np.sqrt(to_target[:, 0] ** 2 + to_target[:, 1] ** 2)
    has_direction = distance >= MIN_VECTOR_NORM
    if has_direction.all():
        direction = to_target / distance[:, None]
    else:
        direction = np.where(
            has_direction[:, None],
            to_target / np.where(has_direction, distance, 1.0)[:, None],
            tangent,
        )
    if closed:
        remaining = np.full(n, np.inf)
        limit = np.full(n, np.inf)
    else:
        remaining = np.maximum(length_m - s, 0.0)
        limit = np.sqrt(2.0 * decel * remaining)
    speed = np.minimum(nominal, limit)
    along = velocity[:, 0] * tangent[:, 0] + velocity[:, 1] * tangent[:, 1]
    across = tangent[:, 0] * velocity[:, 1] - tangent[:, 1] * velocity[:, 0]
    return direction, remaining, limit, speed, along, across


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), closed=st.booleans())
def test_compiled_path_following_matches_numpy(seed: int, n: int, closed: bool) -> None:
    rng = np.random.default_rng(seed)
    length_m = float(rng.uniform(1.0, 500.0))
    position = rng.uniform(-50.0, 50.0, (n, 2))
    target = position + rng.normal(0.0, 5.0, (n, 2))
    # Robots exactly on their targets, or within MIN_VECTOR_NORM of them.
    on_target = rng.random(n) < 0.2
    target[on_target] = position[on_target]
    near = rng.random(n) < 0.1
    target[near] = position[near] + 1e-10
    angle = _with_specials(rng, rng.uniform(-math.pi, math.pi, n), _SPECIAL_ANGLES, 0.2)
    tangent = np.column_stack([np.cos(angle), np.sin(angle)])
    velocity = rng.normal(0.0, 1.5, (n, 2))
    velocity[rng.random(n) < 0.2] = 0.0
    # Projections anywhere on the path, at its ends included (and past the end: clamped).
    s = _with_specials(rng, rng.uniform(0.0, length_m, n), (0.0, length_m, length_m + 1.0), 0.2)
    decel = rng.uniform(1e-3, 5.0, n)
    nominal = float(rng.choice([0.0, 1.2, 3.0]))
    expected = _reference_follow_targets(
        target, position, tangent, velocity, s, decel, closed, length_m, nominal
    )
    got = tuple(np.empty_like(array) for array in expected)
    _path_following_kernels.follow_targets(
        0, n, target, position, tangent, velocity, s, decel, closed, length_m, nominal, *got
    )
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE)
