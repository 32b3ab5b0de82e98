"""Bicycle and rider parameter tables: ``config/data/bicycles.toml`` and ``riders.toml``.

The tables are package data of :mod:`herdsman.config` (read with :mod:`importlib.resources`, so an
installed wheel finds them too). :func:`load_bicycle` and :func:`load_rider` return frozen
dataclasses in the units and frames the files document; errors name the file, the table
and the key.

Frames: bicycle values stay in the benchmark frame of Meijaard et al. (2007) — origin at the
rear contact point, x forward, z down — exactly as printed;
:mod:`herdsman.sim_backend.characters.bicycle`
converts them to MuJoCo's z-up frame. Rider links are in their own principal frames (x
forward, y left, z along the segment).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any, Final

BICYCLES_FILE: Final = "bicycles.toml"
RIDERS_FILE: Final = "riders.toml"

RIDER_LINKS: Final = (
    "head",
    "torso",
    "pelvis",
    "upper_leg",
    "lower_leg",
    "foot",
    "upper_arm",
    "forearm",
    "hand",
)
"""Links every rider table gives."""


class ParameterError(ValueError):
    """A bicycle or rider table is missing, or a key is missing or malformed."""


@dataclass(frozen=True, kw_only=True)
class RiderMount:
    """Where an articulated rider meets the bicycle (benchmark frame: x forward, z down).

    Attributes:
        bottom_bracket_m: (x, z) of the crank axle.
        crank_length_m: Crank arm length l.
        hip_m: (x, z) of the rider's hip joint centres.
        hip_half_spacing_m: Lateral distance of each hip joint, and of the pedal it pushes,
            from the bicycle's plane.
        torso_tilt_rad: Forward tilt of the torso from the vertical.
        grips_m: (x, z) of the handlebar grips.
        grip_half_spacing_m: Lateral distance of each grip from the plane.
        gear_ratio: Rear-wheel turns per crank turn (fixed gear).
        crank_mass_kg: Mass of the crankset and pedals.
        crank_inertia_kg_m2: (Ixx, Iyy, Izz) of the crankset about the axle.
    """

    bottom_bracket_m: tuple[float, float]
    crank_length_m: float
    hip_m: tuple[float, float]
    hip_half_spacing_m: float
    torso_tilt_rad: float
    grips_m: tuple[float, float]
    grip_half_spacing_m: float
    gear_ratio: float
    crank_mass_kg: float
    crank_inertia_kg_m2: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class BicycleParameters:
    """One bicycle in the Whipple benchmark's parameter set (Meijaard et al. 2007, Table 1).

    Positions are (x, z) in the benchmark frame (origin at the rear contact, x forward,
    z down); body inertias (Ixx, Iyy, Izz, Ixz) about the body's COM in that frame; wheel
    inertias (I_diameter, I_spin).

    Attributes:
        name: Table name, e.g. ``"benchmark"``.
        description: One line about it.
        wheelbase_m: Distance between the wheel contact points, w.
        trail_m: Trail c (contact point behind the steer axis's ground point).
        steer_axis_tilt_rad: Steer axis tilt λ from the vertical.
        rear_wheel_radius_m: r_R.
        rear_wheel_mass_kg: m_R.
        rear_wheel_inertia_kg_m2: (I_Rxx, I_Ryy).
        front_wheel_radius_m: r_F.
        front_wheel_mass_kg: m_F.
        front_wheel_inertia_kg_m2: (I_Fxx, I_Fyy).
        rear_body_com_m: (x_B, z_B).
        rear_body_mass_kg: m_B.
        rear_body_inertia_kg_m2: (I_Bxx, I_Byy, I_Bzz, I_Bxz).
        front_body_com_m: (x_H, z_H).
        front_body_mass_kg: m_H.
        front_body_inertia_kg_m2: (I_Hxx, I_Hyy, I_Hzz, I_Hxz).
        wheel_half_width_m: Half width of the ellipsoid tyre.
        wheel_damping_n_m_s: Viscous torque per rad/s on each wheel hinge.
        rider_included: Whether the rear body already holds a rigid rider.
        mount: Rider mount geometry, ``None`` if the rider is included.
    """

    name: str
    description: str
    wheelbase_m: float
    trail_m: float
    steer_axis_tilt_rad: float
    rear_wheel_radius_m: float
    rear_wheel_mass_kg: float
    rear_wheel_inertia_kg_m2: tuple[float, float]
    front_wheel_radius_m: float
    front_wheel_mass_kg: float
    front_wheel_inertia_kg_m2: tuple[float, float]
    rear_body_com_m: tuple[float, float]
    rear_body_mass_kg: float
    rear_body_inertia_kg_m2: tuple[float, float, float, float]
    front_body_com_m: tuple[float, float]
    front_body_mass_kg: float
    front_body_inertia_kg_m2: tuple[float, float, float, float]
    wheel_half_width_m: float
    wheel_damping_n_m_s: float
    rider_included: bool
    mount: RiderMount | None


@dataclass(frozen=True, kw_only=True)
class RiderLink:
    """One rider link.

    Attributes:
        mass_kg: Mass.
        inertia_kg_m2: (Ixx, Iyy, Izz) principal moments about the COM (x forward, y left,
            z along the segment).
        length_m: Segment length (0 where the table gives none).
        com_fraction: COM distance from the proximal end as a fraction of ``length_m``.
        com_to_neck_m: COM → neck offset (head and torso), else ``None``.
        com_to_waist_m: COM → waist offset (torso), else ``None``.
    """

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    length_m: float = 0.0
    com_fraction: float = 0.5
    com_to_neck_m: tuple[float, float, float] | None = None
    com_to_waist_m: tuple[float, float, float] | None = None


@dataclass(frozen=True, kw_only=True)
class RiderParameters:
    """A rider: one :class:`RiderLink` per name of :data:`RIDER_LINKS`.

    Attributes:
        name: Table name, e.g. ``"human"``.
        description: One line about it.
        links: Links by name.
    """

    name: str
    description: str
    links: Mapping[str, RiderLink]

    @property
    def mass_kg(self) -> float:
        """Total mass, both legs and both arms counted."""
        paired = {"upper_leg", "lower_leg", "foot", "upper_arm", "forearm", "hand"}
        return sum(
            link.mass_kg * (2.0 if name in paired else 1.0) for name, link in self.links.items()
        )

    def link(self, name: str) -> RiderLink:
        """The link called ``name``; raises :class:`ParameterError` if there is none."""
        try:
            return self.links[name]
        except KeyError:
            raise ParameterError(f"rider {self.name!r} has no link {name!r}") from None


def _read_table(file_name: str) -> dict[str, Any]:
    data = resources.files("herdsman.config").joinpath("data", file_name)
    text = data.read_text(encoding="utf-8")
    return tomllib.loads(text)


class _Table:
    """Typed access to one TOML table; errors say ``file [table] key``."""

    def __init__(self, file_name: str, name: str, data: Mapping[str, Any]) -> None:
        self._where = f"{file_name} [{name}]"
        self._data = data
        self._used: set[str] = set()

    def _get(self, key: str) -> object:
        if key not in self._data:
            raise ParameterError(f"{self._where}: missing key {key!r}")
        self._used.add(key)
        return self._data[key]

    @property
    def where(self) -> str:
        return self._where

    def has(self, key: str) -> bool:
        return key in self._data

    def number(self, key: str, *, positive: bool = False, non_negative: bool = False) -> float:
        value = self._get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"{self._where}: {key!r} must be a number, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise ParameterError(f"{self._where}: {key!r} must be finite, got {value!r}")
        if positive and number <= 0.0:
            raise ParameterError(f"{self._where}: {key!r} must be > 0, got {value!r}")
        if non_negative and number < 0.0:
            raise ParameterError(f"{self._where}: {key!r} must be >= 0, got {value!r}")
        return number

    def vector(self, key: str, length: int) -> tuple[float, ...]:
        value = self._get(key)
        if (
            not isinstance(value, list)
            or len(value) != length
            or not all(
                isinstance(item, int | float) and not isinstance(item, bool) for item in value
            )
            or not all(math.isfinite(float(item)) for item in value)
        ):
            raise ParameterError(
                f"{self._where}: {key!r} must be {length} finite numbers, got {value!r}"
            )
        return tuple(float(item) for item in value)

    def text(self, key: str) -> str:
        value = self._get(key)
        if not isinstance(value, str):
            raise ParameterError(f"{self._where}: {key!r} must be a string, got {value!r}")
        return value

    def flag(self, key: str) -> bool:
        value = self._get(key)
        if not isinstance(value, bool):
            raise ParameterError(f"{self._where}: {key!r} must be true or false, got {value!r}")
        return value

    def check_all_used(self, *, ignore: frozenset[str] = frozenset()) -> None:
        unknown = sorted(set(self._data) - self._used - ignore)
        if unknown:
            raise ParameterError(f"{self._where}: unknown keys {unknown}")


def _pair(values: tuple[float, ...]) -> tuple[float, float]:
    return (values[0], values[1])


def _triple(values: tuple[float, ...]) -> tuple[float, float, float]:
    return (values[0], values[1], values[2])


def _quad(values: tuple[float, ...]) -> tuple[float, float, float, float]:
    return (values[0], values[1], values[2], values[3])


def bicycle_names() -> tuple[str, ...]:
    """Names of the bicycles in ``bicycles.toml``."""
    return tuple(_read_table(BICYCLES_FILE))


def rider_names() -> tuple[str, ...]:
    """Names of the riders in ``riders.toml``."""
    return tuple(_read_table(RIDERS_FILE))


@cache
def load_bicycle(name: str) -> BicycleParameters:
    """The bicycle called ``name`` in ``config/data/bicycles.toml``.

    Raises:
        ParameterError: no such bicycle, or a key is missing, unknown or malformed.
    """
    tables = _read_table(BICYCLES_FILE)
    if name not in tables or not isinstance(tables[name], dict):
        raise ParameterError(
            f"{BICYCLES_FILE}: no bicycle {name!r}; known: {', '.join(sorted(tables))}"
        )
    table = _Table(BICYCLES_FILE, name, tables[name])
    rider_included = table.flag("rider_included")
    mount = None
    if not rider_included:
        mount = RiderMount(
            bottom_bracket_m=_pair(table.vector("bottom_bracket_m", 2)),
            crank_length_m=table.number("crank_length_m", positive=True),
            hip_m=_pair(table.vector("hip_m", 2)),
            hip_half_spacing_m=table.number("hip_half_spacing_m", non_negative=True),
            torso_tilt_rad=table.number("torso_tilt_rad"),
            grips_m=_pair(table.vector("grips_m", 2)),
            grip_half_spacing_m=table.number("grip_half_spacing_m", non_negative=True),
            gear_ratio=table.number("gear_ratio", positive=True),
            crank_mass_kg=table.number("crank_mass_kg", positive=True),
            crank_inertia_kg_m2=_triple(table.vector("crank_inertia_kg_m2", 3)),
        )
    parameters = BicycleParameters(
        name=name,
        description=table.text("description"),
        wheelbase_m=table.number("wheelbase_m", positive=True),
        trail_m=table.number("trail_m"),
        steer_axis_tilt_rad=table.number("steer_axis_tilt_rad"),
        rear_wheel_radius_m=table.number("rear_wheel_radius_m", positive=True),
        rear_wheel_mass_kg=table.number("rear_wheel_mass_kg", positive=True),
        rear_wheel_inertia_kg_m2=_pair(table.vector("rear_wheel_inertia_kg_m2", 2)),
        front_wheel_radius_m=table.number("front_wheel_radius_m", positive=True),
        front_wheel_mass_kg=table.number("front_wheel_mass_kg", positive=True),
        front_wheel_inertia_kg_m2=_pair(table.vector("front_wheel_inertia_kg_m2", 2)),
        rear_body_com_m=_pair(table.vector("rear_body_com_m", 2)),
        rear_body_mass_kg=table.number("rear_body_mass_kg", positive=True),
        rear_body_inertia_kg_m2=_quad(table.vector("rear_body_inertia_kg_m2", 4)),
        front_body_com_m=_pair(table.vector("front_body_com_m", 2)),
        front_body_mass_kg=table.number("front_body_mass_kg", positive=True),
        front_body_inertia_kg_m2=_quad(table.vector("front_body_inertia_kg_m2", 4)),
        wheel_half_width_m=table.number("wheel_half_width_m", positive=True),
        wheel_damping_n_m_s=table.number("wheel_damping_n_m_s", non_negative=True),
        rider_included=rider_included,
        mount=mount,
    )
    table.check_all_used()
    return parameters


def _rider_link(table: _Table) -> RiderLink:
    mass_kg = table.number("mass_kg", positive=True)
    length_m = table.number("length_m", positive=True) if table.has("length_m") else 0.0
    if table.has("inertia_kg_m2"):
        inertia = _triple(table.vector("inertia_kg_m2", 3))
    else:
        radii = table.vector("radii_of_gyration", 3)
        if length_m <= 0.0:
            raise ParameterError(
                f"{table.where}: 'radii_of_gyration' needs 'length_m' (they are fractions of it)"
            )
        inertia = _triple(tuple(mass_kg * (r * length_m) ** 2 for r in radii))
    if not all(value > 0.0 for value in inertia):
        raise ParameterError(f"{table.where}: inertia must be positive, got {inertia}")
    link = RiderLink(
        mass_kg=mass_kg,
        inertia_kg_m2=inertia,
        length_m=length_m,
        com_fraction=table.number("com_fraction") if table.has("com_fraction") else 0.5,
        com_to_neck_m=_triple(table.vector("com_to_neck_m", 3))
        if table.has("com_to_neck_m")
        else None,
        com_to_waist_m=_triple(table.vector("com_to_waist_m", 3))
        if table.has("com_to_waist_m")
        else None,
    )
    table.check_all_used()
    return link


@cache
def load_rider(name: str) -> RiderParameters:
    """The rider called ``name`` in ``config/data/riders.toml``.

    Raises:
        ParameterError: no such rider, a link missing, or a key missing or malformed.
    """
    tables = _read_table(RIDERS_FILE)
    if name not in tables or not isinstance(tables[name], dict):
        raise ParameterError(
            f"{RIDERS_FILE}: no rider {name!r}; known: {', '.join(sorted(tables))}"
        )
    data = tables[name]
    links: dict[str, RiderLink] = {}
    for link_name in RIDER_LINKS:
        if not isinstance(data.get(link_name), dict):
            raise ParameterError(f"{RIDERS_FILE} [{name}]: missing link table [{name}.{link_name}]")
        links[link_name] = _rider_link(_Table(RIDERS_FILE, f"{name}.{link_name}", data[link_name]))
    top = _Table(RIDERS_FILE, name, data)
    description = top.text("description")
    top.check_all_used(ignore=frozenset(RIDER_LINKS))
    for required, key in (("head", "com_to_neck_m"), ("torso", "com_to_neck_m")):
        if getattr(links[required], key) is None:
            raise ParameterError(f"{RIDERS_FILE} [{name}.{required}]: missing key {key!r}")
    if links["torso"].com_to_waist_m is None:
        raise ParameterError(f"{RIDERS_FILE} [{name}.torso]: missing key 'com_to_waist_m'")
    return RiderParameters(name=name, description=description, links=links)
