"""The interface between the articulated plant and the characters it simulates.

The articulated plant (:mod:`herdsman.sim_backend.articulated`) builds ONE MuJoCo model for the
whole group. Each robot contributes a :class:`CharacterFragment`: MJCF snippets that the
plant splices into the sections of one ``<mujoco>`` document. A *character* is the class
that writes fragments for the robots of one kinematic model (``robot.model``); the plant
finds it by name in :data:`CHARACTERS` and imports it only when a robot of that model is
in the team.

Conventions every character follows
-----------------------------------

* **Names.** Every name a fragment defines (bodies, joints, geoms, sites, actuators,
  sensors, tendons) starts with the ``prefix`` the plant passes (``"r12/"``, say), so
  robots never clash. The fragment's ``worldbody_xml`` is exactly one top-level
  ``<body name=f"{prefix}root">`` with a ``<freejoint/>``; the plant reports that body's
  pose and velocity as the robot's (for a bicycle, the rear frame).
* **Joints.** For every name in ``joint_names`` the MuJoCo joint ``f"{prefix}{name}"``
  exists (a hinge for a revolute spec joint, a slide for a prismatic one) and its position
  is the spec joint's position in SI units (use ``ref`` so that, e.g., the hopper's leg
  slide reads the leg length).
* **Actuators.** Every spec joint that accepts EFFORT has exactly one actuator
  ``f"{prefix}{name}"`` whose ``ctrl`` is the joint effort in N·m or N (a ``<motor>``
  with gear 1, or a ``<general>`` with a first-order lag). A spec joint that also accepts
  VELOCITY (the wheels of a differential drive) has a second actuator
  ``f"{prefix}{name}{VELOCITY_ACTUATOR_SUFFIX}"``: a velocity servo whose ``ctrl`` is the
  goal velocity (see :mod:`herdsman.sim_backend.characters.diff_drive`).
* **Where it stands.** ``position_world_m`` is the ground point the robot starts on (x, y
  and the ground height z: 0 on the plane, the height under the robot's footprint on a
  course with elevation). The character places its
  root body so that the robot stands (or, for a hopper, is about to land) on that point,
  facing ``yaw_rad``, not interpenetrating the ground.
* **Defaults.** ``<default class=…>`` blocks are emitted once per distinct text: class names
  must start with the character's model name (``"hopper_leg"``) so different characters
  never clash, and identical blocks from several robots are de-duplicated.
* **Collisions.** Geoms that touch the ground or other robots use
  ``contype``/``conaffinity`` bits from :data:`COLLISION_GROUND`, :data:`COLLISION_ROBOT`;
  geoms that only carry mass use 0/0 so the collision pass skips them.
* **Randomness.** A character draws only from the ``rng`` it is given (per-robot
  perturbations), so a model is a function of the spec and the seed.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final, Protocol

import numpy as np

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import FloatArray, RobotSpec

__all__ = [
    "CHARACTERS",
    "COLLISION_GROUND",
    "COLLISION_ROBOT",
    "VELOCITY_ACTUATOR_SUFFIX",
    "Character",
    "CharacterFragment",
    "load_character",
]

VELOCITY_ACTUATOR_SUFFIX: Final = "__velocity"
"""Suffix of a joint's velocity-servo actuator (joints that accept VELOCITY goals)."""

COLLISION_GROUND: Final = 1
"""contype/conaffinity bit of the ground plane and of the geoms that touch it (feet, wheels)."""
COLLISION_ROBOT: Final = 2
"""contype/conaffinity bit of geoms that collide with other robots (bodies, frames)."""


@dataclass(frozen=True, kw_only=True)
class CharacterFragment:
    """One robot's part of the group's MJCF document.

    Attributes:
        worldbody_xml: One top-level ``<body name=f"{prefix}root">`` with a ``<freejoint/>``.
        actuator_xml: One actuator per spec joint that accepts EFFORT, named
            ``f"{prefix}{joint}"`` (plus velocity servos, see the module docstring).
        sensor_xml: Sensors, if any.
        equality_xml: Equality constraints (closed kinematic loops, e.g. legs on pedals).
        contact_xml: Contact pairs or exclusions, e.g. ``<exclude body1=… body2=…/>``.
        tendon_xml: Tendons, if any.
        default_xml: ``<default class=…>`` blocks, class names prefixed by the model name;
            identical blocks of several robots are emitted once.
        initial_qvel: Initial velocity of joints by full (prefixed) MuJoCo joint name, e.g.
            the wheels of a bicycle that starts at speed (rad/s or m/s). A free joint's
            six velocities may be given as ``f"{prefix}root:{k}"``, k = 0…5 (linear world
            velocity, then angular velocity in the body frame).
    """

    worldbody_xml: str
    actuator_xml: str = ""
    sensor_xml: str = ""
    equality_xml: str = ""
    contact_xml: str = ""
    tendon_xml: str = ""
    default_xml: str = ""
    initial_qvel: Mapping[str, float] = field(default_factory=dict)


class Character(Protocol):
    """Writes the MJCF fragments of the robots of one kinematic model.

    Attributes:
        model: The kinematic model it simulates (``"hopper"``, ``"bicycle"``,
            ``"diff_drive"``).
        joint_names: The spec's joints of this model, in spec order; MuJoCo joint
            ``f"{prefix}{name}"`` exists for each.
    """

    model: str
    joint_names: tuple[str, ...]

    def fragment(
        self,
        robot: RobotSpec,
        *,
        prefix: str,
        position_world_m: FloatArray,
        yaw_rad: float,
        rng: np.random.Generator,
        velocity_world_m_s: FloatArray | None = None,
    ) -> CharacterFragment:
        """The MJCF fragment of one robot.

        Args:
            robot: The robot (its geometry and limits).
            prefix: Prefix of every name the fragment defines.
            position_world_m: (3,) ground point it starts on (m).
            yaw_rad: Initial heading (rad).
            rng: Generator for per-robot perturbations.
            velocity_world_m_s: (2,) horizontal world velocity it starts with, upright and
                going straight (m/s); None: the character's own start (at rest, or a
                bicycle rolling at its start speed). A robot that only moves along its
                heading starts with the component along it.

        Returns:
            The robot's fragment.
        """
        ...


CHARACTERS: dict[str, str] = {
    "hopper": "herdsman.sim_backend.characters.hopper:Hopper",
    "bicycle": "herdsman.sim_backend.characters.bicycle:Bicycle",
    "diff_drive": "herdsman.sim_backend.characters.diff_drive:DiffDrive",
}
"""Kinematic model → ``"module:Class"`` of its character, imported when first needed."""


def load_character(model: str) -> Character:
    """A new character for ``model``, imported from :data:`CHARACTERS`.

    Raises:
        SpecError: no character simulates ``model``, or its module cannot be imported.
    """
    try:
        target = CHARACTERS[model]
    except KeyError:
        known = ", ".join(sorted(CHARACTERS))
        raise SpecError(
            f"the mujoco plant has no character for model {model!r}; known: {known}"
        ) from None
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise SpecError(
            f"the character of model {model!r} ({target}) cannot be imported: {err}"
        ) from err
    try:
        factory = getattr(module, class_name)
    except AttributeError:
        raise SpecError(f"{module_name} has no character class {class_name!r}") from None
    character: Character = factory()
    return character
