"""Read team and course files, resolve what they refer to, and find the shipped files.

A team file names its course either inline (``[course]`` with ``points_m``) or by
``[course] file = "…"``: a value that looks like a path (it has a slash, a backslash or a
``.toml`` suffix) is a file relative to the team file's folder; a bare word is the name of a
shipped course (``file = "oval"`` → ``config/courses/oval.toml``). Robot types come from the
shipped table ``config/data/robot_types.toml`` plus the team's own ``[types.NAME]`` tables;
a team type replaces a shipped type of the same name entirely.

Every failure raises :class:`~herdsman.config.errors.ConfigError`: a missing or unreadable file,
text
that is not UTF-8 or not TOML, and every schema problem, each naming the file.
"""

from __future__ import annotations

import functools
import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Final

from pydantic import TypeAdapter, ValidationError

from herdsman.config._messages import Loc, describe, quote_name, suggestion, toml_key, translate
from herdsman.config.errors import ConfigError, Problem
from herdsman.config.schema import CourseConfig, Name, RobotTypeConfig, TeamConfig, validate_team

__all__ = [
    "COURSES_DIR",
    "DATA_DIR",
    "TEAMS_DIR",
    "default_team_path",
    "load_course",
    "load_team",
    "read_toml",
    "shipped_courses",
    "shipped_robot_types",
    "shipped_teams",
    "team_from_dict",
]

# The package is installed as a folder (never zipped), so its resources are real paths:
# the EDS reader and error messages need file names a user can open.
_PACKAGE_DIR: Final = Path(str(resources.files("herdsman.config")))
TEAMS_DIR: Final = _PACKAGE_DIR / "teams"
"""Folder of the shipped example teams."""
COURSES_DIR: Final = _PACKAGE_DIR / "courses"
"""Folder of the shipped courses."""
DATA_DIR: Final = _PACKAGE_DIR / "data"
"""Folder of the shipped parameter tables."""
ROBOT_TYPES_PATH: Final = DATA_DIR / "robot_types.toml"
"""The shipped robot types."""

_TOML_POSITION: Final = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_TOML_AT_END: Final = re.compile(r"\s*\(at end of document\)\s*$")
_NO_FILE: Final = Path("<team>")


def _shipped(folder: Path) -> dict[str, Path]:
    return {path.stem: path for path in sorted(folder.glob("*.toml"))}


def shipped_teams() -> dict[str, Path]:
    """The example teams shipped with herdsman, by name (file stem), sorted by name."""
    return _shipped(TEAMS_DIR)


def shipped_courses() -> dict[str, Path]:
    """The courses shipped with herdsman, by name (file stem), sorted by name."""
    return _shipped(COURSES_DIR)


def default_team_path() -> Path:
    """The shipped team a newcomer runs first (``config/teams/default.toml``)."""
    return TEAMS_DIR / "default.toml"


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file into plain data.

    Args:
        path: The file.

    Returns:
        Its top-level table.

    Raises:
        ConfigError: the file is missing or unreadable, is not UTF-8 text, or is not TOML
            (the error gives the line and column).
    """
    try:
        raw = path.read_bytes()
    except FileNotFoundError as err:
        raise ConfigError(path, "no such file") from err
    except IsADirectoryError as err:
        raise ConfigError(path, "is a folder, not a file") from err
    except PermissionError as err:
        raise ConfigError(path, "permission denied") from err
    except OSError as err:
        raise ConfigError(path, f"cannot be read: {err.strerror or err}") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            path,
            f"is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start}); "
            "save it as UTF-8",
        ) from err
    # Editors on Windows may start UTF-8 files with a byte-order mark, which TOML forbids.
    text = text.removeprefix("\ufeff")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        where, message = _toml_error_position(err, text)
        raise ConfigError(path, f"invalid TOML: {message}", where=where) from err
    except RecursionError as err:
        raise ConfigError(path, "invalid TOML: arrays or tables nested too deeply") from err


def _toml_error_position(err: tomllib.TOMLDecodeError, document: str) -> tuple[str, str]:
    """Place (``"line 3, column 7"``) and message of a TOML syntax error in ``document``."""
    text = str(err)
    line: int | None = None
    column: int | None = None
    match = _TOML_POSITION.search(text)
    if match is not None:
        line, column = int(match.group(1)), int(match.group(2))
        text = text[: match.start()]
    elif _TOML_AT_END.search(text):
        text = _TOML_AT_END.sub("", text) + " at the end of the file"
        last_line = document.split("\n")
        line, column = len(last_line), len(last_line[-1]) + 1
    else:
        # Python 3.14 and later also give the position as attributes.
        line, column = getattr(err, "lineno", None), getattr(err, "colno", None)
    where = f"line {line}, column {column}" if line is not None and column is not None else ""
    return where, _lower_first(text)


def _lower_first(text: str) -> str:
    return text[:1].lower() + text[1:] if text[1:2].islower() or len(text) < 2 else text


def _looks_like_path(reference: str) -> bool:
    return "/" in reference or "\\" in reference or reference.lower().endswith(".toml")


class _CourseNotFoundError(Exception):
    """A course reference names neither an existing file nor a shipped course."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(message)
        self.path = path
        self.message = message


def _find_course(reference: str | Path, base_dir: Path) -> Path:
    """The file a course reference means; raises :class:`_CourseNotFoundError`."""
    shipped = shipped_courses()
    listed = ", ".join(shipped) or "none"
    if isinstance(reference, Path) or _looks_like_path(reference):
        path = Path(reference).expanduser()
        if not path.is_absolute():
            path = base_dir / path
        if not path.exists():
            raise _CourseNotFoundError(path, f"no such file {quote_name(str(path))}")
        return path
    if reference in shipped:
        return shipped[reference]
    raise _CourseNotFoundError(
        Path(reference),
        f"no shipped course {quote_name(reference)};{suggestion(reference, shipped)} "
        f"shipped courses: {listed}; to use your own file give its path, "
        f"e.g. {quote_name(reference + '.toml')}",
    )


def _read_course_file(path: Path) -> CourseConfig:
    raw = read_toml(path)
    # A course file without a name is called after the file.
    raw.setdefault("name", path.stem)
    try:
        return CourseConfig.model_validate(raw)
    except ValidationError as err:
        problems = translate(err, path=path, root=CourseConfig, data=raw, place=_at_top_level)
        raise ConfigError(problems=problems) from err


def _at_top_level(loc: Loc, data: object) -> tuple[str, Loc]:
    return "", loc


def load_course(path_or_name: str | Path) -> CourseConfig:
    """Load a course file, or a shipped course by name.

    Args:
        path_or_name: A path (a :class:`~pathlib.Path`, or a string with a ``/`` or a
            ``.toml`` suffix; relative to the working directory), or the name of a shipped
            course such as ``"oval"`` (see :func:`shipped_courses`).

    Returns:
        The course. A course file without ``name`` is named after the file.

    Raises:
        ConfigError: no such file or shipped course, or the file breaks the schema.
    """
    try:
        path = _find_course(path_or_name, Path.cwd())
    except _CourseNotFoundError as err:
        raise ConfigError(err.path, err.message) from None
    return _read_course_file(path)


@functools.cache
def _shipped_types() -> Mapping[str, RobotTypeConfig]:
    raw = read_toml(ROBOT_TYPES_PATH)
    try:
        return TypeAdapter(dict[Name, RobotTypeConfig]).validate_python(raw)
    except ValidationError as err:
        problems = translate(
            err,
            path=ROBOT_TYPES_PATH,
            root=TeamConfig,
            data={"types": raw},
            place=_shipped_type_place,
        )
        raise ConfigError(problems=problems) from err


def _shipped_type_place(loc: Loc, data: object) -> tuple[str, Loc]:
    if not loc:
        return "", loc
    return f"type {quote_name(str(loc[0]))}", loc[1:]


def shipped_robot_types() -> dict[str, RobotTypeConfig]:
    """The robot types shipped with herdsman (``config/data/robot_types.toml``), by name.

    Raises:
        ConfigError: the shipped table is broken (a packaging bug).
    """
    return dict(_shipped_types())


def load_team(path: str | Path) -> TeamConfig:
    """Load and check a team file.

    Reads the TOML, resolves the course, merges the shipped robot types with the team's
    own, validates everything and checks the rules across fields (see
    :class:`~herdsman.config.schema.TeamConfig`).

    Args:
        path: The team file.

    Returns:
        The team, with :attr:`~herdsman.config.schema.TeamConfig.source_path` set to ``path``.

    Raises:
        ConfigError: with every problem found, each naming the file, the place (group,
            robot, type, course, …) and the key.

    Example:
        >>> team = load_team(default_team_path())
        >>> team.robot_count
        16
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(path, _no_such_team(path))
    raw = read_toml(path)
    return _build_team(raw, path=path, base_dir=path.parent, source_path=path)


def _no_such_team(path: Path) -> str:
    shipped = shipped_teams()
    if path.stem in shipped and path.parent == Path():
        return f"no such file; the shipped team '{path.stem}' is {shipped[path.stem]}"
    return "no such file"


def team_from_dict(data: Mapping[str, Any], *, source_path: Path | None = None) -> TeamConfig:
    """Check a team given as plain data (tables as dicts), exactly as :func:`load_team` does.

    Args:
        data: The team, as :func:`tomllib.loads` would return it.
        source_path: The file it stands for: named in errors, and the folder a course
            ``file`` is relative to (the working directory when ``None``).

    Returns:
        The team.

    Raises:
        ConfigError: with every problem found.
    """
    base_dir = source_path.parent if source_path is not None else Path.cwd()
    path = source_path if source_path is not None else _NO_FILE
    return _build_team(dict(data), path=path, base_dir=base_dir, source_path=source_path)


def _build_team(
    raw: dict[str, Any], *, path: Path, base_dir: Path, source_path: Path | None
) -> TeamConfig:
    data = dict(raw)
    problems: list[Problem] = []
    course_reported = False
    course = data.get("course")
    if isinstance(course, Mapping) and "file" in course:
        resolved, course_problems = _course_from_file(course, path=path, base_dir=base_dir)
        if resolved is None:
            problems.extend(course_problems)
            course_reported = True
            del data["course"]
        else:
            data["course"] = resolved
    team_types = data.get("types", {})
    if isinstance(team_types, Mapping):
        data["types"] = {**_shipped_types(), **team_types}
    team = validate_team(
        data,
        path=path,
        source_path=source_path,
        earlier=problems,
        course_reported=course_reported,
    )
    if team.gains_file is not None:
        from herdsman.config.gains_file import apply_gains_file

        gains_path = base_dir / team.gains_file
        if not gains_path.exists():
            raise ConfigError(path, f"no such gains file: {gains_path}", key="gains_file")
        team = apply_gains_file(team, gains_path)
    return team


def _course_from_file(
    course: Mapping[str, Any], *, path: Path, base_dir: Path
) -> tuple[CourseConfig | None, list[Problem]]:
    """Resolve ``[course] file = "…"``: the course, or the problems that stop it."""
    reference = course["file"]
    inline = [key for key in course if key != "file"]
    if inline:
        return None, [
            Problem(
                path=path,
                where="course",
                key="file",
                message=(
                    'use either file = "…" alone or an inline course, not both; '
                    f"remove {', '.join(toml_key(key) for key in inline)} or remove file"
                ),
            )
        ]
    shipped = ", ".join(shipped_courses()) or "none"
    if not isinstance(reference, str) or not reference:
        return None, [
            Problem(
                path=path,
                where="course",
                key="file",
                message=(
                    "must be a path relative to this file or the name of a shipped course "
                    f"({shipped}); got {describe(reference)}"
                ),
            )
        ]
    try:
        course_path = _find_course(reference, base_dir)
    except _CourseNotFoundError as err:
        message = err.message
        if _looks_like_path(reference):
            message += (
                f" (a relative path starts at this file's folder; shipped courses: {shipped})"
            )
        return None, [Problem(path=path, where="course", key="file", message=message)]
    try:
        return _read_course_file(course_path), []
    except ConfigError as err:
        return None, list(err.problems)
