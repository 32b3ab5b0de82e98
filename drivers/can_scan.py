"""Find nodes on a CAN bus: CANopen devices (device type, identity) or ODrive axes.

* CANopen: an SDO upload of Device Type (0x1000) to every node id 1–127 (the canopen
  library's scanner); each node that answers is asked for its Identity (0x1018: vendor id,
  product code, revision) — CiA 301 objects every CANopen device has. A device type whose
  low 16 bits are 402 is a CiA 402 drive.
* ODrive CAN Simple: nothing can be asked for (the heartbeat is cyclic only), so the scan
  listens for heartbeats and reports each node's axis state and error bits.

The python-can interface and channel are always given explicitly (``can.Bus()`` without
arguments reads ``~/can.conf`` and environment variables).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

from herdsman.drivers.errors import BusOpenError

__all__ = ["FoundNode", "format_nodes", "scan_can"]

_DEVICE_TYPE: Final = 0x1000
_IDENTITY: Final = 0x1018
_CIA_402: Final = 402


@dataclass(frozen=True, kw_only=True)
class FoundNode:
    """A node that answered.

    Attributes:
        node_id: Its node id.
        protocol: ``"canopen"`` or ``"odrive_can"``.
        description: What it said: device type and identity, or axis state and errors.
    """

    node_id: int
    protocol: str
    description: str


def scan_can(
    channel: str,
    *,
    interface: str,
    protocol: str = "canopen",
    bitrate: int = 1_000_000,
    listen_s: float = 0.5,
    bus: Any = None,
) -> list[FoundNode]:
    """Nodes on a CAN bus.

    Args:
        channel: The python-can channel (``can0``, ``PCAN_USBBUS1``, a virtual channel).
        interface: The python-can interface (``socketcan``, ``pcan``, ``virtual``, …).
        protocol: ``"canopen"`` (ask every node id) or ``"odrive_can"`` (listen).
        bitrate: Bit rate, for interfaces that set it.
        listen_s: How long to wait for answers or heartbeats.
        bus: An open python-can bus to use instead of opening one (tests).

    Returns:
        The nodes found, in id order.

    Raises:
        BusOpenError: the interface or channel cannot be opened.
        ValueError: an unknown protocol.
    """
    if protocol not in ("canopen", "odrive_can"):
        raise ValueError(f"protocol must be 'canopen' or 'odrive_can', got {protocol!r}")
    import can

    owned = bus is None
    if owned:
        try:
            bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise BusOpenError(f"cannot open CAN {interface}:{channel}: {err}") from err
    try:
        if protocol == "canopen":
            return _scan_canopen(bus, listen_s)
        return _listen_odrive(bus, listen_s)
    finally:
        if owned:
            bus.shutdown()


def _scan_canopen(bus: Any, listen_s: float) -> list[FoundNode]:
    import can
    import canopen

    network = canopen.Network(bus)
    notifier = None
    try:
        # One Notifier for the bus, feeding the network's listeners (SDO replies, scanner).
        notifier = can.Notifier(bus, network.listeners, 0.1)
        network.notifier = notifier
        network.scanner.search(limit=127)
        time.sleep(listen_s)
        found: list[FoundNode] = []
        for node_id in sorted(set(network.scanner.nodes)):
            # No EDS is known yet: an empty dictionary, raw SDO uploads of the CiA 301 objects.
            node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())  # type: ignore[no-untyped-call]
            network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = max(0.05, listen_s / 2)
            found.append(
                FoundNode(node_id=node_id, protocol="canopen", description=_describe(node))
            )
        return found
    finally:
        if notifier is not None:
            notifier.stop()


def _upload_u32(node: Any, index: int, subindex: int) -> int | None:
    try:
        data = node.sdo.upload(index, subindex)
    except Exception:  # an SDO abort or a timeout: that object is not there
        return None
    if len(data) < 4:
        return None
    value: int = struct.unpack_from("<I", data)[0]
    return value


def _describe(node: Any) -> str:
    device_type = _upload_u32(node, _DEVICE_TYPE, 0)
    parts: list[str] = []
    if device_type is None:
        parts.append("device type unreadable")
    else:
        profile = device_type & 0xFFFF
        kind = "CiA 402 drive" if profile == _CIA_402 else f"profile {profile}"
        parts.append(f"device type 0x{device_type:08X} ({kind})")
    for subindex, name in ((1, "vendor"), (2, "product"), (3, "revision")):
        value = _upload_u32(node, _IDENTITY, subindex)
        if value is not None:
            parts.append(f"{name} 0x{value:08X}")
    return ", ".join(parts)


def _listen_odrive(bus: Any, listen_s: float) -> list[FoundNode]:
    from herdsman.drivers.odrive.protocol import (
        AxisState,
        Command,
        decode,
        describe_errors,
        split_id,
    )

    seen: dict[int, str] = {}
    deadline = time.monotonic() + listen_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = bus.recv(timeout=remaining)
        if message is None or message.is_extended_id or message.is_remote_frame:
            continue
        try:
            node_id, command = split_id(message.arbitration_id)
        except ValueError:
            continue
        if command != Command.HEARTBEAT:
            continue
        fields = decode(Command.HEARTBEAT, message.data)
        if fields is None:
            continue
        error, state = int(fields[0]), int(fields[1])
        try:
            state_name = AxisState(state).name.lower()
        except ValueError:
            state_name = f"state {state}"
        errors = describe_errors(error) if error else "no errors"
        seen[node_id] = f"axis {state_name}, {errors}"
    return [
        FoundNode(node_id=node_id, protocol="odrive_can", description=text)
        for node_id, text in sorted(seen.items())
    ]


def format_nodes(where: str, nodes: Sequence[FoundNode]) -> str:
    """A table of scan results for the terminal."""
    if not nodes:
        return f"{where}: no node answered"
    lines = [f"{where}: {len(nodes)} node(s)", f"{'node':>4}  {'protocol':<10}  what"]
    for node in nodes:
        lines.append(f"{node.node_id:>4}  {node.protocol:<10}  {node.description}")
    return "\n".join(lines)
