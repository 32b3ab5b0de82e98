"""Backends by name, imported lazily (as python-can does with its interfaces).

``controller`` never imports ``sim_backend`` or ``drivers``: a team file names a backend
(``backend = "sim"``) and :func:`create_plant` imports it only when asked. A backend class
is called as ``Backend(spec, setup)`` and must satisfy :class:`herdsman.controller.hal.plant.Plant`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from herdsman.controller.hal.errors import BackendNotFoundError, BackendUnavailableError
from herdsman.controller.hal.plant import Plant, PlantSetup
from herdsman.controller.hal.types import PlantSpec


@dataclass(frozen=True)
class BackendEntry:
    """Where a backend lives and what it needs.

    Attributes:
        module: Importable module path.
        attribute: Name of the plant class in that module.
        install_hint: What to install when the import fails.
        description: One line for ``herdsman`` help and errors.
    """

    module: str
    attribute: str
    install_hint: str
    description: str


BACKENDS: dict[str, BackendEntry] = {
    "sim": BackendEntry(
        module="herdsman.sim_backend.reduced_order",
        attribute="ReducedOrderPlant",
        install_hint="pip install herdsman (it needs numpy and scipy)",
        description="vectorised reduced-order plant: differential drive and point masses",
    ),
    "mujoco": BackendEntry(
        module="herdsman.sim_backend.articulated",
        attribute="ArticulatedPlant",
        install_hint="pip install mujoco",
        description="articulated rigid-body plant on MuJoCo: bicyclists, hoppers, wheeled robots",
    ),
    "hardware": BackendEntry(
        module="herdsman.drivers.hardware_plant",
        attribute="HardwarePlant",
        install_hint="pip install dynamixel-sdk pyserial python-can canopen pymodbus",
        description="real devices (Dynamixel, CANopen, Modbus) through the drivers",
    ),
    "emulated": BackendEntry(
        module="herdsman.sim_backend.emulated_hardware",
        attribute="EmulatedHardwarePlant",
        install_hint="pip install dynamixel-sdk pyserial",
        description="the hardware plant and real drivers against emulated devices (--emulate)",
    ),
}


def available_backends() -> tuple[str, ...]:
    """Names of every registered backend, sorted."""
    return tuple(sorted(BACKENDS))


def load_backend(name: str) -> type[Plant]:
    """Import and return the plant class registered as ``name``.

    Raises:
        BackendNotFoundError: nothing is registered under ``name``.
        BackendUnavailableError: the module or one of its dependencies cannot be imported.
    """
    try:
        entry = BACKENDS[name]
    except KeyError:
        known = ", ".join(repr(n) for n in available_backends())
        raise BackendNotFoundError(f"unknown backend {name!r}; known backends: {known}") from None
    try:
        module = importlib.import_module(entry.module)
    except ImportError as err:
        missing = err.name or entry.module
        raise BackendUnavailableError(
            f"backend {name!r} cannot be loaded: module {missing!r} is missing; "
            f"install it with: {entry.install_hint}"
        ) from err
    try:
        cls: type[Plant] = getattr(module, entry.attribute)
    except AttributeError as err:
        raise BackendUnavailableError(
            f"backend {name!r}: {entry.module} has no {entry.attribute}; reinstall herdsman"
        ) from err
    return cls


def create_plant(name: str, spec: PlantSpec, setup: PlantSetup) -> Plant:
    """Build (but do not configure) the plant of backend ``name``."""
    setup.check(spec)
    return load_backend(name)(spec, setup)  # type: ignore[call-arg]
