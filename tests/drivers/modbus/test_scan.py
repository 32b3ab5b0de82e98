"""`herdsman scan` for Modbus: unit ids that answer, through the real client, to an emulator."""

from __future__ import annotations

import pytest

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.service.cli import EXIT_OK, main
from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus
from herdsman.sim_backend.emulated_hardware import EmulatedDevice
from tests.contract.specs import diff_drive_robot


def _emulator() -> ModbusEmulatedBus:
    bus = BusConfig(name="line", protocol="modbus_tcp", port="192.0.2.1:502")
    robot = diff_drive_robot("agv")
    devices = [
        EmulatedDevice(
            robot=robot,
            joint=joint,
            device=DeviceConfig(bus="line", id=unit, model="ZLAC8015D", channel=0),
        )
        for unit, joint in ((2, "wheel_left"), (5, "wheel_right"))
    ]
    return ModbusEmulatedBus(bus, devices, clock=lambda: 0.0, seed=0, wire_time=False)


def test_scan_finds_the_units_that_answer_the_probe_register(
    capsys: pytest.CaptureFixture[str],
) -> None:
    emulator = _emulator()
    keep_alive = emulator.port()  # the server runs while a client is connected
    try:
        emulator.drive(5).injection.register_exceptions[0x200D] = 2
        code = main(["scan", "--modbus", emulator.bus_config.port, "--tcp", "--units", "1-6"])
    finally:
        keep_alive.close()
        emulator.close()
    out = capsys.readouterr().out
    assert code == EXIT_OK
    assert "2 unit(s)" in out
    lines = out.splitlines()
    assert any(line.split()[:3] == ["2", "0x200D", "0"] for line in lines)
    assert any(
        line.split()[:2] == ["5", "0x200D"] and "illegal data address" in line for line in lines
    )
