"""The drivers' wire bytes and returned values are exactly the golden ones.

The scenarios (:mod:`tests.drivers.golden_wire`) run each driver against its emulator on an
emulated clock; the golden files were recorded from the drivers before their cycle was made
cheaper, so this pins every packet and frame the drivers write, and every value they return,
byte for byte and bit for bit.
"""

from __future__ import annotations

import json

import pytest

from tests.drivers.golden_wire import SCENARIOS, golden_path


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_the_driver_writes_and_returns_exactly_the_golden_record(name: str) -> None:
    golden = json.loads(golden_path(name).read_text())
    got = SCENARIOS[name]()
    assert len(got["writes"]) == len(golden["writes"])
    for index, (sent, expected) in enumerate(zip(got["writes"], golden["writes"], strict=True)):
        assert sent == expected, f"write {index} differs"
    for index, (sample, expected) in enumerate(zip(got["reads"], golden["reads"], strict=True)):
        assert sample == expected, f"read {index} differs"
    assert len(got["reads"]) == len(golden["reads"])
