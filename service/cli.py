"""The ``herdsman`` command line.

``herdsman run [TEAM.toml] [--out DIR] [--force] [--duration SECONDS] [--seed N]
[--realtime] [--emulate] [--port BUS=PORT] [--memory-limit SIZE]``
    Run a team (the shipped default when no file is given) and write its run folder.
    ``--emulate`` runs every hardware robot through the real drivers against emulated
    devices; ``--port`` points a bus at another port (e.g. one ``herdsman emulate`` serves).
    A folder another run is using is refused; one that holds an earlier run's outputs is
    refused unless ``--force``, which removes them first.
``herdsman check TEAM.toml [--emulate] [--memory-limit SIZE]``
    Validate a team file: the schema, that its backends are installed, that its course,
    obstacles and hardware devices fit, that a backend given options accepts them, and that
    the run fits in memory.
``herdsman teams``
    List the shipped example teams and courses.
``herdsman scan --port PORT [--baud BPS …]`` | ``--modbus PORT [--tcp] [--units A-B]``
| ``--can CHANNEL --interface NAME [--protocol canopen|odrive_can]``
    Find Dynamixel servos on a port across baud rates and print their settings; Modbus
    units that answer a probe register; CAN nodes (CANopen device types, ODrive axes).
``herdsman emulate TEAM.toml [--pty] [--listen BUS=HOST:PORT …] [--port-base N]
[--reset-on-connect]``
    Serve emulated devices for every bus of a team (Dynamixel and Modbus TCP on
    127.0.0.1, or pseudo-terminals; CAN buses as slcan adapters on pseudo-terminals) to one
    client run after another, and print where they listen and when clients come and go,
    until Ctrl-C.
``herdsman compare [--types A,B,…] [--count N] [--duration SECONDS] [--out DIR] [--force]``
    Run robot types with the same navigation on the same course scaled to each type's
    speed and write the robustness comparison (JSON, a markdown table, a bar plot).
``herdsman recover TELEMETRY.mcap [--out OUT]``
    Rewrite a telemetry file cut off by a crash into a complete, indexed MCAP file.
``herdsman replay TELEMETRY.mcap [--out DIR]``
    Re-render a run's or a service session's ``metrics.json`` and ``run.png`` from its
    telemetry alone (default ``DIR``: ``replay/`` beside the file); 2 for a file that is
    missing, not MCAP or not herdsman telemetry.

Memory: ``check`` and ``run`` estimate what the run will hold (robots, and the history its
metrics and plot keep per navigation update, control cycle and telemetry tick) and refuse
a team that will not fit in half the available memory, saying how many robots or how
long a run would; ``--memory-limit 4G`` sets the limit instead.

A run stops in a controlled way on SIGINT (Ctrl-C), SIGTERM or SIGHUP: the loop ends, the
actuators are stopped safely, every output is written and one line says why
(``herdsman: stopped: SIGTERM (asked to terminate)``). A second of these signals while it
stops emergency-stops the plant. SIGUSR1, or ``e`` then Enter on the terminal the run was
started from, emergency-stops the plant at once (latched: nothing more is sent); the run
then ends and writes its outputs, with the reason and time under ``emergency_stop`` in
``metrics.json``.

Exit codes:

====  ==============================================================================
0     success
1     the run failed inside (details in the run folder's ``error.log``)
2     bad input: the team file (the message names the file, the robot or group and the
      key), ``--out`` (a file, unwritable, in use by another run, an earlier run without
      ``--force``), or a team that will not fit in memory
3     the run finished but at least one robot ended faulted
4     the run was emergency-stopped (SIGUSR1, the terminal's ``e``, a second signal)
130   stopped by SIGINT (Ctrl-C); 143 by SIGTERM; 129 by SIGHUP (128 + the signal
      number; the outputs are still written)
====  ==============================================================================

When several apply, the first in this order wins: 1, the signal's code, 4, 3.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from herdsman.service.arguments import positive_seconds, seed_number

if TYPE_CHECKING:
    from herdsman.config import TeamConfig
    from herdsman.service.assembly import BackendPart, Team
    from herdsman.service.run import RunOutputs

# Each command imports what it needs inside its own function, after the arguments are parsed:
# `--help` loads nothing of the package, and `check` never imports a backend's plant (its
# physics engine, its bus libraries) unless the team gives that backend options to validate.

_THREADS_VARIABLE = "HERDSMAN_THREADS"
"""The variable :func:`herdsman.controller.navigation.requested_threads` reads, spelled out so
the help text does not import navigation (a test keeps the two equal)."""

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_FAULTED = 3
EXIT_EMERGENCY_STOP = 4
EXIT_INTERRUPTED = 130
EXIT_SIGNAL_BASE = 128
"""A run stopped by a signal exits with this plus the signal's number (130 for SIGINT)."""


def _write(stream: TextIO, text: str) -> None:
    """Write and flush, never failing a run because the reader went away.

    A closed pipe (``herdsman run … | head -1``) makes every later write fail, and Python's
    final flush at exit too; as the Python documentation on SIGPIPE recommends, the stream's
    descriptor is pointed at ``/dev/null`` so the run carries on and exits quietly. A
    terminal that hung up (the SIGHUP case) fails writes with EIO, and is treated alike.
    """
    try:
        stream.write(text)
        stream.flush()
    except OSError:  # BrokenPipeError, or EIO from a terminal that is gone
        _silence(stream)


def _fileno(stream: TextIO) -> int | None:
    """The stream's file descriptor, or ``None`` (a test's capture has none)."""
    try:
        return stream.fileno()
    except (OSError, ValueError):
        return None


def _silence(stream: TextIO) -> None:
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, stream.fileno())
        finally:
            os.close(devnull)
    except (OSError, ValueError):  # no descriptor (a test's capture): nothing to redirect
        pass


class Progress:
    """Progress of a run: a bar redrawn in place on a terminal, plain lines otherwise.

    Args:
        total_s: Plant time the run will cover.
        stream: Where to write.
    """

    def __init__(self, total_s: float, stream: TextIO) -> None:
        self._total_s = total_s
        self._stream = stream
        self._tty = stream.isatty()
        self._first: tuple[float, float] | None = None
        self._next_line_fraction = 0.1
        self._last_draw_s = 0.0

    def __call__(self, done_s: float) -> None:
        """Report that ``done_s`` of plant time is covered."""
        fraction = min(done_s / self._total_s, 1.0)
        now_s = time.perf_counter()
        # The real-time factor counts from the first report: setting up (building a MuJoCo
        # model, compiling kernels on a machine's first run) is not the run's speed.
        if self._first is None:
            self._first = (now_s, done_s)
        wall_start_s, done_start_s = self._first
        elapsed_s = now_s - wall_start_s
        rtf = (done_s - done_start_s) / elapsed_s if elapsed_s > 0 else float("inf")
        if self._tty:
            if elapsed_s - self._last_draw_s < 0.1 and fraction < 1.0:
                return
            self._last_draw_s = elapsed_s
            width = 30
            filled = round(fraction * width)
            bar = "#" * filled + "." * (width - filled)
            _write(
                self._stream,
                f"\r[{bar}] {fraction * 100:5.1f}%  t={done_s:7.1f}/{self._total_s:g} s  "
                f"{rtf:6.1f}× real time",
            )
        elif fraction + 1e-9 >= self._next_line_fraction:
            _write(
                self._stream,
                f"progress {fraction * 100:3.0f}%  t={done_s:.1f}/{self._total_s:g} s  "
                f"{rtf:.1f}x real time\n",
            )
            while self._next_line_fraction <= fraction + 1e-9:
                self._next_line_fraction += 0.1

    def finish(self) -> None:
        """End the bar's line."""
        if self._tty:
            _write(self._stream, "\n")


def _threads(text: str) -> int | None:
    if text.strip().lower() == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        message = f"must be 'auto' or a whole number; got {text!r}"
        raise argparse.ArgumentTypeError(message) from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more; got {value}")
    return value


def _memory_size(text: str) -> float:
    from herdsman.service.resources import parse_bytes

    try:
        return parse_bytes(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _add_memory_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--memory-limit",
        type=_memory_size,
        metavar="SIZE",
        help="refuse a team whose run needs more memory than SIZE, e.g. 4G (default: half "
        "the available memory)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="herdsman",
        description="Control service for groups of robots: simulated dry runs, "
        "hardware-in-the-loop and real teams from one team file.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = commands.add_parser("run", help="run a team and write a run folder")
    run.add_argument(
        "team",
        nargs="?",
        type=Path,
        help="team file, or the name of a shipped team (default: the shipped default)",
    )
    run.add_argument("--out", type=Path, help="run folder (default: runs/TEAM-TIMESTAMP)")
    run.add_argument(
        "--force",
        action="store_true",
        help="replace an earlier run's outputs in --out (refused without it)",
    )
    run.add_argument(
        "--duration", type=positive_seconds, metavar="SECONDS", help="override duration_s"
    )
    run.add_argument("--seed", type=seed_number, metavar="N", help="override seed")
    run.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    _add_gains_argument(run)
    run.add_argument(
        "--threads",
        type=_threads,
        metavar="N|auto",
        help="threads a large group's navigation may use (default: auto, or "
        f"${_THREADS_VARIABLE}; 1: one thread)",
    )
    _add_hardware_arguments(run)
    _add_memory_argument(run)

    check = commands.add_parser("check", help="validate a team file")
    check.add_argument("team", type=Path, help="team file, or the name of a shipped team")
    _add_gains_argument(check)
    _add_hardware_arguments(check)
    _add_memory_argument(check)

    commands.add_parser("teams", help="list the shipped example teams and courses")

    from herdsman.service.tuning import command as tune_command

    tune_command.add_parser(commands)

    from herdsman.service.comparison import command as compare_command

    compare_command.add_parser(commands)

    scan = commands.add_parser(
        "scan", help="find devices: Dynamixel servos, CAN nodes or Modbus units"
    )
    where = scan.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="Dynamixel: serial port or pyserial URL, e.g. /dev/ttyUSB0")
    where.add_argument(
        "--modbus", metavar="PORT", help="Modbus: serial port (RTU) or host:port with --tcp"
    )
    where.add_argument("--can", metavar="CHANNEL", help="CAN: the python-can channel, e.g. can0")
    scan.add_argument(
        "--baud",
        type=int,
        action="append",
        metavar="BPS",
        help="baud rate to try (Dynamixel: repeat for several; default: the common ones; "
        "Modbus RTU: the line's rate, default 115200)",
    )
    scan.add_argument("--tcp", action="store_true", help="Modbus: the port is host:port (TCP)")
    scan.add_argument(
        "--units",
        default="1-16",
        metavar="A-B",
        help="Modbus: unit ids to probe (default 1-16)",
    )
    scan.add_argument(
        "--register",
        type=lambda text: int(text, 0),
        help="Modbus: holding register to read (default: the map's probe register)",
    )
    scan.add_argument("--map", help="Modbus: register map (default zlac8015d)")
    scan.add_argument(
        "--interface", help="CAN: the python-can interface (socketcan, pcan, …), required"
    )
    scan.add_argument(
        "--protocol",
        choices=("canopen", "odrive_can"),
        default="canopen",
        help="CAN: what to look for (default canopen)",
    )
    scan.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate")
    scan.add_argument(
        "--latency-ms",
        type=float,
        default=16.0,
        help="the USB adapter's latency timer in ms (default 16, the FTDI default)",
    )

    # These modules import only the standard library until their command runs.
    from herdsman.service import emulate, mcap_recovery, replay, serve

    serve_parser = commands.add_parser(
        "serve",
        help="hold a team disarmed and serve its HTTP API, live stream and operator console",
    )
    serve.add_arguments(serve_parser)
    _add_hardware_arguments(serve_parser)

    emulate.add_arguments(
        commands.add_parser(
            "emulate", help="serve emulated devices for a team's buses, run after run, until Ctrl-C"
        )
    )
    mcap_recovery.add_arguments(
        commands.add_parser(
            "recover",
            help="rewrite a telemetry file cut off by a crash into a complete, indexed MCAP file",
        )
    )
    replay.add_arguments(
        commands.add_parser(
            "replay",
            help="re-render a run's or a session's metrics and plot from its telemetry file",
        )
    )
    return parser


def _add_hardware_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--emulate",
        action="store_true",
        help="run hardware robots through the real drivers against emulated devices",
    )
    parser.add_argument(
        "--port",
        action="append",
        default=[],
        metavar="BUS=PORT",
        help="use PORT for bus BUS instead of the team file's (repeatable)",
    )


def _with_ports(config: TeamConfig, overrides: Sequence[str]) -> TeamConfig:
    """The team with ``--port BUS=PORT`` overrides applied to its ``[[buses]]``.

    Raises:
        ConfigError: an override that is not ``BUS=PORT`` or names no bus of the team.
    """
    from herdsman.config import ConfigError

    if not overrides:
        return config
    source = config.source_path or Path("<team>")
    ports: dict[str, str] = {}
    names = [bus.name for bus in config.buses]
    for override in overrides:
        name, equals, port = override.partition("=")
        if not equals or not name or not port:
            raise ConfigError.single(
                source,
                "",
                "",
                f"--port must be BUS=PORT (e.g. chain=/dev/ttyUSB1); got {override!r}",
            )
        if name not in names:
            known = ", ".join(names) or "none"
            raise ConfigError.single(
                source, "", "", f"--port {override}: the team has no bus {name!r}; buses: {known}"
            )
        ports[name] = port
    buses = [
        bus.model_copy(update={"port": ports[bus.name]}) if bus.name in ports else bus
        for bus in config.buses
    ]
    return config.model_copy(update={"buses": buses})


def _error(message: str) -> int:
    sys.stderr.write(f"herdsman: error: {message}\n")
    return EXIT_BAD_INPUT


def _input_errors() -> tuple[type[Exception], ...]:
    """The errors that mean bad input (exit code 2), imported only once a command needs them."""
    from herdsman.config import ConfigError
    from herdsman.controller.hal.errors import HalError
    from herdsman.service.assembly import AssemblyError
    from herdsman.service.resources import ResourceError
    from herdsman.service.run_folder import RunFolderError

    return (ConfigError, AssemblyError, HalError, ResourceError, RunFolderError)


def _locate_backends(config: TeamConfig, *, emulate: bool) -> None:
    """Check that every backend the team names is registered and its module is installed.

    The module is located (:func:`importlib.util.find_spec`), not imported: importing a
    backend loads its physics engine or bus libraries, which ``check`` must not pay for.

    Raises:
        ConfigError: a backend is unknown, or its module (or a package above it) is missing,
            located at the group or robot that names it.
    """
    import importlib.util

    from herdsman.config import ConfigError
    from herdsman.config.hardware import HARDWARE_BACKEND
    from herdsman.controller.hal.errors import BackendUnavailableError, HalError
    from herdsman.controller.hal.registry import backend_entry
    from herdsman.service.assembly import EMULATED_BACKEND

    source = config.source_path or Path("<team>")
    named = [(f"group {g.name!r}", g.backend) for g in config.groups]
    named += [(f"robot {r.name!r}", r.backend) for r in config.robots]
    for where, backend in named:
        if emulate and backend == HARDWARE_BACKEND:
            backend = EMULATED_BACKEND
        try:
            entry = backend_entry(backend)
            try:
                found = importlib.util.find_spec(entry.module) is not None
            except ImportError:  # a package above the module is missing
                found = False
            if not found:
                raise BackendUnavailableError(
                    f"backend {backend!r} cannot be loaded: module {entry.module!r} is missing; "
                    f"install the package that provides it"
                )
        except HalError as err:
            raise ConfigError.single(source, where, "backend", str(err)) from err


def _check_runnable(config: TeamConfig, *, emulate: bool = False, build: bool = True) -> Team:
    """Checks beyond the schema: the backends exist, the course builds, the backends accept.

    Args:
        config: The validated team file.
        emulate: Put hardware robots on emulated devices (``--emulate``).
        build: Build (not configure) every part's plant, so each backend checks its options.
            Without it (``check``), only a part given options (its groups' and robots'
            ``options``, scheduled faults, hardware devices) is built, and the others'
            backends are located without being imported.

    Returns:
        The assembled team, so a run does not assemble it again.

    Raises:
        ConfigError: a backend is unknown or missing, or refuses the team's options; a
            hardware robot's devices do not match its model's joints.
        AssemblyError: the course or an obstacle cannot be built.
    """
    from herdsman.config import ConfigError
    from herdsman.controller.hal.errors import HalError
    from herdsman.service.assembly import assemble

    _locate_backends(config, emulate=emulate)
    team = assemble(config)
    if emulate:
        team = team.emulated()
    if not build and not any(_checked_only_when_built(part) for part in team.parts):
        return team
    try:
        team.create_plant().shutdown()
    except HalError as err:
        raise ConfigError.single(
            config.source_path or Path("<team>"),
            _options_culprit(config, team),
            "options",
            str(err),
        ) from err
    return team


def _checked_only_when_built(part: BackendPart) -> bool:
    """Whether a part's backend checks something only when its plant is built.

    A shipped simulated backend's options were checked when the file loaded and it has
    nothing else to check; the hardware plant checks its devices against the drivers, and
    a third-party backend checks its own options tables.
    """
    from herdsman.config.backends import BackendOptions
    from herdsman.drivers.options import HardwareOptions
    from herdsman.sim_backend.emulated_options import EmulatedHardwareOptions

    if isinstance(part.options, BackendOptions):
        return isinstance(part.options, HardwareOptions | EmulatedHardwareOptions)
    return bool(part.options)


def _options_culprit(config: TeamConfig, team: Team) -> str:
    """The first group or robot whose own options the backend refuses, or ``""``."""
    import dataclasses

    from herdsman.controller.hal.errors import HalError
    from herdsman.controller.hal.registry import create_plant

    tables = [(f"group {g.name!r}", g.backend, g.options) for g in config.groups]
    tables += [(f"robot {r.name!r}", r.backend, r.options) for r in config.robots]
    if len(team.parts) != 1:
        return ""
    for where, backend, options in tables:
        if not options or backend != team.parts[0].backend:
            continue
        setup = dataclasses.replace(team.setup, options=options)
        try:
            create_plant(team.backend, team.spec, setup).shutdown()
        except HalError:
            return where
    return ""


def _team_path(team: Path | None) -> Path:
    """The file to load: the default team, a path, or the name of a shipped team."""
    from herdsman.config import ConfigError, default_team_path, shipped_teams

    if team is None:
        return default_team_path()
    shipped = shipped_teams()
    if not team.exists() and team.suffix == "":
        if str(team) in shipped:
            return shipped[str(team)]
        raise ConfigError.single(
            team,
            "",
            "",
            "no such file, and no shipped team of that name; shipped teams: "
            + ", ".join(sorted(shipped)),
        )
    return team


def _command_check(args: argparse.Namespace) -> int:
    from herdsman.config import load_team
    from herdsman.service.resources import check_memory, format_bytes

    try:
        config = _with_ports(_with_gains(load_team(_team_path(args.team)), args.gains), args.port)
        estimate = check_memory(config, limit_bytes=args.memory_limit)
        _check_runnable(config, emulate=args.emulate, build=False)
    except _input_errors() as err:
        return _error(str(err))
    groups = len(config.groups) + len(config.robots)
    backends = {group.backend for group in config.groups} | {r.backend for r in config.robots}
    print(
        f"ok: {args.team}: team {config.name!r}, {config.robot_count} robots in {groups} "
        f"group(s), course {config.course.name!r}, {config.duration_s:g} s, "
        f"backends: {', '.join(sorted(backends))}, memory about "
        f"{format_bytes(estimate.total_bytes)}"
    )
    return EXIT_OK


def _command_teams() -> int:
    from herdsman.config import shipped_courses, shipped_teams
    from herdsman.controller.hal.registry import available_backends

    print("shipped teams (herdsman run <name> or herdsman run <path>):")
    for name, path in sorted(shipped_teams().items()):
        print(f"  {name:16s} {path}")
    print('shipped courses (course = { file = "<name>" }):')
    for name, path in sorted(shipped_courses().items()):
        print(f"  {name:16s} {path}")
    print(f"backends: {', '.join(available_backends())}")
    return EXIT_OK


def _default_folder(config: TeamConfig) -> Path:
    from datetime import datetime

    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.name}-{stamp}"


def _print_summary(outputs: RunOutputs) -> None:
    s = outputs.summary
    lines = [
        f"team {s['team']!r}: {s['n_robots']} robots, {s['duration_s']:g} s simulated in "
        f"{s['wall_time_s']:g} s ({s.get('real_time_factor', 0):g}× real time)",
        f"  contact events {s['collisions']}, outside edges "
        f"{s['path_outside_fraction'] * 100:.1f}%, speed error "
        f"{s['speed_error_mean_m_s']:.3f} m/s, mean speed {s['speed_mean_m_s']:.2f} m/s "
        f"(nominal {s['nominal_speed_m_s']:g}), faulted robots {s['robots_faulted']}, "
        f"overruns {s.get('overruns', 0)}",
    ]
    lines += [
        f"  {robot['name']}: {robot['health']}: {robot['health_reason']}"
        for robot in s["robots"]
        if robot["health"] != "ok"
    ]
    lines += [
        f"  telemetry {outputs.telemetry}",
        f"  metrics   {outputs.metrics}",
        f"  plot      {outputs.plot}",
    ]
    _write(sys.stdout, "".join(line + "\n" for line in lines))


def _run_exit_code(outputs: RunOutputs, stop_signal: int | None) -> int:
    """The exit code of a run that wrote its outputs (the module docstring's table)."""
    if stop_signal is not None:
        return EXIT_SIGNAL_BASE + stop_signal
    if "emergency_stop" in outputs.summary:
        return EXIT_EMERGENCY_STOP
    if outputs.summary.get("robots_faulted", 0):
        return EXIT_FAULTED
    return EXIT_OK


def _command_run(args: argparse.Namespace) -> int:
    import traceback

    from herdsman.config import load_team
    from herdsman.controller.hal.errors import HalError
    from herdsman.controller.navigation import requested_threads, set_threads
    from herdsman.service.assembly import AssemblyError
    from herdsman.service.resources import check_memory
    from herdsman.service.run import run_team
    from herdsman.service.run_folder import RunFolder
    from herdsman.service.signals import RunSignals, stdin_terminal

    def announce_emergency_stop(reason: str) -> None:
        _write(sys.stderr, f"\nherdsman: EMERGENCY STOP: {reason}; nothing more is sent\n")

    terminal = stdin_terminal()
    with RunSignals(
        terminal=terminal, on_emergency_stop=announce_emergency_stop, notice_fd=_fileno(sys.stderr)
    ) as signals:
        try:
            config = load_team(_team_path(args.team)).with_overrides(
                duration_s=args.duration, seed=args.seed
            )
            config = _with_gains(config, args.gains)
            config = _with_ports(config, args.port)
            check_memory(config, limit_bytes=args.memory_limit)
            team = _check_runnable(config, emulate=args.emulate)
        except _input_errors() as err:
            return _error(str(err))
        try:
            set_threads(args.threads if args.threads is not None else requested_threads())
        except ValueError as err:  # a bad HERDSMAN_THREADS
            return _error(str(err))
        folder = RunFolder(
            args.out if args.out is not None else _default_folder(config), force=args.force
        )
        try:
            folder.acquire()
        except _input_errors() as err:
            return _error(str(err))
        with folder:
            if terminal is not None:
                _write(sys.stderr, "herdsman: e then Enter: emergency stop\n")
            progress = Progress(config.duration_s, sys.stderr)
            try:
                outputs = run_team(
                    team,
                    folder.path,
                    pace_to_wall_clock=args.realtime,
                    on_progress=progress,
                    on_loop=signals.attach_loop,
                    on_plant=signals.attach_plant,
                    on_loop_end=signals.wait_for_emergency_stop,
                )
            except (AssemblyError, HalError) as err:
                progress.finish()
                return _error(str(err))
            except Exception as err:
                progress.finish()
                log = folder.path / "error.log"
                log.write_text(traceback.format_exc())
                _write(
                    sys.stderr,
                    f"herdsman: the run failed: {type(err).__name__}: {err}\n"
                    f"  outputs written so far are in {folder.path}; the traceback is in {log}\n",
                )
                return EXIT_FAILED
        progress.finish()
        _print_summary(outputs)
        estop = outputs.summary.get("emergency_stop")
        if estop is not None:
            _write(
                sys.stderr,
                f"herdsman: emergency stop: {estop['reason']} (t={estop['time_s']:g} s); "
                f"outputs in {folder.path}\n",
            )
        if signals.stop_reason is not None:
            _write(sys.stderr, f"herdsman: stopped: {signals.stop_reason}\n")
        return _run_exit_code(outputs, signals.stop_signal)


def _unit_range(text: str) -> range:
    low, dash, high = text.partition("-")
    try:
        first = int(low)
        last = int(high) if dash else first
    except ValueError:
        raise ValueError(f"--units must be A-B, e.g. 1-16; got {text!r}") from None
    if not 0 <= first <= last <= 255:
        raise ValueError(f"--units must be within 0-255 with A <= B; got {text!r}")
    return range(first, last + 1)


def _command_scan(args: argparse.Namespace) -> int:
    if args.modbus is not None:
        return _command_scan_modbus(args)
    if args.can is not None:
        return _command_scan_can(args)
    from herdsman.controller.hal.errors import HalError

    # The drivers are imported only for this command, as backends are: `herdsman run` of a
    # simulated team never loads them.
    scan = importlib.import_module("herdsman.drivers.dynamixel.scan")
    try:
        servos = scan.scan_port(
            args.port,
            baud_rates=args.baud or scan.DEFAULT_SCAN_BAUD_RATES,
            latency_timer_ms=args.latency_ms,
        )
    except (HalError, ValueError, OSError) as err:
        return _error(f"scan {args.port}: {err}")
    print(scan.format_servos(args.port, servos))
    return EXIT_OK


def _command_scan_modbus(args: argparse.Namespace) -> int:
    from herdsman.controller.hal.errors import HalError

    scan = importlib.import_module("herdsman.drivers.modbus.scan")
    try:
        units = scan.scan_modbus(
            args.modbus,
            protocol="modbus_tcp" if args.tcp else "modbus_rtu",
            baud_rate=args.baud[0] if args.baud else 115_200,
            units=_unit_range(args.units),
            register=args.register,
            drive_map=args.map,
        )
    except (HalError, ValueError, OSError) as err:
        return _error(f"scan {args.modbus}: {err}")
    print(scan.format_units(args.modbus, units))
    return EXIT_OK


def _command_scan_can(args: argparse.Namespace) -> int:
    if not args.interface:
        return _error(
            "scan --can needs --interface (socketcan, pcan, …): it is never read from the "
            "environment"
        )
    from herdsman.controller.hal.errors import HalError

    scan = importlib.import_module("herdsman.drivers.can_scan")
    try:
        nodes = scan.scan_can(
            args.can, interface=args.interface, protocol=args.protocol, bitrate=args.bitrate
        )
    except (HalError, ValueError, OSError) as err:
        return _error(f"scan {args.interface}:{args.can}: {err}")
    print(scan.format_nodes(f"{args.interface}:{args.can}", nodes))
    return EXIT_OK


def _add_gains_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--gains",
        type=Path,
        metavar="FILE",
        help="lay a gains file ([types.<name>.gains] tables, as herdsman tune writes) "
        "over the team file",
    )


def _with_gains(config: TeamConfig, gains: Path | None) -> TeamConfig:
    if gains is None:
        return config
    from herdsman.config.gains_file import apply_gains_file

    return apply_gains_file(config, gains)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``herdsman`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    if args.command == "run":
        try:
            return _command_run(args)
        except KeyboardInterrupt:  # a second Ctrl-C before there was a plant to stop
            _write(sys.stderr, "herdsman: stopped: interrupted before the run started\n")
            return EXIT_INTERRUPTED
    if args.command == "check":
        return _command_check(args)
    if args.command == "teams":
        return _command_teams()
    if args.command == "scan":
        return _command_scan(args)
    if args.command == "emulate":
        from herdsman.service import emulate

        return emulate.run(args)
    if args.command == "tune":
        from herdsman.service.tuning import command as tune_command

        return tune_command.run(args)
    if args.command == "compare":
        from herdsman.service.comparison import command as compare_command

        return compare_command.run(args)
    if args.command == "serve":
        from herdsman.service import serve

        return serve.run(args)
    if args.command == "recover":
        from herdsman.service import mcap_recovery

        return mcap_recovery.run(args)
    if args.command == "replay":
        from herdsman.service import replay

        return replay.run(args)
    return _command_run(args)


if __name__ == "__main__":
    sys.exit(main())
