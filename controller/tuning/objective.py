"""What tuning minimises: the group's figures from one run, weighted into one number.

A candidate's run is judged by the figures ``metrics.json`` already reports (see
:mod:`herdsman.controller.metrics` and :mod:`herdsman.controller.formation_metrics`). Each
term is made dimensionless first, so the weights say how much each matters, not in which
unit it happens to be measured:

=========================  =======================================================  ======
term                       dimensionless figure                                      weight
=========================  =======================================================  ======
``spacing``                ``spacing_error_mean_m / spacing_target_m``               1.0
``outside``                ``path_outside_fraction``                                 5.0
``contacts``               ``collisions / n_robots``                                 2.0
``penetrations``           ``obstacle_penetrations / n_robots``                      2.0
``speed``                  ``speed_error_mean_m_s / nominal_speed_m_s``              1.0
``nominal``                ``nominal_speed_error_mean_m_s / nominal_speed_m_s``      1.0
``oscillation``            ``heading_oscillation_rad_s / 1 rad/s``                   0.5
``settle``                 ``settle_time_s / duration_s`` (1 when it never settles)   1.0
``faults``                 ``robots_faulted / n_robots`` (a fall is a fault)         100.0
``limits``                 commands the safety filter had to change, per robot-cycle  10.0
=========================  =======================================================  ======

Faults and falls weigh most: a candidate that loses a robot is worse than any that keeps
them all. Requests beyond a type's limits are penalised, not only clamped, so tuning does
not learn to lean on the safety filter. A figure a run does not report (no herding: no
spacing) contributes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["ObjectiveWeights", "objective_terms", "objective_value"]


@dataclass(frozen=True)
class ObjectiveWeights:
    """How much each term of the module docstring's table counts.

    Raises:
        ValueError: a weight negative or not finite.
    """

    spacing: float = 1.0
    outside: float = 5.0
    contacts: float = 2.0
    penetrations: float = 2.0
    speed: float = 1.0
    nominal: float = 1.0
    oscillation: float = 0.5
    settle: float = 1.0
    faults: float = 100.0
    limits: float = 10.0

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"weight {item.name} must be finite and ≥ 0, got {value}")


def _number(summary: Mapping[str, Any], key: str) -> float | None:
    value = summary.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _ratio(summary: Mapping[str, Any], numerator: str, denominator: str) -> float | None:
    top, bottom = _number(summary, numerator), _number(summary, denominator)
    if top is None or bottom is None or bottom <= 0.0:
        return None
    return top / bottom


def objective_terms(summary: Mapping[str, Any]) -> dict[str, float]:
    """The dimensionless figures of one run's summary (``metrics.json``), by term name.

    Terms a run does not report are left out. ``commands_filtered`` and ``cycles``, when
    present, give the ``limits`` term.

    Raises:
        ValueError: a summary without ``n_robots`` (not a run's summary).
    """
    n_robots = _number(summary, "n_robots")
    if n_robots is None or n_robots < 1:
        raise ValueError("not a run's summary: no n_robots")
    terms: dict[str, float | None] = {
        "spacing": _ratio(summary, "spacing_error_mean_m", "spacing_target_m"),
        "outside": _number(summary, "path_outside_fraction"),
        "contacts": _ratio(summary, "collisions", "n_robots"),
        "penetrations": _ratio(summary, "obstacle_penetrations", "n_robots"),
        "speed": _ratio(summary, "speed_error_mean_m_s", "nominal_speed_m_s"),
        "nominal": _ratio(summary, "nominal_speed_error_mean_m_s", "nominal_speed_m_s"),
        "oscillation": _number(summary, "heading_oscillation_rad_s"),
        "faults": _ratio(summary, "robots_faulted", "n_robots"),
    }
    duration = _number(summary, "duration_s")
    if duration is not None and duration > 0.0 and "settle_time_s" in summary:
        settle = _number(summary, "settle_time_s")
        terms["settle"] = 1.0 if settle is None else min(settle / duration, 1.0)
    filtered, cycles = _number(summary, "commands_filtered"), _number(summary, "cycles")
    if filtered is not None and cycles is not None and cycles > 0:
        terms["limits"] = filtered / (cycles * n_robots)
    return {name: value for name, value in terms.items() if value is not None}


def objective_value(summary: Mapping[str, Any], weights: ObjectiveWeights | None = None) -> float:
    """The weighted sum of :func:`objective_terms` (lower is better)."""
    weights = weights or ObjectiveWeights()
    return sum(getattr(weights, name) * value for name, value in objective_terms(summary).items())
