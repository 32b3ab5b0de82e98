"""Emulated Dynamixel Protocol 2.0 servos: a core with no I/O, transports, a served process.

Layers (each usable alone)::

    EmulatedServo       one servo: control-table memory and rules, motor model      servo
                        (closed forms of the motor over a quiet bus)                 catch_up
    ServoChain          servos on a bus: bytes in → status packets out, faults      chain
    InProcessSerial     pyserial-like port for unit tests and in-process HIL        transports
    PtyServer/TcpServer the chain behind a pseudo-terminal or a TCP port            servers
    EmulatorProcess     a served chain in a child process, started and stopped      process

``python -m sim_backend.devices.dynamixel --ids 1 2 --model XM430-W350 --pty`` serves a chain
until killed and prints ``listening pty=/dev/pts/N`` (or ``--tcp PORT`` → ``listening
tcp=127.0.0.1:PORT``).

The codec is the drivers' own (:mod:`herdsman.drivers.dynamixel.protocol`) and the control tables
are :data:`herdsman.drivers.dynamixel.control_table.MODELS`, so the emulator and the driver agree on
every byte by construction; the tests check both against the ROBOTIS e-manual examples and
against dynamixel-sdk itself.

Example (in process)::

    chain = ServoChain.of_model([1, 2], "XL430-W250")
    port = SerialPortHandler(InProcessSerial(chain), latency_timer_ms=1.0)
    port.openPort()
    model_number, result, error = dynamixel_sdk.PacketHandler(2.0).ping(port, 1)
"""

from herdsman.sim_backend.devices.dynamixel.chain import (
    ChainFaults,
    ReplyChunk,
    ServoChain,
    wire_time_s,
)
from herdsman.sim_backend.devices.dynamixel.process import EmulatorProcess, EmulatorStartError
from herdsman.sim_backend.devices.dynamixel.servers import (
    PtyServer,
    TcpServer,
    serve_pty,
    serve_tcp,
)
from herdsman.sim_backend.devices.dynamixel.servo import (
    BUS_WATCHDOG_UNIT_S,
    RETURN_DELAY_UNIT_S,
    EmulatedServo,
    MotorParameters,
)
from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial, schedule_replies

__all__ = [
    "BUS_WATCHDOG_UNIT_S",
    "RETURN_DELAY_UNIT_S",
    "ChainFaults",
    "EmulatedServo",
    "EmulatorProcess",
    "EmulatorStartError",
    "InProcessSerial",
    "MotorParameters",
    "PtyServer",
    "ReplyChunk",
    "ServoChain",
    "TcpServer",
    "schedule_replies",
    "serve_pty",
    "serve_tcp",
    "wire_time_s",
]
