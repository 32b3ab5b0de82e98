"""The Dynamixel cycle's goal conversion and SYNC_WRITE packets against their references.

The cycle converts goals in one Python loop over lists and packs each SYNC_WRITE with one
``struct``; these tests pin both to the references they replace: the vectorised numpy
conversion (``clip(rint(goal × units per SI unit), low, high)``, the stop goal where the
kind is wrong or the goal is not finite) and
:func:`~herdsman.drivers.dynamixel.protocol.encode_instruction` of the same parameters.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from herdsman.drivers.bus import MODE_GOAL_KIND, GoalKind
from herdsman.drivers.dynamixel.control_table import model_by_name
from herdsman.drivers.dynamixel.cycle import ServoUnits, SyncWritePlan
from herdsman.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    encode_instruction,
    sync_write_parameters,
)

MODELS = [model_by_name(name) for name in ("XM430-W350", "XM430-W350", "XM430-W350", "XL430-W250")]
MODES = ["velocity", "position", "current", "extended_position"]
LIMITS = [(-265, 265), (0, 4095), (-1193, 1193), (-1_048_575, 1_048_575)]
UNITS = ServoUnits(MODELS, MODES, LIMITS)


def _reference(kind: np.ndarray, goal: np.ndarray, last_position_rad: np.ndarray) -> list[int]:
    velocity = np.array(UNITS.velocity_rad_s_per_unit)
    tick = np.array(UNITS.position_rad_per_tick)
    current = np.array(
        [
            1.0 / (m.torque_n_m_per_a * m.current_a_per_unit)
            if m.current_a_per_unit is not None
            else 0.0
            for m in MODELS
        ]
    )
    is_velocity = np.array([mode == "velocity" for mode in MODES])
    is_position = np.array([mode.endswith("position") for mode in MODES])
    per_si = np.where(is_velocity, 1.0 / velocity, np.where(is_position, 1.0 / tick, current))
    want = np.array([MODE_GOAL_KIND[mode] for mode in MODES], dtype=np.int8)
    take = (kind == want) & np.isfinite(goal)
    target = np.where(take, goal, 0.0)
    target = np.where(is_position & ~take, last_position_rad, target)
    low = np.array([low for low, _ in LIMITS], dtype=float)
    high = np.array([high for _, high in LIMITS], dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # huge goals overflow to ±inf
        units = np.clip(np.rint(target * per_si), low, high)
    return [int(u) for u in units]


_goal = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-50.0, 50.0),
    st.sampled_from([0.0, 0.5, -0.5, 1e300, -1e300, 2.5e-3]),
)


@settings(max_examples=400, deadline=None)
@given(
    kinds=st.lists(st.sampled_from(list(GoalKind)), min_size=4, max_size=4),
    goals=st.lists(_goal, min_size=4, max_size=4),
    last=st.lists(st.floats(-300.0, 300.0), min_size=4, max_size=4),
)
def test_goal_units_are_the_vectorised_reference(
    kinds: list[GoalKind], goals: list[float], last: list[float]
) -> None:
    kind = np.array(kinds, dtype=np.int8)
    goal = np.array(goals)
    assert UNITS.goal_units(kind, goal, last) == _reference(kind, goal, np.array(last))


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=3, max_size=3),
    size=st.sampled_from([2, 4]),
)
@example(values=[0x00FDFFFF, 1, 2], size=4)  # FF FF FD among the values: byte stuffing
def test_a_sync_write_plan_packs_what_encode_instruction_gives(
    values: list[int], size: int
) -> None:
    ids = [7, 3, 250]
    if size == 2:
        values = [v % 0x10000 - 0x8000 for v in values]
    plan = SyncWritePlan(ids, [0, 1, 2], 104, size)
    data = {
        device_id: value.to_bytes(size, "little", signed=True)
        for device_id, value in zip(ids, values, strict=True)
    }
    expected = encode_instruction(
        BROADCAST_ID, Instruction.SYNC_WRITE, sync_write_parameters(104, size, data)
    )
    assert plan.packet(values) == expected
