"""Modbus motor drives over RTU and TCP (pymodbus), register maps as data."""

from herdsman.drivers.modbus.bus import ModbusBus
from herdsman.drivers.modbus.register_map import DriveMap, load_map

__all__ = ["DriveMap", "ModbusBus", "load_map"]
