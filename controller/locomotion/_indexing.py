"""Index helpers of the locomotion controllers: the joints of a model's robots."""

from __future__ import annotations

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import IntArray, PlantSpec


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
