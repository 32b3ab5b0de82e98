"""Each robot type's own gains: from ``[types.<name>.gains]`` to per-robot controller gains.

A type's table (:class:`~herdsman.config.TypeGainsConfig`) replaces the team's navigation
gains for its robots and the model's locomotion defaults (``BicycleGains``,
``HopperGains``); a key left out keeps the team's value. ``herdsman tune`` writes such
tables to a *gains file*: a TOML file with ``[types.<name>.gains]`` tables only, which
``herdsman run TEAM --gains FILE`` lays over the team file (:func:`apply_gains_file`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np

from herdsman.config import TeamConfig, TypeGainsConfig
from herdsman.config.gains_file import apply_gains_file
from herdsman.controller.hal.types import FloatArray, PlantSpec
from herdsman.controller.locomotion.bicycle import BicycleGains
from herdsman.controller.locomotion.hopper import HopperGains
from herdsman.controller.navigation.herding import HerdingGains, HerdingParameters
from herdsman.controller.robot_models import BICYCLE, HOPPER

__all__ = [
    "LOCOMOTION_GAINS",
    "apply_gains_file",
    "bicycle_gains",
    "heading_gains_per_s",
    "herding_gains",
    "hopper_gains",
    "locomotion_gain_problems",
    "lookahead_per_robot_s",
    "robot_gains",
]

LOCOMOTION_GAINS: Final[Mapping[str, type[Any]]] = {BICYCLE: BicycleGains, HOPPER: HopperGains}
"""The locomotion gains a model's ``[types.<name>.gains.locomotion]`` table may set."""

_HERDING_KEYS: Final = {
    "kp_per_s": "kp_per_s",
    "kd": "kd",
    "herding_weight": "weight",
    "velocity_matching_weight": "velocity_matching_weight",
    "speed_gain_per_s": "speed_gain_per_s",
}


def robot_gains(config: TeamConfig, spec: PlantSpec) -> tuple[TypeGainsConfig, ...]:
    """Each robot's gains table: its type's ``[types.<name>.gains]``."""
    return tuple(config.types[robot.robot_type].gains for robot in spec.robots)


def lookahead_per_robot_s(
    config: TeamConfig, gains: Sequence[TypeGainsConfig]
) -> FloatArray | None:
    """(N,) each robot's look-ahead time (``gains``: each robot's), or None: none has its own."""
    if all(item.lookahead_s is None for item in gains):
        return None
    default = config.navigation.lookahead_s
    return np.array([default if g.lookahead_s is None else g.lookahead_s for g in gains])


def herding_gains(
    gains: Sequence[TypeGainsConfig], parameters: HerdingParameters
) -> HerdingGains | None:
    """Each robot's herding gains (``gains``: each robot's table), or None: none has its own."""
    if all(getattr(item, key) is None for item in gains for key in _HERDING_KEYS):
        return None
    per_robot = []
    for item in gains:
        own = {
            field: getattr(item, key)
            for key, field in _HERDING_KEYS.items()
            if getattr(item, key) is not None
        }
        per_robot.append(dataclasses.replace(parameters, **own))
    return HerdingGains.per_robot(per_robot)


def heading_gains_per_s(config: TeamConfig, gains: Sequence[TypeGainsConfig]) -> float | FloatArray:
    """The differential drives' heading gain: the team's, or (N,) when a type has its own."""
    default = config.navigation.heading_gain_per_s
    if all(item.heading_gain_per_s is None for item in gains):
        return default
    return np.array(
        [default if g.heading_gain_per_s is None else g.heading_gain_per_s for g in gains]
    )


def _model_gains(gains: Sequence[TypeGainsConfig], spec: PlantSpec, model: str) -> list[Any] | None:
    kind = LOCOMOTION_GAINS[model]
    if not any(
        item.locomotion
        for item, robot in zip(gains, spec.robots, strict=True)
        if robot.model == model
    ):
        return None
    default = kind()
    return [
        dataclasses.replace(default, **item.locomotion) if robot.model == model else default
        for item, robot in zip(gains, spec.robots, strict=True)
    ]


def bicycle_gains(
    gains: Sequence[TypeGainsConfig], spec: PlantSpec
) -> Sequence[BicycleGains] | None:
    """(N,) each robot's bicycle gains (defaults for other models), or None: all defaults."""
    return _model_gains(gains, spec, BICYCLE)


def hopper_gains(gains: Sequence[TypeGainsConfig], spec: PlantSpec) -> Sequence[HopperGains] | None:
    """(N,) each robot's hopper gains (defaults for other models), or None: all defaults."""
    return _model_gains(gains, spec, HOPPER)


def locomotion_gain_problems(config: TeamConfig) -> list[tuple[str, str]]:
    """``(key, message)`` for each locomotion gain a type's model does not have or refuses.

    Keys are dotted team-file keys (``types.<name>.gains.locomotion.<gain>``).
    """
    problems: list[tuple[str, str]] = []
    for name, robot_type in config.types.items():
        wanted = robot_type.gains.locomotion
        if not wanted:
            continue
        where = f"types.{name}.gains.locomotion"
        kind = LOCOMOTION_GAINS.get(robot_type.model)
        if kind is None:
            problems.append((where, f"a {robot_type.model!r} robot has no locomotion gains to set"))
            continue
        known = [item.name for item in dataclasses.fields(kind)]
        unknown = [gain for gain in wanted if gain not in known]
        for gain in unknown:
            problems.append(
                (
                    f"{where}.{gain}",
                    f"a {robot_type.model} has no such gain; known: {', '.join(known)}",
                )
            )
        if unknown:
            continue
        try:
            dataclasses.replace(kind(), **wanted)
        except (TypeError, ValueError) as err:
            problems.append((where, str(err)))
    return problems
