"""The joint controller (paper's Figure 3): PD to efforts, clipped, NaN-safe, per joint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herdsman.controller.joint import JointGains, pd_efforts


def _gains() -> JointGains:
    # Three joints: a hip (N·m/rad), a telescoping leg (N/m), a steering joint.
    return JointGains(
        stiffness=[200.0, 4000.0, 50.0],
        damping=[10.0, 80.0, 2.0],
        effort_limit=[30.0, 500.0, 5.0],
    )


def test_efforts_are_stiffness_times_error_plus_damping_times_velocity_error() -> None:
    efforts = pd_efforts(
        _gains(),
        target_position=[0.1, 0.55, 0.0],
        position=[0.05, 0.5, 0.02],
        velocity=[1.0, -0.5, 0.5],
    )
    # hip: 200·0.05 − 10·1.0 = 0.0; leg: 4000·0.05 + 80·0.5 = 240; steer: 50·(−0.02) − 2·0.5 = −2
    np.testing.assert_allclose(efforts, [0.0, 240.0, -2.0], atol=1e-12)


def test_target_velocity_and_feedforward_are_added_before_clipping() -> None:
    efforts = pd_efforts(
        _gains(),
        target_position=[0.0, 0.5, 0.0],
        position=[0.0, 0.5, 0.0],
        velocity=[0.5, 0.0, 0.0],
        target_velocity=[1.5, 0.0, 0.0],
        feedforward_effort=[2.0, 100.0, -7.0],
    )
    # hip: 10·(1.5 − 0.5) + 2 = 12; leg: 100; steer: −7 clipped to −5
    np.testing.assert_allclose(efforts, [12.0, 100.0, -5.0], atol=1e-12)


def test_efforts_are_clipped_to_each_joints_limit() -> None:
    efforts = pd_efforts(
        _gains(),
        target_position=[10.0, -10.0, 10.0],
        position=[0.0, 0.0, 0.0],
        velocity=[0.0, 0.0, 0.0],
    )
    np.testing.assert_array_equal(efforts, [30.0, -500.0, 5.0])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    "which", ["target_position", "position", "velocity", "target_velocity", "feedforward_effort"]
)
def test_a_non_finite_input_releases_only_that_joint(which: str, bad: float) -> None:
    inputs = {
        "target_position": np.array([0.1, 0.6, 0.1]),
        "position": np.zeros(3),
        "velocity": np.zeros(3),
        "target_velocity": np.zeros(3),
        "feedforward_effort": np.zeros(3),
    }
    inputs[which][1] = bad
    efforts = pd_efforts(_gains(), **inputs)
    assert efforts[1] == 0.0
    np.testing.assert_allclose(efforts[[0, 2]], [20.0, 5.0])


def test_huge_finite_inputs_that_overflow_give_zero_not_nan() -> None:
    gains = JointGains.uniform(1, stiffness=1e300, damping=1e300, effort_limit=1.0)
    efforts = pd_efforts(gains, target_position=[1e300], position=[-1e300], velocity=[1e300])
    assert efforts.tolist() == [0.0]


def test_a_zero_limit_releases_the_joint() -> None:
    gains = JointGains(stiffness=[100.0], damping=[1.0], effort_limit=[0.0])
    assert pd_efforts(gains, target_position=[1.0], position=[0.0], velocity=[0.0])[0] == 0.0


def test_inputs_of_the_wrong_shape_are_refused() -> None:
    with pytest.raises(ValueError, match="position has shape"):
        pd_efforts(
            _gains(), target_position=np.zeros(3), position=np.zeros(2), velocity=np.zeros(3)
        )


@pytest.mark.parametrize(
    ("stiffness", "damping", "limit", "match"),
    [
        ([1.0, 2.0], [1.0], [1.0, 1.0], "same shape"),
        ([-1.0], [1.0], [1.0], "stiffness"),
        ([1.0], [math.nan], [1.0], "damping"),
        ([1.0], [1.0], [math.inf], "effort_limit"),
    ],
)
def test_gains_are_checked(
    stiffness: list[float], damping: list[float], limit: list[float], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        JointGains(stiffness=stiffness, damping=damping, effort_limit=limit)


def test_gains_are_read_only() -> None:
    gains = _gains()
    with pytest.raises(ValueError, match="read-only"):
        gains.stiffness[0] = 1.0
