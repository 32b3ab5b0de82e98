"""The emulated CiA 402 drive checked against CiA 301 (application layer) and CiA 402 (drives).

Every test drives the emulator only through the ``canopen`` package (``RemoteNode`` with its
``SdoClient`` and ``pdo`` maps, built from the drive's EDS) and raw python-can frames on the
virtual channel (the independent clients): no herdsman codec builds or reads a frame.
Sections cited are those of CiA 301 v4.2 and CiA 402 part 2 (CiA 61800-7-201).
"""

from __future__ import annotations

import itertools
import struct
import time
from collections.abc import Iterator
from types import SimpleNamespace

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from herdsman.config.hardware import BusConfig, DeviceConfig
from herdsman.sim_backend.devices.canopen.emulated import CanOpenEmulatedBus

NODE = 5
EDS = "config/data/eds/herdsman_cia402.eds"
UNITS_PER_REV = 65536  # feed constant 0x6092 of the EDS
SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP, FAULT_RESET, HALT = 0x06, 0x07, 0x0F, 0x02, 0x80, 0x100
PROFILE_VELOCITY_MODE = 3


class Client:
    """A canopen master (RemoteNode) and a raw listener on the emulator's channel."""

    def __init__(self, emulated: CanOpenEmulatedBus) -> None:
        self.emulated = emulated
        self.now_s = 0.0
        self.raw = can.Bus(interface="virtual", channel=emulated.bus_config.port)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.02
        self.network.connect(interface="virtual", channel=emulated.bus_config.port)
        self.node = self.network.add_node(NODE, canopen.import_od(EDS, NODE))
        self.node.sdo.RESPONSE_TIMEOUT = 2.0
        self.node.sdo.MAX_RETRIES = 0

    def close(self) -> None:
        """Leave the channel."""
        self.network.disconnect()
        self.raw.shutdown()

    def send(self, can_id: int, data: bytes) -> None:
        """One raw frame (handled by the drives inside this call)."""
        self.raw.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def drain(self) -> list[can.Message]:
        """Every frame the listener got since the last drain."""
        frames = []
        while (message := self.raw.recv(timeout=0.0)) is not None:
            frames.append(message)
        return frames

    def run(self, seconds: float, step_s: float = 0.001) -> list[tuple[float, can.Message]]:
        """Let emulated time pass in steps; the frames seen, with the emulated time."""
        seen = []
        end_s = self.now_s + seconds
        while self.now_s < end_s - 1e-9:
            self.now_s += step_s
            self.emulated.advance(self.now_s)
            seen += [(self.now_s, frame) for frame in self.drain()]
        return seen

    def nmt(self, command: int) -> None:
        """An NMT command to this node (CiA 301 §7.2.8.3.1)."""
        self.send(0x000, bytes((command, NODE)))

    def sdo_raw(self, request: bytes) -> bytes | None:
        """A raw SDO request; the answer on 0x580 + node id, if any."""
        self.drain()
        self.send(0x600 + NODE, request)
        answers = [f for f in self.drain() if f.arbitration_id == 0x580 + NODE]
        return bytes(answers[-1].data) if answers else None

    def enable_velocity_mode(self) -> None:
        """Profile velocity, OPERATION ENABLED, NMT OPERATIONAL."""
        sdo = self.node.sdo
        sdo[0x6060].raw = PROFILE_VELOCITY_MODE
        for command in (SHUTDOWN, SWITCH_ON, ENABLE):
            sdo[0x6040].raw = command
        self.nmt(0x01)


@pytest.fixture
def client() -> Iterator[Client]:
    clock = SimpleNamespace(now_s=0.0)
    bus = BusConfig(name="can", protocol="canopen", interface="socketcan", port="can0")
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="can", id=NODE))]
    emulated = CanOpenEmulatedBus(bus, devices, clock=lambda: clock.now_s)
    made = Client(emulated)
    try:
        yield made
    finally:
        made.close()
        emulated.close()


def _answer(answer: bytes | None) -> bytes:
    assert answer is not None, "no SDO answer"
    return answer


def _abort(answer: bytes | None) -> tuple[int, int, int]:
    assert answer is not None
    assert answer[0] == 0x80, answer
    index, subindex, code = struct.unpack_from("<HBL", answer, 1)
    return index, subindex, code


def _state(statusword: int) -> str:
    """The CiA 402 §6.2 Table 30 state of a statusword."""
    for mask, value, name in (
        (0x4F, 0x00, "NOT READY"),
        (0x4F, 0x40, "SWITCH ON DISABLED"),
        (0x6F, 0x21, "READY TO SWITCH ON"),
        (0x6F, 0x23, "SWITCHED ON"),
        (0x6F, 0x27, "OPERATION ENABLED"),
        (0x6F, 0x07, "QUICK STOP ACTIVE"),
        (0x4F, 0x0F, "FAULT REACTION ACTIVE"),
        (0x4F, 0x08, "FAULT"),
    ):
        if statusword & mask == value:
            return name
    return "undefined"


def test_stopped_answers_only_nmt_and_heartbeat(client: Client) -> None:
    """CiA 301 §7.3.2.2 (NMT states, services per state): STOPPED has NMT and error control only.

    No SDO answer, no PDO, no EMCY, no SYNC reaction; the heartbeat goes on with state 0x04.
    """
    client.node.sdo[0x1017].raw = 10
    client.node.sdo[0x1800][2].raw = 1  # TPDO1 synchronous
    client.nmt(0x01)
    client.nmt(0x02)  # stop
    assert client.sdo_raw(bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0))) is None
    client.send(0x080, b"")
    client.emulated.hardware_fault(NODE)
    frames = [f for _, f in client.run(0.05)]
    ids = {f.arbitration_id for f in frames}
    assert ids == {0x700 + NODE}
    assert all(bytes(f.data) == b"\x04" for f in frames)
    client.nmt(0x80)  # pre-operational: SDO again
    answer = client.sdo_raw(bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0)))
    assert answer is not None
    assert answer[0] & 0xE0 == 0x40


def test_fault_reset_sends_emcy_error_reset(client: Client) -> None:
    """CiA 301 §7.2.7.1 (EMCY): leaving the error sends EMCY 0x0000 with error register 0.

    CiA 402 §6.2 transition 15: a rising edge of controlword bit 7 leaves FAULT.
    """
    client.emulated.hardware_fault(NODE)
    first = [f for f in client.drain() if f.arbitration_id == 0x80 + NODE]
    assert struct.unpack_from("<HB", first[-1].data) == (0x4310, 0x09)
    assert _state(client.node.sdo[0x6041].raw) == "FAULT"
    client.node.sdo[0x6040].raw = 0
    client.drain()
    client.node.sdo[0x6040].raw = FAULT_RESET
    emcys = [f for f in client.drain() if f.arbitration_id == 0x80 + NODE]
    assert [bytes(f.data) for f in emcys] == [bytes(8)]
    assert _state(client.node.sdo[0x6041].raw) == "SWITCH ON DISABLED"
    assert client.node.sdo[0x1001].raw == 0


def test_sync_is_taken_on_the_cob_id_of_0x1005(client: Client) -> None:
    """CiA 301 §7.5.2.5 (COB-ID SYNC): the consumer reacts to the configured id only."""
    client.node.sdo[0x1800][2].raw = 1
    client.node.sdo[0x1005].raw = 0x90
    client.nmt(0x01)
    client.drain()
    client.send(0x080, b"")
    assert not [f for f in client.drain() if f.arbitration_id == 0x180 + NODE]
    client.send(0x090, b"")
    assert [f for f in client.drain() if f.arbitration_id == 0x180 + NODE]
    with pytest.raises(SdoAbortedError) as err:
        client.node.sdo[0x1005].raw = 0x40000080  # bit 30: generate SYNC, not supported
    assert err.value.code == 0x06090030


def test_emcy_goes_on_the_cob_id_of_0x1014_and_bit_31_disables_it(client: Client) -> None:
    """CiA 301 §7.5.2.17 (COB-ID EMCY): id bits fixed while valid; bit 31 = EMCY not valid."""
    with pytest.raises(SdoAbortedError) as err:
        client.node.sdo[0x1014].raw = 0xA5  # changing the id while valid
    assert err.value.code == 0x06090030
    client.node.sdo[0x1014].raw = 0x80000085
    client.drain()
    client.emulated.hardware_fault(NODE)
    assert not client.drain()
    client.node.sdo[0x1014].raw = 0x800000A5
    client.node.sdo[0x1014].raw = 0xA5
    client.drain()
    client.emulated.hardware_fault(NODE)
    assert [f.arbitration_id for f in client.drain()] == [0xA5]


def test_event_timer_sends_an_asynchronous_tpdo_periodically(client: Client) -> None:
    """CiA 301 §7.5.2.35 (TPDO communication, sub-index 5 event timer, ms; type 254/255)."""
    tpdo = client.node.tpdo
    tpdo.read()
    tpdo[1].trans_type = 255
    tpdo[1].event_timer = 20
    tpdo[1].enabled = True
    tpdo[1].save()
    client.nmt(0x01)
    seen = [t for t, f in client.run(0.2) if f.arbitration_id == 0x180 + NODE]
    # The first is sent on entering OPERATIONAL (changed data), then every 20 ms.
    assert 9 <= len(seen) <= 11
    gaps = [b - a for a, b in itertools.pairwise(seen)]
    assert all(gap == pytest.approx(0.02, abs=1.5e-3) for gap in gaps)


def test_inhibit_time_spaces_a_changing_asynchronous_tpdo(client: Client) -> None:
    """CiA 301 §7.5.2.35 (sub-index 3 inhibit time, 100 µs): the minimum gap of a TPDO."""
    tpdo = client.node.tpdo
    tpdo.read()
    tpdo[2].clear()
    tpdo[2].add_variable(0x606C)
    tpdo[2].cob_id = 0x280 + NODE
    tpdo[2].trans_type = 255
    tpdo[2].inhibit_time = 100  # 10 ms
    tpdo[2].enabled = True
    tpdo[2].save()
    with pytest.raises(SdoAbortedError) as err:
        client.node.sdo[0x1801][3].raw = 50  # not while the PDO is valid
    assert err.value.code == 0x06090030
    client.enable_velocity_mode()
    client.node.sdo[0x60FF].raw = UNITS_PER_REV  # accelerating: the data changes every ms
    seen = [t for t, f in client.run(0.1) if f.arbitration_id == 0x280 + NODE]
    gaps = [b - a for a, b in itertools.pairwise(seen)]
    assert len(seen) >= 5
    assert all(gap >= 0.01 - 1e-6 for gap in gaps)


def test_profile_acceleration_and_deceleration_ramp_the_velocity(client: Client) -> None:
    """CiA 402 §12.3 (profile velocity mode): 0x6083 / 0x6084 shape the velocity, units/s²."""
    sdo = client.node.sdo
    sdo[0x6083].raw = UNITS_PER_REV  # 1 rev/s²
    sdo[0x6084].raw = 2 * UNITS_PER_REV
    client.enable_velocity_mode()
    sdo[0x60FF].raw = UNITS_PER_REV  # 1 rev/s
    client.run(0.5, step_s=0.01)
    speed = sdo[0x606C].raw / UNITS_PER_REV
    assert 0.4 < speed < 0.5  # 0.5 rev/s on the ramp, less the velocity loop's lag
    assert not sdo[0x6041].raw & 0x0400  # target not reached
    client.run(0.7, step_s=0.01)
    assert sdo[0x606C].raw / UNITS_PER_REV == pytest.approx(1.0, abs=0.01)
    assert sdo[0x6041].raw & 0x0400
    sdo[0x60FF].raw = 0
    client.run(0.25, step_s=0.01)
    assert 0.45 < sdo[0x606C].raw / UNITS_PER_REV < 0.6  # 2 rev/s² down
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x6083].raw = 0
    assert err.value.code == 0x06090032


def test_quick_stop_brakes_on_0x6085_and_option_code_2_disables(client: Client) -> None:
    """CiA 402 §6.2 transitions 11, 12 and §10.3.4 (0x605A = 2: quick stop ramp, then off)."""
    sdo = client.node.sdo
    sdo[0x6085].raw = UNITS_PER_REV  # 1 rev/s²
    client.enable_velocity_mode()
    sdo[0x60FF].raw = UNITS_PER_REV
    client.run(0.5, step_s=0.01)
    sdo[0x6040].raw = QUICK_STOP
    assert _state(sdo[0x6041].raw) == "QUICK STOP ACTIVE"
    client.run(0.5, step_s=0.01)
    assert _state(sdo[0x6041].raw) == "QUICK STOP ACTIVE"
    assert sdo[0x606C].raw > 0
    client.run(1.0, step_s=0.01)
    assert _state(sdo[0x6041].raw) == "SWITCH ON DISABLED"


def test_quick_stop_option_code_6_holds_quick_stop_active(client: Client) -> None:
    """CiA 402 §10.3.4 (0x605A = 6: stay in QUICK STOP ACTIVE) and transition 16."""
    sdo = client.node.sdo
    sdo[0x605A].raw = 6
    client.enable_velocity_mode()
    sdo[0x60FF].raw = UNITS_PER_REV
    client.run(0.3, step_s=0.01)
    sdo[0x6040].raw = QUICK_STOP
    client.run(0.8, step_s=0.01)
    statusword = sdo[0x6041].raw
    assert _state(statusword) == "QUICK STOP ACTIVE"
    assert statusword & 0x0400  # stopped: target reached
    sdo[0x6040].raw = ENABLE
    assert _state(sdo[0x6041].raw) == "OPERATION ENABLED"
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x605A].raw = 9
    assert err.value.code == 0x06090030


def test_halt_stops_on_the_profile_deceleration_and_stays_enabled(client: Client) -> None:
    """CiA 402 §6.3.1 (controlword bit 8 halt) and §12.3: stop on 0x6084, stay enabled."""
    sdo = client.node.sdo
    sdo[0x6084].raw = UNITS_PER_REV
    client.enable_velocity_mode()
    sdo[0x60FF].raw = UNITS_PER_REV
    client.run(0.5, step_s=0.01)
    sdo[0x6040].raw = ENABLE | HALT
    client.run(0.3, step_s=0.01)
    assert sdo[0x606C].raw > 0.5 * UNITS_PER_REV  # still braking at 1 rev/s²
    client.run(1.5, step_s=0.01)
    statusword = sdo[0x6041].raw
    assert _state(statusword) == "OPERATION ENABLED"
    assert abs(sdo[0x606C].raw) <= 1
    assert statusword & 0x0400


def test_statusword_bits_follow_the_state_machine(client: Client) -> None:
    """CiA 402 §6.2 (state machine, Table 30) and §6.3.2 (statusword bits 4, 7, 9, 10, 11)."""
    sdo = client.node.sdo
    statusword = sdo[0x6041].raw
    assert _state(statusword) == "SWITCH ON DISABLED"
    assert statusword & 0x0200  # remote
    sdo[0x6040].raw = ENABLE  # not a transition from SWITCH ON DISABLED
    assert _state(sdo[0x6041].raw) == "SWITCH ON DISABLED"
    sdo[0x6040].raw = SHUTDOWN
    assert _state(sdo[0x6041].raw) == "READY TO SWITCH ON"
    assert sdo[0x6041].raw & 0x0010  # voltage enabled
    client.enable_velocity_mode()
    assert _state(sdo[0x6041].raw) == "OPERATION ENABLED"
    sdo[0x60FF].raw = 2 * sdo[0x607F].raw
    assert sdo[0x6041].raw & 0x0800  # internal limit active: the target is clamped
    assert not sdo[0x6041].raw & 0x0080  # no warning
    sdo[0x6040].raw = SWITCH_ON  # 5: disable operation
    assert _state(sdo[0x6041].raw) == "SWITCHED ON"
    sdo[0x6040].raw = 0x00  # 10: disable voltage
    assert _state(sdo[0x6041].raw) == "SWITCH ON DISABLED"


def test_modes_display_follows_and_supported_modes_are_the_accepted_ones(client: Client) -> None:
    """CiA 402 §6.4 (0x6060 / 0x6061) and §6.5 (0x6502 supported drive modes, bit n-1)."""
    sdo = client.node.sdo
    supported = sdo[0x6502].raw
    for mode in range(1, 11):
        if supported >> (mode - 1) & 1:
            sdo[0x6060].raw = mode
            assert sdo[0x6061].raw == mode
        else:
            with pytest.raises(SdoAbortedError) as err:
                sdo[0x6060].raw = mode
            assert err.value.code == 0x06090030


def test_abort_for_a_bad_command_specifier_names_the_request(client: Client) -> None:
    """CiA 301 §7.2.4.3.17 (SDO abort transfer): the multiplexer is the request's, else 0."""
    assert client.node.sdo[0x1018][1].raw == 0x48455244  # a transfer before
    assert _abort(client.sdo_raw(bytes((0xE0, 0x40, 0x60, 0, 0, 0, 0, 0)))) == (0, 0, 0x05040001)
    # A segment with no transfer in progress: no multiplexer either.
    assert _abort(client.sdo_raw(bytes((0x60, 0, 0, 0, 0, 0, 0, 0)))) == (0, 0, 0x05040001)
    # Block download initiate (§7.2.4.3.9), not implemented: refused, naming 0x6040:00.
    answer = client.sdo_raw(bytes((0xC2, 0x40, 0x60, 0, 2, 0, 0, 0)))
    assert _abort(answer) == (0x6040, 0, 0x05040001)


@pytest.mark.parametrize(
    ("request_frame", "expected"),
    [
        (bytes((0x40, 0x00, 0x20, 0, 0, 0, 0, 0)), (0x2000, 0, 0x06020000)),
        (bytes((0x40, 0x18, 0x10, 9, 0, 0, 0, 0)), (0x1018, 9, 0x06090011)),
        (bytes((0x2B, 0x41, 0x60, 0, 0, 0, 0, 0)), (0x6041, 0, 0x06010002)),
        (bytes((0x23, 0x40, 0x60, 0, 6, 0, 0, 0)), (0x6040, 0, 0x06070012)),
        (bytes((0x2F, 0x40, 0x60, 0, 6, 0, 0, 0)), (0x6040, 0, 0x06070013)),
        (bytes((0x2F, 0x60, 0x60, 0, 99, 0, 0, 0)), (0x6060, 0, 0x06090030)),
        (bytes((0x21, 0x40, 0x60, 0, 4, 0, 0, 0)), (0x6040, 0, 0x06070012)),
    ],
    ids=["no object", "no subindex", "read only", "too long", "too short", "value", "seg size"],
)
def test_sdo_abort_codes(
    client: Client, request_frame: bytes, expected: tuple[int, int, int]
) -> None:
    """CiA 301 §7.2.4.3.17 Table 22 (SDO abort codes), each with the request's multiplexer."""
    assert _abort(client.sdo_raw(request_frame)) == expected


def test_expedited_and_segmented_transfers(client: Client) -> None:
    """CiA 301 §7.2.4.3.3-7 (download / upload, expedited and segmented)."""
    sdo = client.node.sdo
    assert sdo.upload(0x1008, 0) == b"herdsman CiA 402 drive"  # segmented upload
    sdo.download(0x6040, 0, b"\x06\x00", force_segment=True)  # segmented download
    assert _state(sdo[0x6041].raw) == "READY TO SWITCH ON"
    sdo[0x6081].raw = 123456  # expedited
    assert sdo[0x6081].raw == 123456
    # A segment whose toggle bit does not alternate (§7.2.4.3.5): 0x05030000, named.
    assert _answer(client.sdo_raw(bytes((0x40, 0x08, 0x10, 0, 0, 0, 0, 0))))[0] == 0x41
    assert _answer(client.sdo_raw(bytes((0x60, 0, 0, 0, 0, 0, 0, 0))))[0] & 0xE0 == 0x00
    assert _abort(client.sdo_raw(bytes((0x60, 0, 0, 0, 0, 0, 0, 0)))) == (0x1008, 0, 0x05030000)


def test_pdo_mapping_only_while_the_pdo_is_not_valid(client: Client) -> None:
    """CiA 301 §7.5.2.36 (PDO mapping): the procedure, and 0x06040041 / 42 / 43."""
    sdo = client.node.sdo
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x1A00][0].raw = 0  # TPDO1 is valid
    assert err.value.code == 0x06040043
    sdo[0x1800][1].raw = 0x80000180 + NODE
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x1A00][1].raw = 0x60640020  # sub-index 0 is not 0 yet
    assert err.value.code == 0x06040043
    sdo[0x1A00][0].raw = 0
    for value, code in (
        (0x60760020, 0x06040041),  # rated torque: not mappable
        (0x20000010, 0x06020000),  # no such object
        (0x60640010, 0x06040043),  # length is not the object's
    ):
        with pytest.raises(SdoAbortedError) as err:
            sdo[0x1A00][1].raw = value
        assert err.value.code == code
    for sub in (1, 2, 3):
        sdo[0x1A00][sub].raw = 0x60640020
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x1A00][0].raw = 3  # 96 bits
    assert err.value.code == 0x06040042
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x1A00][0].raw = 9
    assert err.value.code == 0x06090031
    sdo[0x1A00][0].raw = 2
    sdo[0x1800][1].raw = 0x180 + NODE
    sdo[0x1400][1].raw = 0x80000200 + NODE
    sdo[0x1600][0].raw = 0
    with pytest.raises(SdoAbortedError) as err:
        sdo[0x1600][1].raw = 0x60410010  # statusword cannot be received
    assert err.value.code == 0x06040041


def test_heartbeat_producer_follows_0x1017(client: Client) -> None:
    """CiA 301 §7.2.8.3.2.1 (heartbeat) and §7.5.2.28 (0x1017, ms; 0 = off)."""
    client.node.sdo[0x1017].raw = 50
    beats = [(t, f) for t, f in client.run(0.2, step_s=0.005) if f.arbitration_id == 0x700 + NODE]
    assert len(beats) == 4
    assert all(bytes(f.data) == b"\x7f" for _, f in beats)  # PRE-OPERATIONAL
    client.nmt(0x01)
    beats = [f for _, f in client.run(0.1, step_s=0.005) if f.arbitration_id == 0x700 + NODE]
    assert [bytes(f.data) for f in beats] == [b"\x05", b"\x05"]
    client.node.sdo[0x1017].raw = 0
    assert not [f for _, f in client.run(0.2, step_s=0.01) if f.arbitration_id == 0x700 + NODE]


def test_with_wire_time_an_sdo_answer_follows_both_frames_on_the_wire() -> None:
    """CiA 301 §7.2.4.3.3 (expedited upload: one request, one response frame of 8 bytes).

    At 10 kbit/s each 8-byte frame holds the wire for 135 bits (ISO 11898-1 worst-case
    stuffing), so the answer cannot come sooner than 27 ms after the request went out. A
    lower bound only: a busy host makes it later, never earlier.
    """
    bus = BusConfig(
        name="can", protocol="canopen", interface="socketcan", port="can0", baud_rate=10_000
    )
    robot = SimpleNamespace(motor_time_constant_s=0.05)
    devices = [SimpleNamespace(robot=robot, device=DeviceConfig(bus="can", id=NODE))]
    emulated = CanOpenEmulatedBus(bus, devices, clock=lambda: 0.0, wire_time=True)
    made = Client(emulated)
    try:
        assert emulated.wire is not None
        frames_before = emulated.wire.frames
        started_s = time.perf_counter()
        assert made.node.sdo[0x1000].raw == 0x00020192
        assert time.perf_counter() - started_s >= 2 * 135 / 10_000
        assert emulated.wire.frames - frames_before == 2
    finally:
        made.close()
        emulated.close()
