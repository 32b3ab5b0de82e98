"""The tuning objective: dimensionless terms of a run's figures, faults weighing most."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from herdsman.controller.tuning.objective import ObjectiveWeights, objective_terms, objective_value
from herdsman.service.cli import main

GOOD = {
    "n_robots": 10,
    "duration_s": 20.0,
    "spacing_target_m": 2.0,
    "spacing_error_mean_m": 0.2,
    "path_outside_fraction": 0.0,
    "collisions": 0,
    "obstacle_penetrations": 0,
    "nominal_speed_m_s": 1.0,
    "speed_error_mean_m_s": 0.05,
    "nominal_speed_error_mean_m_s": 0.1,
    "heading_oscillation_rad_s": 0.2,
    "settle_time_s": 4.0,
    "robots_faulted": 0,
}


def test_terms_are_dimensionless_and_weighted() -> None:
    terms = objective_terms(GOOD)
    assert terms == pytest.approx(
        {
            "spacing": 0.1,
            "outside": 0.0,
            "contacts": 0.0,
            "penetrations": 0.0,
            "speed": 0.05,
            "nominal": 0.1,
            "oscillation": 0.2,
            "faults": 0.0,
            "settle": 0.2,
        }
    )
    assert objective_value(GOOD) == pytest.approx(0.1 + 0.05 + 0.1 + 0.5 * 0.2 + 0.2)
    only_spacing = ObjectiveWeights(**{name: 0.0 for name in terms if name != "spacing"})
    assert objective_value(GOOD, only_spacing) == pytest.approx(0.1)


def test_a_lost_robot_outweighs_every_other_figure() -> None:
    sloppy = {**GOOD, "spacing_error_mean_m": 2.0, "path_outside_fraction": 0.3, "collisions": 5}
    one_down = {**GOOD, "robots_faulted": 1}
    assert objective_value(one_down) > objective_value(sloppy)


def test_a_run_that_never_settles_counts_its_whole_length() -> None:
    assert objective_terms({**GOOD, "settle_time_s": None})["settle"] == 1.0
    assert "settle" not in objective_terms({k: v for k, v in GOOD.items() if k != "settle_time_s"})


def test_requests_beyond_the_limits_are_penalised_per_robot_cycle() -> None:
    terms = objective_terms({**GOOD, "commands_filtered": 50, "cycles": 1000})
    assert terms["limits"] == pytest.approx(50 / (1000 * 10))


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="n_robots"):
        objective_terms({"collisions": 1})
    with pytest.raises(ValueError, match="faults"):
        ObjectiveWeights(faults=-1.0)


def test_a_real_runs_metrics_give_a_finite_objective(tmp_path: Path) -> None:
    assert main(["run", "small", "--duration", "3", "--out", str(tmp_path / "r")]) == 0
    summary = json.loads((tmp_path / "r" / "metrics.json").read_text())
    terms = objective_terms(summary)
    assert {"spacing", "outside", "contacts", "speed", "faults", "settle"} <= set(terms)
    assert objective_value(summary) >= 0.0
