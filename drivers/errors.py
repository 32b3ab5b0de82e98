"""Exceptions of the drivers package.

::

    DriverError (controller.hal.errors.HalError)
    ├── BusOpenError (DriverError, OSError)        the port / channel cannot be opened
    ├── DeviceMissingError (DriverError, LookupError)  a configured device does not answer
    ├── DeviceMismatchError (DriverError, ValueError)  it answers but is not what the file says
    ├── UnknownModelError (DriverError, LookupError)   a model number or name we have no table for
    ├── BusTimeoutError (DriverError, TimeoutError)    a transaction got no (valid) reply in time
    ├── DeviceFaultError (DriverError)                 the device reports a hardware fault
    ├── BusLostError (DriverError, ConnectionError)    the transport of an open bus is gone
    └── DeviceRefusedError (DriverError, ValueError)   the device answered with an error code

Vendor errors (dynamixel-sdk result codes, python-can and pymodbus exceptions) are
translated into these at the driver boundary with ``raise … from err``. Inside the control
loop nothing here is raised through the loop: a failure becomes the robot's health and
reason (see :mod:`herdsman.drivers.hardware_plant`).
"""

from __future__ import annotations

from herdsman.controller.hal.errors import HalError

__all__ = [
    "BusLostError",
    "BusOpenError",
    "BusTimeoutError",
    "DeviceFaultError",
    "DeviceMismatchError",
    "DeviceMissingError",
    "DeviceRefusedError",
    "DriverError",
    "UnknownModelError",
]


class DriverError(HalError):
    """Base of every error the drivers raise.

    A :class:`HalError`, so the service reports it as a problem with the plant, not as a
    crash.
    """


class BusOpenError(DriverError, OSError):
    """A serial port, CAN channel or TCP endpoint cannot be opened."""


class DeviceMissingError(DriverError, LookupError):
    """A device the team file names does not answer on its bus."""


class DeviceMismatchError(DriverError, ValueError):
    """A device answers, but its model or firmware is not what the team file says."""


class UnknownModelError(DriverError, LookupError):
    """A model number or name that no shipped control table or map describes."""


class BusTimeoutError(DriverError, TimeoutError):
    """A transaction got no valid reply within its time budget."""


class DeviceFaultError(DriverError):
    """A device reports a hardware fault (overheating, overload, …)."""


class DeviceRefusedError(DriverError, ValueError):
    """A device answered a request with an error code (range, access, …)."""


class BusLostError(DriverError, ConnectionError):
    """The transport of an open bus is gone: port removed, socket reset, CAN bus-off.

    Raised by a bus's ``read``/``write`` only; the hardware plant turns it into a fault of
    the robots on that bus and reconnects the bus by itself.

    Attributes:
        cause: What the transport said (``"read failed: [Errno 104] Connection reset by
            peer"``, ``"bus-off"``).
    """

    def __init__(self, message: str, *, cause: str) -> None:
        super().__init__(message)
        self.cause = cause
