"""The pre-deployment gate: a fast dry run before robots on devices are armed.

Before a team with real (or emulated) devices is armed, the same team runs for a bounded
time on the simulated plant, from the robots' measured poses, with the navigation
parameters in force now. Arming is refused when that dry run shows

* a contact between two robots,
* a robot outside the course's edges,
* a robot inside an obstacle, or
* a joint request beyond its limits (a command the safety filter had to change),

and the refusal names the robot (or the pair) and the dry run's time of the first such
event. An operator can arm anyway with an explicit override, which the service logs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from herdsman.controller.hal.types import FloatArray, Health
from herdsman.controller.navigation.controller import NavigationController
from herdsman.controller.navigation.obstacle_shapes import Obstacles
from herdsman.controller.runtime.loop import ControlLoop, CycleRecord
from herdsman.service.assembly import Team

__all__ = ["DEFAULT_GATE_DURATION_S", "GateFinding", "GateReport", "run_gate"]

DEFAULT_GATE_DURATION_S: Final = 10.0
"""Plant time the dry run covers unless the service is told otherwise."""

_SPEED_TOLERANCE: Final = 1e-9


@dataclass(frozen=True, kw_only=True)
class GateFinding:
    """The first event of one kind for one robot (or pair) in the dry run.

    Attributes:
        kind: ``"contact"``, ``"outside_edges"``, ``"obstacle"`` or ``"beyond_limits"``.
        robots: The robot's name, or both names of a contact.
        time_s: Dry-run time of the event, from the start of the dry run.
        detail: What exactly, in words.
    """

    kind: str
    robots: tuple[str, ...]
    time_s: float
    detail: str

    def describe(self) -> str:
        """One line for an operator."""
        who = " and ".join(repr(name) for name in self.robots)
        return f"{self.kind.replace('_', ' ')}: {who} at t={self.time_s:.2f} s ({self.detail})"


@dataclass(frozen=True, kw_only=True)
class GateReport:
    """What the dry run found.

    Attributes:
        duration_s: Plant time covered.
        wall_time_s: How long the dry run took.
        findings: The first event of each kind per robot (or pair), in time order.
    """

    duration_s: float
    wall_time_s: float
    findings: tuple[GateFinding, ...] = ()

    @property
    def passed(self) -> bool:
        """Whether nothing was found."""
        return not self.findings

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready data."""
        return {
            "passed": self.passed,
            "duration_s": round(self.duration_s, 3),
            "wall_time_s": round(self.wall_time_s, 3),
            "findings": [
                {
                    "kind": f.kind,
                    "robots": list(f.robots),
                    "time_s": round(f.time_s, 3),
                    "detail": f.detail,
                    "message": f.describe(),
                }
                for f in self.findings
            ],
        }


@dataclass
class _GateObserver:
    """Finds the first contact, edge, obstacle and limit event of each robot."""

    team: Team
    navigation: NavigationController
    obstacles: Obstacles
    start_time_s: float = math.nan
    findings: dict[tuple[str, tuple[int, ...]], GateFinding] = field(default_factory=dict)

    def on_cycle(self, record: CycleRecord) -> None:
        state = record.state
        if math.isnan(self.start_time_s):
            self.start_time_s = state.time_s
        t = state.time_s - self.start_time_s
        for first, second in state.contact_pairs:
            self._found("contact", (int(first), int(second)), t, "footprints overlap")
        ok = state.health == Health.OK
        if record.navigated:
            projection = self.navigation.last_projection
            if projection is not None:
                half_width = self.team.path.half_width_m
                for index in np.flatnonzero(ok & (np.abs(projection.lateral_m) > half_width)):
                    self._found(
                        "outside_edges",
                        (int(index),),
                        t,
                        f"{abs(projection.lateral_m[index]):.2f} m from the centre line, "
                        f"edges at {half_width:g} m",
                    )
        if self.obstacles.n_obstacles:
            pairs = self.obstacles.overlapping(
                state.position_xy_m, self.team.spec.radius_m, state.time_s
            )
            for robot, obstacle in pairs:
                self._found("obstacle", (int(robot),), t, f"inside obstacle {int(obstacle)}")
        limit = self.team.spec.max_speed_m_s
        for index in np.flatnonzero(record.desired.speed_m_s > limit + _SPEED_TOLERANCE):
            self._found(
                "beyond_limits",
                (int(index),),
                t,
                f"asked for {record.desired.speed_m_s[index]:.2f} m/s, "
                f"top speed {limit[index]:g} m/s",
            )
        changed = (record.requested.mode != record.sent.mode) | ~np.equal(
            record.requested.value, record.sent.value
        )
        if changed.any():
            joint_robot = self.team.spec.joint_robot_index
            for joint in np.flatnonzero(changed):
                robot = int(joint_robot[joint])
                if not ok[robot]:
                    continue  # a faulted robot's commands are disabled by design
                self._found(
                    "beyond_limits",
                    (robot,),
                    t,
                    f"joint {joint} asked for {record.requested.value[joint]:.3g}, "
                    f"sent {record.sent.value[joint]:.3g}",
                )

    def _found(self, kind: str, robots: tuple[int, ...], time_s: float, detail: str) -> None:
        key = (kind, robots)
        if key in self.findings:
            return
        names = self.team.spec.robot_names
        self.findings[key] = GateFinding(
            kind=kind, robots=tuple(names[i] for i in robots), time_s=time_s, detail=detail
        )


def run_gate(
    team: Team,
    position_world_m: FloatArray,
    yaw_rad: FloatArray,
    *,
    duration_s: float = DEFAULT_GATE_DURATION_S,
) -> GateReport:
    """Dry-run ``team`` on the simulated plant from the given poses.

    Args:
        team: The team as it runs now (its navigation parameters are the ones checked).
        position_world_m: (N, 3) measured positions.
        yaw_rad: (N,) measured headings.
        duration_s: Plant time to cover.

    Returns:
        The report; :attr:`GateReport.passed` says whether arming may go ahead.
    """
    dry = team.dry_run(position_world_m, yaw_rad)
    navigation = dry.navigation()
    observer = _GateObserver(dry, navigation, dry.obstacles)
    started_s = time.perf_counter()
    with dry.create_plant() as plant:
        plant.configure()
        plant.activate()
        loop = ControlLoop(
            plant, navigation, dry.locomotion(plant), rates=dry.rates, observers=[observer]
        )
        result = loop.run(duration_s=duration_s)
    findings = sorted(observer.findings.values(), key=lambda f: (f.time_s, f.kind, f.robots))
    return GateReport(
        duration_s=result.simulated_time_s,
        wall_time_s=time.perf_counter() - started_s,
        findings=tuple(findings),
    )
