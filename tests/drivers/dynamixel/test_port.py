"""SerialPortHandler: pyserial URLs, TCP_NODELAY, given serial objects, its own latency."""

from __future__ import annotations

import socket

import dynamixel_sdk as sdk
import pytest
import serial

from herdsman.drivers.dynamixel.port import SDK_LATENCY_TIMER_MS, SerialLike, SerialPortHandler
from herdsman.drivers.dynamixel.protocol import Instruction, encode_instruction
from herdsman.drivers.errors import BusOpenError


def test_a_loop_url_echoes_what_the_sdk_transmits() -> None:
    with SerialPortHandler("loop://", latency_timer_ms=1.0) as port:
        assert port.openPort()
        assert port.setBaudRate(1_000_000)
        handler = sdk.PacketHandler(2.0)
        # The SDK sends a ping; loop:// hands it back, which is not a status packet.
        model_number, result, _ = handler.ping(port, 1)
        assert model_number == 0
        assert result in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT)
        assert port.writePort(list(encode_instruction(1, Instruction.PING))) == 10
        assert port.readPort(10) == encode_instruction(1, Instruction.PING)
    assert not port.is_open


def test_the_packet_timeout_uses_the_handlers_latency() -> None:
    fast = SerialPortHandler("loop://", latency_timer_ms=0.5)
    slow = SerialPortHandler("loop://")
    for port in (fast, slow):
        port.openPort()
        port.setBaudRate(1_000_000)
        port.setPacketTimeout(11)
    assert fast.packet_timeout == pytest.approx(11 * 0.01 + 2 * 0.5 + 2.0)
    assert slow.packet_timeout == pytest.approx(11 * 0.01 + 2 * SDK_LATENCY_TIMER_MS + 2.0)
    assert not fast.isPacketTimeout()
    fast.closePort()
    slow.closePort()
    fast.closePort()  # twice is fine


def test_socket_urls_get_tcp_nodelay() -> None:
    with socket.create_server(("127.0.0.1", 0)) as listener:
        host, tcp_port = listener.getsockname()[:2]
        port = SerialPortHandler(f"socket://{host}:{tcp_port}", latency_timer_ms=1.0)
        port.openPort()
        server_side, _ = listener.accept()
        try:
            client = port.ser._socket
            assert client.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
            port.writePort([1, 2, 3])
            assert server_side.recv(3) == b"\x01\x02\x03"
        finally:
            server_side.close()
            port.closePort()


def test_a_port_that_cannot_open_raises_bus_open_error() -> None:
    port = SerialPortHandler("/dev/this-port-does-not-exist")
    with pytest.raises(BusOpenError, match="this-port-does-not-exist") as raised:
        port.openPort()
    assert isinstance(raised.value, OSError)
    with pytest.raises(ValueError, match="latency"):
        SerialPortHandler("loop://", latency_timer_ms=-1.0)


def test_a_given_serial_object_is_configured_opened_and_closed() -> None:
    loop = serial.serial_for_url("loop://", do_not_open=True)
    given: SerialLike = loop
    port = SerialPortHandler(given, latency_timer_ms=1.0)
    assert port.setBaudRate(57_600)
    assert loop.is_open
    assert loop.baudrate == 57_600
    assert loop.timeout == 0
    assert port.getBaudRate() == 57_600
    assert port.tx_time_per_byte == pytest.approx(10_000 / 57_600)
    port.writePort([0xAA])
    assert port.getBytesAvailable() == 1
    port.clearPort()
    assert port.getBytesAvailable() == 0
    port.closePort()
    assert not loop.is_open
    assert not port.setBaudRate(12_345)  # the SDK's list of speeds still applies
