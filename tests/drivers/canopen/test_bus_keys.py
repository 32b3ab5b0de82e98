"""The CANopen bus keys ``emcy`` and ``require_boot_up`` in team files: parsed, located."""

from __future__ import annotations

from pathlib import Path

import pytest

from herdsman.config import ConfigError, load_team
from herdsman.config.hardware import BusConfig, parse_emcy_codes
from herdsman.drivers.canopen.supervision import EmcyPolicy

BASE = """name = "carts"
[course]
file = "oval"

[[buses]]
name = "can"
protocol = "canopen"
port = "can0"
interface = "socketcan"
EXTRA

[[robots]]
name = "cart"
type = "turtle"
backend = "hardware"
[robots.devices.wheel_left]
bus = "can"
id = 1
[robots.devices.wheel_right]
bus = "can"
id = 2
"""


def _load(tmp_path: Path, extra: str, *, protocol: str = "canopen") -> object:
    path = tmp_path / "team.toml"
    text = BASE.replace("EXTRA", extra)
    if protocol != "canopen":
        text = text.replace('protocol = "canopen"', f'protocol = "{protocol}"').replace(
            'interface = "socketcan"\n', ""
        )
    path.write_text(text)
    return load_team(path)


def test_the_keys_load_and_give_the_driver_its_table(tmp_path: Path) -> None:
    extra = 'require_boot_up = true\n[buses.emcy]\n"0xFF00-0xFFFF" = "ignore"\n"0xFF10" = "fault"'
    team = _load(tmp_path, extra)
    bus = team.buses[0]  # type: ignore[attr-defined]
    assert bus.require_boot_up is True
    policy = EmcyPolicy.from_config(bus)
    assert policy.configured(0xFF10) == "fault"  # a single code wins over its range
    assert policy.configured(0xFF11) == "ignore"
    assert policy.configured(0x8120) is None
    assert policy.action(0x8120, drive_in_fault=False) == "warning"
    assert policy.action(0x8120, drive_in_fault=True) == "fault"
    assert policy.action(0x0000, drive_in_fault=True) == "ignore"


@pytest.mark.parametrize(
    ("extra", "protocol", "key", "words"),
    [
        ('[buses.emcy]\n"0x8120" = "maybe"', "canopen", "emcy.0x8120", "fault"),
        ('[buses.emcy]\n"0x81G0" = "fault"', "canopen", "emcy.0x81G0", "not a number"),
        ('[buses.emcy]\n"0x8200-0x8100" = "fault"', "canopen", "emcy.0x8200-0x8100", "ends below"),
        ('[buses.emcy]\n"0x10000" = "fault"', "canopen", "emcy.0x10000", "outside 0x0000-0xFFFF"),
        (
            '[buses.emcy]\n"0x8000-0x8FFF" = "fault"\n"0x8100-0x81FF" = "warning"',
            "canopen",
            "emcy.0x8100-0x81FF",
            "overlaps the range '0x8000-0x8FFF'",
        ),
        ('[buses.emcy]\n"0x8120" = "warning"', "dynamixel", "emcy", "only for protocol 'canopen'"),
        ("require_boot_up = true", "dynamixel", "require_boot_up", "only for protocol"),
    ],
)
def test_bad_keys_name_the_file_the_bus_and_the_key(
    tmp_path: Path, extra: str, protocol: str, key: str, words: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        _load(tmp_path, extra, protocol=protocol)
    problem = caught.value.problems[0]
    assert problem.path == tmp_path / "team.toml"
    assert (problem.where, problem.key) == ("bus 'can'", key), str(caught.value)
    assert words in problem.message, str(caught.value)


def test_emcy_codes_parse_as_codes_or_ranges() -> None:
    assert parse_emcy_codes("0x8120") == (0x8120, 0x8120)
    assert parse_emcy_codes("0xFF00-0xFFFF") == (0xFF00, 0xFFFF)
    assert parse_emcy_codes(" 33056 ") == (0x8120, 0x8120)
    with pytest.raises(ValueError, match="not a number"):
        parse_emcy_codes("0x81-")
    assert BusConfig(name="b", protocol="canopen", port="p", interface="virtual").emcy_table() == ()
