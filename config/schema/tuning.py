"""What ``herdsman tune`` may change and how it judges (``[tuning]``)."""

from __future__ import annotations

import math

from pydantic import Field, field_validator

from herdsman.config._messages import Loc, rule_error
from herdsman.config._model import ConfigModel

__all__ = ["TuningConfig"]


class TuningConfig(ConfigModel):
    """The team's tuning set-up: which types, which bounds, how many seeds.

    ``bounds`` maps a tuned parameter (``"<type>.<key>"``, see ``herdsman tune --help``) to
    ``[low, high]``, replacing its default bounds.
    """

    types: list[str] = Field(
        default_factory=list, description="robot types to tune (empty: every type used)"
    )
    keys: list[str] = Field(
        default_factory=list,
        description="gains keys to tune, e.g. ['kp_per_s', 'locomotion.speed_gain_n_m_s'] "
        "(empty: every key of the type's model)",
    )
    bounds: dict[str, list[float]] = Field(
        default_factory=dict,
        description='bounds of tuned parameters, e.g. { "walker.kp_per_s" = [0.1, 2.0] }',
    )
    seeds: int = Field(default=3, ge=1, description="seeded scenarios each candidate runs")
    held_out_seeds: int = Field(
        default=4, ge=1, description="further seeds the report compares gains on"
    )
    duration_s: float | None = Field(
        default=None, gt=0, description="length of each scenario in s (default: the team's)"
    )

    @field_validator("bounds")
    @classmethod
    def _ordered(cls, value: dict[str, list[float]]) -> dict[str, list[float]]:
        problems: list[tuple[Loc, str]] = [
            ((name,), f"must be [low, high] with low < high, finite; got {list(pair)!r}")
            for name, pair in value.items()
            if not (
                len(pair) == 2
                and math.isfinite(pair[0])
                and math.isfinite(pair[1])
                and pair[0] < pair[1]
            )
        ]
        if problems:
            raise rule_error(problems)
        return value
