"""The ODrive driver against both kinds of axis: the project's emulator and the double.

The double (:mod:`tests.doubles.odrive.axis`) is written from the ODrive CAN Simple
documentation only; a scenario that passes on one and fails on the other is a bug in one
of them.
"""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.drivers.errors import DeviceMismatchError
from herdsman.drivers.odrive.protocol import AxisState
from tests.drivers.odrive.devices import KINDS, odrive_rig

WHEEL_RAD_S = 3.0


@pytest.fixture(params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    """Which kind of axis: the emulator or the double."""
    return str(request.param)


def test_open_reads_the_firmware_and_a_velocity_round_trip(kind: str) -> None:
    with odrive_rig(kind) as rig:
        assert [rig.bus.firmware_version(slot) for slot in (0, 1)] == [(0, 6, 11)] * 2
        rig.run(1.0, WHEEL_RAD_S)
        sample = rig.bus.read(rig.now_s)
        assert sample.ok.all()
        assert sample.fault == ("", "")
        np.testing.assert_allclose(sample.velocity_rad_s, WHEEL_RAD_S, rtol=0.02)
        assert rig.velocity_rad_s(1) == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_stop_leaves_every_axis_idle(kind: str) -> None:
    with odrive_rig(kind) as rig:
        rig.run(0.3, WHEEL_RAD_S)
        assert rig.bus.stop() in (None, {})
        rig.stall(0.5)
        for node in (1, 2):
            assert not rig.closed_loop(node)
            assert abs(rig.velocity_rad_s(node)) < 0.05
        rig.bus.read(rig.now_s)
        assert rig.bus.axis_state(0) is AxisState.IDLE


def test_a_lost_axis_is_faulted_and_comes_back_after_re_arm(kind: str) -> None:
    with odrive_rig(kind) as rig:
        rig.run(0.2, WHEEL_RAD_S)
        rig.silence(2)
        rig.run(0.3, WHEEL_RAD_S)
        sample = rig.bus.read(rig.now_s)
        assert not sample.ok[1]
        assert "no heartbeat from node 2" in sample.fault[1]
        assert sample.ok[0]
        assert not sample.fault[0]
        rig.silence(2, False)
        rig.stall(0.05)
        rig.bus.read(rig.now_s)
        rig.bus.rearm(np.array([1]), rig.now_s)
        rig.run(0.5, WHEEL_RAD_S)
        assert rig.bus.read(rig.now_s).fault == ("", "")
        assert rig.velocity_rad_s(2) == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_a_rebooted_axis_is_faulted_and_comes_back_after_re_arm(kind: str) -> None:
    with odrive_rig(kind) as rig:
        rig.run(0.3, WHEEL_RAD_S)
        rig.reboot(2)
        rig.run(0.3, WHEEL_RAD_S)
        fault = rig.bus.read(rig.now_s).fault[1]
        assert "left closed loop control" in fault
        rig.bus.rearm(np.array([1]), rig.now_s)
        rig.run(0.5, WHEEL_RAD_S)
        assert rig.bus.read(rig.now_s).fault == ("", "")
        assert rig.velocity_rad_s(2) == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_a_stall_past_the_axis_watchdog_disarms_it_until_re_armed(kind: str) -> None:
    with odrive_rig(kind, watchdog_s=0.1) as rig:
        rig.run(0.3, WHEEL_RAD_S)
        rig.stall(0.3)
        fault = rig.bus.read(rig.now_s).fault
        assert all("watchdog timer expired" in text for text in fault), fault
        rig.bus.rearm(np.array([0, 1]), rig.now_s)
        rig.run(0.5, WHEEL_RAD_S)
        assert rig.bus.read(rig.now_s).fault == ("", "")
        assert rig.velocity_rad_s(1) == pytest.approx(WHEEL_RAD_S, rel=0.02)


def test_a_firmware_0_5_axis_is_refused_at_open_not_misread() -> None:
    # Only the double can run 0.5.x: the emulator follows the 0.6.x table.
    with odrive_rig("double", firmware=(0, 5, 6), open_bus=False) as rig:
        with pytest.raises(DeviceMismatchError) as caught:
            rig.bus.open()
        text = str(caught.value)
        assert "bus 'can'" in text
        assert "node 1" in text
        assert "node 2" in text
        assert "does not answer Get_Version" in text
        assert "0.6.x" in text
