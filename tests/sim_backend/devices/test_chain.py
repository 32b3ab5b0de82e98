"""The chain core on raw packets: who answers what, in which order, and what time does."""

from __future__ import annotations

import pytest

from herdsman.drivers.dynamixel.control_table import Item, OperatingMode, model_by_name
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    ErrorCode,
    Instruction,
    Packet,
    PacketParser,
    encode_instruction,
    parse_fast_read_status,
    read_parameters,
    sync_read_parameters,
    sync_write_parameters,
    write_parameters,
)
from herdsman.sim_backend.devices.dynamixel import EmulatedServo, MotorParameters, ServoChain


def replies(chain: ServoChain, packet: bytes, now_s: float = 0.0) -> list[Packet]:
    return PacketParser().feed(chain.handle(packet, now_s=now_s))


def test_broadcast_ping_is_answered_by_every_servo_in_id_order() -> None:
    chain = ServoChain.of_model([5, 2, 9], "XL430-W250")
    out = replies(chain, encode_instruction(BROADCAST_ID, Instruction.PING))
    assert [p.device_id for p in out] == [2, 5, 9]
    assert all(p.parameters == b"\x24\x04\x2e" for p in out)  # 1060, firmware 46


def test_sync_read_answers_in_the_listed_order_skipping_the_missing() -> None:
    chain = ServoChain.of_model([1, 2, 3], "XM430-W350")
    chain.faults.mute(2)
    request = encode_instruction(
        BROADCAST_ID, Instruction.SYNC_READ, sync_read_parameters(7, 1, [3, 2, 1, 4])
    )
    out = replies(chain, request)
    assert [(p.device_id, p.parameters) for p in out] == [(3, b"\x03"), (1, b"\x01")]


def test_fast_sync_read_stops_at_the_first_missing_servo() -> None:
    chain = ServoChain.of_model([1, 2, 3], "XM430-W350")
    request = encode_instruction(
        BROADCAST_ID, Instruction.FAST_SYNC_READ, sync_read_parameters(7, 1, [3, 1])
    )
    (packet,) = replies(chain, request)
    entries = parse_fast_read_status(packet, [1, 1])
    assert [(e.device_id, e.data) for e in entries] == [(3, b"\x03"), (1, b"\x01")]
    chain.faults.mute(1)
    truncated = chain.handle(request, now_s=0.0)
    parser = PacketParser()
    assert parser.feed(truncated) == []
    assert parser.pending == len(truncated) > 0


def test_group_instructions_to_one_id_and_unknown_ones_are_instruction_errors() -> None:
    chain = ServoChain.of_model([1], "XM430-W350")
    for packet in (
        encode_instruction(1, Instruction.SYNC_READ, sync_read_parameters(132, 4, [1])),
        encode_instruction(1, 0x7E),
        encode_instruction(1, Instruction.READ, b"\x84"),  # malformed parameters
    ):
        (reply,) = replies(chain, packet)
        assert reply.error == ErrorCode.INSTRUCTION
    assert replies(chain, encode_instruction(BROADCAST_ID, 0x7E)) == []


def test_broadcast_writes_execute_silently_and_broadcast_reads_do_nothing() -> None:
    chain = ServoChain.of_model([1, 2], "XM430-W350")
    assert (
        replies(
            chain,
            encode_instruction(BROADCAST_ID, Instruction.WRITE, write_parameters(65, b"\x01")),
        )
        == []
    )
    assert [s.value(Item.LED) for s in chain.servos] == [1, 1]
    assert (
        replies(chain, encode_instruction(BROADCAST_ID, Instruction.READ, read_parameters(0, 2)))
        == []
    )
    factory_reset_all = encode_instruction(BROADCAST_ID, Instruction.FACTORY_RESET, b"\xff")
    chain.servo(1).set_value(Item.RETURN_DELAY_TIME, 0)
    assert replies(chain, factory_reset_all) == []
    assert chain.servo(1).value(Item.RETURN_DELAY_TIME) == 0  # refused, as from firmware 42


def test_sync_write_feeds_only_the_listed_servos_watchdogs() -> None:
    chain = ServoChain.of_model([1, 2], "XM430-W350")
    for servo in chain.servos:
        servo.set_value(Item.OPERATING_MODE, OperatingMode.VELOCITY)
        servo.set_value(Item.TORQUE_ENABLE, 1)
        servo.set_value(Item.BUS_WATCHDOG, 5)  # 100 ms
        servo.note_instruction(0.0)
    goal = sync_write_parameters(104, 4, {1: (30).to_bytes(4, "little")})
    for step in range(1, 11):
        chain.advance(0.03 * step)
        chain.handle(
            encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, goal), now_s=0.03 * step
        )
    assert not chain.servo(1).watchdog_tripped
    assert chain.servo(2).watchdog_tripped
    assert chain.servo(1).value(Item.GOAL_VELOCITY) == 30
    assert chain.last_instruction_s == pytest.approx(0.3)


def test_watchdog_trips_inside_advance_at_its_deadline() -> None:
    chain = ServoChain.of_model([1], "XM430-W350")
    servo = chain.servo(1)
    chain.advance(10.0)
    servo.set_value(Item.OPERATING_MODE, OperatingMode.VELOCITY)
    servo.set_value(Item.TORQUE_ENABLE, 1)
    servo.set_value(Item.GOAL_VELOCITY, 100)
    servo.set_value(Item.BUS_WATCHDOG, 10)  # 200 ms
    servo.note_instruction(10.0)
    chain.advance(10.199)
    assert not servo.watchdog_tripped
    assert servo.shaft_velocity_rad_s > 2.0
    chain.advance(10.201)
    assert servo.watchdog_tripped
    assert servo.shaft_velocity_rad_s == 0.0
    assert servo.value(Item.BUS_WATCHDOG) == -1


def test_advance_integrates_in_sub_steps_from_the_first_time_given() -> None:
    chain = ServoChain.of_model([1], "XM430-W350")
    servo = chain.servo(1)
    servo.set_value(Item.OPERATING_MODE, OperatingMode.VELOCITY)
    servo.set_value(Item.TORQUE_ENABLE, 1)
    servo.set_value(Item.GOAL_VELOCITY, 100)
    assert chain.time_s is None
    chain.advance(1000.0)  # starts the clock: no physics for the time before
    assert servo.shaft_position_rad == 0.0
    chain.advance(1002.0)
    chain.advance(1001.0)  # the past is ignored
    assert chain.time_s == 1002.0
    speed = 100 * 0.229 * 2 * 3.141592653589793 / 60
    # ∫ω dt of a first-order lag from rest: v (t − τ (1 − e^(−t/τ))).
    assert servo.shaft_position_rad == pytest.approx(speed * (2.0 - 0.05), rel=2e-3)
    assert servo.value(Item.REALTIME_TICK) == 2000


def test_a_rebooting_servo_is_silent_for_its_reboot_time() -> None:
    model = model_by_name("XM430-W350")
    chain = ServoChain([EmulatedServo(1, model, motor=MotorParameters(reboot_s=0.5))])
    (reply,) = replies(chain, encode_instruction(1, Instruction.REBOOT))
    assert reply.error == 0
    assert replies(chain, encode_instruction(1, Instruction.PING), now_s=0.4) == []
    assert len(replies(chain, encode_instruction(1, Instruction.PING), now_s=0.6)) == 1


def test_bulk_write_and_the_clear_and_factory_reset_rules() -> None:
    chain = ServoChain.of_model([1, 2], "XM430-W350")
    records = bytes([1, 65, 0, 1, 0, 1, 2, 65, 0, 1, 0, 1])
    assert replies(chain, encode_instruction(BROADCAST_ID, Instruction.BULK_WRITE, records)) == []
    assert [s.value(Item.LED) for s in chain.servos] == [1, 1]
    servo = chain.servo(1)
    servo.set_value(Item.TORQUE_ENABLE, 1)
    (reply,) = replies(chain, encode_instruction(1, Instruction.FACTORY_RESET, b"\x02"))
    assert reply.error == ErrorCode.ACCESS  # not with torque on
    servo.set_shaft_state(position_rad=0.0, velocity_rad_s=3.0)
    (reply,) = replies(
        chain, encode_instruction(1, Instruction.CLEAR, bytes.fromhex("01 44 58 4c 22"))
    )
    assert reply.error == ErrorCode.RESULT_FAIL  # not while moving
    (reply,) = replies(chain, encode_instruction(1, Instruction.CLEAR, b"\x02"))
    assert reply.error == ErrorCode.DATA_RANGE


def test_a_stale_partial_packet_is_dropped_after_the_idle_time() -> None:
    chain = ServoChain.of_model([1], "XM430-W350")
    ping = encode_instruction(1, Instruction.PING)
    assert chain.handle(ping[:5], now_s=0.0) == b""
    assert replies(chain, ping, now_s=1.0)[0].device_id == 1


def test_construction_errors_and_lookup() -> None:
    model = model_by_name("XM430-W350")
    with pytest.raises(ValueError, match="unique"):
        ServoChain([EmulatedServo(1, model), EmulatedServo(1, model)])
    with pytest.raises(ValueError, match="at least one"):
        ServoChain([])
    with pytest.raises(ValueError, match="0–252"):
        EmulatedServo(253, model)
    with pytest.raises(ValueError, match="return delay"):
        EmulatedServo(1, model, return_delay_time_s=0.001)
    with pytest.raises(ValueError, match="velocity_time_constant_s"):
        MotorParameters(velocity_time_constant_s=0.0)
    with pytest.raises(KeyError, match="no emulated servo with id 4; ids: \\[1\\]"):
        ServoChain([EmulatedServo(1, model)]).servo(4)


def test_the_override_replaces_return_delays() -> None:
    chain = ServoChain.of_model([1], "XM430-W350", return_delay_override_s=0.0)
    (chunk,) = chain.respond(encode_instruction(1, Instruction.PING), now_s=0.0)
    assert chunk.return_delay_s == 0.0
    plain = ServoChain.of_model([1], "XM430-W350", return_delay_time_s=100e-6)
    (chunk,) = plain.respond(encode_instruction(1, Instruction.PING), now_s=0.0)
    assert chunk.return_delay_s == pytest.approx(100e-6)
