"""ODrive axes over CAN Simple (python-can): the protocol table, the bus driver, figures.

* :mod:`herdsman.drivers.odrive.protocol` — message table, enums, error bits, frame codecs (data);
* :mod:`herdsman.drivers.odrive.bus` — :class:`~herdsman.drivers.odrive.bus.ODriveCanBus`, a
  :class:`~herdsman.drivers.bus.DeviceBus` with one slot per ODrive axis;
"""
