"""The emulated CiA 402 drive's SDO server and local node (CiA 301 §7.2.4).

canopen's ``LocalNode`` and ``SdoServer``, made to answer as a device does: CiA 301 length
abort codes, aborts that name the request's multiplexer, block transfers refused, and a
segmented download checked when it starts. Used by
:class:`~herdsman.sim_backend.devices.canopen.node.EmulatedCia402Node`.
"""

from __future__ import annotations

from typing import Final

import canopen
from canopen import objectdictionary
from canopen.sdo.exceptions import SdoAbortedError
from canopen.sdo.server import SdoServer

__all__ = ["DriveNode", "DriveSdoServer"]

_SDO_ENDS_SEGMENTS: Final = 0x01  # "c" bit of a segment: no more segments
_SDO_EXPEDITED: Final = 0x02
_SDO_SIZE_SPECIFIED: Final = 0x01
_CCS_DOWNLOAD_SEGMENT: Final = 0x00
_CCS_INITIATE_DOWNLOAD: Final = 0x20
_CCS_INITIATE_UPLOAD: Final = 0x40
_CCS_UPLOAD_SEGMENT: Final = 0x60
_CCS_ABORT: Final = 0x80
_CCS_BLOCK_UPLOAD: Final = 0xA0
_CCS_BLOCK_DOWNLOAD: Final = 0xC0
_ABORT_COMMAND: Final = 0x05040001
_ABORT_LENGTH_TOO_HIGH: Final = 0x06070012
_ABORT_LENGTH_TOO_LOW: Final = 0x06070013
_ABORT_WRITE_READ_ONLY: Final = 0x06010002


class DriveNode(canopen.LocalNode):
    """canopen's ``LocalNode`` with CiA 301 length abort codes and a stricter SDO server."""

    def __init__(self, node_id: int, od: objectdictionary.ObjectDictionary) -> None:
        super().__init__(node_id, od)
        self.sdo = DriveSdoServer(0x600 + node_id, 0x580 + node_id, self)

    def set_data(
        self, index: int, subindex: int, data: bytes, check_writable: bool = False
    ) -> None:
        """Store a value; a length that is not the object's: 0x06070012 / 0x06070013.

        Raises:
            SdoAbortedError: no such object, read-only, wrong length, or refused by a
                write callback.
        """
        obj = self._find_object(index, subindex)  # type: ignore[no-untyped-call]
        if obj.data_type in objectdictionary.NUMBER_TYPES:
            bits = 8 * len(data)
            if bits > len(obj):
                raise SdoAbortedError(_ABORT_LENGTH_TOO_HIGH)
            if bits < len(obj):
                raise SdoAbortedError(_ABORT_LENGTH_TOO_LOW)
        super().set_data(index, subindex, data, check_writable)


class DriveSdoServer(SdoServer):
    """The drive's SDO server (CiA 301 §7.2.4): expedited and segmented transfers.

    Differences from canopen's server, as a device behaves: an abort names the request's
    multiplexer (index, subindex), or 0 for a request that has none (a bad command
    specifier, a segment with no transfer in progress); block transfers are refused with
    0x05040001 (this drive implements none, CiA 301 allows a server without them); a
    segmented download is checked (object exists, writable, indicated size) when it
    starts; requests that are not 8 bytes are refused.
    """

    def __init__(self, rx_cobid: int, tx_cobid: int, node: canopen.LocalNode) -> None:
        super().__init__(rx_cobid, tx_cobid, node)  # type: ignore[no-untyped-call]
        self._transfer: str | None = None
        self._aborted = False

    def _refuse(self, code: int, index: int = 0, subindex: int = 0) -> None:
        self._index, self._subindex = index, subindex
        self.abort(code)

    def abort(self, abort_code: int = 0x08000000) -> None:
        """Send an SDO abort for the current request and end the transfer."""
        self._transfer = None
        self._buffer = None
        self._aborted = True
        if self._index is None:
            self._index, self._subindex = 0, 0
        super().abort(abort_code)  # type: ignore[no-untyped-call]

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Serve one SDO request (the caller ensures the node may answer SDOs)."""
        if len(data) != 8:
            self._refuse(_ABORT_COMMAND)
            return
        command = data[0]
        ccs = command & 0xE0
        index = int.from_bytes(data[1:3], "little")
        subindex = data[3]
        if ccs == _CCS_ABORT:
            self._transfer = None
            self._buffer = None
            return
        if ccs in (_CCS_BLOCK_UPLOAD, _CCS_BLOCK_DOWNLOAD):
            self._refuse(_ABORT_COMMAND, index, subindex)
            return
        if ccs in (_CCS_INITIATE_UPLOAD, _CCS_INITIATE_DOWNLOAD):
            self._transfer = None
            self._buffer = None
            self._index, self._subindex = index, subindex
            segmented = ccs == _CCS_INITIATE_DOWNLOAD and not command & _SDO_EXPEDITED
            if segmented and not self._start_download(command, data, index, subindex):
                return
        elif ccs == _CCS_UPLOAD_SEGMENT:
            if self._transfer != "upload":
                self._refuse(_ABORT_COMMAND)
                return
        elif ccs == _CCS_DOWNLOAD_SEGMENT:
            if self._transfer != "download":
                self._refuse(_ABORT_COMMAND)
                return
        else:
            self._refuse(_ABORT_COMMAND)
            return
        self._aborted = False
        super().on_request(can_id, data, timestamp)  # type: ignore[no-untyped-call]
        self._after(ccs, command)

    def _start_download(self, command: int, data: bytearray, index: int, subindex: int) -> bool:
        try:
            obj = self._node._find_object(index, subindex)
        except SdoAbortedError as err:
            self.abort(err.code)
            return False
        if not obj.writable:
            self.abort(_ABORT_WRITE_READ_ONLY)
            return False
        if command & _SDO_SIZE_SPECIFIED and obj.data_type in objectdictionary.NUMBER_TYPES:
            size = int.from_bytes(data[4:8], "little")
            if 8 * size != len(obj):
                self.abort(_ABORT_LENGTH_TOO_HIGH if 8 * size > len(obj) else _ABORT_LENGTH_TOO_LOW)
                return False
        return True

    def _after(self, ccs: int, command: int) -> None:
        """Track the segmented transfer in progress after a request was served."""
        if self._aborted:
            self._transfer = None
        elif ccs == _CCS_INITIATE_UPLOAD:
            self._transfer = "upload" if self._buffer else None
        elif ccs == _CCS_INITIATE_DOWNLOAD:
            self._transfer = None if command & _SDO_EXPEDITED else "download"
        else:
            upload_done = ccs == _CCS_UPLOAD_SEGMENT and not self._buffer
            download_done = ccs == _CCS_DOWNLOAD_SEGMENT and command & _SDO_ENDS_SEGMENTS
            if upload_done or download_done:
                self._transfer = None
