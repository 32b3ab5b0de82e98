"""Setting up one CiA 402 drive over SDO: identity check, PDO mapping, state machine steps.

What :class:`~herdsman.drivers.canopen.bus.CanOpenBus` does to a drive outside the cycle,
as functions over one drive's SDO ``read`` / ``write`` (the bus's retries and error
wording already applied), so that the bus module keeps the cycle and the supervision.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

from canopen.objectdictionary import ObjectDictionary

from herdsman.drivers.bus import SlotSpec
from herdsman.drivers.canopen.codec import PdoEntry, PdoLayout
from herdsman.drivers.canopen.eds import EdsInfo, pdo_entry
from herdsman.drivers.canopen.objects import (
    CIA402_PROFILE,
    COB,
    Command,
    DriveState,
    Obj,
    OperationMode,
    describe_emcy,
    drive_state,
)
from herdsman.drivers.errors import DeviceFaultError, DeviceRefusedError, DriverError

__all__ = [
    "PDO_VALID_OFF",
    "DriveInfo",
    "SdoRead",
    "SdoWrite",
    "configure_drive",
    "fault_reset",
    "identify",
    "map_pdo",
    "mismatch",
    "step_state",
]

PDO_VALID_OFF: Final = 0x80000000
"""Bit 31 of a PDO's COB-ID entry: the PDO is not valid (off)."""

SdoRead = Callable[..., int]
"""One drive's SDO upload: ``read(index, subindex=0) -> value``."""
SdoWrite = Callable[[int, int, int], None]
"""One drive's SDO download: ``write(index, subindex, value)``."""

_FAULT_STATES: Final = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
_QUICK_STOP_HOLD: Final = 6  # 0x605A: quick stop ramp, stay in QUICK STOP ACTIVE
_ABORT_QUICK_STOP: Final = 3  # 0x6007: on a communication abort, quick stop
_SYNCHRONOUS_EVERY_SYNC: Final = 1
_ASYNCHRONOUS: Final = 255


@dataclass(frozen=True, kw_only=True)
class DriveInfo:
    """What a drive reported at boot.

    Attributes:
        node_id: Its node id.
        eds: What its EDS says.
        device_type: 0x1000.
        vendor_id: 0x1018:1.
        product_code: 0x1018:2.
        revision: 0x1018:3.
        feed_units_per_rev: 0x6092 feed / shaft revolutions.
        rated_torque_n_m: 0x6076 in N·m.
        max_velocity_units: 0x607F, position units per second.
        max_torque_permille: 0x6072.
    """

    node_id: int
    eds: EdsInfo
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    feed_units_per_rev: float
    rated_torque_n_m: float
    max_velocity_units: int
    max_torque_permille: int


def identify(node_id: int, eds: EdsInfo, read: SdoRead) -> DriveInfo:
    """Read a drive's identity and unit objects.

    Raises:
        BusTimeoutError: no SDO answer.
        DeviceRefusedError: an SDO abort.
    """
    feed = read(Obj.FEED_CONSTANT, 1)
    shaft = read(Obj.FEED_CONSTANT, 2) or 1
    return DriveInfo(
        node_id=node_id,
        eds=eds,
        device_type=read(Obj.DEVICE_TYPE),
        vendor_id=read(Obj.IDENTITY, 1),
        product_code=read(Obj.IDENTITY, 2),
        revision=read(Obj.IDENTITY, 3),
        feed_units_per_rev=feed / shaft,
        rated_torque_n_m=read(Obj.RATED_TORQUE) / 1000.0,
        max_velocity_units=read(Obj.MAX_PROFILE_VELOCITY),
        max_torque_permille=read(Obj.MAX_TORQUE),
    )


def mismatch(spec: SlotSpec, info: DriveInfo) -> str:
    """How a drive differs from its EDS and the team file (``""`` if it does not)."""
    eds = info.eds
    problems = []
    if info.device_type & 0xFFFF != CIA402_PROFILE:
        problems.append(
            f"device type 0x{info.device_type:08X} is profile {info.device_type & 0xFFFF}, "
            "not a CiA 402 drive"
        )
    elif eds.device_type and info.device_type != eds.device_type:
        problems.append(
            f"device type 0x{info.device_type:08X}, the EDS says 0x{eds.device_type:08X}"
        )
    if eds.vendor_id and info.vendor_id != eds.vendor_id:
        problems.append(
            f"vendor 0x{info.vendor_id:08X}, {eds.path.name} says 0x{eds.vendor_id:08X}"
        )
    if eds.product_code and info.product_code != eds.product_code:
        problems.append(
            f"product code 0x{info.product_code:08X}, {eds.path.name} says "
            f"0x{eds.product_code:08X} ({eds.product_name})"
        )
    if spec.min_firmware is not None and info.revision >> 16 < spec.min_firmware:
        problems.append(
            f"revision {info.revision >> 16}.{info.revision & 0xFFFF} is older than "
            f"min_firmware {spec.min_firmware}"
        )
    if info.feed_units_per_rev <= 0 or info.rated_torque_n_m <= 0:
        problems.append("feed constant 0x6092 or rated torque 0x6076 is zero")
    return "; ".join(problems)


def map_pdo(
    write: SdoWrite,
    communication: int,
    mapping: int,
    cob_id: int,
    entries: Sequence[PdoEntry],
    *,
    transmission: int,
    event_timer_ms: int | None,
) -> None:
    """Map one PDO in CiA 301 order: invalidate, clear, map, count, type, validate."""
    write(communication, 1, cob_id | PDO_VALID_OFF)
    write(mapping, 0, 0)
    for sub, entry in enumerate(entries, start=1):
        write(mapping, sub, entry.mapping_value)
    write(mapping, 0, len(entries))
    write(communication, 2, transmission)
    if event_timer_ms is not None:
        write(communication, 5, event_timer_ms)
    write(communication, 1, cob_id)


def configure_drive(
    read: SdoRead,
    write: SdoWrite,
    *,
    label: str,
    node_id: int,
    od: ObjectDictionary,
    eds: EdsInfo,
    mode: OperationMode,
    target: PdoEntry,
    tpdo_layouts: Sequence[PdoLayout],
    heartbeat_ms: int,
    watchdog_ms: int,
) -> None:
    """The SDO configuration of one drive, in PRE-OPERATIONAL (see the bus module's doc).

    Heartbeat producer, mode of operation, quick stop and abort connection options, RPDO1
    (controlword + ``target``, asynchronous, event timer ``watchdog_ms``), TPDO1 and TPDO2
    (``tpdo_layouts``, synchronous every SYNC), every other PDO the EDS has invalidated,
    and a check of the modes of operation display.

    Raises:
        BusTimeoutError: the drive stopped answering.
        DeviceRefusedError: it refused a write, or shows another mode afterwards.
    """
    write(Obj.PRODUCER_HEARTBEAT_TIME, 0, heartbeat_ms)
    write(Obj.MODES_OF_OPERATION, 0, int(mode))
    if eds.has_quick_stop_option:
        write(Obj.QUICK_STOP_OPTION, 0, _QUICK_STOP_HOLD)
    if eds.has_abort_connection_option and watchdog_ms:
        write(Obj.ABORT_CONNECTION_OPTION, 0, _ABORT_QUICK_STOP)
    map_pdo(
        write,
        Obj.RPDO1_COMMUNICATION,
        Obj.RPDO1_MAPPING,
        COB.RPDO1 + node_id,
        [pdo_entry(od, Obj.CONTROLWORD), target],
        transmission=_ASYNCHRONOUS,
        event_timer_ms=watchdog_ms,
    )
    for number, cob in enumerate((COB.TPDO1, COB.TPDO2)):
        map_pdo(
            write,
            Obj.TPDO1_COMMUNICATION + number,
            Obj.TPDO1_MAPPING + number,
            cob + node_id,
            list(tpdo_layouts[number].entries),
            transmission=_SYNCHRONOUS_EVERY_SYNC,
            event_timer_ms=None,
        )
    for first, used in ((Obj.RPDO1_COMMUNICATION, 1), (Obj.TPDO1_COMMUNICATION, 2)):
        for number in range(used, 4):
            if first + number in od:
                cob_id = read(first + number, 1)
                if not cob_id & PDO_VALID_OFF:
                    write(first + number, 1, cob_id | PDO_VALID_OFF)
    display = read(Obj.MODES_OF_OPERATION_DISPLAY)
    if display != mode:
        raise DeviceRefusedError(
            f"{label}: modes of operation display is {display}, not {int(mode)} after configuration"
        )


def step_state(
    read: SdoRead,
    write: SdoWrite,
    label: str,
    command: Command,
    reached: DriveState,
    timeout_s: float,
) -> None:
    """Write a controlword by SDO and wait (bounded) until the statusword shows ``reached``.

    Raises:
        DriverError: the state is not reached within ``timeout_s``.
    """
    write(Obj.CONTROLWORD, 0, int(command))
    deadline = time.monotonic() + timeout_s
    while True:
        statusword = read(Obj.STATUSWORD)
        state = drive_state(statusword)
        if state is reached:
            return
        if time.monotonic() > deadline:
            shown = state.value if state is not None else "an undefined state"
            raise DriverError(
                f"{label}: controlword 0x{int(command):04X} did not "
                f"reach {reached.value} within {timeout_s:.2f} s: {shown} "
                f"(statusword 0x{statusword:04X})"
            )
        time.sleep(0.001)


def fault_reset(read: SdoRead, write: SdoWrite, label: str, timeout_s: float) -> None:
    """Fault reset (a rising edge of controlword bit 7), waiting until FAULT is left.

    Raises:
        DeviceFaultError: still in FAULT after ``timeout_s`` (its error code named).
    """
    # A rising edge of bit 7: make sure it starts low.
    write(Obj.CONTROLWORD, 0, int(Command.DISABLE_VOLTAGE))
    write(Obj.CONTROLWORD, 0, int(Command.FAULT_RESET))
    deadline = time.monotonic() + timeout_s
    while True:
        statusword = read(Obj.STATUSWORD)
        if drive_state(statusword) not in _FAULT_STATES:
            write(Obj.CONTROLWORD, 0, int(Command.DISABLE_VOLTAGE))
            return
        if time.monotonic() > deadline:
            code = read(Obj.ERROR_CODE)
            raise DeviceFaultError(
                f"{label}: still in FAULT after fault reset (error code "
                f"0x{code:04X}: {describe_emcy(code)})"
            )
        time.sleep(0.001)
