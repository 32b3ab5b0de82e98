"""Control points of the courses the navigation tests drive on."""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import FloatArray


def loop_points(n_points: int = 20) -> FloatArray:
    """A closed, twisting loop about 330 m long, bends no tighter than 12 m radius."""
    t = np.linspace(0.0, 2.0 * np.pi, n_points, endpoint=False)
    return np.column_stack(
        [60.0 * np.cos(t) + 5.0 * np.cos(2.0 * t), 40.0 * np.sin(t) + 6.0 * np.sin(3.0 * t)]
    )


def circle_points(radius_m: float, n_points: int = 16, *, clockwise: bool = False) -> FloatArray:
    """Points evenly spaced on a circle about the origin."""
    t = np.linspace(0.0, 2.0 * np.pi, n_points, endpoint=False)
    if clockwise:
        t = -t
    return radius_m * np.column_stack([np.cos(t), np.sin(t)])


def hairpin_points() -> FloatArray:
    """An open hairpin: east along y = 0, a U-turn, back west along y = 4 (4 m apart)."""
    return np.array(
        [
            [0.0, 0.0],
            [10.0, 0.0],
            [20.0, 0.0],
            [30.0, 0.0],
            [33.0, 2.0],
            [30.0, 4.0],
            [20.0, 4.0],
            [10.0, 4.0],
            [0.0, 4.0],
        ]
    )


def hill_points() -> FloatArray:
    """An open S-shaped road over a hill: (x, y, z) control points."""
    return np.array(
        [
            [0.0, 0.0, 0.0],
            [20.0, 5.0, 2.0],
            [40.0, -5.0, 6.0],
            [60.0, 5.0, 3.0],
            [80.0, 0.0, 1.0],
        ]
    )
