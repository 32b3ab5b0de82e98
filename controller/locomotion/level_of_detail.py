"""Locomotion for a plant that runs some robots as reduced stand-ins.

The articulated robots get their joint commands from the ordinary locomotion controller;
the stand-ins have no joints to command and get the desired velocity itself
(:class:`~herdsman.controller.hal.capabilities.LevelOfDetail`). A robot that has just
switched to its articulated model starts its controller memory afresh (a hopper's gait,
a bicycle's integrals), as the plant has re-initialised its balance state.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.capabilities import LevelOfDetail
from herdsman.controller.hal.types import BoolArray, CommandMode, JointCommands, PlantState
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.navigation.desired import DesiredVelocity

__all__ = ["LevelOfDetailLocomotion"]


class LevelOfDetailLocomotion:
    """Joint commands for the articulated robots, desired velocities for the stand-ins.

    Args:
        locomotion: The team's locomotion controller, over the plant's whole spec.
        plant: The plant, with the level-of-detail capability.
    """

    def __init__(self, locomotion: LocomotionController, plant: LevelOfDetail) -> None:
        self._locomotion = locomotion
        self._plant = plant
        self._joint_robot = locomotion.spec.joint_robot_index
        self._was_articulated: BoolArray = np.zeros(locomotion.spec.n_robots, dtype=np.bool_)

    @property
    def locomotion(self) -> LocomotionController:
        """The controller that drives the articulated robots."""
        return self._locomotion

    def commands(self, state: PlantState, desired: DesiredVelocity) -> JointCommands:
        """Joint commands for the whole group (DISABLED for the stand-ins' joints).

        The stand-ins' desired velocities go to the plant, which applies them with these
        commands' ``write``.
        """
        articulated = self._plant.articulated_mask
        entered = np.flatnonzero(articulated & ~self._was_articulated)
        if entered.size:
            self._locomotion.reset_robots(entered)
        self._was_articulated = articulated
        commands = self._locomotion.commands(state, desired)
        standing = ~articulated[self._joint_robot]
        commands.mode[standing] = CommandMode.DISABLED
        commands.value[standing] = 0.0
        self._plant.drive_stand_ins(desired.heading_rad, desired.speed_m_s)
        return commands
