"""Which emulated devices of a team on ``--emulate`` are not in their safe state.

Read from the emulators' own objects (what the devices did with the frames they received),
not from the drivers' view. Safe, per family, for a team whose ``[hardware] stop`` is
``"torque_off"`` (every shipped team's):

* Dynamixel servo: Torque Enable (64) off;
* CiA 402 drive: power stage off, i.e. neither OPERATION ENABLED nor QUICK STOP ACTIVE
  (CiA 402 §6.2: only these two states energise the motor);
* ODrive axis: not in CLOSED_LOOP_CONTROL (IDLE leaves the motor unpowered);
* Modbus hub-servo driver: motor disabled.
"""

from __future__ import annotations

from herdsman.drivers.canopen.objects import DriveState
from herdsman.drivers.odrive.protocol import AxisState
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant

_POWERED_CIA402 = frozenset({DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE})


def device_states(plant: EmulatedHardwarePlant) -> dict[str, bool]:
    """``"bus 'name' id N"`` → whether that emulated device is in its safe state.

    Raises:
        TypeError: an emulated bus of a family this module does not know.
    """
    safe: dict[str, bool] = {}
    for name, bus in plant.emulated_buses.items():
        chain = getattr(bus, "chain", None)
        nodes = getattr(bus, "nodes", None)
        axes = getattr(bus, "axes", None)
        drives = getattr(bus, "drives", None)
        if chain is not None:
            found = {servo.device_id: not servo.torque_enabled for servo in chain.servos}
        elif nodes is not None:
            found = {i: node.drive.state not in _POWERED_CIA402 for i, node in nodes.items()}
        elif axes is not None:
            found = {i: axis.state != AxisState.CLOSED_LOOP_CONTROL for i, axis in axes.items()}
        elif drives is not None:
            found = {i: not drive.enabled for i, drive in drives.items()}
        else:
            raise TypeError(f"bus {name!r}: no safe state known for {type(bus).__name__}")
        safe.update({f"bus '{name}' id {device}": ok for device, ok in found.items()})
    return safe


def unsafe_devices(plant: EmulatedHardwarePlant) -> list[str]:
    """The devices not in their safe state (empty when every one is safe)."""
    return [label for label, ok in device_states(plant).items() if not ok]
