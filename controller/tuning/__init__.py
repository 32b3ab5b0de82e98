"""Automatic tuning of controller gains: batched simulated annealing and its objective."""

from __future__ import annotations

from herdsman.controller.tuning.annealing import (
    AnnealingResult,
    AnnealingSchedule,
    BatchAnnealer,
    TunedParameter,
)
from herdsman.controller.tuning.objective import (
    ObjectiveWeights,
    objective_terms,
    objective_value,
)

__all__ = [
    "AnnealingResult",
    "AnnealingSchedule",
    "BatchAnnealer",
    "ObjectiveWeights",
    "TunedParameter",
    "objective_terms",
    "objective_value",
]
