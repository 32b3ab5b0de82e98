"""Turn pydantic's validation errors into short located sentences for people.

Pydantic locates an error by a tuple such as ``("groups", 1, "count")`` and describes it in
its own words. A user wrote a TOML file, so this module says instead *where* (the group's
name, found in the data that was validated), *which key* (dotted, as written in TOML) and
*what is allowed* versus *what was given*, in TOML's vocabulary (table, array, string).

Validators in :mod:`herdsman.config.schema` that check rules across fields raise :func:`rule_error`,
which carries any number of located problems in one pydantic error; :func:`translate`
unpacks them again.
"""

from __future__ import annotations

import datetime as dt
import difflib
import math
import re
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails, PydanticCustomError

from herdsman.config.errors import Problem

Loc = tuple[str | int, ...]
"""A location inside validated data, as pydantic writes it."""

Placer = Callable[[Loc, object], tuple[str, Loc]]
"""Split a location into a place name (``"group 'scouts'"``) and the rest of the location."""

MessageHook = Callable[[ErrorDetails], str | None]
"""Return a special message for one pydantic error, or ``None`` for the usual one."""

RULE_ERROR_TYPE = "config_rule"
"""Pydantic error type of :func:`rule_error`."""

_MAX_SHOWN_CHARS = 60
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def rule_error(problems: Iterable[tuple[Loc, str]]) -> PydanticCustomError:
    """One pydantic error that carries several located problems.

    Args:
        problems: ``(location, message)`` pairs; each location is relative to the model
            whose validator raises the error, e.g. ``(("groups", 2, "type"), "unknown …")``.

    Returns:
        An error to raise from a validator. Its text (what pydantic shows when the model
        is used directly) lists every problem; :func:`translate` splits them apart again.
    """
    listed = tuple((tuple(loc), message) for loc, message in problems)
    summary = "; ".join(
        f"{render_key(loc)}: {message}" if loc else message for loc, message in listed
    )
    # The message goes in through the context so that braces in user data are not parsed
    # as a format template.
    return PydanticCustomError(
        RULE_ERROR_TYPE, "{summary}", {"summary": summary, "problems": listed}
    )


def custom_error(message: str) -> PydanticCustomError:
    """A pydantic error whose text is exactly ``message`` (for field validators)."""
    return rule_error([((), message)])


def quote_name(text: str) -> str:
    """``'text'`` for a message, escaped (as Python would) if it holds unprintable characters.

    Names and keys come from the user's file and may hold anything, even line breaks; a
    message stays one line whatever they hold.
    """
    if text.isprintable() and "'" not in text:
        return f"'{text}'"
    return repr(text)


def toml_key(key: str) -> str:
    """``key`` as TOML writes it: bare if it can be, else a quoted string (``"a b"``)."""
    if _BARE_KEY.fullmatch(key):
        return key
    escaped = []
    for char in key:
        if char in ('"', "\\"):
            escaped.append("\\" + char)
        elif char.isprintable():
            escaped.append(char)
        elif ord(char) <= 0xFFFF:
            escaped.append(f"\\u{ord(char):04x}")
        else:
            escaped.append(f"\\U{ord(char):08x}")
    return '"' + "".join(escaped) + '"'


def render_key(loc: Loc) -> str:
    """Dotted key as written in TOML: ``("limits", "max_speed_m_s")`` → ``limits.max_speed_m_s``.

    List indices render as ``[i]``; pydantic's marker for dictionary keys is dropped; a key
    that TOML would quote is quoted.
    """
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        elif part == "[key]":
            continue
        else:
            key = toml_key(part)
            text += f".{key}" if text else key
    return text


def kind_of(value: object) -> str:
    """TOML's name for the kind of ``value``: string, integer, float, boolean, table, …."""
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "table"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, dt.datetime):
        return "date-time"
    if isinstance(value, dt.date):
        return "date"
    if isinstance(value, dt.time):
        return "time"
    if value is None:
        return "nothing"
    return type(value).__name__


def show(value: object, *, depth: int = 0) -> str:
    """``value`` written briefly, TOML-like: ``'fast'``, ``true``, ``[1, 2, …]``, ``{a = 1}``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        if len(value) > _MAX_SHOWN_CHARS:
            value = value[: _MAX_SHOWN_CHARS - 1] + "…"
        return repr(value)
    if isinstance(value, int | float):
        text = repr(value)
        return text if len(text) <= _MAX_SHOWN_CHARS else text[: _MAX_SHOWN_CHARS - 1] + "…"
    if isinstance(value, dt.date | dt.time):
        return value.isoformat()
    if isinstance(value, Mapping):
        if depth > 1:
            return "{…}"
        items = [
            f"{toml_key(str(key))} = {show(item, depth=depth + 1)}"
            for key, item in list(value.items())[:3]
        ]
        if len(value) > 3:
            items.append("…")
        return "{" + ", ".join(items) + "}"
    if isinstance(value, list | tuple):
        if depth > 1:
            return "[…]"
        shown = [show(item, depth=depth + 1) for item in list(value)[:4]]
        if len(value) > 4:
            shown.append("…")
        return "[" + ", ".join(shown) + "]"
    if value is None:
        return "nothing"
    text = repr(value)
    return text if len(text) <= _MAX_SHOWN_CHARS else text[: _MAX_SHOWN_CHARS - 1] + "…"


def describe(value: object) -> str:
    """``value`` and its kind: ``'fast' (string)``."""
    if isinstance(value, Mapping):
        return f"a table {show(value)}"
    return f"{show(value)} ({kind_of(value)})"


def closest(word: str, choices: Iterable[str]) -> str | None:
    """The choice most like ``word`` (difflib), or ``None`` when none is close."""
    matches = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return matches[0] if matches else None


def suggestion(word: str, choices: Iterable[str]) -> str:
    """``" did you mean 'x'?"`` for the closest choice, or ``""``."""
    match = closest(word, choices)
    return f" did you mean '{match}'?" if match is not None else ""


def unknown_key_message(unknown: str, allowed: Sequence[str]) -> str:
    """``unknown key 'speeed'; did you mean 'speed'? allowed keys: …``."""
    text = f"unknown key {quote_name(unknown)}"
    match = closest(unknown, allowed)
    if match is not None:
        text += f"; did you mean '{match}'?"
    if allowed:
        text += f"{' ' if match is not None else '; '}allowed keys: {', '.join(allowed)}"
    return text


def table_header(loc: Loc) -> str:
    """The TOML header of the table at ``loc``: ``[rates]``, ``[[groups]]``, ``[groups.limits]``."""
    names = [toml_key(part) for part in loc if isinstance(part, str) and part != "[key]"]
    if not names:
        return "top level"
    dotted = ".".join(names)
    return f"[[{dotted}]]" if isinstance(loc[-1], int) else f"[{dotted}]"


def misplaced_top_level_key(unknown: str, header: str) -> str:
    """Explain a top-level key written below a table header (``header``, e.g. ``[rates]``)."""
    return (
        f"unknown key '{unknown}' in {header}; '{unknown}' is a top-level key, but "
        "every key after a table header belongs to that table: move it above the "
        "first [table] header of the file"
    )


def _misplaced_key_hint(root: type[BaseModel], table_loc: Loc, unknown: str) -> str | None:
    """Explain an unknown key that belongs to an enclosing table.

    TOML puts every key after a ``[header]`` into that table, so a top-level key written
    below ``[[groups]]`` lands in the group: say so instead of listing the group's keys.
    """
    if not table_loc:
        return None
    header = table_header(table_loc)
    for depth in range(len(table_loc) - 1, -1, -1):
        parent_loc = table_loc[:depth]
        parent = _model_at(root, parent_loc)
        if parent is None or unknown not in parent.model_fields:
            continue
        if depth == 0:
            return misplaced_top_level_key(unknown, header)
        return (
            f"unknown key '{unknown}' in {header}; '{unknown}' is a key of "
            f"{table_header(parent_loc)}, but every key after the {header} header belongs "
            f"to that table: move it above {header}"
        )
    return None


def _bound(value: object) -> str:
    """A bound as written in the schema: ``0`` rather than ``0.0``."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return repr(value)


def translate(
    error: ValidationError,
    *,
    path: Path,
    root: type[BaseModel],
    data: object,
    place: Placer,
    hook: MessageHook | None = None,
    ignore: Callable[[ErrorDetails], bool] | None = None,
) -> list[Problem]:
    """Every error in ``error`` as a located, human :class:`Problem`.

    Args:
        error: What pydantic raised.
        path: The file the data came from.
        root: The model that was validated (to find allowed keys and descriptions).
        data: The data that was validated (to find names of groups, robots, …).
        place: Splits a location into a place and a key.
        hook: Special messages for some errors (checked before the usual ones).
        ignore: Errors to leave out (already reported in another way).

    Returns:
        One problem per pydantic error, rule errors unpacked into one problem each.
    """
    problems: list[Problem] = []
    for details in error.errors(include_url=False):
        if ignore is not None and ignore(details):
            continue
        loc: Loc = tuple(details["loc"])
        context = details.get("ctx") or {}
        if details["type"] == RULE_ERROR_TYPE and "problems" in context:
            for sub_loc, message in context["problems"]:
                problems.append(_problem(path, loc + tuple(sub_loc), message, data, place))
            continue
        message = hook(details) if hook is not None else None
        if message is None:
            message = _message(details, root)
        problems.append(_problem(path, loc, message, data, place))
    return problems


def located_messages(error: ValidationError, root: type[BaseModel]) -> list[tuple[Loc, str]]:
    """Every error in ``error`` as (location, message), locations relative to ``root``.

    For a model validated inside another's validator (a backend's options inside a group):
    the caller puts the pairs into a :func:`rule_error` under its own key.
    """
    located: list[tuple[Loc, str]] = []
    for details in error.errors(include_url=False):
        loc: Loc = tuple(details["loc"])
        context = details.get("ctx") or {}
        if details["type"] == RULE_ERROR_TYPE and "problems" in context:
            located.extend((loc + tuple(sub), message) for sub, message in context["problems"])
        else:
            located.append((loc, _message(details, root)))
    return located


def _problem(path: Path, loc: Loc, message: str, data: object, place: Placer) -> Problem:
    where, rest = place(loc, data)
    return Problem(path=path, where=where, key=render_key(rest), message=message)


def _message(details: ErrorDetails, root: type[BaseModel]) -> str:
    kind = details["type"]
    loc: Loc = tuple(details["loc"])
    given = details.get("input")
    context = details.get("ctx") or {}
    if kind == "missing":
        field = _field_at(root, loc)
        description = field.description if field is not None else None
        return f"required but missing; {description}" if description else "required but missing"
    if kind == "extra_forbidden":
        unknown = str(loc[-1]) if loc else "?"
        owner = _model_at(root, loc[:-1])
        allowed = list(owner.model_fields) if owner is not None else []
        misplaced = _misplaced_key_hint(root, loc[:-1], unknown)
        if misplaced is not None:
            return misplaced
        return unknown_key_message(unknown, allowed)
    simple = _TYPE_MESSAGES.get(kind)
    if simple is not None:
        return f"{simple}; got {describe(given)}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"must be a table; got {describe(given)}"
    if kind == "list_type":
        item = _item_model(root, loc)
        if item is not None:
            written = f"[[{render_key(loc)}]]"
            return f"must be an array of tables, each written {written}; got {describe(given)}"
        return f"must be an array; got {describe(given)}"
    if kind in ("literal_error", "enum"):
        return f"must be {context.get('expected', 'one of the allowed values')}; got {show(given)}"
    bound = _BOUND_MESSAGES.get(kind)
    if bound is not None:
        word, key = bound
        return f"must be {word} {_bound(context[key])}; got {show(given)}"
    if kind == "finite_number":
        return f"must be a finite number (not inf or nan); got {show(given)}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "too_short":
        return (
            f"must have at least {context.get('min_length')} items; "
            f"got {context.get('actual_length')}"
        )
    if kind == "too_long":
        return (
            f"must have at most {context.get('max_length')} items; "
            f"got {context.get('actual_length')}"
        )
    text = str(details["msg"])
    for prefix in ("Value error, ", "Assertion failed, "):
        text = text.removeprefix(prefix)
    return text


_TYPE_MESSAGES: dict[str, str] = {
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "int_type": "must be an integer",
    "int_parsing": "must be an integer",
    "int_from_float": "must be an integer",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "string_type": "must be a string (in quotes)",
    "tuple_type": "must be an array",
}

_BOUND_MESSAGES: dict[str, tuple[str, str]] = {
    "greater_than": ("greater than", "gt"),
    "greater_than_equal": ("greater than or equal to", "ge"),
    "less_than": ("less than", "lt"),
    "less_than_equal": ("less than or equal to", "le"),
}


def _unwrap(annotation: Any) -> Any:
    """Strip ``Annotated`` and ``Optional`` from a field annotation."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
            continue
        if origin is typing.Union or origin is types.UnionType:
            members = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
            if len(members) == 1:
                annotation = members[0]
                continue
        return annotation


def _as_model(annotation: Any) -> type[BaseModel] | None:
    annotation = _unwrap(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def _annotation_at(root: type[BaseModel], loc: Sequence[str | int]) -> Any:
    """The annotation of the value at ``loc`` inside ``root``, or ``None`` if unknown."""
    current: Any = root
    for part in loc:
        model = _as_model(current)
        if model is not None:
            if isinstance(part, str) and part in model.model_fields:
                current = model.model_fields[part].annotation
                continue
            return None
        current = _unwrap(current)
        origin = typing.get_origin(current)
        arguments = typing.get_args(current)
        if origin is list and isinstance(part, int) and arguments:
            current = arguments[0]
        elif origin is dict and len(arguments) == 2:
            current = arguments[1]
        else:
            return None
    return current


def _model_at(root: type[BaseModel], loc: Sequence[str | int]) -> type[BaseModel] | None:
    return _as_model(_annotation_at(root, loc))


def _item_model(root: type[BaseModel], loc: Sequence[str | int]) -> type[BaseModel] | None:
    annotation = _unwrap(_annotation_at(root, loc))
    if typing.get_origin(annotation) is list:
        arguments = typing.get_args(annotation)
        return _as_model(arguments[0]) if arguments else None
    return None


def _field_at(root: type[BaseModel], loc: Sequence[str | int]) -> FieldInfo | None:
    """The ``FieldInfo`` of the key at ``loc``, or ``None``."""
    if not loc or not isinstance(loc[-1], str):
        return None
    owner = _model_at(root, loc[:-1])
    if owner is None:
        return None
    return owner.model_fields.get(loc[-1])


def is_finite_number(value: object) -> bool:
    """Whether ``value`` is an int or float (not a bool) with a finite value."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
