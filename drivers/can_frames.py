"""Prebuilt CAN frames whose data a driver rewrites every cycle.

A cycle of a CAN driver sends the same frames again and again (one RPDO or setpoint per
drive): each is built once as a ``can.Message`` with a :class:`FrameData` buffer, and a
cycle only packs new data into it before ``send``. Interfaces copy or serialise a frame
inside ``send``, so reusing the message is safe.
"""

from __future__ import annotations

from typing import Any

__all__ = ["FrameData"]


class FrameData(bytearray):
    """The data buffer of a prebuilt frame; its deep copy is a plain ``bytearray`` copy.

    python-can's virtual interface (tests and ``--emulate``) deep-copies every frame it
    sends, once per receiver, and ``copy.deepcopy`` of a ``bytearray`` takes the generic
    ``__reduce_ex__`` path, which costs more than the rest of the send. Interfaces to real
    hardware serialise the data in ``send`` and never copy it: nothing changes there.
    """

    def __deepcopy__(self, memo: dict[int, Any]) -> bytearray:
        return bytearray(self)
