"""Raibert's 3D one-legged hopper as a MuJoCo character.

Structure (names are prefixed with the robot's ``prefix``)::

    root (free)  the body; its origin is the hip, at the body's centre of mass
    ├── yaw_wheel_link   hinge ``yaw_wheel`` about the body z axis: a reaction wheel
    └── leg_upper        hinges ``hip_roll`` (about body x), then ``hip_pitch`` (about the
        │                rolled y axis): the 2-DoF hip gimbal; the thrust actuator housing
        └── leg_lower    slide ``leg`` along the leg axis, position = leg length from the
                         hip to the foot centre; a passive spring pushes it out to the
                         stop at full extension; the foot sphere touches the ground

As in Raibert's machine (M. H. Raibert, *Legged Robots That Balance*, MIT Press 1986,
ch. 3–4; Raibert, Brown & Chepponis, "Experiments in balance with a 3D one-legged hopping
machine", IJRR 3(2), 1984) the hip sits at the body's centre of mass, the leg is light
compared with the body, and the leg is a spring in series with a thrust actuator: the
spring stores the landing energy, the actuator adds thrust while the leg extends.

Parameters (SI). Raibert's tables are not reproduced here; the values are **chosen** on the
scale of his 3D machine (about 17 kg, leg about half a metre, stance about 0.2 s) and for
what a controller at 500 Hz on a 1 ms physics step needs:

=================================  =======================================================
total mass                          ``robot.mass_kg`` (the shipped type: 17 kg)
leg, upper (actuator housing)       1.0 kg, capsule (r 0.03 m) from the hip 0.25 m down
leg, lower (rod and foot)           0.35 kg: rod (capsule, r 0.015 m, 0.25 m up from the
                                    foot) and 0.1 kg in the foot sphere of radius 0.03 m,
                                    friction 1.0
reaction wheel                      0.5 kg, 0.02 kg·m² about the body z axis
body                                the rest (15.15 kg); inertia 1.0, 1.0, 0.5 kg·m² about
                                    its centre of mass (roll, pitch, yaw): a body a little
                                    wider than it is tall, heavy enough that the leg's
                                    swing in flight tilts it little
leg length (hip to foot centre)     0.35 m (stop) … 0.55 m (full extension, stop)
leg spring                          4000 N/m, rest length 0.56 m: a 40 N preload holds the
                                    leg on its stop in flight; with ~16 kg sprung the
                                    stance lasts π√(m/k) ≈ 0.2 s
leg damping                         8 N·s/m (the losses that thrust makes up every hop)
actuators                           first-order lag ``robot.motor_time_constant_s`` on
                                    every effort; limits from the spec
start                               standing on its ground point with the leg fully
                                    extended and the foot :data:`DROP_HEIGHT_M` up: every
                                    hopper starts by landing
=================================  =======================================================

Collisions: the foot touches the ground (and other feet); the body is a sphere of the
robot's footprint radius that touches other robots' bodies and the ground (only if the
hopper falls). The leg links carry mass only, given as ``<inertial>`` elements: those of a
capsule (the upper leg, radius :data:`UPPER_LEG_RADIUS_M`; the lower leg's rod, radius
:data:`ROD_RADIUS_M`) and, for the lower leg, of the foot sphere with it, computed as
MuJoCo's compiler computes them from geoms (:func:`capsule_inertia`). They were
non-colliding capsule geoms, which gave the same bodies to the last bit but cost 4 % of the
physics time of 105 hoppers: MuJoCo places every geom in every step.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, RobotSpec
from herdsman.controller.robot_models import HIP_PITCH, HIP_ROLL, HOPPER, LEG, YAW_WHEEL
from herdsman.sim_backend.articulated_mjcf import attr_vector, quaternion_from_yaw
from herdsman.sim_backend.characters.base import (
    COLLISION_GROUND,
    COLLISION_ROBOT,
    CharacterFragment,
)

LEG_MAX_LENGTH_M: Final = 0.55
"""Hip to foot centre at full extension (the leg's outer stop)."""
LEG_MIN_LENGTH_M: Final = 0.35
"""Hip to foot centre fully compressed (the inner stop)."""
FOOT_RADIUS_M: Final = 0.03
SPRING_STIFFNESS_N_M: Final = 4000.0
SPRING_REST_LENGTH_M: Final = 0.56
"""Beyond the outer stop, so the spring holds the leg on it in flight with a 40 N preload."""
LEG_DAMPING_N_S_M: Final = 8.0
UPPER_LEG_MASS_KG: Final = 1.0
UPPER_LEG_LENGTH_M: Final = 0.25
UPPER_LEG_RADIUS_M: Final = 0.03
ROD_RADIUS_M: Final = 0.015
"""Radius of the lower leg's rod, which runs from the foot 0.25 m up the leg."""
LOWER_LEG_MASS_KG: Final = 0.35
FOOT_MASS_KG: Final = 0.1
"""Part of the lower leg's mass that sits in the foot."""
WHEEL_MASS_KG: Final = 0.5
WHEEL_INERTIA_KG_M2: Final = 0.02
BODY_INERTIA_KG_M2: Final = (1.0, 1.0, 0.5)
DROP_HEIGHT_M: Final = 0.05
FOOT_FRICTION: Final = (1.0, 0.005, 0.0001)
FOOT_CONTACT_TIME_S: Final = 0.005
"""Time constant of the foot's soft contact. MuJoCo scales a contact's stiffness with the
effective mass it sees, which for a light foot under a heavy body is small: at the default
0.02 s the foot sank 17 mm under the landing load; at 0.005 s (still > 2 physics steps of
2 ms, MuJoCo's stability bound) about 1 mm."""
LEG_MASS_KG: Final = UPPER_LEG_MASS_KG + LOWER_LEG_MASS_KG + WHEEL_MASS_KG
"""Everything but the body; a hopper's ``mass_kg`` must exceed it."""


def capsule_inertia(mass_kg: float, radius_m: float, length_m: float) -> tuple[float, float]:
    """Moments of inertia of a solid capsule about its centre, as MuJoCo computes them.

    The capsule is a cylinder of length ``length_m`` with two hemispherical caps, of
    uniform density; the cap term is a whole sphere's plus its offset from the centre
    (MuJoCo's ``mjCGeom`` inertia of ``type="capsule"``; checked against the compiled
    geom in ``tests/characters/test_hopper_character.py``).

    Args:
        mass_kg: Total mass (kg).
        radius_m: Radius (m).
        length_m: Length of the cylindrical part (m).

    Returns:
        ``(across, along)``: about an axis across the capsule, and about its own axis
        (kg·m²).
    """
    cylinder_volume = np.pi * radius_m**2 * length_m
    sphere_volume = 4.0 / 3.0 * np.pi * radius_m**3
    density = mass_kg / (cylinder_volume + sphere_volume)
    cylinder_kg, sphere_kg = density * cylinder_volume, density * sphere_volume
    across = cylinder_kg * (length_m**2 / 12.0 + radius_m**2 / 4.0) + sphere_kg * (
        2.0 * radius_m**2 / 5.0 + length_m**2 / 4.0 + 3.0 * length_m * radius_m / 8.0
    )
    along = cylinder_kg * radius_m**2 / 2.0 + sphere_kg * 2.0 * radius_m**2 / 5.0
    return float(across), float(along)


def _leg_inertials() -> tuple[str, str]:
    """``<inertial>`` elements of the upper leg and of the lower leg (rod and foot)."""
    upper_across, upper_along = capsule_inertia(
        UPPER_LEG_MASS_KG, UPPER_LEG_RADIUS_M, UPPER_LEG_LENGTH_M
    )
    upper = (
        f'<inertial pos="0 0 {-UPPER_LEG_LENGTH_M / 2.0!r}" mass="{UPPER_LEG_MASS_KG!r}" '
        f'diaginertia="{attr_vector((upper_across, upper_across, upper_along))}"/>'
    )
    # The rod's centre is half its length above the foot's; both lie on the leg axis, so
    # the principal axes stay the link's and the parallel-axis terms are across only.
    rod_kg = LOWER_LEG_MASS_KG - FOOT_MASS_KG
    rod_across, rod_along = capsule_inertia(rod_kg, ROD_RADIUS_M, UPPER_LEG_LENGTH_M)
    foot_moment = 2.0 / 5.0 * FOOT_MASS_KG * FOOT_RADIUS_M**2
    rod_z = UPPER_LEG_LENGTH_M / 2.0
    centre_z = rod_kg * rod_z / LOWER_LEG_MASS_KG
    across = (
        rod_across + rod_kg * (rod_z - centre_z) ** 2 + foot_moment + FOOT_MASS_KG * centre_z**2
    )
    lower = (
        f'<inertial pos="0 0 {centre_z!r}" mass="{LOWER_LEG_MASS_KG!r}" '
        f'diaginertia="{attr_vector((across, across, rod_along + foot_moment))}"/>'
    )
    return upper, lower


def standing_hip_height_m() -> float:
    """Hip height above the ground when the leg stands fully extended (m)."""
    return LEG_MAX_LENGTH_M + FOOT_RADIUS_M


class Hopper:
    """The MuJoCo character of ``hopper`` robots (see the module docstring)."""

    model: str = HOPPER
    joint_names: tuple[str, ...] = (HIP_ROLL, HIP_PITCH, LEG, YAW_WHEEL)
    explicit_damping: bool = True
    """No actuator force depends on velocity and the leg's damper is light (h·b/m ≈ 0.02 at
    1 ms), so the plant may integrate a group of hoppers with explicit damping
    (:mod:`herdsman.sim_backend.articulated`)."""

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
        """The fragment of one hopper.

        Args:
            robot: The robot: ``mass_kg`` (> :data:`LEG_MASS_KG` + 1), ``radius_m``,
                ``motor_time_constant_s`` and the joints' effort limits are used.
            prefix: Prefix of every name.
            position_world_m: (3,) ground point it lands on (m).
            yaw_rad: Initial heading (rad).
            rng: Unused: every hopper is built the same.
            velocity_world_m_s: (2,) horizontal velocity of the body as it drops toward
                its landing point (m/s); None: it drops straight down.

        Returns:
            The fragment.

        Raises:
            ValueError: ``mass_kg`` leaves less than 1 kg for the body.
        """
        del rng  # the hopper has no random parameters; perturb the setup instead
        body_mass = robot.mass_kg - LEG_MASS_KG
        if body_mass < 1.0:
            raise ValueError(
                f"robot {robot.name!r}: a hopper needs mass_kg > {LEG_MASS_KG + 1.0} "
                f"(the leg and wheel weigh {LEG_MASS_KG} kg), got {robot.mass_kg}"
            )
        hip = np.asarray(position_world_m, dtype=np.float64).copy()
        hip[2] += standing_hip_height_m() + DROP_HEIGHT_M
        tau = robot.motor_time_constant_s

        def limit(joint: str) -> float:
            return float(robot.joint_effort_limits.get(joint, robot.drive_effort_limit))

        ground = f'contype="{COLLISION_GROUND}" conaffinity="{COLLISION_GROUND}"'
        upper_inertial, lower_inertial = _leg_inertials()
        worldbody = (
            f'<body name="{prefix}root" pos="{attr_vector(hip)}" '
            f'quat="{attr_vector(quaternion_from_yaw(yaw_rad))}">'
            "<freejoint/>"
            f'<inertial pos="0 0 0" mass="{body_mass!r}" '
            f'diaginertia="{attr_vector(BODY_INERTIA_KG_M2)}"/>'
            f'<geom type="sphere" size="{robot.radius_m!r}" '
            f'contype="{COLLISION_ROBOT}" conaffinity="{COLLISION_ROBOT}"/>'
            f'<body name="{prefix}yaw_wheel_link" pos="0 0 0">'
            f'<joint name="{prefix}{YAW_WHEEL}" type="hinge" axis="0 0 1"/>'
            f'<inertial pos="0 0 0" mass="{WHEEL_MASS_KG!r}" diaginertia="'
            f'{WHEEL_INERTIA_KG_M2 / 2!r} {WHEEL_INERTIA_KG_M2 / 2!r} {WHEEL_INERTIA_KG_M2!r}"/>'
            "</body>"
            f'<body name="{prefix}leg_upper" pos="0 0 0">'
            f'<joint name="{prefix}{HIP_ROLL}" type="hinge" axis="1 0 0" range="-0.6 0.6"/>'
            f'<joint name="{prefix}{HIP_PITCH}" type="hinge" axis="0 1 0" range="-0.6 0.6"/>'
            f"{upper_inertial}"
            f'<body name="{prefix}leg_lower" pos="0 0 {-LEG_MAX_LENGTH_M!r}">'
            f'<joint name="{prefix}{LEG}" type="slide" axis="0 0 -1" '
            f'ref="{LEG_MAX_LENGTH_M!r}" range="{LEG_MIN_LENGTH_M!r} {LEG_MAX_LENGTH_M!r}" '
            f'stiffness="{SPRING_STIFFNESS_N_M!r}" springref="{SPRING_REST_LENGTH_M!r}" '
            f'damping="{LEG_DAMPING_N_S_M!r}"/>'
            f"{lower_inertial}"
            f'<geom type="sphere" size="{FOOT_RADIUS_M!r}" '
            f'friction="{attr_vector(FOOT_FRICTION)}" solref="{FOOT_CONTACT_TIME_S!r} 1" '
            f"{ground}/>"
            "</body></body></body>"
        )
        actuators = "".join(
            f'<general name="{prefix}{joint}" joint="{prefix}{joint}" dyntype="filterexact" '
            f'dynprm="{tau!r}" gainprm="1" ctrlrange="{-limit(joint)!r} {limit(joint)!r}" '
            f'forcerange="{-limit(joint)!r} {limit(joint)!r}"/>'
            for joint in self.joint_names
        )
        qvel: dict[str, float] = {}
        if velocity_world_m_s is not None:
            # The free joint's first two velocities: the body's horizontal world velocity.
            qvel = {f"{prefix}root:0": float(velocity_world_m_s[0])}
            qvel[f"{prefix}root:1"] = float(velocity_world_m_s[1])
        return CharacterFragment(worldbody_xml=worldbody, actuator_xml=actuators, initial_qvel=qvel)
