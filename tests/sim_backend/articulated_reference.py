"""Numpy formulations of the articulated plant's compiled read: test oracles.

:func:`herdsman.sim_backend._articulated_kernels.read_state` rotates each root's angular
velocity into the world frame in one compiled pass; :func:`rotate_to_world` is the same
rotation as whole-array numpy operations, which the tests compare the plant's state with.
"""

from __future__ import annotations

import numpy as np

from herdsman.controller.hal.types import FloatArray


def rotate_to_world(quat: FloatArray, vector_body: FloatArray) -> FloatArray:
    """Vectors given in body frames, expressed in the world frame.

    Args:
        quat: (N, 4) unit quaternions (w, x, y, z) of the body frames.
        vector_body: (N, 3) vectors in the body frames.

    Returns:
        (N, 3) the same vectors in the world frame: v + 2 w (u × v) + 2 u × (u × v),
        u = (x, y, z).
    """
    u = quat[:, 1:]
    t = 2.0 * _cross(u, vector_body)
    rotated: FloatArray = vector_body + quat[:, :1] * t + _cross(u, t)
    return rotated


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    # np.cross spends most of its time moving axes around for arrays this small.
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
