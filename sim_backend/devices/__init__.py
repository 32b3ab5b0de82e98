"""Emulated devices that speak real wire protocols, backed by simulated motors.

Subpackages:
    dynamixel: a Dynamixel Protocol 2.0 servo chain (control tables, bus watchdog,
        hardware errors, fault injection) with in-process, pseudo-terminal and TCP
        transports; see :mod:`herdsman.sim_backend.devices.dynamixel`.

The emulators reuse the drivers' codecs (:mod:`herdsman.drivers.dynamixel.protocol`) so that what
they parse and build is byte for byte what the drivers send and expect; ``drivers`` never
imports this package.
"""
