"""A whole team file: the team model, the rules that span its tables, and its validation.

A team file (TOML) names the course the group follows, the rates of the control loop, the
navigation parameters, where robots start, the robot types, the robots themselves, the
obstacles, and for robots driven by real devices the buses and safety settings. Each table
has its model beside its subject (:mod:`~herdsman.config.schema.course`,
:mod:`~herdsman.config.schema.robots`, :mod:`herdsman.config.hardware`, …), with the rules
among its own keys; :class:`TeamConfig` checks the rules that relate tables to each other.

The loader (:mod:`herdsman.config.loader`) reads the file, resolves ``course = { file = … }``
and merges the shipped robot types before these models see the data; :func:`validate_team`
turns pydantic's errors into a :class:`~herdsman.config.errors.ConfigError` that names the
file, the group or robot, and the key.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pydantic import BaseModel, Field, PrivateAttr, ValidationError, model_validator
from pydantic_core import ErrorDetails

from herdsman.config._messages import (
    Loc,
    quote_name,
    rule_error,
    suggestion,
    toml_key,
    translate,
    unknown_key_message,
)
from herdsman.config._model import ConfigModel
from herdsman.config.errors import ConfigError, Problem
from herdsman.config.hardware import (
    DEVICE_ID_RANGES,
    BusConfig,
    HardwareConfig,
)
from herdsman.config.schema.course import COURSE_FORMS, CourseConfig
from herdsman.config.schema.herder import CorralConfig, HerderConfig
from herdsman.config.schema.navigation import AvoidanceConfig, NavigationConfig
from herdsman.config.schema.obstacles import OBSTACLE_SHAPES, ObstacleConfig, obstacle_message
from herdsman.config.schema.rates import RatesConfig
from herdsman.config.schema.robots import (
    FaultConfig,
    GroupConfig,
    LimitsOverride,
    Name,
    ResolvedRobot,
    RobotConfig,
    RobotTypeConfig,
    SpawnConfig,
    expanded_name_width,
)
from herdsman.config.schema.tuning import TuningConfig

__all__ = ["TeamConfig", "place_in_team", "validate_team"]


class TeamConfig(ConfigModel):
    """A whole team: course, rates, navigation, spawn rows, robot types and robots.

    Build one with :func:`herdsman.config.load_team` (from a file) or
    :func:`herdsman.config.team_from_dict`;
    both resolve the course and merge the shipped robot types into :attr:`types`.
    Validating a ``TeamConfig`` directly checks the same rules but merges nothing.

    Rules across tables: at least one group or robot; every ``type`` is a key of
    :attr:`types`; limit overrides only lower a type's limits; group names are unique and
    robot names are unique across expanded groups and single robots; spawn rows fit the
    course; ``navigation.edge_margin_m`` is less than the course's half width; obstacle
    names are unique; every fault names a robot of the team; bus names are unique and every
    device is on one of the team's buses, with an id its protocol allows, driving one joint.
    """

    name: str = Field(min_length=1, description="team name, for logs and telemetry")
    description: str = Field(default="", description="a few words about the team")
    seed: int = Field(default=0, ge=0, description="random seed of the run, an integer ≥ 0")
    duration_s: float = Field(default=60.0, gt=0, description="length of a run in seconds")
    rates: RatesConfig = Field(default_factory=RatesConfig, description="loop rates")
    course: CourseConfig = Field(description=f"the course: {COURSE_FORMS}")
    navigation: NavigationConfig = Field(
        default_factory=NavigationConfig, description="navigation parameters"
    )
    spawn: SpawnConfig = Field(
        default_factory=SpawnConfig, description="where robots without a start pose begin"
    )
    types: dict[Name, RobotTypeConfig] = Field(
        default_factory=dict, description="robot types by name ([types.NAME] tables)"
    )
    groups: list[GroupConfig] = Field(
        default_factory=list, description="groups of robots ([[groups]] tables)"
    )
    robots: list[RobotConfig] = Field(
        default_factory=list, description="single robots ([[robots]] tables)"
    )
    faults: list[FaultConfig] = Field(
        default_factory=list, description="scheduled fault injection ([[faults]] tables)"
    )
    obstacles: list[ObstacleConfig] = Field(
        default_factory=list,
        description="static and moving obstacles ([[obstacles]] tables with a shape)",
    )
    avoidance: AvoidanceConfig = Field(
        default_factory=AvoidanceConfig,
        description="how robots avoid obstacles and other groups ([avoidance] table)",
    )
    herder: HerderConfig | None = Field(
        default=None,
        description="a character the robots flee from, pursuing them or scripted ([herder] table)",
    )
    corral: CorralConfig | None = Field(
        default=None,
        description="a region whose robots the run counts at the end ([corral] table)",
    )
    buses: list[BusConfig] = Field(
        default_factory=list,
        description="buses of the hardware robots ([[buses]] tables: name, protocol, port)",
    )
    hardware: HardwareConfig = Field(
        default_factory=HardwareConfig,
        description="safety settings of the hardware robots ([hardware] table)",
    )
    gains_file: str | None = Field(
        default=None,
        min_length=1,
        description="a gains file ([types.<name>.gains] tables, as herdsman tune writes) "
        "laid over the types, relative to this file",
    )
    tuning: TuningConfig = Field(
        default_factory=TuningConfig, description="what herdsman tune changes ([tuning] table)"
    )

    _source_path: Path | None = PrivateAttr(default=None)

    @property
    def source_path(self) -> Path | None:
        """The file the team was loaded from, or ``None`` if it was built in memory."""
        return self._source_path

    @property
    def robot_count(self) -> int:
        """Number of robots after groups are expanded."""
        return sum(group.count for group in self.groups) + len(self.robots)

    @model_validator(mode="after")
    def _team_rules(self) -> TeamConfig:
        problems = _team_problems(self)
        if problems:
            raise rule_error(problems)
        return self

    def resolved_robots(self) -> list[ResolvedRobot]:
        """Every robot in file order: groups expanded in their order, then single robots.

        Each robot's type has its group's or its own limit overrides applied; the robots of
        a group share one type and one options mapping. Computed on each call, in time
        linear in the number of robots.
        """
        resolved: list[ResolvedRobot] = []
        for group in self.groups:
            robot_type = group.limits.applied_to(self.types[group.type])
            options = MappingProxyType(group.options)
            width = expanded_name_width(group.count)
            prefix = group.name
            resolved.extend(
                ResolvedRobot(
                    name=f"{prefix}-{index:0{width}d}",
                    group=prefix,
                    type_name=group.type,
                    type=robot_type,
                    backend=group.backend,
                    start=None,
                    options=options,
                )
                for index in range(group.count)
            )
        for robot in self.robots:
            resolved.append(
                ResolvedRobot(
                    name=robot.name,
                    group=robot.name,
                    type_name=robot.type,
                    type=robot.limits.applied_to(self.types[robot.type]),
                    backend=robot.backend,
                    start=robot.start,
                    options=MappingProxyType(robot.options),
                    devices=MappingProxyType(robot.devices),
                    pose_source=robot.pose_source,
                )
            )
        return resolved

    def with_overrides(
        self, *, duration_s: float | None = None, seed: int | None = None
    ) -> TeamConfig:
        """A copy with command-line overrides applied, validated like the file.

        Args:
            duration_s: New run length in seconds (> 0), or ``None`` to keep it.
            seed: New random seed (≥ 0), or ``None`` to keep it.

        Returns:
            The new team; :attr:`source_path` is kept.

        Raises:
            ConfigError: an override breaks the schema, e.g. a negative duration.
        """
        data: dict[str, Any] = {name: getattr(self, name) for name in type(self).model_fields}
        if duration_s is not None:
            data["duration_s"] = duration_s
        if seed is not None:
            data["seed"] = seed
        path = self.source_path if self.source_path is not None else Path("<team>")
        return validate_team(data, path=path, source_path=self.source_path)


def _type_problems(
    team: TeamConfig, loc: Loc, type_name: str, limits: LimitsOverride
) -> list[tuple[Loc, str]]:
    robot_type = team.types.get(type_name)
    if robot_type is None:
        known = ", ".join(sorted(team.types)) or "none"
        return [
            (
                (*loc, "type"),
                f"unknown robot type {quote_name(type_name)};"
                f"{suggestion(type_name, team.types)} known types: {known} "
                f"(or define it in a [types.{toml_key(type_name)}] table)",
            )
        ]
    problems: list[tuple[Loc, str]] = []
    for key, value in limits.given().items():
        type_value = getattr(robot_type, key)
        if value > type_value:
            problems.append(
                (
                    (*loc, "limits", key),
                    f"may only lower the limit of type {quote_name(type_name)} "
                    f"({key} = {type_value!r}); got {value!r}",
                )
            )
    return problems


def _team_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    problems: list[tuple[Loc, str]] = []
    if not team.groups and not team.robots:
        problems.append(
            (
                ("groups",),
                "a team needs at least one robot: add a [[groups]] table "
                "(name, type, count) or a [[robots]] table (name, type)",
            )
        )
    group_index: dict[str, int] = {}
    for index, group in enumerate(team.groups):
        loc: Loc = ("groups", index)
        first = group_index.setdefault(group.name, index)
        if first != index:
            problems.append(
                (
                    (*loc, "name"),
                    f"'{group.name}' is already the name of group #{first + 1} (this is group "
                    f"#{index + 1}); group names must be unique",
                )
            )
        problems.extend(_type_problems(team, loc, group.type, group.limits))
    robot_index: dict[str, int] = {}
    for index, robot in enumerate(team.robots):
        loc = ("robots", index)
        problems.extend(_type_problems(team, loc, robot.type, robot.limits))
        clash = _robot_name_clash(team, index, robot.name, robot_index, group_index)
        if clash is not None:
            problems.append(((*loc, "name"), clash))
        robot_index.setdefault(robot.name, index)
    problems.extend(_spawn_problems(team))
    problems.extend(_fault_problems(team))
    problems.extend(_obstacle_problems(team))
    problems.extend(_herder_problems(team))
    problems.extend(_hardware_problems(team))
    margin_m = team.navigation.edge_margin_m
    if margin_m >= team.course.half_width_m:
        problems.append(
            (
                ("navigation", "edge_margin_m"),
                f"must be less than the course's half_width_m ({team.course.half_width_m!r}); "
                f"got {margin_m!r}",
            )
        )
    return problems


def _robot_name_clash(
    team: TeamConfig,
    index: int,
    name: str,
    earlier: Mapping[str, int],
    group_index: Mapping[str, int],
) -> str | None:
    """Why single robot ``index`` may not be called ``name``, or ``None`` if it may.

    Checks names without expanding groups: a group's robots are ``<group>-<digits>``.
    """
    if name in earlier:
        return (
            f"'{name}' is already the name of robot #{earlier[name] + 1} (this is robot "
            f"#{index + 1}); robot names must be unique"
        )
    if name in group_index:
        return (
            f"'{name}' is the name of group '{name}'; a single robot is its own group, "
            "so its name must differ from every group's"
        )
    prefix = name.rpartition("-")[0]
    if prefix not in group_index:
        return None
    group = team.groups[group_index[prefix]]
    member = group.robot_index(name)
    if member is None:
        return None
    return (
        f"robot name '{name}' is also robot #{member + 1} of group '{group.name}' "
        f"(which expands to {group.robot_name(0)} … {group.robot_name(group.count - 1)})"
    )


def _hardware_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    """Bus names are unique; a device is on a bus of the team, its id fits, it drives one joint."""
    problems: list[tuple[Loc, str]] = []
    bus_index: dict[str, int] = {}
    for index, bus in enumerate(team.buses):
        first = bus_index.setdefault(bus.name, index)
        if first != index:
            problems.append(
                (
                    ("buses", index, "name"),
                    f"'{bus.name}' is already the name of bus #{first + 1}; bus names must be "
                    "unique",
                )
            )
    used: dict[tuple[str, int, int], str] = {}
    known_buses = ", ".join(repr(name) for name in bus_index) or "none (add a [[buses]] table)"
    for index, robot in enumerate(team.robots):
        loc: Loc = ("robots", index)
        # Only hardware robots have devices (RobotConfig checks that).
        for joint, device in robot.devices.items():
            if device.bus not in bus_index:
                problems.append(
                    (
                        (*loc, "devices", joint, "bus"),
                        f"no bus is called '{device.bus}';{suggestion(device.bus, bus_index)} "
                        f"buses: {known_buses}",
                    )
                )
                continue
            protocol = team.buses[bus_index[device.bus]].protocol
            low, high = DEVICE_ID_RANGES[protocol]
            if not low <= device.id <= high:
                problems.append(
                    (
                        (*loc, "devices", joint, "id"),
                        f"must be {low} to {high} on a '{protocol}' bus ('{device.bus}'); "
                        f"got {device.id}",
                    )
                )
            key = (device.bus, device.id, device.channel)
            other = used.setdefault(key, f"{robot.name}.{joint}")
            if other != f"{robot.name}.{joint}":
                axis = f" channel {device.channel}" if device.channel else ""
                problems.append(
                    (
                        (*loc, "devices", joint, "id"),
                        f"id {device.id}{axis} on bus '{device.bus}' is already used by "
                        f"{other}; a device (and axis) may drive one joint only",
                    )
                )
    return problems


def _obstacle_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    problems: list[tuple[Loc, str]] = []
    first_with: dict[str, int] = {}
    for index, obstacle in enumerate(team.obstacles):
        if obstacle.name is None:
            continue
        first = first_with.setdefault(obstacle.name, index)
        if first != index:
            problems.append(
                (
                    ("obstacles", index, "name"),
                    f"{quote_name(obstacle.name)} is already the name of obstacle #{first + 1} "
                    f"(this is obstacle #{index + 1}); obstacle names must be unique",
                )
            )
    return problems


def _herder_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    """A pursuing herder has a goal (its own or the corral's); its name is no obstacle's."""
    herder = team.herder
    if herder is None:
        return []
    problems: list[tuple[Loc, str]] = []
    if herder.policy == "pursuit" and herder.goal_m is None and team.corral is None:
        problems.append(
            (
                ("herder", "goal_m"),
                "required with policy = 'pursuit' when the team has no [corral]: the point "
                "[x, y] it drives the group to",
            )
        )
    for index, obstacle in enumerate(team.obstacles):
        if obstacle.name == herder.name:
            problems.append(
                (
                    ("herder", "name"),
                    f"{quote_name(herder.name)} is already the name of obstacle #{index + 1}; "
                    "the herder's name must differ from every obstacle's",
                )
            )
    return problems


def _fault_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    if not team.faults:
        return []
    names = {robot.name for robot in team.robots}
    groups = {group.name: group for group in team.groups}
    problems: list[tuple[Loc, str]] = []
    for index, fault in enumerate(team.faults):
        if fault.robot in names:
            continue
        group = groups.get(fault.robot.rpartition("-")[0])
        if group is not None and group.robot_index(fault.robot) is not None:
            continue
        problems.append(
            (
                ("faults", index, "robot"),
                f"no robot is called '{fault.robot}'; robots are the single robots' names "
                "and <group>-<index> for groups (e.g. "
                + (team.groups[0].robot_name(0) if team.groups else "leader")
                + ")",
            )
        )
    return problems


def _spawn_problems(team: TeamConfig) -> list[tuple[Loc, str]]:
    spawn = team.spawn
    half_width_m = team.course.half_width_m
    fitting = spawn.fitting_per_row(half_width_m)
    if spawn.per_row is not None and spawn.per_row > fitting:
        return [
            (
                ("spawn", "per_row"),
                f"must be at most {fitting}, the robots that fit across the course "
                f"(2 × half_width_m {half_width_m!r} / spacing_m {spawn.spacing_m!r}); "
                f"got {spawn.per_row}",
            )
        ]
    return []


def place_in_team(loc: Loc, data: object) -> tuple[str, Loc]:
    """Split a location in team data into a place and a key location.

    ``("groups", 1, "count")`` → ``("group 'scouts'", ("count",))`` using the group's name in
    ``data`` (``"group #2"`` when it has none); ``("types", "x", "radius_m")`` →
    ``("type 'x'", ("radius_m",))``; ``("obstacles", 0, "circle", "radius_m")`` →
    ``("obstacle 'rock'", ("radius_m",))`` (``"obstacle #1"`` without a name; the shape's
    tag is dropped); ``("rates", "control_hz")`` → ``("rates", …)``; a top-level key stays
    at the top level (``""``).
    """
    if len(loc) < 2:
        return "", loc
    head, second = loc[0], loc[1]
    if head == "faults" and isinstance(second, int):
        return f"fault #{second + 1}", loc[2:]
    if head in ("groups", "robots") and isinstance(second, int):
        label = "group" if head == "groups" else "robot"
        name = _item_name(data, head, second)
        return (f"{label} {quote_name(name)}" if name else f"{label} #{second + 1}"), loc[2:]
    if head == "types":
        return f"type {quote_name(str(second))}", loc[2:]
    if head == "buses" and isinstance(second, int):
        name = _item_name(data, head, second)
        return (f"bus {quote_name(name)}" if name else f"bus #{second + 1}"), loc[2:]
    if head == "obstacles" and isinstance(second, int):
        name = _item_name(data, head, second)
        where = f"obstacle {quote_name(name)}" if name else f"obstacle #{second + 1}"
        rest = loc[2:]
        if rest and rest[0] in OBSTACLE_SHAPES:
            # pydantic puts the tag of the shape's model into the location: not a key.
            rest = rest[1:]
        elif not rest and _item_is_table(data, head, second):
            # At a table itself pydantic reports only a missing or unknown shape.
            rest = ("shape",)
        return where, rest
    if head in ("course", "rates", "navigation", "spawn", "avoidance", "hardware"):
        return str(head), loc[1:]
    return "", loc


def _item_is_table(data: object, table: str, index: int) -> bool:
    items = data.get(table) if isinstance(data, Mapping) else None
    if not isinstance(items, Sequence) or isinstance(items, str) or index >= len(items):
        return False
    return isinstance(items[index], Mapping | BaseModel)


def _item_name(data: object, table: str, index: int) -> str | None:
    items = data.get(table) if isinstance(data, Mapping) else None
    if not isinstance(items, Sequence) or isinstance(items, str) or index >= len(items):
        return None
    item = items[index]
    name = item.get("name") if isinstance(item, Mapping) else getattr(item, "name", None)
    if not isinstance(name, str) or not name:
        return None
    return name if len(name) <= 40 else name[:39] + "…"


def _team_message(details: ErrorDetails) -> str | None:
    loc = tuple(details["loc"])
    if loc == ("course",) and details["type"] == "missing":
        return f"missing course; add a [course] table with {COURSE_FORMS}"
    if len(loc) == 2 and loc[0] == "course" and details["type"] == "extra_forbidden":
        return unknown_key_message(str(loc[1]), [*CourseConfig.model_fields, "file"])
    return obstacle_message(details, top_level_keys=TeamConfig.model_fields)


def validate_team(
    data: object,
    *,
    path: Path,
    source_path: Path | None = None,
    earlier: Sequence[Problem] = (),
    course_reported: bool = False,
) -> TeamConfig:
    """Validate team data, turning every pydantic error into a located problem.

    Args:
        data: The team as plain data (tables as dicts) or partly as models.
        path: The file to name in errors.
        source_path: Recorded as the team's :attr:`TeamConfig.source_path`.
        earlier: Problems the caller found already (they come first in the error).
        course_reported: The caller already reported why there is no course, so a missing
            course is not reported again.

    Returns:
        The validated team.

    Raises:
        ConfigError: with every problem found, ``earlier`` ones first.
    """

    def already_reported(details: ErrorDetails) -> bool:
        return course_reported and tuple(details["loc"]) == ("course",)

    try:
        team = TeamConfig.model_validate(data)
    except ValidationError as err:
        problems = [
            *earlier,
            *translate(
                err,
                path=path,
                root=TeamConfig,
                data=data,
                place=place_in_team,
                hook=_team_message,
                ignore=already_reported,
            ),
        ]
        if not problems:
            problems = [Problem(path=path, message=str(err))]
        raise ConfigError(problems=problems) from err
    if earlier:
        raise ConfigError(problems=earlier)
    team._source_path = source_path
    return team
