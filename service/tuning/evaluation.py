"""Evaluating gain candidates: many candidates × seeds simulated as one group.

A *scenario* is the team's scene under one seed (so with its own jittered starts) with one
candidate's gains for each robot type. Scenarios run side by side in one plant: each is
placed in its own square of a grid, far enough apart that no robot sees, avoids or touches
a robot of another scenario, and each robot follows its own scenario's copy of the course
(:class:`~herdsman.controller.navigation.controller.NavigationController`'s path offset).
One navigation update, one locomotion pass and one plant step then serve every scenario,
and one set of metrics observers gives each scenario's figures
(:meth:`~herdsman.controller.metrics.GroupMetrics.summary_of`,
:meth:`~herdsman.controller.formation_metrics.FormationMetrics.summary_of`).

Where a scenario lies is fixed by its *slot* (its place in the tuner's batch), not by which
other scenarios share its plant: on the reduced-order plant, whose robots move
independently, a scenario gives the same figures to the last bit whether it runs alone or
with others, so how the batch is cut into chunks for worker processes changes nothing.
The articulated characters share one MuJoCo model and its contact solver, so there a
batch changes the figures a little (:mod:`benchmarks.tuning` reports how much).

Scheduled ``[[faults]]`` are left out: tuning judges how gains behave, not a fault the
team file injects. So is a pursuing ``[herder]``: it reacts to the whole group it sees, and
a copy of it per scenario is not built yet; a scripted one (``policy = "waypoints"``) is
kept, copied with its scenario.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from herdsman.config import TeamConfig, TypeGainsConfig
from herdsman.config.hardware import HARDWARE_BACKEND
from herdsman.controller.hal.types import FloatArray, IntArray, RobotSpec
from herdsman.controller.navigation.obstacle_shapes import Obstacles
from herdsman.controller.robot_models import build_spec
from herdsman.controller.runtime.loop import ControlLoop
from herdsman.controller.tuning.objective import ObjectiveWeights, objective_value
from herdsman.service.assembly import BackendPart, Team, assemble
from herdsman.service.run import group_metrics

__all__ = [
    "Scenario",
    "ScenarioResult",
    "TuningError",
    "check_tunable",
    "evaluate_scenarios",
    "scenario_config",
    "slot_offset_xy_m",
]

_GRID_COLUMNS: Final = 16
"""Scenarios per row of the grid."""

_SCENARIO_GAP_M: Final = 500.0
"""Clear ground between two scenarios' squares, beyond every robot's view and reach."""

_SIMULATED_BACKENDS: Final = frozenset({"sim", "mujoco"})


class TuningError(ValueError):
    """A team that cannot be tuned as asked (the message says why)."""


@dataclass(frozen=True)
class Scenario:
    """One candidate's gains under one seed, in one slot of the batch.

    Attributes:
        gains: Each tuned robot type's gains, by type name (types not named keep theirs).
        seed: Seed of the run (start jitter, plant noise).
        slot: Where in the grid it runs (see the module docstring).
    """

    gains: Mapping[str, TypeGainsConfig]
    seed: int
    slot: int


@dataclass(frozen=True)
class ScenarioResult:
    """What one scenario's run gave.

    Attributes:
        summary: Its figures, as ``metrics.json`` names them (group and formation).
        objective: Their weighted sum (:func:`~herdsman.controller.tuning.objective_value`).
    """

    summary: dict[str, Any]
    objective: float


def scenario_config(
    base: TeamConfig, gains: Mapping[str, TypeGainsConfig], seed: int
) -> TeamConfig:
    """The team file of one scenario: ``base`` with its seed and types' gains replaced.

    Raises:
        TuningError: a type named in ``gains`` that the team does not have.
    """
    types = dict(base.types)
    for name, own in gains.items():
        if name not in types:
            raise TuningError(f"the team has no robot type {name!r}")
        types[name] = types[name].model_copy(update={"gains": own})
    update: dict[str, Any] = {"types": types, "seed": seed, "faults": []}
    if base.herder is not None and base.herder.policy == "pursuit":
        update["herder"] = None
    return base.model_copy(update=update)


def _course_extent_m(team: Team) -> float:
    path = team.path
    s = np.linspace(0.0, path.length_m, 4001)
    xy = path.point_at(s)[:, :2]
    span = xy.max(axis=0) - xy.min(axis=0)
    start = team.setup.initial_position_world_m[:, :2]
    spread = float(np.abs(start - xy.mean(axis=0)).max(initial=0.0)) if start.size else 0.0
    return float(max(span.max(), 2.0 * spread)) + 2.0 * path.half_width_m


def slot_offset_xy_m(slot: int, square_m: float) -> FloatArray:
    """(2,) where a slot's scenario lies: rows of squares ``square_m`` wide, 16 to a row."""
    row, column = divmod(slot, _GRID_COLUMNS)
    return np.array([column * square_m, row * square_m], dtype=np.float64)


def check_tunable(base: TeamConfig) -> None:
    """Raise TuningError unless every robot of ``base`` is on one simulated backend."""
    robots = base.resolved_robots()
    backends = {robot.backend for robot in robots}
    if HARDWARE_BACKEND in backends or not backends <= _SIMULATED_BACKENDS:
        raise TuningError(
            "tuning runs simulated scenarios only: every robot must be on the 'sim' or "
            f"'mujoco' backend, this team uses {', '.join(sorted(backends))}"
        )
    if len(backends) > 1:
        raise TuningError("tuning needs one backend for the whole team, not a mix")


def batched_team(base: TeamConfig, scenarios: Sequence[Scenario]) -> tuple[Team, list[IntArray]]:
    """One team holding every scenario side by side, and each scenario's robot indices.

    Raises:
        TuningError: no scenarios, two in one slot, or a team that cannot be tuned.
    """
    if not scenarios:
        raise TuningError("no scenarios to evaluate")
    slots = [scenario.slot for scenario in scenarios]
    if len(set(slots)) != len(slots) or min(slots) < 0:
        raise TuningError("each scenario needs its own slot, from 0")
    check_tunable(base)
    teams = [assemble(scenario_config(base, s.gains, s.seed)) for s in scenarios]
    first = teams[0]
    square_m = _course_extent_m(first) + _SCENARIO_GAP_M
    robots: list[RobotSpec] = []
    positions: list[FloatArray] = []
    yaws: list[FloatArray] = []
    offsets: list[FloatArray] = []
    slots_xy_m: list[FloatArray] = []
    obstacles: list[Obstacles] = []
    members: list[IntArray] = []
    start = 0
    for scenario, team in zip(scenarios, teams, strict=True):
        offset = slot_offset_xy_m(scenario.slot, square_m)
        tag = f"#{scenario.slot}"
        robots.extend(
            dataclasses.replace(robot, name=robot.name + tag, group=robot.group + tag)
            for robot in team.spec.robots
        )
        moved = team.setup.initial_position_world_m.copy()
        moved[:, :2] += offset
        positions.append(moved)
        yaws.append(team.setup.initial_yaw_rad)
        n = team.spec.n_robots
        offsets.append(np.tile(offset, (n, 1)))
        slots_xy_m.append(offset)
        obstacles.append(team.obstacles.translated(offset))
        members.append(np.arange(start, start + n, dtype=np.intp))
        start += n
    spec = build_spec(robots)
    options = first.parts[0].options
    part = BackendPart(first.parts[0].backend, np.arange(start, dtype=np.intp), options, ())
    terrain = first.setup.terrain
    if terrain is not None:
        # Every scenario rides its own copy of the course's ground.
        terrain = dataclasses.replace(terrain, copies_offset_xy_m=np.array(slots_xy_m))
    setup = dataclasses.replace(
        first.setup,
        initial_position_world_m=np.concatenate(positions),
        initial_yaw_rad=np.concatenate(yaws),
        options=options,
        scheduled_faults=(),
        terrain=terrain,
    )
    robot_gains = tuple(
        team.config.types[robot.robot_type].gains for team in teams for robot in team.spec.robots
    )
    batch = dataclasses.replace(
        first,
        spec=spec,
        setup=setup,
        parts=(part,),
        obstacles=Obstacles.combined(obstacles),
        path_offset_xy_m=np.concatenate(offsets),
        robot_gains=robot_gains,
    )
    return batch, members


def evaluate_scenarios(
    base: TeamConfig,
    scenarios: Sequence[Scenario],
    *,
    duration_s: float | None = None,
    weights: ObjectiveWeights | None = None,
) -> list[ScenarioResult]:
    """Run every scenario side by side for ``duration_s`` and judge each.

    Args:
        base: The team file (validated).
        scenarios: What to run.
        duration_s: Plant time of each run (default: the team's ``duration_s``).
        weights: Objective weights (default: :class:`ObjectiveWeights`).

    Returns:
        One result per scenario, in order.

    Raises:
        TuningError: the team cannot be tuned, or the scenarios are unusable.
    """
    duration = base.duration_s if duration_s is None else duration_s
    if not (math.isfinite(duration) and duration > 0.0):
        raise TuningError(f"duration_s must be positive, got {duration}")
    team, members = batched_team(base, scenarios)
    navigation = team.navigation()
    partition = np.empty(team.spec.n_robots, dtype=np.intp)
    for index, robots in enumerate(members):
        partition[robots] = index
    group, formation = group_metrics(team, navigation, partition=partition)
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        loop = ControlLoop(
            plant,
            navigation,
            team.locomotion(plant),
            rates=team.rates,
            observers=[group, formation],
        )
        try:
            result = loop.run(duration_s=duration)
        finally:
            plant.deactivate()
    if result.observer_errors:
        raise TuningError(f"a metrics observer failed: {result.observer_errors[0]}")
    results = []
    for index, robots in enumerate(members):
        summary = group.summary_of(robots) | formation.summary_of(index)
        summary["duration_s"] = round(result.simulated_time_s, 6)
        results.append(ScenarioResult(summary, objective_value(summary, weights)))
    return results
