"""A served team for the API tests: a session on a shipped team and a client of its app."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from herdsman.config import load_team, shipped_teams
from herdsman.service.assembly import Team, assemble
from herdsman.service.http.app import create_app
from herdsman.service.http.security import AccessPolicy
from herdsman.service.operation.session import ServiceSession

TOKEN = "test-token-0123456789"
HOST, PORT = "127.0.0.1", 8000
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def shipped(name: str, *, emulate: bool = False) -> Team:
    """A shipped team, assembled (on emulated devices with ``emulate``)."""
    team = assemble(load_team(shipped_teams()[name]))
    return team.emulated() if emulate else team


@contextlib.contextmanager
def served(
    team: Team,
    folder: Path,
    *,
    host: str = HOST,
    gate_duration_s: float = 2.0,
    herder: bool = False,
) -> Iterator[tuple[ServiceSession, TestClient]]:
    """The team's session, started, and a client of its API (``base_url`` its own)."""
    session = ServiceSession(team, folder, gate_duration_s=gate_duration_s, herder=herder)
    session.start()
    try:
        app = create_app(session, AccessPolicy(token=TOKEN, host=host, port=PORT))
        with TestClient(app, base_url=f"http://{host}:{PORT}") as client:
            yield session, client
    finally:
        session.close()


def wait_for(condition: Callable[[], Any], *, timeout_s: float = 20.0, what: str = "") -> Any:
    """Poll ``condition`` until it is truthy; its value (fails the test on timeout)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what or 'condition'}")
        time.sleep(0.02)
