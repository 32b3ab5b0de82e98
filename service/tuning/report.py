"""The tuning report's figure: the search against evaluations, and the held-out comparison."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import matplotlib

matplotlib.use("Agg")  # no screen on these machines; select before pyplot is imported

import matplotlib.pyplot as plt

__all__ = ["plot_report"]

_COMPARED: Final = (
    ("objective", "objective (lower is better)"),
    ("spacing_error_mean_m", "spacing error (m)"),
    ("nominal_speed_error_mean_m_s", "error to nominal speed (m/s)"),
    ("heading_oscillation_rad_s", "heading oscillation (rad/s)"),
    ("path_outside_fraction", "time outside the course"),
    ("settle_time_s", "settle time (s)"),
)
_CANDIDATES: Final = (("current", "team's gains"), ("annealed", "annealed"), ("random", "random"))


def _steps(history: list[float | None], chains: int, start: int) -> tuple[list[int], list[float]]:
    evaluations, values = [], []
    for index, value in enumerate(history):
        if value is not None:
            evaluations.append(start + (index + 1) * chains)
            values.append(value)
    return evaluations, values


def plot_report(report: dict[str, Any], path: Path) -> None:
    """Draw ``report`` (the ``report.json`` of a tuning run) to the PNG ``path``.

    Left: the best objective so far against candidates evaluated, annealing and random
    search on the same budget. Right: the held-out seeds' figures of the team's gains,
    the annealed and the random-search best, each relative to the team's gains.
    """
    chains = int(report["plan"]["chains"])
    figure, (search, compared) = plt.subplots(1, 2, figsize=(13, 5))
    anneal_x, anneal_y = _steps(report["annealing"]["history"], chains, chains)
    random_x, random_y = _steps(report["random_search"]["history"], chains, 0)
    search.step(anneal_x, anneal_y, where="post", label="simulated annealing")
    search.step(random_x, random_y, where="post", label="random search")
    search.set_xlabel("candidates evaluated")
    search.set_ylabel("best mean objective on the tuning seeds")
    search.set_title(f"{report['team']}: search ({report['plan']['seeds']} seeds a candidate)")
    search.grid(True, alpha=0.3)
    search.legend()

    held_out = report["held_out"]
    width = 0.27
    for offset, (key, label) in enumerate(_CANDIDATES):
        ratios = []
        for figure_key, _ in _COMPARED:
            base = held_out["current"].get(figure_key)
            value = held_out[key].get(figure_key)
            ratios.append(value / base if base and value is not None else float("nan"))
        positions = [i + (offset - 1) * width for i in range(len(_COMPARED))]
        compared.bar(positions, ratios, width=width, label=label)
    compared.axhline(1.0, color="black", linewidth=0.8)
    compared.set_xticks(range(len(_COMPARED)))
    compared.set_xticklabels([label for _, label in _COMPARED], rotation=25, ha="right")
    compared.set_ylabel("relative to the team's gains")
    count = len(report["plan"]["held_out_seeds"])
    compared.set_title(f"held-out seeds ({count}), relative to the team's gains")
    compared.grid(True, axis="y", alpha=0.3)
    compared.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
