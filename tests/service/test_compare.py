"""The robustness comparison: its lag estimator, its scaled scenario, its figures and command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from herdsman.service.cli import EXIT_BAD_INPUT, EXIT_OK, main
from herdsman.service.comparison import command
from herdsman.service.comparison.lag import cross_correlation_lag, hop_period_s
from herdsman.service.comparison.report import (
    JSON_FILE,
    MARKDOWN_FILE,
    PLOT_FILE,
    markdown_table,
    paper_ordering,
    run_comparison,
)
from herdsman.service.comparison.scenario import (
    COMPARED_TYPES,
    DEFAULT_TYPES,
    LOOKAHEAD_S,
    ScenarioSize,
    compared_type,
    comparison_team,
)

_PERIOD_S = 0.02


def _smooth_signal(rng: np.random.Generator, n: int, columns: int) -> np.ndarray:
    """Band-limited noise: white noise through a 1 s moving average, so a delay is well posed."""
    white = rng.standard_normal((n + 200, columns))
    kernel = np.ones(50) / 50.0
    smooth = np.stack([np.convolve(white[:, c], kernel, mode="same") for c in range(columns)], 1)
    return smooth


def _delayed(signal: np.ndarray, delay_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(requested, realised): the realised signal is the requested one ``delay_s`` later,
    linearly interpolated between samples (so the delay need not be whole samples)."""
    t = np.arange(signal.shape[0]) * _PERIOD_S
    inner = slice(100, signal.shape[0] - 100)
    realised = np.stack(
        [np.interp(t - delay_s, t, signal[:, c]) for c in range(signal.shape[1])], axis=1
    )
    return signal[inner], realised[inner]


@pytest.mark.parametrize("delay_s", [0.0, 0.13, 0.37, 1.5])
def test_a_known_delay_is_recovered_to_a_fraction_of_a_sample(delay_s: float) -> None:
    rng = np.random.default_rng(7)
    requested, realised = _delayed(_smooth_signal(rng, 2000, 4), delay_s)
    estimate = cross_correlation_lag(requested, realised, sample_period_s=_PERIOD_S, max_lag_s=3.0)
    assert estimate.lag_s == pytest.approx(delay_s, abs=0.25 * _PERIOD_S)
    assert estimate.correlation > 0.99


def test_a_signal_that_leads_gives_a_negative_lag() -> None:
    rng = np.random.default_rng(3)
    requested, realised = _delayed(_smooth_signal(rng, 1500, 1), 0.4)
    estimate = cross_correlation_lag(
        realised[:, 0], requested[:, 0], sample_period_s=_PERIOD_S, max_lag_s=2.0
    )
    assert estimate.lag_s == pytest.approx(-0.4, abs=0.25 * _PERIOD_S)


def test_invalid_samples_do_not_count_and_noise_still_finds_the_delay() -> None:
    rng = np.random.default_rng(11)
    requested, realised = _delayed(_smooth_signal(rng, 3000, 3), 0.5)
    realised = realised + 0.3 * realised.std() * rng.standard_normal(realised.shape)
    valid = np.ones(realised.shape, dtype=bool)
    valid[400:900, 1] = False
    realised[400:900, 1] = 1e6  # garbage where the robot is marked invalid (e.g. faulted)
    estimate = cross_correlation_lag(
        requested, realised, sample_period_s=_PERIOD_S, max_lag_s=2.0, valid=valid
    )
    assert estimate.lag_s == pytest.approx(0.5, abs=0.03)


def test_a_first_order_lag_is_found_near_its_time_constant() -> None:
    # Slow against the time constant (ωτ ≤ 0.15), where a first-order lag is nearly a delay.
    t = np.arange(6000) * _PERIOD_S
    requested = np.sin(0.3 * t) + 0.5 * np.sin(0.17 * t + 1.0)
    tau_s = 0.5
    realised = np.zeros_like(requested)
    alpha = _PERIOD_S / tau_s
    for i in range(1, requested.size):
        realised[i] = realised[i - 1] + alpha * (requested[i - 1] - realised[i - 1])
    estimate = cross_correlation_lag(
        requested[500:], realised[500:], sample_period_s=_PERIOD_S, max_lag_s=3.0
    )
    assert estimate.lag_s == pytest.approx(tau_s, rel=0.1)


def test_a_constant_signal_has_no_lag_and_bad_shapes_are_refused() -> None:
    flat = np.ones(200)
    assert math.isnan(
        cross_correlation_lag(flat, flat, sample_period_s=_PERIOD_S, max_lag_s=1.0).lag_s
    )
    with pytest.raises(ValueError, match="one shape"):
        cross_correlation_lag(np.ones(10), np.ones(11), sample_period_s=0.1, max_lag_s=1.0)


def test_hop_period_is_the_median_apex_interval() -> None:
    assert hop_period_s([[0.0, 0.5, 1.0, 1.5], [0.2, 0.7, 1.3]]) == pytest.approx(0.5)
    assert math.isnan(hop_period_s([[1.0], []]))


def test_every_type_gets_the_same_course_in_its_own_length_unit(tmp_path: Path) -> None:
    size = ScenarioSize(count=3, duration_s=5.0)
    shapes = []
    for key in COMPARED_TYPES:
        kind = compared_type(key)
        team = comparison_team(kind, size, base_dir=tmp_path)
        unit_m = team.navigation.nominal_speed_m_s
        assert unit_m == pytest.approx(0.6 * kind.max_speed_m_s)
        assert team.navigation.lookahead_s == LOOKAHEAD_S
        herding = team.navigation.herding
        assert herding.spacing_m / unit_m == pytest.approx(1.4)
        assert team.course.half_width_m / unit_m == pytest.approx(3.0)
        shapes.append(np.asarray(team.course.points_xyz_m())[:, :2] / unit_m)
    for shape in shapes[1:]:
        np.testing.assert_allclose(shape, shapes[0], atol=1e-9)


def test_the_command_knows_the_scenario_types() -> None:
    assert command._TYPES == COMPARED_TYPES
    assert command._DEFAULT_TYPES == DEFAULT_TYPES


def test_figures_of_a_small_reduced_order_run(tmp_path: Path) -> None:
    outputs = run_comparison(
        ["point_mass", "diff_drive"], tmp_path, ScenarioSize(count=3, duration_s=8.0)
    )
    figures = {item["type"]: item for item in outputs.report["types"]}
    for key, item in figures.items():
        metrics = json.loads((tmp_path / key / "metrics.json").read_text())
        assert item["path_outside_fraction"] == metrics["path_outside_fraction"]
        assert item["spacing_error_rel"] == pytest.approx(
            metrics["spacing_error_mean_m"] / metrics["spacing_target_m"], abs=1e-4
        )
        assert item["falls"] == metrics["robots_faulted"] == 0
        assert item["n_robots"] == 3
        assert item["heading_lag_correlation"] > 0.9
    # A point mass turns its velocity at once; a diff drive turns through its heading loop
    # (2 /s: a time constant of half a second).
    assert figures["point_mass"]["heading_lag_s"] < 0.15
    assert 0.25 < figures["diff_drive"]["heading_lag_s"] < 1.0
    assert "hop_period_s" not in figures["point_mass"]
    assert outputs.report["paper_ordering"] == {}  # the paper's three are not all here


def test_ordering_and_table_from_figures() -> None:
    base = {
        "backend": "sim",
        "n_robots": 6,
        "nominal_speed_m_s": 1.0,
        "spacing_error_rel": 0.1,
        "speed_lag_s": 0.1,
        "velocity_error_rel": 0.1,
        "falls": 0,
    }
    figures = [
        {**base, "type": "point_mass", "path_outside_fraction": 0.0, "heading_lag_s": 0.05},
        {
            **base,
            "type": "hopper",
            "path_outside_fraction": 0.03,
            "heading_lag_s": 0.4,
            "hop_period_s": 0.5,
            "heading_lag_hops": 0.8,
            "speed_lag_hops": 0.2,
        },
        {**base, "type": "bicycle", "path_outside_fraction": 0.01, "heading_lag_s": 0.8},
    ]
    ordering = paper_ordering(figures)
    assert ordering["heading_lag_s"] == {
        "ranking": ["point_mass", "hopper", "bicycle"],
        "holds": True,
    }
    assert ordering["path_outside_fraction"]["holds"] is False
    assert ordering["falls"]["holds"] is True  # a tie holds
    table = markdown_table(figures)
    assert table.count("\n") == 5
    assert "| hopper | sim | 6 |" in table
    assert "0.8, 0.2" in table
    assert "3.0 %" in table


def test_compare_command_end_to_end_on_reduced_order_types(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cmp"
    args = ["compare", "--types", "point_mass,diff_drive", "--count", "3", "--duration", "6"]
    assert main([*args, "--out", str(out)]) == EXIT_OK
    printed = capsys.readouterr()
    assert "| point_mass | sim | 3 |" in printed.out
    assert "| diff_drive | sim | 3 |" in printed.out
    report = json.loads((out / JSON_FILE).read_text())
    assert [item["type"] for item in report["types"]] == ["point_mass", "diff_drive"]
    assert (out / MARKDOWN_FILE).read_text().count("\n") == 4
    assert (out / PLOT_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "point_mass" / "metrics.json").exists()
    # An earlier comparison is kept unless --force.
    assert main([*args, "--out", str(out)]) == EXIT_BAD_INPUT
    assert "--force" in capsys.readouterr().err
    assert main([*args, "--out", str(out), "--force"]) == EXIT_OK


def test_compare_refuses_an_unknown_type(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["compare", "--types", "point_mass,unicycle"])
    assert exit_info.value.code == EXIT_BAD_INPUT
    assert "unicycle" in capsys.readouterr().err
