"""The service's HTTP API, WebSocket stream and operator console (FastAPI).

Endpoints (JSON; the OpenAPI schema is at ``/openapi.json``, interactive docs at ``/docs``):

=========================  =====================================================================
``GET /api/status``        mode, plant time, robot counts, loop timing, buses, parameters
``GET /api/robots``        every robot with its health, reason and last fault
``GET /api/course``        the course, its edges, static obstacles, robot names and sizes
``GET /api/state``         the group's latest state (what the stream sends)
``GET /api/events``        the latest operator, gate and health events
``POST /api/arm``          activate; robots on devices pass the pre-deployment gate first
``POST /api/stop``         controlled stop, then disarmed
``POST /api/emergency-stop``  latched emergency stop — always accepted, needs no token
``POST /api/rearm``        unlatch the emergency stop and clear faults (stays disarmed)
``PATCH /api/parameters``  change navigation parameters / the course while running
``GET /api/characters``    the characters an operator can drive
``POST /api/characters/N`` drive character N: a velocity or a target (takes it over)
``WS /api/stream``         the group's state at the telemetry rate
``GET /``                  the operator console
=========================  =====================================================================

Who may call what is :mod:`herdsman.service.http.security`'s.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from importlib import resources
from typing import Any, Final

from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from herdsman.service.http.security import AccessPolicy, BodySizeLimit
from herdsman.service.operation.parameters import ParameterError
from herdsman.service.operation.session import (
    CommandRefusedError,
    GateRefusedError,
    ServiceSession,
)

__all__ = ["create_app"]

_CONSOLE_FILES: Final = {
    "console.js": "text/javascript",
    "console.css": "text/css",
}
_STREAM_IDLE_S: Final = 0.005


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ArmRequest(_Body):
    """Arm the team."""

    override_gate: bool = Field(
        default=False,
        description="arm although the pre-deployment dry run found problems (logged)",
    )
    operator: str = Field(default="", max_length=100, description="who asks (logged)")


class OperatorRequest(_Body):
    """A command that only names who asks."""

    operator: str = Field(default="", max_length=100, description="who asks (logged)")


class EmergencyStopRequest(_Body):
    """Latch the emergency stop."""

    reason: str = Field(
        default="emergency stop (operator)", min_length=1, max_length=200, description="logged"
    )


class HerdingChange(_Body):
    """Herding keys to change (each optional)."""

    spacing_m: float | None = None
    n_neighbours: int | None = None
    view_radius_m: float | None = None
    fov_deg: float | None = None
    kp_per_s: float | None = None
    kd: float | None = None
    weight: float | None = None
    velocity_matching_weight: float | None = None
    speed_gain_per_s: float | None = None


class NavigationChange(_Body):
    """``[navigation]`` keys to change (each optional); the team file's rules apply."""

    nominal_speed_m_s: float | None = None
    lookahead_s: float | None = None
    edge_margin_m: float | None = None
    heading_gain_per_s: float | None = None
    keep_lane: bool | None = None
    herding: HerdingChange | None = None


class ParametersRequest(_Body):
    """A change of navigation parameters and/or the course."""

    navigation: NavigationChange = Field(default_factory=NavigationChange)
    course: str | None = Field(
        default=None, min_length=1, max_length=100, description="a shipped course's name"
    )
    operator: str = Field(default="", max_length=100, description="who asks (logged)")


class CharacterCommand(_Body):
    """Drive a character: a velocity or a target, exactly one."""

    velocity_xy_m_s: tuple[float, float] | None = Field(
        default=None, description="velocity in the world frame (clamped to the top speed)"
    )
    target_xy_m: tuple[float, float] | None = Field(
        default=None, description="where to head at the top speed, stopping there"
    )
    operator: str = Field(default="", max_length=100, description="who asks (logged)")


class PointOfInterest(_Body):
    """Where the robots run their articulated model (simulation level of detail)."""

    x_m: float = Field(description="x of the point, in m")
    y_m: float = Field(description="y of the point, in m")
    operator: str = Field(default="", max_length=100, description="who asks (logged)")


def _finite(value: Any) -> Any:
    """JSON-safe figures: a non-finite float becomes ``None``."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value


def create_app(session: ServiceSession, policy: AccessPolicy) -> Any:
    """The ASGI application serving ``session`` under ``policy``.

    Returns:
        The FastAPI app wrapped in the request-size limit.
    """
    app = FastAPI(
        title="herdsman",
        summary="Control service for a group of robots",
        version="1",
    )

    def origin_checked(request: Request) -> None:
        if not policy.origin_ok(request.headers.get("origin")):
            raise HTTPException(403, "cross-origin request refused")

    def token_required(request: Request) -> None:
        origin_checked(request)
        if not policy.token_ok(request.headers.get("authorization")):
            raise HTTPException(
                401,
                "this call needs the service's token: Authorization: Bearer TOKEN",
                headers={"WWW-Authenticate": "Bearer"},
            )

    def read_allowed(request: Request) -> None:
        origin_checked(request)
        if not policy.loopback_only:
            token_required(request)

    change = [Depends(token_required)]
    read = [Depends(read_allowed)]

    @app.exception_handler(CommandRefusedError)
    async def refused(request: Request, err: CommandRefusedError) -> JSONResponse:
        body: dict[str, Any] = {"detail": str(err)}
        if isinstance(err, GateRefusedError):
            body["gate"] = err.report.as_dict()
        return JSONResponse(status_code=409, content=body)

    @app.exception_handler(RequestValidationError)
    async def bad_body(request: Request, err: RequestValidationError) -> JSONResponse:
        # The default answer echoes the input, which may hold NaN (not JSON): name the key
        # and the rule only.
        problems = [
            {
                "key": ".".join(str(part) for part in error.get("loc", ()) if part != "body")
                or "body",
                "message": str(error.get("msg", "invalid")),
            }
            for error in err.errors()
        ]
        return JSONResponse(
            status_code=422,
            content={
                "detail": "; ".join(f"{p['key']}: {p['message']}" for p in problems),
                "problems": problems,
            },
        )

    @app.exception_handler(ParameterError)
    async def bad_parameters(request: Request, err: ParameterError) -> JSONResponse:
        return JSONResponse(
            status_code=422,
            content={
                "detail": str(err),
                "problems": [{"key": key, "message": message} for key, message in err.problems],
            },
        )

    @app.get("/api/status", dependencies=read)
    def status() -> dict[str, Any]:
        """Mode, plant time, robot counts, loop timing, buses and parameters."""
        return _finite(session.status())  # type: ignore[no-any-return]

    @app.get("/api/robots", dependencies=read)
    def robots() -> list[dict[str, Any]]:
        """Every robot with its health, reason and last fault."""
        return _finite(session.robots())  # type: ignore[no-any-return]

    @app.get("/api/course", dependencies=read)
    def course() -> dict[str, Any]:
        """The course, its edges and static obstacles, and the robots' names and sizes."""
        return _finite(session.course())  # type: ignore[no-any-return]

    @app.get("/api/state", dependencies=read)
    def state() -> dict[str, Any]:
        """The group's latest state."""
        return _finite(session.group_state())  # type: ignore[no-any-return]

    @app.get("/api/events", dependencies=read)
    def events() -> list[dict[str, Any]]:
        """The latest operator, gate and health events, oldest first."""
        return _finite(session.events())  # type: ignore[no-any-return]

    @app.post("/api/arm", dependencies=change)
    def arm(body: ArmRequest | None = None) -> dict[str, Any]:
        """Activate the team (robots on devices pass the pre-deployment gate first)."""
        body = body or ArmRequest()
        report = session.arm(override_gate=body.override_gate, operator=body.operator)
        return {"mode": str(session.mode), "gate": None if report is None else report.as_dict()}

    @app.post("/api/stop", dependencies=change)
    def stop(body: OperatorRequest | None = None) -> dict[str, Any]:
        """Controlled stop: brake to rest, then disarmed."""
        session.stop(operator=(body or OperatorRequest()).operator)
        return {"mode": str(session.mode)}

    @app.post("/api/emergency-stop", dependencies=[Depends(origin_checked)])
    def emergency_stop(body: EmergencyStopRequest | None = None) -> dict[str, Any]:
        """Latch the emergency stop. Always accepted; needs no token."""
        session.emergency_stop((body or EmergencyStopRequest()).reason)
        return {"mode": str(session.mode), "emergency_stop": session.emergency_stop_reason}

    @app.post("/api/rearm", dependencies=change)
    def rearm(body: OperatorRequest | None = None) -> dict[str, Any]:
        """Unlatch the emergency stop and clear faults; the team stays disarmed."""
        session.rearm(operator=(body or OperatorRequest()).operator)
        return {"mode": str(session.mode)}

    @app.patch("/api/parameters", dependencies=change)
    def parameters(body: ParametersRequest) -> dict[str, Any]:
        """Change navigation parameters and/or the course; validated like the team file."""
        navigation = body.navigation.model_dump(exclude_none=True)
        if not navigation.get("herding"):
            navigation.pop("herding", None)
        result = session.set_parameters(navigation, course=body.course, operator=body.operator)
        return {"navigation": result.applied, "course": result.course, "clamped": result.clamped}

    @app.get("/api/characters", dependencies=read)
    def characters() -> list[dict[str, Any]]:
        """The characters an operator can drive."""
        return _finite(session.characters())  # type: ignore[no-any-return]

    @app.post("/api/characters/{name}", dependencies=change)
    def command_character(name: str, body: CharacterCommand) -> dict[str, Any]:
        """Drive a character (the first command takes it over from its script)."""
        try:
            return session.command_character(
                name,
                velocity_xy_m_s=body.velocity_xy_m_s,
                target_xy_m=body.target_xy_m,
                operator=body.operator,
            )
        except KeyError:
            raise HTTPException(404, f"no character named {name!r}") from None
        except ValueError as err:
            raise HTTPException(422, str(err)) from None

    @app.post("/api/point-of-interest", dependencies=change)
    def point_of_interest(body: PointOfInterest) -> dict[str, Any]:
        """Simulate the robots nearest a point in full (backend ``mujoco_lod``)."""
        try:
            return session.set_point_of_interest(body.x_m, body.y_m, operator=body.operator)
        except ValueError as err:
            raise HTTPException(422, str(err)) from None

    @app.websocket("/api/stream")
    async def stream(websocket: WebSocket) -> None:
        """The group's state at the telemetry rate, as JSON messages."""
        allowed = policy.origin_ok(websocket.headers.get("origin"))
        if allowed and not policy.loopback_only:
            token = websocket.query_params.get("token")
            allowed = policy.token_ok(f"Bearer {token}" if token else None)
        if not allowed:
            await websocket.close(code=1008)
            return
        await websocket.accept()
        period_s = 1.0 / session.team.config.rates.telemetry_hz
        sent_version = -1
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while True:
                version = session.snapshot_version
                if version != sent_version:
                    sent_version = version
                    await websocket.send_json(_finite(session.group_state()))
                    await asyncio.sleep(period_s)
                else:
                    await asyncio.sleep(_STREAM_IDLE_S)

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def console() -> HTMLResponse:
        return HTMLResponse(_console_file("index.html"))

    @app.get("/console/{name}", include_in_schema=False)
    def console_file(name: str) -> Response:
        media = _CONSOLE_FILES.get(name)
        if media is None:
            raise HTTPException(404, "no such file")
        return Response(_console_file(name), media_type=media)

    return BodySizeLimit(app)


def _console_file(name: str) -> str:
    return resources.files("herdsman.service.http").joinpath("console", name).read_text()
