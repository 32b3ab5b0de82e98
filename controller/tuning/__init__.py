"""Automatic tuning of controller gains: simulated annealing over a batch of candidates."""

from __future__ import annotations

from herdsman.controller.tuning.annealing import (
    AnnealingResult,
    AnnealingSchedule,
    BatchAnnealer,
    TunedParameter,
)

__all__ = ["AnnealingResult", "AnnealingSchedule", "BatchAnnealer", "TunedParameter"]
