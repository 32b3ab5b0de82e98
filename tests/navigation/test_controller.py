from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import FloatArray, Health
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.terms import NavigationContext, TermOutput
from herdsman.controller.robot_models import DIFF_DRIVE, POINT_MASS
from tests.navigation.courses import hairpin_points, loop_points
from tests.navigation.states import DIFF_DRIVE_LIMITS, POINT_MASS_LIMITS, make_state, spec_of_models

PARAMETERS = NavigationParameters(nominal_speed_m_s=1.5, lookahead_s=2.0, edge_margin_m=1.0)
PERIOD_S = 0.1


def _limits(n: int) -> dict[str, FloatArray]:
    """Alternating differential-drive and point-mass limits."""
    limits = [DIFF_DRIVE_LIMITS if k % 2 == 0 else POINT_MASS_LIMITS for k in range(n)]
    return {
        "max_speed_m_s": np.array([lim.max_speed_m_s for lim in limits]),
        "max_accel_m_s2": np.array([lim.max_accel_m_s2 for lim in limits]),
        "max_turn_rate_rad_s": np.array([lim.max_turn_rate_rad_s for lim in limits]),
    }


def _controller(path: CatmullRomPath, n: int, **kwargs: object) -> NavigationController:
    return NavigationController(path, parameters=PARAMETERS, **_limits(n), **kwargs)  # type: ignore[arg-type]


def _rotation(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


@dataclass
class Scene:
    xy_m: FloatArray
    yaw_rad: FloatArray
    velocity_xy_m_s: FloatArray

    def transformed(self, angle_rad: float, shift_m: FloatArray) -> Scene:
        rotation = _rotation(angle_rad)
        return Scene(
            self.xy_m @ rotation.T + shift_m,
            self.yaw_rad + angle_rad,
            self.velocity_xy_m_s @ rotation.T,
        )

    def permuted(self, order: np.ndarray) -> Scene:
        return Scene(self.xy_m[order], self.yaw_rad[order], self.velocity_xy_m_s[order])

    def state(self):  # type: ignore[no-untyped-def]
        return make_state(self.xy_m, yaw_rad=self.yaw_rad, velocity_xy_m_s=self.velocity_xy_m_s)


_LOOP = CatmullRomPath(loop_points(), closed=True)


@st.composite
def _robots_near_the_loop(draw: st.DrawFn) -> Scene:
    """Robots within 8 m of the loop's centre line (its bends are 12 m or wider)."""
    n = draw(st.integers(1, 6))
    unit = st.floats(0.0, 1.0)
    s = np.array([draw(unit) for _ in range(n)]) * _LOOP.length_m
    lateral = np.array([draw(st.floats(-8.0, 8.0)) for _ in range(n)])
    tangent = _LOOP.tangent_at(s)
    xy = _LOOP.point_at(s)[:, :2] + lateral[:, None] * np.column_stack(
        [-tangent[:, 1], tangent[:, 0]]
    )
    yaw = np.array([draw(st.floats(-math.pi, math.pi)) for _ in range(n)])
    speed = np.array([draw(st.floats(0.0, 2.5)) for _ in range(n)])
    slip = np.array([draw(st.floats(-0.5, 0.5)) for _ in range(n)])
    velocity = speed[:, None] * np.column_stack([np.cos(yaw + slip), np.sin(yaw + slip)])
    return Scene(xy, yaw, velocity)


def _two_updates(path: CatmullRomPath, scene: Scene) -> list[DesiredVelocity]:
    """The first update (no hints) and a second one from the same state (with hints)."""
    controller = _controller(path, scene.xy_m.shape[0])
    state = scene.state()
    return [controller.update(state, period_s=PERIOD_S) for _ in range(2)]


@settings(max_examples=50, deadline=None)
@given(
    _robots_near_the_loop(),
    st.floats(-math.pi, math.pi),
    st.tuples(st.floats(-500.0, 500.0), st.floats(-500.0, 500.0)),
)
def test_moving_the_whole_scene_turns_headings_with_it_and_keeps_speeds(
    scene: Scene, angle_rad: float, shift: tuple[float, float]
) -> None:
    shift_m = np.array(shift)
    moved_path = CatmullRomPath(loop_points() @ _rotation(angle_rad).T + shift_m, closed=True)
    original = _two_updates(_LOOP, scene)
    moved = _two_updates(moved_path, scene.transformed(angle_rad, shift_m))
    for before, after in zip(original, moved, strict=True):
        np.testing.assert_allclose(after.speed_m_s, before.speed_m_s, atol=1e-6)
        turned = wrap_angles(after.heading_rad - before.heading_rad - angle_rad)
        np.testing.assert_allclose(turned, 0.0, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(_robots_near_the_loop(), st.randoms(use_true_random=False))
def test_permuting_robots_permutes_the_outputs(scene: Scene, rng: object) -> None:
    n = scene.xy_m.shape[0]
    order = np.arange(n)
    rng.shuffle(order)  # type: ignore[attr-defined]
    original = _two_updates(_LOOP, scene)
    # Limits follow their robots.
    controller = NavigationController(
        _LOOP, parameters=PARAMETERS, **{k: v[order] for k, v in _limits(n).items()}
    )
    state = scene.permuted(order).state()
    permuted = [controller.update(state, period_s=PERIOD_S) for _ in range(2)]
    for before, after in zip(original, permuted, strict=True):
        np.testing.assert_allclose(after.speed_m_s, before.speed_m_s[order], atol=1e-12)
        np.testing.assert_allclose(after.heading_rad, before.heading_rad[order], atol=1e-12)


_SPECIAL_XY = [tuple(p) for p in hairpin_points()] + [(0.0, 2.0), (1e6, -1e6), (33.0, 2.0)]


@st.composite
def _anywhere(draw: st.DrawFn) -> Scene:
    n = draw(st.integers(1, 8))
    coordinate = st.one_of(st.floats(-1e6, 1e6), st.floats(allow_nan=False, allow_infinity=False))
    point = st.one_of(st.sampled_from(_SPECIAL_XY), st.tuples(coordinate, coordinate))
    xy = np.array([draw(point) for _ in range(n)], dtype=np.float64)
    if n > 1 and draw(st.booleans()):
        xy[1] = xy[0]  # on top of each other
    finite = st.floats(allow_nan=False, allow_infinity=False)
    yaw = np.array([draw(finite) for _ in range(n)])
    velocity = np.array([[draw(coordinate), draw(coordinate)] for _ in range(n)])
    return Scene(xy, yaw, velocity)


@settings(max_examples=50, deadline=None)
@given(_anywhere(), st.booleans(), st.floats(1e-3, 10.0))
def test_outputs_are_finite_for_any_finite_input(
    scene: Scene, closed: bool, period_s: float
) -> None:
    points = loop_points() if closed else hairpin_points()
    path = CatmullRomPath(points, closed=closed)
    n = scene.xy_m.shape[0]
    controller = _controller(path, n)
    limits = _limits(n)
    for _ in range(3):
        desired = controller.update(scene.state(), period_s=period_s)
        assert np.isfinite(desired.heading_rad).all()
        assert np.isfinite(desired.speed_m_s).all()
        assert (desired.speed_m_s >= 0.0).all()
        assert (desired.speed_m_s <= limits["max_speed_m_s"]).all()
        projection = controller.last_projection
        assert projection is not None
        assert np.isfinite(projection.s_m).all()
        assert np.isfinite(projection.lateral_m).all()


def test_a_robot_at_rest_on_the_centre_line_starts_along_the_path() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = _controller(path, 1)
    desired = controller.update(make_state([[10.0, 0.0]], yaw_rad=0.0), period_s=PERIOD_S)
    assert desired.heading_rad[0] == pytest.approx(0.0, abs=1e-12)
    # From rest, speed rises by at most max_accel × period.
    assert desired.speed_m_s[0] == pytest.approx(DIFF_DRIVE_LIMITS.max_accel_m_s2 * PERIOD_S)
    cruising = make_state([[10.0, 0.0]], yaw_rad=0.0, velocity_xy_m_s=[[1.5, 0.0]])
    assert controller.update(cruising, period_s=PERIOD_S).speed_m_s[0] == pytest.approx(1.5)


def test_speed_falls_with_the_heading_error() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    # Unlimited turning and acceleration, so only the heading-error law acts.
    controller = NavigationController(
        path,
        parameters=PARAMETERS,
        max_speed_m_s=np.full(4, 10.0),
        max_accel_m_s2=np.full(4, np.inf),
        max_turn_rate_rad_s=np.full(4, np.inf),
    )
    yaw = np.array([0.0, math.pi / 3, math.pi / 2 + 0.01, math.pi])
    state = make_state(np.tile([[10.0, 0.0]], (4, 1)), yaw_rad=yaw)
    desired = controller.update(state, period_s=PERIOD_S)
    np.testing.assert_allclose(desired.speed_m_s, [1.5, 0.75, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(desired.heading_rad, 0.0, atol=1e-12)


def test_turning_is_limited_per_robot_type() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = _controller(path, 2)  # a differential drive and a point mass
    state = make_state([[10.0, 0.0], [10.0, 0.0]], yaw_rad=math.pi / 2)
    desired = controller.update(state, period_s=PERIOD_S)
    np.testing.assert_allclose(
        desired.heading_rad,
        [
            math.pi / 2 - DIFF_DRIVE_LIMITS.max_turn_rate_rad_s * PERIOD_S,
            math.pi / 2 - POINT_MASS_LIMITS.max_turn_rate_rad_s * PERIOD_S,
        ],
    )
    np.testing.assert_allclose(desired.speed_m_s, 0.0, atol=1e-12)  # 90° off: turn first


def test_robots_stop_at_the_end_of_an_open_path() -> None:
    path = CatmullRomPath([[0.0, 0.0], [50.0, 0.0]], closed=False)
    controller = _controller(path, 3)
    state = make_state(
        [[50.0, 0.0], [53.0, 1.0], [49.9, 0.0]],
        velocity_xy_m_s=[[0.1, 0.0], [0.0, 0.0], [0.3, 0.0]],
    )
    desired = controller.update(state, period_s=PERIOD_S)
    assert desired.speed_m_s[0] == 0.0
    assert desired.speed_m_s[1] == 0.0
    # 0.1 m before the end: braking at half the acceleration limit, sqrt(2 · 0.75 · 0.1).
    assert desired.speed_m_s[2] == pytest.approx(math.sqrt(0.15), rel=1e-6)


def test_inactive_and_unreadable_robots_stop_and_keep_their_yaw() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    controller = _controller(path, 4)
    xy = path.point_at(np.array([0.0, 10.0, 20.0, 30.0]))[:, :2]
    xy[3] = np.nan
    yaw = np.array([0.3, 0.4, 0.5, 0.6])
    state = make_state(xy, yaw_rad=yaw, velocity_xy_m_s=np.full((4, 2), 1.0))
    desired = controller.update(
        state, period_s=PERIOD_S, active=np.array([True, False, True, True])
    )
    np.testing.assert_array_equal(desired.speed_m_s[[1, 3]], 0.0)
    np.testing.assert_allclose(desired.heading_rad[[1, 3]], yaw[[1, 3]])
    assert (desired.speed_m_s[[0, 2]] > 0.0).all()
    assert np.isfinite(controller.hint_s_m[:3]).all()
    assert np.isnan(controller.hint_s_m[3])  # no reading: no hint from it


def test_absurd_readings_count_as_missing() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    controller = _controller(path, 3)
    state = make_state(
        [[1e12, 0.0], [60.0, 0.0], [60.0, 0.0]],
        yaw_rad=[0.1, 0.2, 0.3],
        velocity_xy_m_s=[[0.0, 0.0], [0.0, 1e7], [0.0, 1.0]],
    )
    desired = controller.update(state, period_s=PERIOD_S)
    np.testing.assert_array_equal(desired.speed_m_s[:2], 0.0)
    np.testing.assert_allclose(desired.heading_rad[:2], [0.1, 0.2])
    assert desired.speed_m_s[2] > 0.0


def test_last_projection_reports_progress_and_offset() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = _controller(path, 2)
    assert controller.last_projection is None
    controller.update(make_state([[12.0, 1.0], [40.0, -6.0]]), period_s=PERIOD_S)
    projection = controller.last_projection
    assert projection is not None
    np.testing.assert_allclose(projection.s_m, [12.0, 40.0])
    np.testing.assert_allclose(projection.lateral_m, [1.0, -6.0])
    target = controller.last_target
    assert target is not None
    np.testing.assert_array_equal(target.outside, [False, True])
    controller.reset()
    assert controller.last_projection is None
    assert np.isnan(controller.hint_s_m).all()


def test_hints_advance_with_the_robots() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = _controller(path, 1)
    controller.update(make_state([[10.0, 0.0]], velocity_xy_m_s=[[2.0, 0.0]]), period_s=PERIOD_S)
    np.testing.assert_allclose(controller.hint_s_m, [10.2])


def test_the_hint_keeps_robots_on_their_branch_of_a_hairpin() -> None:
    path = CatmullRomPath(hairpin_points(), closed=False)
    controller = _controller(path, 1)
    # Starting on the outbound branch's centre line, then drifting toward the other branch.
    controller.update(make_state([[5.0, 0.0]]), period_s=PERIOD_S)
    for x, y in [(6.0, 1.0), (7.0, 2.0), (8.0, 2.6)]:
        desired = controller.update(make_state([[x, y]]), period_s=PERIOD_S)
        projection = controller.last_projection
        assert projection is not None
        assert projection.s_m[0] == pytest.approx(x, abs=1e-6)
        assert projection.lateral_m[0] == pytest.approx(y, abs=1e-6)
        # Heading back toward the outbound branch (south-east), not the return one.
        assert -math.pi / 2 < desired.heading_rad[0] < 0.0


class _Towards:
    """A test term: every robot should go in one world direction, optionally at one speed."""

    def __init__(self, direction_xy: tuple[float, float], weight: float, speed_m_s: float | None):
        self.direction_xy = direction_xy
        self.weight = weight
        self.speed_m_s = speed_m_s
        self.contexts: list[NavigationContext] = []

    def compute(self, context: NavigationContext) -> TermOutput:
        self.contexts.append(context)
        n = context.position_xy_m.shape[0]
        return TermOutput(
            direction_xy=np.tile(self.direction_xy, (n, 1)),
            weight=np.full(n, self.weight),
            speed_m_s=None if self.speed_m_s is None else np.full(n, self.speed_m_s),
        )


def _unlimited(path: CatmullRomPath, n: int, terms: list[_Towards]) -> NavigationController:
    return NavigationController(
        path,
        parameters=PARAMETERS,
        max_speed_m_s=np.full(n, 10.0),
        max_accel_m_s2=np.full(n, np.inf),
        max_turn_rate_rad_s=np.full(n, np.inf),
        terms=terms,
    )


def test_terms_are_combined_by_weight_and_gated_at_the_edges() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    north = _Towards((0.0, 3.0), weight=1.0, speed_m_s=None)
    controller = _unlimited(path, 3, [north])
    # On the centre line: path term east (tiny pull toward the look-ahead point) plus north.
    # Half-way into the margin (urgency 0.5): north at half weight. Beyond the edge: none.
    state = make_state([[10.0, 0.0], [10.0, -4.5], [10.0, -6.0]], yaw_rad=0.0)
    desired = controller.update(state, period_s=PERIOD_S)
    assert desired.heading_rad[0] == pytest.approx(math.pi / 4, abs=1e-9)
    target = controller.last_target
    assert target is not None
    path_direction = target.direction_xy
    expected = [
        math.atan2(path_direction[i, 1] + g, path_direction[i, 0]) for i, g in [(1, 0.5), (2, 0.0)]
    ]
    np.testing.assert_allclose(desired.heading_rad[1:], expected, atol=1e-9)
    assert north.contexts[0].path_target is target
    assert north.contexts[0].period_s == PERIOD_S


def test_term_speeds_are_averaged_with_the_nominal_speed() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    faster = _Towards((1.0, 0.0), weight=3.0, speed_m_s=2.5)
    controller = _unlimited(path, 1, [faster])
    desired = controller.update(make_state([[10.0, 0.0]], yaw_rad=0.0), period_s=PERIOD_S)
    assert desired.speed_m_s[0] == pytest.approx((1.5 + 3.0 * 2.5) / 4.0)


def test_braking_at_the_end_caps_what_terms_ask_for() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    faster = _Towards((1.0, 0.0), weight=3.0, speed_m_s=2.5)
    controller = NavigationController(
        path,
        parameters=PARAMETERS,
        max_speed_m_s=np.full(1, 10.0),
        max_accel_m_s2=np.full(1, 2.0),  # brakes at 1 m/s²
        max_turn_rate_rad_s=np.full(1, np.inf),
        terms=[faster],
    )
    cap = math.sqrt(2.0 * 1.0 * 0.1)
    state = make_state([[99.9, 0.0]], yaw_rad=0.0, velocity_xy_m_s=[[cap, 0.0]])
    assert controller.update(state, period_s=PERIOD_S).speed_m_s[0] == pytest.approx(cap)


def test_opposite_votes_fall_back_to_the_path_heading() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    back = _Towards((-1.0, 0.0), weight=1.0, speed_m_s=None)
    controller = _unlimited(path, 1, [back])
    desired = controller.update(make_state([[10.0, 0.0]], yaw_rad=0.0), period_s=PERIOD_S)
    assert desired.heading_rad[0] == pytest.approx(0.0, abs=1e-12)
    assert np.isfinite(desired.speed_m_s).all()


def test_votes_of_the_wrong_shape_are_refused() -> None:
    class Bad:
        def compute(self, context: NavigationContext) -> TermOutput:
            return TermOutput(direction_xy=np.zeros((1, 2)), weight=np.zeros(1))

    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = NavigationController(path, parameters=PARAMETERS, terms=[Bad()], **_limits(2))
    with pytest.raises(ValueError, match="Bad voted"):
        controller.update(make_state([[1.0, 0.0], [2.0, 0.0]]), period_s=PERIOD_S)


def test_from_spec_takes_each_robots_limits() -> None:
    spec = spec_of_models([DIFF_DRIVE, POINT_MASS])
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = NavigationController.from_spec(path, spec, PARAMETERS)
    assert controller.n_robots == 2
    state = make_state([[10.0, 0.0], [10.0, 0.0]], yaw_rad=math.pi / 2)
    desired = controller.update(state, period_s=PERIOD_S)
    np.testing.assert_allclose(desired.heading_rad, [math.pi / 2 - 0.25, math.pi / 2 - 0.6])


def test_mismatched_sizes_and_bad_arguments_are_refused() -> None:
    path = CatmullRomPath([[0.0, 0.0], [100.0, 0.0]], closed=False)
    controller = _controller(path, 2)
    with pytest.raises(SpecError, match="3 robots"):
        controller.update(make_state(np.zeros((3, 2))), period_s=PERIOD_S)
    with pytest.raises(SpecError, match="active"):
        controller.update(make_state(np.zeros((2, 2))), period_s=PERIOD_S, active=np.ones(3, bool))
    with pytest.raises(ValueError, match="period_s"):
        controller.update(make_state(np.zeros((2, 2))), period_s=0.0)
    with pytest.raises(ValueError, match="same length"):
        NavigationController(
            path,
            parameters=PARAMETERS,
            max_speed_m_s=np.ones(2),
            max_accel_m_s2=np.ones(3),
            max_turn_rate_rad_s=np.ones(2),
        )
    with pytest.raises(ValueError, match="negative or NaN"):
        NavigationController(
            path,
            parameters=PARAMETERS,
            max_speed_m_s=np.array([1.0, -1.0]),
            max_accel_m_s2=np.ones(2),
            max_turn_rate_rad_s=np.ones(2),
        )
    with pytest.raises(ValueError, match="lookahead_s"):
        NavigationParameters(nominal_speed_m_s=1.0, lookahead_s=-1.0, edge_margin_m=1.0)


def test_a_group_driven_by_its_desired_velocities_stays_on_the_course() -> None:
    """Closed loop with ideal unicycles: rate-limited yaw, speed as asked (no plant lag)."""
    path = CatmullRomPath(loop_points(), closed=True)
    n = 24
    controller = _controller(path, n)
    limits = _limits(n)
    rng = np.random.default_rng(3)
    s0 = rng.uniform(0.0, path.length_m, n)
    tangent = path.tangent_at(s0)
    lateral = rng.uniform(-4.0, 4.0, n)
    lateral[:3] = [7.0, -9.0, 12.0]  # three start outside the edges
    xy = path.point_at(s0)[:, :2] + lateral[:, None] * np.column_stack(
        [-tangent[:, 1], tangent[:, 0]]
    )
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0]) + rng.uniform(-2.0, 2.0, n)
    speed = np.zeros(n)
    progress = np.zeros(n)
    last_s: FloatArray | None = None
    duration_s = 60.0
    for step in range(int(duration_s / PERIOD_S)):
        heading = np.column_stack([np.cos(yaw), np.sin(yaw)])
        state = make_state(xy, yaw_rad=yaw, velocity_xy_m_s=speed[:, None] * heading)
        desired = controller.update(state, period_s=PERIOD_S)
        projection = controller.last_projection
        assert projection is not None
        if last_s is not None:
            progress += (
                projection.s_m - last_s + path.length_m / 2
            ) % path.length_m - path.length_m / 2
        last_s = projection.s_m
        if step * PERIOD_S > 20.0:
            assert (np.abs(projection.lateral_m) < path.half_width_m).all()
        turn = np.clip(
            wrap_angles(desired.heading_rad - yaw),
            -limits["max_turn_rate_rad_s"] * PERIOD_S,
            limits["max_turn_rate_rad_s"] * PERIOD_S,
        )
        yaw = yaw + turn
        speed = desired.speed_m_s
        xy = xy + PERIOD_S * speed[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    assert (progress > 0.75 * PARAMETERS.nominal_speed_m_s * duration_s).all()
    assert (progress < 1.01 * PARAMETERS.nominal_speed_m_s * duration_s).all()


def test_faulted_robots_from_health_can_be_passed_as_inactive() -> None:
    path = CatmullRomPath(loop_points(), closed=True)
    controller = _controller(path, 2)
    state = make_state(path.point_at(np.array([0.0, 5.0]))[:, :2], health=[Health.OK, Health.FAULT])
    desired = controller.update(state, period_s=PERIOD_S, active=state.health != Health.FAULT)
    assert desired.speed_m_s[1] == 0.0
