"""Injected faults reach dynamixel-sdk as failed result codes, never as values; wire time."""

from __future__ import annotations

import time

import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.control_table import Item, OperatingMode
from herdsman.drivers.dynamixel.protocol import (
    Instruction,
    encode_instruction,
    sync_read_parameters,
)
from herdsman.sim_backend.devices.dynamixel import (
    InProcessSerial,
    ReplyChunk,
    ServoChain,
    schedule_replies,
    wire_time_s,
)
from tests.sim_backend.devices.conftest import Bus, MakeBus

OK = sdk.COMM_SUCCESS


def sync_reader(bus: Bus, ids: tuple[int, ...] = (1, 2, 3)) -> sdk.GroupSyncRead:
    read = sdk.GroupSyncRead(bus.port, bus.packet, 126, 10)
    for device_id in ids:
        read.addParam(device_id)
    return read


def moving_bus(make_bus: MakeBus, *, seed: int = 0) -> Bus:
    bus = make_bus(ids=(1, 2, 3), seed=seed)
    for device_id in (1, 2, 3):
        servo = bus.servo(device_id)
        servo.set_value(Item.OPERATING_MODE, OperatingMode.VELOCITY)
        servo.set_value(Item.TORQUE_ENABLE, 1)
        servo.set_value(Item.GOAL_VELOCITY, 37)
    bus.run(1.0)
    return bus


def test_dropped_replies_are_timeouts(make_bus: MakeBus) -> None:
    bus = moving_bus(make_bus)
    bus.chain.faults.drop_probability = 1.0
    assert bus.packet.ping(bus.port, 1)[1] == sdk.COMM_RX_TIMEOUT
    value, result, _ = bus.packet.read4ByteTxRx(bus.port, 1, 128)
    assert (value, result) == (0, sdk.COMM_RX_TIMEOUT)
    read = sync_reader(bus)
    assert read.txRxPacket() != OK
    assert not read.isAvailable(1, 128, 4)
    assert read.fastSyncRead() != OK
    assert bus.chain.faults.dropped_replies >= 3
    bus.chain.faults.clear()
    assert read.txRxPacket() == OK
    assert read.getData(2, 128, 4) == 37


def test_corrupted_replies_are_never_values(make_bus: MakeBus) -> None:
    bus = moving_bus(make_bus)
    bus.chain.faults.corrupt_probability = 1.0
    read = sync_reader(bus)
    results = [bus.packet.read4ByteTxRx(bus.port, 2, 128)[1] for _ in range(40)]
    results += [read.txRxPacket() for _ in range(20)]
    results += [read.fastSyncRead() for _ in range(20)]
    assert OK not in results
    assert sdk.COMM_RX_CORRUPT in results
    assert bus.chain.faults.corrupted_replies >= 80


def test_partly_corrupted_traffic_yields_only_true_values(make_bus: MakeBus) -> None:
    bus = moving_bus(make_bus, seed=3)
    bus.chain.faults.corrupt_probability = 0.3
    bus.chain.faults.drop_probability = 0.1
    read = sync_reader(bus)
    good = 0
    for _ in range(100):
        if read.txRxPacket() == OK:
            good += 1
            assert [read.getData(i, 128, 4) for i in (1, 2, 3)] == [37, 37, 37]
    assert 0 < good < 100


def test_delayed_replies_time_out_then_the_line_recovers(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.chain.faults.extra_delay_s = 0.1  # longer than the ~34 ms packet timeout
    started = time.perf_counter()
    assert bus.packet.ping(bus.port, 1)[1] == sdk.COMM_RX_TIMEOUT
    assert time.perf_counter() - started < 0.1
    bus.chain.faults.clear()
    time.sleep(0.12)  # the late reply arrives and is discarded before the next request
    assert bus.packet.ping(bus.port, 1) == (1020, OK, 0)


def test_a_mute_servo_fails_the_group_read_but_not_the_others(make_bus: MakeBus) -> None:
    bus = moving_bus(make_bus)
    bus.chain.faults.mute(2)
    assert bus.packet.ping(bus.port, 2)[1] == sdk.COMM_RX_TIMEOUT
    assert bus.packet.ping(bus.port, 1)[1] == OK
    read = sync_reader(bus)
    assert read.txRxPacket() == sdk.COMM_RX_TIMEOUT
    assert read.fastSyncRead() != OK
    assert bus.write1(2, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert bus.servo(2).value(Item.LED) == 0  # deaf too: nothing was executed
    bus.chain.faults.unmute(2)
    assert read.txRxPacket() == OK


def test_lost_requests_are_not_executed(make_bus: MakeBus) -> None:
    bus = make_bus(ids=(1,))
    bus.chain.faults.drop_request_probability = 1.0
    assert bus.write1(1, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert bus.servo(1).value(Item.LED) == 0
    assert bus.chain.faults.dropped_requests == 1


def test_fault_draws_are_seeded() -> None:
    def outcome(seed: int) -> list[bool]:
        chain = ServoChain.of_model([1], "XM430-W350", seed=seed)
        chain.faults.drop_probability = 0.5
        ping = encode_instruction(1, Instruction.PING)
        return [bool(chain.handle(ping, now_s=0.0)) for _ in range(64)]

    assert outcome(7) == outcome(7)
    assert outcome(7) != outcome(8)


def test_wire_time_rule() -> None:
    assert wire_time_s(100, 1_000_000) == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="positive"):
        wire_time_s(1, 0)
    chunks = [ReplyChunk(1, bytes(15), 500e-6), ReplyChunk(2, bytes(15), 500e-6, 0.01)]
    arrivals, free_s = schedule_replies(
        chunks, start_s=1.0, request_bytes=20, baud_rate=1_000_000, wire_time=True
    )
    assert arrivals[0][0] == pytest.approx(1.0 + 200e-6 + 500e-6 + 150e-6)
    assert arrivals[1][0] == pytest.approx(arrivals[0][0] + 0.01 + 500e-6 + 150e-6)
    assert free_s == arrivals[1][0]
    untimed, _ = schedule_replies(
        chunks, start_s=1.0, request_bytes=20, baud_rate=1_000_000, wire_time=False
    )
    assert [t for t, _ in untimed] == [1.0, pytest.approx(1.01)]


def test_wire_time_mode_takes_the_protocol_time_of_a_cycle(make_bus: MakeBus) -> None:
    # buses.md: 6 servos, 4-byte sync write + sync read at 1 Mbps, RDT 500 µs → 4.54 ms.
    # The SDK's sync-read timeout ignores return delays; the default 16 ms latency covers them.
    bus = make_bus(ids=(1, 2, 3, 4, 5, 6), wire_time=True, latency_timer_ms=16.0)
    write = sdk.GroupSyncWrite(bus.port, bus.packet, 104, 4)
    read = sdk.GroupSyncRead(bus.port, bus.packet, 132, 4)
    for device_id in range(1, 7):
        write.addParam(device_id, [0, 0, 0, 0])
        read.addParam(device_id)
    expected_s = (14 + 5 * 6 + 14 + 6 + 15 * 6) * 10 / 1_000_000 + 6 * 500e-6
    cycles = 20
    started = time.perf_counter()
    for _ in range(cycles):
        assert write.txPacket() == OK
        assert read.txRxPacket() == OK
    cycle_s = (time.perf_counter() - started) / cycles
    assert expected_s == pytest.approx(4.54e-3, abs=1e-5)
    assert cycle_s >= expected_s * 0.99
    assert cycle_s < expected_s * 4  # loose: the machine is shared


def test_in_process_serial_surface() -> None:
    chain = ServoChain.of_model([1], "XM430-W350")
    port = InProcessSerial(chain, timeout=0.05, wire_time=True, baudrate=57_600)
    chain.servo(1).set_value(Item.BAUD_RATE, 1)  # 57,600 bps
    request = encode_instruction(1, Instruction.PING)
    started = time.perf_counter()
    port.write(request)
    port.flush()  # 10 bytes at 57.6 kbps
    assert time.perf_counter() - started >= 10 * 10 / 57_600 * 0.99
    reply = port.read(14)  # waits for the reply (timeout 50 ms)
    assert len(reply) == 14
    assert port.bytes_read == 14
    assert port.bytes_written == 10
    assert port.in_waiting == 0
    port.write(encode_instruction(0xFE, Instruction.SYNC_READ, sync_read_parameters(132, 4, [1])))
    port.reset_output_buffer()
    time.sleep(0.01)
    port.reset_input_buffer()
    assert port.in_waiting == 0
    with port:
        pass
    assert not port.is_open
    with pytest.raises(Exception, match="not open"):
        port.write(request)
