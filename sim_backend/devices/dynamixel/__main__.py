"""Run an emulated Dynamixel chain in its own process.

Usage::

    python -m sim_backend.devices.dynamixel --ids 1 2 --model XM430-W350 --pty
    python -m sim_backend.devices.dynamixel --ids 1 2 --model XL430-W250 --tcp 0
    python -m sim_backend.devices.dynamixel --servo 1=XL430-W250 --servo 2=XM430-W350 --pty

prints one line, ``listening pty=/dev/pts/N`` or ``listening tcp=127.0.0.1:PORT``, then
serves until SIGTERM / SIGINT (or, with ``--exit-on-stdin-eof``, until its standard input
closes: the parent died or let go).
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from types import FrameType

from herdsman.drivers.dynamixel.control_table import MODELS, model_by_name
from herdsman.drivers.errors import UnknownModelError
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain
from herdsman.sim_backend.devices.dynamixel.servers import (
    PtyServer,
    TcpServer,
    serve_pty,
    serve_tcp,
)
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sim_backend.devices.dynamixel",
        description="Serve emulated Dynamixel Protocol 2.0 servos on a pty or a TCP port.",
    )
    parser.add_argument("--ids", type=int, nargs="+", default=[], help="servo ids (0-252)")
    known = ", ".join(model.name for model in MODELS.values())
    parser.add_argument("--model", default="XM430-W350", help=f"model of --ids ({known})")
    parser.add_argument(
        "--servo", action="append", default=[], metavar="ID=MODEL", help="one servo, repeatable"
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve on a TCP port (0: any)")
    parser.add_argument("--host", default="127.0.0.1", help="TCP address (default loopback)")
    parser.add_argument("--baud", type=int, default=1_000_000, help="servos' baud rate, bps")
    parser.add_argument("--firmware", type=int, default=None, help="reported firmware version")
    parser.add_argument(
        "--return-delay-us", type=float, default=500.0, help="Return Delay Time, µs (2 µs steps)"
    )
    parser.add_argument("--wire-time", action="store_true", help="delay replies by wire time")
    parser.add_argument("--seed", type=int, default=0, help="seed of fault injection draws")
    parser.add_argument("--exit-on-stdin-eof", action="store_true", help="stop when stdin closes")
    return parser


def build_chain(arguments: argparse.Namespace) -> ServoChain:
    """The chain the command line describes.

    Raises:
        ValueError: No servo, a malformed ``--servo``, or invalid servo settings.
        UnknownModelError: An unknown model name.
    """
    specs = [(device_id, arguments.model) for device_id in arguments.ids]
    for text in arguments.servo:
        device_id, _, model = text.partition("=")
        if not model or not device_id.strip().isdigit():
            raise ValueError(f"--servo takes ID=MODEL, got {text!r}")
        specs.append((int(device_id), model))
    if not specs:
        raise ValueError("give servos with --ids or --servo")
    servos = [
        EmulatedServo(
            device_id,
            model_by_name(model),
            firmware_version=arguments.firmware,
            baud_rate_bps=arguments.baud,
            return_delay_time_s=arguments.return_delay_us * 1e-6,
        )
        for device_id, model in specs
    ]
    return ServoChain(servos, seed=arguments.seed)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 for bad arguments)."""
    parser = _parser()
    arguments = parser.parse_args(argv)
    try:
        chain = build_chain(arguments)
    except (ValueError, UnknownModelError) as err:
        parser.error(str(err))

    def install_stop(server: PtyServer | TcpServer) -> None:
        def stop(signum: int, frame: FrameType | None) -> None:
            server.stop()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def announce(line: str) -> None:
        print(line, flush=True)

    watch_fd = sys.stdin.fileno() if arguments.exit_on_stdin_eof else None
    if arguments.pty:
        serve_pty(
            chain,
            wire_time=arguments.wire_time,
            announce=announce,
            watch_fd=watch_fd,
            on_start=install_stop,
        )
    else:
        serve_tcp(
            chain,
            arguments.host,
            arguments.tcp,
            wire_time=arguments.wire_time,
            baud_rate=arguments.baud,
            announce=announce,
            watch_fd=watch_fd,
            on_start=install_stop,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
