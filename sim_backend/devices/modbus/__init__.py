"""Emulated Modbus motor drives (a pymodbus server on loopback TCP or a pty)."""

from herdsman.sim_backend.devices.modbus.drive import EmulatedDrive, Injection
from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus

__all__ = ["EmulatedDrive", "Injection", "ModbusEmulatedBus"]
