"""A team's devices served to one client after another: Dynamixel, Modbus TCP, CAN (slcan)."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import canopen
import dynamixel_sdk as sdk
import pytest

from herdsman.config import load_team, shipped_teams
from herdsman.config.hardware import BusProtocol
from herdsman.controller.hal.errors import SpecError
from herdsman.drivers.dynamixel.port import SerialPortHandler
from herdsman.service.assembly import Team, assemble
from herdsman.sim_backend.emulated_hardware import serve_team_devices

OK = sdk.COMM_SUCCESS
TORQUE_ENABLE = 64
# Serving threads share a busy machine with the test: generous reply allowances.
LATENCY_TIMER_MS = 250.0
DEADLINE_S = 10.0


def team_of(name: str) -> Team:
    return assemble(load_team(shipped_teams()[name]))


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def wait_for(predicate: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def ping_and_torque(url: str, *, enable: bool | None) -> tuple[tuple[int, int, int], int]:
    """One client run: PING servo 1, optionally write Torque Enable, read it back."""
    with SerialPortHandler(url, latency_timer_ms=LATENCY_TIMER_MS) as port:
        assert port.openPort()  # one connection (setBaudRate would reconnect)
        packet = sdk.PacketHandler(2.0)
        ping = packet.ping(port, 1)
        if enable is not None:
            assert packet.write1ByteTxRx(port, 1, TORQUE_ENABLE, int(enable)) == (OK, 0)
        torque, result, _ = packet.read1ByteTxRx(port, 1, TORQUE_ENABLE)
        assert result == OK
        return ping, torque


def test_two_client_runs_one_after_another_at_a_fixed_port_keep_device_state() -> None:
    lines: list[str] = []
    base = free_port()
    team = team_of("turtles_dynamixel")
    with serve_team_devices(team, port_base=base, announce=lines.append) as served:
        assert served.endpoints == {"chain": f"socket://127.0.0.1:{base}"}
        assert served.kinds == {"chain": "tcp"}
        first = ping_and_torque(served.endpoints["chain"], enable=True)
        assert wait_for(lambda: len(lines) >= 2)
        second = ping_and_torque(served.endpoints["chain"], enable=None)
        assert wait_for(lambda: len(lines) >= 4)
    assert first[0] == second[0] == (1060, OK, 0)  # XL430-W250 on both runs
    assert second[1] == 1  # the first run's torque is still on: the bus stayed powered
    assert [line.split(" client ")[0] for line in lines] == ["bus 'chain':"] * 4
    assert [line.rsplit(" ", 1)[-1] for line in lines] == ["connected", "left"] * 2


def test_reset_on_connect_gives_each_client_power_on_defaults() -> None:
    lines: list[str] = []
    with serve_team_devices(
        team_of("turtles_dynamixel"), reset_on_connect=True, announce=lines.append
    ) as served:
        url = served.endpoints["chain"]
        assert ping_and_torque(url, enable=True)[1] == 1
        assert wait_for(lambda: len(lines) >= 2)
        ping, torque = ping_and_torque(url, enable=None)
    assert ping == (1060, OK, 0)
    assert torque == 0
    assert "reset to power-on defaults" in lines[0]


def test_listen_names_the_address_and_refuses_buses_not_on_tcp() -> None:
    port = free_port()
    team = team_of("turtles_dynamixel")
    with serve_team_devices(team, listen={"chain": ("127.0.0.1", port)}) as served:
        assert served.endpoints["chain"] == f"socket://127.0.0.1:{port}"
        assert ping_and_torque(served.endpoints["chain"], enable=None)[0][1] == OK
    with (
        pytest.raises(SpecError, match="pseudo-terminal"),
        serve_team_devices(team, transport="pty", listen={"chain": ("127.0.0.1", port)}),
    ):
        pass
    with (
        pytest.raises(SpecError, match="no emulated bus"),
        serve_team_devices(team, listen={"rs485": ("127.0.0.1", port)}),
    ):
        pass


def test_a_port_in_use_is_an_os_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        with (
            pytest.raises(OSError, match="in use"),
            serve_team_devices(team_of("turtles_dynamixel"), port_base=port),
        ):
            pass


@pytest.fixture
def modbus_tcp_team() -> Team:
    """modbus_agv with its RS-485 line replaced by Modbus TCP."""
    config = load_team(shipped_teams()["modbus_agv"])
    buses = [
        bus.model_copy(update={"protocol": BusProtocol.MODBUS_TCP, "port": "127.0.0.1:1502"})
        for bus in config.buses
    ]
    return assemble(config.model_copy(update={"buses": buses}))


def test_modbus_tcp_is_served_to_two_clients_one_after_another(modbus_tcp_team: Team) -> None:
    from pymodbus.client import ModbusTcpClient

    lines: list[str] = []
    port = free_port()
    with serve_team_devices(
        modbus_tcp_team, listen={"rs485": ("127.0.0.1", port)}, announce=lines.append
    ) as served:
        assert served.endpoints == {"rs485": f"127.0.0.1:{port}"}
        drive_bus: Any = served.drives["rs485"]
        unit, drive = next(iter(drive_bus.drives.items()))
        register = next(iter(drive.drive_map.registers.values()))
        address = register.address(0)
        answers = []
        for _ in range(2):
            client = ModbusTcpClient("127.0.0.1", port=port, timeout=5.0)
            try:
                assert client.connect()
                reply = client.read_holding_registers(address, count=register.words, device_id=unit)
                assert not reply.isError(), reply
                answers.append(list(reply.registers))
            finally:
                client.close()
            assert wait_for(lambda: len(lines) >= 2 * len(answers))
    assert len(answers) == 2
    assert answers[0] == answers[1]
    assert lines == ["bus 'rs485': client connected", "bus 'rs485': client left"] * 2


def test_can_buses_are_refused_unless_served_over_slcan() -> None:
    with (
        pytest.raises(SpecError, match="run the team with --emulate instead"),
        serve_team_devices(team_of("canopen_pair")),
    ):
        pass


@pytest.fixture
def slcan_bus() -> Iterator[Callable[[str], can.BusABC]]:
    """Opens python-can's own slcan interface on a path; every bus shut down after."""
    opened: list[can.BusABC] = []

    def open_bus(path: str) -> can.BusABC:
        bus = can.Bus(interface="slcan", channel=path, bitrate=1_000_000, sleep_after_open=0)
        opened.append(bus)
        return bus

    yield open_bus
    for bus in opened:
        if not bus._is_shutdown:  # python-can's slcan shutdown writes: not twice
            bus.shutdown()


def test_canopen_drives_answer_sdo_through_python_cans_slcan_interface(
    slcan_bus: Callable[[str], can.BusABC],
) -> None:
    lines: list[str] = []
    team = team_of("canopen_pair")
    eds = next(device.model for device in _devices(team) if device.id == 1)
    with serve_team_devices(team, serve_can=True, announce=lines.append) as served:
        assert served.kinds == {"can": "slcan"}
        path = served.endpoints["can"]
        for run in range(2):
            bus = slcan_bus(path)
            assert bus.get_version(5.0) == (10, 13)
            network = canopen.Network(bus)
            network.notifier = can.Notifier(bus, network.listeners, 0.05)
            try:
                node = canopen.RemoteNode(1, _eds_path(eds))
                network.add_node(node)
                node.sdo.RESPONSE_TIMEOUT = 5.0
                device_type = struct.unpack("<I", node.sdo.upload(0x1000, 0))[0]
                vendor = struct.unpack("<I", node.sdo.upload(0x1018, 1))[0]
                product = struct.unpack("<I", node.sdo.upload(0x1018, 2))[0]
                node.sdo.download(0x1017, 0, struct.pack("<H", 50))  # heartbeat every 50 ms
                node.nmt.state = "OPERATIONAL"
                node.nmt.wait_for_heartbeat(5.0)
                state = node.nmt.state
            finally:
                network.notifier.stop()
                bus.shutdown()
            assert state == "OPERATIONAL"
            assert device_type & 0xFFFF == 402
            assert vendor == node.object_dictionary[0x1018][1].default
            assert product == node.object_dictionary[0x1018][2].default
            assert wait_for(lambda run=run: len(lines) >= 2 * (run + 1))
    assert [line.split("(")[0].strip() for line in lines] == [
        "bus 'can': client connected",
        "bus 'can': client left",
    ] * 2


def _devices(team: Team) -> Iterator[Any]:
    for part in team.parts:
        layout = getattr(part.options, "layout", None)
        if layout is not None:
            for joints in layout.devices.values():
                yield from joints.values()


def _eds_path(model: str | None) -> str:
    from herdsman.drivers.canopen.eds import resolve_eds

    return str(resolve_eds(model))


def test_odrive_axes_round_trip_through_python_cans_slcan_interface(
    slcan_bus: Callable[[str], can.BusABC],
) -> None:
    node = 1
    team = team_of("odrive_pair")
    with serve_team_devices(team, serve_can=True) as served:
        bus = slcan_bus(served.endpoints["can"])

        def frame(command: int, *, timeout_s: float = DEADLINE_S) -> can.Message:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                message = bus.recv(0.1)
                if message is not None and message.arbitration_id == node << 5 | command:
                    return message
            raise AssertionError(f"no frame 0x{node << 5 | command:03x}")

        try:
            heartbeat = frame(0x01)
            assert heartbeat.data[4] == 1  # IDLE after boot
            bus.send(
                can.Message(
                    arbitration_id=node << 5 | 0x0B,
                    data=struct.pack("<II", 2, 1),
                    is_extended_id=False,
                )
            )
            bus.send(
                can.Message(
                    arbitration_id=node << 5 | 0x07, data=struct.pack("<I", 8), is_extended_id=False
                )
            )
            bus.send(
                can.Message(
                    arbitration_id=node << 5 | 0x0D,
                    data=struct.pack("<ff", 2.0, 0.0),
                    is_extended_id=False,
                )
            )
            assert wait_for(lambda: frame(0x01).data[4] == 8)  # CLOSED_LOOP_CONTROL

            def spinning() -> bool:
                bus.send(
                    can.Message(
                        arbitration_id=node << 5 | 0x09,
                        is_remote_frame=True,
                        dlc=8,
                        is_extended_id=False,
                    )
                )
                _, velocity = struct.unpack("<ff", frame(0x09).data)
                return velocity > 1.0

            assert wait_for(spinning)
        finally:
            bus.shutdown()  # before the adapter goes away with the served devices
