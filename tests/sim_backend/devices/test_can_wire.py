"""The CAN wire's frame arithmetic and its one-frame-at-a-time occupancy."""

from __future__ import annotations

import time

import pytest

from herdsman.sim_backend.devices.can_wire import CanWire, frame_time_s
from herdsman.sim_backend.devices.pacing import wait_until


def test_frame_time_counts_worst_case_stuffing() -> None:
    # 8 data bytes: 111 bits + 24 stuff bits; a remote frame has no data field.
    assert frame_time_s(8, 1_000_000) == pytest.approx(135e-6)
    assert frame_time_s(0, 125_000) == pytest.approx((47 + 8) / 125_000)


def test_frames_sent_together_arrive_one_after_another() -> None:
    wire = CanWire(10_000)
    start_s = time.perf_counter() + 10.0  # well ahead: the wire is free then
    first_s = wire.transmit(8, not_before_s=start_s)
    second_s = wire.transmit(2, not_before_s=start_s)
    assert first_s == pytest.approx(start_s + frame_time_s(8, 10_000))
    assert second_s == pytest.approx(first_s + frame_time_s(2, 10_000))
    assert wire.frames == 2
    assert wire.busy_s == pytest.approx(frame_time_s(8, 10_000) + frame_time_s(2, 10_000))


def test_a_frame_on_a_free_wire_starts_now() -> None:
    wire = CanWire(1_000_000)
    before_s = time.perf_counter()
    arrival_s = wire.transmit(8)
    assert arrival_s >= before_s + frame_time_s(8, 1_000_000)


def test_a_bit_rate_must_be_positive() -> None:
    with pytest.raises(ValueError, match="bit rate"):
        CanWire(0)


def test_wait_until_never_returns_early() -> None:
    deadline_s = time.perf_counter() + 0.003
    wait_until(deadline_s)
    assert time.perf_counter() >= deadline_s
