"""A Dynamixel bus in another process that replays recorded replies at wire time.

``benchmarks/dynamixel.py`` measures the rate a cycle achieves against the wire limit.
With the emulated servos in the driver's own process (or thread) that rate is the
emulator's, not the driver's: both share one interpreter. With the emulator in another
process (:class:`~herdsman.sim_backend.devices.dynamixel.process.EmulatorProcess`) it is
still bounded by the emulator's own time per request (its servo physics and reply in
Python), which at 4 Mbit/s is longer than the wire time.

This module is the third setup, documented as what it is: a *replaying* bus in a child
process behind a pseudo-terminal. The replies were recorded from the emulator once (in the
parent, :func:`record_replies`); the child answers each request with the recorded reply
for the same request bytes, scheduled by the same wire-time rule as the served emulator
(:class:`~herdsman.sim_backend.devices.dynamixel.servers.PtyServer`: the request's bytes
at the baud rate, each servo's Return Delay Time, the reply's bytes, one half-duplex line),
and does nothing else. So the rate the driver reaches against it is bounded by the wire
time, the pseudo-terminal's latency and the driver, not by an emulator. A request it has
no recording for (a SYNC_WRITE's goals change every cycle) gets no reply, as a
SYNC_WRITE gets none on a real bus.

Run as a script it is the child: ``python bus_dynamixel_replay.py --table FILE``
prints ``listening pty=/dev/pts/N`` and serves until its standard input closes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from herdsman.drivers.dynamixel.protocol import PacketParser
from herdsman.sim_backend.devices.dynamixel.chain import ReplyChunk
from herdsman.sim_backend.devices.dynamixel.process import EmulatorProcess
from herdsman.sim_backend.devices.dynamixel.servers import serve_pty

__all__ = ["ReplayChain", "ReplayProcess", "record_replies"]

Table = dict[bytes, list[ReplyChunk]]
"""Request packet (wire bytes) → the reply chunks the emulator gave for it."""


class ReplayChain:
    """What :class:`PtyServer` needs of a servo chain, answering from a recorded table.

    Args:
        table: The recorded replies.
    """

    def __init__(self, table: Table) -> None:
        self._table = table
        self._parser = PacketParser()
        self.requests = 0

    def advance(self, now_s: float) -> None:
        """Nothing moves: the replies are recorded."""
        del now_s

    def respond(
        self,
        request: bytes,
        *,
        now_s: float,
        baud_rate: int | None = None,
        parser: PacketParser | None = None,
    ) -> list[ReplyChunk]:
        """The recorded chunks for every whole request packet in ``request``."""
        del now_s, baud_rate
        chunks: list[ReplyChunk] = []
        for packet in (parser or self._parser).feed(request):
            if packet.is_status:
                continue
            self.requests += 1
            chunks.extend(self._table.get(packet.encode(), ()))
        return chunks


def record_replies(chain: Any, requests: Sequence[bytes], *, now_s: float = 0.0) -> Table:
    """The emulator's replies to ``requests`` (whole packets, as the driver sent them)."""
    table: Table = {}
    for request in requests:
        table[request] = list(chain.respond(request, now_s=now_s))
    return table


def _dump(table: Table, path: Path) -> None:
    path.write_text(
        json.dumps(
            {
                request.hex(): [
                    [chunk.device_id, chunk.data.hex(), chunk.return_delay_s, chunk.continues]
                    for chunk in chunks
                ]
                for request, chunks in table.items()
            }
        )
    )


def _load(path: Path) -> Table:
    raw = json.loads(path.read_text())
    return {
        bytes.fromhex(request): [
            ReplyChunk(
                device_id=int(device_id),
                data=bytes.fromhex(data),
                return_delay_s=float(delay),
                continues=bool(continues),
            )
            for device_id, data, delay, continues in chunks
        ]
        for request, chunks in raw.items()
    }


@contextlib.contextmanager
def ReplayProcess(table: Table) -> Iterator[str]:  # noqa: N802 - used like a class
    """The replaying bus in a child process; yields its pseudo-terminal's path.

    The child exits when this process closes its standard input (also if it dies).
    """
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "replies.json"
        _dump(table, path)
        child = EmulatorProcess()
        child.command = [sys.executable, str(Path(__file__).resolve()), "--table", str(path)]
        child.start()
        try:
            assert child.url is not None
            yield child.url
        finally:
            child.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """The child: serve the table on a new pseudo-terminal with wire time."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", type=Path, required=True)
    arguments = parser.parse_args(argv)
    chain: Any = ReplayChain(_load(arguments.table))
    serve_pty(
        chain,
        wire_time=True,
        announce=lambda line: print(line, flush=True),
        watch_fd=sys.stdin.fileno(),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
