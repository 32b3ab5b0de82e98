"""Pieces the compiled per-robot controllers share (hopper, bicycle).

* :func:`compiled` — ``numba.njit`` with the options every compiled controller uses:
  ``cache=True`` keeps the machine code in ``__pycache__`` (only the first use after an edit
  compiles); ``nogil=True`` lets other Python threads run meanwhile; ``error_model="numpy"``
  drops the zero-divisor checks (the callers bound every divisor away from zero). No
  ``fastmath``: numba then neither reassociates nor contracts multiply-adds, so a kernel
  does the operations of its numpy formulation in the same order.
* :func:`clip`, :func:`wrap` — scalar ``np.clip`` and
  :func:`~herdsman.controller.navigation.desired.wrap_angle`, with the same results (NaN included).
* :func:`pd_effort` — the joint controller of :mod:`herdsman.controller.joint` for one joint.
* :func:`model_joints` — the flat joint index of one joint of every robot of a model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final, TypeVar, cast

import numpy as np
from numba import njit

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import IntArray, PlantSpec

__all__ = ["clip", "compiled", "model_joints", "pd_effort", "wrap"]

_Function = TypeVar("_Function", bound=Callable[..., Any])

_TWO_PI: Final = 2.0 * math.pi
_FAST_WRAP_LIMIT_RAD: Final = 1e9


def compiled(function: _Function) -> _Function:
    """``numba.njit`` with the shared options (see the module docstring), typed."""
    return cast(_Function, njit(cache=True, nogil=True, error_model="numpy")(function))


@compiled
def clip(value: float, low: float, high: float) -> float:
    """``np.clip`` of one value, NaN included (both comparisons fail and NaN comes back)."""
    if value < low:
        return low
    if value > high:
        return high
    return value


@compiled
def wrap(angle: float) -> float:
    """``wrap_angle`` of one angle: the same formulas, chosen by its own magnitude."""
    magnitude = abs(angle)
    if magnitude < math.pi:
        return angle
    if not magnitude < _FAST_WRAP_LIMIT_RAD:
        exact = np.mod(angle + math.pi, _TWO_PI) - math.pi
        return -math.pi if exact >= math.pi else exact
    wrapped = angle - _TWO_PI * math.floor((angle + math.pi) * (1.0 / _TWO_PI))
    if wrapped >= math.pi:
        wrapped -= _TWO_PI
    if wrapped < -math.pi:
        wrapped += _TWO_PI
    return wrapped


@compiled
def pd_effort(
    stiffness: float,
    damping: float,
    limit: float,
    target: float,
    position: float,
    velocity: float,
    target_velocity: float,
) -> float:
    """``pd_efforts`` (:mod:`herdsman.controller.joint`) for one joint; 0 if not finite."""
    ok = (
        math.isfinite(target)
        and math.isfinite(position)
        and math.isfinite(velocity)
        and math.isfinite(target_velocity)
    )
    effort = stiffness * (target - position) + damping * (target_velocity - velocity)
    if not (ok and math.isfinite(effort)):
        return 0.0
    return clip(effort, -limit, limit)


def model_joints(spec: PlantSpec, robots: IntArray, joint_name: str, model: str) -> IntArray:
    """Flat index of joint ``joint_name`` of each of ``robots`` (all of model ``model``).

    Raises:
        SpecError: a robot lacks the joint.
    """
    joints = spec.joint_indices(joint_name)[robots]
    missing = robots[joints < 0]
    if missing.size:
        name = spec.robots[int(missing[0])].name
        raise SpecError(f"robot {name!r} is a {model} robot without a {joint_name!r} joint")
    return joints
