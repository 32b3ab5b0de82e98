"""Emulated ODrive axes (CAN Simple) on python-can's virtual bus, for ``--emulate`` and tests."""

from herdsman.sim_backend.devices.odrive.axis import AxisSettings, EmulatedAxis
from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus, TrackedVirtualBus

__all__ = ["AxisSettings", "EmulatedAxis", "ODriveEmulatedBus", "TrackedVirtualBus"]
