"""[[buses]], [robots.devices.*] and [hardware] in team files: parsed, checked, located."""

from __future__ import annotations

from pathlib import Path

import pytest

from herdsman.config import BusProtocol, ConfigError, load_team
from herdsman.config.hardware import CAN_PROTOCOLS, DEVICE_ID_RANGES, BusConfig, HardwareLayout
from herdsman.drivers.options import HardwareOptions
from herdsman.service.assembly import assemble

BASE = """name = "wheels"
[course]
file = "oval"
[[buses]]
name = "chain"
protocol = "dynamixel"
port = "/dev/ttyUSB0"
baud_rate = 1000000

[[robots]]
name = "wheelie"
type = "turtle"
backend = "hardware"
[robots.devices.wheel_left]
bus = "chain"
id = 1
model = "XL430-W250"
[robots.devices.wheel_right]
bus = "chain"
id = 2
model = "XL430-W250"
direction = -1
"""


def _load(tmp_path: Path, text: str) -> object:
    path = tmp_path / "team.toml"
    path.write_text(text)
    return load_team(path)


def _error(tmp_path: Path, text: str) -> ConfigError:
    with pytest.raises(ConfigError) as caught:
        _load(tmp_path, text)
    return caught.value


def test_a_hardware_team_loads_and_assembles_a_layout(tmp_path: Path) -> None:
    team = assemble(_load(tmp_path, BASE))  # type: ignore[arg-type]
    options = team.parts[0].options
    assert isinstance(options, HardwareOptions)
    layout = options.layout
    assert isinstance(layout, HardwareLayout)
    assert layout.bus("chain").baud_rate == 1_000_000
    right = layout.devices["wheelie"]["wheel_right"]
    assert (right.bus, right.id, right.direction, right.mode) == ("chain", 2, -1, "velocity")
    assert layout.pose_sources == {"wheelie": "odometry"}
    assert layout.settings.stop == "torque_off"
    assert team.backend == "hardware"
    assert team.emulated().backend == "emulated"


@pytest.mark.parametrize(
    ("change", "where", "key", "words"),
    [
        (
            ("id = 2\nmodel", "id = 1\nmodel", 1),
            "robot 'wheelie'",
            "devices.wheel_right.id",
            "id 1 on bus 'chain' is already used by wheelie.wheel_left",
        ),
        (
            ('bus = "chain"\nid = 2', 'bus = "chian"\nid = 2', 1),
            "robot 'wheelie'",
            "devices.wheel_right.bus",
            "did you mean 'chain'",
        ),
        (
            ("id = 2", "id = 300", 1),
            "robot 'wheelie'",
            "devices.wheel_right.id",
            "less than or equal to 255",
        ),
        (
            ("id = 2", "id = 253", 1),
            "robot 'wheelie'",
            "devices.wheel_right.id",
            "must be 0 to 252 on a 'dynamixel' bus ('chain'); got 253",
        ),
        (
            ("baud_rate = 1000000", 'baud_rate = 1000000\ninterface = "socketcan"', 1),
            "bus 'chain'",
            "interface",
            "only for CAN protocols",
        ),
        (
            ('protocol = "dynamixel"', 'protocol = "canopen"', 1),
            "bus 'chain'",
            "interface",
            "required for protocol 'canopen'",
        ),
        (
            ("direction = -1", "direction = 2", 1),
            "robot 'wheelie'",
            "devices.wheel_right.direction",
            "-1",
        ),
        (
            ('protocol = "dynamixel"', 'protocol = "rs485"', 1),
            "bus 'chain'",
            "protocol",
            "dynamixel",
        ),
        (("baud_rate = 1000000", "baud_rate = 10", 1), "bus 'chain'", "baud_rate", "9600"),
        (
            ("baud_rate = 1000000", "baud_rate = 1000000\ncycle_overrun_margin_s = 0.0", 1),
            "bus 'chain'",
            "cycle_overrun_margin_s",
            "greater than 0",
        ),
        (
            ("baud_rate = 1000000", "baud_rate = 1000000\ncycle_overrun_margin_s = nan", 1),
            "bus 'chain'",
            "cycle_overrun_margin_s",
            "finite",
        ),
    ],
)
def test_bad_hardware_entries_name_the_file_the_place_and_the_key(
    tmp_path: Path, change: tuple[str, str, int], where: str, key: str, words: str
) -> None:
    old, new, count = change
    assert BASE.count(old) == count
    err = _error(tmp_path, BASE.replace(old, new))
    problem = err.problems[0]
    assert problem.path == tmp_path / "team.toml"
    assert (problem.where, problem.key) == (where, key), str(err)
    assert words in problem.message, str(err)


def test_a_hardware_group_is_refused_with_what_to_write_instead(tmp_path: Path) -> None:
    text = BASE + '\n[[groups]]\nname = "herd"\ntype = "turtle"\ncount = 2\nbackend = "hardware"\n'
    err = _error(tmp_path, text)
    assert (err.where, err.key) == ("group 'herd'", "backend")
    assert "[[robots]]" in err.message


def test_devices_on_a_simulated_robot_are_refused(tmp_path: Path) -> None:
    err = _error(tmp_path, BASE.replace('backend = "hardware"', 'backend = "sim"'))
    assert (err.where, err.key) == ("robot 'wheelie'", "devices")
    assert "only for backend 'hardware'" in err.message


def test_a_missing_joint_device_is_located_when_the_team_is_assembled(tmp_path: Path) -> None:
    cut = BASE.index("[robots.devices.wheel_right]")
    config = _load(tmp_path, BASE[:cut])
    with pytest.raises(ConfigError) as caught:
        assemble(config)  # type: ignore[arg-type]
    err = caught.value
    assert (err.where, err.key) == ("robot 'wheelie'", "devices.wheel_right")
    assert "wheel_left, wheel_right" in err.message


def test_a_device_for_a_joint_the_model_lacks_is_located(tmp_path: Path) -> None:
    text = BASE + '[robots.devices.arm]\nbus = "chain"\nid = 3\n'
    with pytest.raises(ConfigError) as caught:
        assemble(_load(tmp_path, text))  # type: ignore[arg-type]
    assert caught.value.key == "devices.arm"
    assert "has no joint 'arm'" in caught.value.message


def test_a_mixed_team_assembles_hardware_last(tmp_path: Path) -> None:
    text = BASE + '\n[[groups]]\nname = "herd"\ntype = "diff_drive"\ncount = 3\n'
    team = assemble(_load(tmp_path, text))  # type: ignore[arg-type]
    assert [part.backend for part in team.parts] == ["sim", "hardware"]
    assert team.parts[1].robots.tolist() == [3]
    assert team.backend == "sim + hardware"


def test_a_wheel_device_outside_velocity_mode_is_refused_with_why(tmp_path: Path) -> None:
    text = BASE.replace("direction = -1", 'direction = -1\nmode = "position"')
    with pytest.raises(ConfigError) as caught:
        assemble(_load(tmp_path, text))  # type: ignore[arg-type]
    assert caught.value.key == "devices.wheel_right.mode"
    assert "commands joint velocities" in caught.value.message


def test_bus_protocols_come_from_one_enum_and_plain_strings_still_work() -> None:
    assert [protocol.value for protocol in BusProtocol] == [
        "dynamixel",
        "canopen",
        "odrive_can",
        "modbus_rtu",
        "modbus_tcp",
    ]
    assert set(DEVICE_ID_RANGES) == set(BusProtocol)
    assert {BusProtocol.CANOPEN, BusProtocol.ODRIVE_CAN} == CAN_PROTOCOLS
    description = BusConfig.model_fields["protocol"].description or ""
    assert all(f"'{protocol}'" in description for protocol in BusProtocol)
    for protocol in BusProtocol:
        interface = "virtual" if protocol in CAN_PROTOCOLS else None
        bus = BusConfig(name="b", protocol=protocol.value, port="p", interface=interface)  # type: ignore[arg-type]
        assert bus.protocol is protocol
        assert bus.protocol == protocol.value
        assert f"{bus.protocol}" == protocol.value
        assert DEVICE_ID_RANGES[protocol.value] == DEVICE_ID_RANGES[protocol]  # type: ignore[index]


def test_an_unknown_protocol_lists_every_protocol_of_the_enum(tmp_path: Path) -> None:
    err = _error(tmp_path, BASE.replace('protocol = "dynamixel"', 'protocol = "rs485"'))
    listed = ", ".join(f"'{protocol}'" for protocol in list(BusProtocol)[:-1])
    assert err.message == f"must be {listed} or '{list(BusProtocol)[-1]}'; got 'rs485'"


def _odrive_bus(**keys: float) -> BusConfig:
    return BusConfig(name="can", protocol="odrive_can", interface="socketcan", port="can0", **keys)


def test_odrive_heartbeats_default_to_the_firmware_rate_and_must_fit_their_timeout(
    tmp_path: Path,
) -> None:
    # ODrive 0.6: heartbeat_msg_rate_ms defaults to 100 ms; the timeout defaults to 3.5 beats.
    assert _odrive_bus().node_heartbeat_period_s == pytest.approx(0.1)
    assert _odrive_bus().heartbeat_timeout_s == pytest.approx(0.35)
    assert _odrive_bus(heartbeat_period_s=0.02).heartbeat_timeout_s == pytest.approx(0.07)
    text = BASE.replace(
        'protocol = "dynamixel"\nport = "/dev/ttyUSB0"',
        'protocol = "odrive_can"\ninterface = "socketcan"\nport = "can0"\n'
        "heartbeat_timeout_s = 0.15",
    ).replace('model = "XL430-W250"\n', "")
    problem = _error(tmp_path, text).problems[0]
    assert (problem.where, problem.key) == ("bus 'chain'", "heartbeat_timeout_s")
    assert "at least twice the heartbeat period, 0.1 s (the default)" in problem.message
    fixed = text.replace(
        "heartbeat_timeout_s = 0.15", "heartbeat_timeout_s = 0.15\nheartbeat_period_s = 0.05"
    )
    assert _load(tmp_path, fixed)


def test_canopen_heartbeats_default_to_a_third_of_the_timeout_and_only_can_has_them(
    tmp_path: Path,
) -> None:
    bus = BusConfig(name="can", protocol="canopen", interface="socketcan", port="can0")
    assert bus.node_heartbeat_period_s == pytest.approx(0.1 / 3)
    problem = _error(
        tmp_path,
        BASE.replace("baud_rate = 1000000", "baud_rate = 1000000\nheartbeat_period_s = 0.1"),
    ).problems[0]
    assert problem.key == "heartbeat_period_s"
    assert "only for CAN protocols" in problem.message
