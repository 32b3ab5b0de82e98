"""SDO reads and writes of the drives on one CANopen bus, with canopen's errors translated.

canopen's SDO client raises ``SdoAbortedError`` (the drive refused: an abort code) and
``SdoCommunicationError`` (no answer after the client's retries); the driver needs
:class:`~herdsman.drivers.errors.DeviceRefusedError` and
:class:`~herdsman.drivers.errors.BusTimeoutError` that name the drive and the object.
"""

from __future__ import annotations

from collections.abc import Sequence

from canopen.profiles.p402 import BaseNode402
from canopen.sdo.base import SdoVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from herdsman.drivers.canopen.objects import describe_sdo_abort
from herdsman.drivers.errors import BusTimeoutError, DeviceRefusedError

__all__ = ["SdoAccess"]


class SdoAccess:
    """Upload and download single objects of the drives, one per slot.

    Args:
        labels: How messages name each slot's drive.

    Attributes:
        nodes: The canopen nodes, in slot order (set when the bus opens).
    """

    def __init__(self, labels: Sequence[str]) -> None:
        self._labels = tuple(labels)
        self.nodes: list[BaseNode402] = []

    def _entry(self, slot: int, index: int, subindex: int) -> SdoVariable:
        obj = self.nodes[slot].sdo[index]
        entry = obj if isinstance(obj, SdoVariable) else obj[subindex]
        assert isinstance(entry, SdoVariable)
        return entry

    def read(self, slot: int, index: int, subindex: int = 0) -> int:
        """Upload one object (with the bus's retries).

        Raises:
            BusTimeoutError: no answer.
            DeviceRefusedError: an SDO abort, or an object the EDS does not have.
        """
        label = self._labels[slot]
        try:
            entry = self._entry(slot, index, subindex)
        except KeyError as err:
            raise DeviceRefusedError(
                f"{label}: the EDS has no object 0x{index:04X}:{subindex}"
            ) from err
        try:
            value = entry.raw
        except SdoAbortedError as err:
            raise DeviceRefusedError(
                f"{label}: reading 0x{index:04X}:{subindex}: {describe_sdo_abort(err.code)}"
            ) from err
        except SdoCommunicationError as err:
            raise BusTimeoutError(f"no SDO reply reading 0x{index:04X}:{subindex}") from err
        return int(value)

    def write(self, slot: int, index: int, subindex: int, value: int) -> None:
        """Download one object (with the bus's retries).

        Raises:
            BusTimeoutError: no answer.
            DeviceRefusedError: an SDO abort, or an object the EDS does not have.
        """
        label = self._labels[slot]
        try:
            entry = self._entry(slot, index, subindex)
            entry.raw = value
        except KeyError as err:
            raise DeviceRefusedError(
                f"{label}: the EDS has no object 0x{index:04X}:{subindex}"
            ) from err
        except SdoAbortedError as err:
            raise DeviceRefusedError(
                f"{label}: writing 0x{index:04X}:{subindex} = {value}: "
                f"{describe_sdo_abort(err.code)}"
            ) from err
        except SdoCommunicationError as err:
            raise BusTimeoutError(
                f"{label}: no SDO reply writing 0x{index:04X}:{subindex}"
            ) from err
