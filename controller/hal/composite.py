"""A plant made of several plants: a team whose robots run on different backends.

A team with some robots on ``backend = "sim"`` and some on ``backend = "hardware"`` (a few
real robots beside simulated ones, or hardware-in-the-loop through emulated devices) is one
:class:`CompositePlant`. Controllers see one spec, one state and one set of commands; each
part gets its own robots' slice.

Time: parts are advanced in order, real-time parts (hardware) last, so the simulated parts
step ahead at once and the hardware part's wait for the wall clock paces the whole team.
The state's ``time_s`` is the last part's (the pacing part's) time.

An emergency stop reaches every part, whatever its state, before the composite itself
latches. The optional capabilities (:mod:`herdsman.controller.hal.capabilities`) are checked
once per part when the composite is built and forwarded to the part that holds the robot.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from herdsman.config.backends import BackendOptions, ScheduledFault
from herdsman.controller.hal.capabilities import ExternalPoses, FaultInjection, HealthWarnings
from herdsman.controller.hal.errors import SpecError
from herdsman.controller.hal.health import HealthEvent
from herdsman.controller.hal.plant import LifecyclePlant, Plant, PlantSetup
from herdsman.controller.hal.types import IntArray, JointCommands, PlantSpec, PlantState

__all__ = ["CompositePart", "CompositePlant", "split_spec"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class CompositePart:
    """One backend's share of a composite plant.

    Attributes:
        plant: The part's plant (unconfigured when handed over).
        robots: Indices, in the composite spec, of the part's robots, in the part's order.
    """

    plant: Plant
    robots: IntArray


def split_spec(spec: PlantSpec, robots: IntArray) -> PlantSpec:
    """The spec of a subset of robots (in the given order), joints renumbered to match."""
    new_index = {int(old): new for new, old in enumerate(robots)}
    chosen = [spec.robots[int(i)] for i in robots]
    joints = [
        dataclasses.replace(joint, robot_index=new_index[joint.robot_index])
        for old in robots
        for joint in spec.joints
        if joint.robot_index == int(old)
    ]
    return PlantSpec.build(chosen, joints)


def split_setup(
    setup: PlantSetup,
    robots: IntArray,
    options: BackendOptions | Mapping[str, Any],
    scheduled_faults: tuple[ScheduledFault, ...] = (),
) -> PlantSetup:
    """The setup of a subset of robots, with the part's own options and scheduled faults."""
    return PlantSetup(
        initial_position_world_m=setup.initial_position_world_m[robots].copy(),
        initial_yaw_rad=setup.initial_yaw_rad[robots].copy(),
        seed=setup.seed,
        physics_step_s=setup.physics_step_s,
        options=options,
        scheduled_faults=scheduled_faults,
        terrain=setup.terrain,
    )


class CompositePlant(LifecyclePlant):
    """Several plants behind one spec; see the module docstring.

    Args:
        spec: The whole team's spec.
        parts: Each part's plant and robots; together they cover every robot once. Put
            real-time parts last.

    Raises:
        SpecError: the parts do not cover every robot exactly once, a part's robots are
            not in ascending order, or a part's spec does not have its robots' joints.
    """

    def __init__(self, spec: PlantSpec, parts: Sequence[CompositePart]) -> None:
        super().__init__(spec)
        covered = np.concatenate([part.robots for part in parts]) if parts else np.array([])
        if sorted(covered.tolist()) != list(range(spec.n_robots)):
            raise SpecError("composite plant: parts must cover every robot exactly once")
        self._parts = tuple(parts)
        self._joint_slices: list[IntArray] = []
        for part in parts:
            if np.any(np.diff(part.robots) <= 0):
                raise SpecError("composite plant: a part's robots must be in ascending order")
            # Joints are grouped by robot in robot order, so with ascending robots the part's
            # joints are simply the composite's joints of those robots, in order.
            joints = np.flatnonzero(np.isin(spec.joint_robot_index, part.robots)).astype(np.intp)
            if part.plant.spec.n_joints != joints.size:
                raise SpecError("composite plant: a part's joints do not match its robots")
            self._joint_slices.append(joints)
        self._fault_injection = tuple(isinstance(p.plant, FaultInjection) for p in parts)
        self._external_poses = tuple(isinstance(p.plant, ExternalPoses) for p in parts)
        self._warning_parts = tuple(
            (part.plant, part.robots) for part in parts if isinstance(part.plant, HealthWarnings)
        )

    @property
    def parts(self) -> tuple[CompositePart, ...]:
        """The parts, in advance order."""
        return self._parts

    def _on_configure(self) -> None:
        try:
            for part in self._parts:
                part.plant.configure()
        except BaseException:
            self._on_shutdown()
            raise

    def _on_activate(self) -> None:
        activated: list[Plant] = []
        try:
            for part in self._parts:
                part.plant.activate()
                activated.append(part.plant)
        except BaseException:
            for plant in activated:
                plant.deactivate()
            raise

    def _on_deactivate(self) -> None:
        for part in self._parts:
            part.plant.deactivate()

    def _on_shutdown(self) -> None:
        # Shutdown is idempotent and allowed in every state: no need to know which parts
        # got as far as configure.
        for part in self._parts:
            part.plant.shutdown()

    def _on_read(self) -> PlantState:
        states = [part.plant.read() for part in self._parts]
        n, j = self.spec.n_robots, self.spec.n_joints
        position = np.zeros((n, 3))
        attitude = np.zeros((n, 3))
        velocity = np.zeros((n, 3))
        angular = np.zeros((n, 3))
        joint_position = np.zeros(j)
        joint_velocity = np.zeros(j)
        joint_effort = np.zeros(j)
        health = np.zeros(n, dtype=np.int8)
        last_good = np.zeros(n)
        reasons = np.full(n, "", dtype=object)
        contacts: list[IntArray] = []
        for part, joints, state in zip(self._parts, self._joint_slices, states, strict=True):
            robots = part.robots
            position[robots] = state.position_world_m
            attitude[robots] = state.attitude_rpy_rad
            velocity[robots] = state.velocity_world_m_s
            angular[robots] = state.angular_velocity_world_rad_s
            joint_position[joints] = state.joint_position
            joint_velocity[joints] = state.joint_velocity
            joint_effort[joints] = state.joint_effort
            health[robots] = state.health
            last_good[robots] = state.last_good_time_s
            reasons[robots] = list(state.health_reason)  # a list keeps them Python str
            if state.contact_pairs.size:
                contacts.append(robots[state.contact_pairs])
        return PlantState(
            time_s=states[-1].time_s,
            position_world_m=position,
            attitude_rpy_rad=attitude,
            velocity_world_m_s=velocity,
            angular_velocity_world_rad_s=angular,
            joint_position=joint_position,
            joint_velocity=joint_velocity,
            joint_effort=joint_effort,
            health=health,
            health_reason=tuple(reasons.tolist()),
            last_good_time_s=last_good,
            contact_pairs=(
                np.concatenate(contacts).astype(np.intp)
                if contacts
                else np.zeros((0, 2), dtype=np.intp)
            ),
        )

    def _on_write(self, commands: JointCommands) -> None:
        for part, joints in zip(self._parts, self._joint_slices, strict=True):
            part.plant.write(
                JointCommands(mode=commands.mode[joints], value=commands.value[joints])
            )

    def _on_advance(self, until_s: float) -> None:
        for part in self._parts:
            part.plant.advance(until_s)

    def emergency_stop(self, reason: str) -> None:
        """Stop every part now (each part latches), then latch the composite; never raises."""
        for part in self._parts:
            try:
                part.plant.emergency_stop(reason)
            except Exception:  # a part breaking its contract must not spare the others
                _LOG.exception("emergency stop of a %s part failed", type(part.plant).__name__)
        super().emergency_stop(reason)

    def _on_emergency_stop(self, reason: str) -> None:
        del reason  # every part was stopped by emergency_stop itself, first

    def _on_release_emergency_stop(self) -> None:
        for part in self._parts:
            part.plant.release_emergency_stop()

    def _part_of(self, robot_index: int) -> tuple[int, int]:
        for number, part in enumerate(self._parts):
            local = np.flatnonzero(part.robots == robot_index)
            if local.size:
                return number, int(local[0])
        raise SpecError(f"no robot {robot_index}; the plant has {self.spec.n_robots}")

    def _fault_part(self, robot_index: int) -> tuple[FaultInjection, int]:
        number, local = self._part_of(robot_index)
        plant = self._parts[number].plant
        if not self._fault_injection[number] or not isinstance(plant, FaultInjection):
            raise SpecError(
                f"robot {robot_index}: its backend ({type(plant).__name__}) cannot inject "
                "or clear faults"
            )
        return plant, local

    def drain_warnings(self) -> list[HealthEvent]:
        """The warnings of every part that reports them, robots numbered as the team's."""
        events: list[HealthEvent] = []
        for plant, robots in self._warning_parts:
            assert isinstance(plant, HealthWarnings)
            events += [
                dataclasses.replace(event, robot_index=int(robots[event.robot_index]))
                for event in plant.drain_warnings()
            ]
        return sorted(events, key=lambda event: event.time_s)

    def inject_fault(self, robot_index: int, reason: str) -> None:
        """Fault one robot in its part (see :class:`FaultInjection`).

        Raises:
            SpecError: no such robot, or its part cannot inject faults.
        """
        plant, local = self._fault_part(robot_index)
        plant.inject_fault(local, reason)

    def clear_fault(self, robot_index: int) -> None:
        """Re-arm one robot in its part (see :class:`FaultInjection`).

        Raises:
            SpecError: no such robot, or its part cannot re-arm robots.
        """
        plant, local = self._fault_part(robot_index)
        plant.clear_fault(local)

    def feed_pose(self, robot_name: str, *, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Set an external pose in the part that drives the robot (see :class:`ExternalPoses`).

        Raises:
            SpecError: unknown robot, its part takes no external poses, or the part refuses
                the pose (odometry robot, non-finite value).
        """
        number, _ = self._part_of(self.spec.robot_index(robot_name))
        plant = self._parts[number].plant
        if not self._external_poses[number] or not isinstance(plant, ExternalPoses):
            raise SpecError(
                f"robot {robot_name!r}: its backend ({type(plant).__name__}) takes no external "
                "poses"
            )
        plant.feed_pose(robot_name, x_m=x_m, y_m=y_m, yaw_rad=yaw_rad)
