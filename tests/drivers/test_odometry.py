import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.drivers.odometry import DiffDriveOdometry

RADIUS_M = 0.05
TRACK_M = 0.3


def _odometry(n: int = 1, yaw_rad: float = 0.0) -> DiffDriveOdometry:
    return DiffDriveOdometry(
        wheel_radius_m=np.full(n, RADIUS_M),
        track_width_m=np.full(n, TRACK_M),
        x_m=np.zeros(n),
        y_m=np.zeros(n),
        yaw_rad=np.full(n, yaw_rad),
    )


def _drive(odo: DiffDriveOdometry, left_rad: float, right_rad: float, steps: int) -> None:
    fresh = np.ones(odo.n_robots, dtype=bool)
    for k in range(steps + 1):
        f = k / steps
        odo.update(np.array([f * left_rad]), np.array([f * right_rad]), fresh)


def test_straight_travel_is_wheel_angle_times_radius() -> None:
    odo = _odometry(yaw_rad=math.pi / 2)
    _drive(odo, 20.0, 20.0, 10)
    # 20 rad on a 5 cm wheel is 1 m, along +y
    np.testing.assert_allclose([odo.x_m[0], odo.y_m[0]], [0.0, 1.0], atol=1e-12)
    assert odo.yaw_rad[0] == math.pi / 2


def test_spinning_in_place_turns_by_the_differential_travel_over_the_track() -> None:
    odo = _odometry()
    # right forward 0.1 m, left back 0.1 m: 0.2 m / 0.3 m = 0.667 rad, no translation
    _drive(odo, -2.0, 2.0, 7)
    np.testing.assert_allclose(odo.yaw_rad[0], 0.2 / TRACK_M, atol=1e-12)
    np.testing.assert_allclose([odo.x_m[0], odo.y_m[0]], [0.0, 0.0], atol=1e-12)


def test_a_quarter_circle_lands_on_the_arc_whatever_the_step_count() -> None:
    # Left wheel on a 1 m radius, right on 1.3 m: centre line radius 1.15 m, quarter turn.
    radius_m = 1.15
    quarter = math.pi / 2
    left_m = (radius_m - TRACK_M / 2) * quarter
    right_m = (radius_m + TRACK_M / 2) * quarter
    for steps in (1, 3, 50):
        odo = _odometry()
        _drive(odo, left_m / RADIUS_M, right_m / RADIUS_M, steps)
        np.testing.assert_allclose([odo.x_m[0], odo.y_m[0]], [radius_m, radius_m], atol=1e-12)
        np.testing.assert_allclose(odo.yaw_rad[0], quarter, atol=1e-12)


def test_a_missed_reading_loses_nothing_with_absolute_encoders() -> None:
    every = _odometry()
    gappy = _odometry()
    fresh = np.array([True])
    for k in range(41):
        left, right = np.array([0.3 * k]), np.array([0.35 * k])
        every.update(left, right, fresh)
        # only every third reading arrives (and the first and last)
        gappy.update(left, right, np.array([k % 3 == 0 or k == 40]))
    # constant curvature: one long arc is the same as many short ones
    np.testing.assert_allclose([gappy.x_m, gappy.y_m], [every.x_m, every.y_m], atol=1e-12)
    np.testing.assert_allclose(gappy.yaw_rad, every.yaw_rad, atol=1e-12)


def test_the_first_reading_is_a_reference_not_a_jump() -> None:
    odo = _odometry()
    odo.update(np.array([1000.0]), np.array([-37.0]), np.array([True]))
    assert (odo.x_m[0], odo.y_m[0], odo.yaw_rad[0]) == (0.0, 0.0, 0.0)


def test_a_fed_pose_is_continued_from() -> None:
    odo = _odometry()
    odo.update(np.array([0.0]), np.array([0.0]), np.array([True]))
    odo.set_pose(0, x_m=5.0, y_m=-2.0, yaw_rad=0.0)
    odo.update(np.array([20.0]), np.array([20.0]), np.array([True]))
    np.testing.assert_allclose([odo.x_m[0], odo.y_m[0]], [6.0, -2.0], atol=1e-12)


def test_forgetting_the_reference_ignores_an_encoder_reset() -> None:
    odo = _odometry()
    odo.update(np.array([50.0]), np.array([50.0]), np.array([True]))
    odo.forget_reference(np.array([True]))
    odo.update(np.array([0.0]), np.array([0.0]), np.array([True]))  # rebooted: reads 0
    assert odo.x_m[0] == 0.0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-1e3, 1e3, allow_nan=False), st.floats(-1e3, 1e3, allow_nan=False)),
        min_size=1,
        max_size=20,
    )
)
def test_pose_stays_finite_and_yaw_wrapped(readings: list[tuple[float, float]]) -> None:
    odo = _odometry()
    for left, right in readings:
        odo.update(np.array([left]), np.array([right]), np.array([True]))
    assert np.all(np.isfinite([odo.x_m, odo.y_m, odo.yaw_rad]))
    assert -math.pi <= odo.yaw_rad[0] <= math.pi
