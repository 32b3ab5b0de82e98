"""Gains files: ``[types.<name>.gains]`` tables laid over a team's robot types.

``herdsman tune`` writes one; ``herdsman run TEAM --gains FILE`` or the team file's
``gains_file`` key applies it. Each table replaces the keys it gives and keeps the type's
others.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from herdsman.config.errors import ConfigError, Problem
from herdsman.config.loader import read_toml
from herdsman.config.schema import TeamConfig, TypeGainsConfig

__all__ = ["apply_gains_file"]


def apply_gains_file(config: TeamConfig, path: Path) -> TeamConfig:
    """The team with a gains file's ``[types.<name>.gains]`` tables laid over its types.

    Each table replaces the keys it gives and keeps the type's others.

    Raises:
        ConfigError: the file cannot be read, holds anything but ``types.<name>.gains``
            tables, names a type the team does not have, or a gain out of its range (the
            message names the gains file and the key).
    """
    data = read_toml(path)
    problems: list[Problem] = []
    for extra in sorted(set(data) - {"types"}):
        problems.append(
            Problem(path=path, key=extra, message="a gains file holds only [types.<name>.gains]")
        )
    tables = data.get("types", {})
    if not isinstance(tables, dict):
        problems.append(Problem(path=path, key="types", message="must be a table of robot types"))
        tables = {}
    types = dict(config.types)
    for name, table in tables.items():
        where = f"type {name!r}"
        if name not in types:
            known = ", ".join(sorted(types))
            problems.append(
                Problem(
                    path=path, where=where, message=f"the team has no such type; it has {known}"
                )
            )
            continue
        if not isinstance(table, dict) or set(table) - {"gains"}:
            problems.append(
                Problem(path=path, where=where, message="may hold only a [gains] table")
            )
            continue
        merged = types[name].gains.model_dump(exclude_unset=True) | dict(table.get("gains", {}))
        try:
            gains = TypeGainsConfig.model_validate(merged)
        except ValidationError as err:
            for error in err.errors():
                key = ".".join(["gains", *(str(part) for part in error["loc"])])
                problems.append(Problem(path=path, where=where, key=key, message=error["msg"]))
            continue
        types[name] = types[name].model_copy(update={"gains": gains})
    if problems:
        raise ConfigError(problems=problems)
    return config.model_copy(update={"types": types})
