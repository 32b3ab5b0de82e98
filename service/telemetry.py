"""Telemetry of every robot over time, written to an MCAP file that survives a crash.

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

Crash safety. The file is a valid MCAP file at every instant, so a process killed at any
moment (``kill -9``, a crash of the interpreter) leaves a file that the standard reader,
``mcap.reader.make_reader(f).iter_messages()``, reads in full up to the last commit, at
most :data:`COMMIT_INTERVAL_S` of wall time (plus one control cycle) before the kill.
Nothing is forced to disk (no fsync): a power loss of the machine is not covered. A reader
that opens the file while a run still writes it may catch it between two writes and
should try again.
A file that merely stops mid-record is not enough: that reader looks for a footer at the
end of the file first and raises when it finds none. :class:`CrashSafeMcapStream` keeps
this layout on disk::

    magic header | committed chunks … | gap | DataEnd Footer(no summary) magic

The *gap* is one private record (opcode :data:`GAP_OPCODE`, which every MCAP reader skips)
that spans the unused space up to a provisional end (DataEnd, a Footer without summary and
the closing magic). A commit writes the new chunks and a new gap header *inside* the gap,
where readers do not look, then shrinks the old gap header to an empty record with one
8-byte write that does not cross a page (a write within one page reaches the page cache
whole or not at all when the process is killed). Growing the file writes a new provisional
end further out first, then widens the gap over the old one, each step one such write.
A normal close writes the summary (schemas, channels, statistics, chunk and message
indexes) and the real footer the same way and truncates the file behind it: the result is a
complete, indexed MCAP file, as any MCAP writer would produce, plus one 9-byte empty private
record per commit.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np
from foxglove import messages
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer

from herdsman.controller.hal.types import FloatArray, Health, PlantSpec
from herdsman.controller.runtime.loop import CycleRecord, count_filtered

CHUNK_SIZE_BYTES = 64 * 1024
COMMIT_INTERVAL_S = 0.5
MAX_POSES = 1000

GAP_OPCODE = 0x80
"""Opcode of the gap and padding records: the first private opcode, which readers skip."""

_PAGE_BYTES = 4096
_RECORD_HEADER_BYTES = 9  # opcode (1 byte) and content length (8 bytes)
_GROW_BYTES = 1 << 20
_LENGTH = struct.Struct("<Q")


def _provisional_end() -> bytes:
    builder = RecordBuilder()
    DataEnd(data_section_crc=0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return bytes(builder.end()) + MCAP0_MAGIC  # type: ignore[no-untyped-call]


_PROVISIONAL_END = _provisional_end()


def _private_record_header(content_bytes: int) -> bytes:
    return bytes([GAP_OPCODE]) + _LENGTH.pack(content_bytes)


def _crosses_page(offset: int, size: int) -> bool:
    return offset // _PAGE_BYTES != (offset + size - 1) // _PAGE_BYTES


def _padding_before_gap(gap_at: int) -> bytes:
    """A padding record that moves a gap header starting at ``gap_at`` off a page edge.

    Commits rewrite the gap's length field; it must lie within one page.
    """
    if not _crosses_page(gap_at + 1, _LENGTH.size):
        return b""
    padding_bytes = _PAGE_BYTES - gap_at % _PAGE_BYTES + _RECORD_HEADER_BYTES
    header = _private_record_header(padding_bytes - _RECORD_HEADER_BYTES)
    return header.ljust(padding_bytes, b"\0")


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        written = os.pwrite(fd, view, offset)
        view = view[written:]
        offset += written


class CrashSafeMcapStream:
    """Byte sink for :class:`mcap.writer.Writer` that keeps its file valid at every instant.

    The writer's bytes are held in memory until :meth:`flush` (which ``Writer.flush()``
    calls after closing its chunk) commits them to the file; :meth:`tell` reports the file
    offset where each byte will land, so the writer's chunk and message indexes are right.
    The layout and the order of writes are described in the module docstring.

    Args:
        path: File to write (replaced if it exists; the file appears at the first flush,
            already holding everything written so far).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending = bytearray()
        self._fd = -1
        self._gap_at = 0  # offset of the gap record's header
        self._end_at = 0  # offset of the provisional end
        self._base = 0  # file offset of the first pending byte
        self._closed = False

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Buffer bytes until the next commit. Returns their count."""
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        self._pending += data
        return len(data)

    def tell(self) -> int:
        """File offset where the next written byte will land."""
        return self._base + len(self._pending)

    def flush(self) -> None:
        """Commit every buffered byte: readers see all of it, or (if killed) none of it."""
        if self._closed or (self._fd >= 0 and not self._pending):
            return
        if self._fd < 0:
            self._create()
            return
        batch = bytes(self._pending)
        self._pending.clear()
        start = self._gap_at + _RECORD_HEADER_BYTES
        padding = _padding_before_gap(start + len(batch))
        next_gap = start + len(batch) + len(padding)
        self._reserve(next_gap + _RECORD_HEADER_BYTES)
        gap = _private_record_header(self._end_at - next_gap - _RECORD_HEADER_BYTES)
        _pwrite_all(self._fd, batch + padding + gap, start)  # inside the gap: not yet read
        self._set_gap_length(0)  # the commit: the old gap becomes an empty record
        self._gap_at = next_gap
        self._base = next_gap + _RECORD_HEADER_BYTES

    def close(self) -> None:
        """Commit what is buffered as the file's end and cut the file there. Safe twice.

        The buffered bytes must end the MCAP file (``Writer.finish()`` wrote its summary,
        footer and magic); if the file never got its footer, call :meth:`flush` and
        :meth:`release` instead, which leave it valid and readable.
        """
        if self._closed:
            return
        if self._fd < 0:
            self._create()
        elif self._pending:
            batch = bytes(self._pending)
            self._pending.clear()
            start = self._gap_at + _RECORD_HEADER_BYTES
            self._reserve(start + len(batch))
            _pwrite_all(self._fd, batch, start)
            # Readers now stop at the real footer; then the provisional end is cut off.
            self._set_gap_length(0)
            os.ftruncate(self._fd, start + len(batch))
        self.release()

    def release(self) -> None:
        """Close the file as it stands (valid, without a summary). Safe twice."""
        self._closed = True
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def _create(self) -> None:
        prelude = bytes(self._pending)
        self._pending.clear()
        prelude += _padding_before_gap(len(prelude))
        gap_at = len(prelude)
        end_at = self._capacity_for(gap_at + _RECORD_HEADER_BYTES)
        # A temporary name and a rename: the file never exists half-written.
        part = self.path.with_name(self.path.name + ".part")
        fd = os.open(part, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            content = prelude + _private_record_header(end_at - gap_at - _RECORD_HEADER_BYTES)
            _pwrite_all(fd, content, 0)
            _pwrite_all(fd, _PROVISIONAL_END, end_at)
            os.replace(part, self.path)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        self._gap_at = gap_at
        self._end_at = end_at
        self._base = gap_at + _RECORD_HEADER_BYTES

    @staticmethod
    def _capacity_for(end_bytes: int) -> int:
        # The provisional end starts a page, so writing it is one write within one page.
        return -(-(end_bytes + _GROW_BYTES) // _PAGE_BYTES) * _PAGE_BYTES

    def _reserve(self, end_bytes: int) -> None:
        """Move the provisional end so that the gap reaches at least ``end_bytes``."""
        if end_bytes <= self._end_at:
            return
        end_at = self._capacity_for(end_bytes)
        # First a second provisional end (readers still stop at the first), then the gap
        # widened over the first: each step leaves a valid file.
        _pwrite_all(self._fd, _PROVISIONAL_END, end_at)
        self._end_at = end_at
        self._set_gap_length(end_at - self._gap_at - _RECORD_HEADER_BYTES)

    def _set_gap_length(self, content_bytes: int) -> None:
        _pwrite_all(self._fd, _LENGTH.pack(content_bytes), self._gap_at + 1)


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


class _JsonChannel:
    """One JSON topic of the file, numbering its messages from 1."""

    def __init__(self, writer: Writer, topic: str, schema_id: int) -> None:
        self._writer = writer
        self._id = writer.register_channel(topic, "json", schema_id)
        self._sequence = 0

    def log(self, message: dict[str, Any], *, log_time: int) -> None:
        self._sequence += 1
        self._writer.add_message(
            self._id,
            log_time=log_time,
            data=json.dumps(message).encode(),
            publish_time=log_time,
            sequence=self._sequence,
        )


class McapTelemetry:
    """Loop observer writing the run's telemetry to an MCAP file that survives a crash.

    Every :data:`COMMIT_INTERVAL_S` of wall time the chunk in progress is closed and
    committed (see the module docstring); :meth:`close` finishes the file with its summary
    and indexes.

    Args:
        path: File to write (replaced if it exists).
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
        self._stream = CrashSafeMcapStream(path)
        writer = Writer(
            self._stream,  # type: ignore[arg-type]  # a byte sink with write, tell, flush
            chunk_size=CHUNK_SIZE_BYTES,
            compression=CompressionType.ZSTD,
        )
        self._writer = writer
        writer.start(library=f"herdsman {LIBRARY_IDENTIFIER}")
        writer.flush()  # type: ignore[no-untyped-call]  # the file exists from here on
        object_schema = writer.register_schema(
            "herdsman.Object", "jsonschema", json.dumps(_OBJECT_SCHEMA).encode()
        )
        robots_schema = writer.register_schema(
            "herdsman.Robots", "jsonschema", json.dumps(_ROBOTS_SCHEMA).encode()
        )
        poses = messages.PosesInFrame.get_schema()
        poses_schema = writer.register_schema(poses.name, poses.encoding, poses.data)
        self._team = _JsonChannel(writer, "/herdsman/team", object_schema)
        self._robots = _JsonChannel(writer, "/herdsman/robots", robots_schema)
        self._cycle = _JsonChannel(writer, "/herdsman/cycle", object_schema)
        self._events = _JsonChannel(writer, "/herdsman/events", object_schema)
        self._poses_id = writer.register_channel("/herdsman/poses", "protobuf", poses_schema)
        self._poses_sequence = 0
        self._team.log(team, log_time=0)
        writer.flush()  # type: ignore[no-untyped-call]
        self._health: np.ndarray[Any, np.dtype[np.int8]] | None = None
        self._last_commit_s = time.monotonic()
        self._closed = False

    def on_cycle(self, record: CycleRecord) -> None:
        """Log health changes every cycle and a full sample every ``cycles_per_sample``."""
        log_time = _nanoseconds(record.time_s)
        self._log_health_changes(record, log_time)
        if record.index % self._every == 0:
            self._log_sample(record, log_time)
        now_s = time.monotonic()
        if now_s - self._last_commit_s >= COMMIT_INTERVAL_S:
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._last_commit_s = now_s

    def log_team(self, team: dict[str, Any], time_s: float) -> None:
        """Log the team's description again on ``/herdsman/team`` (its course changed).

        A reader takes the latest description at or before a sample's time as the one in
        force then.
        """
        self._team.log(team, log_time=_nanoseconds(time_s))

    def log_event(self, event: dict[str, Any]) -> None:
        """Log one event of the service (an operator's command) on ``/herdsman/events``.

        ``event`` needs ``time_s`` (plant time); the other keys are logged as they are.
        """
        self._events.log(event, log_time=_nanoseconds(float(event["time_s"])))

    def _log_sample(self, record: CycleRecord, log_time: int) -> None:
        state = record.state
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
        self._poses_sequence += 1
        self._writer.add_message(
            self._poses_id,
            log_time=log_time,
            data=messages.PosesInFrame(
                timestamp=messages.Timestamp(sec=seconds, nsec=nanoseconds),
                frame_id="world",
                poses=poses,
            ).encode(),
            publish_time=log_time,
            sequence=self._poses_sequence,
        )

    def close(self) -> None:
        """Finish the file (summary and indexes). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        except BaseException:
            self._stream.release()  # the file stays valid up to its last commit
            raise
        self._stream.close()

    def __enter__(self) -> McapTelemetry:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
