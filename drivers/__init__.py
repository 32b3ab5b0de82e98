"""Hardware drivers and the hardware plant: the only code that speaks to real devices.

* :mod:`herdsman.drivers.hardware_plant` — robots' joints mapped onto devices on buses (the
  ``"hardware"`` backend); :mod:`herdsman.drivers.bus` — what it needs from one bus of devices,
  and the base class every bus driver shares; :mod:`herdsman.drivers.protocols` — which bus
  driver and which scanner serve each protocol.
* :mod:`herdsman.drivers.dynamixel` — Dynamixel Protocol 2.0 servo chains on dynamixel-sdk.
* :mod:`herdsman.drivers.canopen` — CiA 402 drives over CANopen (python-can, canopen).
* :mod:`herdsman.drivers.odrive` — ODrive axes over the CAN Simple protocol.
* :mod:`herdsman.drivers.modbus` — Modbus RTU / TCP motor drives (pymodbus), register maps as data.
* :mod:`herdsman.drivers.can_scan`, :mod:`herdsman.drivers.dynamixel.scan`,
  :mod:`herdsman.drivers.modbus.scan` — what
  ``herdsman scan`` finds on a bus.

Errors are drawn in :mod:`herdsman.drivers.errors`. ``drivers`` never imports ``sim_backend``: the
emulated devices live there and reuse the drivers' codecs, not the other way round.
"""

from __future__ import annotations

if __name__ != "herdsman.drivers":
    # The folder is installed as herdsman.drivers; imported under its folder name it would be a
    # second copy with its own state, and a generic top-level name that shadows others.
    raise ImportError(f"import herdsman.drivers, not {__name__} (pip install -e . first)")
