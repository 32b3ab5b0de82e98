"""Telemetry of every robot over time, written to MCAP with foxglove-sdk.

Topics (log time = plant time, so Foxglove plays a dry run back on its own clock):

==========================  ========  ==================================================
topic                       encoding  content
==========================  ========  ==================================================
``/herdsman/team``          JSON      once: robot names, groups, types, the course
``/herdsman/robots``        JSON      every telemetry tick: arrays over all robots of
                                      position, yaw, speed, desired heading and speed,
                                      health code
``/herdsman/poses``         protobuf  every telemetry tick: ``foxglove.PosesInFrame`` of
                                      the first :data:`MAX_POSES` robots (3D panel)
``/herdsman/cycle``         JSON      every telemetry tick: loop status (robots OK /
                                      faulted, filtered commands, contacts)
``/herdsman/events``        JSON      whenever a robot's health changes, with the reason
==========================  ========  ==================================================

Chunks are small (64 KiB) and flushed at least once a second of wall time, so a crash
loses at most about a second of telemetry; a truncated file stays readable with
``mcap``'s stream reader.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import messages
from foxglove.channels import PosesInFrameChannel
from foxglove.mcap import MCAPWriteOptions

from herdsman.controller.hal.types import FloatArray, Health, PlantSpec
from herdsman.controller.runtime.loop import CycleRecord, count_filtered

CHUNK_SIZE_BYTES = 64 * 1024
FLUSH_INTERVAL_S = 1.0
MAX_POSES = 1000

_ROBOTS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "time_s": {"type": "number"},
        "x_m": {"type": "array", "items": {"type": "number"}},
        "y_m": {"type": "array", "items": {"type": "number"}},
        "yaw_rad": {"type": "array", "items": {"type": "number"}},
        "speed_m_s": {"type": "array", "items": {"type": "number"}},
        "desired_heading_rad": {"type": "array", "items": {"type": "number"}},
        "desired_speed_m_s": {"type": "array", "items": {"type": "number"}},
        "health": {"type": "array", "items": {"type": "integer"}},
    },
}
_OBJECT_SCHEMA: dict[str, Any] = {"type": "object"}


def _rounded(values: FloatArray, digits: int = 4) -> list[float]:
    return [float(v) for v in np.round(values, digits)]


def _nanoseconds(time_s: float) -> int:
    return max(0, round(time_s * 1e9))


class McapTelemetry:
    """Loop observer writing the run's telemetry to an MCAP file.

    Args:
        path: File to write (overwritten if it exists).
        spec: The plant's spec.
        cycles_per_sample: Control cycles between telemetry samples.
        team: Description logged once on ``/herdsman/team``.
    """

    def __init__(
        self,
        path: Path,
        spec: PlantSpec,
        *,
        cycles_per_sample: int,
        team: dict[str, Any],
    ) -> None:
        self.path = path
        self._spec = spec
        self._every = max(1, cycles_per_sample)
        self._context = foxglove.Context()
        self._writer = foxglove.open_mcap(
            path,
            allow_overwrite=True,
            context=self._context,
            writer_options=MCAPWriteOptions(chunk_size=CHUNK_SIZE_BYTES),
        )
        ctx = self._context
        self._team = foxglove.Channel("/herdsman/team", schema=_OBJECT_SCHEMA, context=ctx)
        self._robots = foxglove.Channel("/herdsman/robots", schema=_ROBOTS_SCHEMA, context=ctx)
        self._cycle = foxglove.Channel("/herdsman/cycle", schema=_OBJECT_SCHEMA, context=ctx)
        self._events = foxglove.Channel("/herdsman/events", schema=_OBJECT_SCHEMA, context=ctx)
        self._poses = PosesInFrameChannel("/herdsman/poses", context=ctx)
        self._team.log(team, log_time=0)
        self._health: np.ndarray[Any, np.dtype[np.int8]] | None = None
        self._last_flush_s = time.monotonic()
        self._closed = False

    def on_cycle(self, record: CycleRecord) -> None:
        """Log health changes every cycle and a full sample every ``cycles_per_sample``."""
        state = record.state
        log_time = _nanoseconds(record.time_s)
        self._log_health_changes(record, log_time)
        if record.index % self._every:
            return
        desired = record.desired
        self._robots.log(
            {
                "time_s": round(record.time_s, 6),
                "x_m": _rounded(state.position_world_m[:, 0]),
                "y_m": _rounded(state.position_world_m[:, 1]),
                "yaw_rad": _rounded(state.yaw_rad),
                "speed_m_s": _rounded(state.speed_m_s),
                "desired_heading_rad": _rounded(desired.heading_rad),
                "desired_speed_m_s": _rounded(desired.speed_m_s),
                "health": [int(h) for h in state.health],
            },
            log_time=log_time,
        )
        counts = np.bincount(state.health.astype(np.intp), minlength=len(Health))
        self._cycle.log(
            {
                "time_s": round(record.time_s, 6),
                "cycle": record.index,
                "robots_ok": int(counts[Health.OK]),
                "robots_stale": int(counts[Health.STALE]),
                "robots_faulted": int(counts[Health.FAULT]),
                "commands_filtered": count_filtered(record.requested, record.sent),
                "contacts": int(state.contact_pairs.shape[0]),
            },
            log_time=log_time,
        )
        self._log_poses(record, log_time)
        now_s = time.monotonic()
        if now_s - self._last_flush_s >= FLUSH_INTERVAL_S:
            self._writer.flush()
            self._last_flush_s = now_s

    def _log_health_changes(self, record: CycleRecord, log_time: int) -> None:
        health = record.state.health
        previous = self._health
        self._health = health.copy()
        if previous is None:
            changed = np.flatnonzero(health != Health.OK)
        else:
            changed = np.flatnonzero(health != previous)
        for index in changed:
            self._events.log(
                {
                    "time_s": round(record.time_s, 6),
                    "robot": self._spec.robots[index].name,
                    "health": Health(int(health[index])).name.lower(),
                    "reason": record.state.health_reason[index],
                },
                log_time=log_time,
            )

    def _log_poses(self, record: CycleRecord, log_time: int) -> None:
        state = record.state
        n = min(state.n_robots, MAX_POSES)
        half_yaw = state.yaw_rad[:n] / 2.0
        position = state.position_world_m[:n]
        poses = [
            messages.Pose(
                position=messages.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=messages.Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
            )
            for p, h in zip(position, half_yaw, strict=True)
        ]
        seconds, nanoseconds = divmod(log_time, 1_000_000_000)
        self._poses.log(
            messages.PosesInFrame(
                timestamp=messages.Timestamp(sec=seconds, nsec=nanoseconds),
                frame_id="world",
                poses=poses,
            ),
            log_time=log_time,
        )

    def close(self) -> None:
        """Finish the file (summary and index). Safe to call twice."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> McapTelemetry:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
