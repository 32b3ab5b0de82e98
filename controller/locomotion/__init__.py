"""Locomotion: desired velocities → joint commands, per kinematic model, for the whole group.

:class:`LocomotionController` owns one controller per model present in the spec
(:class:`~herdsman.controller.locomotion.diff_drive.DiffDriveLocomotion`,
:class:`~herdsman.controller.locomotion.point_mass.PointMassLocomotion`,
:class:`~herdsman.controller.locomotion.hopper.HopperLocomotion`,
:class:`~herdsman.controller.locomotion.bicycle.BicycleLocomotion`); each writes the joints of its
own robots into one :class:`~herdsman.controller.hal.types.JointCommands` for the whole plant. The
articulated characters (hopper, bicycle) send EFFORT commands through the joint controller
(:mod:`herdsman.controller.joint`) and keep per-robot memory (gait phase, crank angle), so the loop
must call them every control tick, at the rate their physics needs (500 Hz–1 kHz).

* Gains may differ from robot to robot (a tuner comparing candidates side by side in one
  plant, riders of different builds in one group): each gain is given once for all robots
  or as one entry per robot of the spec, and is packed once, at construction, into the
  tables the compiled passes read.
* Joints of robots whose model no controller knows stay ``DISABLED``.
* Never NaN: a robot whose desired heading or speed (or, for a differential drive, yaw) is
  not finite gets zero velocity goals on its joints, still in VELOCITY mode, so it is
  actively held still rather than released (a hopper hops in place, facing its yaw).
  The HAL safety filter below clamps and
  screens again before anything reaches a plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import IntArray, JointCommands, PlantSpec, PlantState
from herdsman.controller.locomotion.bicycle import BicycleGains, BicycleLocomotion
from herdsman.controller.locomotion.diff_drive import DiffDriveLocomotion
from herdsman.controller.locomotion.hopper import HopperGains, HopperLocomotion
from herdsman.controller.locomotion.point_mass import PointMassLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import BICYCLE, DIFF_DRIVE, HOPPER, POINT_MASS

__all__ = [
    "BicycleGains",
    "BicycleLocomotion",
    "DiffDriveLocomotion",
    "HopperGains",
    "HopperLocomotion",
    "LocomotionController",
    "ModelLocomotion",
    "PointMassLocomotion",
]


class ModelLocomotion(Protocol):
    """Locomotion of the robots of one kinematic model."""

    @property
    def robot_indices(self) -> IntArray:
        """Indices of the robots it drives."""
        ...

    def write(self, state: PlantState, desired: DesiredVelocity, commands: JointCommands) -> None:
        """Write commands for its robots' joints into ``commands`` (arrays of all N robots)."""
        ...


def _check_per_robot_count(count: int, n_robots: int, parameter: str, gains_name: str) -> None:
    """ValueError naming ``parameter`` unless a per-robot sequence has ``n_robots`` entries."""
    if count != n_robots:
        raise ValueError(
            f"{parameter} needs one {gains_name} per robot of the spec ({n_robots}), got {count}"
        )


class LocomotionController:
    """Joint commands for every robot of a plant from their desired velocities.

    Args:
        spec: The plant's spec.
        heading_gain_per_s: Heading-loop gain of the differential-drive robots, rad/s of
            yaw rate per rad of heading error: one for all, or an (N,) array with one per
            robot of the spec (the entries of other models' robots are not read).
        bicycle_gains: Gains of the bicycles: None for the defaults, one set for all, or a
            sequence with one set per robot of the spec (N entries; those of robots that
            are not bicycles are not read).
        hopper_gains: Gains of the hoppers, in the same forms.

    Raises:
        ValueError: a gain that is not positive and finite (checked for the robots of the
            model it is for), or a per-robot array or sequence without N entries.
        TypeError: an entry of a per-robot sequence of gains is not gains of its model.
        SpecError: a robot lacks the joints its model needs, or has unusable geometry.
    """

    def __init__(
        self,
        spec: PlantSpec,
        *,
        heading_gain_per_s: float | npt.ArrayLike,
        bicycle_gains: BicycleGains | Sequence[BicycleGains] | None = None,
        hopper_gains: HopperGains | Sequence[HopperGains] | None = None,
    ) -> None:
        self._spec = spec
        n = spec.n_robots
        heading_shape = np.shape(heading_gain_per_s)
        if heading_shape not in ((), (n,)):
            raise ValueError(
                f"heading_gain_per_s needs one gain for all robots or one per robot of the "
                f"spec ({n}), got an array of shape {heading_shape}"
            )
        # Checked here, under this class's parameter names, whatever models are present.
        if isinstance(bicycle_gains, Sequence):
            _check_per_robot_count(len(bicycle_gains), n, "bicycle_gains", "BicycleGains")
        if isinstance(hopper_gains, Sequence):
            _check_per_robot_count(len(hopper_gains), n, "hopper_gains", "HopperGains")
        parts: list[ModelLocomotion] = []
        if spec.robots_with_model(DIFF_DRIVE).size:
            parts.append(DiffDriveLocomotion(spec, heading_gain_per_s=heading_gain_per_s))
        if spec.robots_with_model(POINT_MASS).size:
            parts.append(PointMassLocomotion(spec))
        if spec.robots_with_model(HOPPER).size:
            parts.append(HopperLocomotion(spec, gains=hopper_gains))
        if spec.robots_with_model(BICYCLE).size:
            parts.append(BicycleLocomotion(spec, gains=bicycle_gains))
        self._parts = tuple(parts)
        # Joints that some part writes on every call, whatever the inputs (the wheels of a
        # differential drive). When they are all of the plant's joints, fresh commands
        # need no zeroing first: every element is overwritten before they are returned.
        written = np.zeros(spec.n_joints, dtype=np.bool_)
        for part in self._parts:
            if isinstance(part, DiffDriveLocomotion):
                written[part.commanded_joint_indices] = True
        self._every_joint_written = bool(written.all())

    @property
    def spec(self) -> PlantSpec:
        """The plant's spec."""
        return self._spec

    @property
    def parts(self) -> tuple[ModelLocomotion, ...]:
        """The per-model controllers, one per model present in the spec."""
        return self._parts

    def reset_robots(self, robot_indices: IntArray) -> None:
        """Start the controller memory of some robots afresh.

        For robots the plant just put in a new state, such as a simulation that switched
        them to their articulated model: hoppers' gait memory and bicycles' integrals
        start as new ones'. Wheeled robots and point masses keep no memory.
        """
        for part in self._parts:
            if isinstance(part, (HopperLocomotion, BicycleLocomotion)):
                part.reset_robots(robot_indices)

    def commands(self, state: PlantState, desired: DesiredVelocity) -> JointCommands:
        """Joint commands for the whole group.

        Args:
            state: The group's state (each robot's yaw is read).
            desired: Desired velocity of every robot.

        Returns:
            Commands for all J joints: VELOCITY for wheeled robots and point masses,
            EFFORT for hoppers and bicycles, DISABLED for the rest; every value finite.

        Raises:
            SpecError: ``state`` or ``desired`` does not have the spec's N robots.
        """
        n = self._spec.n_robots
        if state.n_robots != n or desired.n_robots != n:
            raise SpecError(
                f"locomotion for {n} robots got a state of {state.n_robots} and desired "
                f"velocities of {desired.n_robots}"
            )
        if self._every_joint_written:
            # np.empty: the J zeros would all be overwritten.
            n_joints = self._spec.n_joints
            commands = JointCommands(np.empty(n_joints, dtype=np.int8), np.empty(n_joints))
        else:
            commands = JointCommands.disabled(self._spec)
        for part in self._parts:
            part.write(state, desired, commands)
        return commands
