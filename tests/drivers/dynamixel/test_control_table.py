"""Control tables against the ROBOTIS e-manual's tables, and their internal consistency."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from herdsman.drivers.dynamixel.control_table import (
    BAUD_RATES,
    MODELS,
    Field,
    HardwareError,
    Item,
    ModelInfo,
    OperatingMode,
    baud_rate_index,
    describe,
    model_by_name,
    model_by_number,
)
from herdsman.drivers.errors import DriverError, UnknownModelError

# (item, address, size) read off the e-manual RAM/EEPROM tables; identical on all five.
COMMON_LAYOUT = [
    (Item.MODEL_NUMBER, 0, 2),
    (Item.FIRMWARE_VERSION, 6, 1),
    (Item.ID, 7, 1),
    (Item.BAUD_RATE, 8, 1),
    (Item.RETURN_DELAY_TIME, 9, 1),
    (Item.DRIVE_MODE, 10, 1),
    (Item.OPERATING_MODE, 11, 1),
    (Item.HOMING_OFFSET, 20, 4),
    (Item.TEMPERATURE_LIMIT, 31, 1),
    (Item.PWM_LIMIT, 36, 2),
    (Item.VELOCITY_LIMIT, 44, 4),
    (Item.MAX_POSITION_LIMIT, 48, 4),
    (Item.MIN_POSITION_LIMIT, 52, 4),
    (Item.SHUTDOWN, 63, 1),
    (Item.TORQUE_ENABLE, 64, 1),
    (Item.STATUS_RETURN_LEVEL, 68, 1),
    (Item.HARDWARE_ERROR_STATUS, 70, 1),
    (Item.POSITION_P_GAIN, 84, 2),
    (Item.BUS_WATCHDOG, 98, 1),
    (Item.GOAL_PWM, 100, 2),
    (Item.GOAL_VELOCITY, 104, 4),
    (Item.PROFILE_ACCELERATION, 108, 4),
    (Item.PROFILE_VELOCITY, 112, 4),
    (Item.GOAL_POSITION, 116, 4),
    (Item.REALTIME_TICK, 120, 2),
    (Item.MOVING, 122, 1),
    (Item.PRESENT_PWM, 124, 2),
    (Item.PRESENT_CURRENT, 126, 2),
    (Item.PRESENT_VELOCITY, 128, 4),
    (Item.PRESENT_POSITION, 132, 4),
    (Item.PRESENT_INPUT_VOLTAGE, 144, 2),
    (Item.PRESENT_TEMPERATURE, 146, 1),
]

# name, number, current unit (A) or None for load, velocity limit, current limit, stall N·m,
# no-load rpm (e-manual Specifications at the recommended voltage).
MODEL_FACTS = [
    ("XL430-W250", 1060, None, 265, None, 1.4, 57.0),
    ("XC430-W150", 1070, None, 460, None, 1.6, 106.0),
    ("XM430-W350", 1020, 0.00269, 200, 1193, 4.1, 46.0),
    ("XM540-W270", 1120, 0.00269, 128, 2047, 10.6, 30.0),
    ("XL330-M288", 1200, 0.001, 445, 1750, 0.52, 103.0),
]


@pytest.mark.parametrize("model", list(MODELS.values()), ids=lambda m: m.name)
@pytest.mark.parametrize(("item", "address", "size"), COMMON_LAYOUT, ids=lambda v: str(v))
def test_common_items_sit_where_the_emanual_says(
    model: ModelInfo, item: Item, address: int, size: int
) -> None:
    field = model.field(item)
    assert (field.address, field.size) == (address, size)
    assert field.eeprom == (address < 64)


@pytest.mark.parametrize(
    ("name", "number", "current_unit", "velocity_limit", "current_limit", "stall", "rpm"),
    MODEL_FACTS,
    ids=[fact[0] for fact in MODEL_FACTS],
)
def test_model_facts_match_the_emanual(
    name: str,
    number: int,
    current_unit: float | None,
    velocity_limit: int,
    current_limit: int | None,
    stall: float,
    rpm: float,
) -> None:
    model = model_by_number(number)
    assert model.name == name
    assert model.defaults[Item.MODEL_NUMBER] == number
    assert model.defaults[Item.VELOCITY_LIMIT] == velocity_limit
    assert model.current_a_per_unit == current_unit
    assert model.stall_torque_n_m == stall
    assert model.no_load_speed_rad_s == pytest.approx(rpm * 2 * math.pi / 60)
    if current_limit is None:
        # XL430 / XC430: load in 0.1 % at 126, and no current items at 38 and 102.
        assert not model.has(Item.CURRENT_LIMIT)
        assert not model.has(Item.GOAL_CURRENT)
        assert model.field(Item.PRESENT_LOAD) == model.field(Item.PRESENT_CURRENT)
        assert model.load_fraction_per_unit == 0.001
        assert OperatingMode.CURRENT not in model.operating_modes
    else:
        assert model.field(Item.CURRENT_LIMIT) == Field(38, 2, False, "RW", True)
        assert model.field(Item.GOAL_CURRENT) == Field(102, 2, True, "RW", False)
        assert model.defaults[Item.CURRENT_LIMIT] == current_limit
        assert model.load_fraction_per_unit is None
        assert set(OperatingMode) <= model.operating_modes


def test_units_are_the_x_series_units() -> None:
    model = model_by_name("XM430-W350")
    assert model.position_rad_per_tick == pytest.approx(2 * math.pi / 4096)
    assert model.velocity_rad_s_per_unit == pytest.approx(0.229 * 2 * math.pi / 60)
    assert model.pwm_fraction_per_unit * 885 == pytest.approx(1.0)
    assert model.max_position_ticks == 4095
    assert model.torque_n_m_per_a == pytest.approx(4.1 / 2.3)
    assert model.watchdog_min_firmware == 38


@pytest.mark.parametrize("model", list(MODELS.values()), ids=lambda m: m.name)
def test_fields_do_not_overlap_and_have_device_widths(model: ModelInfo) -> None:
    fields = sorted({(f.address, f.size) for f in model.fields.values()})
    for (address, size), (next_address, _) in itertools.pairwise(fields):
        assert address + size <= next_address
    assert all(size in (1, 2, 4) for _, size in fields)
    assert model.table_size == 147
    for item in model.defaults:
        assert model.has(item), item


@pytest.mark.parametrize(
    ("name", "firmware", "available"),
    [
        ("XM430-W350", 44, False),
        ("XM430-W350", 45, True),
        ("XL430-W250", 46, True),
        ("XL330-M288", 45, False),
        ("XL330-M288", 46, True),
    ],
)
def test_fast_sync_read_needs_the_firmware_the_emanual_names(
    name: str, firmware: int, available: bool
) -> None:
    assert model_by_name(name).fast_sync_read_available(firmware) is available


def test_unknown_models_raise_a_driver_lookup_error_naming_the_known_ones() -> None:
    with pytest.raises(UnknownModelError, match=r"1234.*XM430-W350 \(1020\)") as raised:
        model_by_number(1234)
    assert isinstance(raised.value, LookupError)
    assert isinstance(raised.value, DriverError)
    with pytest.raises(UnknownModelError, match=r"'MX-28'.*XL330-M288"):
        model_by_name("MX-28")
    with pytest.raises(KeyError, match="XL430-W250 has no control-table item GOAL_CURRENT"):
        model_by_name("XL430-W250").field(Item.GOAL_CURRENT)


def test_names_are_matched_loosely() -> None:
    assert model_by_name("xm430-w350-t").model_number == 1020
    assert model_by_name(" XM540-W270-R ").model_number == 1120


def test_hardware_errors_are_described_in_bit_order() -> None:
    assert describe(HardwareError.OVERLOAD | HardwareError.OVERHEATING) == "overheating, overload"
    assert describe(0) == "none"
    assert describe(0x01 | 0x08 | 0x10) == "input voltage, motor encoder, electrical shock"
    assert describe(0x02) == "unknown bit 0x02"
    assert [bit.value for bit in HardwareError] == [0x01, 0x04, 0x08, 0x10, 0x20]


def test_operating_modes_have_the_register_values() -> None:
    assert {mode.name: mode.value for mode in OperatingMode} == {
        "CURRENT": 0,
        "VELOCITY": 1,
        "POSITION": 3,
        "EXTENDED_POSITION": 4,
        "CURRENT_BASED_POSITION": 5,
        "PWM": 16,
    }


def test_baud_rate_indices() -> None:
    assert baud_rate_index(1_000_000) == 3
    assert BAUD_RATES[1] == 57_600
    assert model_by_name("XL330-M288").ranges[Item.BAUD_RATE] == (0, 6)
    with pytest.raises(ValueError, match="no Dynamixel baud rate 12345"):
        baud_rate_index(12_345)


@given(size=st.sampled_from([1, 2, 4]), signed=st.booleans(), value=st.integers())
def test_fields_encode_and_decode_like_the_register(size: int, signed: bool, value: int) -> None:
    field = Field(100, size, signed, "RW", False)
    bits = 8 * size
    data = field.encode(value)
    assert len(data) == size
    expected = value % (1 << bits)
    if signed and expected >= 1 << (bits - 1):
        expected -= 1 << bits
    assert field.decode(bytes(100) + data, 100) == expected


def test_field_encode_rejects_non_integers() -> None:
    with pytest.raises(TypeError, match="integers"):
        Field(0, 1, False, "RW", True).encode(1.5)  # type: ignore[arg-type]
