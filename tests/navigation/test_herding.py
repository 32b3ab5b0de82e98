"""Herding (eq. 3–5) and velocity matching: hand-computed cases, edge cases, properties."""

from __future__ import annotations

import doctest
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import herdsman.controller.navigation.herding as herding_module
from herdsman.config import team_from_dict
from herdsman.config.schema import HerdingConfig
from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.types import FloatArray, IntArray
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import (
    WEIGHT_DISTANCE_FLOOR_FRACTION,
    HerdingParameters,
    HerdingTerm,
    VelocityMatchingTerm,
    herd_direction_xy,
    herd_positions,
    herd_speed_m_s,
    herding_terms,
    hidden_neighbours,
)
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.terms import NavigationContext, TermOutput
from herdsman.service.assembly import assemble
from tests.contract.specs import DIFF_DRIVE_LIMITS, POINT_MASS_LIMITS
from tests.navigation.courses import loop_points
from tests.navigation.states import make_state

D = 2.0
PERIOD_S = 0.1
NAVIGATION = NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=2.0, edge_margin_m=1.0)
STRAIGHT = CatmullRomPath([[-100.0, 0.0], [100.0, 0.0]], closed=False)
EAST = [1.0, 0.0]
NORTH = [0.0, 1.0]


def _herd_xy(xy: list[list[float]], index: list[list[int]]) -> FloatArray:
    return herd_positions(xy, index, spacing_m=D, coincident_direction_xy=NORTH).herd_xy_m


# --- eq. 3: desired position relative to the neighbours -------------------------------------


def test_two_robots_farther_than_d_each_move_to_d_from_the_other() -> None:
    # A (0, 0), B (3, 0): p_A = B + 2·(A − B)/3 = (1, 0); p_B = A + 2·(B − A)/3 = (2, 0).
    np.testing.assert_allclose(_herd_xy([[0.0, 0.0], [3.0, 0.0]], [[1], [0]]), [[1, 0], [2, 0]])


def test_two_robots_closer_than_d_each_back_away_to_d() -> None:
    # A (0, 0), B (1, 0): p_A = (1, 0) + 2·(−1, 0) = (−1, 0); p_B = (0, 0) + 2·(1, 0) = (2, 0).
    np.testing.assert_allclose(
        _herd_xy([[0.0, 0.0], [1.0, 0.0]], [[1], [0]]), [[-1.0, 0.0], [2.0, 0.0]]
    )


def test_a_diagonal_pair_keeps_its_line() -> None:
    # A (0, 0), B (3, 4), d = 5: p_A = B + 2·(−3, −4)/5 = (1.8, 2.4), 2 m from B toward A.
    herd = _herd_xy([[0.0, 0.0], [3.0, 4.0]], [[1], [0]])
    np.testing.assert_allclose(herd[0], [1.8, 2.4])
    np.testing.assert_allclose(herd[1], [1.2, 1.6])
    assert math.dist(herd[0], (3.0, 4.0)) == pytest.approx(D)


def test_three_in_a_line_the_middle_robot_weighs_its_near_neighbour_more() -> None:
    # A (0, 0), B (1, 0), C (5, 0). For B: p from A = A + 2·(1, 0) = (2, 0) at d = 1;
    # p from C = C + 2·(−1, 0) = (3, 0) at d = 4. Inverse-distance weights 1 and 1/4,
    # normalised 0.8 and 0.2: h = 0.8·2 + 0.2·3 = 2.2 (the plain mean would give 2.5).
    xy = [[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]]
    out = herd_positions(xy, [[1, 2], [0, 2], [1, 0]], spacing_m=D, coincident_direction_xy=NORTH)
    np.testing.assert_allclose(out.herd_xy_m[1], [2.2, 0.0])
    np.testing.assert_allclose(out.weight[1], [0.8, 0.2])
    np.testing.assert_allclose(out.neighbour_target_xy_m[1], [[2.0, 0.0], [3.0, 0.0]])
    # For A, with both listed: p_B = (−1, 0) at d = 1, p_C = (3, 0) at d = 5, weights 5/6
    # and 1/6: h = −5/6 + 3/6 = −1/3.
    np.testing.assert_allclose(out.herd_xy_m[0], [-1.0 / 3.0, 0.0])
    # For C: p_B = (3, 0) at d = 4 (weight 1/4), p_A = (2, 0) at d = 5 (weight 1/5):
    # h = (3/4 + 2/5) / (1/4 + 1/5) = 23/9.
    np.testing.assert_allclose(out.herd_xy_m[2], [23.0 / 9.0, 0.0])
    np.testing.assert_allclose(out.weight.sum(axis=1), 1.0)


def test_an_l_shape_combines_perpendicular_neighbours() -> None:
    # A (0, 0) at the corner, B (1, 0), C (0, 3): p_B = (−1, 0) with weight 1, p_C = (0, 1)
    # with weight 1/3; normalised 3/4 and 1/4: h = (−3/4, 1/4).
    xy = [[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]]
    herd = _herd_xy(xy, [[1, 2], [-1, -1], [-1, -1]])
    np.testing.assert_allclose(herd[0], [-0.75, 0.25])
    np.testing.assert_allclose(herd[1:], xy[1:])  # no neighbours: h = x, no error


def test_a_square_of_side_d_seen_along_its_sides_is_an_equilibrium() -> None:
    # Each corner herds with its two side neighbours at D: both points are the corner itself.
    xy = np.array([[0.0, 0.0], [D, 0.0], [D, D], [0.0, D]])
    out = herd_positions(
        xy, [[1, 3], [0, 2], [1, 3], [0, 2]], spacing_m=D, coincident_direction_xy=NORTH
    )
    np.testing.assert_allclose(out.herd_xy_m, xy, atol=1e-12)


def test_near_neighbours_weigh_at_most_as_if_at_the_floor_distance() -> None:
    floor_m = WEIGHT_DISTANCE_FLOOR_FRACTION * D
    xy = [[0.0, 0.0], [floor_m / 10.0, 0.0], [4.0, 0.0]]
    out = herd_positions(xy, [[1, 2], [0, 2], [1, 0]], spacing_m=D, coincident_direction_xy=NORTH)
    raw = np.array([1.0 / floor_m, 1.0 / 4.0])
    np.testing.assert_allclose(out.weight[0], raw / raw.sum())


# --- hidden neighbours ------------------------------------------------------------------------


def test_a_neighbour_behind_a_nearer_one_is_hidden() -> None:
    xy = [[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]]
    hidden = hidden_neighbours(xy, [[1, 2], [0, 2], [1, 0]])
    # From A, C stands behind B; from B both are in view; from C, A stands behind B.
    np.testing.assert_array_equal(hidden, [[False, True], [False, False], [False, True]])


def test_a_neighbour_off_to_the_side_is_not_hidden() -> None:
    # From A (0, 0) with B at (1, 0): C at (1.5, 2) has r_B·r_C = 1.5 > |r_B|² = 1, so the
    # angle at B of A, B, C is obtuse and C is hidden; E at (0.5, 2) has r_B·r_E = 0.5 < 1
    # and stays visible (it is nearer than C and hides C as well).
    hidden = hidden_neighbours(
        [[0.0, 0.0], [1.0, 0.0], [1.5, 2.0], [0.5, 2.0]], [[1, 2, 3]] + [[-1] * 3] * 3
    )
    np.testing.assert_array_equal(hidden[0], [False, True, False])
    assert not hidden[1:].any()


def test_coincident_neighbours_are_never_hidden_and_hide_nobody() -> None:
    hidden = hidden_neighbours([[0.0, 0.0], [0.0, 0.0], [3.0, 0.0]], [[1, 2], [0, 2], [0, 1]])
    assert not hidden[:2].any()


# --- eq. 4–5: the PD law, and the speed law --------------------------------------------------


def test_the_pd_law_against_hand_values() -> None:
    # v = (1, 0), e = (0, 2), ė = (0, −0.5), kp = 0.5, kd = 1: (1, 0 + 1 − 0.5) = (1, 0.5).
    # v = (0.5, 0.5), e = (2, −1), ė = (−0.2, 0.4), kp = 0.25, kd = 0.5:
    #   (0.5 + 0.5 − 0.1, 0.5 − 0.25 + 0.2) = (0.9, 0.45).
    first = herd_direction_xy([[1.0, 0.0]], [[0.0, 2.0]], [[0.0, -0.5]], kp_per_s=0.5, kd=1.0)
    np.testing.assert_allclose(first, [[1.0, 0.5]])
    assert math.atan2(first[0, 1], first[0, 0]) == pytest.approx(math.atan(0.5))
    second = herd_direction_xy([[0.5, 0.5]], [[2.0, -1.0]], [[-0.2, 0.4]], kp_per_s=0.25, kd=0.5)
    np.testing.assert_allclose(second, [[0.9, 0.45]])


def test_with_kd_one_the_law_follows_the_neighbours_velocity() -> None:
    velocity = np.array([[1.0, 0.3]])
    neighbours = np.array([[0.2, 1.1]])
    error = np.array([[0.4, -0.2]])
    vector = herd_direction_xy(velocity, error, neighbours - velocity, kp_per_s=2.0, kd=1.0)
    np.testing.assert_allclose(vector, neighbours + 2.0 * error)


def test_the_speed_law_against_hand_values() -> None:
    # v_ref = 1, k_v = 0.5: error 0.4 m ahead → 1.2; 4 m behind → max(1 − 2, 0) = 0; an error
    # across the heading changes nothing.
    speed = herd_speed_m_s(
        1.0, [[0.4, 3.0], [-4.0, 0.0], [0.0, 2.0]], [EAST, EAST, EAST], speed_gain_per_s=0.5
    )
    np.testing.assert_allclose(speed, [1.2, 0.0, 1.0])


# --- coincident robots, no neighbours, a single robot ---------------------------------------


def test_a_coincident_pair_separates_across_the_given_direction() -> None:
    # Robot 1 (the larger index) goes to the +north side of robot 0, robot 0 to the −north
    # side of robot 1: the pair separates.
    out = herd_positions(
        [[5.0, 5.0], [5.0, 5.0]], [[1], [0]], spacing_m=D, coincident_direction_xy=NORTH
    )
    np.testing.assert_allclose(out.herd_xy_m, [[5.0, 3.0], [5.0, 7.0]])
    assert np.isfinite(out.weight).all()


def test_three_coincident_robots_give_finite_herding_positions() -> None:
    xy = [[1.0, 1.0]] * 3
    out = herd_positions(xy, [[1, 2], [0, 2], [0, 1]], spacing_m=D, coincident_direction_xy=EAST)
    assert np.isfinite(out.herd_xy_m).all()
    # Robot 0 is below both others: −east twice; robot 2 above both: +east; robot 1 between.
    np.testing.assert_allclose(out.herd_xy_m, [[-1.0, 1.0], [1.0, 1.0], [3.0, 1.0]])


def test_no_neighbours_means_no_error_and_no_weight() -> None:
    out = herd_positions(
        [[1.0, 2.0], [50.0, 0.0]], [[-1, -1], [-1, -1]], spacing_m=D, coincident_direction_xy=NORTH
    )
    np.testing.assert_array_equal(out.herd_xy_m, [[1.0, 2.0], [50.0, 0.0]])
    np.testing.assert_array_equal(out.weight, 0.0)
    np.testing.assert_array_equal(out.has_neighbours, [False, False])


class _Spy:
    """A zero-weight term that records the contexts it is given."""

    def __init__(self) -> None:
        self.contexts: list[NavigationContext] = []

    def compute(self, context: NavigationContext) -> TermOutput:
        self.contexts.append(context)
        n = context.position_xy_m.shape[0]
        return TermOutput(direction_xy=np.zeros((n, 2)), weight=np.zeros(n))


def _limits(n: int) -> dict[str, FloatArray]:
    """Alternating differential-drive and point-mass limits."""
    limits = [DIFF_DRIVE_LIMITS if k % 2 == 0 else POINT_MASS_LIMITS for k in range(n)]
    return {
        "max_speed_m_s": np.array([lim.max_speed_m_s for lim in limits]),
        "max_accel_m_s2": np.array([lim.max_accel_m_s2 for lim in limits]),
        "max_turn_rate_rad_s": np.array([lim.max_turn_rate_rad_s for lim in limits]),
    }


def _herding_controller(
    path: CatmullRomPath,
    n: int,
    parameters: HerdingParameters | None = None,
    group_index: IntArray | list[int] | None = None,
    limits: dict[str, FloatArray] | None = None,
) -> tuple[NavigationController, HerdingTerm, _Spy]:
    terms = list(herding_terms(parameters or HerdingParameters(spacing_m=D), group_index))
    herding = terms[0]
    assert isinstance(herding, HerdingTerm)
    spy = _Spy()
    controller = NavigationController(
        path, parameters=NAVIGATION, terms=[*terms, spy], **(limits or _limits(n))
    )
    return controller, herding, spy


def test_a_single_robot_and_robots_out_of_sight_get_no_herding_vote() -> None:
    for xy in ([[0.0, 0.0]], [[0.0, 0.0], [20.0, 0.0]]):
        n = len(xy)
        controller, herding, spy = _herding_controller(STRAIGHT, n)
        state = make_state(xy, velocity_xy_m_s=np.tile(EAST, (n, 1)))
        desired = controller.update(state, period_s=PERIOD_S)
        vote = herding.compute(spy.contexts[-1])
        np.testing.assert_array_equal(vote.weight, 0.0)
        np.testing.assert_array_equal(herding.last_error_xy_m, 0.0)
        assert np.isfinite(desired.heading_rad).all()
        assert np.isfinite(desired.speed_m_s).all()
        alone = NavigationController(STRAIGHT, parameters=NAVIGATION, **_limits(n))
        reference = alone.update(state, period_s=PERIOD_S)
        np.testing.assert_allclose(desired.heading_rad, reference.heading_rad, atol=1e-12)
        np.testing.assert_allclose(desired.speed_m_s, reference.speed_m_s, atol=1e-12)


def test_coincident_robots_on_a_path_are_pushed_apart_across_it_without_nan() -> None:
    controller, herding, _spy = _herding_controller(STRAIGHT, 3)
    state = make_state([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], velocity_xy_m_s=[EAST] * 3)
    desired = controller.update(state, period_s=PERIOD_S)
    assert np.isfinite(desired.heading_rad).all()
    assert np.isfinite(desired.speed_m_s).all()
    herd = herding.last_herd_position_xy_m
    assert herd is not None
    # The path's left normal is +y: the lowest index is sent right, the highest left.
    np.testing.assert_allclose(herd[:, 1], [-2.0, 0.0, 2.0])
    assert desired.heading_rad[0] < 0.0 < desired.heading_rad[2]


# --- the term in the controller ------------------------------------------------------------


def test_a_robot_behind_its_herding_position_speeds_up_and_steers_toward_it() -> None:
    # Leader at (10, 0), follower at (7, 1), both at 1 m/s east: the follower's point is 2 m
    # from the leader on their line, ahead of the follower and to its right, so it steers
    # right of east and asks for more than the nominal speed (ė = 0: both move alike).
    params = HerdingParameters(spacing_m=D, velocity_matching_weight=0.0)
    controller, herding, spy = _herding_controller(STRAIGHT, 2, params)
    velocity = np.tile(EAST, (2, 1))
    state = make_state([[10.0, 0.0], [7.0, 1.0]], velocity_xy_m_s=velocity)
    controller.update(state, period_s=PERIOD_S)
    context = spy.contexts[-1]
    vote = herding.compute(context)
    away = np.array([7.0, 1.0]) - np.array([10.0, 0.0])
    point = np.array([10.0, 0.0]) + D * away / np.linalg.norm(away)
    herd = herding.last_herd_position_xy_m
    assert herd is not None
    np.testing.assert_allclose(herd[1], point)
    error = point - np.array([7.0, 1.0])
    expected = velocity[1] + params.kp_per_s * error  # ė = 0: both move alike
    np.testing.assert_allclose(vote.direction_xy[1], expected)
    assert vote.speed_m_s is not None
    assert vote.speed_m_s[1] == pytest.approx(1.0 + params.speed_gain_per_s * error[0])
    assert vote.weight[1] == pytest.approx(params.weight)  # |b| ≥ v_ref: full confidence
    neighbourhood = herding.last_neighbourhood
    assert neighbourhood is not None
    np.testing.assert_array_equal(neighbourhood.index[:, 0], [1, 0])


def test_a_group_at_rest_does_not_vote_with_the_direction_of_small_errors() -> None:
    params = HerdingParameters(spacing_m=D)
    controller, herding, spy = _herding_controller(STRAIGHT, 2, params)
    controller.update(make_state([[0.0, 0.0], [2.1, 0.0]]), period_s=PERIOD_S)
    vote = herding.compute(spy.contexts[-1])
    # |b| = kp · 0.1 m = 0.1 m/s against v_ref = 1 m/s: a tenth of the weight.
    np.testing.assert_allclose(vote.weight, params.weight * params.kp_per_s * 0.1, rtol=1e-9)


def test_robots_herd_only_within_their_group_unless_told_otherwise() -> None:
    xy = [[0.0, 0.0], [1.0, 0.0], [2.2, 0.0], [3.5, 0.0]]
    groups = [0, 1, 0, 1]
    for same_group_only, expected in ((True, [2, 3, 0, 1]), (False, [1, 0, 1, 2])):
        params = HerdingParameters(spacing_m=D, same_group_only=same_group_only)
        controller, herding, _ = _herding_controller(STRAIGHT, 4, params, groups)
        controller.update(make_state(xy), period_s=PERIOD_S)
        neighbourhood = herding.last_neighbourhood
        assert neighbourhood is not None
        np.testing.assert_array_equal(neighbourhood.index[:, 0], expected)


def test_inactive_robots_are_nobodys_herd_mates() -> None:
    controller, herding, _ = _herding_controller(STRAIGHT, 3)
    state = make_state([[0.0, 0.0], [1.0, 0.0], [2.5, 0.0]])
    controller.update(state, period_s=PERIOD_S, active=np.array([True, False, True]))
    neighbourhood = herding.last_neighbourhood
    assert neighbourhood is not None
    np.testing.assert_array_equal(neighbourhood.index[:, 0], [2, -1, 0])


def test_a_narrow_field_of_view_sees_only_ahead() -> None:
    params = HerdingParameters(spacing_m=D, fov_deg=120.0)
    controller, herding, _ = _herding_controller(STRAIGHT, 2, params)
    controller.update(make_state([[0.0, 0.0], [1.5, 0.0]], yaw_rad=0.0), period_s=PERIOD_S)
    neighbourhood = herding.last_neighbourhood
    assert neighbourhood is not None
    np.testing.assert_array_equal(neighbourhood.index[:, 0], [1, -1])  # the leader sees nobody


def test_hidden_neighbours_are_left_out_of_the_neighbourhood() -> None:
    controller, herding, _ = _herding_controller(STRAIGHT, 3)
    controller.update(make_state([[0.0, 0.0], [1.0, 0.0], [3.5, 0.0]]), period_s=PERIOD_S)
    neighbourhood = herding.last_neighbourhood
    assert neighbourhood is not None
    np.testing.assert_array_equal(neighbourhood.index[:, :2], [[1, -1], [0, 2], [1, -1]])
    np.testing.assert_allclose(neighbourhood.distance_m[:, 0], [1.0, 1.0, 2.5])
    assert np.isinf(neighbourhood.distance_m[0, 1])


def test_velocity_matching_heads_the_neighbours_way_sharing_one_search() -> None:
    controller, herding, spy = _herding_controller(STRAIGHT, 3)
    velocity = [[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]]
    controller.update(
        make_state([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], velocity_xy_m_s=velocity),
        period_s=PERIOD_S,
    )
    context = spy.contexts[-1]
    matching = VelocityMatchingTerm(herding)
    assert matching.herding is herding
    assert herding.neighbourhood(context) is herding.last_neighbourhood  # searched once
    vote = matching.compute(context)
    # Robot 0 sees 1 and 2 (r_1·r_2 = 4 = |r_1|²: a right angle at 1, so 2 is not hidden);
    # robot 2 sees 1 and 0 likewise (r_1 = (0, −2), r_0 = (−2, −2)).
    np.testing.assert_allclose(vote.direction_xy[0], [0.3, 0.9])
    np.testing.assert_allclose(vote.direction_xy[2], [0.5, 0.5])
    assert vote.speed_m_s is None
    expected_weight = 0.5 * min(1.0, math.hypot(0.3, 0.9))
    assert vote.weight[0] == pytest.approx(expected_weight)


def test_herding_terms_adds_velocity_matching_only_when_it_weighs_something() -> None:
    both = herding_terms(HerdingParameters(velocity_matching_weight=0.5))
    assert [type(term) for term in both] == [HerdingTerm, VelocityMatchingTerm]
    assert isinstance(both[1], VelocityMatchingTerm)
    assert both[1].herding is both[0]
    assert [type(t) for t in herding_terms(HerdingParameters(velocity_matching_weight=0.0))] == [
        HerdingTerm
    ]


def test_a_group_index_of_another_length_is_refused() -> None:
    controller, _, _ = _herding_controller(STRAIGHT, 2, group_index=[0, 0, 1])
    with pytest.raises(ValueError, match="group_index has 3 robots"):
        controller.update(make_state([[0.0, 0.0], [1.0, 0.0]]), period_s=PERIOD_S)
    with pytest.raises(ValueError, match="integers"):
        HerdingTerm(HerdingParameters(), group_index=[0.5, 1.0])
    term = HerdingTerm(HerdingParameters(), group_index=[3, 1])
    assert term.group_index is not None
    assert not term.group_index.flags.writeable


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"spacing_m": 0.0}, "spacing_m must be finite and > 0"),
        ({"spacing_m": 6.0}, "must be less than view_radius_m"),
        ({"view_radius_m": math.inf}, "view_radius_m must be finite"),
        ({"fov_deg": 361.0}, "fov_deg must be at most 360"),
        ({"n_neighbours": 0}, "n_neighbours must be at least 1"),
        ({"n_neighbours": 2.0}, "n_neighbours must be an integer"),
        ({"n_neighbours": True}, "n_neighbours must be an integer"),
        ({"kp_per_s": -1.0}, "kp_per_s must be finite and ≥ 0"),
        ({"kd": math.nan}, "kd must be finite"),
        ({"weight": -0.1}, "weight must be finite"),
        ({"speed_gain_per_s": math.inf}, "speed_gain_per_s"),
        ({"same_group_only": 1}, "same_group_only must be a bool"),
    ],
)
def test_bad_parameters_are_refused(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        HerdingParameters(**overrides)  # type: ignore[arg-type]


def test_the_examples_in_the_docstrings_hold() -> None:
    result = doctest.testmod(herding_module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 5
    assert result.failed == 0


# --- assembly ----------------------------------------------------------------------------


def _team(herding: dict[str, object]) -> dict[str, object]:
    return {
        "name": "t",
        "course": {"file": "oval"},
        "navigation": {"herding": herding},
        "groups": [
            {"name": "b", "type": "diff_drive", "count": 2},
            {"name": "a", "type": "point_mass", "count": 2},
        ],
        "robots": [{"name": "solo", "type": "diff_drive"}],
    }


def test_the_team_file_switches_herding_on_with_its_parameters_and_groups() -> None:
    team = assemble(team_from_dict(_team({"spacing_m": 1.5, "kp_per_s": 0.7, "fov_deg": 270.0})))
    navigation = team.navigation()
    herding = navigation.terms[0]
    assert isinstance(herding, HerdingTerm)
    assert isinstance(navigation.terms[1], VelocityMatchingTerm)
    assert herding.parameters == HerdingParameters(spacing_m=1.5, kp_per_s=0.7, fov_deg=270.0)
    assert herding.group_index is not None
    groups = herding.group_index.tolist()
    assert groups[0] == groups[1] != groups[2] == groups[3] != groups[4] != groups[0]
    off = assemble(team_from_dict(_team({"enabled": False}))).navigation()
    assert not any(isinstance(term, HerdingTerm | VelocityMatchingTerm) for term in off.terms)


def test_the_team_file_defaults_are_the_parameters_defaults() -> None:
    defaults = HerdingConfig().model_dump()
    assert defaults.pop("enabled") is True
    assert HerdingParameters(**defaults) == HerdingParameters()


# --- properties of the whole controller with herding ---------------------------------------

_LOOP = CatmullRomPath(loop_points(), closed=True)
_HERDING = HerdingParameters(spacing_m=D, view_radius_m=6.0, fov_deg=300.0)


def _rotation(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


@dataclass
class Scene:
    xy_m: FloatArray
    yaw_rad: FloatArray
    velocity_xy_m_s: FloatArray
    group: IntArray

    def transformed(self, angle_rad: float, shift_m: FloatArray) -> Scene:
        rotation = _rotation(angle_rad)
        return Scene(
            self.xy_m @ rotation.T + shift_m,
            self.yaw_rad + angle_rad,
            self.velocity_xy_m_s @ rotation.T,
            self.group,
        )

    def permuted(self, order: IntArray) -> Scene:
        return Scene(
            self.xy_m[order], self.yaw_rad[order], self.velocity_xy_m_s[order], self.group[order]
        )

    def state(self):  # type: ignore[no-untyped-def]
        return make_state(self.xy_m, yaw_rad=self.yaw_rad, velocity_xy_m_s=self.velocity_xy_m_s)


def _generic(xy: FloatArray, yaw: FloatArray) -> bool:
    """No near-ties that a rounding error could flip: distances, view radius, cone, hiding."""
    offset = xy[None, :, :] - xy[:, None, :]
    distance = np.hypot(offset[..., 0], offset[..., 1])
    n = xy.shape[0]
    off_diagonal = ~np.eye(n, dtype=bool)
    if (distance[off_diagonal] < 1e-2).any():
        return False
    if (np.abs(distance[off_diagonal] - _HERDING.view_radius_m) < 1e-6).any():
        return False
    forward = np.column_stack([np.cos(yaw), np.sin(yaw)])
    along = np.einsum("ijd,id->ij", offset, forward)
    half = math.cos(_HERDING.fov_rad / 2.0)
    if (np.abs(along - half * distance)[off_diagonal] < 1e-6).any():
        return False
    between = np.einsum("aid,ajd->aij", offset, offset)
    square = np.einsum("aid,aid->ai", offset, offset)
    margin = np.abs(between - square[:, :, None])
    triple = off_diagonal[:, :, None] & off_diagonal[:, None, :] & ~np.eye(n, dtype=bool)[None]
    return not (margin[triple] < 1e-6).any()


@st.composite
def _groups_near_the_loop(draw: st.DrawFn) -> Scene:
    """2–7 robots within a few metres of one another near the loop's centre line."""
    n = draw(st.integers(2, 7))
    s0 = draw(st.floats(0.0, 1.0)) * _LOOP.length_m
    along = np.array([draw(st.floats(-6.0, 6.0)) for _ in range(n)])
    lateral = np.array([draw(st.floats(-4.5, 4.5)) for _ in range(n)])
    s = s0 + along
    tangent = _LOOP.tangent_at(s)
    xy = _LOOP.point_at(s)[:, :2] + lateral[:, None] * np.column_stack(
        [-tangent[:, 1], tangent[:, 0]]
    )
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0]) + np.array(
        [draw(st.floats(-1.5, 1.5)) for _ in range(n)]
    )
    speed = np.array([draw(st.floats(0.0, 2.0)) for _ in range(n)])
    slip = np.array([draw(st.floats(-0.3, 0.3)) for _ in range(n)])
    velocity = speed[:, None] * np.column_stack([np.cos(yaw + slip), np.sin(yaw + slip)])
    group = np.array([draw(st.integers(0, 1)) for _ in range(n)], dtype=np.intp)
    return Scene(xy, yaw, velocity, group)


def _updates(
    path: CatmullRomPath, scene: Scene, limits: dict[str, FloatArray]
) -> list[DesiredVelocity]:
    controller, _, _ = _herding_controller(path, scene.xy_m.shape[0], _HERDING, scene.group, limits)
    state = scene.state()
    return [controller.update(state, period_s=PERIOD_S) for _ in range(2)]


@settings(max_examples=60, deadline=None)
@given(
    _groups_near_the_loop(),
    st.floats(-math.pi, math.pi),
    st.tuples(st.floats(-500.0, 500.0), st.floats(-500.0, 500.0)),
)
def test_moving_the_whole_scene_turns_headings_with_it_and_keeps_speeds(
    scene: Scene, angle_rad: float, shift: tuple[float, float]
) -> None:
    assume(_generic(scene.xy_m, scene.yaw_rad))
    shift_m = np.array(shift)
    moved_path = CatmullRomPath(loop_points() @ _rotation(angle_rad).T + shift_m, closed=True)
    limits = _limits(scene.xy_m.shape[0])
    original = _updates(_LOOP, scene, limits)
    moved = _updates(moved_path, scene.transformed(angle_rad, shift_m), limits)
    for before, after in zip(original, moved, strict=True):
        np.testing.assert_allclose(after.speed_m_s, before.speed_m_s, atol=1e-6)
        turned = wrap_angles(after.heading_rad - before.heading_rad - angle_rad)
        np.testing.assert_allclose(turned, 0.0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(_groups_near_the_loop(), st.randoms(use_true_random=False))
def test_permuting_robots_permutes_the_outputs(scene: Scene, rng: object) -> None:
    assume(_generic(scene.xy_m, scene.yaw_rad))
    n = scene.xy_m.shape[0]
    order = np.arange(n)
    rng.shuffle(order)  # type: ignore[attr-defined]
    limits = _limits(n)
    original = _updates(_LOOP, scene, limits)
    permuted = _updates(_LOOP, scene.permuted(order), {k: v[order] for k, v in limits.items()})
    for before, after in zip(original, permuted, strict=True):
        np.testing.assert_allclose(after.speed_m_s, before.speed_m_s[order], atol=1e-9)
        turned = wrap_angles(after.heading_rad - before.heading_rad[order])
        np.testing.assert_allclose(turned, 0.0, atol=1e-9)


@st.composite
def _anywhere(draw: st.DrawFn) -> Scene:
    """Any finite poses and velocities, often piled on top of one another."""
    n = draw(st.integers(1, 8))
    finite = st.floats(allow_nan=False, allow_infinity=False)
    coordinate = st.one_of(st.floats(-20.0, 20.0), st.floats(-1e9, 1e9), finite)
    points = [(draw(coordinate), draw(coordinate)) for _ in range(n)]
    xy = np.array(points, dtype=np.float64)
    if n > 1 and draw(st.booleans()):
        xy[1:] = (
            xy[0] + np.array([draw(st.floats(-1.0, 1.0)) * 1e-12 for _ in range(n - 1)])[:, None]
        )
    yaw = np.array([draw(finite) for _ in range(n)])
    velocity = np.array([[draw(coordinate), draw(coordinate)] for _ in range(n)])
    group = np.array([draw(st.integers(0, 2)) for _ in range(n)], dtype=np.intp)
    return Scene(xy, yaw, velocity, group)


@settings(max_examples=80, deadline=None)
@given(_anywhere(), st.booleans(), st.floats(1e-3, 5.0), st.sampled_from([30.0, 200.0, 360.0]))
def test_outputs_are_finite_and_within_the_limits_for_any_finite_input(
    scene: Scene, same_group_only: bool, period_s: float, fov_deg: float
) -> None:
    n = scene.xy_m.shape[0]
    parameters = HerdingParameters(
        spacing_m=D, fov_deg=fov_deg, same_group_only=same_group_only, kp_per_s=5.0, kd=2.0
    )
    limits = _limits(n)
    controller, herding, _ = _herding_controller(_LOOP, n, parameters, scene.group, limits)
    state = scene.state()
    for _ in range(3):
        desired = controller.update(state, period_s=period_s)
        assert np.isfinite(desired.heading_rad).all()
        assert np.isfinite(desired.speed_m_s).all()
        assert (desired.speed_m_s >= 0.0).all()
        assert (desired.speed_m_s <= limits["max_speed_m_s"]).all()
        turn = np.abs(wrap_angles(desired.heading_rad - wrap_angles(scene.yaw_rad)))
        # The yaw's own rounding: a heading of 2e9 rad is only known to 2.4e-7 rad.
        rounding = 1e-9 + 8.0 * np.spacing(np.minimum(np.abs(scene.yaw_rad), 1e300))
        assert (turn <= limits["max_turn_rate_rad_s"] * period_s + rounding).all()
        herd = herding.last_herd_position_xy_m
        assert herd is not None
        assert np.isfinite(herd).all()
