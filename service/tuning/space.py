"""What ``herdsman tune`` changes, per robot type, and within which bounds.

A tuned parameter is named ``<type>.<key>``: ``key`` is a key of the type's
``[types.<type>.gains]`` table (:class:`~herdsman.config.TypeGainsConfig`), or
``locomotion.<gain>`` for a gain of the model's locomotion controller. Every type is tuned
on its own parameters (the paper's finding: gains tuned for one character type do not carry
to another), in one run, so that types that herd together are tuned together.

================================  ==========================  =============================
key                               default bounds              for
================================  ==========================  =============================
``lookahead_s``                   0.5 … 6 s                   every model
``kp_per_s``                      0.05 … 3 1/s                herding teams
``kd``                            0 … 2                       herding teams
``herding_weight``                0.1 … 3                     herding teams
``velocity_matching_weight``      0 … 2                       herding teams
``speed_gain_per_s``              0 … 2 1/s                   herding teams
``heading_gain_per_s``            0.5 … 8 1/s                 diff_drive
``locomotion.speed_gain_n_m_s``   ⅓ … 3 × the default         bicycle (crank speed loop)
``locomotion.speed_integral…``    0 … 3 × the default         bicycle
``locomotion.heading_gain_per_s`` ⅓ … 3 × the default         bicycle (steer-to-yaw)
``locomotion.speed_gain_s``       ⅓ … 3 × the default         hopper (foot placement)
``locomotion.speed_integral…``    0 … 3 × the default         hopper
================================  ==========================  =============================

``[tuning] keys`` limits the keys tuned (``["kp_per_s", "locomotion.speed_gain_n_m_s"]``),
``[tuning] bounds`` in the team file replaces a default (``"bicycle_alien.kp_per_s" = [0.1,
1.0]``) and ``[tuning] types`` says which types are tuned (default: every type a robot
uses). Chains start from the team's current gains, clipped into the bounds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from herdsman.config import TeamConfig, TypeGainsConfig
from herdsman.controller.hal.types import FloatArray
from herdsman.controller.robot_models import BICYCLE, DIFF_DRIVE, HOPPER
from herdsman.controller.tuning.annealing import TunedParameter
from herdsman.service.gains import LOCOMOTION_GAINS
from herdsman.service.tuning.evaluation import TuningError

__all__ = ["GainSpace", "gain_space"]

_NAVIGATION_BOUNDS: Final[Mapping[str, tuple[float, float]]] = {"lookahead_s": (0.5, 6.0)}
_HERDING_BOUNDS: Final[Mapping[str, tuple[float, float]]] = {
    "kp_per_s": (0.05, 3.0),
    "kd": (0.0, 2.0),
    "herding_weight": (0.1, 3.0),
    "velocity_matching_weight": (0.0, 2.0),
    "speed_gain_per_s": (0.0, 2.0),
}
_MODEL_BOUNDS: Final[Mapping[str, Mapping[str, tuple[float, float]]]] = {
    DIFF_DRIVE: {"heading_gain_per_s": (0.5, 8.0)},
}
# Locomotion gains: (lowest, highest) as multiples of the model's default.
_LOCOMOTION_FACTORS: Final[Mapping[str, Mapping[str, tuple[float, float]]]] = {
    BICYCLE: {
        "speed_gain_n_m_s": (1.0 / 3.0, 3.0),
        "speed_integral_gain_n_m": (0.0, 3.0),
        "heading_gain_per_s": (1.0 / 3.0, 3.0),
    },
    HOPPER: {
        "speed_gain_s": (1.0 / 3.0, 3.0),
        "speed_integral_gain_1_s": (0.0, 3.0),
    },
}
_TEAM_HERDING: Final = {
    "kp_per_s": "kp_per_s",
    "kd": "kd",
    "herding_weight": "weight",
    "velocity_matching_weight": "velocity_matching_weight",
    "speed_gain_per_s": "speed_gain_per_s",
}


@dataclass(frozen=True)
class GainSpace:
    """The tuned parameters of a team and how a point of them becomes gains tables.

    Attributes:
        parameters: The tuned parameters, each ``<type>.<key>`` (module docstring).
        base: Each tuned type's gains table before tuning, by type name.
    """

    parameters: tuple[TunedParameter, ...]
    base: Mapping[str, TypeGainsConfig]

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters' names, in order."""
        return tuple(p.name for p in self.parameters)

    @property
    def start(self) -> FloatArray:
        """(P,) the team's current gains, clipped into the bounds."""
        return np.array([p.initial for p in self.parameters])

    def gains_of(self, point: Sequence[float] | FloatArray) -> dict[str, TypeGainsConfig]:
        """Each tuned type's gains table with the values of ``point`` (P values) in it."""
        values: dict[str, dict[str, Any]] = {
            name: gains.model_dump(exclude_unset=True) for name, gains in self.base.items()
        }
        for parameter, value in zip(self.parameters, point, strict=True):
            type_name, key = parameter.name.split(".", 1)
            table = values[type_name]
            if key.startswith("locomotion."):
                gain = key.removeprefix("locomotion.")
                table["locomotion"] = dict(table.get("locomotion", {})) | {gain: float(value)}
            else:
                table[key] = float(value)
        return {name: TypeGainsConfig.model_validate(table) for name, table in values.items()}


def _current(config: TeamConfig, type_name: str, key: str) -> float:
    robot_type = config.types[type_name]
    gains = robot_type.gains
    if key.startswith("locomotion."):
        gain = key.removeprefix("locomotion.")
        if gain in gains.locomotion:
            return float(gains.locomotion[gain])
        return float(getattr(LOCOMOTION_GAINS[robot_type.model](), gain))
    own = getattr(gains, key)
    if own is not None:
        return float(own)
    if key in _TEAM_HERDING:
        return float(getattr(config.navigation.herding, _TEAM_HERDING[key]))
    return float(getattr(config.navigation, key))


def _default_bounds(config: TeamConfig, type_name: str) -> dict[str, tuple[float, float]]:
    model = config.types[type_name].model
    bounds = dict(_NAVIGATION_BOUNDS)
    if config.navigation.herding.enabled:
        bounds |= _HERDING_BOUNDS
    bounds |= _MODEL_BOUNDS.get(model, {})
    kind = LOCOMOTION_GAINS.get(model)
    for gain, (low, high) in _LOCOMOTION_FACTORS.get(model, {}).items():
        assert kind is not None
        default = float(getattr(kind(), gain))
        bounds[f"locomotion.{gain}"] = (low * default, high * default)
    return bounds


def gain_space(
    config: TeamConfig,
    *,
    types: Sequence[str] | None = None,
    keys: Sequence[str] | None = None,
    bounds: Mapping[str, Sequence[float]] | None = None,
    scale: float = 0.25,
) -> GainSpace:
    """The parameters to tune for ``config``'s robot types.

    Args:
        config: The team file.
        types: Types to tune (default: every type a robot of the team uses).
        keys: Keys to tune (default: every key of the module docstring's table that
            applies to the type's model).
        bounds: ``<type>.<key>`` → (low, high), replacing the default bounds.
        scale: Each parameter's proposal scale, as a fraction of its range.

    Raises:
        TuningError: a type the team's robots do not use, or bounds for a parameter that
            is not tuned or that are not ``low < high``.
    """
    used = list(dict.fromkeys(robot.type_name for robot in config.resolved_robots()))
    chosen = list(types) if types else used
    unknown = [name for name in chosen if name not in used]
    if unknown:
        raise TuningError(
            f"no robot of the team has type {unknown[0]!r}; its types are {', '.join(used)}"
        )
    wanted = dict(bounds or {})
    parameters: list[TunedParameter] = []
    known_keys = {key for name in chosen for key in _default_bounds(config, name)}
    missing = [key for key in keys or () if key not in known_keys]
    if missing:
        raise TuningError(
            f"no tuned key {missing[0]!r} for these types; keys: {', '.join(sorted(known_keys))}"
        )
    for type_name in chosen:
        for key, (low, high) in _default_bounds(config, type_name).items():
            if keys and key not in keys:
                continue
            name = f"{type_name}.{key}"
            low, high = (float(v) for v in wanted.pop(name, (low, high)))
            if not low < high:
                raise TuningError(f"bounds of {name} must be low < high, got [{low}, {high}]")
            if key.startswith("locomotion."):
                kind = LOCOMOTION_GAINS[config.types[type_name].model]
                for value in (low, high):
                    try:
                        dataclasses.replace(kind(), **{key.removeprefix("locomotion."): value})
                    except ValueError as err:
                        raise TuningError(f"bounds of {name}: {err}") from err
            start = min(max(_current(config, type_name, key), low), high)
            parameters.append(TunedParameter(name, low, high, scale=scale, start=start))
    if wanted:
        known = ", ".join(p.name for p in parameters)
        raise TuningError(f"bounds for {next(iter(wanted))!r}, which is not tuned; tuned: {known}")
    base = {name: config.types[name].gains for name in chosen}
    return GainSpace(tuple(parameters), base)
