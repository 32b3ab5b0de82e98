"""A long quiet bus costs the emulator no more than a short one, and moves the motors alike.

Each case sets a servo up, lets emulated time pass in one :meth:`ServoChain.advance` and
compares the result with a twin chain that integrates every sub-step one by one
(``jump_after_steps`` beyond the gap): the closed-form jump must land on the same state.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from herdsman.drivers.dynamixel.control_table import Item, OperatingMode
from herdsman.drivers.dynamixel.protocol import Instruction, encode_instruction
from herdsman.sim_backend.devices.dynamixel import EmulatedServo, MotorParameters, ServoChain

STEPPED = 10**9  # jump_after_steps beyond any gap here: every sub-step integrated


def twins(
    setup: Callable[[EmulatedServo], None], *, motor: MotorParameters | None = None
) -> tuple[ServoChain, ServoChain]:
    """A jumping chain and a stepping one, one XM430-W350 each, set up alike at time 0."""
    chains = []
    for jump_after_steps in (50, STEPPED):
        chain = ServoChain.of_model([1], "XM430-W350", motor=motor)
        chain.jump_after_steps = jump_after_steps
        chain.advance(0.0)
        setup(chain.servo(1))
        chains.append(chain)
    return chains[0], chains[1]


def assert_same_motion(jumping: ServoChain, stepping: ServoChain) -> None:
    fast, slow = jumping.servo(1), stepping.servo(1)
    assert fast.shaft_position_rad == pytest.approx(slow.shaft_position_rad, rel=1e-9, abs=1e-9)
    assert fast.shaft_velocity_rad_s == pytest.approx(slow.shaft_velocity_rad_s, rel=1e-9, abs=1e-9)
    assert fast.shaft_torque_n_m == pytest.approx(slow.shaft_torque_n_m, rel=1e-6, abs=1e-9)
    for item in (
        Item.PRESENT_POSITION,
        Item.PRESENT_VELOCITY,
        Item.PRESENT_CURRENT,
        Item.BUS_WATCHDOG,
        Item.GOAL_POSITION,
    ):
        assert fast.value(item) == slow.value(item), item.name
    assert fast.time_s == pytest.approx(slow.time_s, abs=1e-9)
    # The tick truncates the clock to whole ms; summing 1 ms sub-steps can fall just short.
    assert abs(fast.value(Item.REALTIME_TICK) - slow.value(Item.REALTIME_TICK)) <= 1


def torque_on(mode: OperatingMode, **values: int) -> Callable[[EmulatedServo], None]:
    def setup(servo: EmulatedServo) -> None:
        servo.set_value(Item.OPERATING_MODE, mode)
        for name, value in values.items():
            servo.set_value(Item[name], value)
        servo.set_value(Item.TORQUE_ENABLE, 1)

    return setup


CASES = {
    "velocity": torque_on(OperatingMode.VELOCITY, GOAL_VELOCITY=100),
    "velocity, profile acceleration": torque_on(
        OperatingMode.VELOCITY, GOAL_VELOCITY=200, PROFILE_ACCELERATION=20
    ),
    "velocity, reverse, slow acceleration": torque_on(
        OperatingMode.VELOCITY, GOAL_VELOCITY=-150, PROFILE_ACCELERATION=3
    ),
    "position": torque_on(OperatingMode.POSITION, GOAL_POSITION=2300),
    "position, reversed drive": torque_on(OperatingMode.POSITION, DRIVE_MODE=1, GOAL_POSITION=900),
    "position, profile velocity and acceleration": torque_on(
        OperatingMode.POSITION, GOAL_POSITION=3000, PROFILE_VELOCITY=30, PROFILE_ACCELERATION=40
    ),
    "extended position, several turns": torque_on(
        OperatingMode.EXTENDED_POSITION, GOAL_POSITION=-20_000
    ),
    "position at rest on tick 0": torque_on(OperatingMode.POSITION),
    "pwm": torque_on(OperatingMode.PWM, GOAL_PWM=300),
    "pwm, full scale": torque_on(OperatingMode.PWM, GOAL_PWM=885),
    "current": torque_on(OperatingMode.CURRENT, GOAL_CURRENT=20),
    "torque off": lambda servo: servo.set_shaft_state(position_rad=1.0, velocity_rad_s=5.0),
}


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("quiet_s", [0.3, 2.0, 7.5])
def test_a_quiet_period_is_jumped_to_the_stepped_state(name: str, quiet_s: float) -> None:
    jumping, stepping = twins(CASES[name])
    jumping.advance(quiet_s)
    stepping.advance(quiet_s)
    assert_same_motion(jumping, stepping)


def test_a_freewheeling_shaft_under_external_torque_and_damping() -> None:
    motor = MotorParameters(damping_n_m_s_per_rad=0.05)

    def setup(servo: EmulatedServo) -> None:
        servo.external_torque_n_m = 0.2
        torque_on(OperatingMode.CURRENT, GOAL_CURRENT=-10)(servo)

    for arrange in (setup, lambda servo: setattr(servo, "external_torque_n_m", -0.3)):
        jumping, stepping = twins(arrange, motor=motor)
        for chain in (jumping, stepping):
            chain.advance(3.0)
        assert_same_motion(jumping, stepping)


@pytest.mark.parametrize("mode", [OperatingMode.VELOCITY, OperatingMode.POSITION])
def test_the_watchdog_trips_in_the_same_sub_step_inside_a_jump(mode: OperatingMode) -> None:
    goal = {"GOAL_VELOCITY": 150} if mode == OperatingMode.VELOCITY else {"GOAL_POSITION": 2500}
    arm = torque_on(mode, BUS_WATCHDOG=25, **goal)  # 500 ms

    def setup(servo: EmulatedServo) -> None:
        arm(servo)
        servo.note_instruction(0.0)

    jumping, stepping = twins(setup)
    for until_s in (0.499, 0.5005, 0.502, 4.0):
        jumping.advance(until_s)
        stepping.advance(until_s)
        assert jumping.servo(1).watchdog_tripped == stepping.servo(1).watchdog_tripped
        assert_same_motion(jumping, stepping)
    assert jumping.servo(1).watchdog_tripped


def test_a_stuck_shaft_stays_put_through_a_jump() -> None:
    def setup(servo: EmulatedServo) -> None:
        torque_on(OperatingMode.VELOCITY, GOAL_VELOCITY=100)(servo)
        servo.stuck = True

    jumping, stepping = twins(setup)
    for chain in (jumping, stepping):
        chain.advance(5.0)
    assert_same_motion(jumping, stepping)
    assert jumping.servo(1).shaft_position_rad == 0.0


def steps_to_answer_a_read(quiet_s: float, setup: Callable[[EmulatedServo], None]) -> int:
    """Sub-steps the servos integrate to answer a READ after ``quiet_s`` of silence."""
    chain = ServoChain.of_model([1, 2], "XM430-W350")
    chain.advance(0.0)
    for servo in chain.servos:
        setup(servo)
    before = sum(servo.integrated_steps for servo in chain.servos)
    chain.advance(quiet_s)  # what a served emulator does when the request arrives
    read = encode_instruction(1, Instruction.READ, (132).to_bytes(2, "little") + b"\x04\x00")
    assert chain.handle(read, now_s=quiet_s)
    return sum(servo.integrated_steps for servo in chain.servos) - before


@pytest.mark.parametrize("name", ["velocity", "position", "torque off", "pwm"])
def test_the_cost_of_a_reply_does_not_grow_with_the_quiet_time(name: str) -> None:
    short = steps_to_answer_a_read(0.2, CASES[name])
    # Whatever the silence, at most the stepped gap plus a few sub-steps per servo.
    limit = 2 * (50 + 20)
    assert short <= limit
    for quiet_s in (5.0, 60.0, 3600.0):
        assert steps_to_answer_a_read(quiet_s, CASES[name]) <= limit
