"""From a validated team file to the objects a run needs: spec, start poses, path, controllers.

The only place that maps ``config`` models onto HAL and controller types, so controllers
stay free of configuration concerns.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from herdsman.config import ConfigError, ResolvedRobot, TeamConfig, TypeGainsConfig
from herdsman.config.backends import TEAM_FILE_OPTIONS, BackendOptions, ScheduledFault, SimOptions
from herdsman.config.hardware import HARDWARE_BACKEND, DeviceConfig, HardwareLayout
from herdsman.config.schema import CircleObstacleConfig, PolygonObstacleConfig
from herdsman.controller.hal.capabilities import LevelOfDetail
from herdsman.controller.hal.composite import CompositePart, CompositePlant, split_setup, split_spec
from herdsman.controller.hal.plant import Plant, PlantSetup, Terrain
from herdsman.controller.hal.registry import create_plant
from herdsman.controller.hal.types import FloatArray, IntArray, MobilityLimits, PlantSpec, RobotSpec
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.locomotion.level_of_detail import LevelOfDetailLocomotion
from herdsman.controller.navigation.controller import NavigationController, NavigationParameters
from herdsman.controller.navigation.flee import FleeParameters, FleeTerm
from herdsman.controller.navigation.herding import HerdingParameters, HerdingTerm, herding_terms
from herdsman.controller.navigation.obstacle_shapes import (
    Character,
    Circle,
    MovingObstacle,
    Obstacles,
    Polygon,
)
from herdsman.controller.navigation.obstacles import AvoidanceParameters, ObstacleTerm
from herdsman.controller.navigation.path import CatmullRomPath
from herdsman.controller.navigation.pursuit import PursuingHerder, PursuitParameters
from herdsman.controller.navigation.terms import NavigationTerm
from herdsman.controller.robot_models import build_spec, joints_for
from herdsman.controller.runtime.loop import LoopRates
from herdsman.drivers.options import HardwareOptions
from herdsman.service import gains as type_gains
from herdsman.sim_backend.emulated_options import EmulatedHardwareOptions


class AssemblyError(ValueError):
    """A team file that validates but cannot be run as written (the message says why)."""


# Start poses are jittered by up to this fraction of the spawn spacing, and the heading by
# up to this angle, so that the seed matters and robots do not start in a perfect lattice.
_SPAWN_JITTER_FRACTION = 0.15
_SPAWN_YAW_JITTER_RAD = 0.15

EMULATED_BACKEND = "emulated"
"""Backend that runs hardware robots through the real drivers against emulated devices."""

SIM_BACKEND = "sim"
"""The reduced-order simulated plant: the default backend and the one dry runs use."""


@dataclass(frozen=True)
class BackendPart:
    """The robots of one backend, the options its plant gets and their scheduled faults.

    Attributes:
        backend: Registry name of the backend.
        robots: Indices of its robots in the team's spec, in order.
        options: Its plant's options (``PlantSetup.options``): the backend's typed model
            for a shipped backend, the merged tables as written for another one.
        scheduled_faults: The ``[[faults]]`` of its robots.
    """

    backend: str
    robots: IntArray
    options: BackendOptions | Mapping[str, Any]
    scheduled_faults: tuple[ScheduledFault, ...] = ()


@dataclass(frozen=True)
class Team:
    """Everything a run is built from.

    Attributes:
        config: The validated team file.
        spec: Robots and joints of the plant.
        setup: Start poses, seed and physics step for the backend.
        backend: Name of the backend that drives every robot.
        path: The course's centre line and edges.
        rates: Loop rates.
        obstacles: Static obstacles and characters of the team file.
        parts: One entry per backend the robots use (several make a composite plant).
        path_offset_xy_m: (N, 2) where each robot's copy of the course lies, for
            side-by-side copies of a scenario in one plant; None: the course as it is.
        robot_gains: Each robot's gains table, for robots of one type with different
            gains (side-by-side candidates); None: each robot's type's.
        corral: The ``[corral]`` region whose robots the run counts, or None.
    """

    config: TeamConfig
    spec: PlantSpec
    setup: PlantSetup
    backend: str
    path: CatmullRomPath
    rates: LoopRates
    obstacles: Obstacles = field(default_factory=Obstacles)
    parts: tuple[BackendPart, ...] = ()
    path_offset_xy_m: FloatArray | None = None
    robot_gains: tuple[TypeGainsConfig, ...] | None = None
    corral: Polygon | None = None

    @property
    def flee_parameters(self) -> FleeParameters:
        """How robots flee the herders: the ``[herder]`` table's, else its defaults."""
        herder = self.config.herder
        if herder is None:
            return FleeParameters()
        return FleeParameters(
            flight_distance_m=herder.flight_distance_m,
            weight=herder.flee_weight,
            flee_speed_m_s=herder.flee_speed_m_s,
        )

    @property
    def gains_per_robot(self) -> tuple[TypeGainsConfig, ...]:
        """Each robot's gains table (``robot_gains``, else its type's)."""
        if self.robot_gains is not None:
            return self.robot_gains
        return type_gains.robot_gains(self.config, self.spec)

    @property
    def spacing_m(self) -> float | None:
        """The herding spacing D, or ``None`` when the team does not herd."""
        herding = self.config.navigation.herding
        return herding.spacing_m if herding.enabled else None

    def create_plant(self) -> Plant:
        """Build the (unconfigured) plant: one backend's, or a composite of several.

        Parts are advanced in order with real-time (hardware) parts last, so the wall
        clock paces the simulated robots beside real ones.
        """
        if len(self.parts) <= 1:
            return create_plant(self.backend, self.spec, self.setup)
        built: list[CompositePart] = []
        try:
            for part in self.parts:
                setup = split_setup(self.setup, part.robots, part.options, part.scheduled_faults)
                plant = create_plant(part.backend, split_spec(self.spec, part.robots), setup)
                built.append(CompositePart(plant=plant, robots=part.robots))
            return CompositePlant(self.spec, built)
        except BaseException:
            for made in built:
                made.plant.shutdown()
            raise

    def emulated(self) -> Team:
        """This team with every hardware robot on emulated devices (``--emulate``).

        The drivers, the bus protocol and the hardware plant are the real ones; only the
        devices at the far end of the bus are emulated, backed by simulated motors.
        """
        parts = tuple(
            dataclasses.replace(
                part,
                backend=EMULATED_BACKEND,
                options=EmulatedHardwareOptions(layout=part.options.layout),
            )
            if isinstance(part.options, HardwareOptions)
            else part
            for part in self.parts
        )
        backend = _backend_label(parts)
        setup = self.setup
        if len(parts) == 1:
            setup = dataclasses.replace(setup, options=parts[0].options)
        return dataclasses.replace(self, parts=parts, backend=backend, setup=setup)

    def dry_run(self, position_world_m: FloatArray, yaw_rad: FloatArray) -> Team:
        """This team with every robot on the simulated plant, starting from the given poses.

        The pre-deployment gate runs this before robots on devices are armed: the same
        robots, course, obstacles and navigation, with no scheduled faults.
        """
        options = SimOptions()
        n = self.spec.n_robots
        part = BackendPart(SIM_BACKEND, np.arange(n, dtype=np.intp), options, ())
        setup = dataclasses.replace(
            self.setup,
            initial_position_world_m=np.array(position_world_m, dtype=np.float64),
            initial_yaw_rad=np.array(yaw_rad, dtype=np.float64),
            options=options,
            scheduled_faults=(),
        )
        return dataclasses.replace(self, parts=(part,), backend=SIM_BACKEND, setup=setup)

    @property
    def has_hardware(self) -> bool:
        """Whether some robots are driven by (real or emulated) devices."""
        return any(part.backend in (HARDWARE_BACKEND, EMULATED_BACKEND) for part in self.parts)

    def navigation(self) -> NavigationController:
        """A fresh navigation controller for this team.

        Path following, plus herding and velocity matching
        (:mod:`herdsman.controller.navigation.herding`) when ``[navigation.herding]`` is
        enabled; robots herd within their group (``RobotSpec.group``) unless
        ``same_group_only`` is false. With herders (``[herder]``, or the one
        ``herdsman serve --herder`` adds), robots flee them
        (:mod:`herdsman.controller.navigation.flee`). A robot type's
        ``[types.<name>.gains]`` replace the team's gains for its robots
        (:mod:`herdsman.service.gains`).
        """
        nav = self.config.navigation
        terms: list[NavigationTerm] = []
        herding = nav.herding
        if herding.enabled:
            groups = np.array([robot.group for robot in self.spec.robots], dtype=np.str_)
            _, group_index = np.unique(groups, return_inverse=True)
            parameters = HerdingParameters(
                spacing_m=herding.spacing_m,
                n_neighbours=herding.n_neighbours,
                view_radius_m=herding.view_radius_m,
                fov_deg=herding.fov_deg,
                kp_per_s=herding.kp_per_s,
                kd=herding.kd,
                weight=herding.weight,
                velocity_matching_weight=herding.velocity_matching_weight,
                speed_gain_per_s=herding.speed_gain_per_s,
                same_group_only=herding.same_group_only,
            )
            terms.extend(
                herding_terms(
                    parameters,
                    group_index=group_index,
                    gains=type_gains.herding_gains(self.gains_per_robot, parameters),
                )
            )
        herding_term = terms[0] if terms and isinstance(terms[0], HerdingTerm) else None
        herders = self.obstacles.herders
        if herders:
            # Before avoidance: this term moves a pursuing herder to where it is now.
            terms.append(
                FleeTerm(
                    herders,
                    max_speed_m_s=self.spec.max_speed_m_s,
                    parameters=self.flee_parameters,
                )
            )
        terms.extend(self.obstacle_terms(herding_term))
        return NavigationController(
            self.path,
            max_speed_m_s=self.spec.max_speed_m_s,
            max_accel_m_s2=self.spec.max_accel_m_s2,
            max_turn_rate_rad_s=self.spec.max_turn_rate_rad_s,
            parameters=NavigationParameters(
                nominal_speed_m_s=nav.nominal_speed_m_s,
                lookahead_s=nav.lookahead_s,
                edge_margin_m=nav.edge_margin_m,
                keep_lane=nav.keep_lane,
            ),
            terms=terms,
            lookahead_per_robot_s=type_gains.lookahead_per_robot_s(
                self.config, self.gains_per_robot
            ),
            path_offset_xy_m=self.path_offset_xy_m,
        )

    def obstacle_terms(self, herding: HerdingTerm | None = None) -> list[NavigationTerm]:
        """The obstacle-avoidance term, if there is anything to avoid (else an empty list).

        ``herding``: the herding term, whose neighbours are the herd mates kept out of
        contact (``avoidance.mate_clearance_m``).

        There always is something to avoid: ``[[obstacles]]``, robots of other groups (with
        ``avoidance.avoid_other_groups``), and robots that a fault isolated, which stay where
        they stopped; ``avoidance.weight = 0`` turns avoidance off.
        """
        avoidance = self.config.avoidance
        groups = [robot.group for robot in self.spec.robots]
        if avoidance.weight == 0.0:
            return []
        return [
            ObstacleTerm(
                self.obstacles,
                radius_m=self.spec.radius_m,
                max_speed_m_s=self.spec.max_speed_m_s,
                max_accel_m_s2=self.spec.max_accel_m_s2,
                parameters=AvoidanceParameters(
                    influence_m=avoidance.influence_m,
                    weight=avoidance.weight,
                    lookahead_s=avoidance.lookahead_s,
                    avoid_other_groups=avoidance.avoid_other_groups,
                    mate_clearance_m=avoidance.mate_clearance_m,
                    character_lookahead_s=avoidance.character_lookahead_s,
                ),
                group=groups,
                herding=herding,
            )
        ]

    def locomotion(
        self, plant: Plant | None = None
    ) -> LocomotionController | LevelOfDetailLocomotion:
        """A fresh locomotion controller for this team (with each type's own gains).

        Args:
            plant: The plant it will drive: one with simulation level of detail
                (backend ``mujoco_lod``) gets the controller that also drives its
                stand-ins.
        """
        controller = LocomotionController(
            self.spec,
            heading_gain_per_s=type_gains.heading_gains_per_s(self.config, self.gains_per_robot),
            bicycle_gains=type_gains.bicycle_gains(self.gains_per_robot, self.spec),
            hopper_gains=type_gains.hopper_gains(self.gains_per_robot, self.spec),
        )
        if plant is not None and isinstance(plant, LevelOfDetail):
            return LevelOfDetailLocomotion(controller, plant)
        return controller


def robot_spec(robot: ResolvedRobot) -> RobotSpec:
    """The HAL view of one resolved robot of the team file."""
    kind = robot.type
    return RobotSpec(
        name=robot.name,
        robot_type=robot.type_name,
        model=kind.model,
        group=robot.group,
        backend=robot.backend,
        radius_m=kind.radius_m,
        limits=MobilityLimits(
            max_speed_m_s=kind.max_speed_m_s,
            max_accel_m_s2=kind.max_accel_m_s2,
            max_turn_rate_rad_s=kind.max_turn_rate_rad_s,
        ),
        wheel_radius_m=kind.wheel_radius_m or 0.0,
        track_width_m=kind.track_width_m or 0.0,
        motor_time_constant_s=kind.motor_time_constant_s,
        mass_kg=kind.mass_kg,
        drive_effort_limit=kind.drive_effort_limit,
        joint_effort_limits=dict(kind.joint_effort_limits or {}),
    )


def course_path(config: TeamConfig) -> CatmullRomPath:
    """The team's course as a path; a course the spline cannot use raises AssemblyError."""
    course = config.course
    try:
        return CatmullRomPath(
            np.asarray(course.points_xyz_m(), dtype=np.float64),
            closed=course.closed,
            half_width_m=course.half_width_m,
        )
    except ValueError as err:
        raise AssemblyError(f"course {course.name!r}: {err}") from err


def course_terrain(config: TeamConfig) -> Terrain | None:
    """The ground of a course with elevation, or None for a flat one (every z is 0).

    Simulated plants build their ground from it (the MuJoCo plant a height field, the
    reduced-order plant heights and slopes); a flat course keeps the plane z = 0.
    """
    course = config.course
    points = np.asarray(course.points_xyz_m(), dtype=np.float64)
    if not np.any(points[:, 2]):
        return None
    return Terrain(
        course_points_xyz_m=points, closed=course.closed, half_width_m=course.half_width_m
    )


def team_obstacles(config: TeamConfig, *, herder_start_xy_m: FloatArray | None = None) -> Obstacles:
    """The team file's ``[[obstacles]]`` (and ``[herder]``) as controller obstacles.

    An obstacle without a ``name`` is called ``obstacle #k`` (k from 1, in file order). The
    herder is the last character, and the obstacles' one herder.

    Args:
        config: The team file.
        herder_start_xy_m: (2,) where a pursuing herder without ``start_m`` starts
            (:func:`herder_start`); required then.

    Raises:
        AssemblyError: an obstacle the controller cannot use although the schema accepts
            it (corners closer than a nanometre, coordinates beyond 10⁹ m).
    """
    circles: list[Circle] = []
    polygons: list[Polygon] = []
    characters: list[Character] = []
    for index, obstacle in enumerate(config.obstacles):
        name = obstacle.name or f"obstacle #{index + 1}"
        try:
            if isinstance(obstacle, CircleObstacleConfig):
                circles.append(Circle(obstacle.centre_m, obstacle.radius_m, name=name))
            elif isinstance(obstacle, PolygonObstacleConfig):
                polygons.append(Polygon(obstacle.points_m, name=name))
            else:
                characters.append(
                    MovingObstacle(
                        obstacle.waypoints_m,
                        radius_m=obstacle.radius_m,
                        speed_m_s=obstacle.speed_m_s,
                        loop=obstacle.loop,
                        name=name,
                    )
                )
        except ValueError as err:  # e.g. corners a nanometre apart, or 10¹⁰ m out
            raise AssemblyError(f"obstacle {name!r}: {err}") from err
    herders: list[str] = []
    if config.herder is not None:
        characters.append(_herder(config, herder_start_xy_m))
        herders.append(config.herder.name)
    return Obstacles(
        circles=circles, polygons=polygons, characters=characters, herder_names=herders
    )


def _herder(config: TeamConfig, start_xy_m: FloatArray | None) -> Character:
    """The ``[herder]`` as a character: pursuing the group, or on its waypoints."""
    herder = config.herder
    assert herder is not None
    try:
        if herder.policy == "waypoints":
            assert herder.waypoints_m is not None  # the schema requires them
            return MovingObstacle(
                herder.waypoints_m,
                radius_m=herder.radius_m,
                speed_m_s=herder.speed_m_s,
                loop=herder.loop,
                name=herder.name,
            )
        goal = herder.goal_m
        if goal is None:
            assert config.corral is not None  # the schema requires one or the other
            goal = config.corral.centroid_m()
        start = herder.start_m if herder.start_m is not None else start_xy_m
        if start is None:
            raise ValueError("no start_m, and no start was worked out from the robots")
        return PursuingHerder(
            start,
            radius_m=herder.radius_m,
            speed_m_s=herder.speed_m_s,
            name=herder.name,
            parameters=PursuitParameters(
                goal_xy_m=goal,
                interaction_distance_m=herder.interaction_distance_m,
                drive_offset_m=herder.drive_offset_m,
                collect_offset_m=herder.collect_offset_m,
                cohesion_radius_m=herder.cohesion_radius_m,
                goal_radius_m=herder.goal_radius_m,
                stand_off_m=herder.stand_off_m,
            ),
        )
    except ValueError as err:  # e.g. 10¹⁰ m out
        raise AssemblyError(f"herder {herder.name!r}: {err}") from err


HERDER_BEHIND_M = 2.0
"""A pursuing herder without ``start_m`` starts this far behind the hindmost robot."""


def herder_start(position_xy_m: FloatArray, yaw_rad: FloatArray) -> FloatArray:
    """(2,) where a pursuing herder starts: :data:`HERDER_BEHIND_M` behind the group.

    Behind means on the group's mean heading, from the robot furthest back along it.

    Args:
        position_xy_m: (N, 2) the robots' start positions.
        yaw_rad: (N,) their start headings.
    """
    heading = float(np.arctan2(np.sin(yaw_rad).mean(), np.cos(yaw_rad).mean()))
    forward = np.array([np.cos(heading), np.sin(heading)])
    centre = position_xy_m.mean(axis=0)
    back_m = float(np.max((centre - position_xy_m) @ forward, initial=0.0))
    start: FloatArray = centre - (back_m + HERDER_BEHIND_M) * forward
    return start


def team_corral(config: TeamConfig) -> Polygon | None:
    """The ``[corral]`` as a polygon, or None.

    Raises:
        AssemblyError: corners the geometry cannot use (a nanometre apart, 10¹⁰ m out).
    """
    corral = config.corral
    if corral is None:
        return None
    try:
        return Polygon(corral.points_m, name=corral.name)
    except ValueError as err:
        raise AssemblyError(f"corral {corral.name!r}: {err}") from err


def spawn_poses(
    config: TeamConfig, path: CatmullRomPath, robots: list[ResolvedRobot]
) -> tuple[FloatArray, FloatArray]:
    """Start positions (N, 3) and headings (N,) for every robot.

    Robots with a ``start`` pose in the file start there. The others stand in rows across
    the course, facing along it: the front row at ``spawn.along_m``, each further row
    ``spawn.spacing_m`` behind (on an open course, rows that would fall before its start
    push the whole block forward), robots ``spacing_m`` apart within a row and centred on
    the centre line. Positions and headings get a small seeded jitter.
    """
    spawn = config.spawn
    spacing_m = spawn.spacing_m
    per_row = spawn.robots_per_row(path.half_width_m)

    placed = [index for index, robot in enumerate(robots) if robot.start is None]
    n = len(robots)
    position = np.zeros((n, 3))
    yaw = np.zeros(n)
    rng = np.random.default_rng(config.seed)
    if placed:
        k = np.arange(len(placed))
        row, column = np.divmod(k, per_row)
        in_row = np.minimum(per_row, len(placed) - row * per_row)
        lateral_m = (column - (in_row - 1) / 2.0) * spacing_m
        n_rows = int(row[-1]) + 1
        front_s_m = spawn.along_m
        if not path.closed:
            front_s_m = min(max(front_s_m, (n_rows - 1) * spacing_m), path.length_m)
        s_m = path.wrap_s(front_s_m - row * spacing_m)
        centre = path.point_at(s_m)
        tangent = path.tangent_at(s_m)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        jitter = rng.uniform(-1.0, 1.0, size=(len(placed), 3)) * _SPAWN_JITTER_FRACTION * spacing_m
        xy = centre[:, :2] + normal * lateral_m[:, None] + jitter[:, :2]
        position[placed, :2] = xy
        position[placed, 2] = centre[:, 2]
        heading = np.arctan2(tangent[:, 1], tangent[:, 0])
        yaw[placed] = heading + rng.uniform(-1.0, 1.0, len(placed)) * _SPAWN_YAW_JITTER_RAD
    for index, robot in enumerate(robots):
        if robot.start is not None:
            position[index] = (robot.start.x_m, robot.start.y_m, robot.start.z_m)
            yaw[index] = robot.start.yaw_rad
    yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
    return position, yaw


def assemble(config: TeamConfig) -> Team:
    """Build a :class:`Team` from a validated team file.

    Robots on several backends make a composite plant (:meth:`Team.create_plant`); each
    backend's plant gets the options of its own groups and robots, and the scheduled faults
    of its own robots.

    Raises:
        AssemblyError: the course or an obstacle cannot be built.
        ConfigError: a hardware robot's devices do not match its model's joints.
    """
    gain_problems = type_gains.locomotion_gain_problems(config)
    if gain_problems:
        where = config.source_path or "<team>"
        raise AssemblyError(
            "\n".join(f"{where}: key '{key}': {message}" for key, message in gain_problems)
        )
    robots = config.resolved_robots()
    path = course_path(config)
    position, yaw = spawn_poses(config, path, robots)
    spec = build_spec([robot_spec(robot) for robot in robots])
    parts = _backend_parts(config, robots)
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=yaw,
        seed=config.seed,
        physics_step_s=config.rates.physics_step_s,
        options=parts[0].options if len(parts) == 1 else {},
        scheduled_faults=parts[0].scheduled_faults if len(parts) == 1 else (),
        terrain=course_terrain(config),
    )
    rates = LoopRates(navigation_hz=config.rates.navigation_hz, control_hz=config.rates.control_hz)
    return Team(
        config,
        spec,
        setup,
        _backend_label(parts),
        path,
        rates,
        obstacles=team_obstacles(config, herder_start_xy_m=herder_start(position[:, :2], yaw)),
        parts=parts,
        corral=team_corral(config),
    )


def _backend_label(parts: tuple[BackendPart, ...]) -> str:
    return " + ".join(part.backend for part in parts)


LEVEL_OF_DETAIL_BACKEND: Final = "mujoco_lod"
"""The backend that runs a team's robots articulated or as stand-ins (simulation level of
detail)."""


def _backend_parts(config: TeamConfig, robots: list[ResolvedRobot]) -> tuple[BackendPart, ...]:
    """Robots grouped by backend, hardware last, each with its plant's options."""
    indices: dict[str, list[int]] = {}
    for index, robot in enumerate(robots):
        indices.setdefault(robot.backend, []).append(index)
    if LEVEL_OF_DETAIL_BACKEND in indices and len(indices) > 1:
        # Its locomotion drives the stand-ins of the whole spec; a composite plant has none.
        robot = robots[indices[LEVEL_OF_DETAIL_BACKEND][0]]
        grouped = any(group.name == robot.group for group in config.groups)
        where = f"group '{robot.group}'" if grouped else f"robot '{robot.name}'"
        raise ConfigError.single(
            config.source_path or "<team>",
            where,
            "backend",
            f"'{LEVEL_OF_DETAIL_BACKEND}' simulates the whole team or nothing: it cannot "
            f"share a team with {', '.join(sorted(set(indices) - {LEVEL_OF_DETAIL_BACKEND}))}",
        )
    order = sorted(indices, key=lambda name: (name == HARDWARE_BACKEND, name))
    parts: list[BackendPart] = []
    for backend in order:
        members = indices[backend]
        names = {robots[i].name for i in members}
        tables: dict[str, Any] = {}
        for group in config.groups:
            if group.backend == backend:
                tables.update(group.options)
        for single in config.robots:
            if single.backend == backend:
                tables.update(single.options)
        faults = tuple(
            ScheduledFault(robot=fault.robot, at_s=fault.at_s, reason=fault.reason)
            for fault in config.faults
            if fault.robot in names
        )
        options: BackendOptions | Mapping[str, Any]
        if backend == HARDWARE_BACKEND:
            options = HardwareOptions(layout=hardware_layout(config, [robots[i] for i in members]))
        elif backend in TEAM_FILE_OPTIONS:
            # Checked table by table when the file was loaded: valid, and so is their merge.
            options = TEAM_FILE_OPTIONS[backend].model_validate(tables)
        else:
            options = tables  # a third party's backend checks its own
        parts.append(BackendPart(backend, np.array(members, dtype=np.intp), options, faults))
    return tuple(parts)


# Device modes whose goal is what the wheeled and point-mass locomotion controllers write
# (joint velocities); position and current modes serve other joints and controllers.
_MODES_LOCOMOTION_USES = frozenset({"velocity"})


def hardware_layout(config: TeamConfig, robots: list[ResolvedRobot]) -> HardwareLayout:
    """The devices of the hardware robots, checked against their models' joints.

    Raises:
        ConfigError: a joint without a device, or a device for a joint the model lacks
            (located at the robot and the ``devices`` key).
    """
    source = config.source_path or "<team>"
    devices: dict[str, dict[str, DeviceConfig]] = {}
    for index, robot in enumerate(robots):
        joints = [joint.name for joint in joints_for(robot_spec(robot), index)]
        where = f"robot '{robot.name}'"
        for joint in joints:
            if joint not in robot.devices:
                raise ConfigError.single(
                    source,
                    where,
                    f"devices.{joint}",
                    f"required: model '{robot.type.model}' has joints "
                    f"{', '.join(joints)}; add a [robots.devices.{joint}] table with bus and id",
                )
        for joint, device in robot.devices.items():
            if joint in joints and device.mode not in _MODES_LOCOMOTION_USES:
                raise ConfigError.single(
                    source,
                    where,
                    f"devices.{joint}.mode",
                    f"'{device.mode}' cannot be used here: the {robot.type.model} locomotion "
                    "controller commands joint velocities, so the device must run its "
                    "velocity loop (mode = 'velocity')",
                )
        for joint in robot.devices:
            if joint not in joints:
                raise ConfigError.single(
                    source,
                    where,
                    f"devices.{joint}",
                    f"model '{robot.type.model}' has no joint '{joint}'; its joints are "
                    f"{', '.join(joints)}",
                )
        devices[robot.name] = dict(robot.devices)
    return HardwareLayout(
        buses=tuple(config.buses),
        devices=devices,
        pose_sources={robot.name: robot.pose_source for robot in robots},
        settings=config.hardware,
    )
