"""The compiled hopper controller against its numpy formulation, along real hopping runs.

Both controllers see the same states; the compiled one drives the plant. Their memories
(phase, stance time, thrust, apex height) must stay identical: they are made of the same
additions and comparisons. Their commands may differ in the last bits only, where ``atan2``
and ``asin`` come from the C library in one and from numpy's own routines in the other.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from herdsman.controller.hal import JointCommands
from herdsman.controller.locomotion.hopper import HopperLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from tests.locomotion.hopper_reference import HopperLocomotionReference
from tests.locomotion.hopper_sim import CONTROL_PERIOD_S, make_hoppers

_MEMORY = ("in_stance", "stance_time_s", "thrust_n", "thrust_loss_n", "apex_height_m")


def _side_by_side(
    n: int, duration_s: float, desired: Callable[[float], DesiredVelocity], **push: float
) -> tuple[float, int]:
    """Run ``n`` hoppers; return the largest command difference and the ticks compared."""
    run = make_hoppers(n)
    spec = run.plant.spec
    compiled, reference = HopperLocomotion(spec), HopperLocomotionReference(spec)
    largest, ticks = 0.0, round(duration_s / CONTROL_PERIOD_S)
    for k in range(1, ticks + 1):
        if push and k == ticks // 2:
            run.plant.apply_impulse(0, np.array([push["x"], push["y"], 0.0]))
        state = run.plant.read()
        wanted = desired(state.time_s)
        ours, theirs = JointCommands.disabled(spec), JointCommands.disabled(spec)
        compiled.write(state, wanted, ours)
        reference.write(state, wanted, theirs)
        np.testing.assert_array_equal(ours.mode, theirs.mode)
        np.testing.assert_allclose(ours.value, theirs.value, rtol=1e-12, atol=1e-9)
        largest = max(largest, float(np.max(np.abs(ours.value - theirs.value))))
        for name in _MEMORY:
            np.testing.assert_array_equal(
                getattr(compiled, name), getattr(reference, name), err_msg=f"tick {k}: {name}"
            )
        run.plant.write(ours)
        run.plant.advance(k * CONTROL_PERIOD_S)
    return largest, ticks


def test_the_compiled_controller_matches_numpy_through_hops_turns_and_a_push() -> None:
    def desired(time_s: float) -> DesiredVelocity:
        # Hop in place, then run off in three headings (one beyond ±π, to be wrapped).
        moving = time_s > 0.8
        heading = np.array([0.0, 2.5, -4.0]) if moving else np.zeros(3)
        return DesiredVelocity(heading, np.full(3, 0.9 if moving else 0.0))

    largest, ticks = _side_by_side(3, 2.4, desired, x=3.0, y=8.0)
    assert ticks == 1200
    assert largest < 1e-9


def test_the_compiled_controller_matches_numpy_on_non_finite_desired_velocities() -> None:
    bad = DesiredVelocity(np.array([math.nan, 0.3]), np.array([0.5, math.inf]))
    largest, _ = _side_by_side(2, 1.0, lambda _t: bad)
    assert largest < 1e-9
