"""The hardware abstraction layer: the one seam between controllers and plants.

Controllers see only :class:`Plant` (``read`` / ``write`` / ``advance`` plus the lifecycle),
its :class:`PlantSpec`, the batched :class:`PlantState` and :class:`JointCommands`.
Backends are created by name through :func:`create_plant`.

The names below are imported on first use (PEP 562), so that a module that needs one light
part of the seam (the registry, the types) does not load the compiled safety filter.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from herdsman.controller.hal.capabilities import ExternalPoses, FaultInjection, LevelOfDetail
    from herdsman.controller.hal.errors import (
        BackendNotFoundError,
        BackendUnavailableError,
        HalError,
        LifecycleError,
        SpecError,
    )
    from herdsman.controller.hal.plant import (
        LifecyclePlant,
        LifecycleState,
        Plant,
        PlantSetup,
        Terrain,
    )
    from herdsman.controller.hal.registry import (
        available_backends,
        create_plant,
        load_backend,
        register_backend,
    )
    from herdsman.controller.hal.safety import filter_commands
    from herdsman.controller.hal.types import (
        BoolArray,
        CommandMode,
        FloatArray,
        Health,
        IntArray,
        JointCommands,
        JointKind,
        JointSpec,
        MobilityLimits,
        PlantSpec,
        PlantState,
        RobotSpec,
    )

_MODULE_OF: dict[str, str] = {
    "BackendNotFoundError": "errors",
    "BackendUnavailableError": "errors",
    "BoolArray": "types",
    "CommandMode": "types",
    "ExternalPoses": "capabilities",
    "FaultInjection": "capabilities",
    "FloatArray": "types",
    "HalError": "errors",
    "Health": "types",
    "IntArray": "types",
    "JointCommands": "types",
    "LevelOfDetail": "capabilities",
    "JointKind": "types",
    "JointSpec": "types",
    "LifecycleError": "errors",
    "LifecyclePlant": "plant",
    "LifecycleState": "plant",
    "MobilityLimits": "types",
    "Plant": "plant",
    "PlantSetup": "plant",
    "PlantSpec": "types",
    "PlantState": "types",
    "RobotSpec": "types",
    "SpecError": "errors",
    "Terrain": "plant",
    "available_backends": "registry",
    "create_plant": "registry",
    "filter_commands": "safety",
    "load_backend": "registry",
    "register_backend": "registry",
}

__all__ = [
    "BackendNotFoundError",
    "BackendUnavailableError",
    "BoolArray",
    "CommandMode",
    "ExternalPoses",
    "FaultInjection",
    "FloatArray",
    "HalError",
    "Health",
    "IntArray",
    "JointCommands",
    "JointKind",
    "JointSpec",
    "LevelOfDetail",
    "LifecycleError",
    "LifecyclePlant",
    "LifecycleState",
    "MobilityLimits",
    "Plant",
    "PlantSetup",
    "PlantSpec",
    "PlantState",
    "RobotSpec",
    "SpecError",
    "Terrain",
    "available_backends",
    "create_plant",
    "filter_commands",
    "load_backend",
    "register_backend",
]


def __getattr__(name: str) -> Any:
    try:
        module = _MODULE_OF[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
