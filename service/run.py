"""One run of a team: build the plant and controllers, run the loop, write the run folder.

The run folder holds:

* ``telemetry.mcap`` — every robot over time (see :mod:`herdsman.service.telemetry`);
* ``metrics.json`` — group and per-robot figures (see :mod:`herdsman.controller.metrics`) plus the
  loop's figures (real-time factor, overruns, cycles);
* ``run.png`` — the course with every trajectory and the metrics over time.

Telemetry and metrics are written even when the run is interrupted or a controller
fails: the plant is shut down (a safe stop) first, then the outputs are finished.

An emergency stop latched on the plant during the run (see
:meth:`herdsman.controller.hal.Plant.emergency_stop`) ends the loop cleanly; ``metrics.json``
then has an ``emergency_stop`` entry with the reason and the plant time the loop found it
(the entry is absent from a run without one).
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from herdsman.config import TeamConfig
from herdsman.controller.character_metrics import CharacterMetrics
from herdsman.controller.corral_metrics import CorralMetrics
from herdsman.controller.formation_metrics import FormationMetrics
from herdsman.controller.hal.plant import Plant
from herdsman.controller.hal.types import IntArray
from herdsman.controller.metrics import GroupMetrics, ProjectionSource
from herdsman.controller.runtime.loop import ControlLoop, CycleObserver, LoopResult
from herdsman.controller.runtime.status import CycleStatusLog
from herdsman.service.assembly import Team, assemble
from herdsman.service.plot import TrajectoryRecorder, plot_run
from herdsman.service.telemetry import McapTelemetry

TELEMETRY_FILE = "telemetry.mcap"
METRICS_FILE = "metrics.json"
PLOT_FILE = "run.png"


@dataclass(frozen=True)
class RunOutputs:
    """Where a run wrote its results and the figures it measured.

    Attributes:
        folder: The run folder.
        telemetry: MCAP file.
        metrics: ``metrics.json``.
        plot: PNG figure.
        summary: The content of ``metrics.json``.
    """

    folder: Path
    telemetry: Path
    metrics: Path
    plot: Path
    summary: dict[str, Any]


def team_description(team: Team) -> dict[str, Any]:
    """The team as telemetry records it once on ``/herdsman/team``: robots and course.

    Enough to replay the run from its telemetry alone (``herdsman replay``): each robot's
    footprint radius (contacts), the nominal speed and the rates. Files written before
    ``radius_m``, ``nominal_speed_m_s`` and ``rates`` were recorded lack them; the replay
    says what it could not work out.
    """
    course = team.config.course
    rates = team.config.rates
    return {
        "team": team.config.name,
        "backend": team.backend,
        "robots": [
            {
                "name": r.name,
                "group": r.group,
                "type": r.robot_type,
                "model": r.model,
                "radius_m": r.radius_m,
            }
            for r in team.spec.robots
        ],
        "nominal_speed_m_s": team.config.navigation.nominal_speed_m_s,
        "rates": {
            "navigation_hz": rates.navigation_hz,
            "control_hz": rates.control_hz,
            "telemetry_hz": rates.telemetry_hz,
        },
        "course": {
            "name": course.name,
            "closed": course.closed,
            "half_width_m": course.half_width_m,
            "points_m": [list(p) for p in course.points_xyz_m()],
            "length_m": team.path.length_m,
        },
    }


def group_metrics(
    team: Team, navigation: ProjectionSource, *, partition: IntArray | None = None
) -> tuple[GroupMetrics, FormationMetrics]:
    """The group and formation observers of a run of ``team`` navigated by ``navigation``.

    ``partition``: (N,) part of each robot, for side-by-side copies of a scenario
    (:meth:`FormationMetrics.summary_of`); None: one group.
    """
    nominal_speed_m_s = team.config.navigation.nominal_speed_m_s
    group = GroupMetrics(
        team.spec,
        navigation,
        nominal_speed_m_s=nominal_speed_m_s,
        path_length_m=team.path.length_m,
        half_width_m=team.path.half_width_m,
        obstacles=team.obstacles,
    )
    formation = FormationMetrics(
        team.spec,
        spacing_m=team.spacing_m,
        nominal_speed_m_s=nominal_speed_m_s,
        navigation_period_s=team.rates.navigation_period_s,
        partition=partition,
    )
    return group, formation


def run_team(
    config: TeamConfig | Team,
    folder: Path,
    *,
    pace_to_wall_clock: bool = False,
    on_progress: Callable[[float], None] | None = None,
    on_loop: Callable[[ControlLoop], None] | None = None,
    on_plant: Callable[[Plant], None] | None = None,
    on_loop_end: Callable[[], None] | None = None,
    observers: Sequence[CycleObserver] = (),
) -> RunOutputs:
    """Run a team once and write its run folder.

    Args:
        config: A validated team file, or a team already assembled from one (the CLI
            assembles to check a file before running it, and should not do it twice).
        folder: Run folder to create (may exist; its outputs are overwritten).
        pace_to_wall_clock: Run in real time instead of as fast as possible.
        on_progress: Called with the plant time covered, about once a navigation period.
        on_loop: Called with the loop before it starts (to wire a stop request).
        on_plant: Called with the plant as soon as it is built, before it is configured
            (to wire an emergency stop that must work during setup too).
        on_loop_end: Called when the loop has ended (or failed), before the plant is
            deactivated and shut down (to let an emergency stop in flight finish first).
        observers: Further loop observers, called after the run's own with every cycle
            (figures a caller computes beyond ``metrics.json``).

    Returns:
        Paths of the outputs and the metrics summary.

    Raises:
        herdsman.service.assembly.AssemblyError: the team cannot be assembled.
        controller.hal.HalError: the backend cannot be loaded or refused the team.
    """
    team = config if isinstance(config, Team) else assemble(config)
    config = team.config
    folder.mkdir(parents=True, exist_ok=True)
    rates = config.rates
    cycles_per_sample = max(1, round(rates.control_hz / rates.telemetry_hz))
    navigation = team.navigation()
    metrics, formation = group_metrics(team, navigation)
    trajectories = TrajectoryRecorder(team.spec, cycles_per_sample=cycles_per_sample)
    characters = CharacterMetrics(team.spec, cycles_per_sample=cycles_per_sample)
    corral = CorralMetrics(
        team.spec.n_robots,
        corral=team.corral,
        herders=team.obstacles.herders,
        cycles_per_sample=cycles_per_sample,
    )
    telemetry_path = folder / TELEMETRY_FILE
    result: LoopResult | None = None
    failure = ""
    wall_start_s = time.perf_counter()
    with (
        McapTelemetry(
            telemetry_path,
            team.spec,
            cycles_per_sample=cycles_per_sample,
            team=team_description(team),
        ) as telemetry,
        team.create_plant() as plant,
    ):
        if on_plant is not None:
            on_plant(plant)
        plant.configure()
        # A plant already emergency-stopped stays inactive; the loop sees the latch at its
        # first cycle and ends the run with it.
        if plant.emergency_stop_reason is None:
            plant.activate()
        # Updates of a throwaway controller compile (or load from cache) the numba kernels
        # this team's navigation uses, so compilation is not charged to the run's first
        # cycles; activate() has loaded the safety filter's. Twice: the neighbour tracker
        # builds its lists on the first update and scans them (another kernel) from the
        # second on.
        state = plant.read()
        warm = team.navigation()
        for _ in range(2):
            warm.update(state, period_s=team.rates.navigation_period_s)
        own: list[CycleObserver] = [metrics, formation, trajectories, telemetry]
        if characters.active:
            own.append(characters)
        if corral.corral is not None or corral.herders:
            own.append(corral)
        loop = ControlLoop(
            plant,
            navigation,
            team.locomotion(plant),
            rates=team.rates,
            observers=[*own, *observers],
        )
        if on_loop is not None:
            on_loop(loop)
        try:
            result = loop.run(
                duration_s=config.duration_s,
                pace_to_wall_clock=pace_to_wall_clock,
                on_progress=on_progress,
            )
        except BaseException as err:
            failure = f"{type(err).__name__}: {err}"
            raise
        finally:
            if on_loop_end is not None:
                on_loop_end()
            plant.deactivate()
            estop_reason = plant.emergency_stop_reason
            outputs = _write_outputs(
                folder,
                team,
                metrics,
                formation,
                trajectories,
                characters,
                corral,
                result,
                failure,
                wall_start_s,
                estop_reason,
            )
    return outputs


def _write_outputs(
    folder: Path,
    team: Team,
    metrics: GroupMetrics,
    formation: FormationMetrics,
    trajectories: TrajectoryRecorder,
    characters: CharacterMetrics,
    corral: CorralMetrics,
    result: LoopResult | None,
    failure: str,
    wall_start_s: float,
    estop_reason: str | None = None,
) -> RunOutputs:
    config = team.config
    summary: dict[str, Any] = {"team": config.name, "backend": team.backend}
    if result is not None:
        summary.update(
            duration_s=round(result.simulated_time_s, 6),
            wall_time_s=round(result.wall_time_s, 4),
            real_time_factor=round(result.real_time_factor, 3),
            cycles=result.cycles,
            navigation_updates=result.navigation_updates,
            overruns=result.overruns,
            missed_cycles=result.missed_cycles,
            stopped_early=result.stopped_early,
            observer_errors=result.observer_errors,
        )
    else:
        summary.update(
            duration_s=round(metrics.series.time_s[-1], 6) if metrics.series.time_s else 0.0,
            wall_time_s=round(time.perf_counter() - wall_start_s, 4),
            stopped_early=failure or "interrupted",
        )
    summary.update(
        rates={
            "navigation_hz": config.rates.navigation_hz,
            "control_hz": config.rates.control_hz,
            "telemetry_hz": config.rates.telemetry_hz,
            "physics_step_s": config.rates.physics_step_s,
        },
        seed=config.seed,
        course={"name": config.course.name, "length_m": round(team.path.length_m, 3)},
        machine={"python": platform.python_version(), "platform": platform.platform()},
    )
    group = metrics.summary()
    robots = group.pop("robots")
    summary.update(group)
    summary.update(formation.summary())
    summary.update(characters.summary())
    summary.update(corral.summary())
    summary["robots"] = robots
    if estop_reason is not None:
        # Latched outside the loop (during setup, or after its last cycle): the run's end.
        found_s = float(summary["duration_s"])
        if result is not None and math.isfinite(result.emergency_stop_time_s):
            found_s = result.emergency_stop_time_s - result.start_time_s
        summary["emergency_stop"] = {"reason": estop_reason, "time_s": round(found_s, 6)}
    metrics_path = folder / METRICS_FILE
    metrics_path.write_text(json.dumps(summary, indent=2) + "\n")

    plot_path = folder / PLOT_FILE
    n = team.spec.n_robots
    rtf = summary.get("real_time_factor")
    rtf_text = f", {rtf:g}× real time" if isinstance(rtf, int | float) else ""
    plot_run(
        plot_path,
        title=(
            f"{config.name}: {n} robots on '{config.course.name}', "
            f"{summary['duration_s']:g} s{rtf_text}\ncontact events: {summary['collisions']}, "
            f"{summary['path_outside_fraction'] * 100:.1f}% outside edges"
        ),
        spec=team.spec,
        course=team.path,
        trajectories=trajectories,
        series=metrics.series,
        formation=formation.series,
        spacing_m=team.spacing_m,
        status=result.status if result is not None else CycleStatusLog(0),
        control_period_s=team.rates.control_period_s,
        nominal_speed_m_s=config.navigation.nominal_speed_m_s,
        collision_points_xy_m=metrics.collision_points_xy_m,
        obstacles=team.obstacles,
        penetration_points_xy_m=metrics.penetration_points_xy_m,
        characters=characters,
        herding=corral if corral.corral is not None or corral.herders else None,
    )
    return RunOutputs(folder, folder / TELEMETRY_FILE, metrics_path, plot_path, summary)
