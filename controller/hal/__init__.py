"""The hardware abstraction layer: the one seam between controllers and plants.

Controllers see only :class:`Plant` (``read`` / ``write`` / ``advance`` plus the lifecycle),
its :class:`PlantSpec`, the batched :class:`PlantState` and :class:`JointCommands`.
Backends are created by name through :func:`create_plant`.
"""

from herdsman.controller.hal.capabilities import ExternalPoses, FaultInjection
from herdsman.controller.hal.errors import (
    BackendNotFoundError,
    BackendUnavailableError,
    HalError,
    LifecycleError,
    SpecError,
)
from herdsman.controller.hal.plant import LifecyclePlant, LifecycleState, Plant, PlantSetup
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
    "available_backends",
    "create_plant",
    "filter_commands",
    "load_backend",
    "register_backend",
]
