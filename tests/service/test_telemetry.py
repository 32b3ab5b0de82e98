"""The crash-safe MCAP stream: a valid file after a kill at any write, complete after close.

A kill is simulated by replaying the stream's writes on a copy of the file and stopping
after any of them, or in the middle of one that spans more than one page (the kernel may
cut such a write short when the process is killed; a write within one page reaches the file
whole or not at all). Every such file must be read by the standard reader, with every
message committed before the cut and nothing garbled.
"""

from __future__ import annotations

import argparse
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from random import Random

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from herdsman.service import mcap_recovery, telemetry
from herdsman.service.telemetry import CrashSafeMcapStream

PAGE_BYTES = 4096


@dataclass(frozen=True)
class _Write:
    offset: int
    data: bytes


@dataclass(frozen=True)
class _Truncate:
    size: int


class _Recorder:
    """Records the stream's writes to the visible file (after its creation by rename)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.initial = b""
        self.operations: list[_Write | _Truncate] = []
        self.commits: list[int] = []  # operations done when each commit returned
        self._visible = False
        real_pwrite, real_replace, real_ftruncate = os.pwrite, os.replace, os.ftruncate

        def pwrite(fd: int, data: bytes | memoryview, offset: int) -> int:
            written = real_pwrite(fd, data, offset)
            if self._visible:
                self.operations.append(_Write(offset, bytes(data[:written])))
            return written

        def replace(source: str | Path, target: str | Path) -> None:
            real_replace(source, target)
            self.initial = Path(target).read_bytes()
            self._visible = True

        def ftruncate(fd: int, size: int) -> None:
            real_ftruncate(fd, size)
            self.operations.append(_Truncate(size))

        monkeypatch.setattr(telemetry.os, "pwrite", pwrite)
        monkeypatch.setattr(telemetry.os, "replace", replace)
        monkeypatch.setattr(telemetry.os, "ftruncate", ftruncate)

    def image(self, done: int, partial: _Write | None = None) -> bytes:
        """The file after ``done`` operations and, optionally, part of the next one."""
        image = bytearray(self.initial)
        for operation in [*self.operations[:done], *([partial] if partial else [])]:
            if isinstance(operation, _Truncate):
                del image[operation.size :]
                continue
            end = operation.offset + len(operation.data)
            if end > len(image):
                image.extend(bytes(end - len(image)))
            image[operation.offset : end] = operation.data
        return bytes(image)


def _partial_cuts(write: _Write) -> list[_Write]:
    """Cuts a kill can make in a write: after each page it covers, and a few odd places."""
    first_page_end = (write.offset // PAGE_BYTES + 1) * PAGE_BYTES
    if write.offset + len(write.data) <= first_page_end:
        return []  # within one page: whole or nothing
    page_cuts = list(range(first_page_end - write.offset, len(write.data), PAGE_BYTES))
    cuts = {*page_cuts[:2], *page_cuts[-2:], 1, 9, len(write.data) // 2, len(write.data) - 1}
    return [_Write(write.offset, write.data[:cut]) for cut in sorted(cuts) if cut > 0]


def _read(image: bytes) -> list[tuple[str, bytes]]:
    reader = make_reader(io.BytesIO(image))
    return [(channel.topic, message.data) for _, channel, message in reader.iter_messages()]


def _write_file(path: Path, recorder: _Recorder, *, batches: int) -> list[tuple[str, bytes]]:
    """Write ``batches`` commits of messages of several sizes; returns every message logged."""
    random = Random(batches)
    stream = CrashSafeMcapStream(path)
    writer = Writer(stream, chunk_size=8 * 1024, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
    writer.start()
    writer.flush()
    schema = writer.register_schema("object", "jsonschema", b'{"type": "object"}')
    channels = {topic: writer.register_channel(topic, "json", schema) for topic in ("/a", "/b")}
    logged: list[tuple[str, bytes]] = []
    for batch in range(batches):
        # Sizes that push a commit across page edges and, in time, past the gap's end.
        for index in range(1 + batch % 3):
            for topic, channel in channels.items():
                data = json.dumps(
                    {"batch": batch, "index": index, "pad": random.randbytes(batch * 97).hex()}
                )
                writer.add_message(
                    channel,
                    log_time=batch * 10 + index,
                    data=data.encode(),
                    publish_time=batch * 10 + index,
                )
                logged.append((topic, data.encode()))
        writer.flush()
        recorder.commits.append(len(recorder.operations))
    writer.finish()
    stream.close()
    return logged


def _written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *, batches: int
) -> tuple[Path, list[tuple[str, bytes]]]:
    """A closed file of ``batches`` commits, and every message it holds."""
    path = tmp_path / "t.mcap"
    logged = _write_file(path, _Recorder(monkeypatch), batches=batches)
    monkeypatch.undo()
    return path, logged


def test_a_kill_at_any_write_leaves_a_file_the_standard_reader_reads_in_full(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = _Recorder(monkeypatch)
    monkeypatch.setattr(telemetry, "_GROW_BYTES", 16 * 1024)  # grow often with little data
    logged = _write_file(tmp_path / "t.mcap", recorder, batches=40)
    monkeypatch.undo()
    grown = [op for op in recorder.operations if isinstance(op, _Write)]
    grown = [op for op in grown if op.data == telemetry._PROVISIONAL_END]
    assert len(grown) >= 3, "the file hardly grew: the test would not cover growing"
    committed = 0  # messages a reader must see: those of every commit finished
    checked = 0
    for done in range(len(recorder.operations) + 1):
        states = [recorder.image(done)]
        if done < len(recorder.operations):
            following = recorder.operations[done]
            if isinstance(following, _Write):
                states += [recorder.image(done, cut) for cut in _partial_cuts(following)]
        while committed < len(recorder.commits) and recorder.commits[committed] <= done:
            committed += 1
        must_have = sum(1 + batch % 3 for batch in range(committed)) * 2
        for image in states:
            read = _read(image)
            # Everything committed, in order, unaltered; nothing that is not a logged message.
            assert len(read) >= must_have, (done, len(read), must_have)
            assert read == logged[: len(read)]
            checked += 1
    assert checked > len(recorder.operations)
    assert _read(recorder.image(len(recorder.operations))) == logged


def test_a_closed_file_is_complete_and_indexed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, logged = _written(tmp_path, monkeypatch, batches=12)
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.statistics.message_count == len(logged)
        assert len(summary.chunk_indexes) >= 12
        assert {c.topic for c in summary.channels.values()} == {"/a", "/b"}
        assert [(c.topic, m.data) for _, c, m in reader.iter_messages()] == logged
    with path.open("rb") as stream:
        # The whole file checks out record by record, chunk CRCs included, to its footer.
        records = list(StreamReader(stream, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"
    assert not path.with_name(path.name + ".part").exists()


def test_recover_rewrites_a_file_cut_anywhere_into_a_complete_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, logged = _written(tmp_path, monkeypatch, batches=8)
    whole = path.read_bytes()
    previous = 0
    for cut in range(64, len(whole), max(1, len(whole) // 23)):
        cut_file = tmp_path / "cut.mcap"
        cut_file.write_bytes(whole[:cut])
        result = mcap_recovery.recover(cut_file)
        assert not result.already_complete
        with cut_file.open("rb") as stream:
            reader = make_reader(stream)
            assert reader.get_summary() is not None
            read = [(c.topic, m.data) for _, c, m in reader.iter_messages()]
        assert read == logged[: len(read)]
        assert len(read) == result.messages >= previous  # a longer prefix never loses any
        previous = len(read)
    assert previous > 0


def test_recover_command_reports_what_it_kept_and_refuses_what_is_not_mcap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path, logged = _written(tmp_path, monkeypatch, batches=3)
    assert mcap_recovery.run(argparse.Namespace(file=path, out=None)) == 0
    assert "already complete" in capsys.readouterr().out
    out = tmp_path / "copy.mcap"
    path.write_bytes(path.read_bytes()[:-30])  # the footer cut off
    assert mcap_recovery.run(argparse.Namespace(file=path, out=out)) == 0
    printed = capsys.readouterr().out
    assert f"recovered {len(logged)} messages into {out}" in printed
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("not an mcap file")
    assert mcap_recovery.run(argparse.Namespace(file=not_mcap, out=None)) == 1
    assert "not an MCAP file" in capsys.readouterr().out
    parser = argparse.ArgumentParser()
    mcap_recovery.add_arguments(parser)
    args = parser.parse_args([str(path), "--out", str(out)])
    assert (args.file, args.out) == (path, out)
