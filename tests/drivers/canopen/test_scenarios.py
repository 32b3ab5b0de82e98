"""The CANopen driver's scenarios against two devices: the project's emulator and a double.

Every scenario runs against :mod:`herdsman.sim_backend.devices.canopen` and against the
independent CiA 402 double in :mod:`tests.doubles.canopen.cia402` (canopen's LocalNode,
written from CiA 301 / CiA 402 only). A scenario that passes on one and fails on the other
is a bug in one of the three, to be settled by the standard.

Loop order as the plant runs it: read → compute → write → advance. A stall is a gap of
0.5 s (five times the RPDO deadline) in one of those phases, on the device clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig, HardwareConfig
from herdsman.drivers.bus import GoalKind, SlotSpec
from herdsman.drivers.canopen.bus import CanOpenBus
from herdsman.drivers.canopen.codec import EmcyMessage
from herdsman.drivers.errors import DeviceMismatchError, DeviceMissingError
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus
from tests.doubles.canopen.cia402 import Cia402DoubleBus

NODES = (1, 2)
PERIOD_S = 0.01
STALL_S = 0.5
WHEEL_RAD_S = 4.0
UNITS_PER_RAD = 65536 / (2 * np.pi)


class EmulatorRig:
    """The project's emulator behind the rig interface."""

    name = "emulator"

    def __init__(self, bus: BusConfig) -> None:
        robot = SimpleNamespace(motor_time_constant_s=0.02)
        devices = [
            SimpleNamespace(robot=robot, device=DeviceConfig(bus=bus.name, id=k)) for k in NODES
        ]
        self._time_s = [0.0]
        self.emulator = CanOpenEmulatedBus(bus, devices, clock=lambda: self._time_s[0])
        self.bus_config = self.emulator.bus_config

    def advance(self, until_s: float) -> None:
        self._time_s[0] = until_s
        self.emulator.advance(until_s)

    def state(self, node_id: int) -> str:
        return str(self.emulator.node(node_id).drive.state.value)

    def fault(self, node_id: int, code: int, register: int) -> None:
        self.emulator.emcy(node_id, code, register=register)

    def warn(self, node_id: int, code: int, register: int) -> None:
        self.emulator.node(node_id).send_emcy(EmcyMessage(code, register))

    def restart(self, node_id: int) -> None:
        self.emulator.restart(node_id)

    def mute_heartbeat(self, node_id: int) -> None:
        self.emulator.faults.no_heartbeat.add(node_id)

    def deadline_trips(self, node_id: int) -> int:
        return self.emulator.node(node_id).rpdo_deadline_trips

    def close(self) -> None:
        self.emulator.close()


class DoubleRig:
    """The independent double behind the rig interface."""

    name = "double"

    def __init__(self, bus: BusConfig) -> None:
        self.double = Cia402DoubleBus(NODES)
        # The double answers from canopen's Notifier thread: a generous reply budget.
        self.bus_config = bus.model_copy(update={"port": self.double.channel, "timeout_s": 0.2})

    def advance(self, until_s: float) -> None:
        self.double.advance(until_s)

    def state(self, node_id: int) -> str:
        return self.double.drive(node_id).state

    def fault(self, node_id: int, code: int, register: int) -> None:
        self.double.drive(node_id).fault(code, register)

    def warn(self, node_id: int, code: int, register: int) -> None:
        self.double.drive(node_id).warn(code, register)

    def restart(self, node_id: int) -> None:
        self.double.drive(node_id).reset_node()

    def mute_heartbeat(self, node_id: int) -> None:
        self.double.drive(node_id).heartbeat_muted = True

    def deadline_trips(self, node_id: int) -> int:
        return self.double.drive(node_id).deadline_trips

    def close(self) -> None:
        self.double.close()


Rig = EmulatorRig | DoubleRig
RIGS: dict[str, Callable[[BusConfig], Rig]] = {"emulator": EmulatorRig, "double": DoubleRig}


def _bus(**changes: Any) -> BusConfig:
    return BusConfig(name="can", protocol="canopen", port="unused", interface="virtual", **changes)


class Loop:
    """One driver on one rig, cycled as the plant does; its time is the rig's."""

    def __init__(self, driver: CanOpenBus, rig: Rig) -> None:
        self.driver = driver
        self.rig = rig
        self.time_s = 0.0
        self.samples: list[Any] = []
        self.kind = np.full(driver.n_slots, GoalKind.VELOCITY, dtype=np.int8)

    def goal(self) -> np.ndarray:
        return np.full(self.driver.n_slots, WHEEL_RAD_S)

    def _stall_once(self, driver: CanOpenBus, method: str, until_s: float) -> None:
        """The next call of ``driver.<method>`` first lets the device clock run to ``until_s``.

        The loop freezes inside a read (before its SYNC) or a write (before its RPDOs),
        after the call took its time sample.
        """
        original = getattr(driver, method)

        def late(*args: Any) -> Any:
            self.rig.advance(until_s)
            setattr(driver, method, original)
            return original(*args)

        setattr(driver, method, late)

    def cycles(self, seconds: float, *, stall: str | None = None) -> Any:
        """Cycles for ``seconds``; the first one stalls ``STALL_S`` in phase ``stall``."""
        driver, rig = self.driver, self.rig
        for k in range(round(seconds / PERIOD_S)):
            stalling = stall if k == 0 else None
            if stalling == "read":
                self._stall_once(driver, "_send_frame", self.time_s + STALL_S)
            sample = driver.read(self.time_s)
            self.samples.append(sample)
            if stalling == "read":
                self.time_s += STALL_S
            if stalling == "compute":
                self.time_s += STALL_S
                rig.advance(self.time_s)
            write_s = self.time_s
            if stalling == "write":
                self._stall_once(driver, "_send_rpdos", write_s + STALL_S)
            driver.write(self.kind, self.goal(), write_s)
            if stalling == "write":
                self.time_s += STALL_S
            if stalling == "advance":
                self.time_s += STALL_S
            self.time_s += PERIOD_S
            rig.advance(self.time_s)
        return self.samples[-1]


@pytest.fixture(params=sorted(RIGS))
def rig_name(request: pytest.FixtureRequest) -> str:
    return str(request.param)


def _open(
    rig_name: str,
    *,
    bus: BusConfig | None = None,
    settings: HardwareConfig | None = None,
    nodes: tuple[int, ...] = NODES,
) -> tuple[CanOpenBus, Rig]:
    rig = RIGS[rig_name](bus or _bus())
    slots = [
        SlotSpec(device_id=k, mode="velocity", model=None, min_firmware=None, label=f"node {k}")
        for k in nodes
    ]
    driver = CanOpenBus(rig.bus_config, slots, settings=settings or HardwareConfig())
    try:
        driver.open()
    except BaseException:
        driver.close()
        rig.close()
        raise
    return driver, rig


@pytest.fixture
def loop(rig_name: str) -> Iterator[Loop]:
    driver, rig = _open(rig_name)
    running = Loop(driver, rig)
    try:
        driver.read(0.0)
        driver.activate(0.0)
        yield running
    finally:
        driver.stop()
        driver.close()
        rig.close()


def _all_enabled(loop: Loop) -> bool:
    return all(loop.rig.state(k) == "OPERATION ENABLED" for k in NODES)


def test_open_activate_and_a_velocity_round_trip(loop: Loop) -> None:
    assert _all_enabled(loop)
    sample = loop.cycles(0.5)
    assert sample.ok.all()
    assert sample.fault == ("", "")
    np.testing.assert_allclose(sample.velocity_rad_s, WHEEL_RAD_S, rtol=0.02)
    assert loop.driver.drain_warnings() == []


# Torque off is READY TO SWITCH ON (shutdown); once the RPDOs stop, a drive whose deadline
# monitor runs in every state (CiA 301 does not tie it to the CiA 402 state) reacts with
# 0x6007 = 3, which from READY TO SWITCH ON is transition 7: power stage off either way.
_POWER_OFF = {"READY TO SWITCH ON", "SWITCH ON DISABLED"}


@pytest.mark.parametrize(
    ("stop", "stopped"), [("torque_off", _POWER_OFF), ("zero_goal", {"QUICK STOP ACTIVE"})]
)
def test_stop_is_shutdown_or_quick_stop(rig_name: str, stop: str, stopped: set[str]) -> None:
    driver, rig = _open(rig_name, settings=HardwareConfig(stop=stop))  # type: ignore[arg-type]
    loop = Loop(driver, rig)
    try:
        driver.read(0.0)
        driver.activate(0.0)
        loop.cycles(0.2)
        driver.stop()  # as an emergency stop does, from another state of the loop
        rig.advance(loop.time_s + 0.3)
        assert {rig.state(k) for k in NODES} <= stopped
        sample = driver.read(loop.time_s + 0.3)
        assert abs(sample.velocity_rad_s).max() < 0.1
    finally:
        driver.close()
        rig.close()


def test_an_absent_node_is_named(rig_name: str) -> None:
    with pytest.raises(DeviceMissingError, match=r"node 9: .*no boot-up"):
        _open(rig_name, nodes=(1, 9))


def test_heartbeat_loss_faults_the_drive(loop: Loop) -> None:
    loop.cycles(0.1)
    loop.rig.mute_heartbeat(2)
    sample = loop.cycles(0.3)
    assert sample.fault[0] == ""
    assert sample.fault[1].startswith("no heartbeat for 0.1")


def test_a_restarted_drive_is_faulted_and_rearm_reconfigures_it(loop: Loop) -> None:
    loop.cycles(0.1)
    loop.rig.restart(1)
    sample = loop.cycles(0.05)
    assert "drive restarted (boot-up message)" in sample.fault[0]
    assert sample.fault[1] == ""
    loop.driver.rearm(np.array([0]), loop.time_s)
    assert _all_enabled(loop)
    sample = loop.cycles(0.3)
    assert sample.fault == ("", "")
    np.testing.assert_allclose(sample.velocity_rad_s, WHEEL_RAD_S, rtol=0.02)


def test_an_emcy_with_fault_is_latched_and_rearm_clears_it(loop: Loop) -> None:
    loop.cycles(0.1)
    loop.rig.fault(2, 0x2310, 0x03)
    sample = loop.cycles(0.05)
    assert sample.fault[1] == (
        "EMCY 0x2310 (continuous over-current (output side)), error register 0x03"
    )
    loop.driver.rearm(np.array([1]), loop.time_s)
    assert _all_enabled(loop)
    assert loop.cycles(0.2).fault == ("", "")


@pytest.mark.parametrize("code", [0x8120, 0xFF01])
def test_an_emcy_from_a_drive_that_stays_enabled_is_a_warning(loop: Loop, code: int) -> None:
    loop.cycles(0.1)
    loop.rig.warn(1, code, 0x11 if code == 0x8120 else 0x80)
    sample = loop.cycles(0.1)
    assert sample.fault == ("", "")
    assert _all_enabled(loop)
    warnings = loop.driver.drain_warnings()
    assert any(slot == 0 and f"EMCY 0x{code:04X}" in text for slot, text in warnings), warnings
    np.testing.assert_allclose(sample.velocity_rad_s, WHEEL_RAD_S, rtol=0.02)


@pytest.mark.parametrize(("action", "faulted"), [("fault", True), ("ignore", False)])
def test_the_emcy_table_overrides_the_drive_state(
    rig_name: str, action: str, faulted: bool
) -> None:
    driver, rig = _open(rig_name, bus=_bus(emcy={"0x8100-0x81FF": action}))
    loop = Loop(driver, rig)
    try:
        driver.read(0.0)
        driver.activate(0.0)
        loop.cycles(0.1)
        rig.warn(1, 0x8120, 0x11)
        sample = loop.cycles(0.1)
        assert bool(sample.fault[0]) is faulted
        if faulted:
            assert sample.fault[0].startswith("EMCY 0x8120 (CAN in error passive mode)")
        else:
            assert not any("0x8120" in text for _, text in driver.drain_warnings())
    finally:
        driver.stop()
        driver.close()
        rig.close()


@pytest.mark.parametrize("phase", ["read", "compute", "write", "advance"])
def test_a_stall_at_any_phase_is_the_drivers_own_and_recovers_by_itself(
    loop: Loop, phase: str
) -> None:
    loop.cycles(0.2)
    loop.cycles(0.3, stall=phase)
    # The drives really reacted: RPDO timeout, quick stop (0x6007 = 3) …
    assert [loop.rig.deadline_trips(k) for k in NODES] == [1, 1]
    # … and the driver knows the gap was its own: no fault, the next RPDO re-enabled them.
    assert all(sample.fault == ("", "") for sample in loop.samples), [
        s.fault for s in loop.samples if any(s.fault)
    ]
    assert _all_enabled(loop)
    assert loop.driver.watchdog_rearms == 1
    warnings = loop.driver.drain_warnings()
    assert {slot for slot, text in warnings if "EMCY 0x8250" in text} == {0, 1}, warnings
    assert all("sent no command for" in text for _, text in warnings if "0x8250" in text)
    np.testing.assert_allclose(loop.samples[-1].velocity_rad_s, WHEEL_RAD_S, rtol=0.02)


def test_a_node_without_boot_up_is_a_warning_or_refused_when_the_bus_requires_it() -> None:
    # Only the double can be made to skip its boot-up message.
    driver, rig = _open("double", nodes=(1,))
    driver.close()
    rig.close()
    for require in (False, True):
        rig = DoubleRig(_bus(require_boot_up=require))
        rig.double.drive(2).sends_boot_up = False
        slots = [
            SlotSpec(device_id=k, mode="velocity", model=None, min_firmware=None, label=f"n{k}")
            for k in NODES
        ]
        driver = CanOpenBus(rig.bus_config, slots, settings=HardwareConfig())
        try:
            if require:
                with pytest.raises(DeviceMismatchError, match=r"n2: answered SDO but sent no "):
                    driver.open()
            else:
                driver.open()
                warnings = driver.drain_warnings()
                assert [slot for slot, text in warnings if "no boot-up message" in text] == [1]
        finally:
            driver.close()
            rig.close()
