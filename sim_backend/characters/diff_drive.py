"""A differential-drive base on MuJoCo: a chassis, two driven hinge wheels, two ball casters.

Geometry comes from the robot's spec: wheel radius ``r``, track ``b``, footprint radius
``R`` and mass ``m``.

* **Root frame** ``{prefix}root``: the footprint frame (as ROS's ``base_footprint``), on the
  ground midway between the wheel contacts, x forward, z up. The plant reports its pose,
  so a robot standing on ``position_world_m`` reads that position back.
* **Chassis**: a disc of radius ``R`` (the footprint, so robots bump where their footprints
  touch) and thickness ``0.6 r`` centred at axle height; it carries ``0.86 m``, with its
  centre of mass :data:`CASTER_LOAD_FRACTION` of the way from the axle to the rear caster,
  so the wheels carry most of the weight (traction) and the caster the rest. It collides
  with other robots (and the ground, if it ever tips over).
* **Wheels** ``{prefix}wheel_left`` / ``wheel_right``: hinges about the body y axis at
  ``(0, ±b/2, r)``, so a positive wheel speed ω drives forward at ``ω r``; each wheel is a
  cylinder of radius ``r``, width ``0.1 b``, mass ``0.05 m``, and is the only geom with
  friction on the ground.
* **Casters**: frictionless spheres of ``0.02 m`` each (``condim = 1`` with priority over
  the ground): a rear caster at ``−0.7 R`` on the ground, and a front anti-tip skid at
  ``+0.7 R`` held :data:`SKID_CLEARANCE_FRACTION` ``r`` above it, which touches only when
  hard braking pitches the base forward. Neither can steer the base.

Actuators per wheel (see :mod:`herdsman.sim_backend.characters.base`):

* ``{prefix}wheel_*`` — a motor: ``ctrl`` is the wheel torque (N·m), within the spec's
  effort limit (EFFORT mode);
* ``{prefix}wheel_*__velocity`` — a velocity servo: ``ctrl`` is the goal wheel speed
  (rad/s). Its activation follows the goal through MuJoCo's exact first-order filter with
  the robot's ``motor_time_constant_s`` τ, ``a ← a + (ω* − a)(1 − e^(−dt/τ))`` (the same
  motor lag as the reduced-order plant), and its torque ``k_v (a − ω)`` is clipped to the
  effort limit. ``k_v = 5 I / τ`` with ``I = m r² / 2`` the share of the robot's mass one
  wheel accelerates, so the servo is five times faster than the lag it follows. The plant
  switches the servo's gain off in EFFORT mode and uses it with goal 0 as the brake of a
  disabled wheel.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, RobotSpec
from herdsman.controller.robot_models import (
    DIFF_DRIVE,
    WHEEL_LEFT,
    WHEEL_RIGHT,
    wheel_speed_limit_rad_s,
)
from herdsman.sim_backend.articulated_mjcf import attr_vector, quaternion_from_yaw
from herdsman.sim_backend.characters.base import (
    COLLISION_GROUND,
    COLLISION_ROBOT,
    VELOCITY_ACTUATOR_SUFFIX,
    CharacterFragment,
)

CHASSIS_MASS_FRACTION: Final = 0.86
WHEEL_MASS_FRACTION: Final = 0.05
CASTER_MASS_FRACTION: Final = 0.02
CASTER_LOAD_FRACTION: Final = 0.15
"""Share of the weight on the rear caster: the chassis' centre of mass is this far from
the axle toward it. With 85 % on the wheels they can use their full torque (friction 1.0)."""
SKID_CLEARANCE_FRACTION: Final = 0.1
"""Height of the front anti-tip skid above the ground, as a fraction of the wheel radius."""
SERVO_SPEEDUP: Final = 5.0
"""How much faster the wheel's velocity servo is than the motor lag it follows."""
WHEEL_FRICTION: Final = (1.0, 0.005, 0.0001)
"""Sliding, torsional, rolling friction of a rubber wheel on a hard floor."""


class DiffDrive:
    """The MuJoCo character of ``diff_drive`` robots (see the module docstring)."""

    model: str = DIFF_DRIVE
    joint_names: tuple[str, ...] = (WHEEL_LEFT, WHEEL_RIGHT)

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
        """The fragment of one differential-drive robot.

        Args:
            robot: The robot: wheel radius, track width, footprint radius, mass, motor time
                constant and effort limit are used.
            prefix: Prefix of every name.
            position_world_m: (3,) ground point it stands on (m).
            yaw_rad: Initial heading (rad).
            rng: Unused: the base has no random parameters.
            velocity_world_m_s: (2,) horizontal velocity to start rolling with: its
                component along the heading, the wheels turning to match (m/s); None: at
                rest.

        Returns:
            The fragment.
        """
        del rng  # the geometry is fully given by the spec
        r = robot.wheel_radius_m
        half_track = robot.track_width_m / 2.0
        footprint = robot.radius_m
        mass = robot.mass_kg
        wheel_half_width = 0.05 * robot.track_width_m
        caster_radius = 0.3 * r
        caster_x = 0.7 * footprint
        chassis_half_height = 0.3 * r
        wheel_mass = WHEEL_MASS_FRACTION * mass
        chassis_mass = CHASSIS_MASS_FRACTION * mass
        caster_mass = CASTER_MASS_FRACTION * mass
        quat = quaternion_from_yaw(yaw_rad)
        friction = attr_vector(WHEEL_FRICTION)
        limit = robot.drive_effort_limit
        tau = robot.motor_time_constant_s
        inertia = mass * r * r / 2.0
        kv = SERVO_SPEEDUP * inertia / tau
        speed_limit = wheel_speed_limit_rad_s(robot)

        wheels = []
        actuators = []
        for name, side in ((WHEEL_LEFT, 1.0), (WHEEL_RIGHT, -1.0)):
            joint = f"{prefix}{name}"
            wheels.append(
                f'<body name="{joint}_link" pos="0 {side * half_track!r} {r!r}">'
                f'<joint name="{joint}" type="hinge" axis="0 1 0" damping="0"/>'
                f'<geom type="cylinder" size="{r!r} {wheel_half_width!r}" zaxis="0 1 0" '
                f'mass="{wheel_mass!r}" friction="{friction}" '
                f'contype="{COLLISION_GROUND}" conaffinity="{COLLISION_GROUND}"/>'
                "</body>"
            )
            actuators.append(
                f'<motor name="{joint}" joint="{joint}" gear="1" '
                f'ctrlrange="{-limit!r} {limit!r}" forcerange="{-limit!r} {limit!r}"/>'
            )
            actuators.append(
                f'<general name="{joint}{VELOCITY_ACTUATOR_SUFFIX}" joint="{joint}" '
                f'dyntype="filterexact" dynprm="{tau!r}" gaintype="fixed" gainprm="{kv!r}" '
                f'biastype="affine" biasprm="0 0 {-kv!r}" '
                f'ctrlrange="{-speed_limit!r} {speed_limit!r}" '
                f'forcerange="{-limit!r} {limit!r}"/>'
            )
        casters = "".join(
            f'<geom type="sphere" size="{caster_radius!r}" '
            f'pos="{x!r} 0 {caster_radius + lift!r}" condim="1" '
            f'priority="1" friction="0 0 0" '
            f'contype="{COLLISION_GROUND}" conaffinity="{COLLISION_GROUND}"/>'
            for x, lift in ((-caster_x, 0.0), (caster_x, SKID_CLEARANCE_FRACTION * r))
        )
        # A disc's inertia about its centre of mass: the chassis carries the base's mass.
        com_x = -CASTER_LOAD_FRACTION * caster_x
        disc_ixx = chassis_mass * (3.0 * footprint**2 + (2.0 * chassis_half_height) ** 2) / 12.0
        disc_izz = chassis_mass * footprint**2 / 2.0
        worldbody = (
            f'<body name="{prefix}root" pos="{attr_vector(position_world_m)}" '
            f'quat="{attr_vector(quat)}">'
            "<freejoint/>"
            # Explicit inertia: the chassis and casters, centre of mass behind the axle.
            f'<inertial pos="{com_x!r} 0 {r!r}" mass="{chassis_mass + 2.0 * caster_mass!r}" '
            f'diaginertia="{disc_ixx!r} {disc_ixx!r} {disc_izz!r}"/>'
            f'<geom type="cylinder" size="{footprint!r} {chassis_half_height!r}" '
            f'pos="0 0 {r!r}" contype="{COLLISION_ROBOT}" conaffinity="{COLLISION_ROBOT}"/>'
            f"{casters}{''.join(wheels)}"
            "</body>"
        )
        qvel: dict[str, float] = {}
        if velocity_world_m_s is not None:
            speed = float(velocity_world_m_s[0]) * math.cos(yaw_rad) + float(
                velocity_world_m_s[1]
            ) * math.sin(yaw_rad)
            qvel = {f"{prefix}root:0": speed * math.cos(yaw_rad)}
            qvel[f"{prefix}root:1"] = speed * math.sin(yaw_rad)
            for name in (WHEEL_LEFT, WHEEL_RIGHT):
                qvel[f"{prefix}{name}"] = speed / r
        return CharacterFragment(
            worldbody_xml=worldbody, actuator_xml="".join(actuators), initial_qvel=qvel
        )
