"""Emulated Modbus drives behind a pymodbus server, on loopback TCP or a pseudo-terminal.

:class:`ModbusEmulatedBus` is the :class:`~herdsman.sim_backend.emulated_hardware.EmulatedBus` of
``modbus_tcp`` and ``modbus_rtu`` buses: one :class:`~herdsman.sim_backend.devices.modbus.drive.
EmulatedDrive` per unit id of the team file, served by a pymodbus server whose request
handler hands every decoded request to :meth:`ModbusEmulatedBus.answer`, in a background
thread with its own event loop:

* ``modbus_tcp``: the server listens on 127.0.0.1 at a free port and the bus table the
  driver sees is rewritten to ``127.0.0.1:PORT``;
* ``modbus_rtu``: RTU framing over a pseudo-terminal. The driver opens one pty, the server
  another, and the event loop relays bytes between their masters (pymodbus's serial
  transport needs a device path at both ends); the bus table's port becomes the driver's
  pty path. The relay runs at no real baud rate.

Fault injection, per unit (``bus.drive(unit).injection`` and the drive's methods):

* silent unit: the server answers nothing for it — a real timeout at the client, on RTU
  and TCP; unit ids the team file does not name are silent the same way, as on a real
  RS-485 line;
* exception codes on chosen registers; delayed answers (wall-clock, past the client's
  timeout: timeouts);
* a drive fault (:meth:`ModbusEmulatedBus.hardware_fault`: the map's ``hardware_fault``,
  over-current on the ZLAC8015D; or any fault of the map with
  :meth:`~herdsman.sim_backend.devices.modbus.drive.EmulatedDrive.inject_fault`);
* a drive that restarts and comes back with reset registers
  (:meth:`~herdsman.sim_backend.devices.modbus.drive.EmulatedDrive.restart`).

The drives' motors and communication-loss watchdogs run on the emulated clock
(:meth:`advance`).

Requests are answered by :meth:`ModbusEmulatedBus.answer` (pymodbus decodes and frames;
the emulator decides who answers and what). Wire time: with ``wire_time=True`` on a
``modbus_rtu`` bus every transaction holds the line (one at a time) for
:func:`rtu_wire_time_s` — ``(request + reply bytes) × 11 bits / baud + 2 × t3.5``, t3.5 =
1.75 ms above 19200 baud — before the reply goes out, so a run shows the loop rate the real
line allows (115200 baud, 10 registers read: ≈ 6.65 ms a transaction). The delays are kept
in ``wire_delays_s``.

Fidelity (Modbus Application Protocol V1.1b3 = "AP", Modbus over Serial Line V1.02 = "SL",
the ZLAC8015D manual's RS-485 chapter = "manual"):

====================================================  ===================================
Feature                                               Status
====================================================  ===================================
03h / 06h / 10h on the map's registers (AP §6.3,      modelled
§6.6, §6.12; manual)
Any other function (01h 02h 04h 05h 08h 0Fh 11h 16h   refused like the device: exception 01
17h 2Bh; AP §7)
03h quantity outside 1..125, 10h outside 1..123 or    refused like the device: exception 03
byte count ≠ 2 × quantity (AP §6.3, §6.12)
Address the drive lacks, run into a gap (AP §7)       refused like the device: exception 02
Write to a read-only register (manual: R objects)     refused: exception 02 (the drive's
                                                      answer for status objects; AP §7
                                                      leaves 02 or 04 to the device)
Value outside min..max, unknown mode or control word  refused like the device: exception 03
Half of a 32-bit value written                        refused: exception 02, nothing changes
Multi-register write with one bad value               refused whole, nothing changes
Broadcast, unit 0 (SL §2.1): 06h / 10h                modelled: applied by every drive, no
                                                      reply (also through TCP: a gateway)
Broadcast read or other function                      no reply (SL §2.1: writes only)
Unit id nobody on the line has                        no reply
Frame with a bad CRC (SL §2.5.1.2)                    no reply (pymodbus' RTU framer drops
                                                      it; it does not reach the drives)
3.5-character silence between frames (SL §2.5.1.1)    not modelled on the pty (no baud
                                                      rate); counted in the wire time
Inter-character timeout t1.5                          not modelled
MBAP header (AP/TCP §4.1): transaction id echoed,     modelled (pymodbus' TCP framer; a
protocol id 0, length                                 protocol id ≠ 0 is dropped)
Communication-loss watchdog 2000h (manual)            modelled, emulated time
Accel / decel time 2080h–2083h                        modelled: speed reference ramps
Bus voltage 20A1h, temperatures 20A4h / 20B0h         modelled: plausible, consistent with
                                                      injected faults (see drive module)
Actual current 20ADh/20AEh, position mode, torque     not modelled (not in the map)
mode, parameter save to EEPROM
Exception 06 (busy) / 05 (acknowledge)                not modelled (the drive answers at
                                                      once); inject with register_exceptions
====================================================  ===================================
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import threading
import tty
from collections.abc import Callable, Sequence
from typing import Any, Final

from herdsman.config.hardware import BusConfig
from herdsman.controller.hal.errors import SpecError
from herdsman.drivers.errors import UnknownModelError
from herdsman.drivers.modbus.register_map import DriveMap, load_map
from herdsman.sim_backend.devices.modbus.drive import EmulatedDrive

__all__ = ["ModbusEmulatedBus", "rtu_gap_s", "rtu_wire_time_s"]

_START_TIMEOUT_S: Final = 10.0
_READ_SIZE: Final = 4096
_RTU_BITS_PER_CHAR: Final = 11
_BROADCAST_FUNCTIONS: Final = frozenset({6, 16})


def rtu_gap_s(baud_rate: int) -> float:
    """The 3.5-character silence that delimits an RTU frame, in s.

    Modbus over serial line v1.02 §2.5.1.1: 3.5 characters of 11 bits; above 19200 baud a
    fixed 1.750 ms.
    """
    if baud_rate > 19200:
        return 1.750e-3
    return 3.5 * _RTU_BITS_PER_CHAR / baud_rate


def rtu_wire_time_s(request_bytes: int, reply_bytes: int, baud_rate: int) -> float:
    """Time one RTU transaction holds the line, in s.

    ``(request_bytes + reply_bytes) × 11 / baud + 2 × t3.5``: every character is 11 bits
    (start, 8 data, parity or a second stop bit, stop; serial line v1.02 §2.5.1) and each
    frame is followed by a 3.5-character silence (:func:`rtu_gap_s`). A broadcast has no
    reply: ``reply_bytes = 0`` and one gap. At 115200 baud, reading 10 registers (8-byte
    request, 25-byte reply) takes 33 × 11 / 115200 + 2 × 1.75 ms ≈ 6.65 ms.

    Args:
        request_bytes: RTU frame of the request (address, PDU, CRC).
        reply_bytes: RTU frame of the reply, 0 for none.
        baud_rate: The line's baud rate.
    """
    gaps = 2 if reply_bytes else 1
    return (request_bytes + reply_bytes) * _RTU_BITS_PER_CHAR / baud_rate + gaps * rtu_gap_s(
        baud_rate
    )


def _rtu_frame_bytes(pdu: Any) -> int:
    """Size of a PDU's RTU frame: address + function code + data + CRC."""
    from pymodbus.pdu import DecodePDU

    return 1 + 1 + len(DecodePDU(False).encode(pdu)) + 2


class _DriveContext:
    """The server's datastore: every register request goes to the drive of its unit."""

    def __init__(self, drives: dict[int, EmulatedDrive]) -> None:
        self._drives = drives

    def device_ids(self) -> list[int]:
        """Unit ids served."""
        return list(self._drives)

    async def async_getValues(  # noqa: N802 - pymodbus' datastore interface
        self, device_id: int, function_code: int, address: int, count: int = 1
    ) -> Any:
        """Registers of one drive, or its exception code."""
        from pymodbus.constants import ExcCodes

        del function_code
        result = self._drives[device_id].read(address, count)
        return ExcCodes(result) if isinstance(result, int) else result

    async def async_setValues(  # noqa: N802 - pymodbus' datastore interface
        self, device_id: int, function_code: int, address: int, values: list[int]
    ) -> Any:
        """Write registers of one drive; ``None`` or its exception code."""
        from pymodbus.constants import ExcCodes

        del function_code
        code = self._drives[device_id].write(address, [int(v) for v in values])
        return ExcCodes(code) if code else None


def _server_class(base: type) -> type:
    """``base`` (a pymodbus server class) answering through :meth:`ModbusEmulatedBus.answer`."""
    from pymodbus.server.requesthandler import ServerRequestHandler

    class Handler(ServerRequestHandler):
        """Hands every decoded request to the emulator; sends only what it answers."""

        async def handle_request(self, pdu: Any, addr: tuple[Any, ...] | None = None) -> None:
            """Answer one request as the line's drives would (or not at all)."""
            emulator: ModbusEmulatedBus = self.server.emulator
            reply = await emulator.answer(pdu)
            if reply is not None:
                reply.transaction_id = pdu.transaction_id
                reply.dev_id = pdu.dev_id
                self.pdu_send(reply, addr=addr)

        def server_send(self, pdu: Any, addr: Any) -> None:
            """Send pymodbus' own replies (undecodable requests) only from a unit on the line."""
            emulator: ModbusEmulatedBus = self.server.emulator
            if pdu and pdu.dev_id in emulator.drives:
                emulator.drives[pdu.dev_id].hear()
                self.pdu_send(pdu, addr=addr)

    class Server(base):  # type: ignore[misc]
        """The pymodbus server with the emulator's request handler."""

        emulator: ModbusEmulatedBus

        def callback_new_connection(self) -> Any:
            """A request handler of this server for a new connection."""
            handler: Any = Handler
            return handler(self, self.trace_packet, self.trace_pdu, self.trace_connect)

    return Server


class ModbusEmulatedBus:
    """Emulated Modbus drives on one bus; see the module docstring.

    Args:
        bus: The bus table (``modbus_tcp`` or ``modbus_rtu``).
        devices: The axes to emulate (:class:`~herdsman.sim_backend.emulated_hardware.
            EmulatedDevice`); axes with the same ``id`` are one drive.
        clock: The emulated time.
        seed: Unused (the drives have no random draws); accepted for the interface.
        wire_time: On ``modbus_rtu``: every transaction takes its RTU wire time (see the
            module docstring); ignored on ``modbus_tcp``.
        listen: ``(host, port)`` a ``modbus_tcp`` server listens on (default: a free port
            on 127.0.0.1).
        on_connection: Called with ``True`` when a TCP client connects, ``False`` when it
            leaves (from the server's thread).

    Raises:
        SpecError: a device whose register map cannot be loaded, or axes of one unit with
            different maps.
    """

    def __init__(
        self,
        bus: BusConfig,
        devices: Sequence[Any],
        *,
        clock: Callable[[], float],
        seed: int = 0,
        wire_time: bool = False,
        listen: tuple[str, int] | None = None,
        on_connection: Callable[[bool], None] | None = None,
    ) -> None:
        del seed
        self._wire_time = wire_time and bus.protocol == "modbus_rtu"
        self._line_lock: asyncio.Lock | None = None
        self.wire_delays_s: list[float] = []
        self._clock = clock
        self._on_connection = on_connection
        self.drives: dict[int, EmulatedDrive] = {}
        lags: dict[int, dict[int, float]] = {}
        maps: dict[int, DriveMap] = {}
        for item in devices:
            unit = int(item.device.id)
            try:
                drive_map = load_map(item.device.model)
            except UnknownModelError as err:
                raise SpecError(str(err)) from err
            if maps.setdefault(unit, drive_map) is not drive_map:
                raise SpecError(f"bus {bus.name!r}: unit {unit} has axes of two register maps")
            lags.setdefault(unit, {})[int(item.device.channel)] = float(
                item.robot.motor_time_constant_s
            )
        for unit, drive_map in maps.items():
            default = next(iter(lags[unit].values()))
            taus = [lags[unit].get(axis, default) for axis in range(drive_map.axes)]
            self.drives[unit] = EmulatedDrive(unit, drive_map, taus)
        self._datastore = _DriveContext(self.drives)
        self._protocol = bus.protocol
        self._baud_rate = bus.baud_rate
        self._fds: list[int] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._error: BaseException | None = None
        self._closed = False
        self._name = bus.name
        self._client_path = ""
        self._server_path = ""
        if self._protocol == "modbus_rtu":
            self._open_ptys()
            self._bus = bus.model_copy(update={"port": self._client_path})
        else:
            self._tcp_host, self._tcp_port = listen or ("127.0.0.1", _free_port())
            self._bus = bus.model_copy(update={"port": f"{self._tcp_host}:{self._tcp_port}"})

    def _start(self) -> None:
        """Start the server thread (when the driver first connects)."""
        if self._thread is not None and self._thread.is_alive():
            return
        if self._closed:
            raise SpecError(f"bus {self._name!r}: the Modbus emulator is closed")
        self._loop = asyncio.new_event_loop()
        ready = threading.Event()
        self._error = None
        self._thread = threading.Thread(
            target=self._run,
            args=(self._loop, ready),
            name=f"modbus emulator {self._name}",
            daemon=True,
        )
        self._thread.start()
        if not ready.wait(_START_TIMEOUT_S) or self._error is not None:
            self._stop_server()
            raise SpecError(f"bus {self._name!r}: the Modbus emulator did not start: {self._error}")

    def serve(self) -> None:
        """Serve clients of other processes until :meth:`close`, with no client held here.

        Raises:
            SpecError: the server did not start (e.g. its port is in use) or is closed.
        """
        self._start()

    def _connect(self) -> Any:
        """A pymodbus client on the emulator's port; closing it stops the server thread.

        The thread runs only while a driver is connected, so a plant that is never
        configured (or whose configuration fails) leaves no thread behind.
        """
        from herdsman.drivers.modbus.transactions import make_client

        self._start()
        return _StoppingClient(make_client(self._bus), self._stop_server)

    # -- EmulatedBus --------------------------------------------------------------------

    @property
    def bus_config(self) -> BusConfig:
        """The bus table pointing at the emulator (127.0.0.1:PORT or the pty path)."""
        return self._bus

    @property
    def port(self) -> Callable[[], Any]:
        """What the driver gets as ``port=``: a factory of clients on the emulator's port."""
        return self._connect

    def advance(self, until_s: float) -> None:
        """Integrate every drive's motors (and watchdog) to ``until_s``."""
        for drive in self.drives.values():
            drive.advance(until_s)

    def hardware_fault(self, device_id: int) -> None:
        """Unit ``device_id`` develops the map's hardware fault on its first axis."""
        drive = self.drive(device_id)
        drive.inject_fault(0, drive.drive_map.hardware_fault)

    def drive(self, unit_id: int) -> EmulatedDrive:
        """The emulated drive with that unit id.

        Raises:
            KeyError: no such unit on this bus.
        """
        return self.drives[unit_id]

    def close(self) -> None:
        """Stop the server and its thread, close the ptys (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop_server()
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds = []

    # -- server thread --------------------------------------------------------------------

    def _stop_server(self) -> None:
        thread, loop = self._thread, self._loop
        self._thread = None
        if loop is None:
            return
        if thread is not None and thread.is_alive():
            with contextlib.suppress(RuntimeError, TimeoutError):
                asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(5.0)
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
        if not loop.is_running() and not loop.is_closed():
            loop.close()
        self._loop = None
        self._server = None

    def _open_ptys(self) -> None:
        client_master, client_slave = os.openpty()
        server_master, server_slave = os.openpty()
        for fd in (client_slave, server_slave):
            # Raw mode: every byte passes unchanged (pyserial sets it again on open).
            tty.setraw(fd)
        os.set_blocking(client_master, False)
        os.set_blocking(server_master, False)
        # The slaves stay open here too, so a master never reads EIO between openers.
        self._fds = [client_master, client_slave, server_master, server_slave]
        self._client_path = os.ttyname(client_slave)
        self._server_path = os.ttyname(server_slave)

    def _relay(self, source: int, sink: int) -> None:
        with contextlib.suppress(BlockingIOError):
            data = os.read(source, _READ_SIZE)
            if data:
                os.write(sink, data)

    async def answer(self, pdu: Any) -> Any:
        """The reply to one decoded request, or ``None`` for silence (see the module docstring).

        Args:
            pdu: The request (pymodbus PDU).

        Returns:
            The reply PDU, or ``None``: a broadcast, a unit nobody has, a silent unit.
        """
        from pymodbus.constants import ExcCodes
        from pymodbus.pdu import ExceptionResponse

        if self._line_lock is None:
            self._line_lock = asyncio.Lock()
        async with self._line_lock:
            unit, code = pdu.dev_id, pdu.function_code
            reply: Any = None
            if unit == 0:
                # Broadcast (serial line v1.02 §2.1): writes only, applied by all, no reply.
                for drive in self.drives.values():
                    if drive.injection.silent:
                        continue
                    if code in _BROADCAST_FUNCTIONS & drive.drive_map.function_codes:
                        await pdu.datastore_update(_DriveContext({0: drive}), 0)
                    else:
                        drive.hear()
            elif unit in self.drives and not self.drives[unit].injection.silent:
                drive = self.drives[unit]
                if drive.injection.delay_s > 0:
                    await asyncio.sleep(drive.injection.delay_s)
                if code not in drive.drive_map.function_codes:
                    drive.hear()
                    reply = ExceptionResponse(code, ExcCodes.ILLEGAL_FUNCTION)
                else:
                    reply = await pdu.datastore_update(self._datastore, unit)
            if self._wire_time:
                delay_s = self.wire_delay_s(pdu, reply)
                self.wire_delays_s.append(delay_s)
                await asyncio.sleep(delay_s)
            return reply

    def wire_delay_s(self, request: Any, reply: Any) -> float:
        """RTU wire time of a request and its reply (``None``: no reply) at this baud rate."""
        reply_bytes = 0 if reply is None else _rtu_frame_bytes(reply)
        return rtu_wire_time_s(_rtu_frame_bytes(request), reply_bytes, self._baud_rate)

    async def _serve(self) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        # pymodbus needs a datastore at construction; the handler never uses it.
        context = [SimDevice(id=1, simdata=[SimData(0, datatype=DataType.REGISTERS)])]
        if self._protocol == "modbus_tcp":
            self._server = _server_class(ModbusTcpServer)(
                context,
                address=(self._tcp_host, self._tcp_port),
                ignore_missing_devices=True,
                trace_connect=self._on_connection,
            )
        else:
            loop = asyncio.get_running_loop()
            client_master, _, server_master, _ = self._fds
            loop.add_reader(client_master, self._relay, client_master, server_master)
            loop.add_reader(server_master, self._relay, server_master, client_master)
            self._server = _server_class(ModbusSerialServer)(
                context,
                framer=FramerType.RTU,
                port=self._server_path,
                baudrate=self._baud_rate,
                ignore_missing_devices=True,
            )
        self._server.emulator = self
        await self._server.serve_forever(background=True)

    async def _shutdown(self) -> None:
        if self._server is not None:
            await self._server.shutdown()
        if self._protocol == "modbus_rtu" and self._fds:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._fds[0])
            loop.remove_reader(self._fds[2])
        current = asyncio.current_task()
        for task in asyncio.all_tasks():
            if task is not current:
                task.cancel()

    def _run(self, loop: asyncio.AbstractEventLoop, ready: threading.Event) -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve())
        except BaseException as err:  # reported to _start, which raises
            self._error = err
            ready.set()
            return
        ready.set()
        loop.run_forever()
        # Let cancelled tasks finish before the loop closes.
        pending = asyncio.all_tasks(loop)
        if pending:
            loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))


class _StoppingClient:
    """A pymodbus client whose ``close`` also stops the emulator's server thread."""

    def __init__(self, client: Any, stop: Callable[[], None]) -> None:
        self._client = client
        self._stop = stop

    def __getattr__(self, name: str) -> Any:
        return getattr(self._client, name)

    def close(self) -> None:
        """Close the client, then stop the server."""
        try:
            self._client.close()
        finally:
            self._stop()


def _free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the server binds it when a driver connects)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _merge(runs: Sequence[tuple[int, int]]) -> list[tuple[int, int]]:
    merged: list[tuple[int, int]] = []
    for start, count in runs:
        if merged and start <= merged[-1][0] + merged[-1][1]:
            end = max(merged[-1][0] + merged[-1][1], start + count)
            merged[-1] = (merged[-1][0], end - merged[-1][0])
        else:
            merged.append((start, count))
    return merged
