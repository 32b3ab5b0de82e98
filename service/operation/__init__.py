"""The service's operation of a team: the long-running loop, its commands, gate and timing."""

from __future__ import annotations
