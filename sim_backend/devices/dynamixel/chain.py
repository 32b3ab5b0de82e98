r"""A chain of emulated servos on one bus: bytes in, status packets out, fault injection.

:class:`ServoChain` is the core the transports wrap: it parses instruction packets with the
drivers' own :class:`~herdsman.drivers.dynamixel.protocol.PacketParser`, executes them on its
:class:`~herdsman.sim_backend.devices.dynamixel.servo.EmulatedServo` objects and answers per
Protocol
2.0 (ROBOTIS e-manual, https://emanual.robotis.com/docs/en/dxl/protocol2/):

- PING answered whatever the Status Return Level; a broadcast PING by every servo in ID
  order. READ, SYNC_READ, BULK_READ, FAST_SYNC_READ and FAST_BULK_READ answered at level
  ≥ 1; everything else at level 2. Broadcast READ / WRITE / REG_WRITE / ACTION / REBOOT get
  no status. SYNC_WRITE and BULK_WRITE never get one.
- SYNC_READ and BULK_READ: one status per listed servo, in the order listed (a missing or
  mute servo is skipped; the others still answer). FAST_SYNC_READ / FAST_BULK_READ: one
  combined status built servo by servo; it stops at the first listed servo that is missing,
  mute or whose firmware lacks the instruction, so the driver sees a truncated packet.
- A servo hears a packet only if it is not mute, not rebooting and (when the transport
  tells the chain its baud rate) set to the same baud rate.
- CONTROL TABLE BACKUP (0x20) is answered like WRITE (see
  :meth:`~herdsman.sim_backend.devices.dynamixel.servo.EmulatedServo.backup`).
- An instruction reaches a servo (and feeds its Bus Watchdog) when it is addressed to its
  ID, to the broadcast ID, or lists it (sync and bulk instructions).

Time is whatever the caller passes: simulated time under HIL, wall time when served.
:meth:`ServoChain.advance` integrates every motor in fixed 1 ms sub-steps, jumping over the
sub-steps of a long quiet period in closed form where it can, so its cost does not grow with
the time since the last instruction. The first time given (to :meth:`~ServoChain.advance`
or :meth:`~ServoChain.respond`) starts the clock.

:class:`ChainFaults` (``chain.faults``) injects, at run time and from a seeded generator:
lost requests, lost or corrupted replies, extra reply delay, mute ids, overheating (the
hardware-error path) and a stuck shaft.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Final

from herdsman.drivers.dynamixel.control_table import HardwareError, ModelInfo, model_by_name
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    ErrorCode,
    FastReadEntry,
    Instruction,
    Packet,
    PacketParser,
    encode_fast_read_status_segments,
    encode_status,
    parse_bulk_read_parameters,
    parse_read_parameters,
    parse_sync_read_parameters,
    parse_sync_write_parameters,
    parse_write_parameters,
)
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo, MotorParameters

__all__ = ["ChainFaults", "ReplyChunk", "ServoChain", "wire_time_s"]

_READ_INSTRUCTIONS: Final = frozenset(
    {
        Instruction.READ,
        Instruction.SYNC_READ,
        Instruction.BULK_READ,
        Instruction.FAST_SYNC_READ,
        Instruction.FAST_BULK_READ,
    }
)
_GROUP_INSTRUCTIONS: Final = _READ_INSTRUCTIONS - {Instruction.READ} | {
    Instruction.SYNC_WRITE,
    Instruction.BULK_WRITE,
}
_FACTORY_RESET_ALL: Final = 0xFF
CONTROL_TABLE_BACKUP: Final = 0x20
"""Instruction byte of Control Table Backup (e-manual, Protocol 2.0)."""


def wire_time_s(n_bytes: int, baud_rate: int, *, bits_per_byte: int = 10) -> float:
    """Time to send ``n_bytes`` on a UART line (8N1: start + 8 data + stop = 10 bits).

    Raises:
        ValueError: A non-positive baud rate.
    """
    if baud_rate <= 0:
        raise ValueError(f"baud rate must be positive, got {baud_rate}")
    return n_bytes * bits_per_byte / baud_rate


@dataclass(frozen=True)
class ReplyChunk:
    """Bytes one servo puts on the bus in answer to an instruction.

    Attributes:
        device_id: The servo that sends them.
        data: A whole status packet, or one servo's segment of a fast-read status.
        return_delay_s: Bus idle time before the servo starts sending (its Return Delay
            Time; 0 for the later segments of a fast-read status).
        extra_delay_s: Additional delay injected by :class:`ChainFaults` (first chunk only).
        continues: This chunk continues the previous chunk's packet (fast-read segments).
    """

    device_id: int
    data: bytes
    return_delay_s: float
    extra_delay_s: float = 0.0
    continues: bool = False


class ChainFaults:
    """Faults injected into a chain, changeable at any time; random draws are seeded.

    Attributes:
        drop_probability: Chance that a status packet is lost (a fast-read status as a whole).
        drop_request_probability: Chance that an instruction packet is lost before any servo
            hears it.
        corrupt_probability: Chance that one byte of a status packet is changed.
        extra_delay_s: Extra time before every reply starts.
        mute_ids: Servos that hear nothing and never answer (as if disconnected).
    """

    def __init__(self, chain: ServoChain, *, seed: int = 0) -> None:
        self._chain = chain
        self._seed = seed
        self._rng = random.Random(seed)
        self.drop_probability = 0.0
        self.drop_request_probability = 0.0
        self.corrupt_probability = 0.0
        self.extra_delay_s = 0.0
        self.mute_ids: set[int] = set()
        self.dropped_replies = 0
        self.dropped_requests = 0
        self.corrupted_replies = 0

    def mute(self, device_id: int) -> None:
        """Make a servo deaf and silent until :meth:`unmute` or :meth:`clear`."""
        self.mute_ids.add(device_id)

    def unmute(self, device_id: int) -> None:
        """Undo :meth:`mute`."""
        self.mute_ids.discard(device_id)

    def overheat(self, device_id: int) -> None:
        """Raise the overheating hardware error: torque off, alert bit, latched to REBOOT.

        Raises:
            KeyError: No servo has that ID.
        """
        self._chain.servo(device_id).inject_hardware_error(HardwareError.OVERHEATING)

    def hardware_error(self, device_id: int, bits: int) -> None:
        """Raise any hardware error bits on a servo (see :class:`HardwareError`).

        Raises:
            KeyError: No servo has that ID.
        """
        self._chain.servo(device_id).inject_hardware_error(bits)

    def stuck(self, device_id: int, stuck: bool = True) -> None:
        """Jam (or free) a servo's shaft: it stops turning and reports zero velocity.

        Raises:
            KeyError: No servo has that ID.
        """
        self._chain.servo(device_id).stuck = stuck

    def clear(self) -> None:
        """Remove every fault: probabilities and delay to 0, no mute or stuck servo.

        Hardware errors already raised stay latched until the servo is rebooted, as on the
        device.
        """
        self.drop_probability = 0.0
        self.drop_request_probability = 0.0
        self.corrupt_probability = 0.0
        self.extra_delay_s = 0.0
        self.mute_ids.clear()
        for servo in self._chain.servos:
            servo.stuck = False

    def reseed(self, seed: int) -> None:
        """Restart the random draws from ``seed``."""
        self._seed = seed
        self._rng = random.Random(seed)

    def lose_request(self) -> bool:
        """Draw whether the next instruction is lost (counted)."""
        chance = self.drop_request_probability
        if chance > 0.0 and self._rng.random() < chance:
            self.dropped_requests += 1
            return True
        return False

    def apply(self, chunks: list[ReplyChunk]) -> list[ReplyChunk]:
        """The replies as the bus delivers them: some lost, some corrupted, delayed."""
        if not chunks:
            return chunks
        packets: list[list[ReplyChunk]] = []
        for chunk in chunks:
            if chunk.continues and packets:
                packets[-1].append(chunk)
            else:
                packets.append([chunk])
        out: list[ReplyChunk] = []
        for packet in packets:
            if self.drop_probability > 0.0 and self._rng.random() < self.drop_probability:
                self.dropped_replies += 1
                continue
            if self.corrupt_probability > 0.0 and self._rng.random() < self.corrupt_probability:
                packet = self._corrupt(packet)
                self.corrupted_replies += 1
            out.extend(packet)
        if out and self.extra_delay_s > 0.0:
            out[0] = replace(out[0], extra_delay_s=self.extra_delay_s)
        return out

    def _corrupt(self, packet: list[ReplyChunk]) -> list[ReplyChunk]:
        index = self._rng.randrange(len(packet))
        data = bytearray(packet[index].data)
        position = self._rng.randrange(len(data))
        data[position] ^= self._rng.randrange(1, 256)
        packet = list(packet)
        packet[index] = replace(packet[index], data=bytes(data))
        return packet


class ServoChain:
    """Emulated servos sharing one bus.

    Args:
        servos: The servos (unique IDs).
        return_delay_override_s: If set, every reply waits this long instead of the servo's
            Return Delay Time.
        seed: Seed of :attr:`faults`' random draws.
        step_s: Integration sub-step of :meth:`advance`.
        idle_reset_s: A partial instruction older than this is discarded when new bytes come
            (as a servo's receive timeout would).
        jump_after_steps: A gap of more sub-steps than this is jumped over in closed form
            where the motors allow (:meth:`EmulatedServo.fast_forward`), so a reply after a
            long quiet period costs no more than one after a short one; shorter gaps are
            integrated sub-step by sub-step.

    Attributes:
        faults: The chain's :class:`ChainFaults`.
        parser: The parser fed by :meth:`respond` (its counters tell what was dropped).
        step_s: Integration sub-step.
        jump_after_steps: See the arguments.

    Raises:
        ValueError: No servos, two with the same ID, a non-positive ``step_s`` or a negative
            ``jump_after_steps``.
    """

    def __init__(
        self,
        servos: Iterable[EmulatedServo],
        *,
        return_delay_override_s: float | None = None,
        seed: int = 0,
        step_s: float = 0.001,
        idle_reset_s: float = 0.05,
        jump_after_steps: int = 50,
    ) -> None:
        self._servos = tuple(servos)
        if not self._servos:
            raise ValueError("a servo chain needs at least one servo")
        ids = [servo.device_id for servo in self._servos]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids must be unique, got {ids}")
        if not step_s > 0.0:
            raise ValueError(f"step_s must be positive, got {step_s!r}")
        if jump_after_steps < 0:
            raise ValueError(f"jump_after_steps must be ≥ 0, got {jump_after_steps!r}")
        self.return_delay_override_s = return_delay_override_s
        self.step_s = step_s
        self.idle_reset_s = idle_reset_s
        self.jump_after_steps = jump_after_steps
        self.faults = ChainFaults(self, seed=seed)
        self.parser = PacketParser()
        self._time_s: float | None = None
        self._last_rx_s: float | None = None

    @classmethod
    def of_model(
        cls,
        device_ids: Sequence[int],
        model: ModelInfo | str,
        *,
        seed: int = 0,
        return_delay_override_s: float | None = None,
        motor: MotorParameters | None = None,
        firmware_version: int | None = None,
        baud_rate_bps: int = 1_000_000,
        return_delay_time_s: float = 500e-6,
    ) -> ServoChain:
        """A chain of identical servos with the given IDs.

        Args:
            device_ids: IDs, one servo each.
            model: A :class:`ModelInfo` or a model name (``"XM430-W350"``).
            seed: Seed of the fault draws.
            return_delay_override_s: See the class.
            motor: Motor parameters of every servo.
            firmware_version: Firmware every servo reports (``None``: the model's default).
            baud_rate_bps: Initial baud rate of every servo.
            return_delay_time_s: Initial Return Delay Time of every servo.

        Raises:
            UnknownModelError: An unknown model name.
            ValueError: See :class:`EmulatedServo` and the class.
        """
        info = model_by_name(model) if isinstance(model, str) else model
        servos = [
            EmulatedServo(
                device_id,
                info,
                motor=motor,
                firmware_version=firmware_version,
                baud_rate_bps=baud_rate_bps,
                return_delay_time_s=return_delay_time_s,
            )
            for device_id in device_ids
        ]
        return cls(servos, seed=seed, return_delay_override_s=return_delay_override_s)

    # --- access --------------------------------------------------------------------------

    @property
    def servos(self) -> tuple[EmulatedServo, ...]:
        """Every servo, in construction order."""
        return self._servos

    @property
    def ids(self) -> tuple[int, ...]:
        """Present IDs, in construction order."""
        return tuple(servo.device_id for servo in self._servos)

    @property
    def time_s(self) -> float | None:
        """The chain's clock, or ``None`` before the first time was given."""
        return self._time_s

    @property
    def last_instruction_s(self) -> float | None:
        """When an instruction last reached any servo (``None`` before the first)."""
        times = [s.last_instruction_s for s in self._servos if s.last_instruction_s is not None]
        return max(times) if times else None

    def servo(self, device_id: int) -> EmulatedServo:
        """The servo whose present ID is ``device_id``.

        Raises:
            KeyError: No servo has that ID (the present IDs named).
        """
        for servo in self._servos:
            if servo.device_id == device_id:
                return servo
        raise KeyError(f"no emulated servo with id {device_id}; ids: {list(self.ids)}")

    # --- time ----------------------------------------------------------------------------

    def advance(self, until_s: float) -> None:
        """Integrate every motor from the chain's time to ``until_s`` in sub-steps.

        The first call only starts the clock. Earlier times are ignored (time never runs
        backwards). Past :attr:`jump_after_steps` sub-steps, the whole ones are left to each
        servo's :meth:`~EmulatedServo.fast_forward` (the servos do not interact).
        """
        if self._time_s is None:
            self._start_clock(until_s)
            return
        now = self._time_s
        if until_s <= now:
            return
        step = self.step_s
        servos = self._servos
        whole = int((until_s - now) / step)
        if whole > self.jump_after_steps:
            for servo in servos:
                servo.fast_forward(whole, step)
            now += whole * step
        while until_s - now > 1e-12:
            dt = min(step, until_s - now)
            for servo in servos:
                servo.step(dt)
            now += dt
        self._time_s = until_s

    def _start_clock(self, now_s: float) -> None:
        self._time_s = now_s
        for servo in self._servos:
            servo.start_clock(now_s)

    # --- bytes in, bytes out -------------------------------------------------------------

    def handle(self, request: bytes, *, now_s: float, baud_rate: int | None = None) -> bytes:
        """Feed received bytes; return every byte the servos send back, concatenated.

        Args:
            request: Bytes from the bus master (any split of packets).
            now_s: The time they arrived.
            baud_rate: The master's baud rate; servos set to another rate do not hear.
        """
        chunks = self.respond(request, now_s=now_s, baud_rate=baud_rate)
        return b"".join(chunk.data for chunk in chunks)

    def respond(
        self,
        request: bytes,
        *,
        now_s: float,
        baud_rate: int | None = None,
        parser: PacketParser | None = None,
    ) -> list[ReplyChunk]:
        """Like :meth:`handle`, but the replies are returned with their delays.

        Args:
            request: Bytes from the bus master.
            now_s: The time they arrived.
            baud_rate: The master's baud rate, or ``None`` to skip the check.
            parser: Parser to feed instead of :attr:`parser` (one per connection).
        """
        if self._time_s is None:
            self._start_clock(now_s)
        parser = self.parser if parser is None else parser
        if (
            parser.pending
            and self._last_rx_s is not None
            and now_s - self._last_rx_s > self.idle_reset_s
        ):
            parser.reset()
        self._last_rx_s = now_s
        chunks: list[ReplyChunk] = []
        for packet in parser.feed(request):
            if packet.is_status or self.faults.lose_request():
                continue
            chunks.extend(self._execute(packet, now_s, baud_rate))
        return self.faults.apply(chunks)

    # --- execution -----------------------------------------------------------------------

    def _listening(self, now_s: float, baud_rate: int | None) -> dict[int, EmulatedServo]:
        mute = self.faults.mute_ids
        return {
            servo.device_id: servo
            for servo in self._servos
            if servo.device_id not in mute
            and not servo.is_silent(now_s)
            and (baud_rate is None or servo.baud_rate_bps == baud_rate)
        }

    def _delay(self, servo: EmulatedServo) -> float:
        override = self.return_delay_override_s
        return servo.return_delay_s if override is None else override

    def _status(self, servo: EmulatedServo, error: int, parameters: bytes = b"") -> ReplyChunk:
        data = encode_status(servo.device_id, servo.status_error(error), parameters)
        return ReplyChunk(servo.device_id, data, self._delay(servo))

    @staticmethod
    def _reach(servo: EmulatedServo, now_s: float) -> None:
        servo.check_watchdog(now_s)
        servo.note_instruction(now_s)

    def _execute(self, packet: Packet, now_s: float, baud_rate: int | None) -> list[ReplyChunk]:
        servos = self._listening(now_s, baud_rate)
        instruction = packet.instruction
        if packet.device_id == BROADCAST_ID:
            if instruction in _GROUP_INSTRUCTIONS:
                return self._group(packet, servos, now_s)
            out: list[ReplyChunk] = []
            for device_id in sorted(servos):
                listener = servos[device_id]
                self._reach(listener, now_s)
                answer = self._single(listener, packet, now_s)
                # Only PING is answered when broadcast (e-manual, Packet ID).
                if instruction == Instruction.PING and answer is not None:
                    out.append(answer)
            return out
        target = servos.get(packet.device_id)
        if target is None:
            return []
        self._reach(target, now_s)
        # The level in force when the packet arrived decides (a write may change it).
        answers = self._answers(target, instruction)
        reply: ReplyChunk | None
        if instruction in _GROUP_INSTRUCTIONS:
            reply = self._status(target, ErrorCode.INSTRUCTION)
        else:
            reply = self._single(target, packet, now_s)
        if reply is None or not answers:
            return []
        return [reply]

    @staticmethod
    def _answers(servo: EmulatedServo, instruction: int) -> bool:
        level = servo.status_return_level
        if instruction == Instruction.PING:
            return True
        if instruction in _READ_INSTRUCTIONS:
            return level >= 1
        return level >= 2

    def _single(self, servo: EmulatedServo, packet: Packet, now_s: float) -> ReplyChunk | None:
        """Execute a one-servo instruction; the status it would answer with."""
        instruction, parameters = packet.instruction, packet.parameters
        device_id = servo.device_id
        try:
            if instruction == Instruction.PING:
                return self._status(servo, ErrorCode.NONE, servo.ping())
            if instruction == Instruction.READ:
                address, length = parse_read_parameters(parameters)
                error, data = servo.read(address, length)
                return self._status(servo, error, data)
            if instruction == Instruction.WRITE:
                address, data = parse_write_parameters(parameters)
                error = servo.write(address, data)
            elif instruction == Instruction.REG_WRITE:
                address, data = parse_write_parameters(parameters)
                error = servo.reg_write(address, data)
            elif instruction == Instruction.ACTION:
                error = servo.action()
            elif instruction == Instruction.REBOOT:
                reply = self._status(servo, ErrorCode.NONE)
                servo.reboot(now_s=now_s)
                return reply
            elif instruction == Instruction.FACTORY_RESET:
                option = parameters[0] if len(parameters) == 1 else -1
                if packet.device_id == BROADCAST_ID and option == _FACTORY_RESET_ALL:
                    return None  # refused from X firmware 42 (e-manual, Factory Reset)
                reply = self._status(servo, ErrorCode.NONE)
                error = servo.factory_reset(option, now_s=now_s)
                return reply if not error else self._status(servo, error)
            elif instruction == Instruction.CLEAR:
                error = servo.clear(parameters)
            elif instruction == CONTROL_TABLE_BACKUP:
                error = servo.backup(parameters)
            else:
                error = ErrorCode.INSTRUCTION
        except ValueError:
            error = ErrorCode.INSTRUCTION
        # The status of an ID change comes from the old ID.
        data = encode_status(device_id, servo.status_error(error))
        return ReplyChunk(device_id, data, self._delay(servo))

    def _group(
        self, packet: Packet, servos: dict[int, EmulatedServo], now_s: float
    ) -> list[ReplyChunk]:
        instruction, parameters = packet.instruction, packet.parameters
        try:
            if instruction in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
                address, length, ids = parse_sync_read_parameters(parameters)
                requests = [(i, address, length) for i in ids]
            elif instruction in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
                requests = [
                    (e.device_id, e.address, e.length)
                    for e in parse_bulk_read_parameters(parameters)
                ]
            elif instruction == Instruction.SYNC_WRITE:
                address, _, records = parse_sync_write_parameters(parameters)
                for device_id, data in records.items():
                    target = servos.get(device_id)
                    if target is not None:
                        self._reach(target, now_s)
                        target.write(address, data)
                return []
            else:
                for device_id, address, data in _bulk_write_records(parameters):
                    target = servos.get(device_id)
                    if target is not None:
                        self._reach(target, now_s)
                        target.write(address, data)
                return []
        except ValueError:
            return []  # a malformed broadcast: nobody can answer it
        if instruction in (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ):
            return self._fast_read(requests, servos, now_s)
        out: list[ReplyChunk] = []
        for device_id, address, length in requests:
            target = servos.get(device_id)
            if target is None:
                continue
            self._reach(target, now_s)
            if target.status_return_level >= 1:
                error, data = target.read(address, length)
                out.append(self._status(target, error, data))
        return out

    def _fast_read(
        self,
        requests: list[tuple[int, int, int]],
        servos: dict[int, EmulatedServo],
        now_s: float,
    ) -> list[ReplyChunk]:
        entries: list[FastReadEntry] = []
        senders: list[EmulatedServo] = []
        for device_id, _, _ in requests:
            target = servos.get(device_id)
            if target is not None:
                self._reach(target, now_s)
        for device_id, address, length in requests:
            target = servos.get(device_id)
            if (
                target is None
                or target.status_return_level < 1
                or not target.model.fast_sync_read_available(target.firmware_version)
            ):
                break  # the next servo waits for this one's segment forever
            error, data = target.read(address, length)
            if error:
                data = bytes(length)
            entries.append(FastReadEntry(device_id, target.status_error(error), data))
            senders.append(target)
        if not entries:
            return []
        # The combined LEN covers every requested servo, so a break leaves it truncated.
        planned = [FastReadEntry(i, 0, bytes(n)) for i, _, n in requests]
        planned[: len(entries)] = entries
        segments = encode_fast_read_status_segments(planned)[: len(entries)]
        return [
            ReplyChunk(
                sender.device_id,
                segment,
                self._delay(sender) if index == 0 else 0.0,
                continues=index > 0,
            )
            for index, (sender, segment) in enumerate(zip(senders, segments, strict=True))
        ]


def _bulk_write_records(parameters: bytes) -> list[tuple[int, int, bytes]]:
    """``(id, address, data)`` records of a BULK_WRITE.

    Raises:
        ValueError: A record runs past the end of the parameters.
    """
    records: list[tuple[int, int, bytes]] = []
    index = 0
    while index < len(parameters):
        if index + 5 > len(parameters):
            raise ValueError("BULK_WRITE record header runs past the parameters")
        device_id = parameters[index]
        address = int.from_bytes(parameters[index + 1 : index + 3], "little")
        length = int.from_bytes(parameters[index + 3 : index + 5], "little")
        data = parameters[index + 5 : index + 5 + length]
        if len(data) != length or length == 0:
            raise ValueError("BULK_WRITE record data runs past the parameters")
        records.append((device_id, address, data))
        index += 5 + length
    return records
