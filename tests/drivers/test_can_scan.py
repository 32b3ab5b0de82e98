"""`herdsman scan --can`: CANopen nodes by SDO, ODrive axes by their heartbeats, on emulators."""

from __future__ import annotations

import threading

import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.drivers.can_scan import scan_can
from herdsman.service.cli import EXIT_BAD_INPUT, main
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus
from herdsman.sim_backend.devices.odrive.emulated import ODriveEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedDevice
from tests.contract.specs import diff_drive_robot


def _devices(ids: tuple[int, ...], model: str | None) -> list[EmulatedDevice]:
    robot = diff_drive_robot("cart")
    return [
        EmulatedDevice(
            robot=robot, joint="wheel_left", device=DeviceConfig(bus="can", id=i, model=model)
        )
        for i in ids
    ]


def test_canopen_scan_reports_each_drive_and_its_profile() -> None:
    bus = BusConfig(name="can", protocol="canopen", port="can0", interface="socketcan")
    emulator = CanOpenEmulatedBus(bus, _devices((3, 9), "herdsman_cia402"), clock=lambda: 0.0)
    try:
        channel = emulator.bus_config
        nodes = scan_can(channel.port, interface=str(channel.interface), listen_s=0.3)
    finally:
        emulator.close()
    assert [node.node_id for node in nodes] == [3, 9]
    assert all("CiA 402 drive" in node.description for node in nodes)
    assert all("vendor 0x" in node.description for node in nodes)


def test_odrive_scan_reports_axis_states_from_heartbeats() -> None:
    bus = BusConfig(name="can", protocol="odrive_can", port="can0", interface="socketcan")
    time_s = [0.0]
    emulator = ODriveEmulatedBus(bus, _devices((1, 4), None), clock=lambda: time_s[0])
    stop = threading.Event()

    def run_clock() -> None:  # the emulated axes send heartbeats as their time goes on
        while not stop.wait(0.005):
            time_s[0] += 0.02
            emulator.advance(time_s[0])

    clock = threading.Thread(target=run_clock)
    clock.start()
    try:
        nodes = scan_can(
            "unused", interface="virtual", protocol="odrive_can", listen_s=0.4, bus=emulator.port
        )
    finally:
        stop.set()
        clock.join()
        emulator.close()
    assert [node.node_id for node in nodes] == [1, 4]
    assert all(node.description.startswith("axis idle") for node in nodes)


def test_scan_can_needs_an_interface(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scan", "--can", "can0"]) == EXIT_BAD_INPUT
    assert "needs --interface" in capsys.readouterr().err


def test_scan_can_on_a_missing_interface_is_a_clear_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["scan", "--can", "can0", "--interface", "socketcan"]) == EXIT_BAD_INPUT
    assert "cannot open CAN socketcan:can0" in capsys.readouterr().err
