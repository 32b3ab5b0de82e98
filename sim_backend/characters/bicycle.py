"""A bicycle and its rider on MuJoCo: the Whipple bicycle with an articulated rider on it.

The bicycle is the Whipple model in the parameter set of Meijaard, Papadopoulos, Ruina &
Schwab (2007), "Linearized dynamics equations for the balance and steer of a bicycle: a
benchmark and review", Proc. R. Soc. A 463:1955-1982 (``config/data/bicycles.toml``); the
rider's links come from the paper's human model and de Leva (1996)
(``config/data/riders.toml``). All names below carry the plant's ``prefix``.

Bodies (MuJoCo frame: x forward, y left, z up)
----------------------------------------------

* ``root`` — the **rear frame** B, origin at the rear hub; its free joint (named ``root``
  too) carries the robot's pose, so ``attitude_rpy_rad`` is (frame lean, pitch, heading)
  and ``velocity_world_m_s`` the rear hub's velocity (the bicycle's speed).
* ``rear_wheel`` — wheel R on hinge ``rear_wheel`` (axis y: a positive rate rolls forward).
* ``fork`` — the front assembly H on hinge ``steer``, whose axis is tilted back by the steer
  axis tilt λ and meets the ground the trail c ahead of the front contact point; a positive
  steer angle turns left. Travel ±1.2 rad.
* ``front_wheel`` — wheel F on hinge ``front_wheel``.
* With a rider (``rider_included = false`` in bicycles.toml):

  - ``crank`` on hinge ``crank`` at the bottom bracket. Its angle θ_c is measured from the
    left pedal at top dead centre, positive pedalling forward (about +y), so the left pedal
    is forward and level at θ_c = π/2, where the paper's weight w = (sin θ_c + 1)/2 is 1.
    The crank starts at a random phase drawn from ``rng`` (``ref`` holds it, so the joint
    reads the true angle). A joint equality gears it to the rear wheel:
    ``rear_wheel − rear_wheel₀ = G (crank − crank₀)``, a fixed gear of ratio G (no
    freewheel: the legs turn whenever the bicycle rolls).
  - the pelvis, rigid with the frame at the saddle (its mass is part of ``root``);
    ``torso`` on hinge ``lean`` at the waist (axis: the frame's x, so a positive lean rolls
    the torso to the right like the frame's roll), travel ±0.6 rad; the head (upright) and
    both arms (pointing at the grips) rigid on the torso, as parts of the ``torso`` body.
    **The arms are lumped rigidly into the torso**: they carry their de Leva mass and
    inertia but are not constrained to the handlebar, so steer torque and lean torque are
    independent inputs. (Rigidly attached links are geoms of their parent body, not bodies
    of their own: the same mass and inertia, less kinematics per step.)
  - ``thigh_left``/``thigh_right`` on passive hip hinges ``hip_left``/``hip_right``, and the
    **telescoping lower legs** ``shank_left``/``shank_right`` on slides ``leg_left``/
    ``leg_right`` along the thigh (positive: longer). A slide's position is the leg length
    from hip joint to pedal (m). An equality ``connect`` pins each leg's end (the foot) to
    its pedal on the crank, closing the loop pelvis–thigh–shank–pedal–crank–frame: a
    leg's slide force is the force it pushes its pedal with (N). Each leg moves in its own
    sagittal plane, so the hip hinge and the slide are all the loop needs.

Contact (the physics that makes it "a bicycle")
-----------------------------------------------

Each wheel's collision geom is a thin ellipsoid (semi-axes r, half width, r) with
``condim = 3``, sliding friction 1.2 and a 5 ms contact time constant (``priority = 1``, so
the tyre's own settings hold against the ground's):
no slip forward or sideways while the friction cone holds, free yaw about the contact
normal, no rolling resistance — the knife-edge rolling contact of the Whipple model. The
ellipsoid (rather than a cylinder, whose contact point would jump from one rim edge to the
other as the wheel passes upright) keeps the contact point within half_width²/r of the wheel
plane, smoothly. MuJoCo's soft contacts let a tyre creep a little under lateral load; with
the plant's settings (1 ms step, its integrator, cone and solver) the
benchmark bicycle's weave and capsize speeds come out within 1 % of the linear analysis
(4.28 and 6.02 m/s against 4.29 and 6.02, ``tests/characters/test_bicycle_benchmark.py``).
Every other geom except the rider's torso and head (which collide with the ground and with
other robots, so a fall or a crash is felt) is picture only.

Mass and inertia
----------------

Every body carries its mass, COM and full inertia tensor in one explicit ``<inertial>``
element: the tabulated link, or the links rigidly joined in it (frame and pelvis; torso,
head and arms) combined by the parallel-axis theorem, written in its principal frame. All
geoms have mass 0: they are the picture and the contact surfaces only. (Mass-carrying
geoms would be kinematics MuJoCo computes every step for nothing: 14 of a rider's 40
geoms; explicit inertials spare the physics that work.)

Which rider
-----------

:class:`Bicycle` builds the ``road`` bicycle; the rider is the one its constructor names or,
failing that, the one the robot's type names: a type called ``"<rider>"`` or ending in
``"_<rider>"`` (``bicycle_human``, ``bicycle_alien``) gets that rider from riders.toml, any
other type the paper's ``human``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import FloatArray, RobotSpec
from herdsman.controller.robot_models import (
    BICYCLE,
    CRANK,
    JOINT_TRAVEL,
    LEAN,
    LEG_LEFT,
    LEG_RIGHT,
    STEER,
)
from herdsman.sim_backend.articulated_mjcf import attr_vector, quaternion_from_yaw
from herdsman.sim_backend.characters.base import (
    COLLISION_GROUND,
    COLLISION_ROBOT,
    CharacterFragment,
)
from herdsman.sim_backend.characters.bicycle_parameters import (
    BicycleParameters,
    ParameterError,
    RiderMount,
    RiderParameters,
    load_bicycle,
    load_rider,
    rider_names,
)

__all__ = [
    "BICYCLE_JOINTS",
    "DEFAULT_BICYCLE",
    "DEFAULT_RIDER",
    "Bicycle",
    "BicycleGeometry",
    "bicycle_fragment",
    "bicycle_geometry",
]

BICYCLE_JOINTS: Final = (STEER, CRANK, LEG_LEFT, LEG_RIGHT, LEAN)
"""The spec's joints of a bicycle, in spec order."""
DEFAULT_BICYCLE: Final = "road"
"""The bicycle of bicycles.toml that :class:`Bicycle` builds."""
DEFAULT_RIDER: Final = "human"
"""The rider of a robot type that names none."""

WHEEL_FRICTION: Final = (1.2, 0.005, 0.0001)
"""Sliding, torsional, rolling friction of a tyre on asphalt (dry rubber: μ ≈ 1.0-1.2)."""
WHEEL_SOLREF: Final = (0.005, 1.0)
"""Time constant (s) and damping ratio of the tyre-ground contact: stiffer than MuJoCo's
default 0.02 s, so the soft contact creeps less sideways (with it the benchmark's weave and
capsize speeds come out within 1 % of the linear analysis, against 2-4 % at the default),
and still at least twice the 2 ms longest physics step."""
SHOULDER_HALF_WIDTH_M: Final = 0.17
"""Lateral distance of each shoulder joint centre from the torso's axis (assumed: about
half a 1.75 m man's biacromial breadth, less the acromion's overhang)."""
SHOULDER_BELOW_NECK_M: Final = 0.06
"""How far the shoulder joint centres sit below the neck along the torso (assumed)."""

_VISUAL_CLASS: Final = "bicycle_visual"
_WHEEL_CLASS: Final = "bicycle_wheel"
_BODY_CLASS: Final = "bicycle_body"

_DEFAULTS: Final = (
    f'<default class="{_VISUAL_CLASS}"><geom contype="0" conaffinity="0" group="1" mass="0" '
    'rgba="0.25 0.25 0.3 1"/></default>'
    f'<default class="{_WHEEL_CLASS}"><geom type="ellipsoid" condim="3" mass="0" '
    f'priority="1" friction="{attr_vector(WHEEL_FRICTION)}" '
    f'solref="{attr_vector(WHEEL_SOLREF)}" contype="{COLLISION_GROUND}" '
    f'conaffinity="{COLLISION_GROUND}" group="0" rgba="0.1 0.1 0.1 1"/></default>'
    f'<default class="{_BODY_CLASS}"><geom condim="3" mass="0" contype="{COLLISION_ROBOT}" '
    f'conaffinity="{COLLISION_ROBOT}" group="0" rgba="0.8 0.55 0.4 1"/></default>'
)


# --- small geometry helpers -------------------------------------------------------------


def _vec(values: npt.ArrayLike) -> str:
    return attr_vector([float(value) for value in np.asarray(values, dtype=np.float64).ravel()])


def _rot_y(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _quat_y(angle_rad: float) -> tuple[float, float, float, float]:
    half = 0.5 * angle_rad
    return (math.cos(half), 0.0, math.sin(half), 0.0)


def _quat_from_matrix(rotation: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a proper rotation matrix (Shepperd's method)."""
    m = rotation
    trace = float(m[0, 0] + m[1, 1] + m[2, 2])
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    norm = math.sqrt(sum(value * value for value in q))
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def _rotation_between(source: FloatArray, target: FloatArray) -> FloatArray:
    """The smallest rotation taking unit vector ``source`` to unit vector ``target``."""
    a = source / np.linalg.norm(source)
    b = target / np.linalg.norm(target)
    axis = np.cross(a, b)
    sine = float(np.linalg.norm(axis))
    cosine = float(np.dot(a, b))
    if sine < 1e-12:
        if cosine > 0.0:
            return np.eye(3)
        # Opposite vectors: half a turn about any axis perpendicular to them.
        other = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, other)
        axis /= np.linalg.norm(axis)
        flip: FloatArray = 2.0 * np.outer(axis, axis) - np.eye(3)
        return flip
    axis /= sine
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation: FloatArray = np.eye(3) + sine * k + (1.0 - cosine) * (k @ k)
    return rotation


@dataclass(frozen=True)
class _MassPart:
    """A rigid part of a body: mass, COM and 3×3 inertia tensor about the COM (body frame)."""

    mass_kg: float
    com_m: FloatArray
    inertia_kg_m2: FloatArray


def _mass_part(
    mass_kg: float, com_m: FloatArray, inertia_kg_m2: FloatArray, what: str
) -> _MassPart:
    """A part with this mass, COM and inertia tensor, checked to be physical.

    Raises:
        ParameterError: the tensor is not a physical inertia (a principal moment exceeds
            the sum of the other two, or one is not positive).
    """
    tensor = np.asarray(inertia_kg_m2, dtype=np.float64)
    moments = np.linalg.eigvalsh(tensor)
    total = float(np.sum(moments))
    tolerance = 1e-9 * max(total, 1e-12)
    for moment in moments.tolist():
        if moment <= 0.0 or total - 2.0 * moment < -tolerance:
            raise ParameterError(
                f"{what}: principal inertias {moments.tolist()} kg·m² are not physical "
                "(each must be positive and at most the sum of the other two)"
            )
    return _MassPart(float(mass_kg), np.asarray(com_m, dtype=np.float64), tensor)


def _inertial(parts: Sequence[_MassPart]) -> str:
    """The ``<inertial>`` element of a body made of rigidly joined ``parts``.

    Mass and COM add up; each part's tensor moves to the common COM by the parallel-axis
    theorem (I + m (|d|² E − d dᵀ)). The sum is written in its principal frame (``quat``,
    ``diaginertia``), so MuJoCo has nothing left to diagonalise.
    """
    mass = sum(part.mass_kg for part in parts)
    com = sum((part.mass_kg * part.com_m for part in parts), np.zeros(3)) / mass
    tensor = np.zeros((3, 3))
    for part in parts:
        d = part.com_m - com
        tensor += part.inertia_kg_m2 + part.mass_kg * (float(d @ d) * np.eye(3) - np.outer(d, d))
    moments, axes = np.linalg.eigh(0.5 * (tensor + tensor.T))
    if np.linalg.det(axes) < 0.0:
        axes[:, 0] = -axes[:, 0]
    return (
        f'<inertial pos="{_vec(com)}" quat="{_vec(_quat_from_matrix(axes))}" '
        f'mass="{mass!r}" diaginertia="{_vec(moments)}"/>'
    )


def _diagonal(values: Sequence[float]) -> FloatArray:
    return np.diag(np.asarray(values, dtype=np.float64))


def _benchmark_tensor(values: Sequence[float]) -> FloatArray:
    """(Ixx, Iyy, Izz, Ixz) in the benchmark's z-down frame → 3×3 tensor in MuJoCo's z-up.

    The change of frame is a half turn about x (y and z flip), which flips the sign of the
    x-z product of inertia and keeps the moments.
    """
    ixx, iyy, izz, ixz = values
    return np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])


@dataclass(frozen=True)
class _Rod:
    """A link as a mass on the z axis: its COM height and principal moments (Ix, Iy, Iz)."""

    mass_kg: float
    com_z_m: float
    moments_kg_m2: tuple[float, float, float]


def _lump(parts: Sequence[_Rod]) -> _Rod:
    """Links on one z axis as one rigid body, by the parallel-axis theorem."""
    mass = sum(part.mass_kg for part in parts)
    com = sum(part.mass_kg * part.com_z_m for part in parts) / mass
    ix = sum(p.moments_kg_m2[0] + p.mass_kg * (p.com_z_m - com) ** 2 for p in parts)
    iy = sum(p.moments_kg_m2[1] + p.mass_kg * (p.com_z_m - com) ** 2 for p in parts)
    iz = sum(p.moments_kg_m2[2] for p in parts)
    return _Rod(mass, com, (ix, iy, iz))


# --- geometry ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class BicycleGeometry:
    """Derived geometry of one bicycle, in its root frame (rear hub, x forward, z up).

    Attributes:
        front_hub_m: (3,) front hub.
        steer_axis_point_m: (3,) the point of the steer axis nearest the front hub.
        steer_axis: (3,) unit steer axis, pointing up (a positive steer turns left).
        fork_offset_m: Perpendicular distance of the front hub from the steer axis.
        rear_radius_m: Rear wheel radius (the root's height above the ground).
    """

    front_hub_m: FloatArray
    steer_axis_point_m: FloatArray
    steer_axis: FloatArray
    fork_offset_m: float
    rear_radius_m: float


def bicycle_geometry(bicycle: BicycleParameters) -> BicycleGeometry:
    """Where the steer axis and the front hub are, from wheelbase, trail, tilt and radii.

    The steer axis meets the ground the trail c ahead of the front contact point (at
    x = w + c from the rear contact) and leans back by λ from the vertical.
    """
    rr = bicycle.rear_wheel_radius_m
    tilt = bicycle.steer_axis_tilt_rad
    axis = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
    ground_point = np.array([bicycle.wheelbase_m + bicycle.trail_m, 0.0, -rr])
    front_hub = np.array([bicycle.wheelbase_m, 0.0, bicycle.front_wheel_radius_m - rr])
    along = float(np.dot(front_hub - ground_point, axis))
    nearest = ground_point + along * axis
    return BicycleGeometry(
        front_hub_m=front_hub,
        steer_axis_point_m=nearest,
        steer_axis=axis,
        fork_offset_m=float(np.linalg.norm(front_hub - nearest)),
        rear_radius_m=rr,
    )


def _bench_point(point: tuple[float, float], rear_radius_m: float) -> FloatArray:
    """(x, z) of the benchmark frame (rear contact, z down) → root frame (rear hub, z up)."""
    return np.array([point[0], 0.0, -point[1] - rear_radius_m])


def _capsule(start: FloatArray, end: FloatArray, radius_m: float, rgba: str | None = None) -> str:
    if float(np.linalg.norm(np.asarray(end) - np.asarray(start))) < 1e-6:
        return ""  # a zero-length tube is nothing to draw (MuJoCo rejects it)
    colour = f' rgba="{rgba}"' if rgba else ""
    return (
        f'<geom class="{_VISUAL_CLASS}" type="capsule" fromto="{_vec(start)} {_vec(end)}" '
        f'size="{radius_m!r}"{colour}/>'
    )


def _wheel_body(
    name: str,
    pos: FloatArray,
    radius_m: float,
    mass_kg: float,
    inertia: tuple[float, float],
    half_width_m: float,
    damping: float,
) -> str:
    diameter_moment, spin_moment = inertia
    tensor = _diagonal((diameter_moment, spin_moment, diameter_moment))
    return (
        f'<body name="{name}" pos="{_vec(pos)}">'
        f'<joint name="{name}" type="hinge" axis="0 1 0" damping="{damping!r}"/>'
        f'<geom class="{_WHEEL_CLASS}" size="{radius_m!r} {half_width_m!r} {radius_m!r}"/>'
        + _inertial([_mass_part(mass_kg, np.zeros(3), tensor, f"{name} wheel")])
        + "</body>"
    )


@dataclass(frozen=True, kw_only=True)
class _Leg:
    hip_m: FloatArray
    pedal_m: FloatArray
    length_m: float
    pitch_rad: float
    length_rate_m_s: float
    pitch_rate_rad_s: float


def _leg(hip_m: FloatArray, pedal_m: FloatArray, pedal_velocity_m_s: FloatArray) -> _Leg:
    """A telescoping leg from a hip to a pedal: its length, pitch and their rates.

    The thigh's local −z points from the hip to the pedal; it is turned by ``pitch`` about y
    (a rotation R_y(α) takes −z to (−sin α, 0, −cos α)).
    """
    d = pedal_m - hip_m
    length = float(math.hypot(d[0], d[2]))
    pitch = math.atan2(-d[0], -d[2])
    rate = float((d[0] * pedal_velocity_m_s[0] + d[2] * pedal_velocity_m_s[2]) / length)
    pitch_rate = float(
        (d[2] * pedal_velocity_m_s[0] - d[0] * pedal_velocity_m_s[2]) / (length * length)
    )
    return _Leg(
        hip_m=hip_m,
        pedal_m=pedal_m,
        length_m=length,
        pitch_rad=pitch,
        length_rate_m_s=rate,
        pitch_rate_rad_s=pitch_rate,
    )


def _effort_limit(limits: Mapping[str, float], joint: str) -> float:
    try:
        limit = float(limits[joint])
    except KeyError:
        raise SpecError(f"bicycle: no effort limit for joint {joint!r}") from None
    if not (math.isfinite(limit) and limit > 0.0):
        raise SpecError(f"bicycle: effort limit of {joint!r} must be positive, got {limit}")
    return limit


def _motor(prefix: str, joint: str, limit: float) -> str:
    return (
        f'<motor name="{prefix}{joint}" joint="{prefix}{joint}" gear="1" '
        f'ctrlrange="{-limit!r} {limit!r}" forcerange="{-limit!r} {limit!r}"/>'
    )


def _range(joint: str) -> str:
    low, high = JOINT_TRAVEL[BICYCLE][joint]
    return f'range="{low!r} {high!r}"'


_ROOT_INERTIAL_INDEX: Final = 2
"""Where the root body's ``<inertial>`` goes in :func:`bicycle_fragment`'s part list."""


def bicycle_fragment(
    bicycle: BicycleParameters,
    rider: RiderParameters | None,
    *,
    prefix: str,
    position_world_m: npt.ArrayLike,
    yaw_rad: float,
    speed_m_s: float,
    crank_angle_rad: float,
    effort_limits: Mapping[str, float],
) -> CharacterFragment:
    """The MJCF fragment of one bicycle, with or without an articulated rider.

    Args:
        bicycle: The bicycle. One with ``rider_included`` (the benchmark) gets no rider, no
            crank and no legs: exactly the four bodies of the Whipple model.
        rider: The rider; required iff the bicycle does not include one.
        prefix: Prefix of every name.
        position_world_m: (3,) ground point under the rear hub at the start (m).
        yaw_rad: Initial heading (rad).
        speed_m_s: Initial forward speed (m/s): the free joint, the wheels, the crank and the
            legs start with the velocities of rolling straight at it.
        crank_angle_rad: Initial crank angle θ_c from the left pedal's top dead centre (rad).
        effort_limits: Effort limit per effort joint (``steer`` always; ``leg_left``,
            ``leg_right``, ``lean`` with a rider), N·m or N.

    Returns:
        The fragment; its actuators are motors on ``steer`` (and, with a rider, on
        ``leg_left``, ``leg_right`` and ``lean``).

    Raises:
        ParameterError: a rider given for a bicycle that includes one, or missing for one
            that does not; or an inertia that is not physical.
        SpecError: a missing or non-positive effort limit.
    """
    if bicycle.rider_included and rider is not None:
        raise ParameterError(f"bicycle {bicycle.name!r} already includes its rider")
    if not bicycle.rider_included and rider is None:
        raise ParameterError(f"bicycle {bicycle.name!r} needs a rider from riders.toml")
    geometry = bicycle_geometry(bicycle)
    rr = bicycle.rear_wheel_radius_m
    rf = bicycle.front_wheel_radius_m
    ground = np.asarray(position_world_m, dtype=np.float64).reshape(3)
    cos_yaw, sin_yaw = math.cos(yaw_rad), math.sin(yaw_rad)
    root_pos = ground + np.array([0.0, 0.0, rr])
    p = prefix

    rear_com = _bench_point(bicycle.rear_body_com_m, rr)
    front_com = _bench_point(bicycle.front_body_com_m, rr) - geometry.front_hub_m
    hinge_pos = geometry.steer_axis_point_m - geometry.front_hub_m
    wheel_damping = bicycle.wheel_damping_n_m_s
    half_width = bicycle.wheel_half_width_m

    # Head tube and bars along the steer axis above the fork; purely visual.
    axis = geometry.steer_axis
    head_low = geometry.steer_axis_point_m + 0.05 * axis
    head_top = geometry.steer_axis_point_m + 0.45 * axis
    bar_height = head_top + 0.05 * axis

    parts: list[str] = [
        f'<body name="{p}root" pos="{_vec(root_pos)}" quat="{_vec(quaternion_from_yaw(yaw_rad))}">',
        f'<freejoint name="{p}root"/>',
        "",  # _ROOT_INERTIAL_INDEX: the root's <inertial>, once the pelvis is known
        _wheel_body(
            f"{p}rear_wheel",
            np.zeros(3),
            rr,
            bicycle.rear_wheel_mass_kg,
            bicycle.rear_wheel_inertia_kg_m2,
            half_width,
            wheel_damping,
        ),
    ]
    mount = bicycle.mount
    bottom_bracket = (
        _bench_point(mount.bottom_bracket_m, rr)
        if mount is not None
        else np.array([0.4 * bicycle.wheelbase_m, 0.0, 0.0])
    )
    seat = (
        _bench_point(mount.hip_m, rr) - np.array([0.0, 0.0, 0.08])
        if mount is not None
        else np.array([0.2 * bicycle.wheelbase_m, 0.0, 0.5])
    )
    parts += [
        _capsule(np.zeros(3), bottom_bracket, 0.015),
        _capsule(np.zeros(3), seat, 0.012),
        _capsule(bottom_bracket, seat, 0.016),
        _capsule(seat, head_top, 0.016),
        _capsule(bottom_bracket, head_low, 0.018),
        _capsule(head_low, head_top, 0.02),
    ]

    # Front assembly: fork blades from the hub to the head tube, bars at its top.
    grips = (
        [
            _bench_point(mount.grips_m, rr) + np.array([0.0, side * mount.grip_half_spacing_m, 0.0])
            for side in (1.0, -1.0)
        ]
        if mount is not None
        else [bar_height + np.array([0.0, side * 0.22, 0.0]) for side in (1.0, -1.0)]
    )
    fork = [
        f'<body name="{p}fork" pos="{_vec(geometry.front_hub_m)}">',
        f'<joint name="{p}{STEER}" type="hinge" pos="{_vec(hinge_pos)}" '
        f'axis="{_vec(axis)}" {_range(STEER)} damping="0"/>',
        _inertial(
            [
                _mass_part(
                    bicycle.front_body_mass_kg,
                    front_com,
                    _benchmark_tensor(bicycle.front_body_inertia_kg_m2),
                    f"{bicycle.name} front body",
                )
            ]
        ),
        _capsule(np.zeros(3), head_low - geometry.front_hub_m, 0.014),
        _capsule(head_low - geometry.front_hub_m, bar_height - geometry.front_hub_m, 0.014),
        _capsule(grips[0] - geometry.front_hub_m, grips[1] - geometry.front_hub_m, 0.012),
        _capsule(
            bar_height - geometry.front_hub_m,
            0.5 * (grips[0] + grips[1]) - geometry.front_hub_m,
            0.012,
        ),
        _wheel_body(
            f"{p}front_wheel",
            np.zeros(3),
            rf,
            bicycle.front_wheel_mass_kg,
            bicycle.front_wheel_inertia_kg_m2,
            half_width,
            wheel_damping,
        ),
        "</body>",
    ]
    parts += fork

    steer_limit = _effort_limit(effort_limits, STEER)
    actuators = [_motor(p, STEER, steer_limit)]
    equality: list[str] = []
    contact: list[str] = []
    qvel: dict[str, float] = {
        f"{p}root:0": speed_m_s * cos_yaw,
        f"{p}root:1": speed_m_s * sin_yaw,
        f"{p}rear_wheel": speed_m_s / rr,
        f"{p}front_wheel": speed_m_s / rf,
    }
    root_parts = [
        _mass_part(
            bicycle.rear_body_mass_kg,
            rear_com,
            _benchmark_tensor(bicycle.rear_body_inertia_kg_m2),
            f"{bicycle.name} rear body",
        )
    ]
    if mount is not None and rider is not None:
        rider_xml, rider_qvel, pelvis = _rider_bodies(
            p, rider, mount, rr, crank_angle_rad, speed_m_s / (rr * mount.gear_ratio)
        )
        root_parts.append(pelvis)
        parts += rider_xml
        qvel.update(rider_qvel)
        actuators += [
            _motor(p, joint, _effort_limit(effort_limits, joint))
            for joint in (LEG_LEFT, LEG_RIGHT, LEAN)
        ]
        equality += [
            f'<connect name="{p}foot_{side}" body1="{p}shank_{side}" body2="{p}crank" '
            'anchor="0 0 0"/>'
            for side in ("left", "right")
        ]
        equality.append(
            f'<joint name="{p}drive" joint1="{p}rear_wheel" joint2="{p}{CRANK}" '
            f'polycoef="0 {mount.gear_ratio!r} 0 0 0"/>'
        )
        # The rider's torso and head collide with other robots and the ground, never with
        # the front wheel of their own bicycle, which can swing close at full lock.
        contact += [f'<exclude body1="{p}torso" body2="{p}front_wheel"/>']
    parts[_ROOT_INERTIAL_INDEX] = _inertial(root_parts)
    parts.append("</body>")
    return CharacterFragment(
        worldbody_xml="".join(parts),
        actuator_xml="".join(actuators),
        equality_xml="".join(equality),
        contact_xml="".join(contact),
        default_xml=_DEFAULTS,
        initial_qvel=qvel,
    )


def _offset(value: tuple[float, float, float] | None, what: str) -> FloatArray:
    if value is None:  # load_rider refuses such a rider; a hand-made one may lack it
        raise ParameterError(f"rider: missing the {what} offset")
    return np.asarray(value, dtype=np.float64)


def _rider_bodies(
    p: str,
    rider: RiderParameters,
    mount: RiderMount,
    rear_radius_m: float,
    crank_angle_rad: float,
    crank_rate_rad_s: float,
) -> tuple[list[str], dict[str, float], _MassPart]:
    """Crank, torso, head, arms and legs; their initial velocities; the pelvis's mass.

    The pelvis is rigid with the frame: the caller adds its mass part to the root body's.
    """
    crank_length = mount.crank_length_m
    half_spacing = mount.hip_half_spacing_m
    bottom_bracket = _bench_point(mount.bottom_bracket_m, rear_radius_m)
    hip_mid = _bench_point(mount.hip_m, rear_radius_m)
    tilt = mount.torso_tilt_rad
    torso_rotation = _rot_y(tilt)
    torso_axis = torso_rotation[:, 2]

    parts: list[str] = []
    qvel: dict[str, float] = {f"{p}{CRANK}": crank_rate_rad_s}

    # Crank: body turned to the initial angle; ``ref`` makes the joint read that angle.
    crank_rotation = _rot_y(crank_angle_rad)
    pedal_local = {
        "left": np.array([0.0, half_spacing, crank_length]),
        "right": np.array([0.0, -half_spacing, -crank_length]),
    }
    pedals = {side: bottom_bracket + crank_rotation @ local for side, local in pedal_local.items()}
    parts += [
        f'<body name="{p}crank" pos="{_vec(bottom_bracket)}" '
        f'quat="{_vec(_quat_y(crank_angle_rad))}">',
        f'<joint name="{p}{CRANK}" type="hinge" axis="0 1 0" ref="{crank_angle_rad!r}"/>',
        _inertial(
            [
                _mass_part(
                    mount.crank_mass_kg,
                    np.zeros(3),
                    _diagonal(mount.crank_inertia_kg_m2),
                    "crank",
                )
            ]
        ),
        _capsule(np.array([0.0, half_spacing, 0.0]), pedal_local["left"], 0.012, "0.6 0.6 0.65 1"),
        _capsule(
            np.array([0.0, -half_spacing, 0.0]), pedal_local["right"], 0.012, "0.6 0.6 0.65 1"
        ),
        _capsule(np.array([0.0, half_spacing, 0.0]), np.array([0.0, -half_spacing, 0.0]), 0.01),
        "</body>",
    ]

    # Pelvis (de Leva's lower trunk) rigid on the saddle: its mass rides in the root body
    # (welded bodies would cost kinematics every step and add nothing). The waist is its
    # top end.
    pelvis = rider.link("pelvis")
    waist = hip_mid + pelvis.length_m * torso_axis
    pelvis_com = waist - pelvis.com_fraction * pelvis.length_m * torso_axis
    pelvis_tensor = torso_rotation @ _diagonal(pelvis.inertia_kg_m2) @ torso_rotation.T
    pelvis_part = _mass_part(pelvis.mass_kg, pelvis_com, pelvis_tensor, "pelvis")
    parts += [
        _capsule(
            hip_mid + np.array([0.0, half_spacing, 0.0]),
            hip_mid - np.array([0.0, half_spacing, 0.0]),
            0.07,
            "0.2 0.3 0.6 1",
        ),
    ]

    # Torso on the lean hinge at the waist; head and arms rigid on it, as geoms of the
    # torso body (their masses and inertias add up in it).
    torso = rider.link("torso")
    head = rider.link("head")
    torso_com = -_offset(torso.com_to_waist_m, "torso COM to waist")
    neck = torso_com + _offset(torso.com_to_neck_m, "torso COM to neck")
    lean_axis = torso_rotation.T @ np.array([1.0, 0.0, 0.0])
    # The head sits upright on the tilted torso: its frame is turned back by the tilt.
    head_rotation = _rot_y(-tilt)
    head_com = neck - head_rotation @ _offset(head.com_to_neck_m, "head COM to neck")
    head_tensor = head_rotation @ _diagonal(head.inertia_kg_m2) @ head_rotation.T
    parts += [
        f'<body name="{p}torso" pos="{_vec(waist)}" quat="{_vec(_quat_y(tilt))}">',
        f'<joint name="{p}{LEAN}" type="hinge" axis="{_vec(lean_axis)}" {_range(LEAN)}/>',
        f'<geom class="{_BODY_CLASS}" type="capsule" '
        f'fromto="0 0 0.08 {_vec(neck - [0, 0, 0.08])}" size="0.14" rgba="0.2 0.3 0.6 1"/>',
        f'<geom class="{_BODY_CLASS}" type="sphere" size="0.11" pos="{_vec(head_com)}"/>',
    ]
    upper_body = [
        _mass_part(torso.mass_kg, torso_com, _diagonal(torso.inertia_kg_m2), "torso"),
        _mass_part(head.mass_kg, head_com, head_tensor, "head"),
    ]
    for sign in (1.0, -1.0):
        arm_geom, arm_part = _arm(rider, mount, rear_radius_m, waist, torso_rotation, neck, sign)
        parts.append(arm_geom)
        upper_body.append(arm_part)
    parts += [_inertial(upper_body), "</body>"]  # torso

    # Legs: thigh on the hip hinge, telescoping lower leg on the slide, foot on the pedal.
    thigh = rider.link("upper_leg")
    shank = rider.link("lower_leg")
    foot = rider.link("foot")
    lower = _lump(
        [
            _Rod(shank.mass_kg, (1.0 - shank.com_fraction) * shank.length_m, shank.inertia_kg_m2),
            _Rod(foot.mass_kg, 0.0, foot.inertia_kg_m2),
        ]
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        hip = hip_mid + np.array([0.0, sign * half_spacing, 0.0])
        local = pedal_local[side]
        # d/dθ of R_y(θ)(0, y, z) is (z cos θ, 0, −z sin θ).
        pedal_velocity = crank_rate_rad_s * np.array(
            [local[2] * math.cos(crank_angle_rad), 0.0, -local[2] * math.sin(crank_angle_rad)]
        )
        leg = _leg(hip, pedals[side], pedal_velocity)
        qvel[f"{p}hip_{side}"] = leg.pitch_rate_rad_s
        qvel[f"{p}leg_{side}"] = leg.length_rate_m_s
        thigh_com = np.array([0.0, 0.0, -thigh.com_fraction * thigh.length_m])
        parts += [
            f'<body name="{p}thigh_{side}" pos="{_vec(hip)}" '
            f'quat="{_vec(_quat_y(leg.pitch_rad))}">',
            f'<joint name="{p}hip_{side}" type="hinge" axis="0 1 0"/>',
            _inertial(
                [_mass_part(thigh.mass_kg, thigh_com, _diagonal(thigh.inertia_kg_m2), "thigh")]
            ),
            _capsule(np.zeros(3), np.array([0.0, 0.0, -thigh.length_m]), 0.065, "0.2 0.3 0.6 1"),
            f'<body name="{p}shank_{side}" pos="0 0 {-leg.length_m!r}">',
            f'<joint name="{p}leg_{side}" type="slide" axis="0 0 -1" ref="{leg.length_m!r}"/>',
            _inertial(
                [
                    _mass_part(
                        lower.mass_kg,
                        np.array([0.0, 0.0, lower.com_z_m]),
                        _diagonal(lower.moments_kg_m2),
                        "lower leg",
                    )
                ]
            ),
            _capsule(np.zeros(3), np.array([0.0, 0.0, shank.length_m]), 0.045, "0.8 0.55 0.4 1"),
            _capsule(
                np.array([-0.06, 0.0, 0.0]), np.array([0.12, 0.0, 0.0]), 0.03, "0.1 0.1 0.1 1"
            ),
            "</body>",
            "</body>",
        ]
    return parts, qvel, pelvis_part


def _arm(
    rider: RiderParameters,
    mount: RiderMount,
    rear_radius_m: float,
    waist: FloatArray,
    torso_rotation: FloatArray,
    neck: FloatArray,
    sign: float,
) -> tuple[str, _MassPart]:
    """One arm (upper arm, forearm, hand) lumped rigidly into the torso, toward a grip.

    Returns the geom that draws it and its mass part, both in the torso's frame.
    """
    shoulder = neck + np.array([0.0, sign * SHOULDER_HALF_WIDTH_M, -SHOULDER_BELOW_NECK_M])
    grip_root = _bench_point(mount.grips_m, rear_radius_m) + np.array(
        [0.0, sign * mount.grip_half_spacing_m, 0.0]
    )
    grip = torso_rotation.T @ (grip_root - waist)
    reach = grip - shoulder
    distance = float(np.linalg.norm(reach))
    links = [rider.link(name) for name in ("upper_arm", "forearm", "hand")]
    full_length = sum(link.length_m for link in links)
    # A bent elbow shortens the shoulder-to-grip line: the links' COMs are placed along it
    # in proportion (a hand short of the grip stays short: the arm is not stretched).
    scale = min(1.0, distance / full_length)
    rods = []
    start = 0.0
    for link in links:
        rods.append(
            _Rod(
                link.mass_kg,
                -scale * (start + link.com_fraction * link.length_m),
                link.inertia_kg_m2,
            )
        )
        start += link.length_m
    arm = _lump(rods)
    rotation = _rotation_between(np.array([0.0, 0.0, -1.0]), reach)
    com = shoulder + rotation @ np.array([0.0, 0.0, arm.com_z_m])
    tensor = rotation @ _diagonal(arm.moments_kg_m2) @ rotation.T
    end = shoulder + rotation @ np.array([0.0, 0.0, -scale * full_length])
    return (
        _capsule(shoulder, end, 0.04, "0.8 0.55 0.4 1"),
        _mass_part(arm.mass_kg, com, tensor, "arm"),
    )


def rider_for(robot: RobotSpec) -> str:
    """The rider a robot's type names: ``"<rider>"`` or ``"…_<rider>"``, else the human."""
    names = rider_names()
    robot_type = robot.robot_type
    for name in names:
        if robot_type == name or robot_type.endswith(f"_{name}"):
            return name
    return DEFAULT_RIDER


class Bicycle:
    """The MuJoCo character of ``bicycle`` robots (see the module docstring).

    Args:
        bicycle: Name of the bicycle in bicycles.toml (one without a built-in rider).
        rider: Name of the rider in riders.toml for every robot; ``None`` to take it from
            each robot's type (:func:`rider_for`).
        initial_speed_m_s: Speed every bicycle starts rolling at (a bicycle at rest cannot
            balance): its free joint, wheels, crank and legs start with the velocities of
            rolling straight ahead at it.

    Raises:
        ParameterError: an unknown bicycle or rider, or a bicycle that includes its rider.
    """

    model: str = BICYCLE
    joint_names: tuple[str, ...] = BICYCLE_JOINTS
    explicit_damping: bool = True
    """No actuator force depends on velocity (plain motors) and the only damping is the
    wheels' light rolling resistance (h·b/m ≈ 1e-3 at 1 ms), so the plant may integrate a
    group of bicycles with explicit damping (:mod:`herdsman.sim_backend.articulated`): it skips a
    factorisation per step. The Whipple
    benchmark bicycle has no damping at all, for which both integrators compute the same
    step."""

    def __init__(
        self,
        *,
        bicycle: str = DEFAULT_BICYCLE,
        rider: str | None = None,
        initial_speed_m_s: float = 5.0,
    ) -> None:
        self._bicycle = load_bicycle(bicycle)
        if self._bicycle.rider_included:
            raise ParameterError(
                f"bicycle {bicycle!r} includes a rigid rider; a bicycle character needs one "
                "that carries an articulated rider"
            )
        self._rider = None if rider is None else load_rider(rider)
        if not (math.isfinite(initial_speed_m_s) and initial_speed_m_s >= 0.0):
            raise ValueError(f"initial_speed_m_s must be ≥ 0 and finite, got {initial_speed_m_s}")
        self._initial_speed_m_s = float(initial_speed_m_s)

    @property
    def bicycle(self) -> BicycleParameters:
        """The bicycle's parameters."""
        return self._bicycle

    def rider(self, robot: RobotSpec) -> RiderParameters:
        """The rider of ``robot``."""
        return self._rider if self._rider is not None else load_rider(rider_for(robot))

    def fragment(
        self,
        robot: RobotSpec,
        *,
        prefix: str,
        position_world_m: FloatArray,
        yaw_rad: float,
        rng: np.random.Generator,
        velocity_world_m_s: FloatArray | None = None,
    ) -> CharacterFragment:
        """The fragment of one bicyclist.

        Args:
            robot: The robot: its type picks the rider, its effort limits
                (``joint_effort_limits`` or ``drive_effort_limit``) bound the motors.
            prefix: Prefix of every name.
            position_world_m: (3,) ground point under the rear hub at the start (m).
            yaw_rad: Initial heading (rad).
            rng: Draws the initial crank phase, uniform in [0, 2π).
            velocity_world_m_s: (2,) horizontal velocity to start rolling with (m/s): its
                component along the heading, at least 0 (a bicycle does not roll
                backwards); None: the character's ``initial_speed_m_s``.

        Returns:
            The fragment.
        """
        limits = {
            joint: float(robot.joint_effort_limits.get(joint, robot.drive_effort_limit))
            for joint in (STEER, LEG_LEFT, LEG_RIGHT, LEAN)
        }
        return bicycle_fragment(
            self._bicycle,
            self.rider(robot),
            prefix=prefix,
            position_world_m=position_world_m,
            yaw_rad=yaw_rad,
            speed_m_s=(
                self._initial_speed_m_s
                if velocity_world_m_s is None
                else max(
                    0.0,
                    float(velocity_world_m_s[0]) * math.cos(yaw_rad)
                    + float(velocity_world_m_s[1]) * math.sin(yaw_rad),
                )
            ),
            crank_angle_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
            effort_limits=limits,
        )
