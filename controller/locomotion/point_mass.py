"""Point mass: desired velocity → world-frame drive velocity commands.

A point mass's two joints ``drive_x`` and ``drive_y`` are the world-frame components of its
drive (see :mod:`herdsman.controller.robot_models`), so the desired velocity vector is the command,
with its magnitude clipped to the robot's speed limit (its direction kept). A robot whose
desired heading or speed is not finite gets zero drive velocities.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import (
    CommandMode,
    FloatArray,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
    compact_index,
)
from herdsman.controller.locomotion._indexing import model_joints
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import DRIVE_X, DRIVE_Y, POINT_MASS


class PointMassLocomotion:
    """Drive velocity commands for the point-mass robots of a spec.

    Args:
        spec: The plant's spec; its ``point_mass`` robots are driven.

    Raises:
        SpecError: a point-mass robot without both drive joints.
    """

    def __init__(self, spec: PlantSpec) -> None:
        robots = spec.robots_with_model(POINT_MASS)
        self._robots = robots
        joints = [model_joints(spec, robots, name, POINT_MASS) for name in (DRIVE_X, DRIVE_Y)]
        self._drive_x = compact_index(joints[0])
        self._drive_y = compact_index(joints[1])
        self._robot_slice = compact_index(robots)
        self._max_speed_m_s = spec.max_speed_m_s[robots]

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots this controller drives."""
        return self._robots

    def drive_velocities(
        self, heading_rad: FloatArray, speed_m_s: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """World-frame drive velocities of this controller's robots.

        Args:
            heading_rad: (R,) desired heading of each of the R robots, in rad.
            speed_m_s: (R,) desired speed, in m/s.

        Returns:
            ``(vx, vy)``, each (R,) in m/s, finite, with ``hypot(vx, vy) ≤ max_speed``.
        """
        finite = np.isfinite(heading_rad) & np.isfinite(speed_m_s)
        if not finite.all():
            heading_rad = np.where(finite, heading_rad, 0.0)
            speed_m_s = np.where(finite, speed_m_s, 0.0)
        # Navigation never asks for a negative speed; if one comes, it is no speed at all.
        speed = np.clip(speed_m_s, 0.0, self._max_speed_m_s)
        return speed * np.cos(heading_rad), speed * np.sin(heading_rad)

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write VELOCITY commands for this controller's drives into ``commands``.

        The drives are in the world frame, so the robots' attitude is not needed.

        Args:
            state: State of the whole group.
            desired: Desired velocity of every robot of the spec.
            commands: Commands of the whole plant, (J,), modified in place.
        """
        del state
        robots = self._robot_slice
        vx, vy = self.drive_velocities(desired.heading_rad[robots], desired.speed_m_s[robots])
        commands.mode[self._drive_x] = CommandMode.VELOCITY
        commands.mode[self._drive_y] = CommandMode.VELOCITY
        commands.value[self._drive_x] = vx
        commands.value[self._drive_y] = vy
