"""Fixtures of the simulated-backend tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import pytest

from herdsman.controller.hal import PlantSetup, RobotSpec, create_plant
from herdsman.sim_backend.reduced_order import ReducedOrderPlant
from tests.contract.specs import placed_setup, spec_of

__all__ = ["make_sim"]

MakeSim = Callable[..., ReducedOrderPlant]


@pytest.fixture
def make_sim() -> Iterator[MakeSim]:
    """Factory of configured, active sim plants; every plant made is shut down after the test.

    Called as ``make_sim(robots, positions_xy_m, yaws_rad, *, seed=0, activate=True,
    **options)`` (options go to ``PlantSetup.options``, ``faults`` to its scheduled faults)
    or ``make_sim(robots, setup=...)``.
    """
    made: list[ReducedOrderPlant] = []

    def make(
        robots: Sequence[RobotSpec],
        positions_xy_m: Sequence[tuple[float, float]] | None = None,
        yaws_rad: Sequence[float] | None = None,
        *,
        setup: PlantSetup | None = None,
        activate: bool = True,
        seed: int = 0,
        **options: Any,
    ) -> ReducedOrderPlant:
        spec = spec_of(robots)
        if setup is None:
            if positions_xy_m is None:
                positions_xy_m = [(5.0 * i, 0.0) for i in range(len(robots))]
            faults = options.pop("faults", ())
            setup = placed_setup(
                positions_xy_m, yaws_rad, seed=seed, options=options, faults=faults
            )
        plant = create_plant("sim", spec, setup)
        assert isinstance(plant, ReducedOrderPlant)
        made.append(plant)
        plant.configure()
        if activate:
            plant.activate()
        return plant

    yield make
    for plant in made:
        plant.shutdown()
