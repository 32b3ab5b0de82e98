"""The MJCF document of a whole group: ground, options and every robot's character fragment.

:func:`group_mjcf` splices the fragments of all robots into the sections of one
``<mujoco>`` document (worldbody, actuator, sensor, equality, contact, tendon, default),
emitting identical ``<default>`` blocks once, so N robots of any mix of characters give one
model and no model is written by hand for a group size.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final
from xml.sax.saxutils import quoteattr

from herdsman.controller.hal.errors import SpecError
from herdsman.sim_backend.characters.base import (
    COLLISION_GROUND,
    COLLISION_ROBOT,
    CharacterFragment,
)
from herdsman.sim_backend.terrain import HeightGrid, ground_mjcf

GROUND_FRICTION: Final = (1.0, 0.005, 0.0001)
"""Sliding, torsional and rolling friction of the ground (MuJoCo's defaults, as for dry
rubber on concrete the sliding coefficient is about 1)."""


@dataclass(frozen=True, kw_only=True)
class PhysicsOptions:
    """Global settings of the MuJoCo model.

    Attributes:
        timestep_s: Fixed physics step (s).
        solver_iterations: Largest number of constraint-solver iterations per step.
        gravity_m_s2: Gravitational acceleration, pointing down (m/s²).
        explicit_damping: Integrate with semi-implicit ``Euler``, joint damping explicit
            (``eulerdamp`` off), instead of ``implicitfast``. Only for models without
            velocity-dependent actuator forces and with light joint damping (the plant
            decides, see :mod:`herdsman.sim_backend.articulated`): for those both integrators
            compute the same update except that the damping force uses the velocity at
            the start of the step, and the step skips a factorisation of M + h·D.
    """

    timestep_s: float
    solver_iterations: int = 20
    gravity_m_s2: float = 9.81
    explicit_damping: bool = False


def _fmt(value: float) -> str:
    return repr(float(value))


def group_mjcf(
    fragments: Sequence[CharacterFragment],
    options: PhysicsOptions,
    *,
    terrain: HeightGrid | None = None,
    level_m: float = 0.0,
) -> str:
    """One MJCF document with the ground and every fragment.

    The ground is the plane z = ``level_m``, or with a ``terrain`` its height field
    (:func:`herdsman.sim_backend.terrain.ground_mjcf`; the heights are written into the
    compiled model by :func:`herdsman.sim_backend.terrain.load_heights`).

    The integrator is ``implicitfast`` (velocity-dependent actuator forces, the wheels'
    velocity servos, are integrated implicitly, so stiff servos stay stable at 1–2 ms), or
    ``Euler`` with explicit damping where ``options.explicit_damping`` allows it. The
    friction cones are elliptic: a pyramid's edges lie along the world axes, which made a
    wheeled robot heading 0.7 rad off an axis veer by 0.01 rad while it accelerated, and
    one heading along the axis not at all. The PGS solver (faster than Newton on a large
    group of hoppers) works per constraint island, so robots that do not touch are
    solved independently.

    Args:
        fragments: One fragment per robot, in robot order.
        options: Global settings.
        terrain: The height grid of a course with elevation, or None for a plane.
        level_m: Height of the plane (m), without a terrain.

    Returns:
        The document as a string.

    Raises:
        SpecError: two different ``<default>`` blocks declare the same class.
    """
    defaults: dict[str, None] = {}
    for fragment in fragments:
        block = fragment.default_xml.strip()
        if block:
            defaults.setdefault(block, None)
    _check_default_classes(list(defaults))
    sections = {
        "worldbody": [fragment.worldbody_xml for fragment in fragments],
        "actuator": [fragment.actuator_xml for fragment in fragments],
        "sensor": [fragment.sensor_xml for fragment in fragments],
        "equality": [fragment.equality_xml for fragment in fragments],
        "contact": [fragment.contact_xml for fragment in fragments],
        "tendon": [fragment.tendon_xml for fragment in fragments],
    }
    ground_friction = " ".join(_fmt(value) for value in GROUND_FRICTION)
    asset, ground = ground_mjcf(
        terrain,
        friction=ground_friction,
        contype=COLLISION_GROUND,
        conaffinity=COLLISION_GROUND | COLLISION_ROBOT,
    )
    if terrain is None and level_m != 0.0:
        ground = ground.replace('size="0 0 1"', f'size="0 0 1" pos="0 0 {_fmt(level_m)}"')
    integrator = "Euler" if options.explicit_damping else "implicitfast"
    flags = '<flag eulerdamp="disable"/>' if options.explicit_damping else ""
    parts = [
        '<mujoco model="herdsman">',
        '<compiler angle="radian" autolimits="true"/>',
        f'<option timestep="{_fmt(options.timestep_s)}" integrator="{integrator}" '
        f'cone="elliptic" solver="PGS" iterations="{options.solver_iterations}" '
        f'ls_iterations="10" gravity="0 0 {_fmt(-options.gravity_m_s2)}">{flags}</option>',
    ]
    if defaults:
        parts += ["<default>", *defaults, "</default>"]
    if asset:
        parts += ["<asset>", asset, "</asset>"]
    parts += ["<worldbody>", ground, *sections.pop("worldbody"), "</worldbody>"]
    for name, texts in sections.items():
        body = [text for text in texts if text.strip()]
        if body:
            parts += [f"<{name}>", *body, f"</{name}>"]
    parts.append("</mujoco>")
    return "\n".join(parts)


def _check_default_classes(blocks: Sequence[str]) -> None:
    """Different default blocks must not declare the same class."""
    seen: dict[str, str] = {}
    for block in blocks:
        for piece in block.split('class="')[1:]:
            name = piece.split('"', 1)[0]
            if name in seen and seen[name] != block:
                raise SpecError(
                    f"two different <default class={quoteattr(name)}> blocks: characters "
                    "must emit identical default blocks per class (prefix class names with "
                    "the model name and keep per-robot values out of defaults)"
                )
            seen[name] = block


def quaternion_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation by ``yaw_rad`` about the world z axis."""
    half = 0.5 * yaw_rad
    return (math.cos(half), 0.0, 0.0, math.sin(half))


def attr_vector(values: Iterable[float]) -> str:
    """Numbers as an MJCF attribute value: ``"0.1 0.0 0.2"``, full precision."""
    return " ".join(_fmt(value) for value in values)
