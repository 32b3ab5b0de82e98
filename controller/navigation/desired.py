"""What navigation hands to locomotion: one desired velocity (heading + speed) per robot."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import FloatArray

MIN_VECTOR_NORM: Final = 1e-9
"""Vectors shorter than this (in their unit) have no direction: they keep a fallback heading."""


@dataclass(frozen=True)
class DesiredVelocity:
    """Desired velocity of every robot, as heading and speed.

    Arrays are converted to float64 and must both have shape (N,).

    Attributes:
        heading_rad: (N,) desired direction of travel, counter-clockwise from the world x
            axis.
        speed_m_s: (N,) desired speed along that heading (never negative from navigation).

    Raises:
        ValueError: the arrays are not both one-dimensional of the same length.
    """

    heading_rad: FloatArray
    speed_m_s: FloatArray

    def __post_init__(self) -> None:
        heading = np.asarray(self.heading_rad, dtype=np.float64)
        speed = np.asarray(self.speed_m_s, dtype=np.float64)
        if heading.ndim != 1 or heading.shape != speed.shape:
            raise ValueError(
                f"heading_rad and speed_m_s must both have shape (N,), got {heading.shape} "
                f"and {speed.shape}"
            )
        object.__setattr__(self, "heading_rad", heading)
        object.__setattr__(self, "speed_m_s", speed)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return int(self.speed_m_s.shape[0])

    @classmethod
    def stopped(cls, heading_rad: npt.ArrayLike) -> DesiredVelocity:
        """Speed 0 for every robot, keeping the given headings.

        Args:
            heading_rad: (N,) headings in rad.
        """
        heading = np.asarray(heading_rad, dtype=np.float64)
        return cls(heading.copy(), np.zeros_like(heading))

    def as_vector_xy(self) -> FloatArray:
        """(N, 2) desired velocity vectors in the world frame, in m/s."""
        vector: FloatArray = self.speed_m_s[:, None] * np.column_stack(
            [np.cos(self.heading_rad), np.sin(self.heading_rad)]
        )
        return vector

    @classmethod
    def from_vector_xy(
        cls, vector_xy_m_s: npt.ArrayLike, *, fallback_heading_rad: npt.ArrayLike
    ) -> DesiredVelocity:
        """Heading and speed of velocity vectors; never NaN.

        A vector shorter than :data:`MIN_VECTOR_NORM`, not finite, or so long that its
        length overflows, has no usable direction:
        that robot gets speed 0 and keeps its fallback heading (0 where the fallback is not
        finite either).

        Args:
            vector_xy_m_s: (N, 2) velocity vectors in the world frame, in m/s.
            fallback_heading_rad: (N,) or scalar heading in rad, used where a vector has no
                direction.

        Returns:
            The desired velocity; headings in [−π, π].

        Raises:
            ValueError: vectors not of shape (N, 2).
        """
        vector = np.asarray(vector_xy_m_s, dtype=np.float64)
        if vector.ndim != 2 or vector.shape[1] != 2:
            raise ValueError(f"vector_xy_m_s must have shape (N, 2), got {vector.shape}")
        fallback = np.broadcast_to(
            np.asarray(fallback_heading_rad, dtype=np.float64), (vector.shape[0],)
        )
        fallback = np.where(np.isfinite(fallback), fallback, 0.0)
        x, y = vector[:, 0], vector[:, 1]
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.hypot(x, y)  # hypot, not sqrt(x² + y²): no overflow for large vectors
        usable = np.isfinite(norm) & (norm >= MIN_VECTOR_NORM)
        heading = np.where(
            usable, np.arctan2(np.where(usable, y, 0.0), np.where(usable, x, 1.0)), fallback
        )
        return cls(heading, np.where(usable, norm, 0.0))
