"""The hardware plant: robots' joints mapped onto devices on buses, behind the Plant seam.

Every robot of the spec is driven by real (or emulated) devices named in the team file
(:class:`herdsman.config.hardware.HardwareLayout`): one device per joint, on a bus, with the joint's
direction, zero offset and gear ratio. Buses are opened by protocol (``"dynamixel"``, …)
from :data:`herdsman.drivers.protocols.BUS_DRIVERS`, imported lazily like the plant backends.

Lifecycle (enforced by :class:`~herdsman.controller.hal.plant.LifecyclePlant`):

* ``configure`` opens every bus and checks every device (model, firmware): all problems are
  reported at once, and nothing stays open if one bus fails;
* ``activate`` sets modes, arms the device watchdogs, enables torque and starts from the
  measured state (odometry references the encoders as they are);
* ``deactivate`` leaves every device stopped (torque off or zero goal, per ``[hardware]
  stop``); ``shutdown`` closes the buses, and is idempotent.

Health, per robot: a device that does not answer makes its robot STALE (values are the last
good ones, never made up); after ``missed_reads_to_fault`` consecutive misses, or at once on
a device's hardware fault, the robot is FAULT with a reason naming the joint, the bus and
the id, its devices are stopped, and the rest of the group goes on. :meth:`clear_fault`
re-arms it (reboots faulted devices) and restarts it from its measured state. The records
are a :class:`~herdsman.controller.hal.health.RobotHealth`.

Slow buses: the plant times each bus's ``write`` and ``read`` on the wall clock
(:class:`~herdsman.drivers.bus.CycleBudget`). When a cycle's transactions on a bus take
longer than the control period (the step ``advance`` moves by) plus the bus table's
``cycle_overrun_margin_s``, every robot on that bus is STALE for that cycle with the measured
time as the reason (``bus 'line': cycle took 342 ms, period 50 ms``), though every device
answered: its goals and readings are older than the loop believes.

Stops: a stop (``deactivate``, a faulted robot's isolation, the emergency stop) attempts
every step for every device; steps a bus reports as failed
(:data:`~herdsman.drivers.bus.StopFailures`) fault their robots with what failed (a robot
already faulted keeps its first reason; the failure is logged and kept in
:attr:`HardwarePlant.stop_failures`).

Lost transports: a bus whose port, socket or CAN channel is gone (its ``read`` or ``write``
raises :class:`~herdsman.drivers.errors.BusLostError`) faults every robot on it with the
reason ``bus 'chain': connection lost (<cause>)``; its devices are sent the stop once (a
failure is logged) and the bus is closed, while the other buses keep cycling: the loop never
sees the exception. The plant then opens the bus again by itself with exponential back-off
(:data:`RECONNECT_FIRST_S` doubling to :data:`RECONNECT_MAX_S`, on the plant's time
source); once it is back its devices are stopped again and its robots stay FAULT until
:meth:`HardwarePlant.clear_fault` re-arms them as ``activate`` would (torque, mode and
watchdog for Dynamixel, NMT and SDO set-up for CANopen…). :meth:`HardwarePlant.bus_status`
tells, per bus, whether it is connected, why not, and how many attempts were made.

Emergency stop (any state, latched by the base class): every bus is stopped as ``[hardware]
stop`` says (one failing bus does not keep the others from stopping) and every robot is
FAULT with the stop's reason. ``release_emergency_stop`` clears those faults, so the next
``activate`` drives every robot again from its measured state; a robot faulted for another
reason before the stop still needs :meth:`HardwarePlant.clear_fault`.

Poses: a differential-drive robot's pose comes from wheel odometry
(:class:`~herdsman.drivers.odometry.DiffDriveOdometry`), or, with ``pose_source = "external"``,
from :meth:`HardwarePlant.feed_pose` (motion capture or a localiser). A point-mass robot's
two linear axes are its world x and y.

Time: ``advance(until_s)`` waits for wall time (:class:`~herdsman.drivers.bus.WallTimeSource`);
under emulation the emulator passes its own time source (``HardwareOptions.time_source``)
so the real driver stack can run faster than real time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Final

import numpy as np

from herdsman.config.backends import BackendOptions
from herdsman.config.hardware import HardwareLayout
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.health import HealthEvent, RobotHealth
from herdsman.controller.hal.plant import LifecyclePlant, LifecycleState, PlantSetup
from herdsman.controller.hal.types import (
    CommandMode,
    IntArray,
    JointCommands,
    PlantSpec,
    PlantState,
)
from herdsman.controller.robot_models import (
    DIFF_DRIVE,
    DRIVE_X,
    DRIVE_Y,
    POINT_MASS,
    WHEEL_LEFT,
    WHEEL_RIGHT,
)
from herdsman.drivers.bus import (
    MODE_GOAL_KIND,
    CycleBudget,
    DeviceBus,
    GoalKind,
    SlotSpec,
    StopFailures,
    TimeSource,
    WallTimeSource,
)
from herdsman.drivers.errors import BusLostError, DriverError
from herdsman.drivers.odometry import DiffDriveOdometry
from herdsman.drivers.options import HardwareOptions
from herdsman.drivers.protocols import BUS_DRIVERS, load

__all__ = ["RECONNECT_FIRST_S", "RECONNECT_MAX_S", "BusStatus", "HardwarePlant", "SlotSpec"]

_LOG = logging.getLogger(__name__)

_COMMAND_GOAL: Final = np.array(
    [GoalKind.STOP, GoalKind.POSITION, GoalKind.VELOCITY, GoalKind.EFFORT], dtype=np.int8
)
assert len(_COMMAND_GOAL) == len(CommandMode)


RECONNECT_FIRST_S: Final = 0.1
"""Wait before the first attempt to open a lost bus again, s (doubled after each failure)."""
RECONNECT_MAX_S: Final = 5.0
"""Longest wait between two attempts to open a lost bus again, s."""


@dataclass(frozen=True, kw_only=True)
class BusStatus:
    """Whether one bus's transport is up, as :meth:`HardwarePlant.bus_status` reports it.

    Attributes:
        connected: The bus is open and cycling.
        cause: Why it was lost last (``""`` if never).
        lost_at_s: Plant time of the last loss, s (``nan`` if never).
        reconnect_attempts: Attempts to open it again since the last loss.
        losses: How many times it was lost since configure.
        next_attempt_s: Plant time of the next attempt, s (``nan`` while connected).
        cycle_s: Wall time of the bus's last control cycle (its write and the read after
            it, the devices' reply times included), s (0 before the first).
    """

    connected: bool
    cause: str
    lost_at_s: float
    reconnect_attempts: int
    losses: int
    next_attempt_s: float
    cycle_s: float = 0.0


@dataclass(kw_only=True)
class _Link:
    """The transport bookkeeping of one open bus."""

    connected: bool = True
    cause: str = ""
    lost_at_s: float = float("nan")
    attempts: int = 0
    losses: int = 0
    wait_s: float = RECONNECT_FIRST_S
    next_attempt_s: float = float("nan")


def _load_bus_class(protocol: str) -> type[DeviceBus]:
    cls: type[DeviceBus] = load(BUS_DRIVERS, protocol)
    return cls


class HardwarePlant(LifecyclePlant):
    """Robots on real devices; see the module docstring for lifecycle, health and time.

    Args:
        spec: The robots (every one must be described in the layout).
        setup: Start poses (the odometry's initial poses) and options, a
            :class:`~herdsman.drivers.options.HardwareOptions` (or a mapping of its keys:
            ``layout`` required, ``ports`` and ``time_source`` optional).

    Raises:
        SpecError: no layout, a robot or joint without a device, an unknown bus protocol,
            a model the plant cannot drive on hardware, or unknown options.
    """

    options_model: ClassVar[type[BackendOptions]] = HardwareOptions
    """The model of this backend's options."""

    def __init__(self, spec: PlantSpec, setup: PlantSetup) -> None:
        super().__init__(spec)
        options = setup.options_as(HardwareOptions)
        layout = options.layout
        self._layout = layout
        self._ports: Mapping[str, Any] = options.ports
        self._time: TimeSource = options.time_source or WallTimeSource()
        self._build_joint_map(spec, layout)
        self._build_pose_sources(spec, layout, setup)
        n, j = spec.n_robots, spec.n_joints
        self._position = np.zeros(j)
        self._velocity = np.zeros(j)
        self._effort = np.zeros(j)
        self._misses = np.zeros(j, dtype=np.int64)
        self._health = RobotHealth(n)
        # Robots the emergency stop faulted: releasing it clears exactly these.
        self._estop_faulted: set[int] = set()
        self._external_time_s = np.full(n, -np.inf)
        self._stale_after_s = max(2.0 * layout.settings.watchdog_s, 0.2)
        self._open: list[DeviceBus] = []
        self._links: list[_Link] = []
        self._advanced_to_s = -np.inf
        self._period_s = float("nan")
        self._budgets: list[CycleBudget] = []
        # Per open bus: why its last cycle overran the period ("" if it did not).
        self._overrun: list[str] = []
        # Robot name -> what its last stop could not do (kept for operators and tests).
        self._stop_failures: dict[str, str] = {}
        self._now_s = 0.0

    # -- construction -------------------------------------------------------------------

    def _build_joint_map(self, spec: PlantSpec, layout: HardwareLayout) -> None:
        j = spec.n_joints
        self._direction = np.ones(j)
        self._gear = np.ones(j)
        self._zero_rad = np.zeros(j)
        self._accepted_goal = np.zeros(j, dtype=np.int8)
        self._joint_bus = np.zeros(j, dtype=np.intp)
        self._joint_slot = np.zeros(j, dtype=np.intp)
        self._joint_label: list[str] = []
        bus_names = [bus.name for bus in layout.buses]
        slots: dict[str, list[SlotSpec]] = {name: [] for name in bus_names}
        joints_on: dict[str, list[int]] = {name: [] for name in bus_names}
        for index, joint in enumerate(spec.joints):
            robot = spec.robots[joint.robot_index]
            devices = layout.devices.get(robot.name)
            if devices is None:
                raise SpecError(f"robot {robot.name!r} has no devices in the hardware layout")
            device = devices.get(joint.name)
            if device is None:
                raise SpecError(
                    f"robot {robot.name!r}: joint {joint.name!r} has no device; add a "
                    f"[robots.devices.{joint.name}] table with bus and id"
                )
            if device.bus not in slots:
                raise SpecError(
                    f"robot {robot.name!r}: joint {joint.name!r}: no bus {device.bus!r}"
                )
            label = f"robot '{robot.name}' joint '{joint.name}' ({device.bus} id {device.id})"
            self._joint_label.append(label)
            self._direction[index] = device.direction
            self._gear[index] = device.gear_ratio
            self._zero_rad[index] = device.zero_offset_rad
            self._accepted_goal[index] = MODE_GOAL_KIND[device.mode]
            self._joint_bus[index] = bus_names.index(device.bus)
            self._joint_slot[index] = len(slots[device.bus])
            slots[device.bus].append(
                SlotSpec(
                    device_id=device.id,
                    mode=device.mode,
                    model=device.model,
                    min_firmware=device.min_firmware,
                    label=label,
                    channel=device.channel,
                )
            )
            joints_on[device.bus].append(index)
        # Only buses that carry a device of this plant are opened.
        self._bus_configs = [bus for bus in layout.buses if slots[bus.name]]
        self._bus_slots = [slots[bus.name] for bus in self._bus_configs]
        used = [bus_names.index(bus.name) for bus in self._bus_configs]
        remap = {old: new for new, old in enumerate(used)}
        self._joint_bus = np.array([remap[int(b)] for b in self._joint_bus], dtype=np.intp)
        self._bus_joints: list[IntArray] = [
            np.array(joints_on[bus.name], dtype=np.intp) for bus in self._bus_configs
        ]

    def _build_pose_sources(
        self, spec: PlantSpec, layout: HardwareLayout, setup: PlantSetup
    ) -> None:
        diff = spec.robots_with_model(DIFF_DRIVE)
        points = spec.robots_with_model(POINT_MASS)
        known = {int(i) for i in diff} | {int(i) for i in points}
        for index, robot in enumerate(spec.robots):
            if index not in known:
                raise SpecError(
                    f"robot {robot.name!r}: model {robot.model!r} cannot run on hardware yet "
                    f"(supported: {DIFF_DRIVE}, {POINT_MASS})"
                )
        external = np.array(
            [layout.pose_sources.get(robot.name, "odometry") == "external" for robot in spec.robots]
        )
        self._external = external
        self._diff = diff
        self._left = spec.joint_indices(WHEEL_LEFT)[diff]
        self._right = spec.joint_indices(WHEEL_RIGHT)[diff]
        self._points = points
        self._drive_x = spec.joint_indices(DRIVE_X)[points]
        self._drive_y = spec.joint_indices(DRIVE_Y)[points]
        # World position of a point mass = its axes' positions + this offset, fixed when the
        # axes are first read so that the robot starts where the setup puts it.
        self._point_offset_m = np.full((points.size, 2), np.nan)
        self._wheel_radius_m = np.array([spec.robots[i].wheel_radius_m for i in diff])
        self._track_width_m = np.array([spec.robots[i].track_width_m for i in diff])
        start = setup.initial_position_world_m
        self._odometry = DiffDriveOdometry(
            wheel_radius_m=self._wheel_radius_m,
            track_width_m=self._track_width_m,
            x_m=start[diff, 0],
            y_m=start[diff, 1],
            yaw_rad=setup.initial_yaw_rad[diff],
        )
        n = spec.n_robots
        self._pose_xyz = np.asarray(start, dtype=np.float64).copy()
        self._yaw = np.asarray(setup.initial_yaw_rad, dtype=np.float64).copy()
        self._velocity_world = np.zeros((n, 3))
        self._yaw_rate = np.zeros(n)

    # -- lifecycle hooks ----------------------------------------------------------------

    def _on_configure(self) -> None:
        problems: list[str] = []
        for config, slot_specs in zip(self._bus_configs, self._bus_slots, strict=True):
            cls = _load_bus_class(config.protocol)
            bus = cls(  # type: ignore[call-arg]
                config,
                slot_specs,
                settings=self._layout.settings,
                port=self._ports.get(config.name),
            )
            try:
                bus.open()
            except DriverError as err:
                problems.append(str(err))
                bus.close()
                continue
            self._open.append(bus)
            self._links.append(_Link())
            self._budgets.append(CycleBudget(config.name, margin_s=config.cycle_overrun_margin_s))
            self._overrun.append("")
        if problems:
            self._close_all()
            raise DriverError("; ".join(problems))
        self._read_buses()
        # Joint values are now measured; the poses start where the setup put them.
        self._odometry.reference(
            self._position[self._left], self._position[self._right], np.ones(self._diff.size, bool)
        )
        self._update_poses(np.ones(self.spec.n_robots, dtype=bool))

    def _on_activate(self) -> None:
        now_s = self._time.now_s()
        for bus_index, (bus, link) in enumerate(zip(self._open, self._links, strict=True)):
            if not link.connected:
                continue
            try:
                bus.activate(now_s)
            except (BusLostError, OSError) as err:
                if isinstance(err, DriverError) and not isinstance(err, BusLostError):
                    raise
                # Lost while its devices were being enabled: a fault of its robots, as in
                # a cycle; the other buses are activated all the same.
                self._lose_bus(bus_index, err, now_s)

    def _on_deactivate(self) -> None:
        self._stop_buses("stop")

    def _on_shutdown(self) -> None:
        self._close_all()

    def _close_all(self) -> None:
        self._stop_buses("stop")
        for bus in self._open:
            bus.close()
        self._open = []
        self._links = []
        self._budgets = []
        self._overrun = []

    def _stop_buses(self, what: str) -> None:
        """Stop every open bus, all at once: one that raises is logged, the rest stop.

        Each bus stops on a thread of its own, so a bus whose port is held by a transaction
        that hangs (its lock taken until the transport times out) does not hold back the
        stop of the others. Steps of a stop that did not go out fault the robots of those
        devices (see :meth:`_record_stop_failures`), once every bus has been tried.
        """
        targets = [
            (bus_index, bus)
            for bus_index, (bus, link) in enumerate(zip(self._open, self._links, strict=True))
            if link.connected
        ]
        results: dict[int, StopFailures | None] = {}

        def stop(bus_index: int, bus: DeviceBus) -> None:
            try:
                results[bus_index] = bus.stop()
            except Exception:  # a stop must never raise; the other buses still have to stop
                _LOG.exception("%s of bus '%s' failed", what, bus.name)

        if len(targets) == 1:
            stop(*targets[0])
        else:
            threads = [
                threading.Thread(
                    target=stop, args=target, name=f"stop bus {target[1].name}", daemon=True
                )
                for target in targets
            ]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
        for bus_index in sorted(results):
            self._record_stop_failures(bus_index, results[bus_index], what)

    def _record_stop_failures(
        self, bus_index: int, failures: StopFailures | None, what: str
    ) -> None:
        """Fault the robots whose devices a stop could not reach, with what failed.

        A robot already faulted (by the emergency stop itself, or its own fault) keeps its
        first reason; the failure is logged as an error and kept in :attr:`stop_failures`.
        """
        if not failures:
            return
        now_s = self._time.now_s()
        joints = self._bus_joints[bus_index]
        for slot, text in sorted(failures.items()):
            joint = int(joints[slot])
            robot = int(self.spec.joints[joint].robot_index)
            reason = f"{self._joint_label[joint]}: {what} failed: {text}"
            name = self.spec.robots[robot].name
            self._stop_failures[name] = reason
            _LOG.error("%s", reason)
            self._health.fault(robot, reason, now_s)

    @property
    def stop_failures(self) -> dict[str, str]:
        """Robot name → what its last failed stop could not do (never cleared by a stop)."""
        return dict(self._stop_failures)

    # -- cycle --------------------------------------------------------------------------

    def _read_buses(self) -> np.ndarray:
        """Read every bus into the joint arrays; returns which joints are fresh."""
        now_s = self._time.now_s()
        fresh = np.zeros(self.spec.n_joints, dtype=bool)
        newly_faulted: set[int] = set()
        for bus_index, bus in enumerate(self._open):
            joints = self._bus_joints[bus_index]
            link = self._links[bus_index]
            if not link.connected:
                if now_s >= link.next_attempt_s:
                    self._reconnect(bus_index, now_s)
                self._misses[joints] += 1
                continue
            started = time.perf_counter()
            try:
                sample = bus.read(now_s)
            except (BusLostError, OSError) as err:
                if isinstance(err, DriverError) and not isinstance(err, BusLostError):
                    raise
                self._misses[joints] += 1
                newly_faulted |= self._lose_bus(bus_index, err, now_s)
                continue
            self._overrun[bus_index] = self._budgets[bus_index].close_cycle(
                time.perf_counter() - started, self._period_s
            )
            ok = sample.ok
            good = joints[ok]
            fresh[good] = True
            d = self._direction[good]
            g = self._gear[good]
            self._position[good] = d * (sample.position_rad[ok] - self._zero_rad[good]) / g
            self._velocity[good] = d * sample.velocity_rad_s[ok] / g
            self._effort[good] = d * sample.effort_n_m[ok] * g
            self._misses[good] = 0
            self._misses[joints[~ok]] += 1
            for slot, fault in enumerate(sample.fault):
                if fault:
                    joint = int(joints[slot])
                    robot = int(self.spec.joints[joint].robot_index)
                    if self._health.fault(robot, f"{self._joint_label[joint]}: {fault}", now_s):
                        newly_faulted.add(robot)
            for slot, warning in bus.drain_warnings():
                joint = int(joints[slot])
                robot = int(self.spec.joints[joint].robot_index)
                text = f"{self._joint_label[joint]}: {warning}"
                _LOG.warning("robot '%s': %s", self.spec.robots[robot].name, text)
                self._health.warn(robot, text, now_s)
        threshold = self._layout.settings.missed_reads_to_fault
        for missed in np.flatnonzero(self._misses >= threshold):
            joint = int(missed)
            robot = int(self.spec.joints[joint].robot_index)
            if not self._health.is_faulted(robot) and self._health.fault(
                robot,
                f"{self._joint_label[joint]}: no reply for {int(self._misses[joint])} cycles",
                now_s,
            ):
                newly_faulted.add(robot)
        for robot in newly_faulted:
            self._stop_robot(robot)
        self._now_s = now_s
        return fresh

    def _stop_robot(self, robot: int) -> None:
        joints = np.flatnonzero(self.spec.joint_robot_index == robot)
        for bus_index, bus in enumerate(self._open):
            on_bus = joints[self._joint_bus[joints] == bus_index]
            if on_bus.size and self._links[bus_index].connected:
                failures = bus.stop_slots(self._joint_slot[on_bus])
                self._record_stop_failures(bus_index, failures, "stop")

    # -- lost transports ----------------------------------------------------------------

    def _robots_on_bus(self, bus_index: int) -> list[int]:
        joints = self._bus_joints[bus_index]
        return sorted({int(r) for r in self.spec.joint_robot_index[joints]})

    def _lose_bus(self, bus_index: int, err: BaseException, now_s: float) -> set[int]:
        """Fault the robots of a bus whose transport is gone; stop its devices once; close it.

        Returns the robots faulted now (their devices are already stopped here).
        """
        bus = self._open[bus_index]
        link = self._links[bus_index]
        cause = err.cause if isinstance(err, BusLostError) else (str(err) or type(err).__name__)
        reason = f"bus '{bus.name}': connection lost ({cause})"
        _LOG.warning("%s; its robots are faulted, reconnecting", reason)
        link.connected = False
        self._overrun[bus_index] = ""
        link.cause = cause
        link.lost_at_s = now_s
        link.attempts = 0
        link.losses += 1
        link.wait_s = RECONNECT_FIRST_S
        link.next_attempt_s = now_s + RECONNECT_FIRST_S
        faulted = {
            robot
            for robot in self._robots_on_bus(bus_index)
            if self._health.fault(robot, reason, now_s)
        }
        # The devices may still hear a stop (a write can outlive a dead read side); one try,
        # then their own watchdogs have to do it.
        try:
            bus.stop()
        except Exception:  # the transport is gone: a failed stop is expected, not an error
            _LOG.info("stop of lost bus '%s' did not go out", bus.name, exc_info=True)
        bus.close()
        return faulted

    def _reconnect(self, bus_index: int, now_s: float) -> None:
        """One attempt to open a lost bus again; on failure the next waits twice as long."""
        bus = self._open[bus_index]
        link = self._links[bus_index]
        link.attempts += 1
        try:
            bus.open()
        except Exception as err:  # any failure to open is one more failed attempt
            bus.close()
            link.wait_s = min(2.0 * link.wait_s, RECONNECT_MAX_S)
            link.next_attempt_s = now_s + link.wait_s
            _LOG.debug("bus '%s': reconnect attempt %d failed: %s", bus.name, link.attempts, err)
            return
        link.connected = True
        link.next_attempt_s = float("nan")
        _LOG.warning(
            "bus '%s' is back after %d attempt(s); its robots stay faulted until re-armed",
            bus.name,
            link.attempts,
        )
        # Devices that kept their last goal (no watchdog, or one that did not trip) stop.
        bus.stop()

    def drain_warnings(self) -> list[HealthEvent]:
        """Warnings the devices reported since the last call (see :class:`HealthWarnings`)."""
        return self._health.drain_warnings()

    def bus_status(self) -> dict[str, BusStatus]:
        """Per open bus (by name), whether its transport is up, why not, and the attempts.

        Empty before configure and after shutdown.
        """
        return {
            bus.name: BusStatus(
                connected=link.connected,
                cause=link.cause,
                lost_at_s=link.lost_at_s,
                reconnect_attempts=link.attempts,
                losses=link.losses,
                next_attempt_s=link.next_attempt_s,
                cycle_s=budget.last_cycle_s,
            )
            for bus, link, budget in zip(self._open, self._links, self._budgets, strict=True)
        }

    def _update_poses(self, fresh_robot: np.ndarray) -> None:
        diff, points = self._diff, self._points
        if diff.size:
            odometry = self._odometry
            internal = ~self._external[diff]
            odometry.update(
                self._position[self._left],
                self._position[self._right],
                fresh_robot[diff] & internal,
            )
            odo = diff[internal]
            self._pose_xyz[odo, 0] = odometry.x_m[internal]
            self._pose_xyz[odo, 1] = odometry.y_m[internal]
            self._yaw[odo] = odometry.yaw_rad[internal]
            left_m_s = self._velocity[self._left] * self._wheel_radius_m
            right_m_s = self._velocity[self._right] * self._wheel_radius_m
            speed = 0.5 * (left_m_s + right_m_s)
            yaw = self._yaw[diff]
            self._velocity_world[diff, 0] = speed * np.cos(yaw)
            self._velocity_world[diff, 1] = speed * np.sin(yaw)
            self._yaw_rate[diff] = (right_m_s - left_m_s) / self._track_width_m
        if points.size:
            axes = np.stack([self._position[self._drive_x], self._position[self._drive_y]], axis=1)
            unset = np.isnan(self._point_offset_m[:, 0]) & fresh_robot[points]
            self._point_offset_m[unset] = self._pose_xyz[points[unset], :2] - axes[unset]
            known = ~np.isnan(self._point_offset_m[:, 0])
            self._pose_xyz[points[known], :2] = axes[known] + self._point_offset_m[known]
            self._velocity_world[points, 0] = self._velocity[self._drive_x]
            self._velocity_world[points, 1] = self._velocity[self._drive_y]

    def _on_read(self) -> PlantState:
        fresh = self._read_buses()
        now_s = self._now_s
        robot_index = self.spec.joint_robot_index
        n = self.spec.n_robots
        # A robot is fresh when every one of its joints answered this cycle.
        stale_joints = np.bincount(robot_index[~fresh], minlength=n)
        fresh_robot = stale_joints == 0
        self._update_poses(fresh_robot)
        external_old = self._external & (now_s - self._external_time_s > self._stale_after_s)
        overrun = self._overrun_reasons()
        late = np.zeros(n, dtype=bool)
        late[list(overrun)] = True
        health = self._health
        healthy = ~health.faulted
        stale = healthy & (~fresh_robot | external_old | late)
        health.mark_ok(healthy & ~stale, now_s)
        for robot in np.flatnonzero(stale).tolist():
            reason = self._stale_reason(robot, fresh, bool(external_old[robot]))
            if robot in overrun:
                reason = "; ".join(part for part in (reason, overrun[robot]) if part)
            health.mark_stale(robot, reason, now_s)
        snapshot = health.snapshot()
        attitude = np.zeros((n, 3))
        attitude[:, 2] = self._yaw
        angular = np.zeros((n, 3))
        angular[:, 2] = self._yaw_rate
        return PlantState(
            time_s=now_s,
            position_world_m=self._pose_xyz.copy(),
            attitude_rpy_rad=attitude,
            velocity_world_m_s=self._velocity_world.copy(),
            angular_velocity_world_rad_s=angular,
            joint_position=self._position.copy(),
            joint_velocity=self._velocity.copy(),
            joint_effort=self._effort.copy(),
            health=snapshot.health,
            health_reason=snapshot.health_reason,
            last_good_time_s=snapshot.last_good_time_s,
        )

    def _overrun_reasons(self) -> dict[int, str]:
        """Robot → why the cycle of a bus it is on overran the period (robots affected only)."""
        reasons: dict[int, str] = {}
        for bus_index, reason in enumerate(self._overrun):
            if not reason:
                continue
            for robot in self._robots_on_bus(bus_index):
                reasons[robot] = "; ".join(p for p in (reasons.get(robot, ""), reason) if p)
        return reasons

    def _stale_reason(self, robot: int, fresh: np.ndarray, external_old: bool) -> str:
        missing = [
            self._joint_label[j]
            for j in np.flatnonzero(self.spec.joint_robot_index == robot)
            if not fresh[j]
        ]
        parts = [f"{label}: no reply" for label in missing]
        if external_old:
            parts.append(f"external pose older than {self._stale_after_s:.2f} s")
        return "; ".join(parts)

    def _on_write(self, commands: JointCommands) -> None:
        now_s = self._time.now_s()
        requested = _COMMAND_GOAL[commands.mode.astype(np.intp)]
        # A goal the device's loop does not take is a stop: switching loops needs torque off.
        kind = np.where(requested == self._accepted_goal, requested, GoalKind.STOP).astype(np.int8)
        d, g = self._direction, self._gear
        value = commands.value
        goal = np.where(
            kind == GoalKind.POSITION,
            d * value * g + self._zero_rad,
            np.where(kind == GoalKind.EFFORT, d * value / g, d * value * g),
        )
        goal = np.where(kind == GoalKind.STOP, 0.0, goal)
        lost: set[int] = set()
        for bus_index, bus in enumerate(self._open):
            if not self._links[bus_index].connected:
                continue
            joints = self._bus_joints[bus_index]
            started = time.perf_counter()
            try:
                bus.write(kind[joints], goal[joints], now_s)
                self._budgets[bus_index].add_write(time.perf_counter() - started)
            except (BusLostError, OSError) as err:
                if isinstance(err, DriverError) and not isinstance(err, BusLostError):
                    raise
                lost |= self._lose_bus(bus_index, err, now_s)
        for robot in lost:
            self._stop_robot(robot)

    def _on_advance(self, until_s: float) -> None:
        if until_s < self._advanced_to_s:
            raise SpecError(
                f"advance({until_s}) goes back in time; the plant was advanced to "
                f"{self._advanced_to_s}"
            )
        if np.isfinite(self._advanced_to_s) and until_s > self._advanced_to_s:
            # The control period is the step the loop advances by.
            self._period_s = until_s - self._advanced_to_s
        self._advanced_to_s = until_s
        self._time.advance(until_s)

    # -- faults and external poses ------------------------------------------------------

    def _robot(self, robot_index: int) -> int:
        if not 0 <= robot_index < self.spec.n_robots:
            raise SpecError(f"no robot {robot_index}; the plant has {self.spec.n_robots}")
        return robot_index

    def inject_fault(self, robot_index: int, reason: str) -> None:
        """Fault one robot now (operator isolation or a test): its devices are stopped.

        Raises:
            LifecycleError: the plant is not configured.
            SpecError: no such robot, or an empty reason.
        """
        self._require("inject_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = self._robot(robot_index)
        if not reason:
            raise SpecError("a fault needs a non-empty reason")
        if self._health.fault(index, reason, self._time.now_s()):
            self._stop_robot(index)

    def clear_fault(self, robot_index: int) -> None:
        """Re-arm a faulted robot: reboot or clear its devices and enable them again.

        It restarts from the measured state: goals start at zero, and the odometry takes
        the encoders as they are as its new reference.

        Raises:
            LifecycleError: the plant is not configured.
            SpecError: no such robot.
            drivers.errors.DriverError: a device still faults or does not answer; the
                robot stays faulted.
            drivers.errors.BusLostError: a bus of the robot is not connected (yet); the
                robot stays faulted.
        """
        self._require("clear_fault()", LifecycleState.INACTIVE, LifecycleState.ACTIVE)
        index = self._robot(robot_index)
        if not self._health.is_faulted(index):
            return
        joints = np.flatnonzero(self.spec.joint_robot_index == index)
        now_s = self._time.now_s()
        buses = [
            (bus_index, bus, joints[self._joint_bus[joints] == bus_index])
            for bus_index, bus in enumerate(self._open)
        ]
        buses = [(i, bus, on_bus) for i, bus, on_bus in buses if on_bus.size]
        for bus_index, bus, _ in buses:
            link = self._links[bus_index]
            if not link.connected:
                raise BusLostError(
                    f"robot {self.spec.robots[index].name!r}: bus '{bus.name}' is not "
                    f"connected ({link.cause}); {link.attempts} reconnect attempt(s) so far",
                    cause=link.cause,
                )
        for bus_index, bus, on_bus in buses:
            try:
                bus.rearm(self._joint_slot[on_bus], now_s)
            except BusLostError as err:
                self._lose_bus(bus_index, err, now_s)
                raise
        self._misses[joints] = 0
        self._health.clear(index, now_s)
        self._estop_faulted.discard(index)
        robots = np.zeros(self.spec.n_robots, dtype=bool)
        robots[index] = True
        # A rebooted device may report another position: take the next reading as the
        # new reference, so the pose continues from where the robot is.
        self._odometry.forget_reference(robots[self._diff])
        self._point_offset_m[robots[self._points]] = np.nan

    def _on_emergency_stop(self, reason: str) -> None:
        """Stop every device now, as ``[hardware] stop`` says, and fault every robot.

        Every bus is stopped, each on its own: one that raises is logged and the others are
        stopped all the same (the devices' own watchdogs back up a stop that failed). Safe
        from another thread while the loop runs: each bus takes its port lock, so the stop
        goes out right after the transaction in flight. The robots stay faulted with
        ``reason`` until :meth:`release_emergency_stop`.
        """
        now_s = self._time.now_s()
        for robot in range(self.spec.n_robots):
            if self._health.fault(robot, reason, now_s):
                self._estop_faulted.add(robot)
        self._stop_buses("emergency stop")

    def _on_release_emergency_stop(self) -> None:
        """Clear the faults the emergency stop set; ``activate`` then starts them again.

        Robots that were faulted for another reason before the stop stay faulted until
        :meth:`clear_fault`. The devices stay stopped until ``activate``, which enables them
        from their measured state.
        """
        now_s = self._time.now_s()
        for robot in sorted(self._estop_faulted):
            if self._health.clear(robot, now_s):
                self._misses[self.spec.joint_robot_index == robot] = 0
        self._estop_faulted.clear()

    def feed_pose(self, robot_name: str, *, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Set the pose of a robot whose ``pose_source`` is ``"external"`` (now).

        Raises:
            SpecError: unknown robot, a robot whose pose comes from odometry, or a
                non-finite value.
        """
        index = self.spec.robot_index(robot_name)
        if not self._external[index]:
            raise SpecError(
                f"robot {robot_name!r} takes its pose from odometry; set pose_source = "
                "'external' in its [[robots]] table to feed poses"
            )
        if not all(np.isfinite(v) for v in (x_m, y_m, yaw_rad)):
            raise SpecError(f"robot {robot_name!r}: external pose must be finite")
        self._pose_xyz[index, 0] = x_m
        self._pose_xyz[index, 1] = y_m
        self._yaw[index] = yaw_rad
        self._external_time_s[index] = self._time.now_s()

    @property
    def buses(self) -> tuple[DeviceBus, ...]:
        """The open buses (empty before configure and after shutdown)."""
        return tuple(self._open)
