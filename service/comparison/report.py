"""Run the comparison and report it: per type figures, JSON, a markdown table, a bar plot.

Each type runs through :func:`herdsman.service.run.run_team` (its own run folder, with
``metrics.json``, ``run.png`` and ``telemetry.mcap``) with a :class:`VelocityTracking`
observer beside the run's own. The figures per type (:func:`type_figures`):

* ``path_outside_fraction``: share of robot-samples outside the course's edges;
* ``spacing_error_rel``: mean |d_nn − D| / D (nearest-neighbour distance against the spacing);
* ``heading_lag_s`` / ``speed_lag_s``: the shift maximising the cross-correlation of the
  realised direction of travel (speed) with the requested heading (speed), and for
  hoppers ``heading_lag_hops`` / ``speed_lag_hops``: the same over the hop period
  (``hop_period_s``, the median time between consecutive apexes of a hopper's flights);
* ``velocity_error_rel``: mean |v_desired − v| over the nominal speed, and
  ``velocity_error_accel_s``: the same over the type's acceleration limit (how long full
  acceleration would take to remove it);
* ``falls``: robots that ended faulted (a hopper or bicycle that fell).

:func:`paper_ordering` says for each figure whether point masses ≤ hoppers ≤ bicyclists,
the paper's order of robustness.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from herdsman.service.assembly import assemble
from herdsman.service.comparison.lag import VelocityTracking
from herdsman.service.comparison.scenario import (
    LOOKAHEAD_S,
    NOMINAL_SPEED_FRACTION,
    PAPER_TYPES,
    ComparedType,
    ScenarioSize,
    compared_type,
    comparison_team,
)
from herdsman.service.run import run_team
from herdsman.service.run_folder import RunFolder, RunFolderError

__all__ = [
    "FIGURES",
    "JSON_FILE",
    "MARKDOWN_FILE",
    "PLOT_FILE",
    "ComparisonOutputs",
    "markdown_table",
    "paper_ordering",
    "plot_comparison",
    "run_comparison",
    "type_figures",
]

JSON_FILE: Final = "comparison.json"
MARKDOWN_FILE: Final = "comparison.md"
PLOT_FILE: Final = "comparison.png"

SAMPLE_HZ: Final = 50.0
"""Rate at which requested and realised velocity are sampled for the lag."""

MAX_LAG_S: Final = 4.0
"""Largest shift the lag estimator tries either way."""

FIGURES: Final[Mapping[str, str]] = {
    "path_outside_fraction": "outside the course (fraction of time)",
    "spacing_error_rel": "spacing error |d_nn − D| / D",
    "heading_lag_s": "heading lag (s)",
    "speed_lag_s": "speed lag (s)",
    "velocity_error_rel": "|v_desired − v| / nominal speed",
    "falls": "falls (robots faulted)",
}
"""The figures the plot and the ordering compare (lower is more robust), with their labels."""


def _round(value: float, digits: int = 4) -> float | None:
    return round(value, digits) if math.isfinite(value) else None


def type_figures(
    kind: ComparedType, summary: Mapping[str, Any], tracking: VelocityTracking
) -> dict[str, Any]:
    """The comparison's figures of one type from its run's summary and observer."""
    heading = tracking.heading_lag(MAX_LAG_S)
    speed = tracking.speed_lag(MAX_LAG_S)
    error_m_s, error_accel_s = tracking.velocity_error()
    nominal = kind.nominal_speed_m_s
    spacing_m = float(summary.get("spacing_target_m") or math.nan)
    spacing_error_m = float(summary.get("spacing_error_mean_m") or math.nan)
    figures: dict[str, Any] = {
        "type": kind.key,
        "robot_type": kind.type_name,
        "backend": kind.backend,
        "n_robots": int(summary["n_robots"]),
        "duration_s": float(summary["duration_s"]),
        "nominal_speed_m_s": round(nominal, 4),
        "length_unit_m": round(nominal * 1.0, 4),
        "spacing_m": _round(spacing_m),
        "path_outside_fraction": float(summary["path_outside_fraction"]),
        "spacing_error_mean_m": _round(spacing_error_m),
        "spacing_error_rel": _round(spacing_error_m / spacing_m),
        "heading_lag_s": _round(heading.lag_s),
        "heading_lag_correlation": _round(heading.correlation),
        "speed_lag_s": _round(speed.lag_s),
        "speed_lag_correlation": _round(speed.correlation),
        "velocity_error_mean_m_s": _round(error_m_s),
        "velocity_error_rel": _round(error_m_s / nominal),
        "velocity_error_accel_s": _round(error_accel_s),
        "speed_mean_m_s": float(summary["speed_mean_m_s"]),
        "falls": int(summary["robots_faulted"]),
        "real_time_factor": summary.get("real_time_factor"),
        "wall_time_s": summary.get("wall_time_s"),
    }
    if tracking.hoppers.size:
        period = tracking.hop_period_s()
        figures["hop_period_s"] = _round(period)
        figures["heading_lag_hops"] = _round(heading.lag_s / period)
        figures["speed_lag_hops"] = _round(speed.lag_s / period)
    return figures


def paper_ordering(figures: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per figure, the paper's three types ranked and whether the paper's order holds.

    The ranking is most robust (lowest) first; the paper's order is point mass, hopper,
    bicycle, and a tie counts as holding (falls are often 0 for several types). Empty when
    one of the three is missing.
    """
    by_type = {item["type"]: item for item in figures}
    if not all(key in by_type for key in PAPER_TYPES):
        return {}
    out: dict[str, Any] = {}
    for figure in FIGURES:
        if any(by_type[key].get(figure) is None for key in PAPER_TYPES):
            out[figure] = {"ranking": None, "holds": None}
            continue
        values = {key: float(by_type[key][figure]) for key in PAPER_TYPES}
        ranking = sorted(PAPER_TYPES, key=values.__getitem__)
        holds = all(a <= b for a, b in itertools.pairwise(values[key] for key in PAPER_TYPES))
        out[figure] = {"ranking": ranking, "holds": holds}
    return out


def _cell(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return f"{float(value):.{digits}g}"


def markdown_table(figures: Sequence[Mapping[str, Any]]) -> str:
    """The figures of every type as a markdown table (one row per type)."""
    header = (
        "| type | backend | robots | nominal speed m/s | outside | spacing error / D "
        "| heading lag s | speed lag s | lag in hops (heading, speed) | hop period s "
        "| \\|v_d − v\\| / nominal | falls |"
    )
    rows = [header, "|" + "---|" * 12]
    for item in figures:
        hops = "–"
        if item.get("hop_period_s") is not None:
            heading, speed = item.get("heading_lag_hops"), item.get("speed_lag_hops")
            hops = f"{_cell(heading, 2)}, {_cell(speed, 2)}"
        outside = float(item["path_outside_fraction"]) * 100.0
        rows.append(
            f"| {item['type']} | {item['backend']} | {item['n_robots']} "
            f"| {_cell(item['nominal_speed_m_s'])} | {outside:.1f} % "
            f"| {_cell(item['spacing_error_rel'], 2)} | {_cell(item['heading_lag_s'], 2)} "
            f"| {_cell(item['speed_lag_s'], 2)} | {hops} | {_cell(item.get('hop_period_s'), 3)} "
            f"| {_cell(item['velocity_error_rel'], 2)} | {item['falls']} of {item['n_robots']} |"
        )
    return "\n".join(rows) + "\n"


_COLOURS: Final[Mapping[str, str]] = {
    "point_mass": "#4c72b0",
    "diff_drive": "#8c8c8c",
    "hopper": "#55a868",
    "bicycle": "#c44e52",
}


def plot_comparison(path: Path, figures: Sequence[Mapping[str, Any]], *, title: str) -> None:
    """Bars per type, one panel per figure of :data:`FIGURES`, written as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [item["type"] for item in figures]
    colours = [_COLOURS.get(name, "#937860") for name in names]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.6), constrained_layout=True)
    for ax, (figure, label) in zip(axes.flat, FIGURES.items(), strict=True):
        values = [item.get(figure) for item in figures]
        heights = [float(v) if v is not None else 0.0 for v in values]
        if figure == "path_outside_fraction":
            heights = [h * 100.0 for h in heights]
            label = "outside the course (% of time)"
        bars = ax.bar(names, heights, color=colours)
        for bar, value, item in zip(bars, values, figures, strict=True):
            text = "–" if value is None else f"{bar.get_height():.3g}"
            if figure == "falls":
                text = f"{item['falls']} of {item['n_robots']}"
            hops = item.get(figure[:-2] + "_hops") if figure.endswith("lag_s") else None
            if hops is not None:
                text += f"\n({hops:.2f} hop)"
            ax.annotate(
                text,
                (bar.get_x() + bar.get_width() / 2.0, bar.get_height()),
                ha="center",
                va="bottom",
                fontsize=9,
            )
        ax.set_title(label, fontsize=11)
        ax.margins(y=0.25)
        if figure == "falls":
            ax.set_ylim(0, max(int(item["n_robots"]) for item in figures) * 1.15)
        ax.tick_params(axis="x", labelsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=80)
    plt.close(fig)


@dataclass(frozen=True)
class ComparisonOutputs:
    """What a comparison wrote.

    Attributes:
        folder: The output folder (one run folder per type inside it).
        json: ``comparison.json``: every type's figures and the paper's ordering.
        markdown: ``comparison.md``: the table.
        plot: ``comparison.png``: the bars.
        report: The content of ``comparison.json``.
    """

    folder: Path
    json: Path
    markdown: Path
    plot: Path
    report: dict[str, Any]


def run_comparison(
    types: Sequence[str],
    folder: Path,
    size: ScenarioSize,
    *,
    force: bool = False,
    on_type: Callable[[str, dict[str, Any]], None] | None = None,
) -> ComparisonOutputs:
    """Run every type of ``types`` on the scaled scenario and write the comparison.

    Args:
        types: Keys of :data:`herdsman.service.comparison.scenario.COMPARED_TYPES`.
        folder: Output folder (created; each type's run folder is ``folder/<type>``).
        size: Robots per type, run length, seed.
        force: Replace an earlier comparison's outputs in ``folder`` (refused without it).
        on_type: Called with each type's key and figures as soon as its run is done.

    Raises:
        ValueError: an unknown type, or none.
        herdsman.service.run_folder.RunFolderError: ``folder`` holds an earlier comparison
            and ``force`` is off; a type's run folder is in use or cannot be written.
    """
    if not types:
        raise ValueError("no types to compare")
    kinds = [compared_type(key) for key in types]
    earlier = [name for name in (JSON_FILE, MARKDOWN_FILE, PLOT_FILE) if (folder / name).exists()]
    if earlier and not force:
        raise RunFolderError(
            f"--out {folder}: already holds a comparison ({', '.join(earlier)}); add --force "
            "to replace it, or choose another folder"
        )
    figures: list[dict[str, Any]] = []
    wall_start_s = time.perf_counter()
    for kind in kinds:
        team = assemble(comparison_team(kind, size, base_dir=folder))
        every = max(1, round(kind.control_hz / SAMPLE_HZ))
        tracking = VelocityTracking(
            team.spec,
            sample_every_cycles=every,
            nominal_speed_m_s=kind.nominal_speed_m_s,
            control_period_s=team.rates.control_period_s,
        )
        with RunFolder(folder / kind.key, force=force) as run_folder:
            outputs = run_team(team, run_folder.path, observers=[tracking])
        item = type_figures(kind, outputs.summary, tracking)
        item["run_folder"] = kind.key
        figures.append(item)
        if on_type is not None:
            on_type(kind.key, item)
    report: dict[str, Any] = {
        "scenario": {
            "robots_per_type": size.count,
            "duration_s": size.duration_s,
            "seed": size.seed,
            "nominal_speed_fraction_of_max": NOMINAL_SPEED_FRACTION,
            "lookahead_s": LOOKAHEAD_S,
            "length_unit": "nominal speed x 1 s; course, half width, D and spawn in it",
        },
        "types": figures,
        "paper_ordering": paper_ordering(figures),
        "wall_time_s": round(time.perf_counter() - wall_start_s, 2),
    }
    json_path = folder / JSON_FILE
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    markdown_path = folder / MARKDOWN_FILE
    markdown_path.write_text(markdown_table(figures))
    plot_path = folder / PLOT_FILE
    plot_comparison(
        plot_path,
        figures,
        title=(
            f"Same navigation, same course in each type's units: {size.count} robots a type, "
            f"{size.duration_s:g} s (lower is more robust)"
        ),
    )
    return ComparisonOutputs(folder, json_path, markdown_path, plot_path, report)
