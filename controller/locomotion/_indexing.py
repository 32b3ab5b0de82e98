"""Index helpers of the locomotion controllers: a model's joints, index arrays as slices."""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import IntArray, PlantSpec


def compact_index(indices: IntArray) -> slice | IntArray:
    """``indices`` as an equivalent slice if they are evenly spaced and increasing.

    A group of one model (every robot a differential drive, say) has its robots at
    ``0, 1, 2, …`` and its left wheels at ``0, 2, 4, …``: as slices, reading and writing them
    costs no copy. Any other pattern is returned unchanged.

    Args:
        indices: (K,) non-negative indices.

    Returns:
        A slice selecting the same elements in the same order, or ``indices`` itself.
    """
    if indices.size == 0:
        return slice(0, 0)
    start = int(indices[0])
    if indices.size == 1:
        return slice(start, start + 1)
    step = int(indices[1] - indices[0])
    if step <= 0 or not np.array_equal(np.diff(indices), np.full(indices.size - 1, step)):
        return indices
    return slice(start, start + step * (indices.size - 1) + 1, step)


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
