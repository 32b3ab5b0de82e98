"""EDS files (CiA 306) of CiA 402 drives: where they are and what the driver needs from them.

A device's ``model`` in the team file names a shipped EDS (a file stem in
``config/data/eds/``, e.g. ``"herdsman_cia402"``) or a path to one. The object dictionary is
parsed once per file (canopen's EDS importer) and gives the identity the drive must report
(0x1018), the data types of the objects the driver maps into PDOs, and the defaults of the
unit objects (the driver reads the drive's own values of those at boot).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import canopen
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable

from herdsman.config.loader import DATA_DIR
from herdsman.drivers.canopen.codec import PdoEntry
from herdsman.drivers.canopen.objects import Obj
from herdsman.drivers.errors import UnknownModelError

__all__ = [
    "DEFAULT_EDS",
    "EDS_DIR",
    "EdsInfo",
    "eds_info",
    "object_dictionary",
    "pdo_entry",
    "resolve_eds",
    "shipped_eds",
]

EDS_DIR: Final = DATA_DIR / "eds"
"""Folder of the shipped EDS files."""

DEFAULT_EDS: Final = "herdsman_cia402"
"""The EDS used for a device whose ``model`` the team file leaves open."""


def shipped_eds() -> dict[str, Path]:
    """The shipped EDS files by name (file stem)."""
    return {path.stem: path for path in sorted(EDS_DIR.glob("*.eds"))}


def resolve_eds(model: str | None) -> Path:
    """The EDS file a ``model`` names: a shipped name, or a path to an ``.eds`` file.

    Raises:
        UnknownModelError: neither a shipped name nor an existing file.
    """
    name = model or DEFAULT_EDS
    shipped = shipped_eds()
    if name in shipped:
        return shipped[name]
    path = Path(name).expanduser()
    if path.is_file():
        return path.resolve()
    raise UnknownModelError(
        f"no EDS {name!r}: not a shipped EDS ({', '.join(shipped) or 'none'}) and not a file"
    )


def object_dictionary(path: Path, node_id: int) -> ObjectDictionary:
    """A fresh object dictionary of ``path`` for ``node_id`` ($NODEID resolved).

    Raises:
        UnknownModelError: the file is not a readable EDS.
    """
    try:
        od: ObjectDictionary = canopen.import_od(str(path), node_id)
    except Exception as err:  # the importer raises whatever configparser or int() raise
        raise UnknownModelError(f"EDS {path} cannot be read: {err}") from err
    return od


def _variable(od: ObjectDictionary, index: int, subindex: int = 0) -> ODVariable:
    try:
        item = od[index]
        if isinstance(item, ODVariable):
            return item
        sub = item[subindex]
    except KeyError as err:
        raise UnknownModelError(f"EDS has no object 0x{index:04X}:{subindex}") from err
    assert isinstance(sub, ODVariable)
    return sub


def _default(od: ObjectDictionary, index: int, subindex: int, fallback: int) -> int:
    try:
        value = _variable(od, index, subindex).default
    except UnknownModelError:
        return fallback
    return int(value) if isinstance(value, int) else fallback


def pdo_entry(od: ObjectDictionary, index: int, subindex: int = 0) -> PdoEntry:
    """The PDO mapping entry of an object, with its size and signedness from the EDS.

    Raises:
        UnknownModelError: the EDS lacks the object, or it may not be mapped.
    """
    variable = _variable(od, index, subindex)
    if not variable.pdo_mappable:
        raise UnknownModelError(f"EDS: object 0x{index:04X}:{subindex} cannot be mapped")
    try:
        return PdoEntry(index, subindex, len(variable), signed=variable.data_type in (2, 3, 4))
    except ValueError as err:
        raise UnknownModelError(f"EDS: object 0x{index:04X}:{subindex}: {err}") from err


@dataclass(frozen=True, kw_only=True)
class EdsInfo:
    """What the driver checks and converts with, from one EDS.

    Attributes:
        path: The file.
        product_name: ``[DeviceInfo] ProductName``.
        device_type: 0x1000 default (bits 0-15: the profile, 402).
        vendor_id: 0x1018:1 (0 = do not check).
        product_code: 0x1018:2 (0 = do not check).
        feed_units_per_rev: Default of 0x6092 (position units per output-shaft turn).
        rated_torque_mn_m: Default of 0x6076 in mN·m.
        has_quick_stop_option: Whether 0x605A exists (zero-goal stops need it).
        has_abort_connection_option: Whether 0x6007 exists (the RPDO watchdog's reaction).
    """

    path: Path
    product_name: str
    device_type: int
    vendor_id: int
    product_code: int
    feed_units_per_rev: float
    rated_torque_mn_m: int
    has_quick_stop_option: bool
    has_abort_connection_option: bool


@functools.lru_cache(maxsize=32)
def eds_info(path: Path) -> EdsInfo:
    """The :class:`EdsInfo` of an EDS file (parsed once).

    Raises:
        UnknownModelError: unreadable, or not a CiA 402 drive with the objects needed.
    """
    od = object_dictionary(path, 1)
    for index in (
        Obj.CONTROLWORD,
        Obj.STATUSWORD,
        Obj.MODES_OF_OPERATION,
        Obj.POSITION_ACTUAL,
        Obj.VELOCITY_ACTUAL,
        Obj.TORQUE_ACTUAL,
        Obj.PRODUCER_HEARTBEAT_TIME,
    ):
        _variable(od, index)
    feed = _default(od, Obj.FEED_CONSTANT, 1, 0)
    shaft = _default(od, Obj.FEED_CONSTANT, 2, 1) or 1
    if feed <= 0:
        raise UnknownModelError(f"EDS {path}: no feed constant 0x6092 (position units per turn)")
    device_type = _default(od, Obj.DEVICE_TYPE, 0, 0)
    identity = od.get(Obj.IDENTITY)
    vendor = product = 0
    if isinstance(identity, ODRecord):
        vendor = _default(od, Obj.IDENTITY, 1, 0)
        product = _default(od, Obj.IDENTITY, 2, 0)
    return EdsInfo(
        path=path,
        product_name=str(od.device_information.product_name or path.stem),
        device_type=device_type,
        vendor_id=vendor,
        product_code=product,
        feed_units_per_rev=feed / shaft,
        rated_torque_mn_m=_default(od, Obj.RATED_TORQUE, 0, 0),
        has_quick_stop_option=Obj.QUICK_STOP_OPTION in od,
        has_abort_connection_option=Obj.ABORT_CONNECTION_OPTION in od,
    )
