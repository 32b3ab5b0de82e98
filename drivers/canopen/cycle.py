"""The CANopen cycle's PDOs: goals into RPDO frames, the TPDOs of one SYNC into SI values.

What :class:`~herdsman.drivers.canopen.bus.CanOpenBus` does with every drive every cycle,
as whole-cycle steps rather than per-frame callbacks:

* :meth:`PdoCycle.goal_units`: SI goals of every drive → device units, clamped, in one pass;
  the RPDO frames are built once (:meth:`PdoCycle.build`) and only their data is packed
  again each cycle;
* :meth:`PdoCycle.receive_tpdos`: the driver's own thread takes what arrived since the last
  read (late TPDOs are dropped, anything else goes to canopen's listeners), then, after
  its SYNC, every frame until both TPDOs of every expected drive are in or the reply budget
  is spent: one table lookup and one store per TPDO, no lock, no callback;
* :meth:`PdoCycle.decode`: the cycle's TPDOs unpacked at once (one ``struct`` for the whole
  bus when every drive maps the same objects, else drive by drive), each frame's length
  checked first, so a malformed TPDO is never a value;
* :meth:`PdoCycle.positions`: position actual (INT32) unwrapped and scaled.

Units: position units and velocity units (position units per second) per the feed
constant 0x6092; torque in per-mille of the rated torque 0x6076.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any, Final

import can
import numpy as np
from canopen.objectdictionary import ObjectDictionary

from herdsman.controller.hal.types import FloatArray, Int8Array
from herdsman.drivers.bus import GoalKind
from herdsman.drivers.can_frames import FrameData
from herdsman.drivers.canopen.codec import PdoLayout
from herdsman.drivers.canopen.eds import pdo_entry
from herdsman.drivers.canopen.objects import COB, Obj, OperationMode
from herdsman.drivers.canopen.setup import DriveInfo

__all__ = ["GOAL_KIND", "TARGET_OBJECT", "CycleFrames", "PdoCycle", "wrap32"]

_TAU: Final = 2.0 * math.pi
_INT32: Final = 2**31
TARGET_OBJECT: Final = {
    OperationMode.PROFILE_VELOCITY: Obj.TARGET_VELOCITY,
    OperationMode.PROFILE_POSITION: Obj.TARGET_POSITION,
    OperationMode.PROFILE_TORQUE: Obj.TARGET_TORQUE,
}
"""The object RPDO1 carries after the controlword, per mode of operation."""
GOAL_KIND: Final = {
    OperationMode.PROFILE_VELOCITY: GoalKind.VELOCITY,
    OperationMode.PROFILE_POSITION: GoalKind.POSITION,
    OperationMode.PROFILE_TORQUE: GoalKind.EFFORT,
}
"""The goal kind a drive takes, per mode of operation."""

CycleFrames = list[Any]
"""The TPDO data of one cycle: ``2 × slot + number`` → data bytes, or ``None``."""


def wrap32(value: int) -> int:
    """An integer taken modulo 2³² into INT32's range."""
    return (value + _INT32) % (2 * _INT32) - _INT32


class PdoCycle:
    """The RPDO and TPDO frames of the drives on one bus, and their units.

    Args:
        node_ids: The drives' node ids, in slot order.
        modes: Their modes of operation.

    Attributes:
        rpdo: Per slot, RPDO1's layout (controlword, target).
        rpdo_frames: Per slot, RPDO1's prebuilt frame.
        rpdo_pack: Per slot, ``pack(buffer, 0, controlword, target)`` of RPDO1's layout
            (``struct.error`` for a value that does not fit).
        tpdo_layouts: Per slot, the layouts of TPDO1 (statusword, position actual) and
            TPDO2 (velocity actual, torque actual).
        position_units: Per slot, the unwrapped position in position units.
        last_raw_position: Per slot, the last raw position actual (``None``: none since
            the drive was configured).
        last_position_rad: Per slot, the last position read, rad (the stop goal of a
            position drive).
        bad_frames: TPDOs that did not decode (wrong length).
    """

    def __init__(self, node_ids: Sequence[int], modes: Sequence[OperationMode]) -> None:
        n = len(node_ids)
        self._ids = list(node_ids)
        self._modes = list(modes)
        self.rpdo: list[PdoLayout] = []
        self.rpdo_frames: list[can.Message] = []
        self.rpdo_pack: list[Callable[..., None]] = []
        self.tpdo_layouts: list[tuple[PdoLayout, PdoLayout]] = []
        self.position_units = [0.0] * n
        self.last_raw_position: list[int | None] = [None] * n
        self.last_position_rad = [0.0] * n
        self.bad_frames = 0
        # COB-ID → 2 × slot + TPDO number (0 or 1).
        self._tpdo_index: dict[int, int] = {}
        self._lengths: list[int] = []
        self._whole_cycle: struct.Struct | None = None

    # -- built at open -------------------------------------------------------------------------

    def build(self, ods: Sequence[ObjectDictionary]) -> None:
        """The layouts and prebuilt frames from each drive's object dictionary."""
        self.rpdo = []
        self.rpdo_frames = []
        self.rpdo_pack = []
        self.tpdo_layouts = []
        self._tpdo_index = {}
        for slot, od in enumerate(ods):
            node_id = self._ids[slot]
            target = pdo_entry(od, TARGET_OBJECT[self._modes[slot]])
            rpdo = PdoLayout([pdo_entry(od, Obj.CONTROLWORD), target])
            self.rpdo.append(rpdo)
            self.rpdo_pack.append(struct.Struct(rpdo.format).pack_into)
            self.rpdo_frames.append(
                can.Message(
                    arbitration_id=COB.RPDO1 + node_id,
                    data=FrameData(rpdo.size),
                    is_extended_id=False,
                )
            )
            self.tpdo_layouts.append(
                (
                    PdoLayout([pdo_entry(od, Obj.STATUSWORD), pdo_entry(od, Obj.POSITION_ACTUAL)]),
                    PdoLayout(
                        [pdo_entry(od, Obj.VELOCITY_ACTUAL), pdo_entry(od, Obj.TORQUE_ACTUAL)]
                    ),
                )
            )
            self._tpdo_index[COB.TPDO1 + node_id] = 2 * slot
            self._tpdo_index[COB.TPDO2 + node_id] = 2 * slot + 1
        self._lengths = [layout.size for pair in self.tpdo_layouts for layout in pair]
        # Every drive mapping the same objects (the usual bus): one struct unpacks the
        # whole cycle's TPDO data, joined.
        formats = {tuple(layout.format for layout in pair) for pair in self.tpdo_layouts}
        self._whole_cycle = None
        if len(formats) == 1:
            first, second = formats.pop()
            self._whole_cycle = struct.Struct(
                "<" + (first.lstrip("<") + second.lstrip("<")) * len(self.tpdo_layouts)
            )

    def is_tpdo(self, cob_id: int) -> bool:
        """Whether ``cob_id`` is one of the drives' TPDOs."""
        return cob_id in self._tpdo_index

    def scale(self, infos: Sequence[DriveInfo]) -> None:
        """Unit conversions and goal limits from what the drives reported at boot."""
        rad_per_unit = np.array([_TAU / info.feed_units_per_rev for info in infos])
        n_m_per_permille = np.array([info.rated_torque_n_m / 1000.0 for info in infos])
        modes = self._modes
        self.goal_kind = np.array([GOAL_KIND[m] for m in modes], dtype=np.int8)
        self.is_position = np.array([m == OperationMode.PROFILE_POSITION for m in modes])
        is_torque = np.array([m == OperationMode.PROFILE_TORQUE for m in modes])
        velocity_limit = np.array([float(info.max_velocity_units) for info in infos])
        torque_limit = np.array([float(info.max_torque_permille) for info in infos])
        self.goal_high = np.where(
            is_torque,
            np.minimum(torque_limit, 32767.0),
            np.where(self.is_position, float(_INT32 - 1), np.minimum(velocity_limit, _INT32 - 1)),
        )
        self.goal_low = -self.goal_high
        self.units_per_goal = np.where(is_torque, 1.0 / n_m_per_permille, 1.0 / rad_per_unit)
        # The same as Python floats and bools, for the per-slot loops of the cycle.
        self.rad_per_unit: list[float] = rad_per_unit.tolist()
        self.n_m_per_permille: list[float] = n_m_per_permille.tolist()
        self._goal_kind_list: list[int] = self.goal_kind.tolist()
        self.is_position_list: list[bool] = self.is_position.tolist()
        self._units_per_goal_list: list[float] = self.units_per_goal.tolist()
        self._goal_low_list: list[float] = self.goal_low.tolist()
        self._goal_high_list: list[float] = self.goal_high.tolist()

    # -- write -----------------------------------------------------------------------------------

    def goal_units(self, kind: Int8Array, goal: FloatArray) -> list[int]:
        """SI goals → device units, clamped.

        A wrong kind or a non-finite goal is the stop goal (zero velocity or torque, the
        last measured position). One Python loop: cheaper than numpy's per-call overhead at
        6-24 drives, and the same values (clamped first, so rounding never sees an
        overflow; the limits are whole numbers, so clamp-then-round equals round-then-clamp;
        ``round`` rounds half to even like ``np.rint``).
        """
        isfinite = math.isfinite
        units: list[int] = []
        for k, g, want, position, last, scale, low, high in zip(
            np.asarray(kind).tolist(),
            np.asarray(goal).tolist(),
            self._goal_kind_list,
            self.is_position_list,
            self.last_position_rad,
            self._units_per_goal_list,
            self._goal_low_list,
            self._goal_high_list,
            strict=True,
        ):
            if k == want and isfinite(g):
                target = g
            elif position:
                target = last
            else:
                target = 0.0
            units.append(round(min(max(target * scale, low), high)))
        return units

    # -- read ------------------------------------------------------------------------------------

    def receive_tpdos(
        self,
        bus: can.BusABC,
        expected: Sequence[bool],
        *,
        send_sync: Callable[[], bool],
        other: Callable[[can.Message], None],
        budget_s: float,
    ) -> CycleFrames:
        """One cycle's TPDOs, received in the calling thread (see the module docstring).

        Args:
            bus: The channel (the caller is its one receiver meanwhile).
            expected: Per slot, whether both its TPDOs are waited for.
            send_sync: Sends the SYNC; ``False`` if it could not go out (nothing to wait
                for then).
            other: Where every frame that is not a TPDO goes (canopen's listeners).
            budget_s: How long to wait for the TPDOs after the SYNC.

        Returns:
            The TPDO data, ``2 × slot + number`` → bytes (``None``: not received).

        Raises:
            can.CanError: the channel failed while receiving.
        """
        index_of = self._tpdo_index.get
        recv = bus.recv
        # What came since the last read: heartbeats, EMCYs, SDO leftovers, and TPDOs too
        # late for their SYNC (never a value). A channel that fails here is reported by
        # the SYNC's send if that fails too (the first thing the cycle needs), else here.
        failed: BaseException | None = None
        try:
            while (message := recv(0.0)) is not None:
                if (
                    message.is_error_frame
                    or message.is_remote_frame
                    or index_of(message.arbitration_id) is None
                ):
                    other(message)
        except (can.CanError, OSError) as err:
            failed = err
        frames: CycleFrames = [None] * (2 * len(expected))
        pending = 2 * sum(expected)
        sent = send_sync()
        if failed is not None:
            raise failed
        if not sent:
            return frames
        deadline_s = time.monotonic() + budget_s
        timeout_s = 0.0
        while pending > 0:
            message = recv(timeout_s)
            if message is None:
                timeout_s = deadline_s - time.monotonic()
                if timeout_s <= 0.0:
                    break
                continue
            index = index_of(message.arbitration_id)
            if index is None or message.is_error_frame or message.is_remote_frame:
                other(message)
                continue
            if frames[index] is None and expected[index >> 1]:
                pending -= 1
            frames[index] = message.data
        return frames

    def decode(
        self, frames: CycleFrames, configured: Sequence[bool]
    ) -> tuple[list[bool], list[int | None], list[int], list[int], list[int]]:
        """The values of a cycle's TPDOs; a drive with a missing or malformed one is not ok.

        Returns:
            ``ok``, statuswords (``None`` where not ok), position units, velocity units and
            torque per-mille (0 where not ok), per slot.
        """
        n = len(configured)
        whole = self._whole_cycle
        if (
            whole is not None
            and None not in frames
            and all(configured)
            and list(map(len, frames)) == self._lengths
        ):
            values = whole.unpack(b"".join(frames))
            return (
                [True] * n,
                list(values[0::4]),
                list(values[1::4]),
                list(values[2::4]),
                list(values[3::4]),
            )
        ok = [False] * n
        statuswords: list[int | None] = [None] * n
        position_units = [0] * n
        velocity_units = [0] * n
        torque_permille = [0] * n
        for slot in range(n):
            first, second = frames[2 * slot], frames[2 * slot + 1]
            if first is None or second is None or not configured[slot]:
                continue
            layouts = self.tpdo_layouts[slot]
            if len(first) != layouts[0].size or len(second) != layouts[1].size:
                self.bad_frames += 1
                continue
            statusword, position_units[slot] = layouts[0].unpack(first)
            velocity_units[slot], torque_permille[slot] = layouts[1].unpack(second)
            ok[slot] = True
            statuswords[slot] = int(statusword)
        return ok, statuswords, position_units, velocity_units, torque_permille

    def positions(self, raw_units: Sequence[int], ok: Sequence[bool]) -> list[float]:
        """Position actual (INT32) unwrapped, so a long run never jumps by 2³² units; rad.

        A drive that is ok this cycle also gets its :attr:`last_position_rad`; the others
        keep their unwrapped position.
        """
        units = self.position_units
        last_raw = self.last_raw_position
        for slot, fresh in enumerate(ok):
            if not fresh:
                continue
            value = raw_units[slot]
            last = last_raw[slot]
            if last is None:
                units[slot] = float(value)
            else:
                units[slot] += (value - last + _INT32) % (2 * _INT32) - _INT32  # wrap32
            last_raw[slot] = value
        position = [u * r for u, r in zip(units, self.rad_per_unit, strict=True)]
        last_position_rad = self.last_position_rad
        for slot, fresh in enumerate(ok):
            if fresh:
                last_position_rad[slot] = position[slot]
        return position
