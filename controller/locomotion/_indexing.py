"""Index helpers of the locomotion controllers: the joints and the gains of a model's robots."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar, cast

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import FloatArray, IntArray, PlantSpec

_Gains = TypeVar("_Gains")


def model_joints(spec: PlantSpec, robots: IntArray, joint_name: str, model: str) -> IntArray:
    """Flat index of joint ``joint_name`` of each of ``robots`` (all of model ``model``).

    Raises:
        SpecError: a robot lacks the joint.
    """
    joints = spec.joint_indices(joint_name)[robots]
    missing = robots[joints < 0]
    if missing.size:
        name = spec.robots[int(missing[0])].name
        raise SpecError(f"robot {name!r} is a {model} robot without a {joint_name!r} joint")
    return joints


def robot_gains(
    spec: PlantSpec,
    robots: IntArray,
    gains: _Gains | Sequence[_Gains] | None,
    default: _Gains,
    parameter: str,
) -> tuple[_Gains, ...]:
    """The gains of each of ``robots``: one set for all, or each robot's entry of a sequence.

    Args:
        spec: The plant's spec.
        robots: (R,) indices of the robots of one model.
        gains: None (``default`` for every robot), one set of gains for every robot, or a
            sequence with one set per robot of the spec (N; the entries of robots not in
            ``robots`` are not read).
        default: The gains used when ``gains`` is None; its type is the type of gains.
        parameter: The parameter's name, for error messages.

    Returns:
        (R,) gains, in the order of ``robots``.

    Raises:
        ValueError: a sequence that has not one entry per robot of the spec.
        TypeError: an entry of one of ``robots`` that is not gains of ``default``'s type.
    """
    gains_type = type(default)
    if gains is None:
        return (default,) * robots.size
    if isinstance(gains, gains_type):
        return (gains,) * robots.size
    entries = tuple(cast("Sequence[_Gains]", gains))
    if len(entries) != spec.n_robots:
        raise ValueError(
            f"{parameter} needs one {gains_type.__name__} per robot of the spec "
            f"({spec.n_robots}), got {len(entries)}"
        )
    chosen = tuple(entries[int(robot)] for robot in robots)
    for robot, entry in zip(robots, chosen, strict=True):
        if not isinstance(entry, gains_type):
            name = spec.robots[int(robot)].name
            raise TypeError(
                f"{parameter}[{int(robot)}] (robot {name!r}) must be a {gains_type.__name__}, "
                f"got {type(entry).__name__}"
            )
    return chosen


def gain_table(gains: Sequence[object], fields: Sequence[str]) -> FloatArray:
    """(R, G) contiguous float64 table: row r holds the ``fields`` of ``gains[r]``, in order.

    The compiled passes read row r of it in their loop over the robots.
    """
    table = np.array(
        [[float(getattr(entry, field)) for field in fields] for entry in gains], dtype=np.float64
    ).reshape(len(gains), len(fields))
    contiguous: FloatArray = np.ascontiguousarray(table)
    return contiguous
