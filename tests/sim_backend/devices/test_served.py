"""The served emulator in its own process: pty with the SDK's own PortHandler, TCP, no leaks.

Also the served line's timing rule for a request that gets no reply.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.control_table import model_by_name
from herdsman.drivers.dynamixel.port import SerialPortHandler
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    encode_instruction,
    sync_write_parameters,
)
from herdsman.sim_backend.devices.dynamixel import EmulatorProcess, EmulatorStartError
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain, wire_time_s
from herdsman.sim_backend.devices.dynamixel.servers import PtyServer
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo

OK = sdk.COMM_SUCCESS


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


# The emulator runs in another process that a busy machine may not schedule for a while:
# the SDK's own packet timeouts (two latency timers and 2 ms) get a generous allowance.
GENEROUS_LATENCY_TIMER_MS = 250.0


def test_pty_emulator_drives_through_the_sdks_own_port_handler(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", GENEROUS_LATENCY_TIMER_MS)
    fds = open_fds()
    with EmulatorProcess(ids=[1, 2], model="XL430-W250", transport="pty") as emulator:
        assert emulator.url is not None
        assert emulator.url.startswith("/dev/")
        port = sdk.PortHandler(emulator.url)
        try:
            assert port.openPort()
            assert port.setBaudRate(1_000_000)
            packet = sdk.PacketHandler(2.0)
            assert packet.ping(port, 1) == (1060, OK, 0)
            assert packet.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
            torque = sdk.GroupSyncWrite(port, packet, 64, 1)
            goal = sdk.GroupSyncWrite(port, packet, 104, 4)
            for device_id in (1, 2):
                assert packet.write1ByteTxRx(port, device_id, 11, 1) == (OK, 0)  # velocity
                torque.addParam(device_id, [1])
                goal.addParam(device_id, [40 * device_id, 0, 0, 0])
            assert torque.txPacket() == OK
            assert goal.txPacket() == OK
            time.sleep(0.4)  # served: the chain advances on wall time
            read = sdk.GroupSyncRead(port, packet, 128, 8)
            read.addParam(1)
            read.addParam(2)
            assert read.txRxPacket() == OK
            assert [read.getData(i, 128, 4) for i in (1, 2)] == [40, 80]
            assert read.fastSyncRead() == OK
            assert read.getData(2, 132, 4) > 0
        finally:
            port.closePort()
        pid = emulator.pid
    assert not emulator.running
    assert pid is not None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert open_fds() == fds


def test_tcp_emulator_through_serial_port_handler() -> None:
    fds = open_fds()
    with EmulatorProcess(
        servos=[(1, "XM430-W350"), (4, "XM540-W270")], transport="tcp"
    ) as emulator:
        assert emulator.url is not None
        assert emulator.url.startswith("socket://127.0.0.1:")
        with SerialPortHandler(emulator.url, latency_timer_ms=GENEROUS_LATENCY_TIMER_MS) as port:
            assert port.openPort()
            packet = sdk.PacketHandler(2.0)
            assert packet.ping(port, 1) == (1020, OK, 0)
            assert packet.ping(port, 4) == (1120, OK, 0)
            read = sdk.GroupSyncRead(port, packet, 0, 2)
            read.addParam(1)
            read.addParam(4)
            assert read.fastSyncRead() == OK
            assert [read.getData(i, 0, 2) for i in (1, 4)] == [1020, 1120]
            assert packet.reboot(port, 4) == (OK, 0)
    assert open_fds() == fds


def test_the_emulator_exits_when_its_parent_lets_go() -> None:
    emulator = EmulatorProcess(ids=[1], transport="tcp")
    emulator.start()
    try:
        process = emulator._process
        assert process is not None
        assert process.stdin is not None
        process.stdin.close()  # what the parent's death does to the pipe
        assert process.wait(timeout=5.0) == 0
    finally:
        emulator.stop()
    assert emulator.stop() == 0  # twice is fine


def test_a_bad_command_line_is_reported() -> None:
    emulator = EmulatorProcess(servos=[(1, "MX-28")], transport="pty")
    with pytest.raises(EmulatorStartError, match="MX-28"):
        emulator.start()
    assert not emulator.running
    done = subprocess.run(
        [sys.executable, "-m", "herdsman.sim_backend.devices.dynamixel", "--pty"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert done.returncode == 2
    assert "--ids or --servo" in done.stderr


def test_a_request_without_a_reply_keeps_the_line_busy_for_its_wire_time() -> None:
    # A SYNC_WRITE gets no reply, but it is on the half-duplex line while it is sent: the
    # reply to the next request cannot start before it has gone.
    model = model_by_name("XM430-W350")
    chain = ServoChain([EmulatedServo(1, model), EmulatedServo(2, model)])
    goals = sync_write_parameters(104, 4, {1: (100).to_bytes(4, "little"), 2: bytes(4)})
    request = encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, goals)
    sent: list[bytes] = []
    with PtyServer(chain, wire_time=True) as server:
        before_s = time.perf_counter()
        server._reply(request, sent.append, baud_rate=1_000_000)
        assert not sent
        assert server._line_free_s >= before_s + wire_time_s(len(request), 1_000_000)
