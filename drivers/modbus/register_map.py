"""Modbus drive register maps as data, and the codecs between registers and SI values.

A map (a TOML file, shipped in ``config/data/modbus/`` or given by path as a device's
``model``) says where a drive keeps each value, how wide it is, in which word order 32-bit
values travel, the device unit and its scale, the enable/disable/fault-reset sequences, the
fault register's codes and the communication-loss watchdog register. See
``config/data/modbus/zlac8015d.toml`` for the format, documented key by key.

Units the maps may name, and what one device unit is in SI: ``rpm`` (2π/60 rad/s),
``counts`` (2π / counts_per_turn rad), ``ms`` (0.001 s), ``A`` (1 A), ``V`` (1 V), ``degC``
(1 °C, a temperature on the Celsius scale), ``none`` (1). A register's ``scale`` multiplies its
raw value into device units (0.1 for "0.1 rpm", 0.01 for "0.01 V").

Optional per-register keys: ``access`` (``"ro"``: the drive refuses writes; ``"rw"``: it takes
them; absent: writable exactly when the map gives the register a role a master writes —
mode, control word, targets, watchdog) and ``default`` (the raw value at power-on, 0 if
absent).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from herdsman.config.loader import DATA_DIR
from herdsman.drivers.errors import UnknownModelError

__all__ = [
    "MAP_DIR",
    "DriveMap",
    "Register",
    "SequenceStep",
    "decode_value",
    "describe_fault",
    "encode_value",
    "load_map",
    "shipped_maps",
]

MAP_DIR: Final = DATA_DIR / "modbus"
"""Where shipped maps live (``<name>.toml``, looked up case-insensitively)."""

_TYPES: Final = {"u16": (1, False), "i16": (1, True), "u32": (2, False), "i32": (2, True)}
_SI_PER_UNIT: Final = {
    "rpm": 2.0 * math.pi / 60.0,
    "ms": 1e-3,
    "A": 1.0,
    "V": 1.0,
    "degC": 1.0,
    "none": 1.0,
}


def encode_value(value: int, kind: str, word_order: str = "big") -> list[int]:
    """An integer as the 16-bit registers that carry it.

    Args:
        value: The integer (within the type's range).
        kind: ``"u16"``, ``"i16"``, ``"u32"`` or ``"i32"``.
        word_order: ``"big"`` (high word first) or ``"little"`` (low word first).

    Raises:
        ValueError: the value does not fit the type, or an unknown type or word order.
    """
    words, signed = _kind(kind)
    bits = 16 * words
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if not low <= value <= high:
        raise ValueError(f"{value} does not fit {kind} ({low}..{high})")
    raw = value & ((1 << bits) - 1)
    if words == 1:
        return [raw]
    hi_word, lo_word = raw >> 16, raw & 0xFFFF
    return [hi_word, lo_word] if _order(word_order) == "big" else [lo_word, hi_word]


def decode_value(registers: Sequence[int], kind: str, word_order: str = "big") -> int:
    """The integer carried by ``registers`` (exactly as many as the type needs).

    Raises:
        ValueError: wrong number of registers, a register outside 0..65535, or an unknown
            type or word order. A garbled reply never becomes a number.
    """
    words, signed = _kind(kind)
    if len(registers) != words:
        raise ValueError(f"{kind} needs {words} register(s), got {len(registers)}")
    for word in registers:
        if not isinstance(word, int) or not 0 <= word <= 0xFFFF:
            raise ValueError(f"register value {word!r} is not a 16-bit word")
    if words == 1:
        raw = registers[0]
    elif _order(word_order) == "big":
        raw = (registers[0] << 16) | registers[1]
    else:
        raw = (registers[1] << 16) | registers[0]
    bits = 16 * words
    if signed and raw >= 1 << (bits - 1):
        raw -= 1 << bits
    return raw


def _kind(kind: str) -> tuple[int, bool]:
    try:
        return _TYPES[kind]
    except KeyError:
        raise ValueError(f"unknown register type {kind!r}; known: {', '.join(_TYPES)}") from None


def _order(word_order: str) -> str:
    if word_order not in ("big", "little"):
        raise ValueError(f"word_order must be 'big' or 'little', got {word_order!r}")
    return word_order


@dataclass(frozen=True, kw_only=True)
class Register:
    """One value of a drive: where it is, how wide, and its scaling to SI.

    Attributes:
        name: Its name in the map.
        addresses: Start address per axis (one entry for a unit-wide register).
        kind: ``"u16"``, ``"i16"``, ``"u32"`` or ``"i32"``.
        per_axis: One address per axis (``False``: one register for the whole unit).
        si_per_raw: SI value of one raw count (unit × scale), e.g. 0.1 rpm → rad/s.
        raw_min: Lowest raw value the drive accepts (writes are clamped to it).
        raw_max: Highest raw value the drive accepts.
        access: ``"ro"``, ``"rw"``, or ``None`` (writable by its role in the map).
        default: Raw value at power-on.
    """

    name: str
    addresses: tuple[int, ...]
    kind: str
    per_axis: bool
    si_per_raw: float
    raw_min: int
    raw_max: int
    access: str | None = None
    default: int = 0

    @property
    def words(self) -> int:
        """Registers one value occupies (1 or 2)."""
        return _TYPES[self.kind][0]

    def address(self, axis: int) -> int:
        """The address of this value for ``axis`` (any axis for a unit-wide register)."""
        return self.addresses[axis] if self.per_axis else self.addresses[0]


@dataclass(frozen=True, kw_only=True)
class SequenceStep:
    """One write of an enable/disable/fault-reset sequence."""

    register: Register
    value: int


@dataclass(frozen=True, kw_only=True)
class DriveMode:
    """A drive loop the map can run: its mode register value and its target register."""

    name: str
    value: int
    target: Register


@dataclass(frozen=True, kw_only=True)
class DriveMap:
    """A drive's register map, parsed and checked; see the module docstring.

    Attributes:
        name: The drive's name (``"ZLAC8015D"``).
        description: One line about it.
        source: Where the map was read from.
        axes: Motors per unit.
        word_order: ``"big"`` or ``"little"`` for 32-bit values.
        function_codes: Modbus functions the drive implements.
        max_read_registers: Most registers one read may return.
        counts_per_turn: Encoder counts per motor turn (for ``counts`` registers).
        registers: Every named register.
        probe: The register read at open, and the values it may hold.
        probe_values: Values the probe register may hold.
        modes: Drive loops by DeviceConfig mode name.
        mode_register: The operating-mode register.
        enable: Enable sequence.
        disable: Disable (torque off) sequence.
        fault_reset: Fault reset sequence.
        emergency_stop: Emergency stop sequence (empty if the map has none).
        cycle_read: Per-axis registers read every cycle.
        supervise: Unit-wide register read round robin to notice restarts (or ``None``).
        watchdog: The communication-loss timeout register (or ``None``).
        watchdog_unit_s: Seconds per raw count of the watchdog register.
        watchdog_off: Raw value that switches the watchdog off.
        fault_register: The per-axis fault-code register.
        fault_bits: Fault bit → its meaning.
        hardware_fault: The fault name an emulator raises for ``hardware_fault()``.
    """

    name: str
    description: str
    source: str
    axes: int
    word_order: str
    function_codes: frozenset[int]
    max_read_registers: int
    counts_per_turn: int
    registers: Mapping[str, Register]
    probe: Register
    probe_values: frozenset[int]
    modes: Mapping[str, DriveMode]
    mode_register: Register
    enable: tuple[SequenceStep, ...]
    disable: tuple[SequenceStep, ...]
    fault_reset: tuple[SequenceStep, ...]
    emergency_stop: tuple[SequenceStep, ...]
    cycle_read: tuple[Register, ...]
    supervise: Register | None
    watchdog: Register | None
    watchdog_unit_s: float
    watchdog_off: int
    fault_register: Register
    fault_bits: Mapping[int, str]
    hardware_fault: str

    def fault_bit(self, name: str) -> int:
        """The bit of the fault called ``name``.

        Raises:
            KeyError: the map has no such fault.
        """
        for bit, meaning in self.fault_bits.items():
            if meaning == name:
                return bit
        known = sorted(self.fault_bits.values())
        raise KeyError(f"{self.name} has no fault {name!r}; known: {known}")

    def to_raw(self, register: Register, si_value: float) -> int:
        """An SI value as the register's raw integer, rounded and clamped to its range.

        Non-finite values become 0 (a NaN is never written).
        """
        if not math.isfinite(si_value):
            return 0
        # Clamp before rounding: a huge finite goal must not overflow the conversion.
        scaled = max(register.raw_min, min(register.raw_max, si_value / register.si_per_raw))
        return round(scaled)

    def to_si(self, register: Register, raw: int) -> float:
        """A raw register integer in SI."""
        return raw * register.si_per_raw


def describe_fault(drive_map: DriveMap, code: int) -> str:
    """Fault code → ``"over-current, overload (fault code 0x000C)"``; unknown bits named."""
    names = [meaning for bit, meaning in sorted(drive_map.fault_bits.items()) if code & bit]
    unknown = code & ~sum(drive_map.fault_bits)
    if unknown:
        names.append(f"unknown fault bits 0x{unknown:04X}")
    return f"{', '.join(names)} (fault code 0x{code:04X})"


def shipped_maps() -> dict[str, Path]:
    """Shipped map name (file stem, lower case) → path."""
    return {path.stem.lower(): path for path in sorted(MAP_DIR.glob("*.toml"))}


_CACHE: dict[Path, DriveMap] = {}


def load_map(model: str | None, *, base_dir: Path | None = None) -> DriveMap:
    """The map named ``model``: a shipped name (``"ZLAC8015D"``) or a path to a TOML file.

    ``None`` means the only shipped map when there is exactly one.

    Raises:
        UnknownModelError: no such map, or the file is not a valid map (the message names
            the file and the key).
    """
    maps = shipped_maps()
    if model is None:
        if len(maps) != 1:
            raise UnknownModelError(
                f"a Modbus device needs model = <register map>; shipped: {', '.join(maps)}"
            )
        path = next(iter(maps.values()))
    elif model.lower() in maps:
        path = maps[model.lower()]
    else:
        candidate = Path(model)
        if not candidate.is_absolute() and base_dir is not None:
            candidate = base_dir / candidate
        if not candidate.is_file():
            raise UnknownModelError(
                f"no Modbus register map {model!r}: not a shipped map "
                f"({', '.join(maps)}) and no such file"
            )
        path = candidate.resolve()
    if path not in _CACHE:
        try:
            data = tomllib.loads(path.read_text())
            _CACHE[path] = parse_map(data, source=str(path))
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise UnknownModelError(f"{path}: cannot read the register map: {err}") from err
    return _CACHE[path]


def parse_map(data: Mapping[str, Any], *, source: str) -> DriveMap:
    """Build a :class:`DriveMap` from parsed TOML.

    Raises:
        UnknownModelError: a missing or invalid key (named, with the file).
    """
    try:
        return _parse(data, source)
    except (KeyError, TypeError, ValueError) as err:
        text = err.args[0] if err.args else repr(err)
        raise UnknownModelError(f"{source}: invalid register map: {text}") from err


def _require(table: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in table:
        raise KeyError(f"{where}: missing key {key!r}")
    value = table[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise TypeError(f"{where}.{key}: expected {kind.__name__}, got {value!r}")
    return value


def _parse(data: Mapping[str, Any], source: str) -> DriveMap:
    axes = _require(data, "axes", int, "map")
    if not 1 <= axes <= 8:
        raise ValueError(f"map.axes: must be 1..8, got {axes}")
    word_order = _order(data.get("word_order", "big"))
    counts_per_turn = _require(data, "counts_per_turn", int, "map")
    if counts_per_turn <= 0:
        raise ValueError("map.counts_per_turn: must be positive")
    registers: dict[str, Register] = {}
    for name, spec in _require(data, "registers", dict, "map").items():
        registers[name] = _register(name, spec, axes, counts_per_turn)

    def reg(name: Any, where: str) -> Register:
        if not isinstance(name, str) or name not in registers:
            raise KeyError(f"{where}: no register {name!r}; known: {sorted(registers)}")
        return registers[name]

    probe_table = _require(data, "probe", dict, "map")
    modes: dict[str, DriveMode] = {}
    for mode_name, spec in _require(data, "modes", dict, "map").items():
        if mode_name not in ("velocity", "position", "extended_position", "current"):
            raise ValueError(f"modes.{mode_name}: not a device mode")
        target = reg(spec.get("target"), f"modes.{mode_name}.target")
        if not target.per_axis:
            raise ValueError(f"modes.{mode_name}.target: must be a per-axis register")
        modes[mode_name] = DriveMode(
            name=mode_name, value=_require(spec, "value", int, f"modes.{mode_name}"), target=target
        )
    sequences = _require(data, "sequences", dict, "map")

    def sequence(key: str) -> tuple[SequenceStep, ...]:
        steps = _require(sequences, key, list, "sequences")
        return tuple(
            SequenceStep(
                register=reg(step.get("register"), f"sequences.{key}"),
                value=_require(step, "value", int, f"sequences.{key}"),
            )
            for step in steps
        )

    cycle = _require(data, "cycle", dict, "map")
    cycle_read = tuple(reg(name, "cycle.read") for name in _require(cycle, "read", list, "cycle"))
    for register in cycle_read:
        if not register.per_axis:
            raise ValueError(f"cycle.read: {register.name} must be a per-axis register")
    supervise = reg(cycle["supervise"], "cycle.supervise") if "supervise" in cycle else None
    watchdog_table = data.get("watchdog")
    watchdog = None
    watchdog_unit_s = 0.0
    watchdog_off = 0
    if watchdog_table is not None:
        watchdog = reg(watchdog_table.get("register"), "watchdog.register")
        watchdog_unit_s = float(_require(watchdog_table, "unit_s", float, "watchdog"))
        watchdog_off = int(watchdog_table.get("off", 0))
    faults = _require(data, "faults", dict, "map")
    fault_bits: dict[int, str] = {}
    for key, meaning in _require(faults, "bits", dict, "faults").items():
        bit = int(key, 0)
        if bit <= 0 or bit & (bit - 1) or not isinstance(meaning, str):
            raise ValueError(f"faults.bits.{key}: must be a single bit naming a fault")
        fault_bits[bit] = meaning
    mode_register = reg(data.get("mode_register", "mode"), "mode_register")
    required = ["actual_position", "actual_velocity"]
    for name in required:
        if registers.get(name) not in cycle_read:
            raise ValueError(f"cycle.read: must include {name!r}")
    fault_register = reg(faults.get("register"), "faults.register")
    if fault_register not in cycle_read:
        raise ValueError("cycle.read: must include the fault register")
    drive_map = DriveMap(
        name=_require(data, "name", str, "map"),
        description=str(data.get("description", "")),
        source=source,
        axes=axes,
        word_order=word_order,
        function_codes=frozenset(int(code) for code in data.get("function_codes", [3, 6, 16])),
        max_read_registers=int(data.get("max_read_registers", 125)),
        counts_per_turn=counts_per_turn,
        registers=registers,
        probe=reg(probe_table.get("register"), "probe.register"),
        probe_values=frozenset(int(v) for v in probe_table.get("values", [])),
        modes=modes,
        mode_register=mode_register,
        enable=sequence("enable"),
        disable=sequence("disable"),
        fault_reset=sequence("fault_reset"),
        emergency_stop=sequence("emergency_stop") if "emergency_stop" in sequences else (),
        cycle_read=cycle_read,
        supervise=supervise,
        watchdog=watchdog,
        watchdog_unit_s=watchdog_unit_s,
        watchdog_off=watchdog_off,
        fault_register=fault_register,
        fault_bits=fault_bits,
        hardware_fault=str(faults.get("hardware_fault", next(iter(fault_bits.values()), ""))),
    )
    if not {3, 16} <= drive_map.function_codes:
        raise ValueError("function_codes: the driver needs 3 (read) and 16 (write multiple)")
    if drive_map.hardware_fault not in fault_bits.values():
        raise ValueError(f"faults.hardware_fault: {drive_map.hardware_fault!r} is not a fault")
    return drive_map


def _register(name: str, spec: Any, axes: int, counts_per_turn: int) -> Register:
    where = f"registers.{name}"
    if not isinstance(spec, dict):
        raise TypeError(f"{where}: expected a table")
    kind = _require(spec, "type", str, where)
    _kind(kind)
    address = spec.get("address")
    per_axis = spec.get("scope", "axis") == "axis"
    if spec.get("scope", "axis") not in ("axis", "unit"):
        raise ValueError(f"{where}.scope: must be 'axis' or 'unit'")
    addresses: tuple[int, ...]
    if per_axis:
        if not isinstance(address, list) or len(address) != axes:
            raise ValueError(f"{where}.address: a per-axis register needs {axes} addresses")
        addresses = tuple(int(a) for a in address)
    else:
        if not isinstance(address, int):
            raise ValueError(f"{where}.address: a unit register needs one address")
        addresses = (address,)
    for item in addresses:
        if not 0 <= item <= 0xFFFF:
            raise ValueError(f"{where}.address: {item} is outside 0..65535")
    unit = spec.get("unit", "none")
    if unit == "counts":
        si = 2.0 * math.pi / counts_per_turn
    elif unit in _SI_PER_UNIT:
        si = _SI_PER_UNIT[unit]
    else:
        raise ValueError(f"{where}.unit: unknown unit {unit!r}")
    scale = float(spec.get("scale", 1.0))
    if not scale > 0:
        raise ValueError(f"{where}.scale: must be positive")
    words, signed = _TYPES[kind]
    bits = 16 * words
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    raw_min = int(spec.get("min", low))
    raw_max = int(spec.get("max", high))
    if not low <= raw_min <= raw_max <= high:
        raise ValueError(f"{where}: min/max outside the {kind} range")
    access = spec.get("access")
    if access not in (None, "ro", "rw"):
        raise ValueError(f"{where}.access: must be 'ro' or 'rw', got {access!r}")
    default = spec.get("default", 0)
    if not isinstance(default, int) or not low <= default <= high:
        raise ValueError(f"{where}.default: must be an integer in the {kind} range")
    return Register(
        name=name,
        addresses=addresses,
        kind=kind,
        per_axis=per_axis,
        si_per_raw=si * scale,
        raw_min=raw_min,
        raw_max=raw_max,
        access=access,
        default=default,
    )
