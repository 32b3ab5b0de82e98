"""A live, read-only Foxglove WebSocket server of a served team (``serve --foxglove-port N``).

:class:`FoxgloveLive` serves the group as the Foxglove app shows it live ("Open
connection", ``ws://HOST:PORT``), through the foxglove-sdk's WebSocket server:

=====================  ========================  ===============================================
topic                  schema                    content
=====================  ========================  ===============================================
``/herdsman/poses``    ``foxglove.PosesInFrame``  every robot's pose in frame ``world`` (the
                                                 first :data:`MAX_ROBOTS`)
``/herdsman/scene``    ``foxglove.SceneUpdate``   entity ``robots``: a disc per robot (its
                                                 footprint; its group's colour, yellow when
                                                 stale, red when faulted) and an arrow along
                                                 its heading; entity ``course``: the centre
                                                 line, both edges and the static obstacles,
                                                 sent at the start and again whenever a
                                                 client subscribes to the topic
``/herdsman/group``    JSON                      :meth:`ServiceSession.group_state` as the
                                                 HTTP stream sends it
``/herdsman/status``   JSON                      :meth:`ServiceSession.status` (mode, e-stop,
                                                 robot counts, loop timing, buses)
=====================  ========================  ===============================================

Messages are stamped with the wall clock (a live view); the plant time is in the JSON.

Read-only: the server advertises no capability (no client publishing, no services, no
parameters), so a client can only subscribe. It has no token either: bound beyond the
loopback (``--host``), anyone who reaches the port can watch.

The server polls the session's public methods from its own thread at the telemetry rate
(it needs no hook in the control loop) and publishes only when the loop has published a
new state. The foxglove-sdk speaks the ``foxglove.sdk.v1`` WebSocket subprotocol; its
server refuses the older ``foxglove.websocket.v1``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Final, Protocol

import foxglove
from foxglove import Channel, Context
from foxglove import messages as fm
from foxglove.channels import PosesInFrameChannel, SceneUpdateChannel
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer

__all__ = ["MAX_ROBOTS", "FoxgloveLive", "FoxgloveLiveError", "LiveSource"]

_LOG = logging.getLogger(__name__)

MAX_ROBOTS: Final = 1000
"""Robots drawn and posed at most (as the telemetry's poses)."""
FRAME: Final = "world"
_DISC_HEIGHT_M: Final = 0.15
_GROUP_COLOURS: Final = (
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)
_STALE: Final = fm.Color(r=1.0, g=0.85, b=0.0, a=1.0)
_FAULT: Final = fm.Color(r=0.85, g=0.1, b=0.1, a=1.0)
_GROUP_STATE_SCHEMA: Final[dict[str, Any]] = {
    "type": "object",
    "properties": {
        "mode": {"type": "string"},
        "time_s": {"type": "number"},
        "x_m": {"type": "array", "items": {"type": "number"}},
        "y_m": {"type": "array", "items": {"type": "number"}},
        "yaw_rad": {"type": "array", "items": {"type": "number"}},
        "speed_m_s": {"type": "array", "items": {"type": "number"}},
        "health": {"type": "array", "items": {"type": "string"}},
    },
}


class FoxgloveLiveError(RuntimeError):
    """The server could not start (the port is taken, the address is not this machine's)."""


class LiveSource(Protocol):
    """What the server reads of a session (:class:`ServiceSession`'s public methods)."""

    def group_state(self) -> dict[str, Any]:
        """The latest state of the group (positions, yaws, speeds, health, version)."""
        ...

    def status(self) -> dict[str, Any]:
        """Mode, plant time, robot counts, loop timing."""
        ...

    def course(self) -> dict[str, Any]:
        """The course's centre line and edges, the static obstacles and the robots."""
        ...


def _point(x_m: float, y_m: float, z_m: float = 0.0) -> fm.Point3:
    return fm.Point3(x=float(x_m), y=float(y_m), z=float(z_m))


def _pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> fm.Pose:
    half = yaw_rad / 2.0
    return fm.Pose(
        position=fm.Vector3(x=float(x_m), y=float(y_m), z=float(z_m)),
        orientation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)),
    )


def _timestamp(time_ns: int) -> fm.Timestamp:
    seconds, nanoseconds = divmod(time_ns, 1_000_000_000)
    return fm.Timestamp(sec=seconds, nsec=nanoseconds)


def course_entity(course: dict[str, Any], *, time_ns: int) -> fm.SceneEntity:
    """The course as one scene entity: centre line (dashed grey), edges, static obstacles.

    Args:
        course: :meth:`ServiceSession.course`'s answer.
        time_ns: The entity's timestamp (wall clock, ns).
    """
    grey = fm.Color(r=0.45, g=0.45, b=0.45, a=1.0)
    dark = fm.Color(r=0.25, g=0.25, b=0.25, a=1.0)
    centre_type = (
        fm.LinePrimitiveLineType.LineLoop
        if course["closed"]
        else fm.LinePrimitiveLineType.LineStrip
    )
    lines = [
        fm.LinePrimitive(
            type=centre_type,
            thickness=0.05,
            points=[_point(x, y) for x, y in course["centre_m"]],
            color=fm.Color(r=0.3, g=0.3, b=0.3, a=0.6),
        ),
        *(
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip,
                thickness=0.1,
                points=[_point(x, y) for x, y in course[edge]],
                color=grey,
            )
            for edge in ("left_edge_m", "right_edge_m")
        ),
        *(
            fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineLoop,
                thickness=0.1,
                points=[_point(x, y) for x, y in polygon["vertices_m"]],
                color=dark,
            )
            for polygon in course.get("polygons", [])
        ),
    ]
    cylinders = [
        fm.CylinderPrimitive(
            pose=_pose(circle["x_m"], circle["y_m"], 0.0, z_m=0.25),
            size=fm.Vector3(x=2.0 * circle["r_m"], y=2.0 * circle["r_m"], z=0.5),
            bottom_scale=1.0,
            top_scale=1.0,
            color=dark,
        )
        for circle in course.get("circles", [])
    ]
    return fm.SceneEntity(
        timestamp=_timestamp(time_ns),
        frame_id=FRAME,
        id="course",
        lines=lines,
        cylinders=cylinders,
    )


def robots_entity(
    state: dict[str, Any], robots: list[dict[str, Any]], *, time_ns: int
) -> fm.SceneEntity:
    """The robots as one scene entity: a footprint disc and a heading arrow each.

    Args:
        state: :meth:`ServiceSession.group_state`'s answer.
        robots: ``course()["robots"]``: name, group and ``radius_m`` of each robot.
        time_ns: The entity's timestamp (wall clock, ns).
    """
    groups = sorted({str(robot["group"]) for robot in robots})
    colour_of = {
        group: fm.Color(r=c[0], g=c[1], b=c[2], a=1.0)
        for group, c in zip(
            groups,
            (_GROUP_COLOURS[i % len(_GROUP_COLOURS)] for i in range(len(groups))),
            strict=True,
        )
    }
    cylinders = []
    arrows = []
    n = min(len(state.get("x_m", [])), len(robots), MAX_ROBOTS)
    for index in range(n):
        x, y, yaw = state["x_m"][index], state["y_m"][index], state["yaw_rad"][index]
        radius = float(robots[index]["radius_m"])
        health = state["health"][index]
        colour = {"stale": _STALE, "fault": _FAULT}.get(
            health, colour_of[str(robots[index]["group"])]
        )
        cylinders.append(
            fm.CylinderPrimitive(
                pose=_pose(x, y, yaw, z_m=_DISC_HEIGHT_M / 2.0),
                size=fm.Vector3(x=2.0 * radius, y=2.0 * radius, z=_DISC_HEIGHT_M),
                bottom_scale=1.0,
                top_scale=1.0,
                color=colour,
            )
        )
        arrows.append(
            fm.ArrowPrimitive(
                pose=_pose(x, y, yaw, z_m=_DISC_HEIGHT_M + 0.02),
                shaft_length=1.2 * radius,
                shaft_diameter=0.25 * radius,
                head_length=0.6 * radius,
                head_diameter=0.6 * radius,
                color=fm.Color(r=0.1, g=0.1, b=0.1, a=1.0),
            )
        )
    return fm.SceneEntity(
        timestamp=_timestamp(time_ns),
        frame_id=FRAME,
        id="robots",
        cylinders=cylinders,
        arrows=arrows,
    )


def poses_message(state: dict[str, Any], *, time_ns: int) -> fm.PosesInFrame:
    """Every robot's pose (the first :data:`MAX_ROBOTS`) in frame ``world``."""
    n = min(len(state.get("x_m", [])), MAX_ROBOTS)
    return fm.PosesInFrame(
        timestamp=_timestamp(time_ns),
        frame_id=FRAME,
        poses=[_pose(state["x_m"][i], state["y_m"][i], state["yaw_rad"][i]) for i in range(n)],
    )


SCENE_TOPIC: Final = "/herdsman/scene"


class _CourseOnSubscribe(ServerListener):
    """Asks for the course to be sent again when a client subscribes to the scene.

    Runs on the SDK's threads: it only sets an event the publishing thread reads.
    """

    def __init__(self, wanted: threading.Event) -> None:
        self._wanted = wanted

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """A client subscribed: the scene's subscribers need the course."""
        if channel.topic == SCENE_TOPIC:
            self._wanted.set()


class FoxgloveLive:
    """A read-only Foxglove WebSocket server publishing a session's group live.

    Args:
        source: The session (anything with ``group_state``, ``status`` and ``course``).
        host: Address to bind (``--host``: 127.0.0.1 by default).
        port: Port to bind (0: a free one; :attr:`port` tells which).
        rate_hz: How often the session is polled (the team's telemetry rate).
        name: Server name the app shows.

    Use as a context manager, or :meth:`start` then :meth:`close` (safe twice).
    """

    def __init__(
        self,
        source: LiveSource,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        rate_hz: float = 10.0,
        name: str = "herdsman",
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self._source = source
        self._host = host
        self._requested_port = port
        self._period_s = 1.0 / rate_hz
        self._name = name
        # A context of its own: the channels reach this server only, never the SDK's
        # global context (which other code in the process may log to).
        self._context = Context()
        self._server: WebSocketServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._poses = PosesInFrameChannel("/herdsman/poses", context=self._context)
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        self._group = Channel("/herdsman/group", schema=_GROUP_STATE_SCHEMA, context=self._context)
        self._status = Channel("/herdsman/status", schema={"type": "object"}, context=self._context)
        self._robots: list[dict[str, Any]] = []
        self._course: dict[str, Any] | None = None
        self._last_version: object = None
        self._course_wanted = threading.Event()
        self._course_wanted.set()
        self.published = 0
        """Ticks published so far (a tick: poses, scene, group and status)."""

    @property
    def port(self) -> int:
        """The port the server listens on (after :meth:`start`)."""
        if self._server is None:
            raise RuntimeError("the Foxglove server is not running")
        return self._server.port

    def start(self) -> None:
        """Bind the server and start polling the session.

        Raises:
            FoxgloveLiveError: the server cannot bind ``host:port``.
        """
        if self._server is not None:
            return
        self._course = self._source.course()
        self._robots = list(self._course.get("robots", []))
        try:
            self._server = foxglove.start_server(
                name=self._name,
                host=self._host,
                port=self._requested_port,
                capabilities=[],  # read-only: no client publishing, services or parameters
                server_listener=_CourseOnSubscribe(self._course_wanted),
                context=self._context,
            )
        except RuntimeError as err:  # the SDK reports a bind failure as a RuntimeError
            raise FoxgloveLiveError(
                f"cannot serve Foxglove on {self._host}:{self._requested_port}: {err}"
            ) from err
        self._thread = threading.Thread(target=self._run, name="herdsman foxglove", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop polling, close the channels and the server. Safe twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        server, self._server = self._server, None
        if server is not None:
            server.stop()
        for channel in (self._poses, self._scene, self._group, self._status):
            channel.close()

    def __enter__(self) -> FoxgloveLive:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                self.publish_once()
            except Exception:  # a bad tick must not end the live view; it is logged
                _LOG.exception("publishing to Foxglove failed")
            next_s += self._period_s
            now_s = time.monotonic()
            if next_s < now_s:  # late (a slow host): keep the rate, drop the lost ticks
                next_s = now_s + self._period_s
            self._stop.wait(next_s - now_s)

    def publish_once(self) -> bool:
        """Publish the session's latest state if it is new; whether something was sent."""
        time_ns = time.time_ns()
        if self._course is not None and self._course_wanted.is_set():
            self._course_wanted.clear()
            self._scene.log(
                fm.SceneUpdate(entities=[course_entity(self._course, time_ns=time_ns)]),
                log_time=time_ns,
            )
        state = self._source.group_state()
        version = state.get("version")
        if version == self._last_version or "x_m" not in state:
            return False
        self._last_version = version
        self._poses.log(poses_message(state, time_ns=time_ns), log_time=time_ns)
        self._scene.log(
            fm.SceneUpdate(entities=[robots_entity(state, self._robots, time_ns=time_ns)]),
            log_time=time_ns,
        )
        self._group.log({k: v for k, v in state.items() if k != "version"}, log_time=time_ns)
        self._status.log(self._source.status(), log_time=time_ns)
        self.published += 1
        return True
