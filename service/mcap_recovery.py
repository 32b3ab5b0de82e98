"""Rewrite a cut-off MCAP file into a complete, indexed one (``herdsman recover FILE``).

A run's own telemetry stays readable after a crash (see :mod:`herdsman.service.telemetry`),
but it has no summary, so viewers read it from end to end, and a file from another writer
killed mid-chunk is not readable at all by the standard reader. :func:`recover` keeps every
complete record of the data section, in order, and writes them again with a summary, chunk
and message indexes and a footer. It stops at the first record that is cut off or does not
check out (a chunk's CRC, its decompression, a message of an unknown channel): everything
before it is kept.
"""

from __future__ import annotations

import argparse
import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mcap.writer import Writer

# mcap is imported where a file is read or written, so that building the CLI's parser
# (add_arguments) stays cheap.
_MAGIC = b"\x89MCAP0\r\n"
_DATA_END_OPCODE = 0x0F
_FOOTER_OPCODE = 0x02
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length
_CHUNK_SIZE_BYTES = 1024 * 1024


class RecoveryError(ValueError):
    """The file is not an MCAP file (no magic at its start) or cannot be read at all."""


@dataclass
class Recovery:
    """What :func:`recover` kept.

    Attributes:
        output: The file written.
        messages: Messages kept.
        messages_by_topic: Messages kept, by topic.
        stopped: Why reading stopped before the end of the data section ("" if it did not).
        already_complete: The input had a summary: nothing was rewritten.
    """

    output: Path
    messages: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    stopped: str = ""
    already_complete: bool = False


def _has_summary(path: Path) -> bool:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as stream:
            return make_reader(stream).get_summary() is not None
    except (McapError, EOFError, OSError, struct.error, ValueError):
        return False


def _complete_records(data: bytes) -> tuple[list[bytes], str]:
    """Top-level records of the data section that are whole, up to DataEnd or the cut."""
    records: list[bytes] = []
    offset = len(_MAGIC)
    while offset < len(data):
        if offset + _RECORD_HEADER.size > len(data):
            return records, f"record header cut off at byte {offset}"
        opcode, length = _RECORD_HEADER.unpack_from(data, offset)
        end = offset + _RECORD_HEADER.size + length
        if end > len(data):
            return records, f"record (opcode {opcode:#04x}) cut off at byte {offset}"
        if opcode in (_DATA_END_OPCODE, _FOOTER_OPCODE):
            return records, ""
        records.append(data[offset:end])
        offset = end
    return records, "file ends without a data end record"


def recover(path: Path, output: Path | None = None) -> Recovery:
    """Rewrite an MCAP file cut off anywhere into a complete one.

    Args:
        path: The file to read.
        output: The file to write; by default ``path`` itself is replaced (atomically, by a
            rename, once the new file is complete).

    Returns:
        What was kept. A file that already has a summary is left alone
        (``already_complete``) unless ``output`` names another file.

    Raises:
        RecoveryError: ``path`` does not start with the MCAP magic.
        OSError: ``path`` cannot be read or ``output`` written.
    """
    from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

    target = path if output is None else output
    result = Recovery(output=target)
    if output is None and _has_summary(path):
        result.already_complete = True
        return result
    data = path.read_bytes()
    if not data.startswith(_MAGIC):
        raise RecoveryError(f"{path} is not an MCAP file (no magic at its start)")
    records, result.stopped = _complete_records(data)
    part = target.with_name(target.name + ".recovering")
    try:
        with part.open("wb") as stream:
            writer = Writer(stream, chunk_size=_CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
            writer.start(library=f"herdsman recover {LIBRARY_IDENTIFIER}")
            result.stopped = _copy(records, writer, result) or result.stopped
            writer.finish()  # type: ignore[no-untyped-call]
        os.replace(part, target)
    finally:
        part.unlink(missing_ok=True)
    return result


def _copy(records: list[bytes], writer: Writer, result: Recovery) -> str:
    """Copy schemas, channels and messages; returns why it stopped early, or ""."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, McapRecord, Message, Schema
    from mcap.stream_reader import StreamReader

    schema_ids: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}
    for raw in records:
        # Each record read alone: a bad one is found before any of its messages is kept.
        parsed: list[McapRecord] = []
        try:
            for record in StreamReader(
                io.BytesIO(raw), skip_magic=True, validate_crcs=True
            ).records:
                parsed.append(record)
        except EndOfFile:  # the end of this one record
            pass
        except Exception as err:  # also each decompressor's own error types
            return f"unreadable record: {type(err).__name__}: {err}"
        for record in parsed:
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channels:
                schema_id = schema_ids.get(record.schema_id, 0)
                new_id = writer.register_channel(
                    record.topic, record.message_encoding, schema_id, record.metadata
                )
                channels[record.id] = (new_id, record.topic)
            elif isinstance(record, Message):
                if record.channel_id not in channels:
                    return f"message of unknown channel {record.channel_id}"
                new_id, topic = channels[record.channel_id]
                writer.add_message(
                    new_id,
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                result.messages += 1
                result.messages_by_topic[topic] = result.messages_by_topic.get(topic, 0) + 1
    return ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``recover`` command's arguments to its subparser."""
    parser.add_argument("file", type=Path, help="MCAP file cut off by a crash")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="write the complete file here instead of replacing FILE",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``herdsman recover``: print what was kept; 0 on success, 1 on an unreadable file."""
    try:
        result = recover(args.file, args.out)
    except (RecoveryError, OSError) as err:
        print(f"error: {err}")
        return 1
    if result.already_complete:
        print(f"{args.file} is already complete (it has a summary): nothing to do")
        return 0
    topics = ", ".join(f"{topic} {n}" for topic, n in sorted(result.messages_by_topic.items()))
    print(f"recovered {result.messages} messages into {result.output}")
    if topics:
        print(f"  {topics}")
    if result.stopped:
        print(f"  stopped at: {result.stopped}")
    return 0
