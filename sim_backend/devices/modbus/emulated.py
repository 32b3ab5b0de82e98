"""Emulated Modbus drives behind a pymodbus server, on loopback TCP or a pseudo-terminal.

:class:`ModbusEmulatedBus` is the :class:`~herdsman.sim_backend.emulated_hardware.EmulatedBus` of
``modbus_tcp`` and ``modbus_rtu`` buses: one :class:`~herdsman.sim_backend.devices.modbus.drive.
EmulatedDrive` per unit id of the team file, served by a pymodbus server (the current
``SimDevice`` datastore, whose action hook hands every request to the drive) that runs in a
background thread with its own event loop:

* ``modbus_tcp``: the server listens on 127.0.0.1 at a free port and the bus table the
  driver sees is rewritten to ``127.0.0.1:PORT``;
* ``modbus_rtu``: RTU framing over a pseudo-terminal. The driver opens one pty, the server
  another, and the event loop relays bytes between their masters (pymodbus's serial
  transport needs a device path at both ends); the bus table's port becomes the driver's
  pty path. The relay runs at no real baud rate.

Fault injection, per unit (``bus.drive(unit).injection`` and the drive's methods):

* silent unit: the server answers nothing for it — a real timeout at the client, on RTU
  and TCP (pymodbus would answer a missing id with exception 4; the action hook raises the
  server's "no such device" instead, which it drops with ``ignore_missing_devices``; unit
  ids the team file does not name are silent the same way, as on a real RS-485 line);
* exception codes on chosen registers; delayed answers (wall-clock, past the client's
  timeout: timeouts);
* a drive fault (:meth:`ModbusEmulatedBus.hardware_fault`: the map's ``hardware_fault``,
  over-current on the ZLAC8015D; or any fault of the map with
  :meth:`~herdsman.sim_backend.devices.modbus.drive.EmulatedDrive.inject_fault`);
* a drive that restarts and comes back with reset registers
  (:meth:`~herdsman.sim_backend.devices.modbus.drive.EmulatedDrive.restart`).

The drives' motors and communication-loss watchdogs run on the emulated clock
(:meth:`advance`); ``wire_time`` is accepted for the interface but not modelled (the
bench computes RTU wire time from the frame sizes instead).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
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

__all__ = ["ModbusEmulatedBus"]

_START_TIMEOUT_S: Final = 10.0
_READ_SIZE: Final = 4096


def _blocks(drive_map: DriveMap) -> list[tuple[int, int]]:
    """(start, count) runs of the register words a drive of this map implements."""
    words = sorted(
        {
            register.address(axis) + k
            for register in drive_map.registers.values()
            for axis in range(drive_map.axes if register.per_axis else 1)
            for k in range(register.words)
        }
    )
    runs: list[tuple[int, int]] = []
    for word in words:
        if runs and runs[-1][0] + runs[-1][1] == word:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((word, 1))
    return runs


async def _drive_action(
    drive: EmulatedDrive,
    function_code: int,
    start_address: int,
    address: int,
    count: int,
    registers: list[int],
    values: list[int] | list[bool] | None,
) -> Any:
    """Answer one request as the drive would (SimDevice action), or stay silent, or wait."""
    from pymodbus.constants import ExcCodes
    from pymodbus.exceptions import NoSuchIdException

    del function_code
    injection = drive.injection
    if injection.silent:
        # Dropped by the server (ignore_missing_devices): no reply at all.
        raise NoSuchIdException(f"unit {drive.unit_id} is silent")
    if injection.delay_s > 0:
        await asyncio.sleep(injection.delay_s)
    if values is None:
        result = drive.read(address, count)
        if isinstance(result, int):
            return ExcCodes(result)
        registers[address - start_address : address - start_address + count] = result
        return None
    code = drive.write(address, [int(v) for v in values])
    return ExcCodes(code) if code else None


async def _nobody(*_args: Any) -> Any:
    """Action of the catch-all device: unit ids nobody has stay silent, as on RS-485."""
    from pymodbus.exceptions import NoSuchIdException

    raise NoSuchIdException("no such unit")


class ModbusEmulatedBus:
    """Emulated Modbus drives on one bus; see the module docstring.

    Args:
        bus: The bus table (``modbus_tcp`` or ``modbus_rtu``).
        devices: The axes to emulate (:class:`~herdsman.sim_backend.emulated_hardware.
            EmulatedDevice`); axes with the same ``id`` are one drive.
        clock: The emulated time.
        seed: Unused (the drives have no random draws); accepted for the interface.
        wire_time: Accepted for the interface; not modelled.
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
        del seed, wire_time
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
        from herdsman.drivers.modbus.bus import make_client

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

    def _context(self) -> list[Any]:
        from pymodbus.simulator import DataType, SimData, SimDevice

        devices = []
        runs: set[tuple[int, int]] = set()
        for unit, drive in self.drives.items():
            blocks = _blocks(drive.drive_map)
            runs.update(blocks)
            devices.append(
                SimDevice(
                    id=unit,
                    simdata=[
                        SimData(start, count=count, datatype=DataType.REGISTERS)
                        for start, count in blocks
                    ],
                    action=functools.partial(_drive_action, drive),
                )
            )
        merged = sorted(runs)
        devices.append(
            SimDevice(
                id=0,
                simdata=[
                    SimData(start, count=count, datatype=DataType.REGISTERS)
                    for start, count in _merge(merged)
                ],
                action=_nobody,
            )
        )
        return devices

    async def _serve(self) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer

        context = self._context()
        if self._protocol == "modbus_tcp":
            self._server = ModbusTcpServer(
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
            self._server = ModbusSerialServer(
                context,
                framer=FramerType.RTU,
                port=self._server_path,
                baudrate=self._baud_rate,
                ignore_missing_devices=True,
            )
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
