"""Wheel odometry of differential-drive robots, from absolute wheel encoder positions.

Dead reckoning integrates the change of each wheel's angle since the last good reading: with
absolute (multi-turn) encoders a missed reading loses nothing, the next good one carries the
whole change. Each step moves the robot along the exact arc for the two wheel travels
(constant curvature between readings), so a constant turn integrates without drift from the
discretisation.

Poses fed from outside (motion capture, a localiser) replace the dead-reckoned pose and
reset the encoder reference, so odometry continues from the fed pose.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import BoolArray, FloatArray

__all__ = ["DiffDriveOdometry"]

# Below this heading change per step the arc is a straight line to machine precision;
# sin(x)/x is evaluated by its series there to avoid 0/0.
_STRAIGHT_RAD = 1e-9


class DiffDriveOdometry:
    """Poses of M differential-drive robots from their wheel angles.

    Args:
        wheel_radius_m: Wheel radius of each robot, shape ``(M,)``.
        track_width_m: Distance between the wheels of each robot, shape ``(M,)``.
        x_m: Start x, shape ``(M,)``.
        y_m: Start y, shape ``(M,)``.
        yaw_rad: Start heading, shape ``(M,)``.
    """

    def __init__(
        self,
        *,
        wheel_radius_m: FloatArray,
        track_width_m: FloatArray,
        x_m: FloatArray,
        y_m: FloatArray,
        yaw_rad: FloatArray,
    ) -> None:
        self._radius_m = np.asarray(wheel_radius_m, dtype=np.float64).copy()
        self._track_m = np.asarray(track_width_m, dtype=np.float64).copy()
        self.x_m = np.asarray(x_m, dtype=np.float64).copy()
        self.y_m = np.asarray(y_m, dtype=np.float64).copy()
        self.yaw_rad = np.asarray(yaw_rad, dtype=np.float64).copy()
        m = self.x_m.shape[0]
        self._last_left_rad = np.full(m, np.nan)
        self._last_right_rad = np.full(m, np.nan)

    @property
    def n_robots(self) -> int:
        """Number of robots M."""
        return int(self.x_m.shape[0])

    def reference(self, left_rad: FloatArray, right_rad: FloatArray, robots: BoolArray) -> None:
        """Take the current wheel angles of ``robots`` as the reference, without moving them."""
        self._last_left_rad[robots] = left_rad[robots]
        self._last_right_rad[robots] = right_rad[robots]

    def update(self, left_rad: FloatArray, right_rad: FloatArray, fresh: BoolArray) -> None:
        """Integrate the wheel travel since each robot's last fresh reading.

        Args:
            left_rad: Left wheel angle of each robot (joint frame: positive drives forward).
            right_rad: Right wheel angle of each robot.
            fresh: Robots whose two readings are valid this cycle; the others keep their pose
                and their reference (their travel is counted at their next fresh reading).
        """
        has_reference = fresh & np.isfinite(self._last_left_rad) & np.isfinite(self._last_right_rad)
        new = fresh & ~has_reference
        self.reference(left_rad, right_rad, new)
        moving = np.flatnonzero(has_reference)
        if moving.size == 0:
            return
        d_left_m = (left_rad[moving] - self._last_left_rad[moving]) * self._radius_m[moving]
        d_right_m = (right_rad[moving] - self._last_right_rad[moving]) * self._radius_m[moving]
        self._last_left_rad[moving] = left_rad[moving]
        self._last_right_rad[moving] = right_rad[moving]
        distance_m = 0.5 * (d_left_m + d_right_m)
        turn_rad = (d_right_m - d_left_m) / self._track_m[moving]
        half = 0.5 * turn_rad
        straight = np.abs(half) < _STRAIGHT_RAD
        safe_half = np.where(straight, 1.0, half)
        # Chord of the arc: distance · sin(Δψ/2) / (Δψ/2), along the mean heading.
        chord_m = np.where(straight, distance_m, distance_m * np.sin(safe_half) / safe_half)
        heading = self.yaw_rad[moving] + half
        self.x_m[moving] += chord_m * np.cos(heading)
        self.y_m[moving] += chord_m * np.sin(heading)
        self.yaw_rad[moving] = np.arctan2(
            np.sin(self.yaw_rad[moving] + turn_rad), np.cos(self.yaw_rad[moving] + turn_rad)
        )

    def set_pose(
        self,
        robot: int,
        *,
        x_m: float,
        y_m: float,
        yaw_rad: float,
    ) -> None:
        """Replace one robot's pose (an external fix); odometry continues from it."""
        self.x_m[robot] = x_m
        self.y_m[robot] = y_m
        self.yaw_rad[robot] = yaw_rad

    def forget_reference(self, robots: BoolArray) -> None:
        """Drop the encoder reference of ``robots``; their next fresh reading is the new one.

        After a re-arm (a reboot) the device may have reset its position.
        """
        self._last_left_rad[robots] = np.nan
        self._last_right_rad[robots] = np.nan
