"""The interface of a navigation *term*: one behaviour's vote for every robot's direction.

The navigation controller combines terms (see :mod:`herdsman.controller.navigation.controller`):
path following is built in; herding, obstacle avoidance and neighbour-velocity matching
plug in as further terms. A term sees the group's state through a
:class:`NavigationContext` and returns a :class:`TermOutput`: a direction vector and a
weight per robot, and optionally a speed it would like.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from herdsman.controller.hal.types import BoolArray, FloatArray, PlantState
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.path_following import PathTarget


@dataclass(frozen=True)
class NavigationContext:
    """What every term sees at one navigation update.

    Arrays are sanitised: robots whose reading is not finite appear at their last
    known place on the path with zero velocity (and are inactive).

    Attributes:
        state: The plant state the update started from.
        position_xy_m: (N, 2) robot positions in the ground plane.
        velocity_xy_m_s: (N, 2) robot velocities in the ground plane.
        heading_rad: (N,) current heading of each robot (the reference of the turn clamp).
        active: (N,) robots being navigated; the others are told to stop.
        period_s: Time until the next navigation update.
        path: The course.
        path_target: The path-following term's result, including each robot's projection.
    """

    state: PlantState
    position_xy_m: FloatArray
    velocity_xy_m_s: FloatArray
    heading_rad: FloatArray
    active: BoolArray
    period_s: float
    path: CatmullRomPath
    path_target: PathTarget


@dataclass(frozen=True)
class TermOutput:
    """One term's vote.

    Attributes:
        direction_xy: (N, 2) direction each robot should go; any length (the combiner
            normalises it). A zero-length or non-finite vector is no vote.
        weight: (N,) weight of the vote relative to path following (weight 1); negative or
            non-finite weights count as 0.
        speed_m_s: (N,) speed this term would like, or None if it has no opinion.
        edge_gated: Whether the vote fades out as a robot nears an edge (so that the robot
            steers back before anything else). Obstacle avoidance opts out: an obstacle by
            an edge must still be avoided.
    """

    direction_xy: FloatArray
    weight: FloatArray
    speed_m_s: FloatArray | None = None
    edge_gated: bool = True


class NavigationTerm(Protocol):
    """A behaviour the navigation controller combines with path following."""

    def compute(self, context: NavigationContext) -> TermOutput:
        """This term's vote for every robot.

        Args:
            context: The group's state at this update.

        Returns:
            Arrays of length N (``context.position_xy_m.shape[0]``).
        """
        ...
