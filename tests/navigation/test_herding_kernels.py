"""The compiled herding kernels against the numpy implementation they replaced.

The ``_reference_*`` functions are the numpy formulation of
:mod:`herdsman.controller.navigation.herding`'s per-(robot, neighbour) work, kept verbatim
(docstrings dropped), and ``HerdingTerm.compute`` / ``VelocityMatchingTerm.compute`` rebuilt
from them. The compiled code must agree with it to
1e-9 (in practice, to the last bit for k < 8) on random scenes: coincident and collinear
robots, no neighbours, a single robot, groups with and without ``same_group_only``,
inactive robots, a limited field of view and ``-1`` padding anywhere in a row.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation import _herding_kernels
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.desired import MIN_VECTOR_NORM
from herdsman.controller.navigation.herding import (
    WEIGHT_DISTANCE_FLOOR_FRACTION,
    HerdingParameters,
    HerdingTerm,
    HerdPositions,
    VelocityMatchingTerm,
    herd_direction_xy,
    herd_positions,
    herd_speed_m_s,
    hidden_neighbours,
)
from herdsman.controller.navigation.neighbours import Neighbourhood
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.terms import NavigationContext, TermOutput
from tests.contract.specs import DIFF_DRIVE_LIMITS
from tests.navigation.states import make_state

TOLERANCE = 1e-9
STRAIGHT = CatmullRomPath([[-100.0, 0.0], [100.0, 0.0]], closed=False)
NAVIGATION = NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0)
_MIN_REFERENCE_SPEED_M_S = 1e-3


# --- the numpy reference (commit 2f50c84) ---------------------------------------------------


def _reference_hidden_neighbours(
    position_xy_m: npt.ArrayLike, neighbour_index: npt.ArrayLike
) -> BoolArray:
    position = np.asarray(position_xy_m, dtype=np.float64)
    index = np.asarray(neighbour_index, dtype=np.intp)
    valid = index >= 0
    safe = np.where(valid, index, 0)
    x = position[:, 0]
    y = position[:, 1]
    rx = np.where(valid, x[safe] - x[:, None], 0.0)
    ry = np.where(valid, y[safe] - y[:, None], 0.0)
    square = rx * rx + ry * ry
    hidden: BoolArray = np.zeros(index.shape, dtype=np.bool_)
    for slot in range(index.shape[1]):
        hidden |= rx[:, slot, None] * rx + ry[:, slot, None] * ry > square[:, slot, None]
    hidden &= valid
    return hidden


def _reference_herd_positions(
    position_xy_m: npt.ArrayLike,
    neighbour_index: npt.ArrayLike,
    *,
    spacing_m: float,
    coincident_direction_xy: npt.ArrayLike,
) -> HerdPositions:
    position = np.asarray(position_xy_m, dtype=np.float64)
    index = np.asarray(neighbour_index, dtype=np.intp)
    n = position.shape[0]
    fallback = np.broadcast_to(np.asarray(coincident_direction_xy, dtype=np.float64), (n, 2))
    valid = index >= 0
    safe = np.where(valid, index, 0)
    x = position[:, 0]
    y = position[:, 1]
    neighbour_x = x[safe]
    neighbour_y = y[safe]
    away_x = x[:, None] - neighbour_x
    away_y = y[:, None] - neighbour_y
    distance = np.hypot(away_x, away_y)
    apart = distance >= MIN_VECTOR_NORM
    inverse = 1.0 / np.where(apart, distance, 1.0)
    unit_x = away_x * inverse
    unit_y = away_y * inverse
    coincident = valid & ~apart
    if coincident.any():
        sign = np.where(np.arange(n)[:, None] > safe, 1.0, -1.0)
        unit_x = np.where(coincident, sign * fallback[:, 0, None], unit_x)
        unit_y = np.where(coincident, sign * fallback[:, 1, None], unit_y)
    target_x = np.where(valid, neighbour_x + spacing_m * unit_x, x[:, None])
    target_y = np.where(valid, neighbour_y + spacing_m * unit_y, y[:, None])
    floor_m = WEIGHT_DISTANCE_FLOOR_FRACTION * spacing_m
    raw = np.where(valid, 1.0 / np.maximum(distance, floor_m), 0.0)
    total = raw.sum(axis=1)
    has = total > 0.0
    weight = raw / np.where(has, total, 1.0)[:, None]
    herd = np.column_stack([(weight * target_x).sum(axis=1), (weight * target_y).sum(axis=1)])
    herd = np.where(has[:, None], herd, position)
    targets = np.stack([target_x, target_y], axis=-1)
    return HerdPositions(herd, targets, weight, has)


def _reference_compacted(neighbourhood: Neighbourhood, keep: BoolArray) -> Neighbourhood:
    n, k = keep.shape
    flat = np.flatnonzero(keep)
    place = (flat // k) * k + (np.cumsum(keep, axis=1) - 1).ravel()[flat]
    index = np.full(n * k, -1, dtype=np.intp)
    distance = np.full(n * k, np.inf)
    index[place] = neighbourhood.index.ravel()[flat]
    distance[place] = neighbourhood.distance_m.ravel()[flat]
    return Neighbourhood(index.reshape(n, k), distance.reshape(n, k))


def _reference_weighted_sum_xy(
    weight: FloatArray, index: IntArray, values_xy: FloatArray
) -> FloatArray:
    safe = np.where(index >= 0, index, 0)
    sum_x = (weight * values_xy[:, 0][safe]).sum(axis=1)
    sum_y = (weight * values_xy[:, 1][safe]).sum(axis=1)
    total: FloatArray = np.column_stack([sum_x, sum_y])
    return total


def _reference_confidence(vector_xy: FloatArray, reference_speed_m_s: FloatArray) -> FloatArray:
    length = np.hypot(vector_xy[:, 0], vector_xy[:, 1])
    reference = np.maximum(reference_speed_m_s, _MIN_REFERENCE_SPEED_M_S)
    confidence: FloatArray = np.minimum(length / reference, 1.0)
    return confidence


@dataclasses.dataclass(frozen=True)
class _ReferenceVotes:
    neighbourhood: Neighbourhood
    herd_xy_m: FloatArray
    error_xy_m: FloatArray
    herding: TermOutput
    matching: TermOutput


def _reference_votes(term: HerdingTerm, context: NavigationContext) -> _ReferenceVotes:
    """The old ``neighbourhood`` + ``HerdingTerm.compute`` + ``VelocityMatchingTerm.compute``."""
    parameters = term.parameters
    found = term._search(context)
    keep = (found.index >= 0) & ~_reference_hidden_neighbours(context.position_xy_m, found.index)
    neighbourhood = _reference_compacted(found, keep)
    position = context.position_xy_m
    velocity = context.velocity_xy_m_s
    tangent = context.path_target.projection.tangent_xy
    left_normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    herd = _reference_herd_positions(
        position,
        neighbourhood.index,
        spacing_m=parameters.spacing_m,
        coincident_direction_xy=left_normal,
    )
    error = herd.herd_xy_m - position
    herd_velocity = _reference_weighted_sum_xy(herd.weight, neighbourhood.index, velocity)
    error_rate = np.where(herd.has_neighbours[:, None], herd_velocity - velocity, 0.0)
    direction = herd_direction_xy(
        velocity, error, error_rate, kp_per_s=parameters.kp_per_s, kd=parameters.kd
    )
    reference = context.path_target.speed_m_s
    heading = context.heading_rad
    forward = np.column_stack([np.cos(heading), np.sin(heading)])
    speed = herd_speed_m_s(reference, error, forward, speed_gain_per_s=parameters.speed_gain_per_s)
    votes = herd.has_neighbours & np.asarray(context.active, dtype=np.bool_)
    weight = np.where(votes, parameters.weight * _reference_confidence(direction, reference), 0.0)
    herding = TermOutput(direction_xy=direction, weight=weight, speed_m_s=speed)

    valid = neighbourhood.index >= 0
    count = valid.sum(axis=1)
    has = count > 0
    share = valid / np.maximum(count, 1)[:, None]
    mean = _reference_weighted_sum_xy(share, neighbourhood.index, velocity)
    votes = has & np.asarray(context.active, dtype=np.bool_)
    confidence = _reference_confidence(mean, context.path_target.speed_m_s)
    matching_weight = np.where(votes, parameters.velocity_matching_weight * confidence, 0.0)
    matching = TermOutput(direction_xy=mean, weight=matching_weight)
    return _ReferenceVotes(neighbourhood, herd.herd_xy_m, error, herding, matching)


# --- random scenes ----------------------------------------------------------------------


def _close(actual: FloatArray, expected: FloatArray) -> None:
    assert np.isfinite(actual).all()
    np.testing.assert_allclose(actual, expected, rtol=TOLERANCE, atol=TOLERANCE)


@st.composite
def _positions(draw: st.DrawFn, n: int) -> FloatArray:
    """Points on a coarse grid (so robots coincide and line up) or anywhere nearby."""
    coarse = draw(st.booleans())
    if coarse:
        cells = draw(st.lists(st.integers(-4, 4), min_size=2 * n, max_size=2 * n))
        return np.array(cells, dtype=np.float64).reshape(n, 2) * draw(
            st.sampled_from([0.5, 1.0, 1.5])
        )
    values = draw(
        st.lists(
            st.floats(-12.0, 12.0, allow_nan=False, allow_infinity=False),
            min_size=2 * n,
            max_size=2 * n,
        )
    )
    return np.array(values, dtype=np.float64).reshape(n, 2)


@st.composite
def _neighbour_rows(draw: st.DrawFn, n: int, k: int) -> IntArray:
    """(n, k) distinct other robots per row with ``-1`` anywhere (not only at the end)."""
    rows = []
    for a in range(n):
        others = [b for b in range(n) if b != a]
        chosen = draw(st.lists(st.sampled_from(others), unique=True, max_size=k)) if others else []
        row = chosen + [-1] * (k - len(chosen))
        rows.append(draw(st.permutations(row)))
    return np.array(rows, dtype=np.intp).reshape(n, k)


@st.composite
def _index_scene(draw: st.DrawFn) -> tuple[FloatArray, IntArray, FloatArray]:
    n = draw(st.integers(1, 12))
    k = draw(st.integers(1, 9))
    position = draw(_positions(n))
    index = draw(_neighbour_rows(n, k))
    angle = np.array(draw(st.lists(st.floats(-np.pi, np.pi), min_size=n, max_size=n)))
    normal = np.column_stack([np.cos(angle), np.sin(angle)])
    return position, index, normal


@settings(max_examples=200, deadline=None)
@given(_index_scene())
def test_hidden_neighbours_match_the_numpy_reference_exactly(
    scene: tuple[FloatArray, IntArray, FloatArray],
) -> None:
    position, index, _normal = scene
    np.testing.assert_array_equal(
        hidden_neighbours(position, index), _reference_hidden_neighbours(position, index)
    )


@settings(max_examples=200, deadline=None)
@given(_index_scene(), st.sampled_from([0.5, 2.0, 3.7]), st.booleans())
def test_herd_positions_match_the_numpy_reference(
    scene: tuple[FloatArray, IntArray, FloatArray], spacing_m: float, per_robot: bool
) -> None:
    position, index, normal = scene
    fallback: FloatArray = normal if per_robot else np.array([0.0, 1.0])
    actual = herd_positions(position, index, spacing_m=spacing_m, coincident_direction_xy=fallback)
    expected = _reference_herd_positions(
        position, index, spacing_m=spacing_m, coincident_direction_xy=fallback
    )
    _close(actual.herd_xy_m, expected.herd_xy_m)
    _close(actual.neighbour_target_xy_m, expected.neighbour_target_xy_m)
    _close(actual.weight, expected.weight)
    np.testing.assert_array_equal(actual.has_neighbours, expected.has_neighbours)


@st.composite
def _term_scene(draw: st.DrawFn) -> tuple[HerdingParameters, IntArray | None, NavigationContext]:
    n = draw(st.integers(1, 30))
    position = draw(_positions(n))
    speeds = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
    velocity = np.array(draw(st.lists(speeds, min_size=2 * n, max_size=2 * n))).reshape(n, 2)
    if draw(st.booleans()):
        velocity[:] = velocity[0]  # a rigidly translating group
    yaw = np.array(draw(st.lists(st.floats(-np.pi, np.pi), min_size=n, max_size=n)))
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=np.bool_)
    if draw(st.booleans()):
        active[:] = True
    groups = draw(st.none() | st.lists(st.integers(0, 2), min_size=n, max_size=n).map(np.array))
    parameters = HerdingParameters(
        spacing_m=draw(st.sampled_from([0.5, 1.0, 2.0])),
        n_neighbours=draw(st.integers(1, 9)),
        view_radius_m=draw(st.sampled_from([3.0, 5.0, 50.0])),
        fov_deg=draw(st.sampled_from([360.0, 270.0, 120.0])),
        kd=draw(st.sampled_from([0.0, 0.5, 1.0])),
        velocity_matching_weight=draw(st.sampled_from([0.0, 0.5])),
        same_group_only=draw(st.booleans()),
    )
    limits = {
        "max_speed_m_s": np.full(n, DIFF_DRIVE_LIMITS.max_speed_m_s),
        "max_accel_m_s2": np.full(n, DIFF_DRIVE_LIMITS.max_accel_m_s2),
        "max_turn_rate_rad_s": np.full(n, DIFF_DRIVE_LIMITS.max_turn_rate_rad_s),
    }
    contexts: list[NavigationContext] = []

    class _Spy:
        def compute(self, context: NavigationContext) -> TermOutput:
            contexts.append(context)
            return TermOutput(direction_xy=np.zeros((n, 2)), weight=np.zeros(n))

    controller = NavigationController(STRAIGHT, parameters=NAVIGATION, terms=[_Spy()], **limits)
    controller.update(make_state(position, yaw_rad=yaw, velocity_xy_m_s=velocity), period_s=0.1)
    # The controller sanitises the state; the scene's own velocities and activity are put
    # back so that the terms see them exactly.
    context = dataclasses.replace(contexts[-1], velocity_xy_m_s=velocity, active=active)
    return parameters, None if groups is None else groups.astype(np.intp), context


@settings(max_examples=150, deadline=None)
@given(_term_scene())
def test_herding_and_velocity_matching_votes_match_the_numpy_reference(
    scene: tuple[HerdingParameters, IntArray | None, NavigationContext],
) -> None:
    parameters, groups, context = scene
    term = HerdingTerm(parameters, groups)
    matching = VelocityMatchingTerm(term).compute(context)  # runs the shared pass first
    herding = term.compute(context)
    expected = _reference_votes(HerdingTerm(parameters, groups), context)
    neighbourhood = term.last_neighbourhood
    assert neighbourhood is not None
    np.testing.assert_array_equal(neighbourhood.index, expected.neighbourhood.index)
    np.testing.assert_array_equal(neighbourhood.distance_m, expected.neighbourhood.distance_m)
    assert term.last_herd_position_xy_m is not None
    assert term.last_error_xy_m is not None
    _close(term.last_herd_position_xy_m, expected.herd_xy_m)
    _close(term.last_error_xy_m, expected.error_xy_m)
    _close(herding.direction_xy, expected.herding.direction_xy)
    _close(herding.weight, expected.herding.weight)
    assert herding.speed_m_s is not None
    assert expected.herding.speed_m_s is not None
    _close(herding.speed_m_s, expected.herding.speed_m_s)
    _close(matching.direction_xy, expected.matching.direction_xy)
    _close(matching.weight, expected.matching.weight)
    assert matching.speed_m_s is None


def test_the_kernels_coincidence_threshold_is_the_navigation_one() -> None:
    assert _herding_kernels._COINCIDENT_M == MIN_VECTOR_NORM


def test_the_shared_pass_runs_once_per_context() -> None:
    contexts: list[NavigationContext] = []

    class _Spy:
        def compute(self, context: NavigationContext) -> TermOutput:
            contexts.append(context)
            return TermOutput(direction_xy=np.zeros((3, 2)), weight=np.zeros(3))

    limits = {
        "max_speed_m_s": np.full(3, DIFF_DRIVE_LIMITS.max_speed_m_s),
        "max_accel_m_s2": np.full(3, DIFF_DRIVE_LIMITS.max_accel_m_s2),
        "max_turn_rate_rad_s": np.full(3, DIFF_DRIVE_LIMITS.max_turn_rate_rad_s),
    }
    controller = NavigationController(STRAIGHT, parameters=NAVIGATION, terms=[_Spy()], **limits)
    controller.update(make_state([[0.0, 0.0], [1.0, 0.0], [0.0, 1.5]]), period_s=0.1)
    term = HerdingTerm(HerdingParameters(spacing_m=1.0))
    VelocityMatchingTerm(term).compute(contexts[-1])
    first = term.last_neighbourhood
    term.compute(contexts[-1])
    assert term.last_neighbourhood is first


def test_an_index_past_the_last_robot_is_refused_before_reaching_a_kernel() -> None:
    position = np.zeros((2, 2))
    with pytest.raises(ValueError, match="neighbour_index"):
        hidden_neighbours(position, [[1], [2]])
    with pytest.raises(ValueError, match="neighbour_index"):
        herd_positions(position, [[1], [2]], spacing_m=1.0, coincident_direction_xy=[0.0, 1.0])
