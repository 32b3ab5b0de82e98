"""The schema of a team file: what a user may write, with units, bounds and cross-field rules.

A team file (TOML) names the course the group follows, the rates of the control loop, the
navigation parameters, where robots start, the robot types, and the robots themselves, as
groups (``count`` robots of one type, named ``<group>-00``, ``<group>-01``, …) or single
robots. Every model here is frozen and forbids unknown keys; every float must be finite.
Values are checked strictly: a string is never taken for a number (``count = "10"`` is an
error, not 10).

One module per subject, each model with the rules among its own keys:

* :mod:`~herdsman.config.schema.rates` — ``[rates]``;
* :mod:`~herdsman.config.schema.course` — ``[course]``;
* :mod:`~herdsman.config.schema.navigation` — ``[navigation]``, ``[navigation.herding]``,
  ``[avoidance]``;
* :mod:`~herdsman.config.schema.obstacles` — ``[[obstacles]]``;
* :mod:`~herdsman.config.schema.herder` — ``[herder]``, ``[corral]``;
* :mod:`~herdsman.config.schema.robots` — ``[types.NAME]``, ``[[groups]]``, ``[[robots]]``,
  their limits and start poses, ``[spawn]``, ``[[faults]]``;
* :mod:`herdsman.config.hardware` — ``[[buses]]``, ``[robots.devices.<joint>]``,
  ``[hardware]``;
* :mod:`~herdsman.config.schema.team` — the team itself, the rules that relate its tables,
  and :func:`validate_team`.
"""

from __future__ import annotations

from herdsman.config.schema.course import CourseConfig
from herdsman.config.schema.herder import HERDER_POLICIES, CorralConfig, HerderConfig
from herdsman.config.schema.navigation import AvoidanceConfig, HerdingConfig, NavigationConfig
from herdsman.config.schema.obstacles import (
    MAX_OBSTACLE_POINTS,
    OBSTACLE_SHAPES,
    CharacterConfig,
    CircleObstacleConfig,
    ObstacleConfig,
    PolygonObstacleConfig,
)
from herdsman.config.schema.rates import RatesConfig
from herdsman.config.schema.robots import (
    ARTICULATED_EFFORT_JOINTS,
    ARTICULATED_SENSED_JOINTS,
    MAX_GROUP_COUNT,
    FaultConfig,
    GroupConfig,
    LimitsOverride,
    Name,
    ResolvedRobot,
    RobotConfig,
    RobotTypeConfig,
    SpawnConfig,
    StartPose,
    TypeGainsConfig,
    expanded_name_width,
)
from herdsman.config.schema.team import TeamConfig, validate_team

__all__ = [
    "ARTICULATED_EFFORT_JOINTS",
    "ARTICULATED_SENSED_JOINTS",
    "HERDER_POLICIES",
    "MAX_GROUP_COUNT",
    "MAX_OBSTACLE_POINTS",
    "OBSTACLE_SHAPES",
    "AvoidanceConfig",
    "CharacterConfig",
    "CircleObstacleConfig",
    "CorralConfig",
    "CourseConfig",
    "FaultConfig",
    "GroupConfig",
    "HerderConfig",
    "HerdingConfig",
    "LimitsOverride",
    "Name",
    "NavigationConfig",
    "ObstacleConfig",
    "PolygonObstacleConfig",
    "RatesConfig",
    "ResolvedRobot",
    "RobotConfig",
    "RobotTypeConfig",
    "SpawnConfig",
    "StartPose",
    "TeamConfig",
    "TypeGainsConfig",
    "expanded_name_width",
    "validate_team",
]
