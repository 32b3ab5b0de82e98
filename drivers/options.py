"""Options of backend ``hardware``: the team's buses and devices, and the seams emulation uses.

A team file gives hardware robots no ``options`` table entries: their buses and devices
come from ``[[buses]]``, ``[hardware]`` and ``[robots.devices.<joint>]``, which the
composition root turns into a :class:`~herdsman.config.hardware.HardwareLayout`. Emulation
(``--emulate``) also hands the plant open ports and its own clock.
"""

from __future__ import annotations

from typing import Any

from pydantic import ConfigDict, Field, InstanceOf, SkipValidation

from herdsman.config.backends import BackendOptions
from herdsman.config.hardware import HardwareLayout

__all__ = ["HardwareOptions"]


class HardwareOptions(BackendOptions):
    """What the hardware plant is built from besides the spec.

    Attributes:
        layout: The buses, the device behind each joint, pose sources and settings.
        ports: Bus name → an open serial-like object to use instead of opening the bus's
            port (emulated transports).
        time_source: The clock the plant and its drivers read, a
            :class:`~herdsman.drivers.bus.TimeSource` (the wall clock when ``None``; an
            emulator's clock under ``--emulate``). Typed loosely so that these options import
            without the drivers.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True)

    layout: InstanceOf[HardwareLayout]
    ports: SkipValidation[dict[str, Any]] = Field(default_factory=dict)
    time_source: SkipValidation[Any] = None
