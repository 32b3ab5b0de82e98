"""Team files: their schema, their loader, and the teams, courses and robot types shipped.

A team file is TOML. Load one with :func:`load_team`; every problem in it (a typo in a key,
a wrong type, a rule broken across fields) is reported at once in one :class:`ConfigError`
that names the file, the group or robot, and the key, and says what is allowed::

    >>> from herdsman.config import load_team, default_team_path
    >>> team = load_team(default_team_path())
    >>> [robot.name for robot in team.resolved_robots()][:3]
    ['herd-00', 'herd-01', 'herd-02']

Exception tree::

    ConfigError (Exception)     a file cannot be read, is not TOML, or breaks the schema

This package imports nothing else from herdsman: the controller depends on it, never the
reverse.
"""

from __future__ import annotations

if __name__ != "herdsman.config":
    # The folder is installed as herdsman.config; imported under its folder name it would be a
    # second copy with its own state, and a generic top-level name that shadows others.
    raise ImportError(f"import herdsman.config, not {__name__} (pip install -e . first)")

from herdsman.config.errors import ConfigError, Problem
from herdsman.config.hardware import BusProtocol
from herdsman.config.loader import (
    default_team_path,
    load_course,
    load_team,
    shipped_courses,
    shipped_robot_types,
    shipped_teams,
    team_from_dict,
)
from herdsman.config.schema import (
    CourseConfig,
    FaultConfig,
    GroupConfig,
    LimitsOverride,
    NavigationConfig,
    RatesConfig,
    ResolvedRobot,
    RobotConfig,
    RobotTypeConfig,
    SpawnConfig,
    StartPose,
    TeamConfig,
    TypeGainsConfig,
)

__all__ = [
    "BusProtocol",
    "ConfigError",
    "CourseConfig",
    "FaultConfig",
    "GroupConfig",
    "LimitsOverride",
    "NavigationConfig",
    "Problem",
    "RatesConfig",
    "ResolvedRobot",
    "RobotConfig",
    "RobotTypeConfig",
    "SpawnConfig",
    "StartPose",
    "TeamConfig",
    "TypeGainsConfig",
    "default_team_path",
    "load_course",
    "load_team",
    "shipped_courses",
    "shipped_robot_types",
    "shipped_teams",
    "team_from_dict",
]
