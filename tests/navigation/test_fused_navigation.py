"""The fused navigation passes against the step-by-step code they short-cut, to the bit.

The navigation update takes fused compiled passes where it can: the blocked herding pass
(``_herding_kernels.herd_neighbourhood``), the vote sums of path following, herding and
velocity matching in one pass (``HerdingTerm.vote_sums`` →
``_herding_kernels.herding_vote_sums``), path following after the projection
(``_path_following_kernels.follow_path``), the reading checks
(``_steering_kernels.usable_readings``) and the projection hints
(``_steering_kernels.advance_hints``). The step-by-step code is still there: the per-robot
herding kernel (``_herding_kernels.herd_neighbourhood_rows``), the controller's loop over
each term's vote, the numpy steps of path following and of the hints (taken when a fast wrap
gives up). Here both run on the same scenes and must give *equal* arrays: herding on and
off, several herds, a limited field of view, obstacles voting after herding, faulted and
unreadable robots, mixed limits, kept lanes, open and closed paths, robots beyond the edges,
and coincident and crowded robots (which send a herding block to the per-robot code).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation import (
    _herding_kernels,
    _path_following_kernels,
    _steering_kernels,
)
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import (
    WEIGHT_DISTANCE_FLOOR_FRACTION,
    HerdingParameters,
    HerdingTerm,
    VelocityMatchingTerm,
    herding_terms,
)
from herdsman.controller.navigation.obstacle_shapes import Circle, Obstacles
from herdsman.controller.navigation.obstacles import AvoidanceParameters, ObstacleTerm
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathFollowing
from herdsman.controller.navigation.terms import NavigationContext, NavigationTerm, TermOutput
from tests.navigation.states import DIFF_DRIVE_LIMITS, POINT_MASS_LIMITS, make_state

CLOSED = CatmullRomPath(
    [[0.0, 0.0], [30.0, -5.0], [45.0, 20.0], [20.0, 40.0], [-10.0, 25.0]],
    closed=True,
    half_width_m=6.0,
)
OPEN = CatmullRomPath([[0.0, 0.0], [20.0, 8.0], [40.0, -4.0], [60.0, 5.0]], closed=False)


class _Opaque:
    """A term that only votes: the controller cannot fuse it, so it takes the vote loop."""

    def __init__(self, term: NavigationTerm) -> None:
        self._term = term

    def compute(self, context: NavigationContext) -> TermOutput:
        return self._term.compute(context)


@contextmanager
def _step_by_step() -> Iterator[None]:
    """Make every fused pass with a numpy fallback give up, so the fallback runs."""

    def refuse(*_: Any) -> bool:
        return False

    with (
        mock.patch.object(_path_following_kernels, "follow_path", refuse),
        mock.patch.object(_steering_kernels, "advance_hints", refuse),
    ):
        yield


def _herd_arguments(rng: np.random.Generator, n: int, k: int, *, crowded: bool) -> tuple[Any, ...]:
    """Inputs of the herding kernels: a neighbour search's rows, padded anywhere."""
    spread = 1.0 if crowded else 8.0 * np.sqrt(n)
    position = rng.uniform(0.0, spread, (n, 2))
    if crowded:  # coincident robots, and robots within the weight floor of each other
        twins = rng.random(n) < 0.1
        position[twins] = position[0]
        position[rng.random(n) < 0.1] += 1e-12
    velocity = rng.normal(0.0, 1.0, (n, 2))
    index = np.full((n, k), -1, dtype=np.intp)
    for a in range(n):
        others = np.delete(np.arange(n), a)
        d = np.hypot(*(position[others] - position[a]).T)
        order = np.lexsort((others, d))[:k]
        index[a, : order.size] = others[order]
    index[rng.random((n, k)) < 0.1] = -1  # padding anywhere in a row
    angle = rng.uniform(-np.pi, np.pi, n)
    normal = np.column_stack([-np.sin(angle), np.cos(angle)])
    spacing_m = float(rng.choice([0.5, 2.0]))
    return (
        position,
        velocity,
        index,
        spacing_m,
        WEIGHT_DISTANCE_FLOOR_FRACTION * spacing_m,
        normal,
    )


def _herd_outputs(n: int, k: int) -> tuple[np.ndarray[Any, Any], ...]:
    # Garbage in the outputs: every element must be written.
    return (
        np.random.default_rng(n).random((n, k)) < 0.5,
        np.full((n, 2), 7.0),
        np.full((n, 2), 7.0),
        np.full((n, 2), 7.0),
        np.full((n, 2), 7.0),
        np.zeros(n, dtype=np.bool_),
    )


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 200),
    k=st.integers(1, 9),
    crowded=st.booleans(),
)
def test_the_blocked_herding_pass_equals_the_per_robot_one(
    seed: int, n: int, k: int, crowded: bool
) -> None:
    arguments = _herd_arguments(np.random.default_rng(seed), n, k, crowded=crowded)
    expected = _herd_outputs(n, k)
    _herding_kernels.herd_neighbourhood_rows(0, n, *arguments, *expected)
    got = _herd_outputs(n, k)
    _herding_kernels.herd_neighbourhood(0, n, *arguments, *got)
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)


def _limits(n: int, rng: np.random.Generator) -> dict[str, FloatArray]:
    """Mixed robot types: differential drives and point masses, some with zero limits."""
    point_mass = rng.random(n) < 0.4
    limits = {
        "max_speed_m_s": np.where(
            point_mass, POINT_MASS_LIMITS.max_speed_m_s, DIFF_DRIVE_LIMITS.max_speed_m_s
        ),
        "max_accel_m_s2": np.where(
            point_mass, POINT_MASS_LIMITS.max_accel_m_s2, DIFF_DRIVE_LIMITS.max_accel_m_s2
        ),
        "max_turn_rate_rad_s": np.where(
            point_mass,
            POINT_MASS_LIMITS.max_turn_rate_rad_s,
            DIFF_DRIVE_LIMITS.max_turn_rate_rad_s,
        ),
    }
    limits["max_turn_rate_rad_s"][rng.random(n) < 0.05] = 0.0
    return limits


def _terms(case: str, n: int, rng: np.random.Generator, opaque: bool) -> Sequence[NavigationTerm]:
    if case == "none":
        return ()
    parameters = HerdingParameters(
        n_neighbours=int(rng.integers(1, 8)),
        fov_deg=200.0 if case == "fov" else 360.0,
        velocity_matching_weight=0.0 if case == "herding_only" else 0.5,
        same_group_only=case != "one_herd",
    )
    groups = rng.integers(0, 2, n) if case in ("groups", "one_herd") else None
    terms: list[NavigationTerm] = list(herding_terms(parameters, groups))
    if case == "obstacles":
        terms.append(
            ObstacleTerm(
                Obstacles(circles=[Circle((25.0, 0.0), 3.0), Circle((5.0, 30.0), 2.0)]),
                radius_m=np.full(n, 0.3),
                max_speed_m_s=2.0,
                parameters=AvoidanceParameters(),
                group=["a" if g else "b" for g in rng.random(n) < 0.5],
            )
        )
    return [_Opaque(term) for term in terms] if opaque else terms


def _controller(
    path: CatmullRomPath, case: str, n: int, seed: int, *, keep_lane: bool, opaque: bool
) -> NavigationController:
    rng = np.random.default_rng(seed)  # the same limits and terms for both controllers
    return NavigationController(
        path,
        **_limits(n, rng),
        parameters=NavigationParameters(
            nominal_speed_m_s=1.2, lookahead_s=2.0, edge_margin_m=1.0, keep_lane=keep_lane
        ),
        terms=_terms(case, n, rng, opaque),
    )


def _scene(path: CatmullRomPath, n: int, rng: np.random.Generator) -> tuple[FloatArray, ...]:
    s = rng.uniform(0.0, path.length_m, n)
    centre = path.point_at(s)[:, :2]
    tangent = path.tangent_at(s)
    # Lateral offsets from the centre line to beyond the edges.
    lateral = rng.uniform(-1.3, 1.3, n) * path.half_width_m
    position = centre + lateral[:, None] * np.column_stack([-tangent[:, 1], tangent[:, 0]])
    position[rng.random(n) < 0.05] = position[0]  # coincident robots
    heading = np.arctan2(tangent[:, 1], tangent[:, 0]) + rng.normal(0.0, 0.6, n)
    velocity = rng.uniform(0.0, 1.5, n)[:, None] * np.column_stack(
        [np.cos(heading), np.sin(heading)]
    )
    return position, velocity, heading


def _assert_equal(got: DesiredVelocity, expected: DesiredVelocity) -> None:
    np.testing.assert_array_equal(got.heading_rad, expected.heading_rad)
    np.testing.assert_array_equal(got.speed_m_s, expected.speed_m_s)


CASES = ("none", "herding", "herding_only", "fov", "groups", "one_herd", "obstacles")


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_fused_update_equals_the_step_by_step_one(case: str, closed: bool, seed: int) -> None:
    path = CLOSED if closed else OPEN
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(2, 150))
    keep_lane = bool(seed)
    fused = _controller(path, case, n, seed, keep_lane=keep_lane, opaque=False)
    plain = _controller(path, case, n, seed, keep_lane=keep_lane, opaque=True)
    position, velocity, yaw = _scene(path, n, rng)
    period_s = 0.05
    for update in range(6):  # the first without hints, the others from them
        active = rng.random(n) > 0.1  # faulted robots
        xy = position.copy()
        if update == 3:  # unreadable robots
            xy[rng.random(n) < 0.1] = np.nan
            yaw = np.where(rng.random(n) < 0.05, np.inf, yaw)
        state = make_state(xy, yaw_rad=yaw, velocity_xy_m_s=velocity, time_s=update * period_s)
        got = fused.update(state, period_s=period_s, active=active)
        with _step_by_step():
            expected = plain.update(state, period_s=period_s, active=active)
        _assert_equal(got, expected)
        np.testing.assert_array_equal(fused.hint_s_m, plain.hint_s_m)
        got_target, expected_target = fused.last_target, plain.last_target
        assert got_target is not None
        assert expected_target is not None
        for name in ("target_xy_m", "direction_xy", "speed_m_s", "edge_urgency", "outside"):
            np.testing.assert_array_equal(getattr(got_target, name), getattr(expected_target, name))
        yaw = np.where(np.isfinite(yaw), yaw, 0.0) + rng.normal(0.0, 0.05, n)
        position += velocity * period_s + rng.normal(0.0, 0.02, (n, 2))


def test_the_controller_fuses_herding_and_its_velocity_matching() -> None:
    herding, matching = herding_terms(HerdingParameters())
    assert isinstance(herding, HerdingTerm)
    assert isinstance(matching, VelocityMatchingTerm)
    calls: list[str] = []
    original: Callable[..., Any] = _herding_kernels.herding_vote_sums

    def spy(*arguments: Any) -> None:
        calls.append("fused")
        original(*arguments)

    controller = NavigationController(
        CLOSED,
        max_speed_m_s=np.full(3, 2.0),
        max_accel_m_s2=np.full(3, 1.5),
        max_turn_rate_rad_s=np.full(3, 2.5),
        parameters=NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0),
        terms=(herding, matching),
    )
    with mock.patch.object(_herding_kernels, "herding_vote_sums", spy):
        controller.update(make_state([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]), period_s=0.1)
    assert calls == ["fused"]
    assert herding.last_herd_position_xy_m is not None


def test_velocity_matching_of_another_herding_term_is_refused() -> None:
    herding = HerdingTerm(HerdingParameters())
    other = VelocityMatchingTerm(HerdingTerm(HerdingParameters()))
    controller = NavigationController(
        CLOSED,
        max_speed_m_s=np.full(2, 2.0),
        max_accel_m_s2=np.full(2, 1.5),
        max_turn_rate_rad_s=np.full(2, 2.5),
        parameters=NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0),
        terms=(herding,),
    )
    state = make_state([[0.0, 0.0], [2.0, 0.0]])
    controller.update(state, period_s=0.1)
    context = herding._context
    assert context is not None
    with pytest.raises(ValueError, match="another herding term"):
        herding.vote_sums(context, nominal_speed_m_s=1.0, matching=other)


@pytest.mark.parametrize("keep_lane", [False, True])
@pytest.mark.parametrize("path", [CLOSED, OPEN])
def test_fused_path_following_equals_its_numpy_steps(keep_lane: bool, path: CatmullRomPath) -> None:
    rng = np.random.default_rng(7)
    following = PathFollowing(
        path,
        nominal_speed_m_s=1.5,
        lookahead_s=3.0,
        edge_margin_m=2.0,
        braking_decel_m_s2=rng.uniform(0.5, 2.0, 300),
        keep_lane=keep_lane,
    )
    position, velocity, _ = _scene(path, 300, rng)
    got = following.compute(position, velocity)
    with _step_by_step():
        expected = following.compute(position, velocity)
    for name in (
        "target_xy_m",
        "direction_xy",
        "speed_m_s",
        "speed_limit_m_s",
        "remaining_m",
        "outside",
        "edge_urgency",
        "along_track_speed_m_s",
        "lateral_speed_m_s",
    ):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name))


def test_usable_readings_match_the_numpy_test() -> None:
    rng = np.random.default_rng(3)
    n = 400
    position = rng.normal(0.0, 10.0, (n, 2))
    velocity = rng.normal(0.0, 1.0, (n, 2))
    yaw = rng.uniform(-4.0, 4.0, n)
    position[rng.random((n, 2)) < 0.05] = np.nan
    position[rng.random((n, 2)) < 0.05] = 2e9
    velocity[rng.random((n, 2)) < 0.05] = -np.inf
    velocity[rng.random((n, 2)) < 0.05] = 2e6
    yaw[rng.random(n) < 0.05] = np.nan
    active = rng.random(n) < 0.8
    with np.errstate(invalid="ignore"):
        expected = (np.abs(position) <= 1e9).all(axis=1)
        expected &= (np.abs(velocity) <= 1e6).all(axis=1)
    expected &= np.isfinite(yaw)
    usable = np.empty(n, dtype=np.bool_)
    enabled = np.empty(n, dtype=np.bool_)
    every = _steering_kernels.usable_readings(
        position, velocity, yaw, active, 1e9, 1e6, usable, enabled
    )
    np.testing.assert_array_equal(usable, expected)
    np.testing.assert_array_equal(enabled, expected & active)
    assert every == bool(expected.all())
    # ``active`` may be the usable array itself (every robot navigated).
    _steering_kernels.usable_readings(position, velocity, yaw, usable, 1e9, 1e6, usable, enabled)
    np.testing.assert_array_equal(enabled, expected)
