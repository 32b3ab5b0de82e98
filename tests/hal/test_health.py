"""RobotHealth: the per-robot health records every plant keeps."""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal.health import HealthEvent, RobotHealth
from herdsman.controller.hal.types import Health


def test_starts_ok_with_no_reasons_and_no_events() -> None:
    health = RobotHealth(3)
    assert len(health) == 3
    assert np.all(health.codes == Health.OK)
    assert health.reasons == ("", "", "")
    assert health.n_faulted == 0
    assert health.drain_events() == []


def test_a_fault_is_latched_with_its_first_reason_and_time() -> None:
    health = RobotHealth(2)
    assert health.fault(1, "overheating", 1.5)
    assert not health.fault(1, "overload", 2.0)
    assert health.is_faulted(1)
    assert not health.is_faulted(0)
    assert health.reasons == ("", "overheating")
    assert health.fault_time_s[1] == 1.5
    assert health.n_faulted == 1
    assert health.faulted.tolist() == [False, True]
    assert health.drain_events() == [
        HealthEvent(robot_index=1, health=Health.FAULT, reason="overheating", time_s=1.5)
    ]


def test_a_fault_needs_a_reason() -> None:
    with pytest.raises(ValueError, match="reason"):
        RobotHealth(1).fault(0, "", 0.0)


def test_mark_ok_moves_the_last_good_time_of_robots_not_faulted_only() -> None:
    health = RobotHealth(3)
    health.fault(2, "gone", 0.5)
    health.mark_ok(np.array([True, False, True]), 1.0)
    assert health.last_good_s.tolist() == [1.0, 0.0, 0.0]
    assert health.codes.tolist() == [Health.OK, Health.OK, Health.FAULT]


def test_stale_keeps_the_last_good_time_and_recovers_with_events_on_changes_only() -> None:
    health = RobotHealth(2)
    health.mark_ok(np.array([True, True]), 1.0)
    health.drain_events()
    health.mark_stale(0, "joint a: no reply", 1.1)
    health.mark_stale(0, "joint a: no reply", 1.2)
    assert health.codes[0] == Health.STALE
    assert health.reasons[0] == "joint a: no reply"
    assert health.last_good_s[0] == 1.0
    health.mark_ok(np.array([True, True]), 1.3)
    assert health.reasons == ("", "")
    assert [(e.health, e.time_s) for e in health.drain_events()] == [
        (Health.STALE, 1.1),
        (Health.OK, 1.3),
    ]


def test_a_faulted_robot_is_never_marked_stale() -> None:
    health = RobotHealth(1)
    health.fault(0, "e-stop", 0.0)
    health.mark_stale(0, "no reply", 0.1)
    assert health.codes[0] == Health.FAULT
    assert health.reasons == ("e-stop",)


def test_clear_makes_a_faulted_robot_ok_and_does_nothing_to_others() -> None:
    health = RobotHealth(2)
    health.fault(0, "x", 0.0)
    assert health.clear(0, 1.0)
    assert not health.clear(1, 1.0)
    assert health.codes.tolist() == [Health.OK, Health.OK]
    assert health.reasons == ("", "")
    assert health.n_faulted == 0
    events = health.drain_events()
    assert events[-1] == HealthEvent(robot_index=0, health=Health.OK, reason="", time_s=1.0)


def test_simulated_plants_stamp_the_last_good_time_at_the_fault() -> None:
    health = RobotHealth(1, last_good_at_fault=True)
    health.mark_ok(np.array([True]), 1.0)
    health.fault(0, "fell over", 1.25)
    assert health.last_good_s[0] == 1.25


def test_a_snapshot_is_a_copy_and_the_reasons_tuple_is_reused_until_a_change() -> None:
    health = RobotHealth(2)
    before = health.reasons
    health.mark_ok(np.array([True, True]), 0.5)
    assert health.reasons is before
    snapshot = health.snapshot()
    health.fault(0, "x", 1.0)
    assert snapshot.health.tolist() == [Health.OK, Health.OK]
    assert snapshot.last_good_time_s.tolist() == [0.5, 0.5]
    assert snapshot.health_reason == ("", "")


def test_the_event_log_is_bounded() -> None:
    health = RobotHealth(1)
    for k in range(3000):
        health.mark_stale(0, "no reply", float(k))
        health.mark_ok(np.array([True]), float(k))
    events = health.drain_events()
    assert 0 < len(events) <= 1024
    assert events[-1].time_s == 2999.0


def test_a_warning_is_an_event_that_changes_neither_code_nor_reason() -> None:
    health = RobotHealth(2)
    health.mark_stale(1, "no reply", 0.5)
    health.drain_events()
    health.warn(0, "EMCY 0x8120 (CAN in error passive mode)", 1.0)
    health.warn(1, "EMCY 0xFF01 (device specific)", 1.5)
    assert health.codes.tolist() == [Health.OK, Health.STALE]
    assert health.reasons == ("", "no reply")
    assert health.last_good_s.tolist() == [0.0, 0.0]
    assert health.drain_events() == [
        HealthEvent(
            robot_index=0,
            health=Health.OK,
            reason="EMCY 0x8120 (CAN in error passive mode)",
            time_s=1.0,
            warning=True,
        ),
        HealthEvent(
            robot_index=1,
            health=Health.STALE,
            reason="EMCY 0xFF01 (device specific)",
            time_s=1.5,
            warning=True,
        ),
    ]
    with pytest.raises(ValueError, match="reason"):
        health.warn(0, "", 2.0)
