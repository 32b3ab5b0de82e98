"""Simulation level of detail: robots switch between MuJoCo and a reduced stand-in."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herdsman.config import ConfigError
from herdsman.config.loader import read_toml, shipped_teams, team_from_dict
from herdsman.controller.hal import Health, LevelOfDetail, PlantSetup, SpecError, create_plant
from herdsman.controller.hal.types import PlantSpec, PlantState, RobotSpec
from herdsman.controller.locomotion import LocomotionController
from herdsman.controller.locomotion.level_of_detail import LevelOfDetailLocomotion
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.robot_models import build_spec
from herdsman.service.assembly import assemble
from herdsman.service.run import run_team
from herdsman.sim_backend.level_of_detail import LAGS_S, LevelOfDetailPlant, StandIns
from herdsman.sim_backend.level_of_detail.selection import DetailChoice
from tests.locomotion.hopper_sim import hopper_robot
from tests.locomotion.test_bicycle_ride import bicycle
from tests.sim_backend.stand_in_reference import advance_reference

HOPPER_PERIOD_S = 0.002
BICYCLE_PERIOD_S = 0.01


@dataclass
class Run:
    """A level-of-detail plant under its locomotion, stepped at a fixed control period."""

    plant: LevelOfDetailPlant
    locomotion: LevelOfDetailLocomotion
    period_s: float
    states: list[PlantState] = field(default_factory=list)
    masks: list[np.ndarray] = field(default_factory=list)

    def step(self, desired: DesiredVelocity, duration_s: float) -> None:
        start_s = self.plant.read().time_s
        for k in range(1, round(duration_s / self.period_s) + 1):
            state = self.plant.read()
            self.plant.write(self.locomotion.commands(state, desired))
            self.plant.advance(start_s + k * self.period_s)
            self.states.append(self.plant.read())
            self.masks.append(self.plant.articulated_mask)


def make_run(
    robots: list[RobotSpec],
    positions_xy: list[tuple[float, float]],
    *,
    period_s: float,
    **options: Any,
) -> Run:
    spec = build_spec(robots)
    position = np.zeros((len(robots), 3))
    position[:, :2] = positions_xy
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.zeros(len(robots)),
        physics_step_s=0.001,
        options={"review_period_s": 0.1, **options},
    )
    plant = create_plant("mujoco_lod", spec, setup)
    assert isinstance(plant, LevelOfDetailPlant)
    assert isinstance(plant, LevelOfDetail)
    plant.configure()
    plant.activate()
    locomotion = LevelOfDetailLocomotion(LocomotionController(spec, heading_gain_per_s=1.0), plant)
    return Run(plant, locomotion, period_s)


def ahead(n: int, speed_m_s: float) -> DesiredVelocity:
    return DesiredVelocity(np.zeros(n), np.full(n, speed_m_s))


def _switches(run: Run, robot: int) -> list[int]:
    """Indices of the recorded steps at which ``robot`` changed its level."""
    levels = np.array([mask[robot] for mask in run.masks])
    return [int(k) for k in np.flatnonzero(levels[1:] != levels[:-1]) + 1]


def _check_continuity(run: Run, robot: int, k: int, *, velocity_m_s: float) -> None:
    """Across step k, the horizontal position moves by the velocity times the step (within
    1 cm) and the horizontal velocity changes by at most ``velocity_m_s``."""
    before, after = run.states[k - 1], run.states[k]
    v_before = before.velocity_world_m_s[robot, :2]
    v_after = after.velocity_world_m_s[robot, :2]
    expected = before.position_world_m[robot, :2] + 0.5 * (v_before + v_after) * run.period_s
    np.testing.assert_allclose(after.position_world_m[robot, :2], expected, atol=0.01)
    assert np.linalg.norm(v_after - v_before) <= velocity_m_s


def test_a_hopper_switches_to_its_stand_in_and_back_continuously_and_hops_on() -> None:
    run = make_run(
        [hopper_robot("h0"), hopper_robot("h1")],
        [(0.0, 0.0), (0.0, 3.0)],
        period_s=HOPPER_PERIOD_S,
        articulated_robots=2,
        point_of_interest_xy_m=(0.0, 0.0),
        articulated_radius_m=10.0,
    )
    desired = ahead(2, 0.6)
    run.step(desired, 3.0)
    assert run.plant.articulated_mask.all()
    run.plant.set_point_of_interest(500.0, 0.0)  # nobody near: both become stand-ins
    run.step(desired, 2.0)
    assert not run.plant.articulated_mask.any()
    run.plant.set_point_of_interest(0.0, 0.0)
    run.step(desired, 4.0)
    assert run.plant.articulated_mask.all()
    switches = _switches(run, 0)
    assert len(switches) == 2
    for k in switches:
        # A hopper's horizontal velocity swings within each hop; the switch adds no jump
        # of its own beyond what one 2 ms step of hopping does.
        _check_continuity(run, 0, k, velocity_m_s=0.15)
    final = run.states[-1]
    assert (final.health == Health.OK).all()
    # It hops on at the desired speed: the last hop's mean velocity.
    recent = np.array([s.velocity_world_m_s[0, 0] for s in run.states[-400:]])
    assert recent.mean() == pytest.approx(0.6, abs=0.15)
    heights = np.array([s.position_world_m[0, 2] for s in run.states[-1000:]])
    assert heights.max() - heights.min() > 0.05  # still hopping, not standing


def test_a_bicycle_switches_to_its_stand_in_and_back_without_falling() -> None:
    run = make_run(
        [bicycle("b0", "bicycle_human")],
        [(0.0, 0.0)],
        period_s=BICYCLE_PERIOD_S,
        articulated_robots=1,
        point_of_interest_xy_m=(0.0, 0.0),
        articulated_radius_m=1000.0,
    )
    desired = ahead(1, 5.0)
    run.step(desired, 2.0)
    run.plant.set_point_of_interest(1.0e5, 0.0)
    run.step(desired, 2.0)
    run.plant.set_point_of_interest(0.0, 0.0)
    run.step(desired, 5.0)
    switches = _switches(run, 0)
    assert len(switches) == 2
    for k in switches:
        _check_continuity(run, 0, k, velocity_m_s=0.1)
    final = run.states[-1]
    assert final.health[0] == Health.OK
    assert abs(final.attitude_rpy_rad[0, 0]) < 0.3  # upright
    assert final.velocity_world_m_s[0, 0] == pytest.approx(5.0, abs=0.5)


def test_a_robot_that_stays_articulated_goes_on_as_if_nothing_switched() -> None:
    def three_hoppers() -> Run:
        return make_run(
            [hopper_robot("h0"), hopper_robot("h1"), hopper_robot("h2")],
            [(0.0, 0.0), (0.0, 4.0), (0.0, 9.0)],
            period_s=HOPPER_PERIOD_S,
            articulated_robots=3,
            point_of_interest_xy_m=(0.0, 0.0),
            articulated_radius_m=7.0,
            hysteresis_m=0.0,
        )

    desired = ahead(3, 0.5)
    # h2 starts just outside the radius and enters while h0 stays: the model is compiled
    # anew around h0, which carries its whole state across.
    switching = three_hoppers()
    switching.step(desired, 1.0)
    switching.plant.set_point_of_interest(0.0, 3.0)
    switching.step(desired, 1.0)
    steady = three_hoppers()
    steady.step(desired, 2.0)
    assert switching.plant.articulated_mask.tolist() == [True, True, True]
    assert steady.plant.articulated_mask.tolist() == [True, True, False]
    assert switching.plant.builds == 2
    np.testing.assert_allclose(
        switching.states[-1].position_world_m[0],
        steady.states[-1].position_world_m[0],
        atol=1e-6,
    )


def test_stand_ins_follow_the_desired_velocity_with_their_models_lag_and_limits() -> None:
    spec = build_spec([hopper_robot("h0"), bicycle("b0", "bicycle_human")])
    stand = StandIns(spec)
    everyone = np.ones(2, dtype=np.bool_)
    stand.place(
        everyone,
        x_m=np.zeros(2),
        y_m=np.zeros(2),
        yaw_rad=np.zeros(2),
        velocity_xy_m_s=np.zeros((2, 2)),
    )
    stand.set_goals(np.array([0.0, 0.0]), np.array([0.5, 100.0]), everyone)
    for _ in range(480):  # 0.48 s: one speed lag of the hopper's stand-in
        stand.advance(0.001, everyone)
    assert stand.speed_m_s[0] == pytest.approx(0.5 * (1.0 - math.exp(-1.0)), rel=0.02)
    # The bicycle's goal is beyond its limits: it accelerates at its limit (0.8 m/s²).
    assert stand.speed_m_s[1] == pytest.approx(0.8 * 0.48, rel=1e-6)
    # A turn is bounded by the turn-rate limit (0.4 rad/s for the bicycle).
    stand.set_goals(np.array([1.5, 1.5]), np.array([0.5, 5.0]), everyone)
    stand.advance(0.1, everyone)
    assert stand.heading_rad[1] == pytest.approx(0.04)
    # A non-finite goal stops the stand-in, which keeps its heading.
    stand.set_goals(np.array([math.nan, 0.0]), np.array([0.5, math.inf]), everyone)
    assert stand.goal_speed_m_s.tolist() == [0.0, 0.0]
    assert stand.goal_heading_rad.tolist() == stand.heading_rad.tolist()


def test_the_nearest_robots_within_the_radius_are_articulated_with_a_hysteresis() -> None:
    point = (0.0, 0.0)
    none = np.zeros(5, dtype=np.bool_)
    y = np.zeros(5)

    def chosen(
        capacity: int, x: list[float], articulated: list[int], faulted: tuple[int, ...] = ()
    ) -> list[int]:
        choice = DetailChoice(capacity=capacity, radius_m=5.0, hysteresis_m=1.0)
        now, broken = none.copy(), none.copy()
        now[articulated] = True
        broken[list(faulted)] = True
        picked = choice.choose(
            x_m=np.array(x), y_m=y, point_xy_m=point, articulated=now, faulted=broken
        )
        return np.flatnonzero(picked).tolist()

    # The nearest within the radius, at most the capacity.
    assert chosen(2, [1.0, 2.0, 3.0, 5.5, 20.0], []) == [0, 1]
    assert chosen(3, [1.0, 2.0, 8.0, 5.5, 20.0], []) == [0, 1]
    # An articulated robot keeps its model up to the radius plus the hysteresis...
    assert chosen(3, [1.0, 2.0, 8.0, 5.5, 20.0], [0, 1, 3]) == [0, 1, 3]
    assert chosen(3, [1.0, 2.0, 8.0, 6.5, 20.0], [0, 1, 3]) == [0, 1]
    # ...and is displaced only by a stand-in nearer by more than the hysteresis.
    assert chosen(2, [1.0, 4.0, 20.0, 4.8, 20.0], [0, 3]) == [0, 3]
    assert chosen(2, [1.0, 3.7, 20.0, 4.8, 20.0], [0, 3]) == [0, 1]
    # A faulted articulated robot keeps its place (and its count) while near; a faulted
    # stand-in stays one however near it is.
    assert chosen(2, [1.0, 2.0, 0.5, 4.8, 20.0], [0, 3], faulted=(0, 2)) == [0, 1]
    assert chosen(2, [6.5, 2.0, 0.5, 4.8, 20.0], [0, 3], faulted=(0, 2)) == [1, 3]


def test_faults_stop_stand_ins_and_articulated_robots_and_are_kept_across_switches() -> None:
    run = make_run(
        [hopper_robot(f"h{k}") for k in range(3)],
        [(0.0, 0.0), (0.0, 3.0), (40.0, 0.0)],
        period_s=HOPPER_PERIOD_S,
        articulated_robots=3,
        point_of_interest_xy_m=(0.0, 0.0),
        articulated_radius_m=10.0,
    )
    desired = ahead(3, 0.6)
    run.step(desired, 1.0)
    assert run.plant.articulated_mask.tolist() == [True, True, False]
    run.plant.inject_fault(2, "stand-in motor fault")
    run.plant.inject_fault(1, "leg encoder lost")
    run.step(desired, 2.0)
    state = run.states[-1]
    assert state.health.tolist() == [Health.OK, Health.FAULT, Health.FAULT]
    assert state.velocity_world_m_s[2, 0] == pytest.approx(0.0, abs=1e-9)  # braked to a stop
    assert state.health_reason[1] == "leg encoder lost"
    # Robot 0 moving on makes the model compile anew; robot 1 stays faulted in it.
    run.plant.set_point_of_interest(0.5, 0.0)
    run.step(desired, 0.5)
    assert run.states[-1].health[1] == Health.FAULT
    assert run.states[-1].health[0] == Health.OK
    # Far from the point of interest it leaves the physics, lying as it was; it is never
    # made articulated again while faulted.
    before = run.states[-1]
    run.plant.set_point_of_interest(500.0, 0.0)
    run.step(desired, 0.2)
    assert not run.plant.articulated_mask[1]
    after = run.states[-1]
    np.testing.assert_allclose(after.position_world_m[1], before.position_world_m[1], atol=0.01)
    np.testing.assert_allclose(after.attitude_rpy_rad[1], before.attitude_rpy_rad[1], atol=0.01)
    run.plant.set_point_of_interest(0.0, 0.0)
    run.step(desired, 0.2)
    assert run.plant.articulated_mask.tolist() == [True, False, False]


def test_an_emergency_stop_stops_the_stand_ins_too() -> None:
    run = make_run(
        [hopper_robot("h0")],
        [(0.0, 0.0)],
        period_s=HOPPER_PERIOD_S,
        articulated_robots=0,
    )
    run.step(ahead(1, 0.6), 2.0)
    assert run.states[-1].velocity_world_m_s[0, 0] > 0.4
    run.plant.emergency_stop("operator pressed the button")
    start_s = run.plant.read().time_s
    for k in range(1, 1001):
        run.plant.advance(start_s + k * HOPPER_PERIOD_S)
    assert run.plant.read().velocity_world_m_s[0, 0] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(SpecError, match="heading and a speed for each of 1"):
        run.plant.drive_stand_ins(np.zeros(2), np.zeros(2))
    with pytest.raises(SpecError, match="finite"):
        run.plant.set_point_of_interest(math.nan, 0.0)


def test_bad_level_of_detail_options_are_refused() -> None:
    spec: PlantSpec = build_spec([hopper_robot("h0")])
    setup = PlantSetup(
        initial_position_world_m=np.zeros((1, 3)),
        initial_yaw_rad=np.zeros(1),
        options={"articulated_robots": -1},
    )
    with pytest.raises(SpecError, match="articulated_robots"):
        create_plant("mujoco_lod", spec, setup)


def test_the_shipped_crowd_runs_two_thousand_riders_with_a_dozen_articulated(
    tmp_path: Path,
) -> None:
    data = read_toml(shipped_teams()["peloton_crowd"])
    data["duration_s"] = 2.0
    team = assemble(team_from_dict(data, source_path=shipped_teams()["peloton_crowd"]))
    plants: list[object] = []
    outputs = run_team(team, tmp_path / "run", on_plant=plants.append)
    plant = plants[0]
    assert isinstance(plant, LevelOfDetailPlant)
    assert plant.spec.n_robots == 2000
    assert plant.builds >= 1
    summary = outputs.summary
    assert summary["robots_faulted"] == 0
    assert summary["speed_mean_m_s"] > 4.0  # riding, stand-ins and articulated alike
    assert outputs.plot.is_file()


def test_the_level_of_detail_backend_does_not_share_a_team(tmp_path: Path) -> None:
    data = read_toml(shipped_teams()["peloton"])
    data["groups"][0]["backend"] = "mujoco_lod"
    with pytest.raises(
        ConfigError, match=r"group 'humans'.*backend.*cannot share a team with mujoco"
    ):
        assemble(team_from_dict(data, source_path=shipped_teams()["peloton"]))


def test_a_stand_in_holds_its_speed_up_a_grade_its_drive_can_climb_and_slows_on_a_steeper() -> None:
    spec = build_spec([bicycle("b0", "bicycle_human"), bicycle("b1", "bicycle_human")])
    stand = StandIns(spec)
    everyone = np.ones(2, dtype=np.bool_)
    stand.place(
        everyone,
        x_m=np.zeros(2),
        y_m=np.zeros(2),
        yaw_rad=np.zeros(2),
        velocity_xy_m_s=np.array([[6.0, 0.0], [6.0, 0.0]]),
    )
    stand.set_goals(np.zeros(2), np.full(2, 6.0), everyone)
    # 3 % asks 0.29 m/s² of the drive, within its 0.8; 12 % asks 1.17 m/s².
    grades = np.array([0.03, 0.12])
    sines = grades / np.sqrt(1.0 + grades**2)
    for _ in range(1000):
        stand.advance(0.01, everyone, slope_sin=sines)
    assert stand.speed_m_s[0] == pytest.approx(6.0, abs=1e-6)
    expected = 6.0 - (9.81 * sines[1] - 0.8) * 10.0  # slows at g sin θ − a_max
    assert stand.speed_m_s[1] == pytest.approx(max(expected, 0.0), abs=1e-6)


def test_the_compiled_stand_in_step_moves_as_the_numpy_formulation() -> None:
    rng = np.random.default_rng(7)
    robots = [hopper_robot(f"h{k}") for k in range(20)]
    robots += [bicycle(f"b{k}", "bicycle_human") for k in range(20)]
    spec = build_spec(robots)
    stand = StandIns(spec)
    n = spec.n_robots
    moving = rng.random(n) < 0.8
    stand.place(
        np.ones(n, dtype=np.bool_),
        x_m=rng.uniform(-10, 10, n),
        y_m=rng.uniform(-10, 10, n),
        yaw_rad=rng.uniform(-3, 3, n),
        velocity_xy_m_s=rng.uniform(-3, 3, (n, 2)),
    )
    heading, speed = rng.uniform(-4, 4, n), rng.uniform(-1, 8, n)
    heading[3], speed[5] = math.nan, math.inf  # stop those two
    stand.set_goals(heading, speed, moving)
    pull = 9.81 * rng.uniform(-0.1, 0.1, n)
    reference = {
        "x": stand.x_m.copy(),
        "y": stand.y_m.copy(),
        "heading": stand.heading_rad.copy(),
        "speed": stand.speed_m_s.copy(),
        "yaw_rate": stand.yaw_rate_rad_s.copy(),
    }
    parameters = {
        "speed_lag": np.array([LAGS_S["hopper"][0]] * 20 + [LAGS_S["bicycle"][0]] * 20),
        "heading_lag": np.array([LAGS_S["hopper"][1]] * 20 + [LAGS_S["bicycle"][1]] * 20),
        "max_speed": spec.max_speed_m_s,
        "max_accel": spec.max_accel_m_s2,
        "max_turn": np.array([robot.limits.max_turn_rate_rad_s for robot in spec.robots]),
    }
    goal_heading, goal_speed = stand.goal_heading_rad.copy(), stand.goal_speed_m_s.copy()
    braking = stand.braking.copy()
    for _ in range(50):
        stand.advance(0.01, moving, slope_sin=pull / 9.81)
        advance_reference(
            0.01, moving, reference, goal_heading, goal_speed, braking, parameters, pull
        )
    np.testing.assert_allclose(stand.x_m, reference["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stand.y_m, reference["y"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stand.heading_rad, reference["heading"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stand.speed_m_s, reference["speed"], rtol=0, atol=1e-12)
    assert stand.braking[3]
    assert stand.braking[5]


def test_a_stand_in_overlapping_a_robot_of_the_model_waits_to_enter() -> None:
    apart = make_run(
        [hopper_robot("h0"), hopper_robot("h1")],
        [(0.0, 0.0), (2.0, 0.0)],
        period_s=HOPPER_PERIOD_S,
        articulated_robots=2,
    )
    assert apart.plant.articulated_mask.tolist() == [True, True]
    # 0.4 m apart with 0.3 m footprints: both would enter the physics interpenetrating.
    together = make_run(
        [hopper_robot("h0"), hopper_robot("h1")],
        [(0.0, 0.0), (0.4, 0.0)],
        period_s=HOPPER_PERIOD_S,
        articulated_robots=2,
    )
    assert together.plant.articulated_mask.tolist() == [False, False]
    assert together.plant.builds == 0
