"""``herdsman emulate TEAM``: serve a team's emulated devices to other processes.

``herdsman emulate TEAM.toml [--pty] [--listen BUS=HOST:PORT …] [--port-base N]
[--reset-on-connect]``

Every bus of the team is served until Ctrl-C (or SIGTERM), to one client run after another:

* Dynamixel chains on TCP (``socket://HOST:PORT``) or, with ``--pty``, pseudo-terminals;
* Modbus TCP drives on ``HOST:PORT``, Modbus RTU drives on a pseudo-terminal;
* CAN buses (CiA 402 drives, ODrive axes) as slcan adapters on pseudo-terminals, which
  python-can opens with ``can.Bus(interface="slcan", channel="/dev/pts/N")``.

TCP buses listen on 127.0.0.1 unless ``--listen`` names another host; ``--listen`` fixes a
bus's port, ``--port-base N`` puts the ``i``-th ``[[buses]]`` entry on ``N + i``. Device
state persists from one client to the next (a powered bus); ``--reset-on-connect`` rebuilds
a Dynamixel chain at its power-on defaults when a TCP client connects.

Printed on standard output, one flushed line each: ``bus 'NAME': listening on ENDPOINT``
(``ENDPOINT`` has no spaces; slcan buses add `` (slcan)``), a ``connect with:`` hint, and
``bus 'NAME': client … connected`` / ``… left`` as clients come and go.

The command line builds its subcommand with :func:`add_arguments` and runs it with
:func:`run`.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any, Final, TextIO

__all__ = ["add_arguments", "main", "parse_listen", "run"]

EXIT_OK: Final = 0
EXIT_BAD_INPUT: Final = 2

_MAX_PORT: Final = 65_535


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``emulate`` subcommand's arguments to ``parser``."""
    parser.add_argument("team", type=Path, help="team file, or the name of a shipped team")
    parser.add_argument(
        "--pty", action="store_true", help="serve Dynamixel chains on pseudo-terminals, not TCP"
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="BUS=HOST:PORT",
        help="where a TCP-served bus listens (repeatable; HOST defaults to 127.0.0.1)",
    )
    parser.add_argument(
        "--port-base",
        type=int,
        default=None,
        metavar="N",
        help="TCP-served buses not given by --listen listen on 127.0.0.1 at N + their index "
        "among the team's [[buses]] (default: free ports)",
    )
    parser.add_argument(
        "--reset-on-connect",
        action="store_true",
        help="rebuild a Dynamixel chain at power-on defaults whenever a client connects "
        "(default: device state persists from one client to the next)",
    )
    parser.add_argument(
        "--wire-time",
        action="store_true",
        help="answer after the time the bytes take on the real bus, so a run shows the loop "
        "rate the bus allows: Dynamixel packets at the baud rate plus each servo's Return "
        "Delay Time, CAN frames at the bit rate (worst-case bit stuffing), Modbus RTU "
        "frames with their 3.5-character gaps",
    )


def parse_listen(entries: list[str]) -> dict[str, tuple[str, int]]:
    """``--listen`` values as bus name → ``(host, port)``.

    ``BUS=PORT`` and ``BUS=:PORT`` mean ``127.0.0.1``; ``BUS=HOST:PORT`` that host.

    Raises:
        ValueError: a malformed entry, a port out of range, or a bus given twice.
    """
    addresses: dict[str, tuple[str, int]] = {}
    for entry in entries:
        name, equals, address = entry.partition("=")
        host, colon, port_text = address.rpartition(":")
        if not colon:
            host, port_text = "", address
        if not equals or not name or not port_text.isdigit():
            raise ValueError(
                f"--listen must be BUS=HOST:PORT (e.g. chain=127.0.0.1:7000); got {entry!r}"
            )
        port = int(port_text)
        if port > _MAX_PORT:
            raise ValueError(f"--listen {entry}: port must be 0–{_MAX_PORT}")
        if name in addresses:
            raise ValueError(f"--listen {entry}: bus {name!r} given twice")
        addresses[name] = (host.strip("[]") or "127.0.0.1", port)
    return addresses


def _printer(stream: TextIO) -> Any:
    lock = threading.Lock()

    def say(line: str) -> None:
        # Lines come from several serving threads: one whole line at a time, flushed.
        with lock:
            stream.write(line + "\n")
            stream.flush()

    return say


def run(args: argparse.Namespace) -> int:
    """Serve the team's devices until SIGINT or SIGTERM; the exit code (0, or 2 bad input)."""
    from herdsman.config import ConfigError, load_team
    from herdsman.controller.hal.errors import HalError
    from herdsman.service.assembly import AssemblyError, assemble
    from herdsman.service.cli import _team_path

    def error(message: str) -> int:
        sys.stderr.write(f"herdsman: error: {message}\n")
        return EXIT_BAD_INPUT

    try:
        listen = parse_listen(list(args.listen))
        if args.port_base is not None and not 0 < args.port_base <= _MAX_PORT:
            raise ValueError(f"--port-base must be 1–{_MAX_PORT}, got {args.port_base}")
        config = load_team(_team_path(args.team))
        if not config.buses:
            raise ConfigError.single(
                config.source_path or args.team,
                "",
                "buses",
                "the team has no [[buses]]: there are no devices to emulate",
            )
        if args.port_base is not None and args.port_base + len(config.buses) - 1 > _MAX_PORT:
            raise ValueError(
                f"--port-base {args.port_base}: the last bus's port exceeds {_MAX_PORT}"
            )
        team = assemble(config)
    except (ConfigError, AssemblyError, HalError, ValueError) as err:
        return error(str(err))
    emulation = importlib.import_module("herdsman.sim_backend.emulated_hardware")
    stop = threading.Event()
    say = _printer(sys.stdout)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with emulation.serve_team_devices(
            team,
            transport="pty" if args.pty else "tcp",
            listen=listen,
            port_base=args.port_base,
            reset_on_connect=args.reset_on_connect,
            serve_can=True,
            announce=say,
            wire_time=args.wire_time,
        ) as served:
            hints = []
            for bus, endpoint in served.endpoints.items():
                kind = served.kinds.get(bus)
                say(
                    f"bus '{bus}': listening on {endpoint}"
                    + (" (slcan)" if kind == "slcan" else "")
                )
                hints.append(f"--port {bus}={endpoint}")
            say(f"connect with: herdsman run {args.team} {' '.join(hints)}")
            if "slcan" in served.kinds.values():
                say(
                    "CAN buses are slcan adapters: open them with python-can's "
                    "interface 'slcan' (set interface = \"slcan\" on the bus)"
                )
            say(
                "device state persists across clients"
                + (
                    " (Dynamixel chains reset when a client connects)"
                    if args.reset_on_connect
                    else ""
                )
            )
            say("Ctrl-C stops the devices.")
            while not stop.wait(0.2):
                pass
    except (HalError, OSError) as err:
        return error(str(err))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """``python -m herdsman.service.emulate TEAM …``: the subcommand on its own."""
    parser = argparse.ArgumentParser(
        prog="herdsman emulate", description="serve emulated devices for a team's buses"
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
