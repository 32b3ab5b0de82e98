"""A team held by the service: a control loop that runs until told to end, and its commands.

:class:`ServiceSession` builds the team's plant, keeps it **disarmed** (configured, nothing
sent) and runs a phase-locked control loop on a thread of its own at the team's rates,
paced to the wall clock, for as long as the service runs. Operators change what it does
with commands that are safe from any thread:

===================  ==========================================================================
command              effect
===================  ==========================================================================
``arm``              activate (from the measured state) and let navigation drive; a team with
                     robots on devices first passes the pre-deployment gate
                     (:mod:`~herdsman.service.operation.gate`) unless overridden (logged)
``stop``             controlled stop: desired speed 0, the robots brake within their
                     acceleration limits, then the plant is deactivated (the backend's safe
                     stop) and the team is disarmed again
``emergency_stop``   latched, accepted in every state and from any thread, reaches every
                     backend through :meth:`~herdsman.controller.hal.Plant.emergency_stop`
``rearm``            unlatch the emergency stop and clear the robots' faults; the team stays
                     disarmed until the next ``arm`` (a reset never restarts motion, as
                     ISO 13850 asks of an emergency stop's reset)
``set_parameters``   navigation parameters (and the course) changed while running, validated
                     like the team file (:mod:`~herdsman.service.operation.parameters`)
===================  ==========================================================================

Lifecycle changes run on the loop's thread between two cycles (the API thread waits for
them); the emergency stop runs at once on the caller's thread, so it works even when the
loop is stuck in a bus transaction. If the loop's thread fails, the plant is
emergency-stopped with the error as the reason and the session is ``failed``: the API keeps
answering and the process can be stopped cleanly.

Everything the loop runs is recorded to the run folder's ``telemetry.mcap`` with the same
crash-safe writer runs use (:class:`~herdsman.service.telemetry.McapTelemetry`), plus the
operator's commands on ``/herdsman/events``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import enum
import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from herdsman.controller.hal.capabilities import FaultInjection, HealthWarnings, LevelOfDetail
from herdsman.controller.hal.errors import HalError, LifecycleError
from herdsman.controller.hal.plant import LifecycleState, Plant
from herdsman.controller.hal.types import Health, JointCommands, PlantState
from herdsman.controller.navigation.controller import NavigationController
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.obstacle_shapes import Obstacles, OperatedCharacter
from herdsman.controller.runtime.clock import Clock, WallClock
from herdsman.controller.runtime.loop import CycleRecord, Locomotor
from herdsman.service.assembly import Team
from herdsman.service.operation.gate import DEFAULT_GATE_DURATION_S, GateReport, run_gate
from herdsman.service.operation.parameters import ParameterChange, changed_team
from herdsman.service.operation.timing import LoopTiming, TimingSummary
from herdsman.service.run import TELEMETRY_FILE, team_description
from herdsman.service.telemetry import McapTelemetry

__all__ = [
    "COMMAND_TIMEOUT_S",
    "CommandRefusedError",
    "GateRefusedError",
    "Mode",
    "ServiceSession",
]

_LOG = logging.getLogger(__name__)

COMMAND_TIMEOUT_S: Final = 5.0
"""How long a caller waits for the loop to carry out a lifecycle command."""

_STOPPED_SPEED_M_S: Final = 0.02
_STOP_TIMEOUT_MARGIN_S: Final = 1.0
_EVENTS_KEPT: Final = 200


class Mode(enum.StrEnum):
    """What the session is doing."""

    STARTING = "starting"
    DISARMED = "disarmed"
    ARMED = "armed"
    STOPPING = "stopping"
    EMERGENCY_STOP = "emergency_stop"
    FAILED = "failed"
    CLOSED = "closed"


# Modes a latched emergency stop overrides in what the session reports.
_LATCH_SHOWS: Final = frozenset({Mode.ARMED, Mode.STOPPING, Mode.DISARMED})


class CommandRefusedError(RuntimeError):
    """A command that cannot be carried out in the session's state (the message says why)."""


class GateRefusedError(CommandRefusedError):
    """Arming refused by the pre-deployment gate.

    Attributes:
        report: What the dry run found.
    """

    def __init__(self, report: GateReport) -> None:
        self.report = report
        lines = "; ".join(finding.describe() for finding in report.findings[:5])
        more = len(report.findings) - 5
        suffix = f"; and {more} more" if more > 0 else ""
        super().__init__(f"the pre-deployment dry run found: {lines}{suffix}")


@dataclass(frozen=True)
class _Command:
    name: str
    apply: Callable[[], Any]
    result: concurrent.futures.Future[Any]


HERDER_NAME: Final = "herder"
"""Name of the character ``herder=True`` adds for the operator to drive."""
_HERDER_RADIUS_ROBOTS: Final = 2.0  # the herder's radius, in the largest robot's radii
_HERDER_BEHIND_M: Final = 3.0
_HERDER_SPEED_FACTOR: Final = 1.5


def operable_team(team: Team, *, herder: bool = False) -> Team:
    """The team with every character one an operator can take over, plus a herder if asked.

    Each character keeps its script (waypoints, or a pursuing herder's policy) until the
    operator first commands it. With ``herder``, the operator herds: if the team has a
    herder (``[herder]``), that one; else a character named :data:`HERDER_NAME` is added
    and robots flee it like a ``[herder]`` (with that table's defaults). It starts behind
    the group (its mean start position, 3 m back along its mean heading), twice the
    largest robot's radius, with a top speed of 1.5 × the fastest robot's.
    """
    obstacles = team.obstacles
    characters: list[OperatedCharacter] = []
    names: set[str] = set()
    for number, character in enumerate(obstacles.characters, start=1):
        if isinstance(character, OperatedCharacter):
            characters.append(character)
        else:
            characters.append(
                OperatedCharacter(
                    radius_m=character.radius_m,
                    speed_m_s=character.speed_m_s,
                    name=character.name or f"character-{number}",
                    script=character,
                )
            )
        names.add(characters[-1].name)
    herder_names = list(obstacles.herder_names)
    if herder and not herder_names:
        if HERDER_NAME in names:
            raise CommandRefusedError(f"the team already has a character named {HERDER_NAME!r}")
        start = team.setup.initial_position_world_m[:, :2].mean(axis=0)
        yaw = float(
            np.arctan2(
                np.sin(team.setup.initial_yaw_rad).mean(), np.cos(team.setup.initial_yaw_rad).mean()
            )
        )
        behind = start - _HERDER_BEHIND_M * np.array([np.cos(yaw), np.sin(yaw)])
        characters.append(
            OperatedCharacter(
                behind,
                radius_m=_HERDER_RADIUS_ROBOTS * float(team.spec.radius_m.max()),
                speed_m_s=_HERDER_SPEED_FACTOR * float(team.spec.max_speed_m_s.max()),
                name=HERDER_NAME,
            )
        )
        herder_names.append(HERDER_NAME)
    operable = Obstacles(
        circles=obstacles.static.circles,
        polygons=obstacles.static.polygons,
        characters=characters,
        herder_names=herder_names,
    )
    return dataclasses.replace(team, obstacles=operable)


class ServiceSession:
    """The team the service holds, its loop thread and its commands.

    Every character of the team can be taken over by an operator
    (:meth:`command_character`); with ``herder`` the team gets one more, for the operator
    to herd the group with.

    Args:
        team: The assembled team (with ``--emulate`` already applied if wanted).
        folder: Run folder for ``telemetry.mcap`` (created if missing).
        clock: Time source that paces the loop (the wall clock).
        gate_duration_s: Plant time of the pre-deployment dry run.
        herder: Add a character the operator drives (:data:`HERDER_NAME`).

    Attributes:
        team: The team as it runs now (changed by :meth:`set_parameters`).
        timing: The loop's timing figures.
    """

    def __init__(
        self,
        team: Team,
        folder: Path,
        *,
        clock: Clock | None = None,
        gate_duration_s: float = DEFAULT_GATE_DURATION_S,
        herder: bool = False,
    ) -> None:
        team = operable_team(team, herder=herder)
        self.team = team
        self.folder = folder
        self._clock: Clock = clock if clock is not None else WallClock()
        self._gate_duration_s = gate_duration_s
        self.timing = LoopTiming(team.rates.control_period_s)
        self._mode = Mode.STARTING
        self._mode_lock = threading.Lock()
        self._commands: queue.SimpleQueue[_Command] = queue.SimpleQueue()
        self._closing = threading.Event()
        self._started = threading.Event()
        self._thread: threading.Thread | None = None
        self._plant: Plant | None = None
        self._telemetry: McapTelemetry | None = None
        self._navigation: NavigationController = team.navigation()
        self._locomotion: Locomotor = team.locomotion()
        self._state: PlantState | None = None
        self._desired: DesiredVelocity | None = None  # published with the state, when driving
        self._renavigate = True  # the next driving cycle runs navigation whatever its index
        self._snapshot_version = 0
        self._failure = ""
        self._stop_deadline_s = math.inf
        self._events: deque[dict[str, Any]] = deque(maxlen=_EVENTS_KEPT)
        self._pending_events: list[dict[str, Any]] = []
        self._events_lock = threading.Lock()
        self._last_faults: dict[str, str] = {}

    # --- life of the session ---------------------------------------------------------------

    def start(self) -> None:
        """Build and configure the plant, open telemetry, start the loop thread (disarmed).

        Raises:
            herdsman.controller.hal.HalError: the plant cannot be built or configured.
        """
        self.folder.mkdir(parents=True, exist_ok=True)
        rates = self.team.config.rates
        plant = self.team.create_plant()
        try:
            plant.configure()
            state = plant.read()
            # Compile (or load) the navigation kernels now, not in the first armed cycles.
            warm = self.team.navigation()
            for _ in range(2):
                warm.update(state, period_s=self.team.rates.navigation_period_s)
            self._telemetry = McapTelemetry(
                self.folder / TELEMETRY_FILE,
                self.team.spec,
                cycles_per_sample=max(1, round(rates.control_hz / rates.telemetry_hz)),
                team=team_description(self.team),
            )
        except BaseException:
            plant.shutdown()
            raise
        self._plant = plant
        self._locomotion = self.team.locomotion(plant)
        self._state = state
        self._set_mode(Mode.DISARMED)
        self._event("service", "started, disarmed")
        self._thread = threading.Thread(target=self._run, name="herdsman control loop", daemon=True)
        self._thread.start()
        self._started.wait(COMMAND_TIMEOUT_S)

    def close(self) -> None:
        """Controlled end: stop the loop, leave the actuators safe, close telemetry (idempotent)."""
        if self._mode is Mode.CLOSED:
            return
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=COMMAND_TIMEOUT_S * 2)
            if self._thread.is_alive():
                # The loop is stuck (a bus that never answers): stop the actuators from here.
                self.emergency_stop("the control loop did not end when the service stopped")
        plant = self._plant
        if plant is not None:
            plant.deactivate()
            plant.shutdown()
        if self._telemetry is not None:
            self._telemetry.close()
        self._set_mode(Mode.CLOSED)

    def __enter__(self) -> ServiceSession:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- what the API reads ----------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        """What the session is doing now.

        A latched emergency stop is reported as soon as the plant has latched it, also
        while the plant's stop still waits for a bus's transaction in flight.
        """
        mode = self._mode
        if mode in _LATCH_SHOWS and self.emergency_stop_reason is not None:
            return Mode.EMERGENCY_STOP
        return mode

    @property
    def plant(self) -> Plant | None:
        """The plant (``None`` before :meth:`start`)."""
        return self._plant

    @property
    def failure(self) -> str:
        """Why the loop's thread failed, or ``""``."""
        return self._failure

    @property
    def snapshot_version(self) -> int:
        """Grows by one with every new state the loop publishes."""
        return self._snapshot_version

    def timing_summary(self) -> TimingSummary:
        """The loop's timing figures now."""
        return self.timing.summary()

    def events(self) -> list[dict[str, Any]]:
        """The latest operator and health events, oldest first."""
        with self._events_lock:
            return list(self._events)

    def robots(self) -> list[dict[str, Any]]:
        """Every robot with its health, reason and last fault."""
        state = self._state
        out = []
        for index, robot in enumerate(self.team.spec.robots):
            health = "ok" if state is None else Health(int(state.health[index])).name.lower()
            reason = "" if state is None else state.health_reason[index]
            out.append(
                {
                    "index": index,
                    "name": robot.name,
                    "type": robot.robot_type,
                    "group": robot.group,
                    "health": health,
                    "reason": reason,
                    "last_fault": self._last_faults.get(robot.name, ""),
                    "max_speed_m_s": robot.limits.max_speed_m_s,
                }
            )
        return out

    def group_state(self) -> dict[str, Any]:
        """The latest state of the group, as the WebSocket stream sends it."""
        state, desired = self._state, self._desired
        if state is None:
            return {"version": self._snapshot_version, "mode": str(self.mode), "robots": []}
        speed = state.speed_m_s
        return {
            "version": self._snapshot_version,
            "mode": str(self.mode),
            "time_s": round(state.time_s, 4),
            "emergency_stop": self.emergency_stop_reason,
            "x_m": np.round(state.position_world_m[:, 0], 3).tolist(),
            "y_m": np.round(state.position_world_m[:, 1], 3).tolist(),
            "yaw_rad": np.round(state.yaw_rad, 3).tolist(),
            "speed_m_s": np.round(speed, 3).tolist(),
            "desired_speed_m_s": (
                np.round(desired.speed_m_s, 3).tolist() if desired is not None else None
            ),
            "health": [Health(int(h)).name.lower() for h in state.health],
            "contacts": state.contact_pairs.tolist(),
            "characters": [
                {
                    "name": character.name,
                    "operated": isinstance(character, OperatedCharacter) and character.operated,
                    "x_m": round(float(xy[0]), 3),
                    "y_m": round(float(xy[1]), 3),
                    "r_m": character.radius_m,
                }
                for character in self.team.obstacles.characters
                for xy in (character.position_at(state.time_s),)
            ],
        }

    def course(self) -> dict[str, Any]:
        """The course and static obstacles, for drawing the map."""
        path = self.team.path
        n_samples = 600
        s_m = np.linspace(0.0, path.length_m, n_samples, endpoint=not path.closed)
        centre = path.point_at(s_m)
        left, right = path.edges_xy(n_samples)
        static = self.team.obstacles.static
        return {
            "name": self.team.config.course.name,
            "closed": path.closed,
            "half_width_m": path.half_width_m,
            "length_m": round(path.length_m, 3),
            "centre_m": np.round(centre[:, :2], 3).tolist(),
            "left_edge_m": np.round(left, 3).tolist(),
            "right_edge_m": np.round(right, 3).tolist(),
            "circles": [
                {
                    "x_m": c.centre_xy_m[0],
                    "y_m": c.centre_xy_m[1],
                    "r_m": c.radius_m,
                    "name": c.name,
                }
                for c in static.circles
            ],
            "polygons": [
                {"vertices_m": np.round(p.vertices_xy_m, 3).tolist(), "name": p.name}
                for p in static.polygons
            ],
            "robots": [
                {"name": r.name, "group": r.group, "type": r.robot_type, "radius_m": r.radius_m}
                for r in self.team.spec.robots
            ],
        }

    @property
    def emergency_stop_reason(self) -> str | None:
        """Why the emergency stop is latched, or ``None``."""
        plant = self._plant
        return None if plant is None else plant.emergency_stop_reason

    def status(self) -> dict[str, Any]:
        """Mode, plant time, robot counts, loop timing and buses, for the status endpoint."""
        state = self._state
        counts = {"ok": 0, "stale": 0, "fault": 0}
        if state is not None:
            values = np.bincount(state.health.astype(np.intp), minlength=len(Health))
            counts = {
                "ok": int(values[Health.OK]),
                "stale": int(values[Health.STALE]),
                "fault": int(values[Health.FAULT]),
            }
        timing = self.timing.summary()
        return {
            "team": self.team.config.name,
            "backend": self.team.backend,
            "mode": str(self.mode),
            "time_s": None if state is None else round(state.time_s, 4),
            "emergency_stop": self.emergency_stop_reason,
            "failure": self._failure,
            "robots": counts,
            "has_devices": self.team.has_hardware,
            "loop": timing.__dict__,
            "buses": self.bus_status(),
            "navigation": self.team.config.navigation.model_dump(),
            "course": self.team.config.course.name,
            "telemetry": str(self.folder / TELEMETRY_FILE),
        }

    def bus_status(self) -> dict[str, Any]:
        """Per bus of robots on devices: transport up or not, cause, reconnect attempts."""
        plant = self._plant
        status_of = getattr(plant, "bus_status", None)
        if plant is None or status_of is None:
            return {}
        return {name: status.__dict__ for name, status in status_of().items()}

    # --- commands ----------------------------------------------------------------------------

    def arm(self, *, override_gate: bool = False, operator: str = "") -> GateReport | None:
        """Activate the team from its measured state; navigation drives from the next cycle.

        A team with robots on devices first passes the pre-deployment gate, unless
        ``override_gate`` (the override is logged with ``operator``).

        Returns:
            The gate's report, or ``None`` when no gate was run.

        Raises:
            GateRefusedError: the dry run found contacts, robots outside the edges, inside
                obstacles or beyond their limits.
            CommandRefusedError: latched emergency stop, failed session, or already armed.
        """
        self._refuse_unless(Mode.DISARMED, "arm")
        report = None
        if self.team.has_hardware:
            state = self._state
            assert state is not None
            report = run_gate(
                self.team, state.position_world_m, state.yaw_rad, duration_s=self._gate_duration_s
            )
            if not report.passed:
                if not override_gate:
                    self._event("gate", f"arming refused: {GateRefusedError(report)}")
                    raise GateRefusedError(report)
                self._event(
                    "gate",
                    f"gate overridden by {operator or 'an operator'}: {GateRefusedError(report)}",
                )

        def activate() -> None:
            self._refuse_unless(Mode.DISARMED, "arm")
            plant = self._require_plant()
            try:
                plant.activate()
            except Exception as err:
                # Activation failed part-way (e.g. a bus lost while its devices were being
                # enabled): the devices enabled before it must not stay so. Whatever failed,
                # the emergency stop is the one stop an inactive plant has.
                text = f"arming failed: {type(err).__name__}: {err}"
                plant.emergency_stop(text)
                self._set_mode(Mode.EMERGENCY_STOP)
                raise CommandRefusedError(f"cannot arm: {text}; re-arm first") from err
            reason = plant.emergency_stop_reason
            if reason is not None:
                # Latched while the plant was activating: that stop may have gone out before
                # the devices were enabled. Stopping the now active plant again stops them.
                plant.emergency_stop(reason)
                raise CommandRefusedError(f"cannot arm: emergency stop latched ({reason})")
            self._renavigate = True
            self._set_mode(Mode.ARMED)
            # Published now: a bus lost while arming shows at once as its robots' fault.
            self._publish(plant.read())

        self._on_loop("arm", activate)
        self._event("arm", f"armed by {operator or 'an operator'}")
        return report

    def stop(self, *, operator: str = "") -> None:
        """Controlled stop: brake to rest within the robots' limits, then disarm.

        Raises:
            CommandRefusedError: the team is not armed.
        """

        def begin_stop() -> None:
            self._refuse_unless(Mode.ARMED, "stop")
            spec = self.team.spec
            accel = np.maximum(spec.max_accel_m_s2, 1e-3)
            state = self._state
            speed = np.zeros(spec.n_robots) if state is None else state.speed_m_s
            self._stop_deadline_s = (
                self._clock.now_s() + float(np.max(speed / accel)) + _STOP_TIMEOUT_MARGIN_S
            )
            self._set_mode(Mode.STOPPING)

        self._on_loop("stop", begin_stop)
        self._event("stop", f"controlled stop by {operator or 'an operator'}")

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """Latch the emergency stop now, on this thread, in any state; never raises."""
        plant = self._plant
        text = str(reason) or "emergency stop"
        if plant is not None:
            plant.emergency_stop(text)
        if self._mode not in (Mode.FAILED, Mode.CLOSED, Mode.STARTING):
            self._set_mode(Mode.EMERGENCY_STOP)
        self._event("emergency_stop", text)

    def rearm(self, *, operator: str = "") -> None:
        """Unlatch the emergency stop and clear the robots' faults; stays disarmed.

        A robot whose faults cannot be cleared yet (its bus still lost, a device still
        faulted) stays faulted, with an event saying why; the others are re-armed.

        Raises:
            CommandRefusedError: the session failed or is closed.
        """

        def release() -> list[str]:
            if self._mode in (Mode.FAILED, Mode.CLOSED, Mode.STARTING):
                raise CommandRefusedError(f"cannot re-arm: the session is {self._mode}")
            if self._mode in (Mode.ARMED, Mode.STOPPING):
                raise CommandRefusedError("cannot re-arm while armed: stop or emergency-stop first")
            plant = self._require_plant()
            plant.release_emergency_stop()
            kept: list[str] = []
            if isinstance(plant, FaultInjection):
                state = plant.read()
                for index in np.flatnonzero(state.health == Health.FAULT):
                    try:
                        plant.clear_fault(int(index))
                    except HalError as err:
                        # Its bus is still lost or a device still faults: that robot stays
                        # faulted (the plant says so in its health), the others are re-armed.
                        kept.append(f"{self.team.spec.robots[index].name} stays faulted: {err}")
            self._set_mode(Mode.DISARMED)
            # Published now, so a caller reading the robots after re-arm sees them cleared.
            self._publish(plant.read())
            return kept

        kept: list[str] = self._on_loop("rearm", release)
        self._event("rearm", f"re-armed by {operator or 'an operator'}; disarmed until armed")
        for message in kept:
            self._event("rearm", message)

    def set_parameters(
        self, navigation: Mapping[str, Any], *, course: str | None = None, operator: str = ""
    ) -> ParameterChange:
        """Change navigation parameters (and the course) from the next navigation update.

        Raises:
            ParameterError: a key that cannot be changed or a value the rules refuse.
            CommandRefusedError: the session failed or is closed.
        """
        if self._mode in (Mode.FAILED, Mode.CLOSED):
            raise CommandRefusedError(f"cannot change parameters: the session is {self._mode}")
        change = changed_team(self.team, navigation, course=course)
        navigator = change.team.navigation()
        locomotor = change.team.locomotion(self._plant)

        def swap() -> None:
            self.team = change.team
            self._navigation = navigator
            self._locomotion = locomotor
            self._renavigate = True
            state = self._state
            if course is not None and self._telemetry is not None and state is not None:
                self._telemetry.log_team(team_description(change.team), state.time_s)

        self._on_loop("set_parameters", swap)
        detail = ", ".join(f"{key}={value!r}" for key, value in navigation.items())
        if course is not None:
            detail = ", ".join(part for part in (detail, f"course={course!r}") if part)
        self._event("parameters", f"changed by {operator or 'an operator'}: {detail}")
        return change

    def characters(self) -> list[dict[str, Any]]:
        """The characters an operator can drive: name, size, top speed, whether taken over."""
        return [
            {
                "name": c.name,
                "radius_m": c.radius_m,
                "speed_m_s": c.speed_m_s,
                "operated": c.operated,
                "scripted": c.script is not None,
            }
            for c in self._operated_characters()
        ]

    def command_character(
        self,
        name: str,
        *,
        velocity_xy_m_s: tuple[float, float] | None = None,
        target_xy_m: tuple[float, float] | None = None,
        operator: str = "",
    ) -> dict[str, Any]:
        """Drive character ``name``: a velocity (clamped to its top speed) or a target.

        The first command takes it over from its script. Exactly one of the two is given.

        Raises:
            KeyError: no character of that name.
            ValueError: neither or both given, or a value that is not finite.
        """
        matches = [c for c in self._operated_characters() if c.name == name]
        if not matches:
            raise KeyError(name)
        if (velocity_xy_m_s is None) == (target_xy_m is None):
            raise ValueError("give either velocity_xy_m_s or target_xy_m")
        character = matches[0]
        state = self._state
        now_s = 0.0 if state is None else state.time_s
        first = not character.operated
        if velocity_xy_m_s is not None:
            character.command_velocity(velocity_xy_m_s, now_s)
        else:
            assert target_xy_m is not None
            character.command_target(target_xy_m, now_s)
        if first:
            self._event("character", f"{name} taken over by {operator or 'an operator'}")
        position = character.position_at(now_s)
        return {"name": name, "x_m": float(position[0]), "y_m": float(position[1])}

    def set_point_of_interest(
        self, x_m: float, y_m: float, *, operator: str = ""
    ) -> dict[str, Any]:
        """Simulate the robots nearest (x, y) in full (a team on backend ``mujoco_lod``).

        Returns:
            The point and the robots articulated when the command was taken (the choice
            is made again at the plant's next review).

        Raises:
            CommandRefusedError: the team's plant has no level of detail, or the loop is
                not running.
            ValueError: a coordinate that is not finite.
        """
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise ValueError(f"a point of interest is two finite numbers, got ({x_m}, {y_m})")
        plant = self._require_plant()
        if not isinstance(plant, LevelOfDetail):
            raise CommandRefusedError(
                "cannot set a point of interest: the team's plant simulates every robot in "
                "full (backend mujoco_lod has a level of detail)"
            )

        def apply() -> list[str]:
            plant.set_point_of_interest(x_m, y_m)
            names = [robot.name for robot in self.team.spec.robots]
            return [names[i] for i in np.flatnonzero(plant.articulated_mask)]

        articulated = self._on_loop("set the point of interest", apply)
        self._event(
            "level of detail",
            f"point of interest ({x_m:.1f}, {y_m:.1f}) m set by {operator or 'an operator'}",
        )
        return {"x_m": float(x_m), "y_m": float(y_m), "articulated": articulated}

    def _operated_characters(self) -> list[OperatedCharacter]:
        return [c for c in self.team.obstacles.characters if isinstance(c, OperatedCharacter)]

    # --- internals -------------------------------------------------------------------------

    def _refuse_unless(self, wanted: Mode, command: str) -> None:
        if self.emergency_stop_reason is not None:
            raise CommandRefusedError(
                f"cannot {command}: emergency stop latched ({self.emergency_stop_reason}); "
                "re-arm first"
            )
        if self._mode is not wanted:
            raise CommandRefusedError(f"cannot {command}: the team is {self._mode}, not {wanted}")

    def _require_plant(self) -> Plant:
        if self._plant is None:
            raise CommandRefusedError("the session has not started")
        return self._plant

    def _set_mode(self, mode: Mode) -> None:
        with self._mode_lock:
            self._mode = mode

    def _on_loop(self, name: str, apply: Callable[[], Any]) -> Any:
        """Run ``apply`` on the loop's thread between two cycles; its result or its error."""
        if self._thread is None or not self._thread.is_alive():
            raise CommandRefusedError(f"cannot {name}: the control loop is not running")
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._commands.put(_Command(name, apply, future))
        try:
            return future.result(timeout=COMMAND_TIMEOUT_S)
        except concurrent.futures.TimeoutError as err:
            raise CommandRefusedError(
                f"cannot {name}: the control loop did not take the command within "
                f"{COMMAND_TIMEOUT_S:g} s"
            ) from err

    def _event(self, kind: str, message: str) -> None:
        state = self._state
        event = {
            "kind": kind,
            "message": message,
            "time_s": None if state is None else round(state.time_s, 4),
        }
        _LOG.info("%s: %s", kind, message)
        with self._events_lock:
            self._events.append(event)
            self._pending_events.append(event)

    def _apply_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            if not command.result.set_running_or_notify_cancel():
                continue
            try:
                command.result.set_result(command.apply())
            except BaseException as err:  # handed to the caller, who raises it
                command.result.set_exception(err)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as err:  # the thread must leave the actuators safe, whatever
            self._failure = f"{type(err).__name__}: {err}"
            _LOG.exception("the control loop failed")
            plant = self._plant
            if plant is not None:
                plant.emergency_stop(f"control loop failed: {self._failure}")
            self._set_mode(Mode.FAILED)
            self._event("failure", f"control loop failed: {self._failure}")
        finally:
            self._started.set()
            self._refuse_pending()

    def _refuse_pending(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            if command.result.set_running_or_notify_cancel():
                command.result.set_exception(
                    CommandRefusedError(f"cannot {command.name}: the control loop has ended")
                )

    def _loop(self) -> None:
        plant = self._require_plant()
        telemetry = self._telemetry
        clock = self._clock
        rates = self.team.rates
        period_s = rates.control_period_s
        state = plant.read()
        start_time_s = state.time_s
        wall_start_s = clock.now_s()
        disabled = JointCommands.disabled(self.team.spec)
        navigated_desired: DesiredVelocity | None = None
        index = 0
        self._started.set()
        while not self._closing.is_set():
            cycle_start_s = clock.now_s()
            self._apply_commands()
            state = plant.read()
            mode = self._mode
            navigated = False
            requested = sent = disabled
            driving = (
                mode in (Mode.ARMED, Mode.STOPPING)
                and plant.emergency_stop_reason is None
                and plant.lifecycle_state is LifecycleState.ACTIVE
            )
            desired: DesiredVelocity | None = None
            if driving:
                every = self.team.rates.cycles_per_navigation
                if self._renavigate or navigated_desired is None or index % every == 0:
                    active = np.asarray(state.health != Health.FAULT, dtype=np.bool_)
                    navigated_desired = self._navigation.update(
                        state, period_s=self.team.rates.navigation_period_s, active=active
                    )
                    self._renavigate = False
                    navigated = True
                desired = navigated_desired
                if mode is Mode.STOPPING:
                    desired = DesiredVelocity(state.yaw_rad, np.zeros(state.n_robots))
                requested = self._locomotion.commands(state, desired)
                try:
                    sent = plant.write(requested)
                except LifecycleError:
                    # An emergency stop latched between the check and the write.
                    if plant.emergency_stop_reason is None:
                        raise
                    requested = sent = disabled
            if plant.emergency_stop_reason is not None and mode is not Mode.EMERGENCY_STOP:
                self._set_mode(Mode.EMERGENCY_STOP)
            elif mode is Mode.STOPPING and (
                float(np.max(state.speed_m_s, initial=0.0)) < _STOPPED_SPEED_M_S
                or clock.now_s() > self._stop_deadline_s
            ):
                plant.deactivate()
                self._set_mode(Mode.DISARMED)
            self._desired = desired
            if desired is None:
                desired = DesiredVelocity(state.yaw_rad, np.zeros(state.n_robots))
            self._publish(state)
            if isinstance(plant, HealthWarnings):
                for warning in plant.drain_warnings():
                    name = self.team.spec.robots[warning.robot_index].name
                    self._event("warning", f"{name}: {warning.reason}")
            record = CycleRecord(index, state.time_s, state, desired, requested, sent, navigated)
            if telemetry is not None:
                telemetry.on_cycle(record)
                self._log_events(telemetry, state.time_s)
            next_index = index + 1
            plant.advance(start_time_s + next_index * period_s)
            end_s = clock.now_s()
            deadline_s = wall_start_s + next_index * period_s
            overrun = end_s > deadline_s
            skipped = 0
            if overrun:
                # Drop the ticks already lost, keeping the schedule's phase.
                skipped = int((end_s - deadline_s) / period_s)
                if skipped:
                    next_index += skipped
                    plant.advance(start_time_s + next_index * period_s)
            else:
                clock.sleep_until(deadline_s)
            self.timing.record(
                start_s=cycle_start_s,
                compute_s=end_s - cycle_start_s,
                overrun=overrun,
                skipped=skipped,
            )
            index = next_index

    def _publish(self, state: PlantState) -> None:
        previous = self._state
        self._state = state
        self._snapshot_version += 1
        if previous is None:
            return
        changed = np.flatnonzero(state.health != previous.health)
        for robot_index in changed:
            name = self.team.spec.robots[robot_index].name
            health = Health(int(state.health[robot_index])).name.lower()
            reason = state.health_reason[robot_index]
            if health == "fault":
                self._last_faults[name] = reason
            self._event("health", f"{name}: {health}" + (f" ({reason})" if reason else ""))

    def _log_events(self, telemetry: McapTelemetry, time_s: float) -> None:
        with self._events_lock:
            pending, self._pending_events = self._pending_events, []
        for event in pending:
            if event["kind"] != "health":  # health changes are logged by the telemetry itself
                telemetry.log_event({"time_s": round(time_s, 6), **event})
