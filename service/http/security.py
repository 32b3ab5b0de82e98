"""Who may do what to the service over HTTP: the token, the Origin check, request sizes.

* Every state-changing call (arm, stop, re-arm, parameters) needs the service's token as
  ``Authorization: Bearer TOKEN``; the emergency stop never does, so anyone who can reach
  the service can stop the robots. On a service bound to another address than loopback
  every other call needs the token too (reads, the WebSocket stream), so nothing about the
  team leaks to the network.
* A browser's ``Origin``, when a request carries one, must be the service's own address:
  another site's page cannot drive the robots through the operator's browser (for the
  WebSocket stream, where browsers do not enforce the same-origin policy, this is the only
  guard).
* Request bodies are bounded (:data:`MAX_BODY_BYTES`); nothing from a request is evaluated,
  unpickled or run — bodies are JSON validated by pydantic models.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from typing import Any, Final
from urllib.parse import urlsplit

__all__ = [
    "MAX_BODY_BYTES",
    "AccessPolicy",
    "BodySizeLimit",
    "is_loopback",
    "new_token",
]

MAX_BODY_BYTES: Final = 64 * 1024
"""Largest request body accepted (a parameter change is well under 1 KiB)."""

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
App = Callable[[Scope, Receive, Send], Awaitable[None]]


def new_token() -> str:
    """A fresh random token (32 bytes, URL-safe)."""
    return secrets.token_urlsafe(32)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address or ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class AccessPolicy:
    """The token and the origins of one running service.

    Attributes:
        token: The secret state-changing calls must present.
        host: The address the service is bound to.
        port: Its port.
    """

    token: str
    host: str
    port: int

    @property
    def loopback_only(self) -> bool:
        """Whether only this machine can reach the service."""
        return is_loopback(self.host)

    def token_ok(self, authorization: str | None) -> bool:
        """Whether an ``Authorization`` header carries the token (constant-time compare)."""
        if not authorization:
            return False
        scheme, _, value = authorization.partition(" ")
        if scheme.lower() != "bearer":
            return False
        return hmac.compare_digest(value.strip().encode(), self.token.encode())

    def origin_ok(self, origin: str | None) -> bool:
        """Whether a request's ``Origin`` (absent for non-browser clients) is the service's own."""
        if origin is None:
            return True
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or parts.hostname is None:
            return False
        try:
            port = parts.port or (443 if parts.scheme == "https" else 80)
        except ValueError:
            return False
        if port != self.port:
            return False
        host = parts.hostname
        if host == self.host:
            return True
        # A service on loopback is the same service under any loopback name.
        return self.loopback_only and is_loopback(host)


class BodySizeLimit:
    """ASGI middleware: a request body over ``max_bytes`` gets 413 before the app reads it."""

    def __init__(self, app: App, *, max_bytes: int = MAX_BODY_BYTES) -> None:
        self._app = app
        self._max = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Check the declared length, then count what arrives."""
        if scope["type"] != "http":
            await self._app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await _reply(send, 400, b'{"detail":"malformed Content-Length"}')
                    return
                if declared > self._max:
                    await _reply(send, 413, self._too_large())
                    return
        received = 0
        too_large = False

        async def limited() -> Message:
            nonlocal received, too_large
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self._max:
                    too_large = True
                    return {"type": "http.disconnect"}
            return message

        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        await self._app(scope, limited, tracked)
        if too_large and not started:
            await _reply(send, 413, self._too_large())

    def _too_large(self) -> bytes:
        return f'{{"detail":"request body larger than {self._max} bytes"}}'.encode()


async def _reply(send: Send, status: int, body: bytes) -> None:
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
