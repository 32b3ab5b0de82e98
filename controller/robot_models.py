"""Joint layouts of the kinematic models herdsman drives, and the spec builder.

A robot type in the team file names a *model*; the model fixes which joints the robot has,
so the plant backends and the locomotion controllers agree on them:

=============  ==============================  =========  ===============================
model          joints (in order)               kind       accepted modes
=============  ==============================  =========  ===============================
diff_drive     ``wheel_left``, ``wheel_right``  revolute   velocity (rad/s), effort (N·m)
point_mass     ``drive_x``, ``drive_y``         prismatic  velocity (m/s), effort (N)
hopper         ``hip_roll``, ``hip_pitch``      revolute   effort (N·m)
               ``leg``                          prismatic  effort (N): thrust along the leg
               ``yaw_wheel``                    revolute   effort (N·m): body reaction wheel
bicycle        ``steer``                        revolute   effort (N·m)
               ``crank``                        revolute   none: sensed only
               ``leg_left``, ``leg_right``      prismatic  effort (N): pedal force of a leg
               ``lean``                         revolute   effort (N·m): rider's torso lean
=============  ==============================  =========  ===============================

A point mass's two "joints" are the world-frame x and y components of its drive.

The articulated models (``hopper``, ``bicycle``) are simulated on MuJoCo
(:mod:`herdsman.sim_backend.articulated`): their joints take efforts only, computed by the joint
controller (:mod:`herdsman.controller.joint`) from the locomotion's targets. Their limits:

* effort: ``RobotSpec.joint_effort_limits[name]`` if given, else ``drive_effort_limit``;
* velocity: 0, because none of them accepts a velocity goal;
* position: the joint's travel (:data:`JOINT_TRAVEL`), for reference (no joint accepts
  a position goal, so the safety filter never uses it).

The hopper's ``leg`` position is the leg length from the hip to the foot centre (m), so a
controller reads the leg length directly. Its ``yaw_wheel`` is a reaction wheel about the
body's vertical axis, not part of the 2-DoF hip: navigation takes every robot's yaw as its
heading (its speed is scaled by the cosine of the heading error), so a hopper must face
where it hops, and a hip with roll and pitch only cannot turn the body (Raibert's 3D
machine let its yaw drift). The bicycle's ``crank`` accepts no command at all
(the rider's legs drive it through the pedals): the safety filter always disables it, and
its position and velocity are the crank angle (rad) and speed (rad/s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import CommandMode, JointKind, JointSpec, PlantSpec, RobotSpec

DIFF_DRIVE: Final = "diff_drive"
POINT_MASS: Final = "point_mass"
HOPPER: Final = "hopper"
BICYCLE: Final = "bicycle"
MODELS: Final = (DIFF_DRIVE, POINT_MASS, HOPPER, BICYCLE)

WHEEL_LEFT: Final = "wheel_left"
WHEEL_RIGHT: Final = "wheel_right"
DRIVE_X: Final = "drive_x"
DRIVE_Y: Final = "drive_y"

HIP_ROLL: Final = "hip_roll"
HIP_PITCH: Final = "hip_pitch"
LEG: Final = "leg"
YAW_WHEEL: Final = "yaw_wheel"

STEER: Final = "steer"
CRANK: Final = "crank"
LEG_LEFT: Final = "leg_left"
LEG_RIGHT: Final = "leg_right"
LEAN: Final = "lean"

_EFFORT: Final = frozenset({CommandMode.EFFORT})
_SENSED: Final[frozenset[CommandMode]] = frozenset()

JointLayout = tuple[tuple[str, JointKind, frozenset[CommandMode]], ...]
"""Joints of one model in spec order: (name, kind, accepted modes) each."""

ARTICULATED_JOINTS: Final[Mapping[str, JointLayout]] = {
    HOPPER: (
        (HIP_ROLL, JointKind.REVOLUTE, _EFFORT),
        (HIP_PITCH, JointKind.REVOLUTE, _EFFORT),
        (LEG, JointKind.PRISMATIC, _EFFORT),
        (YAW_WHEEL, JointKind.REVOLUTE, _EFFORT),
    ),
    BICYCLE: (
        (STEER, JointKind.REVOLUTE, _EFFORT),
        (CRANK, JointKind.REVOLUTE, _SENSED),
        (LEG_LEFT, JointKind.PRISMATIC, _EFFORT),
        (LEG_RIGHT, JointKind.PRISMATIC, _EFFORT),
        (LEAN, JointKind.REVOLUTE, _EFFORT),
    ),
}
"""Joints of each articulated model, in spec order: name, kind and accepted modes."""

JOINT_TRAVEL: Final[Mapping[str, Mapping[str, tuple[float, float]]]] = {
    HOPPER: {
        # Hip travel of ±0.6 rad (±34°) covers the foot placements of running at 2 m/s;
        # the leg's length runs from fully retracted to fully extended (see
        # sim_backend.characters.hopper for the geometry).
        HIP_ROLL: (-0.6, 0.6),
        HIP_PITCH: (-0.6, 0.6),
        LEG: (0.35, 0.55),
        YAW_WHEEL: (-math.inf, math.inf),
    },
    BICYCLE: {
        STEER: (-1.2, 1.2),
        CRANK: (-math.inf, math.inf),
        LEG_LEFT: (-math.inf, math.inf),
        LEG_RIGHT: (-math.inf, math.inf),
        LEAN: (-0.6, 0.6),
    },
}
"""Travel of each articulated joint (rad or m), reported as its position limits."""


def model_joint_names(model: str) -> tuple[str, ...]:
    """Names of the joints of ``model``, in spec order.

    Raises:
        ValueError: the model is not one of :data:`MODELS`.
    """
    if model == DIFF_DRIVE:
        return (WHEEL_LEFT, WHEEL_RIGHT)
    if model == POINT_MASS:
        return (DRIVE_X, DRIVE_Y)
    if model in ARTICULATED_JOINTS:
        return tuple(name for name, _, _ in ARTICULATED_JOINTS[model])
    raise ValueError(f"unknown model {model!r}; known: {MODELS}")


def wheel_speed_limit_rad_s(robot: RobotSpec) -> float:
    """Fastest wheel speed a differential-drive robot needs: full speed while turning fully."""
    limits = robot.limits
    rim_speed_m_s = limits.max_speed_m_s + limits.max_turn_rate_rad_s * robot.track_width_m / 2
    return rim_speed_m_s / robot.wheel_radius_m


def joints_for(robot: RobotSpec, robot_index: int) -> list[JointSpec]:
    """The joints of one robot, given its model.

    Args:
        robot: The robot.
        robot_index: Its index in the group.

    Raises:
        ValueError: the model is not one of :data:`MODELS`.
        SpecError: ``joint_effort_limits`` names a joint the model does not have, or one
            that accepts no effort.
    """
    _check_effort_limits(robot)
    if robot.model in ARTICULATED_JOINTS:
        return _articulated_joints(robot, robot_index)
    if robot.model == DIFF_DRIVE:
        wheel_modes = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})
        velocity_limit = wheel_speed_limit_rad_s(robot)
        return [
            JointSpec(
                name=name,
                robot_index=robot_index,
                kind=JointKind.REVOLUTE,
                modes=wheel_modes,
                velocity_limit=velocity_limit,
                effort_limit=robot.drive_effort_limit,
            )
            for name in (WHEEL_LEFT, WHEEL_RIGHT)
        ]
    if robot.model == POINT_MASS:
        drive_modes = frozenset({CommandMode.VELOCITY, CommandMode.EFFORT})
        return [
            JointSpec(
                name=name,
                robot_index=robot_index,
                kind=JointKind.PRISMATIC,
                modes=drive_modes,
                velocity_limit=robot.limits.max_speed_m_s,
                effort_limit=robot.drive_effort_limit,
            )
            for name in (DRIVE_X, DRIVE_Y)
        ]
    raise ValueError(f"robot {robot.name!r}: unknown model {robot.model!r}; known: {MODELS}")


def _check_effort_limits(robot: RobotSpec) -> None:
    if not robot.joint_effort_limits:
        return
    layout = ARTICULATED_JOINTS.get(robot.model)
    if layout is None:
        raise SpecError(
            f"robot {robot.name!r}: joint_effort_limits is for articulated models "
            f"({', '.join(ARTICULATED_JOINTS)}); a {robot.model!r} robot uses drive_effort_limit"
        )
    effort_joints = [name for name, _, modes in layout if CommandMode.EFFORT in modes]
    names = [name for name, _, _ in layout]
    for joint in robot.joint_effort_limits:
        if joint not in effort_joints:
            what = "has no joint" if joint not in names else "takes no effort on joint"
            raise SpecError(
                f"robot {robot.name!r}: joint_effort_limits: model {robot.model!r} {what} "
                f"{joint!r}; effort joints: {', '.join(effort_joints)}"
            )


def _effort_limit(robot: RobotSpec, joint: str) -> float:
    return float(robot.joint_effort_limits.get(joint, robot.drive_effort_limit))


def _articulated_joints(robot: RobotSpec, robot_index: int) -> list[JointSpec]:
    travel = JOINT_TRAVEL[robot.model]
    joints = []
    for name, kind, modes in ARTICULATED_JOINTS[robot.model]:
        low, high = travel[name]
        joints.append(
            JointSpec(
                name=name,
                robot_index=robot_index,
                kind=kind,
                modes=modes,
                velocity_limit=0.0,
                effort_limit=_effort_limit(robot, name) if modes else 0.0,
                position_min=low,
                position_max=high,
            )
        )
    return joints


def build_spec(robots: Sequence[RobotSpec]) -> PlantSpec:
    """Lay out every robot's joints, in robot order, and return the checked spec."""
    joints: list[JointSpec] = []
    for index, robot in enumerate(robots):
        joints.extend(joints_for(robot, index))
    return PlantSpec.build(robots, joints)
