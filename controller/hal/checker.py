"""The Plant contract as a public checker, like gymnasium's ``check_env``.

Every backend — herdsman's own and a third party's, registered through the
``herdsman.backends`` entry points — must pass the same checks: the lifecycle, the shapes,
dtypes and units of the state, exact time, motion that matches the commands, the safety
filter's output, determinism for a seed, fault isolation, and the latched emergency stop.
They use only the seam (the :class:`~herdsman.controller.hal.plant.Plant` protocol and its
optional capabilities), so they hold for simulated and real plants alike::

    >>> from herdsman.controller.hal.checker import PlantUnderTest, check_plant
    >>> subject = PlantUnderTest(make_plant=make, initial_position_world_m=xyz,
    ...                          initial_yaw_rad=yaw)  # doctest: +SKIP
    >>> check_plant(subject)  # doctest: +SKIP   (raises PlantCheckError listing failures)

The group a subject builds must contain differential-drive robots (``wheel_left`` /
``wheel_right`` velocity joints); point masses (``drive_x`` / ``drive_y``) are checked when
present. Each check shuts down every plant it made.

Exception tree::

    PlantCheckError (AssertionError)   check_plant: one or more checks failed (all listed)
    PlantContractError (AssertionError) one check's finding (what run_check raises)
    CheckSkipped (Exception)           a check that does not apply to this subject
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from herdsman.controller.hal.capabilities import FaultInjection
from herdsman.controller.hal.errors import LifecycleError, SpecError
from herdsman.controller.hal.plant import LifecycleState, Plant
from herdsman.controller.hal.types import (
    CommandMode,
    FloatArray,
    Health,
    IntArray,
    JointCommands,
    PlantState,
)

__all__ = [
    "PLANT_CHECKS",
    "CheckSkipped",
    "CheckTolerances",
    "PlantCheck",
    "PlantCheckError",
    "PlantContractError",
    "PlantUnderTest",
    "check_plant",
    "run_check",
]

# Joint and model names of the shipped robot models (the checker drives these).
_DIFF_DRIVE, _POINT_MASS = "diff_drive", "point_mass"
_WHEEL_LEFT, _DRIVE_X, _DRIVE_Y = "wheel_left", "drive_x", "drive_y"
# A robot this slow (m/s) counts as at rest.
_AT_REST_M_S = 0.05


class PlantContractError(AssertionError):
    """One check found the plant breaking the contract; the message says how."""


class PlantCheckError(AssertionError):
    """:func:`check_plant` found failures; ``failures`` maps each check's name to its message."""

    def __init__(self, failures: dict[str, str]) -> None:
        self.failures = dict(failures)
        lines = "\n".join(f"- {name}: {message}" for name, message in failures.items())
        super().__init__(f"{len(failures)} plant check(s) failed:\n{lines}")


class CheckSkipped(Exception):  # noqa: N818 - a signal, like unittest.SkipTest
    """The check does not apply to this subject (the message says why)."""


@dataclass(frozen=True, kw_only=True)
class CheckTolerances:
    """How closely a backend must match the ideal behaviour the checks expect.

    Attributes:
        speed_fraction: Relative error allowed on a steady speed.
        heading_rad: Largest angle between a diff-drive robot's displacement and its heading
            when driven straight.
        settle_s: Time a robot needs to reach a commanded speed from rest, or rest after a
            stop.
        position_m: How far a robot may be from its initial position at configure, or
            drift in a second without commands.
        yaw_rad: How far its yaw may be from the initial yaw at configure.
    """

    speed_fraction: float = 0.05
    heading_rad: float = 0.02
    settle_s: float = 2.0
    position_m: float = 1e-9
    yaw_rad: float = 1e-9


@dataclass(frozen=True, kw_only=True)
class PlantUnderTest:
    """A backend as the checks see it.

    Attributes:
        make_plant: ``make_plant(seed=…, noisy=…)`` builds a new, unconfigured plant of the
            same group each call; ``noisy=True`` turns on whatever makes runs depend on the
            seed (sensor or actuator noise).
        initial_position_world_m: (N, 3) where the plant's robots are put.
        initial_yaw_rad: (N,) their headings.
        break_robot: Makes one robot fail the way this backend's robots fail (a servo
            overheating, a drive sending an EMCY); by default the plant's own
            :class:`~herdsman.controller.hal.capabilities.FaultInjection`.
        has_noise: Whether ``noisy=True`` makes runs depend on the seed (the different-seed
            check is skipped otherwise).
        tolerances: What the backend's physics allows.
        control_period_s: Period of the control loop the checks emulate.
    """

    make_plant: Callable[..., Plant]
    initial_position_world_m: FloatArray
    initial_yaw_rad: FloatArray
    break_robot: Callable[[Plant, int], None] | None = None
    has_noise: bool = False
    tolerances: CheckTolerances = field(default_factory=CheckTolerances)
    control_period_s: float = 0.01


@dataclass(frozen=True)
class PlantCheck:
    """One check of the contract.

    Attributes:
        name: What it checks, as a sentence in snake case.
        run: Runs it against a session (raises :class:`PlantContractError` or
            :class:`CheckSkipped`).
    """

    name: str
    run: Callable[[_Session], None]


class _Session:
    """One check's plants: made through the subject, all shut down afterwards."""

    def __init__(self, subject: PlantUnderTest) -> None:
        self.subject = subject
        self.tolerances = subject.tolerances
        self.period_s = subject.control_period_s
        self._made: list[Plant] = []

    def make(self, *, seed: int = 0, noisy: bool = False) -> Plant:
        plant = self.subject.make_plant(seed=seed, noisy=noisy)
        self._made.append(plant)
        return plant

    def configured(self, *, seed: int = 0, noisy: bool = False) -> Plant:
        plant = self.make(seed=seed, noisy=noisy)
        plant.configure()
        return plant

    def active(self, *, seed: int = 0, noisy: bool = False) -> Plant:
        plant = self.configured(seed=seed, noisy=noisy)
        plant.activate()
        return plant

    def break_robot(self, plant: Plant, robot_index: int) -> None:
        if self.subject.break_robot is not None:
            self.subject.break_robot(plant, robot_index)
        elif isinstance(plant, FaultInjection):
            plant.inject_fault(robot_index, "fault injected by the plant checker")
        else:
            raise CheckSkipped("the plant cannot inject faults and the subject breaks none")

    def close(self) -> None:
        for plant in self._made:
            plant.shutdown()


# ---- assertions -----------------------------------------------------------------------------


def _expect(condition: bool | np.bool_, message: str) -> None:
    if not condition:
        raise PlantContractError(message)


def _close(
    actual: object, expected: object, what: str, *, rtol: float = 0.0, atol: float = 0.0
) -> None:
    a = np.asarray(actual, dtype=np.float64)
    e = np.broadcast_to(np.asarray(expected, dtype=np.float64), a.shape)
    if not np.all(np.abs(a - e) <= atol + rtol * np.abs(e)):
        worst = float(np.max(np.abs(a - e)))
        raise PlantContractError(f"{what}: off by up to {worst:.3g} (allowed {atol} + {rtol}·|x|)")


@contextmanager
def _refused(error: type[Exception], what: str, *, match: str = "") -> Iterator[None]:
    try:
        yield
    except error as err:
        _expect(re.search(match, str(err)) is not None, f"{what}: message {err!s} lacks {match!r}")
        return
    raise PlantContractError(f"{what} was accepted; expected {error.__name__}")


def _same_states(first: PlantState, second: PlantState, what: str) -> None:
    for item in dataclasses.fields(PlantState):
        a, b = getattr(first, item.name), getattr(second, item.name)
        if isinstance(a, np.ndarray):
            _expect(a.dtype == b.dtype and np.array_equal(a, b), f"{what}: {item.name} differs")
        else:
            _expect(a == b, f"{what}: {item.name} differs")


# ---- driving --------------------------------------------------------------------------------


def _robots_of(plant: Plant, model: str) -> IntArray:
    return plant.spec.robots_with_model(model)


def _drive_commands(
    plant: Plant,
    *,
    speed_m_s: float = 1.0,
    turn_rad_s: float = 0.0,
    point_mass_velocity_m_s: tuple[float, float] = (0.0, 0.0),
) -> JointCommands:
    """Velocity commands: diff drives at (speed, turn), point masses at a world velocity."""
    spec = plant.spec
    value = np.zeros(spec.n_joints)
    for index, joint in enumerate(spec.joints):
        robot = spec.robots[joint.robot_index]
        if robot.model == _DIFF_DRIVE:
            side = -1.0 if joint.name == _WHEEL_LEFT else 1.0
            rim_m_s = speed_m_s + side * turn_rad_s * robot.track_width_m / 2.0
            value[index] = rim_m_s / robot.wheel_radius_m
        elif joint.name == _DRIVE_X:
            value[index] = point_mass_velocity_m_s[0]
        elif joint.name == _DRIVE_Y:
            value[index] = point_mass_velocity_m_s[1]
    return JointCommands(np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8), value)


def _forward(plant: Plant) -> Callable[[PlantState, int], JointCommands]:
    def commands(_state: PlantState, _k: int) -> JointCommands:
        return _drive_commands(plant, speed_m_s=1.0, point_mass_velocity_m_s=(1.0, 0.0))

    return commands


def _run(
    plant: Plant,
    commands: Callable[[PlantState, int], JointCommands],
    duration_s: float,
    period_s: float,
) -> tuple[PlantState, list[JointCommands]]:
    """A control loop: read, write, advance to start + k·period (no drift); returns the end."""
    start_s = plant.read().time_s
    sent: list[JointCommands] = []
    for k in range(1, round(duration_s / period_s) + 1):
        state = plant.read()
        sent.append(plant.write(commands(state, k)))
        plant.advance(start_s + k * period_s)
    return plant.read(), sent


def _varying_commands(plant: Plant) -> Callable[[PlantState, int], JointCommands]:
    def commands(_state: PlantState, k: int) -> JointCommands:
        phase = 0.05 * k
        return _drive_commands(
            plant,
            speed_m_s=1.2 * math.sin(phase),
            turn_rad_s=1.5 * math.cos(0.7 * phase),
            point_mass_velocity_m_s=(math.cos(phase), math.sin(1.3 * phase)),
        )

    return commands


def _to_state(session: _Session, state: str) -> Plant:
    """A plant in lifecycle ``state`` (an ACTIVE one is driving forward)."""
    plant = session.make()
    if state in ("inactive", "active", "finalized"):
        plant.configure()
    if state == "active":
        plant.activate()
        _run(plant, _forward(plant), 0.2, session.period_s)
    if state == "finalized":
        plant.shutdown()
    return plant


# ---- the seam and the lifecycle -------------------------------------------------------------


def _a_backend_is_a_plant(session: _Session) -> None:
    plant = session.make()
    _expect(isinstance(plant, Plant), f"{type(plant).__name__} does not satisfy Plant")
    _expect(plant.lifecycle_state is LifecycleState.UNCONFIGURED, "a new plant is not UNCONFIGURED")
    _expect(plant.emergency_stop_reason is None, "a new plant has an emergency stop latched")
    _expect(plant.spec.n_robots == len(session.subject.initial_yaw_rad), "spec and setup differ")
    _expect(plant.spec.robots_with_model(_DIFF_DRIVE).size > 0, "the group has no diff drives")


def _calls_before_configure_are_refused(session: _Session) -> None:
    plant = session.make()
    with _refused(LifecycleError, "read() before configure()", match="configure"):
        plant.read()
    with _refused(LifecycleError, "advance() before configure()", match="configure"):
        plant.advance(0.01)
    with _refused(LifecycleError, "write() before configure()"):
        plant.write(JointCommands.disabled(plant.spec))
    with _refused(LifecycleError, "activate() before configure()"):
        plant.activate()


def _write_before_activate_is_refused(session: _Session) -> None:
    plant = session.configured()
    with _refused(LifecycleError, "write() before activate()", match="activate"):
        plant.write(JointCommands.disabled(plant.spec))


def _write_after_deactivate_is_refused(session: _Session) -> None:
    plant = session.active()
    plant.write(_drive_commands(plant))
    plant.deactivate()
    _expect(plant.lifecycle_state is LifecycleState.INACTIVE, "deactivate() did not reach INACTIVE")
    with _refused(LifecycleError, "write() after deactivate()"):
        plant.write(_drive_commands(plant))


def _activate_twice_is_refused(session: _Session) -> None:
    plant = session.active()
    with _refused(LifecycleError, "a second activate()", match="deactivate"):
        plant.activate()
    _expect(plant.lifecycle_state is LifecycleState.ACTIVE, "a refused activate() changed state")


def _configure_twice_or_after_shutdown_is_refused(session: _Session) -> None:
    plant = session.configured()
    with _refused(LifecycleError, "a second configure()"):
        plant.configure()
    plant.shutdown()
    with _refused(LifecycleError, "configure() after shutdown()", match="shut down"):
        plant.configure()


def _deactivate_outside_active_does_nothing(session: _Session) -> None:
    plant = session.make()
    plant.deactivate()
    _expect(plant.lifecycle_state is LifecycleState.UNCONFIGURED, "deactivate() left UNCONFIGURED")
    plant.configure()
    plant.deactivate()
    _expect(plant.lifecycle_state is LifecycleState.INACTIVE, "deactivate() left INACTIVE")


def _shutdown_from_every_state_is_final_and_idempotent(session: _Session) -> None:
    for state in ("unconfigured", "inactive", "active"):
        plant = _to_state(session, state)
        plant.shutdown()
        plant.shutdown()
        _expect(plant.lifecycle_state is LifecycleState.FINALIZED, f"shutdown from {state}")
        for call, name in ((plant.read, "read()"), (plant.activate, "activate()")):
            with _refused(LifecycleError, f"{name} after shutdown from {state}"):
                call()
        with _refused(LifecycleError, f"advance() after shutdown from {state}"):
            plant.advance(1.0)


def _the_context_manager_shuts_down_even_when_the_body_raises(session: _Session) -> None:
    with session.make() as plant:
        plant.configure()
        plant.activate()
    _expect(plant.lifecycle_state is LifecycleState.FINALIZED, "leaving the block: not shut down")
    failing = session.make()
    try:
        with failing:
            failing.configure()
            raise _BodyError
    except _BodyError:
        pass
    _expect(failing.lifecycle_state is LifecycleState.FINALIZED, "a raising block: not shut down")


class _BodyError(Exception):
    """Raised inside a ``with plant:`` block by a check."""


def _reactivation_starts_from_rest_not_from_stale_targets(session: _Session) -> None:
    plant = session.active()
    _run(plant, _forward(plant), 1.0, session.period_s)
    plant.deactivate()
    plant.advance(plant.read().time_s + session.tolerances.settle_s)
    stopped = plant.read()
    _expect(np.all(stopped.speed_m_s < _AT_REST_M_S), "deactivate() did not stop the robots")
    plant.activate()
    plant.advance(stopped.time_s + 1.0)
    _expect(np.all(plant.read().speed_m_s < _AT_REST_M_S), "reactivated plant drove to old targets")


# ---- state ----------------------------------------------------------------------------------


def _the_state_has_the_documented_shapes_dtypes_and_units(session: _Session) -> None:
    plant = session.configured()
    spec, subject, tolerance = plant.spec, session.subject, session.tolerances
    state = plant.read()
    try:
        state.check(spec)
    except SpecError as err:
        raise PlantContractError(f"state does not match the spec: {err}") from err
    for name in (
        "position_world_m",
        "attitude_rpy_rad",
        "velocity_world_m_s",
        "angular_velocity_world_rad_s",
        "joint_position",
        "joint_velocity",
        "joint_effort",
        "last_good_time_s",
    ):
        array = getattr(state, name)
        _expect(array.dtype == np.float64, f"{name} is {array.dtype}, not float64")
        _expect(bool(np.all(np.isfinite(array))), f"{name} is not finite")
    _expect(state.position_world_m.shape == (spec.n_robots, 3), "position_world_m shape")
    _expect(state.joint_position.shape == (spec.n_joints,), "joint_position shape")
    _expect(state.health.dtype == np.int8, "health is not int8")
    _expect(set(state.health.tolist()) <= {int(code) for code in Health}, "unknown health code")
    _expect(len(state.health_reason) == spec.n_robots, "one health reason per robot")
    _expect(all(isinstance(r, str) for r in state.health_reason), "health reasons are str")
    pairs = state.contact_pairs
    _expect(pairs.ndim == 2 and pairs.shape[1] == 2, "contact_pairs is not (k, 2)")
    _expect(bool(np.issubdtype(pairs.dtype, np.integer)), "contact_pairs are not integers")
    _expect(isinstance(state.time_s, float), "time_s is not a float")
    # metres: the robots are where the setup put them; radians: yaw in (−π, π]
    _close(
        state.position_world_m,
        subject.initial_position_world_m,
        "start position",
        atol=tolerance.position_m,
    )
    _expect(bool(np.all((state.yaw_rad > -math.pi) & (state.yaw_rad <= math.pi))), "yaw range")
    heading_error = np.angle(np.exp(1j * (state.yaw_rad - subject.initial_yaw_rad)))
    _expect(bool(np.all(np.abs(heading_error) <= tolerance.yaw_rad)), "start yaw")


def _a_healthy_group_reports_ok_and_fresh_readings(session: _Session) -> None:
    plant = session.active()
    state, _ = _run(plant, _forward(plant), 0.2, session.period_s)
    _expect(bool(np.all(state.health == Health.OK)), f"health not OK: {state.health_reason}")
    _expect(all(reason == "" for reason in state.health_reason), "OK robots with a reason")
    _expect(bool(np.all(state.last_good_time_s == state.time_s)), "readings are not fresh")


def _robots_stay_put_without_commands(session: _Session) -> None:
    plant = session.configured()
    start = plant.read()
    plant.advance(start.time_s + 1.0)
    end = plant.read()
    _close(
        end.position_world_m,
        start.position_world_m,
        "drift without commands",
        atol=session.tolerances.position_m,
    )


def _read_returns_arrays_the_caller_cannot_use_to_change_the_plant(session: _Session) -> None:
    plant = session.active()
    plant.write(_drive_commands(plant))
    plant.advance(plant.read().time_s + 0.1)
    before = plant.read()
    scribbled = plant.read()
    for item in dataclasses.fields(PlantState):
        array = getattr(scribbled, item.name)
        if isinstance(array, np.ndarray) and array.size:
            try:
                array[...] = 99
            except ValueError:  # read-only arrays are the best answer
                continue
    _same_states(plant.read(), before, "after scribbling on a read state")


def _yaw_stays_in_minus_pi_to_pi_while_spinning(session: _Session) -> None:
    plant = session.active()
    yaws: list[FloatArray] = []

    def spin(state: PlantState, _k: int) -> JointCommands:
        yaws.append(state.yaw_rad.copy())
        return _drive_commands(plant, speed_m_s=0.0, turn_rad_s=2.5)

    state, _ = _run(plant, spin, 4.0, session.period_s)
    yaws.append(state.yaw_rad)
    every = np.concatenate(yaws)
    _expect(bool(np.all((every > -math.pi) & (every <= math.pi))), "yaw left (−π, π]")
    unwrapped = np.unwrap(np.stack(yaws)[:, _robots_of(plant, _DIFF_DRIVE)], axis=0)
    turned = np.abs(unwrapped[-1] - unwrapped[0])
    _expect(bool(np.all(turned > 2 * math.pi)), "diff drives did not turn a full turn at 2.5 rad/s")


# ---- time -----------------------------------------------------------------------------------


def _time_lands_exactly_on_until(session: _Session) -> None:
    plant = session.configured()
    start_s = plant.read().time_s
    for offset_s in (0.01, 0.02, 0.0237, 0.0237, 1.0 / 3.0, 0.5, 1.0, 1.0 + 1e-7, 2.0):
        plant.advance(start_s + offset_s)
        now_s = plant.read().time_s
        _expect(now_s == start_s + offset_s, f"advance({start_s + offset_s!r}) reached {now_s!r}")


def _time_advances_without_drift_over_many_periods(session: _Session) -> None:
    plant = session.active()
    start_s = plant.read().time_s
    state, _ = _run(plant, _forward(plant), 500 * session.period_s, session.period_s)
    _expect(state.time_s == start_s + 500 * session.period_s, "time drifted over 500 periods")


def _advance_backwards_or_to_a_non_finite_time_is_refused(session: _Session) -> None:
    plant = session.configured()
    start_s = plant.read().time_s
    plant.advance(start_s + 1.0)
    for until_s in (start_s + 0.5, math.nan, math.inf):
        with _refused(SpecError, f"advance({until_s})"):
            plant.advance(until_s)
    _expect(plant.read().time_s == start_s + 1.0, "a refused advance() moved time")


# ---- motion ---------------------------------------------------------------------------------


def _forward_commands_move_diff_drives_along_their_heading_at_that_speed(
    session: _Session,
) -> None:
    plant = session.active()
    tolerance, period_s, speed_m_s = session.tolerances, session.period_s, 1.0
    robots = _robots_of(plant, _DIFF_DRIVE)
    drive = _forward(plant)
    start = plant.read()
    settled, _ = _run(plant, drive, tolerance.settle_s, period_s)
    end, _ = _run(plant, drive, 1.0, period_s)
    moved = end.position_xy_m[robots] - start.position_xy_m[robots]
    direction = np.arctan2(moved[:, 1], moved[:, 0])
    heading_error = np.angle(np.exp(1j * (direction - start.yaw_rad[robots])))
    _expect(bool(np.all(np.abs(heading_error) < tolerance.heading_rad)), "left the heading")
    last_second = end.position_xy_m[robots] - settled.position_xy_m[robots]
    last_second_m = np.linalg.norm(last_second, axis=1)
    _close(last_second_m, speed_m_s, "distance in the last second", rtol=tolerance.speed_fraction)
    _close(end.speed_m_s[robots], speed_m_s, "reported speed", rtol=tolerance.speed_fraction)
    yaw = end.yaw_rad[robots]
    velocity = end.velocity_xy_m_s[robots]
    along = velocity[:, 0] * np.cos(yaw) + velocity[:, 1] * np.sin(yaw)
    _close(along, speed_m_s, "velocity along the heading", rtol=tolerance.speed_fraction)
    # units: wheel speed (rad/s) × wheel radius (m) = forward speed (m/s)
    spec = plant.spec
    radius_m = np.array([spec.robots[joint.robot_index].wheel_radius_m for joint in spec.joints])
    wheels = np.isin(spec.joint_robot_index, robots)
    rim_m_s = end.joint_velocity[wheels] * radius_m[wheels]
    _close(rim_m_s, speed_m_s, "wheel rim speed", rtol=tolerance.speed_fraction)


def _point_mass_velocity_commands_are_world_frame(session: _Session) -> None:
    plant = session.active()
    robots = _robots_of(plant, _POINT_MASS)
    if robots.size == 0:
        raise CheckSkipped("the group has no point-mass robots")
    tolerance, velocity_m_s = session.tolerances, (0.6, -0.8)

    def drive(_state: PlantState, _k: int) -> JointCommands:
        return _drive_commands(plant, speed_m_s=0.0, point_mass_velocity_m_s=velocity_m_s)

    settled, _ = _run(plant, drive, tolerance.settle_s, session.period_s)
    end, _ = _run(plant, drive, 1.0, session.period_s)
    moved = end.position_xy_m[robots] - settled.position_xy_m[robots]
    wanted = np.tile(velocity_m_s, (robots.size, 1))
    _close(moved, wanted, "point-mass displacement in 1 s", atol=tolerance.speed_fraction)
    velocity = end.velocity_xy_m_s[robots]
    _close(velocity, wanted, "point-mass velocity", atol=tolerance.speed_fraction)


def _write_returns_the_filtered_commands(session: _Session) -> None:
    plant = session.active()
    spec = plant.spec
    mode = np.full(spec.n_joints, CommandMode.VELOCITY, dtype=np.int8)
    value = np.linspace(-0.5, 0.5, spec.n_joints)
    _expect(spec.n_joints >= 6, "the group needs at least six joints for this check")
    value[0] = math.nan
    value[1] = 10 * spec.joint_velocity_limit[1]
    mode[2], value[2] = CommandMode.EFFORT, -10 * spec.joint_effort_limit[2]
    mode[3], value[3] = CommandMode.EFFORT, math.inf
    mode[4], value[4] = 42, 1.0  # not a mode at all
    requested = JointCommands(mode, value)
    kept = requested.copy()
    sent = plant.write(requested)
    _expect(sent.mode.shape == sent.value.shape == (spec.n_joints,), "sent commands' shape")
    _expect(bool(np.all(np.isfinite(sent.value))), "NaN or inf reached the actuators")
    _expect(
        np.array_equal(requested.mode, kept.mode)
        and np.array_equal(requested.value, kept.value, equal_nan=True),
        "write() modified the caller's commands",
    )
    _expect(sent.value[0] == 0.0, "a NaN velocity was not turned into a stop")
    _expect(sent.value[1] == spec.joint_velocity_limit[1], "a velocity was not clamped")
    _expect(sent.value[2] == -spec.joint_effort_limit[2], "an effort was not clamped")
    _expect(sent.value[3] == 0.0, "an infinite effort was not turned into zero")
    _expect(sent.mode[4] == CommandMode.DISABLED and sent.value[4] == 0.0, "a bad mode was sent")
    _expect(np.array_equal(sent.value[5:], value[5:]), "in-range commands were changed")
    for index in range(spec.n_joints):
        accepted = spec.joint_mode_allowed[index, sent.mode[index]]
        _expect(bool(accepted), f"joint {index} was sent mode {sent.mode[index]} it refuses")
    wrong = JointCommands(np.zeros(spec.n_joints + 1, dtype=np.int8), np.zeros(spec.n_joints + 1))
    with _refused(SpecError, "commands of the wrong shape"):
        plant.write(wrong)


# ---- determinism ----------------------------------------------------------------------------


_Run = tuple[PlantState, list[JointCommands]]


def _runs(session: _Session, seeds: tuple[int, ...], *, noisy: bool) -> list[_Run]:
    runs = []
    for seed in seeds:
        plant = session.active(seed=seed, noisy=noisy)
        runs.append(_run(plant, _varying_commands(plant), 200 * session.period_s, session.period_s))
    return runs


def _the_same_seed_gives_identical_runs(session: _Session) -> None:
    for noisy in (False, True) if session.subject.has_noise else (False,):
        (first, first_sent), (second, second_sent) = _runs(session, (7, 7), noisy=noisy)
        label = "noisy" if noisy else "quiet"
        _expect(bool(np.any(first.speed_m_s > 0.1)), "the commands did not move the robots")
        _same_states(first, second, f"two {label} runs with seed 7")
        for a, b in zip(first_sent, second_sent, strict=True):
            _expect(
                np.array_equal(a.mode, b.mode) and np.array_equal(a.value, b.value),
                f"two {label} runs with seed 7 sent different commands",
            )


def _a_different_seed_gives_different_runs_with_noise(session: _Session) -> None:
    if not session.subject.has_noise:
        raise CheckSkipped("this backend has no randomness")
    (first, _), (second, _) = _runs(session, (7, 8), noisy=True)
    _expect(
        not np.array_equal(first.position_world_m, second.position_world_m),
        "seeds 7 and 8 gave the same noisy run",
    )


# ---- health ---------------------------------------------------------------------------------


def _a_broken_robot_is_reported_and_the_others_keep_going(session: _Session) -> None:
    for broken_first in (True, False):
        plant = session.active()
        n = plant.spec.n_robots
        broken = 0 if broken_first else n - 1
        others = np.array([i for i in range(n) if i != broken])
        drive = _forward(plant)
        _run(plant, drive, 0.5, session.period_s)
        session.break_robot(plant, broken)
        broke_at_s = plant.read().time_s
        soon, _ = _run(plant, drive, 0.5, session.period_s)
        end, sent = _run(plant, drive, 1.0, session.period_s)
        _expect(end.health[broken] == Health.FAULT, f"broken robot {broken} is not FAULT")
        _expect(end.health_reason[broken] != "", "a fault without a reason")
        good_s = end.last_good_time_s[broken]
        _expect(
            good_s <= broke_at_s + session.period_s and good_s == soon.last_good_time_s[broken],
            "the broken robot's last good reading kept advancing",
        )
        _expect(bool(np.all(end.health[others] == Health.OK)), "a fault spread to other robots")
        _expect(all(end.health_reason[i] == "" for i in others), "healthy robots with a reason")
        _expect(bool(np.all(end.last_good_time_s[others] == end.time_s)), "others went stale")
        moved_m = np.linalg.norm(end.position_xy_m[others] - soon.position_xy_m[others], axis=1)
        _expect(bool(np.all(moved_m > 0.5)), "the other robots stopped")
        own = plant.spec.joint_robot_index == broken
        for commands in sent:
            _expect(
                bool(np.all(commands.mode[own] == CommandMode.DISABLED))
                and bool(np.all(commands.value[own] == 0.0)),
                "the broken robot's commands were sent",
            )
            _expect(
                bool(np.all(commands.mode[~own] == CommandMode.VELOCITY)),
                "the others' commands were not sent",
            )


# ---- emergency stop -------------------------------------------------------------------------


def _emergency_stop_is_allowed_in_every_state_never_raises_and_latches(session: _Session) -> None:
    for state in ("unconfigured", "inactive", "active", "finalized"):
        plant = _to_state(session, state)
        try:
            plant.emergency_stop("checker: stop button")
            plant.emergency_stop("checker: pressed again")
        except Exception as err:  # the contract: never raises
            raise PlantContractError(f"emergency_stop() raised in {state}: {err!r}") from err
        _expect(
            plant.emergency_stop_reason == "checker: stop button",
            f"{state}: the latch does not hold the first reason",
        )
        after = plant.lifecycle_state
        _expect(after is not LifecycleState.ACTIVE, f"{state}: still ACTIVE after emergency stop")
        if after is LifecycleState.UNCONFIGURED:
            plant.configure()
        if plant.lifecycle_state is LifecycleState.INACTIVE:
            with _refused(LifecycleError, f"activate() while latched ({state})", match="emergency"):
                plant.activate()
            with _refused(LifecycleError, f"write() while latched ({state})"):
                plant.write(_drive_commands(plant))


def _emergency_stop_brings_every_robot_to_rest_until_released(session: _Session) -> None:
    plant = session.active()
    drive = _forward(plant)
    _run(plant, drive, 1.0, session.period_s)
    # a robot breaking just before the stop button is pressed (a few cycles: long enough
    # for a real plant to notice through its bus)
    session.break_robot(plant, plant.spec.n_robots - 1)
    _run(plant, drive, 5 * session.period_s, session.period_s)
    plant.emergency_stop("checker: stop button")
    stopped_at = plant.read()
    plant.advance(stopped_at.time_s + session.tolerances.settle_s)
    rest = plant.read()
    _expect(
        bool(np.all(rest.speed_m_s < _AT_REST_M_S)),
        f"robots still moving {session.tolerances.settle_s} s after the emergency stop",
    )
    plant.advance(rest.time_s + 1.0)
    _expect(bool(np.all(plant.read().speed_m_s < _AT_REST_M_S)), "robots moved while latched")
    plant.release_emergency_stop()
    _expect(plant.emergency_stop_reason is None, "release_emergency_stop() left the latch")
    # The robot that broke stays faulted until it is re-armed on its own.
    if isinstance(plant, FaultInjection):
        plant.clear_fault(plant.spec.n_robots - 1)
    plant.activate()
    end, _ = _run(plant, drive, session.tolerances.settle_s, session.period_s)
    moving = end.speed_m_s > 0.5
    _expect(bool(np.all(moving)), "after release, re-arm and activate the robots do not drive")


# ---- running them ---------------------------------------------------------------------------


def _check(function: Callable[[_Session], None]) -> PlantCheck:
    return PlantCheck(function.__name__.lstrip("_"), function)


PLANT_CHECKS: tuple[PlantCheck, ...] = tuple(
    _check(function)
    for function in (
        _a_backend_is_a_plant,
        _calls_before_configure_are_refused,
        _write_before_activate_is_refused,
        _write_after_deactivate_is_refused,
        _activate_twice_is_refused,
        _configure_twice_or_after_shutdown_is_refused,
        _deactivate_outside_active_does_nothing,
        _shutdown_from_every_state_is_final_and_idempotent,
        _the_context_manager_shuts_down_even_when_the_body_raises,
        _reactivation_starts_from_rest_not_from_stale_targets,
        _the_state_has_the_documented_shapes_dtypes_and_units,
        _a_healthy_group_reports_ok_and_fresh_readings,
        _robots_stay_put_without_commands,
        _read_returns_arrays_the_caller_cannot_use_to_change_the_plant,
        _yaw_stays_in_minus_pi_to_pi_while_spinning,
        _time_lands_exactly_on_until,
        _time_advances_without_drift_over_many_periods,
        _advance_backwards_or_to_a_non_finite_time_is_refused,
        _forward_commands_move_diff_drives_along_their_heading_at_that_speed,
        _point_mass_velocity_commands_are_world_frame,
        _write_returns_the_filtered_commands,
        _the_same_seed_gives_identical_runs,
        _a_different_seed_gives_different_runs_with_noise,
        _a_broken_robot_is_reported_and_the_others_keep_going,
        _emergency_stop_is_allowed_in_every_state_never_raises_and_latches,
        _emergency_stop_brings_every_robot_to_rest_until_released,
    )
)
"""Every check of the contract, in the order :func:`check_plant` runs them."""


def run_check(subject: PlantUnderTest, check: PlantCheck) -> None:
    """Run one check, shutting down every plant it made.

    Raises:
        PlantContractError: the plant breaks this part of the contract.
        CheckSkipped: the check does not apply to the subject.
    """
    session = _Session(subject)
    try:
        check.run(session)
    finally:
        session.close()


def check_plant(subject: PlantUnderTest) -> tuple[str, ...]:
    """Run every check of the contract against a backend.

    Args:
        subject: How to build the backend's plants and what to expect of them.

    Returns:
        The names of the checks skipped as not applicable.

    Raises:
        PlantCheckError: one or more checks failed; its ``failures`` names each with its
            finding (an unexpected exception inside a check counts as its failure).
    """
    failures: dict[str, str] = {}
    skipped: list[str] = []
    for check in PLANT_CHECKS:
        try:
            run_check(subject, check)
        except CheckSkipped:
            skipped.append(check.name)
        except Exception as err:
            failures[check.name] = str(err) if isinstance(err, AssertionError) else repr(err)
    if failures:
        raise PlantCheckError(failures)
    return tuple(skipped)
