"""What every bus driver shares (BusBase, SlotSpec), the protocol tables, and the e-stop hook."""

from __future__ import annotations

import ast
import gc
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import herdsman.drivers
from herdsman.config import shipped_teams, team_from_dict
from herdsman.config.hardware import BusConfig, BusProtocol, HardwareConfig
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.types import Health
from herdsman.drivers.bus import BusBase, DeviceBus, SlotSpec
from herdsman.drivers.protocols import BUS_DRIVERS, SCANNERS, load
from herdsman.service.assembly import assemble
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers.hil import forward


class _CountingBus(BusBase):
    """A bus with no port: counts what the base asks of it."""

    def __init__(self) -> None:
        config = BusConfig(name="count", protocol="dynamixel", port="nowhere")
        slots = [
            SlotSpec(device_id=k, mode="velocity", model=None, min_firmware=None, label=f"s{k}")
            for k in (1, 2)
        ]
        super().__init__(config, slots, settings=HardwareConfig())
        self.opens = 0
        self.releases = 0
        self.stopped: list[list[int]] = []

    def slot_label(self, slot: int) -> str:
        return f"count id {slot + 1}"

    def _open(self) -> None:
        self.opens += 1

    def _release(self) -> None:
        self.releases += 1
        raise OSError("the port is gone")

    def stop_slots(self, slots: np.ndarray) -> None:
        self.stopped.append([int(s) for s in slots])


def test_with_opens_then_stops_and_closes_and_close_never_raises() -> None:
    bus = _CountingBus()
    with bus as same:
        assert same is bus
        assert bus.is_open
        assert bus.opens == 1
    assert not bus.is_open
    assert bus.stopped == [[0, 1]]
    bus.close()  # again: idempotent, and the failing release is swallowed
    assert bus.releases == 2
    assert bus.name == "count"
    assert bus.n_slots == 2


def test_a_bus_collected_while_open_warns_and_is_closed() -> None:
    bus = _CountingBus()
    bus.open()
    released: list[int] = []
    bus._release = lambda: released.append(1)  # type: ignore[method-assign]
    with pytest.warns(ResourceWarning, match="'count' was not closed"):
        bus.__del__()
    assert released == [1]
    assert not bus.is_open
    del bus
    gc.collect()


def test_a_closed_bus_is_collected_silently() -> None:
    bus = _CountingBus()
    bus.open()
    bus.close()
    del bus
    gc.collect()  # filterwarnings = error: a ResourceWarning would fail this test


def test_a_slot_spec_refuses_an_unknown_mode_or_a_negative_id() -> None:
    with pytest.raises(ValueError, match="unknown mode 'torque'"):
        SlotSpec(device_id=1, mode="torque", model=None, min_firmware=None, label="j")
    with pytest.raises(ValueError, match="negative"):
        SlotSpec(device_id=-1, mode="velocity", model=None, min_firmware=None, label="j")


@pytest.mark.parametrize("table", [BUS_DRIVERS, SCANNERS], ids=["drivers", "scanners"])
def test_every_protocol_the_config_allows_has_a_driver_and_a_scanner(table: Any) -> None:
    assert set(table) == set(BusProtocol)
    for protocol in BusProtocol:
        assert callable(load(table, protocol))
        assert load(table, str(protocol)) is load(table, protocol)


def test_every_bus_driver_is_a_bus_base_and_a_device_bus() -> None:
    for protocol in BusProtocol:
        cls = load(BUS_DRIVERS, protocol)
        assert issubclass(cls, BusBase)
        for member in DeviceBus.__dict__:
            if not member.startswith("_"):
                assert hasattr(cls, member), (cls, member)


def test_an_unknown_protocol_names_the_known_ones() -> None:
    with pytest.raises(SpecError, match="unknown bus protocol 'lin'; known: canopen, dynamixel"):
        load(BUS_DRIVERS, "lin")


def test_an_emergency_stop_stops_every_bus_even_when_one_stop_raises(
    caplog: pytest.LogCaptureFixture,
) -> None:
    team_file = shipped_teams()["mixed_buses"]
    data = tomllib.loads(Path(team_file).read_text())
    team = assemble(team_from_dict(data, source_path=team_file)).emulated()
    plant = team.create_plant()
    assert isinstance(plant, EmulatedHardwarePlant)
    with plant:
        plant.configure()
        plant.activate()
        plant.write(forward(plant, 1.0))
        buses = plant.buses
        assert len(buses) >= 3
        stopped: list[str] = []

        def broken() -> None:
            raise OSError("adapter unplugged")

        for index, bus in enumerate(buses):
            if index == 0:
                bus.stop = broken  # type: ignore[method-assign]
            else:
                original = bus.stop

                def record(bus: DeviceBus = bus, original: Any = original) -> None:
                    stopped.append(bus.name)
                    original()

                bus.stop = record  # type: ignore[method-assign]
        plant.emergency_stop("pressed")
        assert stopped == [bus.name for bus in buses[1:]]
        assert f"emergency stop of bus '{buses[0].name}' failed" in caplog.text
        assert np.all(plant.read().health == Health.FAULT)


def test_the_drivers_never_import_the_simulators() -> None:
    root = Path(herdsman.drivers.__file__).parent
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                names = [node.value] if node.value.startswith("herdsman.sim_backend") else []
            offenders += [f"{path.name}: {name}" for name in names if "sim_backend" in name]
    assert offenders == []
