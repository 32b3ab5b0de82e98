"""Options of backend ``emulated`` (``--emulate``), apart from the plant so they import light."""

from __future__ import annotations

from pydantic import ConfigDict, InstanceOf

from herdsman.config.backends import BackendOptions
from herdsman.config.hardware import HardwareLayout

__all__ = ["EmulatedHardwareOptions"]


class EmulatedHardwareOptions(BackendOptions):
    """Options of backend ``emulated``: the team's hardware layout, and wire timing.

    Attributes:
        layout: The buses and devices to emulate and drive.
        wire_time: Replies take their time on the wire where the emulator models it.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True)

    layout: InstanceOf[HardwareLayout]
    wire_time: bool = False
