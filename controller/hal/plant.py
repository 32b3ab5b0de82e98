"""The Plant protocol and the base class that enforces its lifecycle.

Lifecycle (as in ros2_control)::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
                                   ^  <--deactivate--    |
                                   |                     |
                 shutdown (from any state, idempotent) --> FINALIZED

* ``read`` and ``advance`` need INACTIVE or ACTIVE; ``write`` needs ACTIVE.
* ``deactivate`` is a safe stop and never raises: outside ACTIVE it does nothing.
* ``shutdown`` may be called any number of times; it deactivates first if needed.
* ``activate`` starts from the measured state, so stale targets never cause a jump.
* ``emergency_stop`` is allowed in every state and never raises. It is latched: an ACTIVE
  plant becomes INACTIVE (commands refused), its actuators are left safe (torque off, quick
  stop or zero velocity, as the backend does it), and ``activate`` is refused until
  ``release_emergency_stop`` is called explicitly.
"""

from __future__ import annotations

import abc
import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

import numpy as np
from pydantic import ValidationError

from herdsman.config._messages import located_messages
from herdsman.config.backends import BackendOptions, ScheduledFault
from herdsman.controller.hal.errors import LifecycleError, SpecError
from herdsman.controller.hal.safety import filter_commands_by_health, warm_kernels
from herdsman.controller.hal.types import FloatArray, JointCommands, PlantSpec, PlantState


class LifecycleState(enum.Enum):
    """Where a plant is in its lifecycle."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


_LOG = logging.getLogger(__name__)
_Options = TypeVar("_Options", bound=BackendOptions)

# The states read(), write() and advance() need, looked up once: an enum member is a class
# attribute lookup through the enum machinery, and these run every tick.
_ACTIVE = LifecycleState.ACTIVE
_CONFIGURED = (LifecycleState.INACTIVE, LifecycleState.ACTIVE)


@dataclass(frozen=True, kw_only=True)
class Terrain:
    """The ground of a course with elevation, for the simulated plants to build.

    The ground's height at a point is the elevation of the course's centre line at that
    point's nearest centre-line point (so it is constant across the road and follows the
    road's profile along it), blended smoothly into the surroundings; a simulated plant
    turns it into its ground (the MuJoCo plant: a height field; the reduced-order plant:
    heights and slopes). Side-by-side copies of a scenario each get a copy of the ground.

    Attributes:
        course_points_xyz_m: (M, 3) control points of the course's centre line (x, y,
            elevation z), as :class:`~herdsman.controller.navigation.path.CatmullRomPath`
            takes them.
        closed: Whether the course is a loop.
        half_width_m: Distance from the centre line to either edge of the road (m).
        copies_offset_xy_m: (K, 2) where each copy of the ground lies (m); one copy at
            the origin by default.
    """

    course_points_xyz_m: FloatArray
    closed: bool
    half_width_m: float
    copies_offset_xy_m: FloatArray = field(default_factory=lambda: np.zeros((1, 2)))

    def __post_init__(self) -> None:
        points = np.array(self.course_points_xyz_m, dtype=np.float64)
        offsets = np.array(self.copies_offset_xy_m, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
            raise SpecError(f"terrain points must be a finite (M, 3) array, got {points.shape}")
        if offsets.ndim != 2 or offsets.shape[1] != 2 or not len(offsets):
            raise SpecError(f"terrain copies must be a (K, 2) array, got {offsets.shape}")
        if not np.isfinite(offsets).all():
            raise SpecError("terrain copies must be finite")
        if not (math.isfinite(self.half_width_m) and self.half_width_m > 0.0):
            raise SpecError(f"terrain half width must be positive, got {self.half_width_m}")
        points.setflags(write=False)
        offsets.setflags(write=False)
        object.__setattr__(self, "course_points_xyz_m", points)
        object.__setattr__(self, "copies_offset_xy_m", offsets)

    @property
    def level_height_m(self) -> float | None:
        """The ground's height when every control point has the same elevation, else None.

        Such a ground is a level plane: plants keep their flat ground for it.
        """
        z = self.course_points_xyz_m[:, 2]
        return float(z[0]) if bool(np.all(z == z[0])) else None


@dataclass(frozen=True, kw_only=True)
class PlantSetup:
    """What a backend needs besides the spec to build a plant.

    Attributes:
        initial_position_world_m: (N, 3) where each robot starts.
        initial_yaw_rad: (N,) initial headings.
        seed: Seed of every random draw the backend makes.
        physics_step_s: Fixed integration step of a simulated plant.
        options: The backend's options: its typed model (a
            :class:`~herdsman.config.backends.BackendOptions` subclass), or a mapping of the
            same keys, which the backend validates with :meth:`options_as`.
        scheduled_faults: Robots that fail at given plant times (``[[faults]]``), for
            backends that simulate faults.
        terrain: The ground of a course with elevation, for simulated backends; None: the
            level plane z = 0.
    """

    initial_position_world_m: FloatArray
    initial_yaw_rad: FloatArray
    seed: int = 0
    physics_step_s: float = 0.005
    options: BackendOptions | Mapping[str, Any] = field(default_factory=dict)
    scheduled_faults: tuple[ScheduledFault, ...] = ()
    terrain: Terrain | None = None

    def options_as(self, model: type[_Options]) -> _Options:
        """The options as the backend's model ``model``, validated.

        Raises:
            SpecError: the options are another backend's model, or a mapping with an unknown
                key or a value out of range (the message names each key).
        """
        options = self.options
        if isinstance(options, model):
            return options
        if isinstance(options, BackendOptions):
            raise SpecError(
                f"options are {type(options).__name__}; this backend takes {model.__name__}"
            )
        try:
            return model.model_validate(dict(options))
        except ValidationError as err:
            problems = "; ".join(
                f"option '{'.'.join(map(str, loc))}': {message}" if loc else message
                for loc, message in located_messages(err, model)
            )
            raise SpecError(problems) from err

    def check(self, spec: PlantSpec) -> None:
        """Raise :class:`SpecError` unless the initial state matches the spec."""
        n = spec.n_robots
        if self.initial_position_world_m.shape != (n, 3):
            raise SpecError(
                f"initial positions have shape {self.initial_position_world_m.shape}, "
                f"expected {(n, 3)}"
            )
        if self.initial_yaw_rad.shape != (n,):
            raise SpecError(
                f"initial yaws have shape {self.initial_yaw_rad.shape}, expected {(n,)}"
            )
        if not (
            np.all(np.isfinite(self.initial_position_world_m))
            and np.all(np.isfinite(self.initial_yaw_rad))
        ):
            raise SpecError("initial state is not finite")
        if not self.physics_step_s > 0:
            raise SpecError(f"physics step must be positive, got {self.physics_step_s}")


@runtime_checkable
class Plant(Protocol):
    """The only thing controllers see of a robot group: simulated or real."""

    spec: PlantSpec

    @property
    def lifecycle_state(self) -> LifecycleState:
        """Current lifecycle state."""
        ...

    def configure(self) -> None:
        """Open buses or build the model; afterwards state is readable."""
        ...

    def activate(self) -> None:
        """Torque on, starting from the measured state; afterwards commands are accepted."""
        ...

    def deactivate(self) -> None:
        """Safe stop; afterwards commands are refused. Never raises."""
        ...

    def shutdown(self) -> None:
        """Release everything. Safe to call more than once."""
        ...

    def read(self) -> PlantState:
        """Every robot's state, in one call."""
        ...

    def write(self, commands: JointCommands) -> JointCommands:
        """Send commands; returns what was really sent after the safety filter."""
        ...

    def advance(self, until_s: float) -> None:
        """Simulated: integrate to ``until_s``. Hardware: wait until that wall time."""
        ...

    def emergency_stop(self, reason: str) -> None:
        """Stop every actuator now and latch; allowed in any state, never raises."""
        ...

    @property
    def emergency_stop_reason(self) -> str | None:
        """Why the emergency stop is latched, or ``None`` when it is not."""
        ...

    def release_emergency_stop(self) -> None:
        """Clear a latched emergency stop; ``activate`` is allowed again afterwards."""
        ...

    def __enter__(self) -> Self:
        """Every plant is a context manager; leaving the block shuts it down."""
        ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Shut down."""
        ...


class LifecyclePlant(abc.ABC):
    """Base class for backends: enforces the lifecycle and the safety filter.

    Subclasses implement the ``_on_*`` hooks; the public methods check the state first.

    Attributes:
        options_model: The model of the backend's options (:meth:`PlantSetup.options_as`);
            a backend that takes options overrides it.
    """

    options_model: ClassVar[type[BackendOptions]] = BackendOptions

    def __init__(self, spec: PlantSpec) -> None:
        self.spec = spec
        self._lifecycle = LifecycleState.UNCONFIGURED
        self._last_state: PlantState | None = None
        self._emergency_stop_reason: str | None = None

    @property
    def lifecycle_state(self) -> LifecycleState:
        """Current lifecycle state."""
        return self._lifecycle

    def _require(self, call: str, *allowed: LifecycleState) -> None:
        if self._lifecycle not in allowed:
            needed = " or ".join(state.name for state in allowed)
            hint = {
                LifecycleState.UNCONFIGURED: "call configure() first",
                LifecycleState.INACTIVE: "call activate() first",
                LifecycleState.ACTIVE: "call deactivate() first",
                LifecycleState.FINALIZED: "the plant is shut down; build a new one",
            }[self._lifecycle]
            raise LifecycleError(
                f"{call} refused: plant is {self._lifecycle.name}, needs {needed}; {hint}"
            )

    def configure(self) -> None:
        """Open buses or build the model (UNCONFIGURED → INACTIVE)."""
        self._require("configure()", LifecycleState.UNCONFIGURED)
        self._on_configure()
        self._lifecycle = LifecycleState.INACTIVE

    def activate(self) -> None:
        """Accept commands from the measured state on (INACTIVE → ACTIVE)."""
        self._require("activate()", LifecycleState.INACTIVE)
        if self._emergency_stop_reason is not None:
            raise LifecycleError(
                f"activate() refused: emergency stop latched ({self._emergency_stop_reason}); "
                "call release_emergency_stop() first"
            )
        # The safety filter's compiled passes are loaded now, not in a tick that needs one.
        warm_kernels()
        self._on_activate()
        self._last_state = self._on_read()
        self._lifecycle = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """Safe stop (ACTIVE → INACTIVE); does nothing in any other state."""
        if self._lifecycle is LifecycleState.ACTIVE:
            # Refuse commands first, so a failing stop hook cannot leave commands flowing.
            self._lifecycle = LifecycleState.INACTIVE
            self._on_deactivate()

    def shutdown(self) -> None:
        """Release everything (any state → FINALIZED); idempotent."""
        if self._lifecycle is LifecycleState.FINALIZED:
            return
        try:
            self.deactivate()
        finally:
            was_configured = self._lifecycle is not LifecycleState.UNCONFIGURED
            self._lifecycle = LifecycleState.FINALIZED
            if was_configured:
                self._on_shutdown()

    @property
    def emergency_stop_reason(self) -> str | None:
        """Why the emergency stop is latched, or ``None`` when it is not."""
        return self._emergency_stop_reason

    def emergency_stop(self, reason: str) -> None:
        """Stop every actuator now and latch (any state); never raises.

        The first reason is kept while latched. An ACTIVE plant becomes INACTIVE first, so
        no command is accepted from here on, then the backend's stop runs (only where there
        is something to stop: configured, not yet shut down). A stop that fails is logged;
        the latch holds all the same.
        """
        if self._emergency_stop_reason is None:
            self._emergency_stop_reason = str(reason) or "emergency stop"
        was = self._lifecycle
        if was is LifecycleState.ACTIVE:
            self._lifecycle = LifecycleState.INACTIVE
        if was in _CONFIGURED:
            try:
                self._on_emergency_stop(self._emergency_stop_reason)
            except Exception:  # a stop must never raise; the latch is what counts
                _LOG.exception("emergency stop of %s failed", type(self).__name__)

    def release_emergency_stop(self) -> None:
        """Clear the latch; the plant stays INACTIVE until ``activate`` (from measured state)."""
        self._emergency_stop_reason = None
        self._on_release_emergency_stop()

    def read(self) -> PlantState:
        """Every robot's state (INACTIVE or ACTIVE)."""
        if self._lifecycle not in _CONFIGURED:  # _require's test, without its call per tick
            self._require("read()", *_CONFIGURED)
        state = self._on_read()
        self._last_state = state
        return state

    def write(self, commands: JointCommands) -> JointCommands:
        """Filter and send commands (ACTIVE); returns what was sent."""
        if self._lifecycle is not _ACTIVE:
            self._require("write()", _ACTIVE)
        commands.check(self.spec)
        last = self._last_state
        assert last is not None  # activate() always reads
        # The filter tests each robot's health code itself (robots not FAULT are enabled),
        # rather than this method building the (N,) mask every tick.
        sent = filter_commands_by_health(
            self.spec, commands, measured_position=last.joint_position, health=last.health
        )
        self._on_write(sent)
        return sent

    def advance(self, until_s: float) -> None:
        """Move plant time forward to ``until_s`` (INACTIVE or ACTIVE)."""
        if self._lifecycle not in _CONFIGURED:
            self._require("advance()", *_CONFIGURED)
        # math.isfinite for the usual float (cheaper than a numpy call every tick);
        # np.isfinite for anything else, so other argument types are accepted as before.
        finite = math.isfinite(until_s) if type(until_s) is float else np.isfinite(until_s)
        if not finite:
            raise SpecError(f"advance() needs a finite time, got {until_s}")
        self._on_advance(until_s)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.shutdown()

    @abc.abstractmethod
    def _on_configure(self) -> None:
        """Open resources; state must be readable afterwards."""

    @abc.abstractmethod
    def _on_activate(self) -> None:
        """Enable actuators, holding the measured state."""

    @abc.abstractmethod
    def _on_deactivate(self) -> None:
        """Stop actuators safely. Must not raise."""

    @abc.abstractmethod
    def _on_shutdown(self) -> None:
        """Release resources."""

    @abc.abstractmethod
    def _on_read(self) -> PlantState:
        """Return the current state."""

    @abc.abstractmethod
    def _on_write(self, commands: JointCommands) -> None:
        """Send already-filtered commands."""

    @abc.abstractmethod
    def _on_advance(self, until_s: float) -> None:
        """Move time to ``until_s``."""

    def _on_emergency_stop(self, reason: str) -> None:
        """Leave every actuator safe now, from INACTIVE or ACTIVE (the safe stop by default).

        Backends with a faster or stronger stop (torque off on every servo, CiA 402 quick
        stop) override it. It may raise; :meth:`emergency_stop` logs and carries on.
        """
        del reason
        self._on_deactivate()

    def _on_release_emergency_stop(self) -> None:  # noqa: B027 - optional hook, no-op default
        """Backend part of :meth:`release_emergency_stop` (nothing by default). Must not raise."""
