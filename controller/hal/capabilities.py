"""Optional capabilities of a plant beside the :class:`~herdsman.controller.hal.plant.Plant` seam.

A capability is a small runtime-checkable protocol. The composition root checks once, when
it builds a team, whether a plant has one (``isinstance(plant, FaultInjection)``), and the
composite plant forwards each to the parts that have it; nothing reaches a capability by
``getattr``.

* :class:`FaultInjection` — fault one robot on purpose (scheduled faults, an operator
  isolating a robot) and re-arm it.
* :class:`ExternalPoses` — robots whose pose comes from outside the plant (motion capture,
  a localiser) instead of odometry.
* :class:`HealthWarnings` — warnings the devices reported while they went on working (a
  CANopen drive's EMCY it did not stop for): health events, never latched faults.
* :class:`LevelOfDetail` — a simulated plant some of whose robots run a reduced-order
  stand-in of their articulated model, driven by desired velocities instead of joint
  commands.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from herdsman.controller.hal.health import HealthEvent
from herdsman.controller.hal.types import BoolArray, FloatArray

__all__ = ["ExternalPoses", "FaultInjection", "HealthWarnings", "LevelOfDetail"]


@runtime_checkable
class FaultInjection(Protocol):
    """A plant that can fault a robot on purpose and re-arm it."""

    def inject_fault(self, robot_index: int, reason: str) -> None:
        """Fault robot ``robot_index`` now with ``reason``; its actuators are stopped.

        Raises:
            LifecycleError: the plant is not configured.
            SpecError: no such robot, or an empty reason.
        """
        ...

    def clear_fault(self, robot_index: int) -> None:
        """Re-arm a faulted robot from its measured state (nothing if it is not faulted).

        Raises:
            LifecycleError: the plant is not configured.
            SpecError: no such robot.
        """
        ...


@runtime_checkable
class ExternalPoses(Protocol):
    """A plant some of whose robots take their pose from outside (``pose_source``)."""

    def feed_pose(self, robot_name: str, *, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Set the current pose of robot ``robot_name`` (world frame, metres and radians).

        Raises:
            SpecError: unknown robot, a robot whose pose is not external, or a non-finite
                value.
        """
        ...


@runtime_checkable
class HealthWarnings(Protocol):
    """A plant whose devices report warnings besides faults."""

    def drain_warnings(self) -> list[HealthEvent]:
        """The warnings since the last call, oldest first (``HealthEvent.warning`` set).

        The robot index is the plant's; a robot's health code is not changed by a warning.
        """
        ...


@runtime_checkable
class LevelOfDetail(Protocol):
    """A plant that simulates some robots in full and the others as reduced stand-ins.

    A stand-in has no joints to command: it follows a desired velocity with its model's
    lag and limits. The locomotion that drives such a plant writes joint commands for the
    articulated robots and hands every robot's desired velocity to :meth:`drive_stand_ins`
    (:class:`~herdsman.controller.locomotion.level_of_detail.LevelOfDetailLocomotion`).
    """

    @property
    def articulated_mask(self) -> BoolArray:
        """(N,) True where the robot runs its articulated model now; a copy."""
        ...

    def drive_stand_ins(self, heading_rad: FloatArray, speed_m_s: FloatArray) -> None:
        """Desired velocities (heading, speed; (N,) each) for the stand-ins.

        They take effect with the next ``write`` (refused, as it is, unless ACTIVE), so a
        stopped plant's stand-ins stay stopped. Entries of articulated robots are not
        read; a non-finite entry stops its stand-in.
        """
        ...

    def set_point_of_interest(self, x_m: float, y_m: float) -> None:
        """Where the robots run articulated from now on: the nearest to (x, y) (m).

        Raises:
            SpecError: a coordinate that is not finite.
        """
        ...
