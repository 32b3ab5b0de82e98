"""A python-can bus that replays what an emulator sent, to measure a CAN driver's CPU alone.

The emulator-based figures of ``bus_canopen`` and ``bus_odrive`` run the driver on
python-can's virtual interface, whose ``send`` deep-copies every frame into every other
endpoint's queue, next to the emulator's own work (taken out by subtraction). This module
gives a second, cleaner figure:

1. *Record*: the driver runs against its emulator through :class:`ReplayingCanBus`, which
   passes everything to the real virtual endpoint and keeps, per cycle, the frames the
   emulator put into the driver's receive queue, split by when they were put: during the
   driver's ``read`` (the answer to its SYNC) or at any other time (cyclic frames and
   heartbeats, sent while the emulator advances).
2. *Replay*: the same bus no longer talks to the emulator. A frame the driver sends is
   serialised as python-can's SocketCAN interface serialises it (``struct can_frame``)
   and dropped (this kernel has no CAN, so there is no socket to write); the recorded
   answer frames of the cycle go into the receive queue when the driver sends the trigger
   frame (the SYNC), and :meth:`ReplayingCanBus.between` puts the cycle's other frames
   where the emulator's time step would. Every frame is received through python-can's
   ``BusABC.recv`` as a new ``can.Message``, as a real interface makes one.

So the replayed figure holds the driver and python-can's per-frame path (``BusABC.send``,
``BusABC.recv``, the Notifier if the driver uses one), and nothing of the emulator or the
virtual interface. :func:`transport_floor_s` is the same run's baseline: the same frames
sent and received through the same bus with no driver at all.
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import can
import numpy as np

__all__ = [
    "RecordedCycle",
    "ReplayingCanBus",
    "least_block_median",
    "other_threads_cpu_s",
    "record_then_replay",
    "replayed_driver_cpu_s",
    "transport_floor_s",
]

# python-can's SocketCAN interface: can_id (U32), data length, flags, two reserved bytes,
# then the data padded to 8 bytes (linux/can.h ``struct can_frame``).
_CAN_FRAME: Final = struct.Struct("=IBB2x8s")
_DRAIN_POLL_S: Final = 0.0002
_DRAIN_BUDGET_S: Final = 2.0

Frame = tuple[int, bytes, bool]
"""(arbitration id, data, remote frame) of one recorded frame."""


@dataclass
class RecordedCycle:
    """What the emulator sent the driver in one control cycle.

    Attributes:
        answer: Frames put while the driver was in ``read`` (the answer to its SYNC).
        between: Frames put at any other time (cyclic frames, heartbeats).
        sent: The frames the driver sent in the cycle, as it sent them.
    """

    answer: list[Frame] = field(default_factory=list)
    between: list[Frame] = field(default_factory=list)
    sent: list[can.Message] = field(default_factory=list)


class ReplayingCanBus(can.BusABC):
    """A python-can bus: a recorder in front of a virtual endpoint, then a replayer.

    Args:
        inner: The virtual endpoint the emulator talks to (used while recording).
        trigger_id: The arbitration id whose sending releases a cycle's answer frames
            (CANopen: the SYNC, 0x080), or ``None`` (every frame comes between reads).

    Attributes:
        recording: Whether frames still go to ``inner``.
        cycles: The recorded cycles.
        phase: Set by the benchmark: ``"setup"`` (open and activation: nothing is
            recorded), ``"read"`` while the driver reads, ``"other"`` otherwise.
    """

    def __init__(self, inner: can.BusABC, *, trigger_id: int | None) -> None:
        super().__init__(channel="replay")
        self.channel_info = "replaying bus"
        self._inner = inner
        self.trigger_id = trigger_id
        self.recording = True
        self.cycles: list[RecordedCycle] = []
        self.phase = "setup"
        self._current = RecordedCycle()
        self._replay_index = 0
        self._queue: queue.Queue[Frame] = queue.Queue()
        self._reader: threading.Thread | None = None
        self._taken = 0
        self._returned = 0
        self.frames_sent = 0
        inner_queue: Any = inner.queue  # type: ignore[attr-defined]
        put = inner_queue.put

        def recording_put(item: can.Message, *args: Any, **kwargs: Any) -> None:
            if self.recording and self.phase != "setup":
                frame = (item.arbitration_id, bytes(item.data), item.is_remote_frame)
                part = self._current.answer if self.phase == "read" else self._current.between
                part.append(frame)
            put(item, *args, **kwargs)

        inner_queue.put = recording_put

    # --- recording -----------------------------------------------------------------------

    def end_cycle(self) -> None:
        """Close the cycle being recorded (call after the driver's read)."""
        if self.recording:
            self.cycles.append(self._current)
            self._current = RecordedCycle()

    def start_replay(self) -> None:
        """Stop talking to the emulator; from now on the recorded cycles are replayed."""
        self.recording = False
        self._replay_index = 0
        if not self.cycles:
            raise RuntimeError("nothing recorded")

    # --- replay ----------------------------------------------------------------------------

    def between(self) -> None:
        """Put the next cycle's frames from between reads, then let a reader thread take them.

        Returns once a receiving thread of the driver (a Notifier), if any, has handled
        them all, as the emulators' ``advance`` does; a driver that receives in its own
        ``read`` finds them queued there.
        """
        cycle = self.cycles[self._replay_index % len(self.cycles)]
        for frame in cycle.between:
            self._put(frame)
        self._wait_handled()

    def _put(self, frame: Frame) -> None:
        self._queue.put(frame)

    def _wait_handled(self) -> None:
        deadline = time.monotonic() + _DRAIN_BUDGET_S
        while time.monotonic() < deadline:
            reader = self._reader
            if (
                reader is None
                or reader is threading.current_thread()
                or not reader.is_alive()
                or (self._queue.empty() and self._returned >= self._taken)
            ):
                return
            time.sleep(_DRAIN_POLL_S)

    # --- python-can ------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Record and forward (recording), or serialise and drop, releasing the answer."""
        if self.recording:
            if self.phase != "setup":
                self._current.sent.append(msg.__copy__())
            self._inner.send(msg, timeout)
            return
        data = bytes(msg.data)
        # What a real interface does with the frame before it writes it.
        _CAN_FRAME.pack(msg.arbitration_id, len(data), 0, data.ljust(8, b"\x00"))
        self.frames_sent += 1
        if msg.arbitration_id == self.trigger_id:
            cycle = self.cycles[self._replay_index % len(self.cycles)]
            for frame in cycle.answer:
                self._put(frame)

    def next_cycle(self) -> None:
        """Replay the next recorded cycle from now on (call after the driver's read)."""
        self._replay_index += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # Only the receiving thread writes these (no lock: the GIL keeps each store whole);
        # between() reads them to know when a Notifier has handled what it was given.
        self._reader = threading.current_thread()
        self._returned = self._taken
        if self.recording:
            return self._inner.recv(timeout), True
        try:
            if timeout is None:
                frame = self._queue.get()
            else:
                frame = self._queue.get(True, timeout) if timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None, False
        self._taken += 1
        arbitration_id, data, remote = frame
        message = can.Message(
            timestamp=time.time(),
            arbitration_id=arbitration_id,
            is_extended_id=False,
            is_remote_frame=remote,
            dlc=len(data),
            data=None if remote else data,
            channel="replay",
            is_rx=True,
            check=False,
        )
        return message, False

    @property
    def state(self) -> can.BusState:
        """Always error-active."""
        return can.BusState.ACTIVE

    def shutdown(self) -> None:
        """Release the recorder (the inner endpoint stays its owner's)."""
        super().shutdown()


def other_threads_cpu_s() -> float:
    """CPU seconds of every thread but the calling one (python-can Notifiers and the like)."""
    own = threading.get_ident()
    total = 0.0
    for thread in threading.enumerate():
        ident = thread.ident
        if ident is None or ident == own or not thread.is_alive():
            continue
        try:
            total += time.clock_gettime(time.pthread_getcpuclockid(ident))
        except (OSError, ProcessLookupError):
            continue  # it ended meanwhile
    return total


def replayed_driver_cpu_s(
    driver: Any,
    replay: ReplayingCanBus,
    *,
    kind: np.ndarray,
    goal: np.ndarray,
    period_s: float,
    start_s: float,
    cycles: int,
    check: Callable[[Any], bool],
    blocks: int = 3,
) -> float:
    """The driver's CPU per cycle against the replaying bus.

    Per cycle: ``write`` (timed), the between frames (not timed: the emulator's place),
    ``read`` (timed, with the answer to its SYNC); plus the CPU every other thread of the
    process (the driver's Notifier, if it has one) used meanwhile, per cycle. The cycles
    run in ``blocks`` blocks; the figure is the least block median (the machine is shared:
    the quietest stretch is the closest to the driver's own cost).
    """
    replay.start_replay()
    figures: list[float] = []
    per_block = max(1, cycles // blocks)
    k = 0
    for _ in range(blocks):
        samples: list[float] = []
        others_start = other_threads_cpu_s()
        for _ in range(per_block):
            k += 1
            now_s = start_s + k * period_s
            begin = time.thread_time()
            driver.write(kind, goal, now_s)
            written = time.thread_time()
            replay.between()
            read_start = time.thread_time()
            sample = driver.read(now_s)
            end = time.thread_time()
            replay.next_cycle()
            samples.append(written - begin + end - read_start)
            if not check(sample):
                raise RuntimeError(f"replayed cycle {k}: the driver saw no fresh values")
        others_s = (other_threads_cpu_s() - others_start) / per_block
        figures.append(float(np.median(samples)) + others_s)
    return min(figures)


def least_block_median(samples: Sequence[float], blocks: int = 3) -> float:
    """The least median over ``blocks`` consecutive blocks of ``samples``."""
    size = max(1, len(samples) // blocks)
    return min(
        float(np.median(samples[start : start + size]))
        for start in range(0, size * blocks, size)
        if samples[start : start + size]
    )


def transport_floor_s(
    recorded: Sequence[RecordedCycle], *, trigger_id: int | None, cycles: int
) -> float:
    """python-can's own cost of one cycle's frames: the same run's baseline.

    The frames a driver sent in each recorded cycle are sent through a fresh replaying bus
    (``BusABC.send``), and the frames it received are received through it
    (``BusABC.recv``), with no driver logic at all. The least of three block medians.
    """
    endpoint = can.Bus(interface="virtual", channel=f"herdsman-floor-{id(recorded)}")
    bus = ReplayingCanBus(endpoint, trigger_id=trigger_id)
    try:
        bus.cycles = list(recorded)
        bus.start_replay()
        samples: list[float] = []
        for k in range(cycles):
            cycle = recorded[k % len(recorded)]
            expected = len(cycle.answer) + len(cycle.between)
            for frame in cycle.between:
                bus._put(frame)  # the emulator's place, as in replayed_driver_cpu_s
            start = time.thread_time()
            for message in cycle.sent:
                bus.send(message)
            got = 0
            while got < expected and bus.recv(0.0) is not None:
                got += 1
            bus.next_cycle()
            samples.append(time.thread_time() - start)
            if got != expected:
                raise RuntimeError("the floor's bus lost frames")
        return least_block_median(samples)
    finally:
        bus.shutdown()
        endpoint.shutdown()


def record_then_replay(
    driver: Any,
    emulator: Any,
    clock_s: list[float],
    replay: ReplayingCanBus,
    *,
    n_axes: int,
    period_s: float,
    cycles: int,
    record_cycles: int = 60,
) -> tuple[float, float]:
    """Record ``record_cycles`` against the emulator, then time ``cycles`` replayed.

    The driver must be open and active on ``replay`` (with ``replay.phase = "setup"``).

    Returns:
        (driver CPU per cycle replayed, the transport floor per cycle), seconds.
    """
    from herdsman.drivers.bus import GoalKind

    kind = np.full(n_axes, GoalKind.VELOCITY, dtype=np.int8)
    goal = np.full(n_axes, 3.0)
    for k in range(1, record_cycles + 1):
        now_s = k * period_s
        replay.phase = "other"
        driver.write(kind, goal, now_s)
        clock_s[0] = now_s
        emulator.advance(now_s)
        replay.phase = "read"
        sample = driver.read(now_s)
        replay.phase = "other"
        replay.end_cycle()
        if not sample.ok.all():
            raise RuntimeError(f"recorded cycle {k}: axes without fresh values")
    driver_s = replayed_driver_cpu_s(
        driver,
        replay,
        kind=kind,
        goal=goal,
        period_s=period_s,
        start_s=record_cycles * period_s,
        cycles=cycles,
        check=lambda sample: bool(sample.ok.all()),
    )
    floor_s = transport_floor_s(replay.cycles, trigger_id=replay.trigger_id, cycles=cycles)
    return driver_s, floor_s
