"""Characters of the articulated plant: MJCF fragments per kinematic model.

:mod:`herdsman.sim_backend.characters.base` defines the interface (:class:`CharacterFragment`,
:class:`Character`, the registry :data:`CHARACTERS`); each other module is one character:

* :mod:`~herdsman.sim_backend.characters.diff_drive` — a wheeled base (two driven hinge wheels and a
  frictionless caster), so the Plant contract suite runs on MuJoCo;
* :mod:`~herdsman.sim_backend.characters.hopper` — Raibert's 3D one-legged hopper;
* :mod:`~herdsman.sim_backend.characters.bicycle` — a bicycle with its rider.
"""

from herdsman.sim_backend.characters.base import (
    CHARACTERS,
    COLLISION_GROUND,
    COLLISION_ROBOT,
    VELOCITY_ACTUATOR_SUFFIX,
    Character,
    CharacterFragment,
    load_character,
)

__all__ = [
    "CHARACTERS",
    "COLLISION_GROUND",
    "COLLISION_ROBOT",
    "VELOCITY_ACTUATOR_SUFFIX",
    "Character",
    "CharacterFragment",
    "load_character",
]
