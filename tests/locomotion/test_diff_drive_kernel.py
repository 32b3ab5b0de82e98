"""The compiled differential-drive pass against its whole-array numpy formulation.

:meth:`DiffDriveLocomotion.wheel_speeds` and :meth:`DiffDriveLocomotion.write` run the
law as compiled loops; ``wheel_speeds_reference`` and ``write_reference``
(``tests/locomotion/references.py``) are the numpy code they replace. The compiled pass
does the same floating-point operations per robot, so it must agree with numpy applied to
each robot alone to the last bit (signed zeros included), whatever the inputs: NaN,
±inf, huge angles, angles on ±π, negative and excessive speeds, saturated wheels.

Two things may differ, and the tests allow for exactly these:

* the cosine: numpy's may be a vectorised one that differs from libm's (``math.cos``,
  which the compiled code calls) by an ulp or a few on some CPUs. Where the two cosines of
  a robot's heading error differ, its wheel speeds may differ by ``COS_TOLERANCE_RAD_S``;
  everywhere else they must be equal.
* whole groups: ``wrap_angle`` picks its formula from the largest angle of the array, the
  compiled pass per robot, so on a group numpy's heading errors may differ in the last bits
  near ±π (or, with an angle beyond 1e9 rad in the group, more); the group tests keep angles
  below 1e9 rad and allow ``GROUP_TOLERANCE_RAD_S``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from herdsman.controller.compiled import wrap_angles
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import (
    BoolArray,
    CommandMode,
    FloatArray,
    JointCommands,
    JointKind,
    JointSpec,
    PlantSpec,
    RobotSpec,
)
from herdsman.controller.locomotion.diff_drive import DiffDriveLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import DIFF_DRIVE, WHEEL_LEFT, WHEEL_RIGHT, joints_for
from tests.contract.specs import diff_drive_robot, limits, point_mass_robot
from tests.locomotion.references import wheel_speeds_reference, write_reference
from tests.navigation.states import state_for

GAIN_PER_S = 2.0
# A one-ulp difference in cos e (≤ 1.2e-16) changes the forward speed (≤ 3 m/s here) by
# ≤ 4e-16 m/s, and a wheel speed (radius ≥ 0.05 m) by ≤ 1e-14 rad/s; 1e-12 also covers
# vectorised cosines that are a few ulps off. A real error in the law is far larger.
COS_TOLERANCE_RAD_S = 1e-12
# Near ±π numpy's group-wide wrap formula may move a heading error by an ulp of 2π
# (8.9e-16 rad); through the gain, track and radius that is ≤ 1e-14 rad/s.
GROUP_TOLERANCE_RAD_S = 1e-12

LAYOUTS = ("pairs", "reversed", "interleaved")


def _diff_drive(index: int, rng: np.random.Generator) -> RobotSpec:
    return diff_drive_robot(
        f"dd-{index}",
        wheel_radius_m=float(rng.uniform(0.05, 0.2)),
        track_width_m=float(rng.uniform(0.2, 0.6)),
        limits=limits(
            max_speed_m_s=float(rng.uniform(0.5, 3.0)),
            max_turn_rate_rad_s=float(rng.uniform(0.5, 4.0)),
        ),
    )


def _wheel(name: str, robot_index: int, limit_rad_s: float) -> JointSpec:
    return JointSpec(
        name=name,
        robot_index=robot_index,
        kind=JointKind.REVOLUTE,
        modes=frozenset({CommandMode.VELOCITY, CommandMode.EFFORT}),
        velocity_limit=limit_rad_s,
        effort_limit=4.0,
    )


def group_spec(n_diff_drive: int, layout: str, *, seed: int = 0) -> PlantSpec:
    """Differential drives of varied geometry, speed and wheel limits, in one of LAYOUTS.

    * ``pairs``: only differential drives, wheels ``left, right`` per robot (joints
      ``2r`` and ``2r + 1``: the compiled pass's fused store);
    * ``reversed``: the same robots with ``right, left`` per robot (the general scatter);
    * ``interleaved``: a point mass after every differential drive, so neither its robots
      nor its wheels are evenly spaced.

    Wheel limits are drawn from values that saturate often (2 rad/s) to never (1000 rad/s),
    separately for the left and right wheel.
    """
    rng = np.random.default_rng(seed)
    robots: list[RobotSpec] = []
    joints: list[JointSpec] = []
    for k in range(n_diff_drive):
        index = len(robots)
        robots.append(_diff_drive(k, rng))
        left, right = (
            _wheel(name, index, float(rng.choice([2.0, 6.0, 30.0, 1000.0])))
            for name in (WHEEL_LEFT, WHEEL_RIGHT)
        )
        joints.extend([right, left] if layout == "reversed" else [left, right])
        if layout == "interleaved":
            robots.append(point_mass_robot(f"pm-{k}"))
            joints.extend(joints_for(robots[-1], index + 1))
    return PlantSpec.build(robots, joints)


def _bits(values: FloatArray) -> np.ndarray:
    """The IEEE bit patterns: equal only if the values are, signed zeros and NaNs included."""
    return np.ascontiguousarray(values, dtype=np.float64).view(np.int64)


def _per_robot_reference(
    locomotion: DiffDriveLocomotion, yaw: FloatArray, heading: FloatArray, speed: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """``wheel_speeds_reference`` of each robot alone, and where numpy's cosine is libm's.

    Robot k alone: the reference on arrays holding robot k's inputs in every entry (so
    ``wrap_angle`` sees only robot k's angles), entry k of the result (robot k's
    parameters).
    """
    n = yaw.size
    left, right = np.empty(n), np.empty(n)
    cos_agrees = np.empty(n, dtype=np.bool_)
    for k in range(n):
        same = [np.full(n, values[k]) for values in (yaw, heading, speed)]
        all_left, all_right = wheel_speeds_reference(locomotion, *same)
        left[k], right[k] = all_left[k], all_right[k]
        y, h, s = (float(values[k]) for values in (yaw, heading, speed))
        if not (math.isfinite(y) and math.isfinite(h) and math.isfinite(s)):
            y = h = 0.0
        error = wrap_angles(wrap_angles(np.full(n, h)) - wrap_angles(np.full(n, y)))
        cos_agrees[k] = float(np.cos(error)[k]) == math.cos(float(error[k]))
    return left, right, cos_agrees


def _assert_same_bits_or_cos(
    actual: FloatArray, expected: FloatArray, cos_agrees: BoolArray
) -> None:
    np.testing.assert_array_equal(_bits(actual)[cos_agrees], _bits(expected)[cos_agrees])
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=COS_TOLERANCE_RAD_S)


_PI = math.pi
_EDGE_ANGLES = [
    0.0,
    -0.0,
    _PI,
    -_PI,
    math.nextafter(_PI, 0.0),
    math.nextafter(-_PI, 0.0),
    math.nextafter(_PI, 4.0),
    _PI / 2,
    math.nextafter(_PI / 2, 2.0),
    1.5708,
    2 * _PI,
    -2 * _PI,
    1e9,
    -1e9,
    math.nextafter(1e9, 0.0),
    1e300,
    -1.7e308,
    5e-324,
]
_ANY_ANGLE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-7.0, 7.0),
    st.sampled_from(_EDGE_ANGLES),
)
_ANY_SPEED = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1.0, 5.0),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300]),
)
N_ROBOTS = 12
_SPECS = {layout: group_spec(N_ROBOTS, layout) for layout in LAYOUTS}


@settings(max_examples=150, deadline=None)
@given(
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_SPEED),
)
def test_wheel_speeds_are_numpys_per_robot_to_the_last_bit(
    yaw: FloatArray, heading: FloatArray, speed: FloatArray
) -> None:
    locomotion = DiffDriveLocomotion(_SPECS["pairs"], heading_gain_per_s=GAIN_PER_S)
    left, right = locomotion.wheel_speeds(yaw, heading, speed)
    expected_left, expected_right, cos_agrees = _per_robot_reference(
        locomotion, yaw, heading, speed
    )
    _assert_same_bits_or_cos(left, expected_left, cos_agrees)
    _assert_same_bits_or_cos(right, expected_right, cos_agrees)
    assert np.isfinite(left).all()
    assert np.isfinite(right).all()


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from(LAYOUTS),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_SPEED),
)
def test_write_commands_the_wheel_speeds_of_each_robot_and_nothing_else(
    layout: str, yaw: FloatArray, heading: FloatArray, speed: FloatArray
) -> None:
    spec = _SPECS[layout]
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    robots = locomotion.robot_indices
    n = spec.n_robots
    # Other robots' inputs are garbage that must not matter.
    all_yaw, all_heading, all_speed = np.full(n, np.nan), np.full(n, 1e300), np.full(n, -1.0)
    all_yaw[robots], all_heading[robots], all_speed[robots] = yaw, heading, speed
    state = state_for(spec, np.zeros((n, 2)), yaw_rad=all_yaw)
    commands = JointCommands(
        np.full(spec.n_joints, CommandMode.EFFORT, dtype=np.int8), np.full(spec.n_joints, 7.0)
    )
    locomotion.write(state, DesiredVelocity(all_heading, all_speed), commands)

    expected_left, expected_right, cos_agrees = _per_robot_reference(
        locomotion, yaw, heading, speed
    )
    left_joints = spec.joint_indices(WHEEL_LEFT)[robots]
    right_joints = spec.joint_indices(WHEEL_RIGHT)[robots]
    _assert_same_bits_or_cos(commands.value[left_joints], expected_left, cos_agrees)
    _assert_same_bits_or_cos(commands.value[right_joints], expected_right, cos_agrees)
    # And exactly what wheel_speeds says (another compiled path: no gather, no scatter).
    left, right = locomotion.wheel_speeds(yaw, heading, speed)
    np.testing.assert_array_equal(_bits(commands.value[left_joints]), _bits(left))
    np.testing.assert_array_equal(_bits(commands.value[right_joints]), _bits(right))
    wheels = np.concatenate([left_joints, right_joints])
    np.testing.assert_array_equal(commands.mode[wheels], CommandMode.VELOCITY)
    others = np.setdiff1d(np.arange(spec.n_joints), wheels)
    np.testing.assert_array_equal(commands.mode[others], CommandMode.EFFORT)
    np.testing.assert_array_equal(commands.value[others], 7.0)


_GROUP_ANGLE = st.one_of(
    st.floats(-1e9, 1e9, exclude_min=True, exclude_max=True),
    st.floats(-7.0, 7.0),
    st.sampled_from([a for a in _EDGE_ANGLES if abs(a) < 1e9]),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from(LAYOUTS),
    hnp.arrays(np.float64, N_ROBOTS, elements=_GROUP_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_GROUP_ANGLE),
    hnp.arrays(np.float64, N_ROBOTS, elements=_ANY_SPEED),
)
def test_write_agrees_with_the_numpy_write_on_whole_groups(
    layout: str, yaw: FloatArray, heading: FloatArray, speed: FloatArray
) -> None:
    spec = _SPECS[layout]
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    robots = locomotion.robot_indices
    n = spec.n_robots
    all_yaw, all_heading, all_speed = np.zeros(n), np.zeros(n), np.zeros(n)
    all_yaw[robots], all_heading[robots], all_speed[robots] = yaw, heading, speed
    state = state_for(spec, np.zeros((n, 2)), yaw_rad=all_yaw)
    desired = DesiredVelocity(all_heading, all_speed)
    compiled, reference = JointCommands.disabled(spec), JointCommands.disabled(spec)
    locomotion.write(state, desired, compiled)
    write_reference(locomotion, state, desired, reference)
    np.testing.assert_array_equal(compiled.mode, reference.mode)
    np.testing.assert_allclose(
        compiled.value, reference.value, rtol=0.0, atol=GROUP_TOLERANCE_RAD_S
    )


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_large_random_group_is_numpys_to_the_last_bit(layout: str) -> None:
    # Angles as plants and navigation report them (wrapped, or a few turns unwrapped):
    # numpy's group-wide wrap then works robot by robot too, so the bits must agree.
    spec = group_spec(400, layout, seed=3)
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    n = spec.n_robots
    rng = np.random.default_rng(4)
    state = state_for(spec, np.zeros((n, 2)), yaw_rad=rng.uniform(-3.1, 3.1, n))
    heading = rng.uniform(-3.1, 3.1, n)
    heading[::7] += rng.choice([-4 * np.pi, 4 * np.pi], heading[::7].size)
    desired = DesiredVelocity(heading, rng.uniform(-0.5, 3.5, n))
    compiled, reference = JointCommands.disabled(spec), JointCommands.disabled(spec)
    locomotion.write(state, desired, compiled)
    write_reference(locomotion, state, desired, reference)
    robots = locomotion.robot_indices
    error = wrap_angles(wrap_angles(heading[robots]) - wrap_angles(state.yaw_rad[robots]))
    if np.array_equal(np.cos(error), [math.cos(e) for e in error]):
        np.testing.assert_array_equal(_bits(compiled.value), _bits(reference.value))
    np.testing.assert_allclose(compiled.value, reference.value, rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(compiled.mode, reference.mode)
    # Some wheels saturate and some robots turn on the spot: every branch is taken.
    left, right = spec.joint_indices(WHEEL_LEFT)[robots], spec.joint_indices(WHEEL_RIGHT)[robots]
    fraction_of_limit = np.maximum(
        np.abs(compiled.value[left]) / spec.joint_velocity_limit[left],
        np.abs(compiled.value[right]) / spec.joint_velocity_limit[right],
    )
    assert (fraction_of_limit <= 1.0 + 1e-12).all()
    assert np.isclose(fraction_of_limit, 1.0, rtol=0.0, atol=1e-12).any()
    assert (fraction_of_limit < 0.99).any()
    assert (np.abs(error) > np.pi / 2).any()


def test_a_robots_wheel_speeds_do_not_depend_on_other_robots_angles() -> None:
    locomotion = DiffDriveLocomotion(_SPECS["pairs"], heading_gain_per_s=GAIN_PER_S)
    rng = np.random.default_rng(5)
    yaw, heading = rng.uniform(-3.0, 3.0, N_ROBOTS), rng.uniform(-3.0, 3.0, N_ROBOTS)
    speed = np.full(N_ROBOTS, 1.0)
    left, right = locomotion.wheel_speeds(yaw, heading, speed)
    for far_rad in (4.0, 1e12, 1e300):
        far_yaw = yaw.copy()
        far_yaw[0] = far_rad
        far_left, far_right = locomotion.wheel_speeds(far_yaw, heading, speed)
        np.testing.assert_array_equal(_bits(far_left[1:]), _bits(left[1:]))
        np.testing.assert_array_equal(_bits(far_right[1:]), _bits(right[1:]))


def test_huge_equal_angles_drive_straight() -> None:
    locomotion = DiffDriveLocomotion(_SPECS["pairs"], heading_gain_per_s=GAIN_PER_S)
    huge = np.full(N_ROBOTS, 1.7e308)
    left, right = locomotion.wheel_speeds(huge, huge, np.full(N_ROBOTS, 0.5))
    np.testing.assert_array_equal(left, right)
    assert (left > 0.0).all()


def test_wheel_speeds_broadcast_and_accept_any_layout_of_inputs() -> None:
    locomotion = DiffDriveLocomotion(_SPECS["pairs"], heading_gain_per_s=GAIN_PER_S)
    rng = np.random.default_rng(6)
    table = rng.uniform(-3.0, 3.0, (N_ROBOTS, 3))
    strided = table[:, 1]  # a view with a stride of three floats
    left, right = locomotion.wheel_speeds(strided, np.zeros(N_ROBOTS), np.full(N_ROBOTS, 1.0))
    same_left, same_right = locomotion.wheel_speeds(strided.copy(), np.array(0.0), np.array([1.0]))
    np.testing.assert_array_equal(left, same_left)
    np.testing.assert_array_equal(right, same_right)
    with pytest.raises(ValueError, match="broadcast"):
        locomotion.wheel_speeds(np.zeros(N_ROBOTS + 1), np.zeros(N_ROBOTS), np.zeros(N_ROBOTS))


def test_write_refuses_arrays_of_another_group() -> None:
    spec, other = _SPECS["interleaved"], group_spec(N_ROBOTS - 1, "interleaved")
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    n, m = spec.n_robots, other.n_robots
    state, other_state = state_for(spec, np.zeros((n, 2))), state_for(other, np.zeros((m, 2)))
    desired, other_desired = (
        DesiredVelocity.stopped(np.zeros(n)),
        DesiredVelocity.stopped(np.zeros(m)),
    )
    commands, other_commands = JointCommands.disabled(spec), JointCommands.disabled(other)
    for arguments in (
        (other_state, desired, commands),
        (state, other_desired, commands),
        (state, desired, other_commands),
    ):
        with pytest.raises(SpecError, match=f"{DIFF_DRIVE} locomotion needs"):
            locomotion.write(*arguments)
    np.testing.assert_array_equal(commands.mode, CommandMode.DISABLED)
    np.testing.assert_array_equal(other_commands.mode, CommandMode.DISABLED)


def test_a_spec_without_differential_drives_writes_nothing() -> None:
    spec = PlantSpec.build([point_mass_robot("pm-0")], joints_for(point_mass_robot("pm-0"), 0))
    locomotion = DiffDriveLocomotion(spec, heading_gain_per_s=GAIN_PER_S)
    assert locomotion.robot_indices.size == 0
    commands = JointCommands.disabled(spec)
    locomotion.write(state_for(spec, np.zeros((1, 2))), DesiredVelocity.stopped([0.0]), commands)
    np.testing.assert_array_equal(commands.mode, CommandMode.DISABLED)
    left, right = locomotion.wheel_speeds(np.zeros(0), np.zeros(0), np.zeros(0))
    assert left.shape == right.shape == (0,)


def test_the_layouts_cover_both_stores_of_the_compiled_pass() -> None:
    # White box, so that the tests above are known to reach the fused store (pairs) and
    # the general scatter (the others).
    first_pair_joints = [
        DiffDriveLocomotion(_SPECS[layout], heading_gain_per_s=GAIN_PER_S)._first_pair_joint
        for layout in LAYOUTS
    ]
    assert first_pair_joints == [0, -1, -1]
