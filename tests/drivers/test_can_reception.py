"""Who receives a CAN driver's frames: the control thread, or the helper while it serves or idles.

:class:`~herdsman.drivers.can_reception.CanReception` on python-can's virtual bus: while
serving, the helper hands every frame over as it comes; when nobody has received for a
while, it drains the queue; while the control thread receives, the helper stays out; a
receive error is kept for the driver. Budgets are generous (a loaded machine may not run
the helper for a while); nothing here depends on the host being fast.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest

from herdsman.drivers.can_reception import CanReception

BUDGET_S = 10.0


class Sink:
    """What the helper dispatched, and from which thread."""

    def __init__(self) -> None:
        self.frames: list[int] = []
        self.threads: set[str] = set()
        self.arrived = threading.Event()

    def __call__(self, message: can.Message) -> None:
        self.frames.append(message.arbitration_id)
        self.threads.add(threading.current_thread().name)
        self.arrived.set()


@pytest.fixture
def channel() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    name = f"herdsman-reception-{id(object())}"
    driver_end = can.Bus(interface="virtual", channel=name)
    device_end = can.Bus(interface="virtual", channel=name)
    yield driver_end, device_end
    driver_end.shutdown()
    device_end.shutdown()


def _frame(arbitration_id: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=b"\x05", is_extended_id=False)


def _wait(predicate: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + BUDGET_S
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_while_serving_the_helper_hands_every_frame_over_as_it_comes(
    channel: tuple[can.BusABC, can.BusABC],
) -> None:
    driver_end, device_end = channel
    sink = Sink()
    reception = CanReception(sink, name="reception under test", idle_after_s=60.0)
    reception.start(driver_end)
    try:
        with reception.serving():
            for k in range(5):
                device_end.send(_frame(0x700 + k))
                # Each frame is taken while this thread waits (canopen's SDO client waits
                # like this), long before an idle drain would run.
                assert sink.arrived.wait(BUDGET_S)
                sink.arrived.clear()
        assert sink.frames == [0x700 + k for k in range(5)]
        assert sink.threads == {"reception under test"}
    finally:
        reception.stop()
    assert not reception.running


def test_when_nobody_receives_the_helper_drains_the_queue(
    channel: tuple[can.BusABC, can.BusABC],
) -> None:
    driver_end, device_end = channel
    sink = Sink()
    reception = CanReception(sink, name="reception under test", idle_after_s=0.05)
    reception.start(driver_end)
    try:
        for k in range(50):
            device_end.send(_frame(0x180 + k % 8))
        assert _wait(lambda: len(sink.frames) == 50)
        assert driver_end.recv(0.0) is None  # nothing left queued
    finally:
        reception.stop()


def test_the_helper_stays_out_while_the_control_thread_receives(
    channel: tuple[can.BusABC, can.BusABC],
) -> None:
    driver_end, device_end = channel
    sink = Sink()
    reception = CanReception(sink, name="reception under test", idle_after_s=0.01)
    reception.start(driver_end)
    try:
        with reception.receiving():
            device_end.send(_frame(0x181))
            time.sleep(0.2)  # many idle periods: the helper would drain if it could
            assert sink.frames == []
            message = driver_end.recv(0.0)
            assert message is not None
            assert message.arbitration_id == 0x181
    finally:
        reception.stop()


def test_a_receive_error_in_the_helper_is_kept_for_the_driver() -> None:
    class Failing:
        def recv(self, timeout: float | None = None) -> Any:
            raise can.CanOperationError("receive failed: controller error")

    reception = CanReception(Sink(), name="reception under test", idle_after_s=0.01)
    reception.start(Failing())
    try:
        assert _wait(lambda: reception.exception is not None)
    finally:
        reception.stop()
    with pytest.raises(can.CanOperationError, match="controller error"):
        reception.check()
    reception.check()  # taken once: nothing left to raise
