"""CANopen CiA 402 drives: object tables, frame codecs, EDS files and the bus driver.

Modules:
    objects: CiA 301 / CiA 402 facts as data (object indices, the power drive state
        machine's statusword patterns and controlword commands, modes of operation, EMCY
        error codes and SDO abort codes with their meanings).
    codec: PDO layouts, EMCY, heartbeat, NMT, SYNC and expedited SDO frames (no I/O); the
        emulator in :mod:`herdsman.sim_backend.devices.canopen` uses the same codecs.
    eds: the shipped EDS files (``config/data/eds/``) and what the driver reads from them.
    bus: :class:`~herdsman.drivers.canopen.bus.CanOpenBus`, the
        :class:`~herdsman.drivers.bus.DeviceBus`.

Errors come from :mod:`herdsman.drivers.errors`, plus
:class:`~herdsman.drivers.canopen.codec.FrameError`
for frames that do not decode.
"""
