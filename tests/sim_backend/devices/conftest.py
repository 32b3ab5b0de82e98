"""An emulated chain behind dynamixel-sdk, in process, on a clock the test moves."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import dynamixel_sdk as sdk
import pytest

from herdsman.drivers.dynamixel.port import SerialPortHandler
from herdsman.sim_backend.devices.dynamixel import InProcessSerial, ServoChain
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo

__all__ = ["Bus", "ManualClock", "make_bus"]


@dataclass
class ManualClock:
    """Simulated time, moved only by the test."""

    now_s: float = 0.0

    def __call__(self) -> float:
        return self.now_s


@dataclass
class Bus:
    """A chain, the in-process port to it, and the SDK objects a driver would hold."""

    chain: ServoChain
    serial: InProcessSerial
    port: SerialPortHandler
    packet: sdk.Protocol2PacketHandler
    clock: ManualClock = field(default_factory=ManualClock)

    def run(self, duration_s: float) -> None:
        """Let simulated time pass (the servos move; no instruction is sent)."""
        self.clock.now_s += duration_s
        self.chain.advance(self.clock.now_s)

    def servo(self, device_id: int) -> EmulatedServo:
        return self.chain.servo(device_id)

    def write1(self, device_id: int, address: int, value: int) -> tuple[int, int]:
        result, error = self.packet.write1ByteTxRx(self.port, device_id, address, value)
        return int(result), int(error)

    def write4(self, device_id: int, address: int, value: int) -> tuple[int, int]:
        result, error = self.packet.write4ByteTxRx(
            self.port, device_id, address, value & 0xFFFFFFFF
        )
        return int(result), int(error)

    def read4_signed(self, device_id: int, address: int) -> tuple[int, int, int]:
        value, result, error = self.packet.read4ByteTxRx(self.port, device_id, address)
        if value >= 1 << 31:
            value -= 1 << 32
        return int(value), int(result), int(error)


MakeBus = Callable[..., Bus]


@pytest.fixture
def make_bus() -> Iterator[MakeBus]:
    """Factory ``make_bus(ids=(1, 2, 3), model="XM430-W350", *, servos=None, …)``.

    Builds a chain (or uses ``servos``), an :class:`InProcessSerial` on a manual clock and a
    :class:`SerialPortHandler` (the SDK's 16 ms latency allowance by default: the machine is
    shared, and a preempted test must not see a timeout), opened at 1 Mbps; every port is
    closed after.
    """
    made: list[Bus] = []

    def make(
        ids: Sequence[int] = (1, 2, 3),
        model: str = "XM430-W350",
        *,
        servos: Sequence[EmulatedServo] | None = None,
        seed: int = 0,
        baud_rate: int = 1_000_000,
        latency_timer_ms: float = 16.0,
        wire_time: bool = False,
    ) -> Bus:
        if servos:
            chain = ServoChain(servos, seed=seed)
        else:
            chain = ServoChain.of_model(ids, model, seed=seed)
        clock = ManualClock()
        chain.advance(clock.now_s)  # start the chain's clock at 0
        serial_port = InProcessSerial(chain, clock=clock, baudrate=baud_rate, wire_time=wire_time)
        port = SerialPortHandler(serial_port, latency_timer_ms=latency_timer_ms)
        assert port.openPort()
        assert port.setBaudRate(baud_rate)
        bus = Bus(chain, serial_port, port, sdk.PacketHandler(2.0), clock)
        made.append(bus)
        return bus

    yield make
    for bus in made:
        bus.port.closePort()
