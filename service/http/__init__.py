"""The service's HTTP side: the API, the WebSocket stream, the operator console, access rules."""

from __future__ import annotations
