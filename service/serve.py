"""``herdsman serve``: hold a team, serve its API and console, until told to stop.

The team is assembled, its plant configured and kept **disarmed**; the control loop runs on
its own thread at the team's rates, paced to the wall clock; the HTTP API, the WebSocket
stream and the operator console are served by uvicorn on the main thread. Every listener
binds 127.0.0.1 unless ``--host`` says otherwise.

``--foxglove-port N`` also serves the group live to the Foxglove app (``ws://HOST:N``,
read-only; see :mod:`herdsman.service.foxglove_live`), on the same ``--host``; off by
default.

Signals: SIGINT or SIGTERM stops the service in a controlled way (the loop ends, the
actuators are left safe by the plant's deactivation, telemetry is closed); a second one
while stopping latches the emergency stop first. The exit code is 0 after a stop by the
API's caller or by a signal's controlled stop (130 / 143 for SIGINT / SIGTERM, as runs
use), 2 for bad input, 1 when the service failed.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any, Final

__all__ = ["add_arguments", "run"]

TOKEN_VARIABLE: Final = "HERDSMAN_TOKEN"
_MAX_PORT: Final = 65535
_EXIT_SIGNAL_BASE: Final = 128
_WEBSOCKET_MAX_BYTES: Final = 64 * 1024


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``herdsman serve``."""
    parser.add_argument(
        "team", nargs="?", type=Path, help="team file, or the name of a shipped team"
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the API and console listen on (default 127.0.0.1; another address "
        "needs the token for every call but the emergency stop)",
    )
    parser.add_argument(
        "--http-port",
        type=int,
        default=8000,
        metavar="N",
        help="port of the API and console (default 8000; 0: a free one)",
    )
    parser.add_argument(
        "--foxglove-port",
        type=int,
        default=None,
        metavar="N",
        help="also serve the group live, read-only, to the Foxglove app on port N of --host "
        "(0: a free one; default: off)",
    )
    parser.add_argument(
        "--token",
        help=f"the token state-changing calls need (default: ${TOKEN_VARIABLE}, else a new "
        "one, printed at start)",
    )
    parser.add_argument("--out", type=Path, help="run folder (default: runs/TEAM-TIMESTAMP)")
    parser.add_argument(
        "--force", action="store_true", help="replace an earlier run's outputs in --out"
    )
    parser.add_argument(
        "--herder",
        action="store_true",
        help="let the operator drive the herder the robots flee from, from the console "
        "(arrow keys or WASD; shift-click a target): the team's [herder], else an added "
        "character named 'herder'",
    )
    parser.add_argument(
        "--gate-seconds",
        type=float,
        default=None,
        metavar="S",
        help="plant time of the dry run before robots on devices are armed (default 10)",
    )


class _Signals:
    """SIGINT/SIGTERM end the server; a second one latches the emergency stop first."""

    def __init__(self, server: Any, session: Any) -> None:
        self._server = server
        self._session = session
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc_info: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            # The e-stop takes bus locks: never from inside the interrupted main thread.
            threading.Thread(
                target=self._session.emergency_stop,
                args=("second signal while the service was stopping",),
                daemon=True,
            ).start()
        self.received = signum
        self._server.should_exit = True


def run(args: argparse.Namespace) -> int:
    """Serve the team until a signal; the exit code (see the module docstring)."""
    import uvicorn

    from herdsman.config import load_team
    from herdsman.service.cli import (
        _check_runnable,
        _default_folder,
        _error,
        _input_errors,
        _team_path,
        _with_ports,
    )
    from herdsman.service.http.app import create_app
    from herdsman.service.http.listener import listening_socket
    from herdsman.service.http.security import AccessPolicy, is_loopback, new_token
    from herdsman.service.operation.gate import DEFAULT_GATE_DURATION_S
    from herdsman.service.operation.session import ServiceSession
    from herdsman.service.run_folder import RunFolder

    if not 0 <= args.http_port <= _MAX_PORT:
        return _error(f"--http-port must be 0-{_MAX_PORT}, got {args.http_port}")
    if args.foxglove_port is not None and not 0 <= args.foxglove_port <= _MAX_PORT:
        return _error(f"--foxglove-port must be 0-{_MAX_PORT}, got {args.foxglove_port}")
    gate_s = DEFAULT_GATE_DURATION_S if args.gate_seconds is None else args.gate_seconds
    if not 0 < gate_s <= 600:
        return _error(f"--gate-seconds must be in (0, 600], got {args.gate_seconds}")
    try:
        config = load_team(_team_path(args.team))
        config = _with_ports(config, args.port)
        team = _check_runnable(config, emulate=args.emulate)
    except _input_errors() as err:
        return _error(str(err))
    folder = RunFolder(
        args.out if args.out is not None else _default_folder(config), force=args.force
    )
    try:
        folder.acquire()
    except _input_errors() as err:
        return _error(str(err))
    token = args.token or os.environ.get(TOKEN_VARIABLE) or new_token()
    with folder:
        session = ServiceSession(team, folder.path, gate_duration_s=gate_s, herder=args.herder)
        try:
            session.start()
        except _input_errors() as err:
            return _error(str(err))
        with session:
            try:
                listener = listening_socket(args.host, args.http_port)
            except OSError as err:
                return _error(f"cannot listen on {args.host}:{args.http_port}: {err.strerror}")
            port = listener.getsockname()[1]
            policy = AccessPolicy(token=token, host=args.host, port=port)
            app = create_app(session, policy)
            server = uvicorn.Server(
                uvicorn.Config(
                    app,
                    log_level="warning",
                    ws_max_size=_WEBSOCKET_MAX_BYTES,
                    lifespan="off",
                )
            )
            server.capture_signals = _no_signal_capture  # type: ignore[method-assign]
            shown = f"[{args.host}]" if ":" in args.host else args.host
            live = None
            if args.foxglove_port is not None:
                from herdsman.service.foxglove_live import FoxgloveLive, FoxgloveLiveError

                live = FoxgloveLive(
                    session,
                    host=args.host,
                    port=args.foxglove_port,
                    rate_hz=config.rates.telemetry_hz,
                    name=f"herdsman {config.name}",
                )
                try:
                    live.start()
                except FoxgloveLiveError as err:
                    listener.close()
                    return _error(str(err))
            url = f"http://{shown}:{port}"
            sys.stdout.write(
                f"herdsman: serving team '{config.name}' ({team.backend}), disarmed\n"
                f"  console    {url}/#token={token}\n"
                f"  API        {url}/api/status  (OpenAPI: {url}/docs)\n"
                f"  token      {token}\n"
                f"  telemetry  {folder.path / 'telemetry.mcap'}\n"
                + (
                    ""
                    if live is None
                    else f"  foxglove   ws://{shown}:{live.port}  (read-only, live"
                    + ("" if is_loopback(args.host) else "; no token: anyone who reaches it")
                    + ")\n"
                )
                + (
                    ""
                    if is_loopback(args.host)
                    else "  listening beyond this machine: every call but the e-stop needs "
                    "the token\n"
                )
            )
            sys.stdout.flush()
            try:
                with _Signals(server, session) as signals:
                    server.run(sockets=[listener])
            finally:
                if live is not None:
                    live.close()
            failed = session.failure
        if failed:
            sys.stderr.write(f"herdsman: the control loop failed: {failed}\n")
            return 1
        if signals.received is not None:
            sys.stderr.write(f"herdsman: stopped by {signal.Signals(signals.received).name}\n")
            return _EXIT_SIGNAL_BASE + signals.received
        return 0


def _no_signal_capture() -> Any:
    import contextlib

    return contextlib.nullcontext()
