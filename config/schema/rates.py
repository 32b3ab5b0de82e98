"""How often each part of the control loop runs (``[rates]``)."""

from __future__ import annotations

import math
from typing import Final

from pydantic import Field, model_validator

from herdsman.config._messages import Loc, rule_error
from herdsman.config._model import ConfigModel

__all__ = ["RatesConfig"]

_MULTIPLE_TOLERANCE: Final = 1e-9
"""Relative tolerance when checking that one rate is an integer multiple of another."""


class RatesConfig(ConfigModel):
    """How often each part of the control loop runs.

    ``control_hz`` must be an integer multiple of ``navigation_hz`` and of ``telemetry_hz``
    (the loop is phase-locked: navigation and telemetry run on every k-th control tick), and
    one physics step may not be longer than one control period.
    """

    navigation_hz: float = Field(
        default=10.0, gt=0, description="navigation rate in Hz (desired velocities)"
    )
    control_hz: float = Field(
        default=100.0, gt=0, description="locomotion and joint control rate in Hz"
    )
    telemetry_hz: float = Field(default=10.0, gt=0, description="telemetry rate in Hz")
    physics_step_s: float = Field(
        default=0.005, gt=0, description="simulated physics step in seconds"
    )

    @model_validator(mode="after")
    def _rates_fit_together(self) -> RatesConfig:
        problems: list[tuple[Loc, str]] = []
        for other in ("navigation_hz", "telemetry_hz"):
            base = float(getattr(self, other))
            ratio = self.control_hz / base
            nearest = round(ratio)
            if nearest < 1 or abs(ratio - nearest) > _MULTIPLE_TOLERANCE * ratio:
                candidates = sorted({max(1, math.floor(ratio)), max(1, math.ceil(ratio))})
                tries = " or ".join(repr(round(k * base, 9)) for k in candidates)
                problems.append(
                    (
                        ("control_hz",),
                        f"must be an integer multiple of {other} ({base!r}); "
                        f"got {self.control_hz!r} (try {tries})",
                    )
                )
        control_period_s = 1.0 / self.control_hz
        if self.physics_step_s > control_period_s * (1.0 + _MULTIPLE_TOLERANCE):
            problems.append(
                (
                    ("physics_step_s",),
                    f"must be at most the control period 1 / control_hz "
                    f"({control_period_s:.6g} s); got {self.physics_step_s!r}",
                )
            )
        if problems:
            raise rule_error(problems)
        return self
