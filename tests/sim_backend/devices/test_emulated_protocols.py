"""Every bus protocol a team file allows has an emulator, found in one table."""

from __future__ import annotations

import importlib

import pytest

from herdsman.config.hardware import BusProtocol
from herdsman.sim_backend.emulated_hardware import EMULATED_BUSES


def test_the_table_covers_every_protocol_the_config_allows() -> None:
    assert set(EMULATED_BUSES) == set(BusProtocol)


@pytest.mark.parametrize("protocol", list(BusProtocol))
def test_each_entry_names_a_class_that_exists(protocol: BusProtocol) -> None:
    module_name, _, attribute = EMULATED_BUSES[protocol].bus.partition(":")
    cls = getattr(importlib.import_module(module_name), attribute)
    for member in ("bus_config", "port", "advance", "hardware_fault", "close"):
        assert hasattr(cls, member), f"{cls.__name__} lacks {member}"


def test_only_the_can_protocols_cannot_be_served() -> None:
    # python-can's virtual bus stays in one process; the serial and TCP ones can leave it.
    unservable = {p for p, entry in EMULATED_BUSES.items() if entry.served is None}
    assert unservable == {BusProtocol.CANOPEN, BusProtocol.ODRIVE_CAN}
    assert EMULATED_BUSES[BusProtocol.DYNAMIXEL].served == "chain"
