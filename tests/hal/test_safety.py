"""The compiled safety filter gives the commands of its numpy reference, whatever comes in."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal import safety
from herdsman.controller.hal.safety import (
    filter_commands,
    filter_commands_by_health,
)
from herdsman.controller.hal.types import (
    CommandMode,
    Health,
    JointCommands,
    JointKind,
    JointSpec,
    MobilityLimits,
    PlantSpec,
    RobotSpec,
)
from herdsman.controller.robot_models import build_spec
from tests.hal.references import filter_commands_reference


def _spec(n: int):  # type: ignore[no-untyped-def]
    robots = [
        RobotSpec(
            name=f"r{index}",
            robot_type="diff_drive",
            model="diff_drive",
            group="g",
            backend="sim",
            radius_m=0.3,
            limits=MobilityLimits(max_speed_m_s=1.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=2.0),
            wheel_radius_m=0.1,
            track_width_m=0.4,
            motor_time_constant_s=0.05,
            mass_kg=5.0,
            drive_effort_limit=2.0,
        )
        for index in range(n)
    ]
    return build_spec(robots)


def _same(a: JointCommands, b: JointCommands) -> None:
    np.testing.assert_array_equal(a.mode, b.mode)
    np.testing.assert_array_equal(a.value, b.value)
    assert a.mode.dtype == b.mode.dtype == np.int8


_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e300, -1e300, 5.0, -5.0]),
)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n=st.integers(1, 6))
def test_compiled_filter_equals_the_reference(data: st.DataObject, n: int) -> None:
    spec = _spec(n)
    j = spec.n_joints
    mode = np.array(data.draw(st.lists(st.integers(-3, 6), min_size=j, max_size=j)), dtype=np.int8)
    value = np.array(data.draw(st.lists(_VALUES, min_size=j, max_size=j)), dtype=np.float64)
    measured = np.array(data.draw(st.lists(_VALUES, min_size=j, max_size=j)), dtype=np.float64)
    enabled = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=np.bool_)
    commands = JointCommands(mode, value)
    got = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    want = filter_commands_reference(
        spec, commands, measured_position=measured, robot_enabled=enabled
    )
    _same(got, want)
    assert np.isfinite(got.value).all()
    # The inputs are not modified.
    np.testing.assert_array_equal(commands.mode, mode)


def test_a_large_random_batch_matches_the_reference() -> None:
    spec = _spec(2000)
    j = spec.n_joints
    rng = np.random.default_rng(0)
    value = rng.normal(0.0, 50.0, j)
    value[rng.random(j) < 0.1] = np.nan
    value[rng.random(j) < 0.05] = -np.inf
    measured = rng.normal(0.0, 1.0, j)
    measured[rng.random(j) < 0.3] = np.nan
    commands = JointCommands(rng.integers(-1, 6, j).astype(np.int8), value)
    enabled = rng.random(spec.n_robots) > 0.1
    got = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    want = filter_commands_reference(
        spec, commands, measured_position=measured, robot_enabled=enabled
    )
    _same(got, want)
    assert set(np.unique(got.mode)) <= {int(mode) for mode in CommandMode}


def test_arrays_of_the_wrong_shape_are_refused() -> None:
    spec = _spec(3)
    j = spec.n_joints
    commands = JointCommands(np.zeros(j, dtype=np.int8), np.zeros(j))
    with pytest.raises(ValueError, match="robot_enabled"):
        filter_commands(
            spec, commands, measured_position=np.zeros(j), robot_enabled=np.ones(2, dtype=bool)
        )
    with pytest.raises(ValueError, match="measured"):
        filter_commands(
            spec, commands, measured_position=np.zeros(j - 1), robot_enabled=np.ones(3, dtype=bool)
        )


# --- the fast path for the usual tick (every joint VELOCITY, finite, every robot enabled) ---


class _KernelCalls:
    """Counts the calls of the general compiled pass, which runs whenever the fast one fails."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.count = 0
        general = safety._filter_kernel

        def counted(*args: object) -> None:
            self.count += 1
            general(*args)

        monkeypatch.setattr(safety, "_filter_kernel", counted)


def _general_pass(spec, commands: JointCommands, measured, enabled) -> JointCommands:  # type: ignore[no-untyped-def]
    """What the filter returned before it had a fast path: the general compiled pass alone.

    The fast path must give these commands to the bit. (The numpy reference may differ from
    both in the sign of a zero: the compiled clamp keeps ``-0.0`` on a tie.)
    """
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(safety, "_velocity_kernel", lambda *arguments: False)
        return filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)


def _velocity_commands(spec, rng: np.random.Generator) -> JointCommands:  # type: ignore[no-untyped-def]
    j = spec.n_joints
    value = rng.normal(0.0, 40.0, j)  # many beyond the wheels' 10 rad/s limits: clamped
    value[rng.random(j) < 0.1] = -0.0
    return JointCommands(np.full(j, CommandMode.VELOCITY, dtype=np.int8), value)


def test_the_usual_tick_takes_the_fast_path_with_the_references_commands(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _KernelCalls(monkeypatch)
    spec = _spec(500)
    rng = np.random.default_rng(3)
    commands = _velocity_commands(spec, rng)
    measured = rng.normal(0.0, 1.0, spec.n_joints)
    enabled = np.ones(spec.n_robots, dtype=np.bool_)
    got = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    assert calls.count == 0  # the fast path answered
    _same_bits(got, _general_pass(spec, commands, measured, enabled))
    assert calls.count == 1
    want = filter_commands_reference(
        spec, commands, measured_position=measured, robot_enabled=enabled
    )
    _same(got, want)
    limit = spec.joint_velocity_limit
    assert (got.value == limit).any()  # clamps happened, both ways
    assert (got.value == -limit).any()


def _leave_fast_path(spec, commands: JointCommands, case: str, where: int):  # type: ignore[no-untyped-def]
    """A copy of the commands and the enabled mask, changed at joint ``where`` by ``case``."""
    mode, value = commands.mode.copy(), commands.value.copy()
    enabled = np.ones(spec.n_robots, dtype=np.bool_)
    if case == "disabled robot":
        enabled[spec.joint_robot_index[where]] = False
    elif case in ("nan", "inf", "-inf"):
        value[where] = float(case)
    else:
        mode[where] = {
            "effort": CommandMode.EFFORT,
            "position": CommandMode.POSITION,
            "disabled": CommandMode.DISABLED,
            "unknown": 7,
            "negative": -1,
        }[case]
    return JointCommands(mode, value), enabled


@pytest.mark.parametrize(
    "case",
    [
        "disabled robot",
        "nan",
        "inf",
        "-inf",
        "effort",
        "position",
        "disabled",
        "unknown",
        "negative",
    ],
)
@pytest.mark.parametrize("where", ["first", "middle", "last"])
def test_a_tick_that_leaves_the_fast_path_gets_the_references_commands(
    monkeypatch: pytest.MonkeyPatch, case: str, where: str
) -> None:
    calls = _KernelCalls(monkeypatch)
    spec = _spec(300)
    rng = np.random.default_rng(5)
    joint = {"first": 0, "middle": spec.n_joints // 2 + 1, "last": spec.n_joints - 1}[where]
    commands, enabled = _leave_fast_path(spec, _velocity_commands(spec, rng), case, joint)
    measured = rng.normal(0.0, 1.0, spec.n_joints)
    got = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    assert calls.count == 1  # the general pass wrote every joint after the fast one gave up
    general = _general_pass(spec, commands, measured, enabled)
    _same_bits(got, general)
    want = filter_commands_reference(
        spec, commands, measured_position=measured, robot_enabled=enabled
    )
    _same(got, want)
    assert np.isfinite(got.value).all()
    health = np.where(enabled, Health.OK, Health.FAULT).astype(np.int8)
    by_health = filter_commands_by_health(spec, commands, measured_position=measured, health=health)
    _same_bits(by_health, general)


@settings(max_examples=80, deadline=None)
@given(data=st.data(), n=st.integers(0, 6))
def test_the_fast_and_the_general_pass_agree_near_the_usual_tick(
    data: st.DataObject, n: int
) -> None:
    # Mostly VELOCITY, finite and enabled, so that both paths run on similar inputs.
    spec = _spec(n)
    j = spec.n_joints
    mode = np.array(
        data.draw(st.lists(st.sampled_from([2, 2, 2, 2, 0, 3, 9]), min_size=j, max_size=j)),
        dtype=np.int8,
    )
    value = np.array(data.draw(st.lists(_VALUES, min_size=j, max_size=j)), dtype=np.float64)
    measured = np.zeros(j)
    flags = st.sampled_from([True, True, True, False])
    enabled = np.array(data.draw(st.lists(flags, min_size=n, max_size=n)), dtype=np.bool_)
    commands = JointCommands(mode, value)
    got = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    _same_bits(got, _general_pass(spec, commands, measured, enabled))
    want = filter_commands_reference(
        spec, commands, measured_position=measured, robot_enabled=enabled
    )
    _same(got, want)


def test_a_spec_with_a_joint_that_refuses_velocity_has_no_fast_path() -> None:
    robot = RobotSpec(
        name="arm",
        robot_type="arm",
        model="arm",
        group="g",
        backend="sim",
        radius_m=0.3,
        limits=MobilityLimits(max_speed_m_s=1.0, max_accel_m_s2=1.0, max_turn_rate_rad_s=1.0),
    )
    joint = JointSpec(
        name="shoulder",
        robot_index=0,
        kind=JointKind.REVOLUTE,
        modes=frozenset({CommandMode.POSITION, CommandMode.EFFORT}),
        velocity_limit=1.0,
        effort_limit=2.0,
    )
    spec = PlantSpec.build([robot], [joint])
    assert spec.velocity_command_limit is None
    commands = JointCommands(np.array([CommandMode.VELOCITY], dtype=np.int8), np.array([0.5]))
    sent = filter_commands(
        spec, commands, measured_position=np.zeros(1), robot_enabled=np.ones(1, bool)
    )
    assert (int(sent.mode[0]), float(sent.value[0])) == (CommandMode.DISABLED, 0.0)


def test_the_fast_paths_limits_are_the_velocity_bounds_of_the_general_pass() -> None:
    spec = _spec(4)
    limit = spec.velocity_command_limit
    assert limit is not None
    assert not limit.flags.writeable
    lower, upper = spec.joint_command_bounds
    velocity = int(CommandMode.VELOCITY)
    np.testing.assert_array_equal(limit, upper[velocity :: len(CommandMode)])
    np.testing.assert_array_equal(-limit, lower[velocity :: len(CommandMode)])
    np.testing.assert_array_equal(limit, spec.joint_velocity_limit)
    # Bounds that are not each other's negation (to the bit) leave no fast path.
    skewed = PlantSpec.build(spec.robots, spec.joints)
    lower = lower.copy()
    lower[velocity] = -0.5 * upper[velocity]
    skewed.__dict__["joint_command_bounds"] = (lower, upper)  # the cached property's slot
    assert skewed.velocity_command_limit is None


def test_health_codes_enable_exactly_the_robots_that_are_not_faulted() -> None:
    spec = _spec(6)
    rng = np.random.default_rng(9)
    commands = _velocity_commands(spec, rng)
    measured = np.zeros(spec.n_joints)
    health = np.array([Health.OK, Health.STALE, Health.FAULT, Health.OK, 7, Health.FAULT])
    enabled = health != Health.FAULT
    want = filter_commands(spec, commands, measured_position=measured, robot_enabled=enabled)
    assert not (want.mode[spec.joint_robot_index == 2]).any()
    for codes in (health.astype(np.int8), health.astype(np.int64), health.tolist()):
        got = filter_commands_by_health(spec, commands, measured_position=measured, health=codes)
        _same_bits(got, want)
    with pytest.raises(ValueError, match="robot_enabled"):
        filter_commands_by_health(
            spec, commands, measured_position=measured, health=np.zeros(5, dtype=np.int8)
        )
    with pytest.raises(ValueError, match="measured"):
        filter_commands_by_health(
            spec, commands, measured_position=np.zeros(3), health=health.astype(np.int8)
        )


def _same_bits(a: JointCommands, b: JointCommands) -> None:
    _same(a, b)
    assert a.value.tobytes() == b.value.tobytes()  # signed zeros too


_WARM_UP_CHECK = """
import numpy as np
from herdsman.controller.hal import safety
from herdsman.controller.hal.safety import filter_commands_by_health
from herdsman.controller.hal.types import CommandMode, Health, JointCommands
from tests.hal.test_safety import _spec

safety.warm_kernels()
kernels = (safety._velocity_kernel, safety._filter_kernel)
loaded = [list(kernel.signatures) for kernel in kernels]
spec = _spec(4)
j = spec.n_joints
commands = JointCommands(np.full(j, CommandMode.VELOCITY, dtype=np.int8), np.ones(j))
measured = np.zeros(j)
health = np.array([Health.OK, Health.FAULT, Health.OK, Health.STALE], dtype=np.int8)
for codes in (np.zeros(4, dtype=np.int8), health):
    filter_commands_by_health(spec, commands, measured_position=measured, health=codes)
commands.mode[1] = CommandMode.EFFORT
filter_commands_by_health(spec, commands, measured_position=measured, health=health)
used = [list(kernel.signatures) for kernel in kernels]
assert used == loaded, (loaded, used)
"""


def test_the_warm_up_loads_the_passes_a_tick_uses() -> None:
    # After warm_kernels (LifecyclePlant.activate runs it), no tick compiles or loads a pass,
    # neither the usual one nor one that leaves the fast path (a fault, another mode). In a
    # fresh interpreter: in this one, earlier tests have loaded them already.
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", _WARM_UP_CHECK], cwd=root, check=True, timeout=100)
