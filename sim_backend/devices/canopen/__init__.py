"""Emulated CiA 402 drives on python-can's virtual bus (canopen LocalNode + a state machine).

Modules:
    drive: :class:`~herdsman.sim_backend.devices.canopen.drive.Cia402Drive`, the CiA 402 state
        machine, modes and motor of one drive (no bus).
    emulated: :class:`~herdsman.sim_backend.devices.canopen.emulated.CanOpenEmulatedBus`, the
        emulated bus (``EMULATED_BUSES["canopen"]``) with its fault injection.
"""
