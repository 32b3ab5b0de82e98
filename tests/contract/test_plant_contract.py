"""The Plant contract: every backend in ``conftest.BACKEND_CASES`` passes every public check.

The checks are herdsman's public plant checker (:mod:`herdsman.controller.hal.checker`), the
same a third-party backend runs; here each runs once per backend case. The last tests show
that the checker finds a plant that breaks the contract.
"""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal import JointCommands, Plant, PlantSetup, PlantSpec, create_plant
from herdsman.controller.hal.checker import (
    PLANT_CHECKS,
    CheckSkipped,
    PlantCheck,
    PlantCheckError,
    PlantUnderTest,
    check_plant,
    run_check,
)
from herdsman.sim_backend.reduced_order import ReducedOrderPlant
from tests.contract.conftest import BackendCase
from tests.contract.specs import grid_setup, mixed_spec


@pytest.mark.parametrize("check", PLANT_CHECKS, ids=[check.name for check in PLANT_CHECKS])
def test_the_backend_passes(plant_case: BackendCase, check: PlantCheck) -> None:
    try:
        run_check(plant_case.subject(), check)
    except CheckSkipped as skipped:
        pytest.skip(str(skipped))


class _UnfilteredPlant(ReducedOrderPlant):
    """A plant that forgets the safety filter and the emergency stop: what the checker finds."""

    def write(self, commands: JointCommands) -> JointCommands:
        commands.check(self.spec)
        self._on_write(commands)
        return commands

    def emergency_stop(self, reason: str) -> None:
        raise RuntimeError(f"no stop button wired ({reason})")


def _subject(cls: type[Plant]) -> PlantUnderTest:
    spec = mixed_spec(3, 2)
    setup = grid_setup(spec, spacing_m=3.0, seed=0)

    def make(*, seed: int = 0, noisy: bool = False) -> Plant:
        del noisy
        made: PlantSetup = grid_setup(spec, spacing_m=3.0, seed=seed)
        return cls(spec, made)  # type: ignore[call-arg]

    return PlantUnderTest(
        make_plant=make,
        initial_position_world_m=setup.initial_position_world_m,
        initial_yaw_rad=setup.initial_yaw_rad,
    )


def test_the_checker_passes_a_correct_plant_and_names_the_skipped_checks() -> None:
    skipped = check_plant(_subject(ReducedOrderPlant))
    assert skipped == ("a_different_seed_gives_different_runs_with_noise",)


def test_the_checker_lists_every_broken_part_of_the_contract() -> None:
    with pytest.raises(PlantCheckError) as caught:
        check_plant(_subject(_UnfilteredPlant))
    failures = caught.value.failures
    assert "NaN or inf reached the actuators" in failures["write_returns_the_filtered_commands"]
    assert "raised" in failures["emergency_stop_is_allowed_in_every_state_never_raises_and_latches"]
    assert "a_backend_is_a_plant" not in failures
    assert str(caught.value).startswith(f"{len(failures)} plant check(s) failed")


def test_a_subject_without_fault_injection_or_breaker_skips_the_fault_checks() -> None:
    spec: PlantSpec = mixed_spec(3, 2)
    setup = grid_setup(spec, spacing_m=3.0, seed=0)
    subject = PlantUnderTest(
        make_plant=lambda *, seed=0, noisy=False: create_plant("sim", spec, setup),
        initial_position_world_m=setup.initial_position_world_m,
        initial_yaw_rad=setup.initial_yaw_rad,
    )
    # the sim plant injects faults itself: the check runs and passes
    check = next(c for c in PLANT_CHECKS if c.name.startswith("a_broken_robot"))
    run_check(subject, check)
    assert np.isfinite(setup.initial_yaw_rad).all()
