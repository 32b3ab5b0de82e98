"""Hardware-in-the-loop without hardware: the real hardware plant against emulated devices.

:class:`EmulatedHardwarePlant` (backend ``"emulated"``, what ``herdsman run --emulate``
uses) puts emulated devices behind every bus of the team file — devices that speak the
real wire protocol — and connects the unchanged
:class:`~herdsman.drivers.hardware_plant.HardwarePlant`
and its bus drivers to them. The emulated motors' physics keeps the time, so a HIL run
through the real driver stack can go faster than real time, and the devices' watchdogs
count that time.

Each bus protocol has an emulated bus (:class:`EmulatedBus`), found in
:data:`EMULATED_BUSES` (keyed by :class:`~herdsman.config.hardware.BusProtocol`, which also
says whether and how it can be served to another process) and imported lazily:

* ``dynamixel``: a chain of emulated servos (:mod:`herdsman.sim_backend.devices.dynamixel`) behind
  an in-process serial object (:class:`DynamixelEmulatedBus`);
* ``canopen``, ``odrive_can``: nodes on python-can's in-process virtual bus;
* ``modbus_rtu``, ``modbus_tcp``: a Modbus drive server on a pseudo-terminal or loopback TCP.

The emulated motors are the simulated plant's motors: each wheel motor's velocity loop
has the robot type's ``motor_time_constant_s`` as its first-order lag, as in the
reduced-order plant, so a team run with ``backend = "sim"`` and with emulated hardware
drive alike.

Options (:class:`EmulatedHardwareOptions`): the hardware plant's ``layout``, and
``wire_time``: ``True`` makes replies take their time on the wire where the emulator
models it (Dynamixel: baud rate and return delay time), for benchmarks.

Scheduled faults (``PlantSetup.scheduled_faults``, from the team's ``[[faults]]``): at their
time the device of the robot's first joint develops its family's hardware fault (a
Dynamixel servo overheats, a CiA 402 drive sends an EMCY and enters FAULT, …), so the
driver finds it on the wire.

:func:`serve_team_devices` serves a team's emulated devices to other processes, one client
run after another, for ``herdsman emulate``: Dynamixel chains on TCP (127.0.0.1 unless told
otherwise, at fixed ports if asked) or pseudo-terminals, Modbus drives on TCP or an RTU
pseudo-terminal, CAN buses as slcan adapters on pseudo-terminals.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, Literal, Protocol

import numpy as np

from herdsman.config.backends import BackendOptions, ScheduledFault
from herdsman.config.hardware import (
    HARDWARE_BACKEND,
    BusConfig,
    BusProtocol,
    DeviceConfig,
    HardwareLayout,
)
from herdsman.controller.hal.composite import split_spec
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.plant import PlantSetup
from herdsman.controller.hal.types import PlantSpec, RobotSpec
from herdsman.drivers.dynamixel.control_table import model_by_name
from herdsman.drivers.hardware_plant import HardwarePlant
from herdsman.drivers.options import HardwareOptions
from herdsman.sim_backend.devices.dynamixel.chain import ServoChain
from herdsman.sim_backend.devices.dynamixel.servers import PtyServer, TcpServer
from herdsman.sim_backend.devices.dynamixel.servo import EmulatedServo, MotorParameters
from herdsman.sim_backend.devices.dynamixel.transports import InProcessSerial
from herdsman.sim_backend.emulated_options import EmulatedHardwareOptions

__all__ = [
    "DEFAULT_EMULATED_MODEL",
    "EMULATED_BUSES",
    "DynamixelEmulatedBus",
    "EmulatedBus",
    "EmulatedDevice",
    "EmulatedHardwarePlant",
    "EmulatedProtocol",
    "EmulatedTime",
    "ServedDevices",
    "serve_team_devices",
]

DEFAULT_EMULATED_MODEL: Final = "XM430-W350"
"""Dynamixel model emulated for a device whose ``model`` the team file leaves open."""


@dataclass(frozen=True, kw_only=True)
class EmulatedDevice:
    """One device to emulate, with the robot and joint it drives.

    Attributes:
        robot: The robot (its motor lag, mass and limits shape the emulated motor).
        joint: The joint's name.
        device: The device's table from the team file.
    """

    robot: RobotSpec
    joint: str
    device: DeviceConfig


class EmulatedBus(Protocol):
    """Emulated devices behind one bus of the team file.

    Implementations are built as ``cls(bus, devices, clock=…, seed=…, wire_time=…)`` with
    the bus's table, its :class:`EmulatedDevice` s, a callable returning the emulated time
    in seconds, a seed for their random draws, and whether to model wire time.
    """

    @property
    def bus_config(self) -> BusConfig:
        """The bus table the driver should use (e.g. the emulator's own port or channel)."""
        ...

    @property
    def port(self) -> Any:
        """What the bus driver receives as ``port=`` (an open transport), or ``None``."""
        ...

    def advance(self, until_s: float) -> None:
        """Integrate the devices' motors (and send periodic frames) up to ``until_s``."""
        ...

    def hardware_fault(self, device_id: int) -> None:
        """Make a device develop its family's typical hardware fault now."""
        ...

    def close(self) -> None:
        """Release threads, sockets and channels (idempotent)."""
        ...


@dataclass(frozen=True)
class EmulatedProtocol:
    """How the devices of one bus protocol are emulated.

    Attributes:
        bus: ``module:Class`` of its :class:`EmulatedBus`, imported when first needed.
        served: How :func:`serve_team_devices` serves it to another process: ``"chain"``, a
            Dynamixel chain behind a TCP port or a pseudo-terminal; ``"server"``, the
            emulated bus's own server at its ``bus_config.port``; ``None``, it cannot leave
            this process.
    """

    bus: str
    served: Literal["chain", "server"] | None


EMULATED_BUSES: Final[Mapping[BusProtocol, EmulatedProtocol]] = {
    BusProtocol.DYNAMIXEL: EmulatedProtocol(
        "herdsman.sim_backend.emulated_hardware:DynamixelEmulatedBus", served="chain"
    ),
    # python-can's virtual bus does not leave the process.
    BusProtocol.CANOPEN: EmulatedProtocol(
        "herdsman.sim_backend.devices.canopen.emulated:CanOpenEmulatedBus", served=None
    ),
    BusProtocol.ODRIVE_CAN: EmulatedProtocol(
        "herdsman.sim_backend.devices.odrive.emulated:ODriveEmulatedBus", served=None
    ),
    BusProtocol.MODBUS_RTU: EmulatedProtocol(
        "herdsman.sim_backend.devices.modbus.emulated:ModbusEmulatedBus", served="server"
    ),
    BusProtocol.MODBUS_TCP: EmulatedProtocol(
        "herdsman.sim_backend.devices.modbus.emulated:ModbusEmulatedBus", served="server"
    ),
}
"""Bus protocol → how its devices are emulated (every protocol a team file allows)."""


def _emulated_protocol(protocol: str) -> EmulatedProtocol:
    try:
        return EMULATED_BUSES[BusProtocol(protocol)]
    except (KeyError, ValueError):
        raise SpecError(f"protocol {protocol!r} cannot be emulated") from None


def _load_emulated_bus(protocol: str) -> Callable[..., EmulatedBus]:
    module_name, _, attribute = _emulated_protocol(protocol).bus.partition(":")
    cls: Callable[..., EmulatedBus] = getattr(importlib.import_module(module_name), attribute)
    return cls


def motor_parameters(robot: RobotSpec) -> MotorParameters:
    """A Dynamixel servo's emulated motor with the robot type's motor lag."""
    lag_s = robot.motor_time_constant_s
    return MotorParameters(velocity_time_constant_s=lag_s, position_time_constant_s=2.0 * lag_s)


class DynamixelEmulatedBus:
    """A chain of emulated Dynamixel servos behind an in-process serial object.

    Args:
        bus: The bus table (its baud rate is the servos').
        devices: The servos to emulate.
        clock: The emulated time.
        seed: Seed of the chain's fault draws.
        wire_time: Replies take their wire time and return delay (wall clock).

    Raises:
        SpecError: a device model without a control table.
    """

    def __init__(
        self,
        bus: BusConfig,
        devices: Sequence[EmulatedDevice],
        *,
        clock: Callable[[], float],
        seed: int = 0,
        wire_time: bool = False,
    ) -> None:
        servos = []
        for item in devices:
            try:
                model = model_by_name(item.device.model or DEFAULT_EMULATED_MODEL)
            except LookupError as err:
                raise SpecError(str(err)) from err
            servos.append(
                EmulatedServo(
                    item.device.id,
                    model,
                    motor=motor_parameters(item.robot),
                    baud_rate_bps=bus.baud_rate,
                )
            )
        self.chain = ServoChain(servos, seed=seed)
        # An emulated port has no USB adapter in front of it: the latency allowance the
        # SDK adds to every timeout would only slow down runs with a mute servo.
        self._bus = bus.model_copy(update={"latency_timer_ms": 0.5})
        self._serial = InProcessSerial(
            self.chain, clock=clock, baudrate=bus.baud_rate, wire_time=wire_time
        )

    @property
    def bus_config(self) -> BusConfig:
        """The bus table with a latency allowance fit for an in-process port."""
        return self._bus

    @property
    def port(self) -> InProcessSerial:
        """The in-process serial object the Dynamixel driver opens."""
        return self._serial

    def advance(self, until_s: float) -> None:
        """Integrate every servo's motor to ``until_s``."""
        self.chain.advance(until_s)

    def hardware_fault(self, device_id: int) -> None:
        """The servo overheats: Hardware Error Status bit 2, torque off, alert bit set."""
        self.chain.faults.overheat(device_id)

    def close(self) -> None:
        """Close the serial object."""
        self._serial.close()


@dataclass
class EmulatedTime:
    """The emulated devices' clock: advancing it integrates every motor.

    Attributes:
        buses: The emulated buses whose devices it steps.
        time_s: Seconds since the plant was built.
        scheduled: ``(at_s, bus, device id)`` hardware faults still to fire.
    """

    buses: list[EmulatedBus] = field(default_factory=list)
    time_s: float = 0.0
    scheduled: list[tuple[float, EmulatedBus, int]] = field(default_factory=list)

    def now_s(self) -> float:
        """The emulated time."""
        return self.time_s

    def advance(self, until_s: float) -> None:
        """Integrate every motor to ``until_s``, firing scheduled faults on the way."""
        for item in sorted(self.scheduled, key=lambda entry: entry[0]):
            at_s, bus, device_id = item
            if at_s > until_s:
                break
            self._step(max(at_s, self.time_s))
            bus.hardware_fault(device_id)
            self.scheduled.remove(item)
        self._step(until_s)

    def _step(self, until_s: float) -> None:
        for bus in self.buses:
            bus.advance(until_s)
        self.time_s = max(self.time_s, until_s)


def _layout_of(options: BackendOptions | Mapping[str, Any]) -> HardwareLayout:
    """The hardware layout in a hardware or emulated part's options."""
    if isinstance(options, HardwareOptions | EmulatedHardwareOptions):
        return options.layout
    layout = options.get("layout") if isinstance(options, Mapping) else None
    if not isinstance(layout, HardwareLayout):
        raise SpecError("the hardware part's options carry no hardware layout")
    return layout


def _devices_by_bus(spec: PlantSpec, layout: HardwareLayout) -> dict[str, list[EmulatedDevice]]:
    """The devices of the spec's robots, grouped by bus, in the spec's joint order."""
    per_bus: dict[str, list[EmulatedDevice]] = {}
    for joint in spec.joints:
        robot = spec.robots[joint.robot_index]
        device = layout.devices[robot.name][joint.name]
        per_bus.setdefault(device.bus, []).append(
            EmulatedDevice(robot=robot, joint=joint.name, device=device)
        )
    return per_bus


class EmulatedHardwarePlant(HardwarePlant):
    """The hardware plant on emulated devices; see the module docstring.

    Args:
        spec: The robots (every one described in the layout).
        setup: Start poses, scheduled faults and options (:class:`EmulatedHardwareOptions`,
            or a mapping of its keys: ``layout`` required, ``wire_time``).

    Attributes:
        emulated_buses: Bus name → its emulated devices (tests inject faults here).
        chains: Bus name → the emulated chain of every Dynamixel bus.
        time: The emulated clock.

    Raises:
        SpecError: see :class:`~herdsman.drivers.hardware_plant.HardwarePlant`; a fault naming an
            unknown robot; unknown options; a protocol that cannot be emulated.
    """

    options_model: ClassVar[type[BackendOptions]] = EmulatedHardwareOptions
    """The model of this backend's options."""

    def __init__(self, spec: PlantSpec, setup: PlantSetup) -> None:
        options = setup.options_as(EmulatedHardwareOptions)
        layout = options.layout
        self.time = EmulatedTime()
        self.emulated_buses: dict[str, EmulatedBus] = {}
        try:
            for name, devices in _devices_by_bus(spec, layout).items():
                bus = layout.bus(name)
                self.emulated_buses[name] = _load_emulated_bus(bus.protocol)(
                    bus,
                    devices,
                    clock=self.time.now_s,
                    seed=setup.seed + len(self.emulated_buses),
                    wire_time=options.wire_time,
                )
            self.time.buses = list(self.emulated_buses.values())
            self.time.scheduled = self._schedule(spec, layout, setup.scheduled_faults)
            driven = dataclasses.replace(
                layout,
                buses=tuple(
                    self.emulated_buses[bus.name].bus_config
                    if bus.name in self.emulated_buses
                    else bus
                    for bus in layout.buses
                ),
            )
            ports = {name: bus.port for name, bus in self.emulated_buses.items()}
            super().__init__(
                spec,
                PlantSetup(
                    initial_position_world_m=setup.initial_position_world_m,
                    initial_yaw_rad=setup.initial_yaw_rad,
                    seed=setup.seed,
                    physics_step_s=setup.physics_step_s,
                    options=HardwareOptions(layout=driven, ports=ports, time_source=self.time),
                ),
            )
        except BaseException:
            self._close_emulators()
            raise

    @property
    def chains(self) -> dict[str, ServoChain]:
        """Bus name → emulated servo chain, for every Dynamixel bus."""
        return {
            name: bus.chain
            for name, bus in self.emulated_buses.items()
            if isinstance(bus, DynamixelEmulatedBus)
        }

    def _schedule(
        self, spec: PlantSpec, layout: HardwareLayout, faults: Sequence[ScheduledFault]
    ) -> list[tuple[float, EmulatedBus, int]]:
        scheduled: list[tuple[float, EmulatedBus, int]] = []
        for fault in faults:
            name = fault.robot
            devices = layout.devices.get(name)
            if devices is None:
                raise SpecError(f"fault for {name!r}: no such robot on emulated hardware")
            first = next(j.name for j in spec.joints if spec.robots[j.robot_index].name == name)
            device = devices[first]
            scheduled.append((fault.at_s, self.emulated_buses[device.bus], device.id))
        return scheduled

    def shutdown(self) -> None:
        """Release the drivers, then the emulated devices, from any state (idempotent).

        The emulators exist from construction on, so they are closed even when the plant
        was never configured (the lifecycle then skips the drivers' own release).
        """
        try:
            super().shutdown()
        finally:
            self._close_emulators()

    def _close_emulators(self) -> None:
        for bus in self.emulated_buses.values():
            bus.close()


@dataclass
class ServedDevices:
    """Emulated devices being served to other processes.

    Attributes:
        endpoints: Bus name → where it listens (``socket://HOST:PORT`` for a Dynamixel chain
            on TCP, ``HOST:PORT`` for Modbus TCP, a pty path for the rest), ready to be
            passed to ``herdsman run --port BUS=ENDPOINT``.
        chains: Bus name → the emulated chain (replaced when a client connects under
            ``reset_on_connect``).
        drives: Bus name → the emulated bus of every Modbus and CAN bus.
        kinds: Bus name → what the endpoint is: ``"tcp"``, ``"pty"`` or ``"slcan"`` (a
            pseudo-terminal speaking the slcan protocol).
    """

    endpoints: dict[str, str]
    chains: dict[str, ServoChain]
    drives: dict[str, EmulatedBus] = field(default_factory=dict)
    kinds: dict[str, str] = field(default_factory=dict)


Address = tuple[str, int]
"""``(host, port)`` a served bus listens on."""

_LOOPBACK: Final = "127.0.0.1"


def _served_layout(team: Any) -> tuple[HardwareLayout, dict[str, list[EmulatedDevice]]]:
    layout: HardwareLayout | None = None
    robots: list[int] = []
    for part in team.parts:
        if part.backend == HARDWARE_BACKEND:
            layout = _layout_of(part.options)
            robots = [int(i) for i in part.robots]
    if layout is None:
        raise SpecError("the team has no hardware robots: there are no devices to emulate")
    spec: PlantSpec = team.spec
    return layout, _devices_by_bus(split_spec(spec, np.array(robots, dtype=np.intp)), layout)


def _addresses(
    layout: HardwareLayout,
    per_bus: Mapping[str, Sequence[EmulatedDevice]],
    *,
    transport: str,
    listen: Mapping[str, Address] | None,
    port_base: int | None,
) -> dict[str, Address]:
    """Where each TCP-served bus listens: ``listen`` first, then ``port_base`` + index."""
    tcp = {
        name
        for name in per_bus
        if (_emulated_protocol(layout.bus(name).protocol).served == "chain" and transport == "tcp")
        or layout.bus(name).protocol == BusProtocol.MODBUS_TCP
    }
    given = dict(listen or {})
    for name in given:
        if name not in per_bus:
            raise SpecError(
                f"--listen {name}=…: no emulated bus of that name; buses: {sorted(per_bus)}"
            )
        if name not in tcp:
            raise SpecError(
                f"--listen {name}=…: bus {name!r} is served on a pseudo-terminal, not TCP"
            )
    addresses: dict[str, Address] = {}
    for index, bus in enumerate(layout.buses):
        if bus.name not in tcp:
            continue
        if bus.name in given:
            addresses[bus.name] = given[bus.name]
        elif port_base is not None:
            addresses[bus.name] = (_LOOPBACK, port_base + index)
        else:
            addresses[bus.name] = (_LOOPBACK, 0)
    return addresses


def _can_endpoint(drive_bus: EmulatedBus) -> tuple[Any, bool]:
    """The CAN endpoint a bridge uses, and whether the bridge's owner must shut it down."""
    import can

    port = drive_bus.port
    if isinstance(port, can.BusABC):
        return port, False  # the emulator's own driver endpoint (ODrive)
    config = drive_bus.bus_config
    return can.Bus(interface="virtual", channel=config.port, receive_own_messages=False), True


@contextlib.contextmanager
def serve_team_devices(
    team: Any,
    *,
    transport: str = "tcp",
    listen: Mapping[str, Address] | None = None,
    port_base: int | None = None,
    reset_on_connect: bool = False,
    serve_can: bool = False,
    announce: Callable[[str], None] | None = None,
    wire_time: bool = False,
) -> Iterator[ServedDevices]:
    """Serve the emulated devices of a team's hardware robots until the block ends.

    Dynamixel chains are served on TCP or pseudo-terminals, as ``transport`` says; Modbus
    drives on what their bus is (``modbus_tcp``: TCP, ``modbus_rtu``: a pseudo-terminal
    speaking RTU); with ``serve_can``, every CAN bus (CiA 402 drives, ODrive axes) on a
    pseudo-terminal that speaks slcan (:class:`~herdsman.sim_backend.devices.slcan.
    SlcanBridge`), which python-can's ``slcan`` interface opens like a USB-CAN adapter.
    Every device's motor runs on the wall clock.

    One client after another may connect: a client that leaves does not end serving.
    Device state (positions, settings written to RAM, faults) persists from one client to
    the next, as on a bus that stays powered; with ``reset_on_connect`` a Dynamixel chain
    is rebuilt at its power-on defaults whenever a TCP client connects.

    Args:
        team: An assembled :class:`herdsman.service.assembly.Team`.
        transport: ``"tcp"`` or ``"pty"``, for the Dynamixel chains.
        listen: Bus name → ``(host, port)`` for TCP-served buses (Dynamixel on TCP, Modbus
            TCP); port 0 is a free one.
        port_base: TCP-served buses not in ``listen`` listen on 127.0.0.1 at
            ``port_base + i``, ``i`` the bus's index among the team's ``[[buses]]``;
            without it, on a free port.
        reset_on_connect: Rebuild a Dynamixel chain at power-on defaults per TCP client.
        serve_can: Serve CAN buses over slcan; ``False`` refuses them (SpecError).
        announce: Called with one line when a client connects or leaves (from a serving
            thread).
        wire_time: Every emulated bus answers after the time its bytes take on the wire
            (Dynamixel: the request and status packets at the bus baud rate plus Return
            Delay Time; the other families as their emulated bus models it).

    Yields:
        Where each bus listens.

    Raises:
        SpecError: the team has no hardware robots, a CAN bus without ``serve_can``, a
            ``listen`` entry for a bus that is not served on TCP, or a server that could
            not start.
        OSError: an address that cannot be bound (in use, not local).
        ValueError: an unknown transport.
    """
    if transport not in ("tcp", "pty"):
        raise ValueError(f"transport must be 'tcp' or 'pty', got {transport!r}")
    layout, per_bus = _served_layout(team)
    for name in per_bus:
        protocol = layout.bus(name).protocol
        if _emulated_protocol(protocol).served is None and not serve_can:
            raise SpecError(
                f"bus {name!r}: '{protocol}' devices cannot be served to another process "
                "(python-can's virtual bus stays in one process); run the team with "
                "--emulate instead"
            )
    addresses = _addresses(layout, per_bus, transport=transport, listen=listen, port_base=port_base)
    say = announce or (lambda line: None)
    start = time.monotonic()

    def wall_clock() -> float:
        return time.monotonic() - start

    def new_chain(name: str) -> ServoChain:
        return DynamixelEmulatedBus(layout.bus(name), per_bus[name], clock=wall_clock).chain

    served = ServedDevices(endpoints={}, chains={})
    servers: list[PtyServer | TcpServer] = []
    servers_by_name: dict[str, PtyServer | TcpServer] = {}
    bridges: list[Any] = []
    owned_can: list[Any] = []
    threads: list[threading.Thread] = []
    stop = threading.Event()
    try:
        for name in per_bus:
            bus = layout.bus(name)
            served_as = _emulated_protocol(bus.protocol).served
            if served_as == "chain":
                served.chains[name] = new_chain(name)
            else:
                options: dict[str, Any] = {}
                if bus.protocol == BusProtocol.MODBUS_TCP:
                    options["listen"] = addresses[name]
                    options["on_connection"] = functools.partial(_modbus_connection, say, name)
                served.drives[name] = _load_emulated_bus(bus.protocol)(
                    bus,
                    per_bus[name],
                    clock=wall_clock,
                    seed=team.config.seed,
                    wire_time=wire_time,
                    **options,
                )
        for name, chain in served.chains.items():
            server: PtyServer | TcpServer
            if transport == "tcp":
                host, port = addresses[name]
                tcp_server: TcpServer

                def on_connect(peer: str, name: str = name) -> None:
                    if reset_on_connect:
                        fresh = new_chain(name)
                        servers_by_name[name].chain = fresh
                        served.chains[name] = fresh
                    reset = " (devices reset to power-on defaults)" if reset_on_connect else ""
                    say(f"bus '{name}': client {peer} connected{reset}")

                def on_leave(peer: str, name: str = name) -> None:
                    say(f"bus '{name}': client {peer} left")

                tcp_server = TcpServer(
                    chain,
                    host,
                    port,
                    baud_rate=layout.bus(name).baud_rate,
                    wire_time=wire_time,
                    on_connect=on_connect,
                    on_leave=on_leave,
                )
                server = tcp_server
                served.endpoints[name] = tcp_server.url
                served.kinds[name] = "tcp"
            else:
                server = PtyServer(chain, wire_time=wire_time)
                served.endpoints[name] = server.path
                served.kinds[name] = "pty"
            servers_by_name[name] = server
            servers.append(server)
            # This process only serves devices (no driver busy-waits here), so one thread
            # per bus is enough; each chain advances on the wall clock per request.
            thread = threading.Thread(
                target=server.serve_forever, name=f"emulated bus {name}", daemon=True
            )
            thread.start()
            threads.append(thread)
        for name, drive_bus in served.drives.items():
            protocol = layout.bus(name).protocol
            if _emulated_protocol(protocol).served == "server":
                from herdsman.sim_backend.devices.modbus.emulated import ModbusEmulatedBus

                if isinstance(drive_bus, ModbusEmulatedBus):
                    drive_bus.serve()
                served.endpoints[name] = drive_bus.bus_config.port
                served.kinds[name] = "tcp" if protocol == BusProtocol.MODBUS_TCP else "pty"
                continue
            from herdsman.sim_backend.devices.slcan import SlcanBridge

            endpoint, owned = _can_endpoint(drive_bus)
            if owned:
                owned_can.append(endpoint)
            bridge = SlcanBridge(
                endpoint,
                name=name,
                on_open=functools.partial(_slcan_event, say, name, "opened"),
                on_close=functools.partial(_slcan_event, say, name, "closed"),
            )
            bridges.append(bridge)
            served.endpoints[name] = bridge.path
            served.kinds[name] = "slcan"
        if served.drives:

            def run_motors() -> None:
                while not stop.wait(0.005):
                    now_s = wall_clock()
                    for drive_bus in served.drives.values():
                        drive_bus.advance(now_s)

            motors = threading.Thread(target=run_motors, name="emulated motors", daemon=True)
            motors.start()
            threads.append(motors)
        yield served
    finally:
        stop.set()
        for server in servers:
            server.stop()
        for thread in threads:
            thread.join(timeout=5.0)
        for server in servers:
            server.close()
        for bridge in bridges:
            bridge.close()
        for endpoint in owned_can:
            endpoint.shutdown()
        for drive_bus in served.drives.values():
            drive_bus.close()


def _modbus_connection(say: Callable[[str], None], name: str, connected: bool) -> None:
    say(f"bus '{name}': client {'connected' if connected else 'left'}")


def _slcan_event(say: Callable[[str], None], name: str, event: str, path: str) -> None:
    verb = "connected" if event == "opened" else "left"
    say(f"bus '{name}': client {verb} (slcan channel {event} on {path})")
