"""Replay a telemetry file: its metrics and plot from the telemetry alone (``herdsman replay``).

``herdsman replay RUN.mcap [--out DIR]`` reads the ``telemetry.mcap`` a run or a service
session (``herdsman serve``) wrote and writes ``metrics.json`` and ``run.png`` into ``DIR``
(default: a ``replay`` folder beside the file, so a run's own outputs are never replaced).
No team file is needed: the course is rebuilt from the description on ``/herdsman/team``
(a :class:`~herdsman.controller.navigation.path.CatmullRomPath`, as the run built it) and
every figure is computed from the samples on ``/herdsman/robots``, the loop's counts on
``/herdsman/cycle`` and the events on ``/herdsman/events``.

What is computed, and how it compares with the run's own ``metrics.json``
-------------------------------------------------------------------------

The run measures at its navigation updates and every control cycle; the telemetry holds
one sample per telemetry tick (``telemetry_hz``, 10 Hz in the shipped teams), so:

========================================  ==================================================
figure                                    agreement with the run's ``metrics.json``
========================================  ==================================================
``speed_mean_m_s``, ``speed_error_mean``  the same samples when ``telemetry_hz`` equals
``_m_s``, ``nominal_speed_error_mean``    ``navigation_hz`` (the shipped teams): equal up to
``_m_s``, ``path_outside_fraction``,      the log's rounding (10⁻⁴ m, m/s); otherwise
``progress_m``, ``laps``, ``health``      averages over other instants of the same run
``distance_m``, ``distance_mean_m``       shorter: the run sums every control cycle up to
                                          its last, the log chords between samples up to
                                          the last sample (at most one telemetry period of
                                          travel, plus the chord's shortfall in turns)
``collisions`` (contact events)           checked at each sample, not each control cycle:
                                          a contact shorter than a telemetry period can be
                                          missed, and a pair that parts and touches again
                                          within one counts once; footprint circles
                                          (``|p_i − p_j| < r_i + r_j``, the reduced-order
                                          plant's rule), where MuJoCo reports its geoms'
                                          contacts
``duration_s``                            the time spanned by the samples: one telemetry
                                          period short of the run's
========================================  ==================================================

The formation figures (spacing, heading error, settle time), the characters', the loop's
timing and obstacle penetrations are not in the telemetry and are not replayed.

A file without robot radii (written before the team description recorded ``radius_m``)
gets its contact events from the plant's per-sample contact counts instead (a rise counts
as that many events; no per-robot figures), and says so under ``replay.notes``.

Service sessions. A session holds its team disarmed between commands, so the speed and
path figures count only the samples while it was armed: from each ``arm`` event to the
next ``stop``, ``emergency_stop``, ``rearm``, ``failure`` or ``service`` event. Distances,
progress, contacts and health count the whole file. A course changed by an operator
(``parameters`` event) is not in the telemetry: the course is the one the session started
with.

Errors (:class:`ReplayInputError`, exit code 2): the file is missing or not an MCAP file;
it has no ``/herdsman/team`` channel ("not a herdsman telemetry file"); its description or
samples are malformed; nothing of it is readable. A file cut off by a crash (which the
standard reader refuses) is read through :mod:`~herdsman.service.mcap_recovery` up to its
last complete record, with a note pointing at ``herdsman recover`` to repair the file.

This module imports only the standard library until a file is replayed, so that the
command line's parser stays cheap.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:
    from herdsman.controller.hal.types import FloatArray
    from herdsman.controller.navigation.path import CatmullRomPath

__all__ = [
    "Replay",
    "ReplayInputError",
    "ReplayOutputs",
    "add_arguments",
    "replay",
    "replay_telemetry",
    "run",
]

EXIT_OK: Final = 0
EXIT_BAD_INPUT: Final = 2
METRICS_FILE: Final = "metrics.json"
PLOT_FILE: Final = "run.png"
DEFAULT_FOLDER: Final = "replay"
"""The folder beside the telemetry file that receives the outputs by default."""

TEAM_TOPIC: Final = "/herdsman/team"
ROBOTS_TOPIC: Final = "/herdsman/robots"
CYCLE_TOPIC: Final = "/herdsman/cycle"
EVENTS_TOPIC: Final = "/herdsman/events"
_MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
_HEALTH_NAMES: Final = ("ok", "stale", "fault")
_SERIES_SAMPLES: Final = 20_000
"""Samples of each plotted series kept; beyond them every other one is dropped."""
_CONTACT_EVENTS_LISTED: Final = 1000
"""Contact events listed one by one in ``metrics.json`` (all are counted)."""
_ARM_ENDS: Final = frozenset({"stop", "emergency_stop", "rearm", "failure", "service"})
"""Operator event kinds after which a session no longer drives."""


class ReplayInputError(ValueError):
    """The file cannot be replayed: missing, not MCAP, not herdsman telemetry, malformed.

    The message names the file and what is wrong with it.
    """


class _UnreadableError(Exception):
    """The standard MCAP reader gave up on the file (a cut-off file, usually)."""


@dataclass(frozen=True)
class ReplayOutputs:
    """What :func:`replay` wrote.

    Attributes:
        folder: Where the outputs are.
        metrics: ``metrics.json``.
        plot: ``run.png``.
        summary: The content of ``metrics.json``.
    """

    folder: Path
    metrics: Path
    plot: Path
    summary: dict[str, Any]


# --- reading ---------------------------------------------------------------------------------


def _json_messages(path: Path, topics: list[str]) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time in ns, payload) of the messages on ``topics``, in log-time order.

    Raises:
        _UnreadableError: the standard reader failed (the file is cut off or damaged).
    """
    from mcap.reader import make_reader

    with path.open("rb") as stream:
        try:
            reader = make_reader(stream)
            for _, channel, message in reader.iter_messages(topics=topics):
                yield channel.topic, message.log_time, message.data
        # The reader raises its own errors, struct's, EOFError and each decompressor's
        # error types on a damaged file: any of them means "read it another way".
        except Exception as err:
            raise _UnreadableError(f"{type(err).__name__}: {err}") from err


def _decode(topic: str, data: bytes, path: Path) -> dict[str, Any]:
    try:
        value = json.loads(data)
    except ValueError as err:
        raise ReplayInputError(f"{path}: a message on {topic} is not JSON: {err}") from None
    if not isinstance(value, dict):
        raise ReplayInputError(f"{path}: a message on {topic} is not a JSON object")
    return value


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ReplayInputError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayInputError(
            f"{path} is a folder; give its telemetry file, e.g. {path / 'telemetry.mcap'}"
        )
    try:
        with path.open("rb") as stream:
            head = stream.read(len(_MCAP_MAGIC))
    except OSError as err:
        raise ReplayInputError(f"{path}: cannot read: {err.strerror}") from None
    if head != _MCAP_MAGIC:
        raise ReplayInputError(f"{path} is not an MCAP file (no MCAP magic at its start)")


# --- figures ---------------------------------------------------------------------------------


@dataclass
class _Series:
    """Values over time, decimated by two whenever ``limit`` samples are held (bounded)."""

    limit: int = _SERIES_SAMPLES
    rows: list[tuple[float, ...]] = field(default_factory=list)
    _every: int = 1
    _seen: int = 0

    def add(self, row: tuple[float, ...]) -> None:
        index = self._seen
        self._seen += 1
        if index % self._every:
            return
        if len(self.rows) >= self.limit:
            del self.rows[1::2]
            self._every *= 2
            if index % self._every:
                return
        self.rows.append(row)


@dataclass(frozen=True)
class _Team:
    """What the replay needs of the description on ``/herdsman/team``."""

    name: str
    backend: str
    robots: list[dict[str, Any]]
    course_name: str
    path: CatmullRomPath
    radius_m: FloatArray | None
    nominal_speed_m_s: float | None
    telemetry_hz: float | None
    navigation_hz: float | None


def _team(description: dict[str, Any], source: Path) -> _Team:
    """The description checked and its course rebuilt.

    Raises:
        ReplayInputError: a key is missing or holds the wrong type, or the course does not
            build.
    """
    import numpy as np

    from herdsman.controller.navigation.path import CatmullRomPath

    where = f"{source}: {TEAM_TOPIC}"
    robots = description.get("robots")
    course = description.get("course")
    if not isinstance(robots, list) or not all(
        isinstance(r, dict) and isinstance(r.get("name"), str) for r in robots
    ):
        raise ReplayInputError(f"{where}: 'robots' must be a list of robots with names")
    if not isinstance(course, dict):
        raise ReplayInputError(f"{where}: no 'course'")
    try:
        path = CatmullRomPath(
            np.asarray(course["points_m"], dtype=np.float64),
            closed=bool(course["closed"]),
            half_width_m=float(course["half_width_m"]),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ReplayInputError(f"{where}: the course cannot be rebuilt: {err}") from None
    radii = [r.get("radius_m") for r in robots]
    radius_m = (
        np.asarray(radii, dtype=np.float64)
        if robots and all(isinstance(r, int | float) and r > 0 for r in radii)
        else None
    )
    nominal = description.get("nominal_speed_m_s")
    rates = description.get("rates")
    if not isinstance(rates, dict):
        rates = {}
    return _Team(
        name=str(description.get("team", "")),
        backend=str(description.get("backend", "")),
        robots=robots,
        course_name=str(course.get("name", "")),
        path=path,
        radius_m=radius_m,
        nominal_speed_m_s=float(nominal) if isinstance(nominal, int | float) else None,
        telemetry_hz=_number(rates.get("telemetry_hz")),
        navigation_hz=_number(rates.get("navigation_hz")),
    )


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) else None


def _armed_intervals(events: list[dict[str, Any]]) -> list[tuple[float, float]] | None:
    """Plant-time intervals while a service session drove its team; ``None`` for a run.

    A run logs no operator events (only health changes, which have no ``kind``).
    """
    kinds = [e for e in events if isinstance(e.get("kind"), str)]
    if not kinds:
        return None
    intervals: list[tuple[float, float]] = []
    start: float | None = None
    for event in kinds:
        time_s = event.get("time_s")
        if not isinstance(time_s, int | float):
            continue
        if event["kind"] == "arm" and start is None:
            start = float(time_s)
        elif event["kind"] in _ARM_ENDS and start is not None:
            intervals.append((start, float(time_s)))
            start = None
    if start is not None:
        intervals.append((start, math.inf))
    return intervals


class _Accumulator:
    """The figures of :mod:`herdsman.controller.metrics`, sample by sample from the log.

    Memory stays bounded: per robot sums, the current contact pairs, decimated series and
    tracks of at most :data:`~herdsman.service.resources.PLOTTED_ROBOTS` robots.
    """

    def __init__(self, team: _Team, armed: list[tuple[float, float]] | None) -> None:
        import numpy as np

        from herdsman.service.resources import PLOTTED_ROBOTS, TRACK_SAMPLES

        n = len(team.robots)
        self.team = team
        self.n = n
        self.armed = armed
        self.samples = 0
        self.samples_counted = 0
        self.first_time_s = math.nan
        self.last_time_s = math.nan
        self.period_sum_s = 0.0
        self.distance_m = np.zeros(n)
        self.progress_m = np.zeros(n)
        self.counted = np.zeros(n, dtype=np.int64)
        self.outside = np.zeros(n, dtype=np.int64)
        self.speed_sum = np.zeros(n)
        self.speed_error_sum = np.zeros(n)
        self.nominal_error_sum = np.zeros(n)
        self.collisions = 0
        self.collisions_per_robot = np.zeros(n, dtype=np.int64)
        self.contact_events: list[dict[str, Any]] = []
        self.contact_points: list[tuple[float, float]] = []
        self.health = np.zeros(n, dtype=np.int8)
        self._last_xy: FloatArray | None = None
        self._last_s: FloatArray | None = None
        self._contact_keys: set[int] = set()
        self._plant_contacts = 0
        self.series = _Series()
        stride = max(1, -(-n // PLOTTED_ROBOTS))
        self.track_robots = np.arange(0, n, stride)
        self.tracks = _Series(limit=TRACK_SAMPLES)

    def _driving(self, time_s: float) -> bool:
        if self.armed is None:
            return True
        return any(start <= time_s < end for start, end in self.armed)

    def add_sample(self, sample: dict[str, Any], where: str) -> None:
        """One ``/herdsman/robots`` message.

        Raises:
            ReplayInputError: a key is missing or its array has the wrong length.
        """
        import numpy as np

        try:
            time_s = float(sample["time_s"])
            x = np.asarray(sample["x_m"], dtype=np.float64)
            y = np.asarray(sample["y_m"], dtype=np.float64)
            speed = np.asarray(sample["speed_m_s"], dtype=np.float64)
            desired = np.asarray(sample["desired_speed_m_s"], dtype=np.float64)
            health = np.asarray(sample["health"], dtype=np.int8)
        except (KeyError, TypeError, ValueError) as err:
            raise ReplayInputError(f"{where}: a sample is malformed: {err!r}") from None
        if not all(a.shape == (self.n,) for a in (x, y, speed, desired, health)):
            raise ReplayInputError(
                f"{where}: the sample at t={time_s:g} s does not hold {self.n} robots"
            )
        if self.samples == 0:
            self.first_time_s = time_s
        else:
            self.period_sum_s += time_s - self.last_time_s
        self.samples += 1
        self.last_time_s = time_s
        self.health = health
        xy = np.column_stack([x, y])
        finite = np.isfinite(xy).all(axis=1)
        if self._last_xy is not None:
            step = np.hypot(*(xy - self._last_xy).T)
            self.distance_m += np.where(np.isfinite(step), step, 0.0)
        self._last_xy = xy
        path = self.team.path
        s_m = np.full(self.n, np.nan)
        lateral_m = np.full(self.n, np.nan)
        if finite.any():
            hint = None if self._last_s is None else self._last_s[finite]
            projection = path.project(xy[finite], hint_s_m=hint)
            s_m[finite] = projection.s_m
            lateral_m[finite] = projection.lateral_m
        self._track_progress(s_m)
        self._count_contacts(xy, finite, time_s)
        self.tracks.add(tuple(xy[self.track_robots].ravel()))

        ok = (health == 0) & finite & np.isfinite(speed) & np.isfinite(desired)
        driving = self._driving(time_s)
        outside = np.abs(lateral_m) > path.half_width_m
        speed_error = np.abs(speed - desired)
        counts = np.bincount(np.clip(health, 0, 2).astype(np.intp), minlength=3)
        n_ok = int(np.count_nonzero(ok))
        row: tuple[float, ...]
        if driving:
            self.samples_counted += 1
            self.counted += ok
            self.outside += ok & outside
            self.speed_sum += np.where(ok, speed, 0.0)
            self.speed_error_sum += np.where(ok, speed_error, 0.0)
            if self.team.nominal_speed_m_s is not None:
                nominal_error = np.abs(speed - self.team.nominal_speed_m_s)
                self.nominal_error_sum += np.where(ok, nominal_error, 0.0)
        if n_ok:
            row = (
                time_s,
                float(speed[ok].mean()),
                float(desired[ok].mean()),
                float(outside[ok].mean()),
                float(np.abs(lateral_m[ok]).mean()),
            )
        else:
            row = (time_s, math.nan, math.nan, math.nan, math.nan)
        self.series.add((*row, float(self.collisions), *map(float, counts[:3])))

    def add_cycle(self, cycle: dict[str, Any]) -> None:
        """One ``/herdsman/cycle`` message: the plant's contact count (without radii)."""
        if self.team.radius_m is not None:
            return
        contacts = cycle.get("contacts")
        if not isinstance(contacts, int):
            return
        if contacts > self._plant_contacts:
            self.collisions += contacts - self._plant_contacts
        self._plant_contacts = contacts

    def _track_progress(self, s_m: FloatArray) -> None:
        import numpy as np

        length = self.team.path.length_m
        if self._last_s is not None:
            step = s_m - self._last_s
            step = np.where(step > length / 2.0, step - length, step)
            step = np.where(step < -length / 2.0, step + length, step)
            self.progress_m += np.where(np.isfinite(step), step, 0.0)
            s_m = np.where(np.isfinite(s_m), s_m, self._last_s)
        self._last_s = s_m

    def _count_contacts(self, xy: FloatArray, finite: Any, time_s: float) -> None:
        import numpy as np
        from scipy.spatial import cKDTree

        radius = self.team.radius_m
        if radius is None or self.n < 2:
            return
        index = np.flatnonzero(finite)
        if index.size < 2:
            self._contact_keys = set()
            return
        points = xy[index]
        pairs = cKDTree(points).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
        first, second = index[pairs[:, 0]], index[pairs[:, 1]]
        gap = np.hypot(*(xy[first] - xy[second]).T)
        touching = gap < radius[first] + radius[second]
        low = np.minimum(first[touching], second[touching])
        high = np.maximum(first[touching], second[touching])
        keys = set((low * self.n + high).tolist())
        for key in sorted(keys - self._contact_keys):
            a, b = divmod(key, self.n)
            self.collisions += 1
            self.collisions_per_robot[[a, b]] += 1
            mid = (xy[a] + xy[b]) / 2.0
            self.contact_points.append((float(mid[0]), float(mid[1])))
            if len(self.contact_events) < _CONTACT_EVENTS_LISTED:
                self.contact_events.append(
                    {
                        "time_s": round(time_s, 6),
                        "robots": [self.team.robots[a]["name"], self.team.robots[b]["name"]],
                        "x_m": round(float(mid[0]), 3),
                        "y_m": round(float(mid[1]), 3),
                    }
                )
        self._contact_keys = keys


def _mean(total: float, count: int, digits: int) -> float | None:
    return round(total / count, digits) if count else None


def _summary(
    acc: _Accumulator, events: list[dict[str, Any]], source: Path, notes: list[str]
) -> dict[str, Any]:
    """The content of ``metrics.json`` (keys as the run's where the figure is the same)."""
    import numpy as np

    team = acc.team
    length_m = team.path.length_m
    last_reason: dict[str, tuple[str, str]] = {}
    for event in events:
        robot = event.get("robot")
        if isinstance(robot, str):
            last_reason[robot] = (str(event.get("health", "")), str(event.get("reason", "")))
    with_radii = team.radius_m is not None
    robots = []
    for index, robot in enumerate(team.robots):
        counted = int(acc.counted[index])
        health = _HEALTH_NAMES[int(np.clip(acc.health[index], 0, 2))]
        logged_health, reason = last_reason.get(robot["name"], ("", ""))
        robots.append(
            {
                "name": robot["name"],
                "group": robot.get("group", ""),
                "type": robot.get("type", ""),
                "distance_m": round(float(acc.distance_m[index]), 3),
                "progress_m": round(float(acc.progress_m[index]), 3),
                "laps": round(float(acc.progress_m[index] / length_m), 4),
                "speed_mean_m_s": _mean(float(acc.speed_sum[index]), counted, 4),
                "speed_error_mean_m_s": _mean(float(acc.speed_error_sum[index]), counted, 4),
                "path_outside_fraction": _mean(float(acc.outside[index]), counted, 4),
                "collisions": int(acc.collisions_per_robot[index]) if with_radii else None,
                "health": health,
                "health_reason": reason if logged_health == health else "",
            }
        )
    total = int(acc.counted.sum())
    telemetry_hz = round((acc.samples - 1) / acc.period_sum_s, 3) if acc.period_sum_s > 0 else None
    if (
        team.navigation_hz is not None
        and telemetry_hz is not None
        and abs(team.navigation_hz - telemetry_hz) > 0.01 * team.navigation_hz
    ):
        notes.append(
            f"sampled at {telemetry_hz:g} Hz where the team navigates at "
            f"{team.navigation_hz:g} Hz: averages are over other instants than a run's"
        )
    armed_s = None
    if acc.armed is not None:
        armed_s = round(
            sum(min(end, acc.last_time_s) - start for start, end in acc.armed if start <= end),
            3,
        )
    operator = [e for e in events if isinstance(e.get("kind"), str)]
    summary: dict[str, Any] = {
        "replay": {
            "source": str(source),
            "kind": "run" if acc.armed is None else "service session",
            "samples": acc.samples,
            "samples_counted": acc.samples_counted,
            "telemetry_hz": telemetry_hz,
            "armed_s": armed_s,
            "contacts_from": (
                "positions and footprint radii at each sample"
                if with_radii
                else "the plant's contact counts at each sample (no radii in this file)"
            ),
            "notes": notes,
        },
        "team": team.name,
        "backend": team.backend,
        "duration_s": (round(acc.last_time_s - acc.first_time_s, 6) if acc.samples else 0.0),
        "course": {"name": team.course_name, "length_m": round(length_m, 3)},
        "n_robots": acc.n,
        "collisions": acc.collisions,
        "path_outside_fraction": _mean(float(acc.outside.sum()), total, 5),
        "speed_error_mean_m_s": _mean(float(acc.speed_error_sum.sum()), total, 5),
        "nominal_speed_m_s": team.nominal_speed_m_s,
        "nominal_speed_error_mean_m_s": (
            _mean(float(acc.nominal_error_sum.sum()), total, 5)
            if team.nominal_speed_m_s is not None
            else None
        ),
        "speed_mean_m_s": _mean(float(acc.speed_sum.sum()), total, 5),
        "distance_mean_m": round(float(acc.distance_m.mean()), 3) if acc.n else 0.0,
        "robots_faulted": int(np.count_nonzero(acc.health == 2)),
        "robots": robots,
        "contact_events": acc.contact_events,
        "operator_events": operator,
        "health_events": [e for e in events if isinstance(e.get("robot"), str)],
    }
    return summary


@dataclass(frozen=True)
class Replay:
    """What a replay computed.

    Attributes:
        summary: The content of ``metrics.json``.
        accumulator: The figures and the bounded series and tracks the plot draws.
        events: Every message on ``/herdsman/events``, in log-time order.
    """

    summary: dict[str, Any]
    accumulator: _Accumulator
    events: list[dict[str, Any]]


def _replay_file(path: Path, source: Path, notes: list[str]) -> Replay:
    """Read ``path`` (``source`` names it in messages) and compute its figures.

    Raises:
        _UnreadableError: the standard reader failed.
        ReplayInputError: not herdsman telemetry, or malformed.
    """
    description: dict[str, Any] | None = None
    events: list[dict[str, Any]] = []
    # First the description and the events (the armed intervals are needed before the
    # samples are counted), then the samples in one streaming pass.
    for topic, _, data in _json_messages(path, [TEAM_TOPIC, EVENTS_TOPIC]):
        value = _decode(topic, data, source)
        if topic == TEAM_TOPIC:
            if description is not None and value.get("course") != description.get("course"):
                changed = value.get("course", {}).get("name", "?")
                notes.append(
                    f"the course changed to {changed!r} during the session; progress and "
                    "edges are measured on the first course"
                )
            description = description or value
        else:
            events.append(value)
    if description is None:
        raise ReplayInputError(
            f"{source} is not a herdsman telemetry file: it has no {TEAM_TOPIC} channel"
        )
    team = _team(description, source)
    accumulator = _Accumulator(team, _armed_intervals(events))
    where = f"{source}: {ROBOTS_TOPIC}"
    for topic, _, data in _json_messages(path, [ROBOTS_TOPIC, CYCLE_TOPIC]):
        value = _decode(topic, data, source)
        if topic == ROBOTS_TOPIC:
            accumulator.add_sample(value, where)
        else:
            accumulator.add_cycle(value)
    if accumulator.samples == 0:
        notes.append("the file holds no samples on /herdsman/robots")
    if team.radius_m is None and len(team.robots) > 1:
        notes.append(
            "the team description has no robot radii (a file from before radius_m was "
            "logged): contact events are the rises of the plant's per-sample counts and "
            "per-robot contacts are unknown"
        )
    if team.nominal_speed_m_s is None:
        notes.append("the team description has no nominal speed: no nominal speed error")
    return Replay(_summary(accumulator, events, source, notes), accumulator, events)


def replay_telemetry(path: Path) -> Replay:
    """The metrics of a telemetry file, and the data its plot is drawn from.

    A file the standard reader refuses (cut off by a crash) is read up to its last complete
    record through :func:`herdsman.service.mcap_recovery.recover`, into a temporary file;
    ``summary["replay"]["notes"]`` says so.

    Returns:
        The metrics (``summary``, the content of ``metrics.json``) and what
        :func:`plot_replay` draws.

    Raises:
        ReplayInputError: see the module docstring.
    """
    _check_file(path)
    notes: list[str] = []
    try:
        replayed = _replay_file(path, path, notes)
        replayed.summary["replay"]["recovered"] = False
    except _UnreadableError as err:
        from herdsman.service.mcap_recovery import RecoveryError, recover

        with tempfile.TemporaryDirectory(prefix="herdsman-replay-") as folder:
            copy = Path(folder) / "recovered.mcap"
            try:
                kept = recover(path, copy)
            except (RecoveryError, OSError) as recovery_err:
                raise ReplayInputError(f"{path}: unreadable: {recovery_err}") from None
            if not kept.messages:
                raise ReplayInputError(
                    f"{path} is cut off before its first complete message ({err}); "
                    "nothing to replay"
                ) from None
            notes.append(
                f"the file is cut off ({kept.stopped or err}); replayed its "
                f"{kept.messages} complete messages. `herdsman recover {path}` repairs it"
            )
            try:
                replayed = _replay_file(copy, path, notes)
            except _UnreadableError as again:  # the rewritten file is complete
                raise ReplayInputError(f"{path}: unreadable even when recovered: {again}") from None
        replayed.summary["replay"]["recovered"] = True
    return replayed


# --- the figure ------------------------------------------------------------------------------

_EVENT_COLOURS: Final = {
    "arm": "tab:green",
    "stop": "tab:cyan",
    "emergency_stop": "red",
    "rearm": "tab:olive",
    "parameters": "tab:purple",
    "gate": "tab:orange",
    "warning": "tab:brown",
    "failure": "black",
}


def plot_replay(path_png: Path, replayed: Replay) -> None:
    """Draw the replay's figure and save it as a PNG.

    Left: the course (edges shaded, centre dashed) with each kept robot's track (coloured
    by group, or by robot in a team of one group of at most ten), start as a dot, end as a
    triangle, a faulted robot's end as a red cross, contact events as red rings. Right,
    over time: mean speed against the mean desired and the nominal speed; the share of
    robots outside the edges and the cumulative contact events; the robots OK, stale and
    faulted. Operator events are vertical lines on every time axis (named in the legend).
    """
    import matplotlib

    matplotlib.use("Agg")  # no screen on these machines; select before pyplot is imported
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    from herdsman.service.plot import _draw_course  # the run figure's course, the same way

    summary = replayed.summary
    acc = replayed.accumulator
    team = acc.team
    figure = plt.figure(figsize=(16, 9), dpi=100)
    grid = figure.add_gridspec(3, 2, width_ratios=(1.5, 1.0), hspace=0.45, wspace=0.2)
    ax_map = figure.add_subplot(grid[:, 0])
    _draw_course(ax_map, team.path)
    _draw_tracks(ax_map, acc, plt)
    kind = summary["replay"]["kind"]
    outside = summary["path_outside_fraction"]
    outside_text = "no armed samples" if outside is None else f"{outside * 100:.1f}% outside edges"
    ax_map.set_title(
        f"replay of {team.name} ({kind}): {acc.n} robots on '{team.course_name}', "
        f"{summary['duration_s']:g} s\ncontact events: {summary['collisions']}, {outside_text}"
        + (", recovered from a cut-off file" if summary["replay"]["recovered"] else ""),
        fontsize=11,
        loc="left",
    )

    rows = np.asarray(acc.series.rows, dtype=np.float64).reshape(-1, 9)
    time_s = rows[:, 0]
    ax_speed = figure.add_subplot(grid[0, 1])
    ax_speed.plot(time_s, rows[:, 1], label="mean speed")
    ax_speed.plot(time_s, rows[:, 2], linestyle="--", label="mean desired")
    if team.nominal_speed_m_s is not None:
        ax_speed.axhline(team.nominal_speed_m_s, color="0.4", linewidth=0.8, label="nominal")
    ax_speed.set_ylabel("speed (m/s)")

    ax_path = figure.add_subplot(grid[1, 1], sharex=ax_speed)
    ax_path.plot(time_s, rows[:, 3] * 100.0, color="tab:red")
    ax_path.set_ylabel("outside edges (%)", color="tab:red")
    ax_path.set_ylim(bottom=0.0, top=max(5.0, float(np.nanmax(rows[:, 3], initial=0.0)) * 110))
    ax_contacts = ax_path.twinx()
    ax_contacts.step(time_s, rows[:, 5], where="post", color="tab:purple")
    ax_contacts.set_ylabel("contact events", color="tab:purple")
    ax_contacts.set_ylim(bottom=0.0, top=max(1.0, float(rows[-1, 5]) * 1.1 if len(rows) else 1))
    ax_contacts.yaxis.set_major_locator(MaxNLocator(integer=True))

    ax_health = figure.add_subplot(grid[2, 1], sharex=ax_speed)
    ax_health.stackplot(
        time_s,
        rows[:, 6],
        rows[:, 7],
        rows[:, 8],
        colors=("tab:green", "gold", "tab:red"),
        labels=("OK", "stale", "fault"),
        step="post",
    )
    ax_health.set_ylim(0, max(acc.n, 1))
    ax_health.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_health.set_ylabel("robots")
    ax_health.set_xlabel("plant time (s)")
    # Above the axes: inside, it would hide the band it names.
    ax_health.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)

    shown: set[str] = set()
    for event in summary["operator_events"]:
        kind_name = str(event.get("kind"))
        colour = _EVENT_COLOURS.get(kind_name)
        event_time = event.get("time_s")
        if colour is None or not isinstance(event_time, int | float):
            continue
        for ax in (ax_speed, ax_path, ax_health):
            ax.axvline(float(event_time), color=colour, linestyle=":", linewidth=1.4, zorder=0)
        if kind_name not in shown:
            shown.add(kind_name)
            ax_speed.plot(
                [],
                [],
                color=colour,
                linestyle=":",
                linewidth=1.4,
                label=kind_name.replace("_", " "),
            )
    if acc.armed is not None:
        label: str | None = "armed"
        for start, end in acc.armed:
            ax_speed.axvspan(
                start, min(end, acc.last_time_s), color="tab:green", alpha=0.1, label=label
            )
            label = None
    # Above the axes, as the health legend: inside they would hide the curves.
    ax_speed.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, frameon=False)
    if len(time_s) == 0:
        ax_speed.annotate("no samples", xy=(0.4, 0.5), xycoords="axes fraction")
    figure.savefig(path_png, bbox_inches="tight")
    plt.close(figure)


def _draw_tracks(ax: Any, acc: _Accumulator, plt: Any) -> None:
    import numpy as np

    from herdsman.controller.hal.types import Health
    from herdsman.service.plot import draw_contact_points, draw_track

    team = acc.team
    kept = acc.track_robots
    rows = np.asarray(acc.tracks.rows, dtype=np.float64).reshape(-1, len(kept), 2)
    groups = sorted({str(r.get("group", "")) for r in team.robots})
    by_robot = len(groups) == 1 and len(kept) <= 10
    colours = plt.get_cmap("tab10")
    labelled: set[str] = set()
    for column, index in enumerate(kept):
        robot = team.robots[index]
        group = str(robot.get("group", ""))
        if by_robot:
            colour, label = colours(column % 10), robot["name"]
        else:
            colour = colours(groups.index(group) % 10)
            label = None if group in labelled else f"{group} ({robot.get('type', '')})"
            labelled.add(group)
        track = rows[:, column]
        track = track[np.isfinite(track).all(axis=1)]
        if not len(track):
            continue
        draw_track(
            ax,
            track,
            colour=colour,
            label=label,
            faulted=acc.health[index] == Health.FAULT,
            linewidth=1.0,
        )
    draw_contact_points(ax, np.asarray(acc.contact_points, dtype=np.float64).reshape(-1, 2))
    ax.legend(fontsize=8, loc="upper right")
    _zoom(ax, rows.reshape(-1, 2), team.path)


def _zoom(ax: Any, xy: FloatArray, path: CatmullRomPath) -> None:
    """Frame the tracks, not the course, when they cover a small part of it."""
    import numpy as np

    left, right = path.edges_xy(400)
    extent_m = float(np.ptp(np.concatenate([left, right]), axis=0).max())
    xy = xy[np.isfinite(xy).all(axis=1)]
    if not len(xy):
        return
    low, high = xy.min(axis=0), xy.max(axis=0)
    span = float(np.max(high - low))
    if span >= 0.1 * extent_m:
        return
    centre = (low + high) / 2.0
    half = span / 2.0 + max(0.2 * span, 10.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.annotate(
        f"zoomed to the tracks (the course spans {extent_m:.0f} m)",
        xy=(0.01, 0.01),
        xycoords="axes fraction",
        fontsize=7,
        color="0.3",
    )


# --- the command -------------------------------------------------------------------------------


def replay(path: Path, out: Path | None = None) -> ReplayOutputs:
    """Replay a telemetry file and write ``metrics.json`` and ``run.png``.

    Args:
        path: A run's or a service session's ``telemetry.mcap``.
        out: Folder for the outputs (created; files of the same names are replaced);
            default: ``replay`` beside ``path``.

    Returns:
        Where the outputs are and the metrics.

    Raises:
        ReplayInputError: the file cannot be replayed (see the module docstring), or ``out``
            is a file or cannot be written.
    """
    replayed = replay_telemetry(path)
    summary = replayed.summary
    folder = out if out is not None else path.parent / DEFAULT_FOLDER
    try:
        folder.mkdir(parents=True, exist_ok=True)
        metrics = folder / METRICS_FILE
        metrics.write_text(json.dumps(summary, indent=2) + "\n")
        plot = folder / PLOT_FILE
        plot_replay(plot, replayed)
    except (FileExistsError, NotADirectoryError):
        raise ReplayInputError(f"--out {folder} is a file, not a folder") from None
    except OSError as err:
        raise ReplayInputError(f"--out {folder}: cannot write: {err.strerror}") from None
    return ReplayOutputs(folder, metrics, plot, summary)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``replay`` command's arguments to its subparser."""
    parser.add_argument("file", type=Path, help="a run's or a service session's telemetry.mcap")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"folder for {METRICS_FILE} and {PLOT_FILE} (default: {DEFAULT_FOLDER}/ beside FILE)",
    )


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{value * 100:.1f}%"


def _speed(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} m/s"


def run(args: argparse.Namespace) -> int:
    """Run ``herdsman replay``: print a summary; 0 on success, 2 on bad input."""
    try:
        outputs = replay(args.file, args.out)
    except ReplayInputError as err:
        sys.stderr.write(f"herdsman: error: {err}\n")
        return EXIT_BAD_INPUT
    s = outputs.summary
    info = s["replay"]
    lines = [
        f"replayed {info['kind']} of team {s['team']!r}: {s['n_robots']} robots, "
        f"{s['duration_s']:g} s, {info['samples']} samples",
        f"  contact events {s['collisions']}, outside edges {_percent(s['path_outside_fraction'])}"
        f", speed error {_speed(s['speed_error_mean_m_s'])}, mean speed "
        f"{_speed(s['speed_mean_m_s'])}, faulted robots {s['robots_faulted']}",
    ]
    lines += [f"  note: {note}" for note in info["notes"]]
    lines += [f"  metrics   {outputs.metrics}", f"  plot      {outputs.plot}"]
    sys.stdout.write("".join(line + "\n" for line in lines))
    return EXIT_OK
