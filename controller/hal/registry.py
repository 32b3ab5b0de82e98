"""Backends by name, imported lazily (as python-can does with its interfaces).

A team file names a backend (``backend = "sim"``); :func:`create_plant` imports its plant
class only when asked. Backends are registered through the entry-point group
``herdsman.backends`` — herdsman's own (``sim``, ``mujoco``, ``hardware``, ``emulated``)
in its pyproject.toml, a third-party package's in its own::

    [project.entry-points."herdsman.backends"]
    gazebo = "herdsman_gazebo.plant:GazeboPlant"

— or at run time with :func:`register_backend`. So ``controller`` names no backend module:
it never imports ``sim_backend`` or ``drivers``, not even by an import string.

A backend class is called as ``Backend(spec, setup)`` and must satisfy
:class:`~herdsman.controller.hal.plant.Plant`; :func:`herdsman.controller.hal.check_plant`
checks one against the whole contract.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING, Final

from herdsman.controller.hal.errors import BackendNotFoundError, BackendUnavailableError

if TYPE_CHECKING:
    from herdsman.controller.hal.plant import Plant, PlantSetup
    from herdsman.controller.hal.types import PlantSpec

__all__ = [
    "ENTRY_POINT_GROUP",
    "BackendEntry",
    "available_backends",
    "create_plant",
    "load_backend",
    "register_backend",
]

ENTRY_POINT_GROUP: Final = "herdsman.backends"
"""The entry-point group that backends register in."""


@dataclass(frozen=True)
class BackendEntry:
    """Where a backend's plant class lives.

    Attributes:
        name: The name team files use.
        target: ``"package.module:Class"``.
        distribution: The distribution that registered it (``None`` when registered at run
            time), for error messages.
    """

    name: str
    target: str
    distribution: str | None = None

    @property
    def module(self) -> str:
        """The module to import."""
        return self.target.partition(":")[0]

    @property
    def attribute(self) -> str:
        """The plant class's name in that module."""
        return self.target.partition(":")[2]


_registered: dict[str, BackendEntry] = {}


@functools.cache
def _entry_points() -> dict[str, BackendEntry]:
    found: dict[str, BackendEntry] = {}
    for point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        distribution = point.dist.name if point.dist is not None else None
        found[point.name] = BackendEntry(point.name, point.value, distribution)
    return found


def _entries() -> dict[str, BackendEntry]:
    return {**_entry_points(), **_registered}


def register_backend(name: str, target: str) -> None:
    """Register (or replace) backend ``name`` at run time, as ``"package.module:Class"``.

    Raises:
        ValueError: ``target`` is not of the form ``module:Class``.
    """
    module, colon, attribute = target.partition(":")
    if not (module and colon and attribute):
        raise ValueError(f"backend target must be 'package.module:Class', got {target!r}")
    _registered[name] = BackendEntry(name, target)


def unregister_backend(name: str) -> None:
    """Forget a backend registered with :func:`register_backend` (nothing if it is not)."""
    _registered.pop(name, None)


def available_backends() -> tuple[str, ...]:
    """Names of every registered backend, sorted."""
    return tuple(sorted(_entries()))


def backend_entry(name: str) -> BackendEntry:
    """The registration of backend ``name``.

    Raises:
        BackendNotFoundError: nothing is registered under ``name``.
    """
    try:
        return _entries()[name]
    except KeyError:
        known = ", ".join(repr(n) for n in available_backends())
        raise BackendNotFoundError(f"unknown backend {name!r}; known backends: {known}") from None


def load_backend(name: str) -> type[Plant]:
    """Import and return the plant class registered as ``name``.

    Raises:
        BackendNotFoundError: nothing is registered under ``name``.
        BackendUnavailableError: the module or one of its dependencies cannot be imported.
    """
    entry = backend_entry(name)
    try:
        module = importlib.import_module(entry.module)
    except ImportError as err:
        missing = err.name or entry.module
        source = f"the {entry.distribution} package" if entry.distribution else "its package"
        raise BackendUnavailableError(
            f"backend {name!r} cannot be loaded: module {missing!r} is missing; install it "
            f"(pip install {missing.partition('.')[0]}) or reinstall {source}"
        ) from err
    try:
        cls: type[Plant] = getattr(module, entry.attribute)
    except AttributeError as err:
        raise BackendUnavailableError(
            f"backend {name!r}: {entry.module} has no {entry.attribute}; reinstall it"
        ) from err
    return cls


def create_plant(name: str, spec: PlantSpec, setup: PlantSetup) -> Plant:
    """Build (but do not configure) the plant of backend ``name``."""
    setup.check(spec)
    return load_backend(name)(spec, setup)  # type: ignore[call-arg]
