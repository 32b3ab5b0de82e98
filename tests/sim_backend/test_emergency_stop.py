"""Emergency stop and fault injection of both simulated plants (``sim`` and ``mujoco``).

The emergency stop is the base class's (latched, any state, never raises); each sim plant
relies on the default backend hook, its safe stop. These tests check that the default is
enough: from INACTIVE and from ACTIVE every robot comes to rest with no drive left, also
when a fault is injected at the same time.
"""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal import (
    CommandMode,
    FaultInjection,
    JointCommands,
    LifecycleError,
    LifecycleState,
    Plant,
    PlantSetup,
    create_plant,
)
from herdsman.controller.hal.plant import LifecyclePlant
from herdsman.controller.robot_models import build_spec
from tests.contract.specs import diff_drive_robot, point_mass_robot

BACKENDS = ("sim", "mujoco")
PERIOD_S = 0.01
REST_M_S = 1e-3
"""Below this speed (m/s, rad/s) a robot counts as at rest."""


def _plant(backend: str) -> LifecyclePlant:
    """An unconfigured plant of a few robots 5 m apart, of every model the backend has."""
    if backend == "sim":
        robots = [diff_drive_robot("dd-0"), point_mass_robot("pm-0"), diff_drive_robot("dd-1")]
        physics_step_s = 0.005
    else:
        robots = [diff_drive_robot(f"dd-{k}", backend="mujoco") for k in range(2)]
        physics_step_s = 0.001
    spec = build_spec(robots)
    position = np.zeros((spec.n_robots, 3))
    position[:, 0] = 5.0 * np.arange(spec.n_robots)
    setup = PlantSetup(
        initial_position_world_m=position,
        initial_yaw_rad=np.zeros(spec.n_robots),
        physics_step_s=physics_step_s,
    )
    plant = create_plant(backend, spec, setup)
    assert isinstance(plant, LifecyclePlant)
    return plant


def _in_state(backend: str, state: LifecycleState) -> LifecyclePlant:
    plant = _plant(backend)
    if state is not LifecycleState.UNCONFIGURED:
        plant.configure()
    if state is LifecycleState.ACTIVE:
        plant.activate()
    if state is LifecycleState.FINALIZED:
        plant.shutdown()
    assert plant.lifecycle_state is state
    return plant


def _full_speed(plant: LifecyclePlant) -> JointCommands:
    """Every joint driven forward in VELOCITY mode at most of its limit."""
    n = plant.spec.n_joints
    mode = np.full(n, CommandMode.VELOCITY, dtype=np.int8)
    return JointCommands(mode, 0.8 * np.asarray(plant.spec.joint_velocity_limit, dtype=float))


def _drive(plant: LifecyclePlant, seconds: float) -> None:
    commands = _full_speed(plant)
    time_s = plant.read().time_s
    for _ in range(round(seconds / PERIOD_S)):
        plant.write(commands.copy())
        time_s += PERIOD_S
        plant.advance(time_s)


def _coast(plant: LifecyclePlant, seconds: float) -> None:
    time_s = plant.read().time_s
    for _ in range(round(seconds / PERIOD_S)):
        time_s += PERIOD_S
        plant.advance(time_s)


def _largest_speed(plant: LifecyclePlant) -> float:
    state = plant.read()
    return float(
        max(
            np.abs(state.velocity_world_m_s[:, :2]).max(),
            np.abs(state.angular_velocity_world_rad_s[:, 2]).max(),
        )
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_both_sim_plants_offer_fault_injection(backend: str) -> None:
    plant = _plant(backend)
    try:
        assert isinstance(plant, Plant)
        assert isinstance(plant, FaultInjection)
    finally:
        plant.shutdown()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("state", list(LifecycleState))
def test_an_emergency_stop_never_raises_and_latches_in_every_state(
    backend: str, state: LifecycleState
) -> None:
    plant = _in_state(backend, state)
    try:
        plant.emergency_stop("operator pressed the button")
        plant.emergency_stop("a second press")  # again: still no error, the first reason
        assert plant.emergency_stop_reason == "operator pressed the button"
        expected = LifecycleState.INACTIVE if state is LifecycleState.ACTIVE else state
        assert plant.lifecycle_state is expected
        if state is LifecycleState.FINALIZED:
            return
        if state is LifecycleState.UNCONFIGURED:
            plant.configure()  # configuring is allowed; activating is not
        with pytest.raises(LifecycleError, match="emergency stop"):
            plant.activate()
        with pytest.raises(LifecycleError):
            plant.write(_full_speed(plant))
        plant.read()  # the state stays readable
        plant.release_emergency_stop()
        assert plant.emergency_stop_reason is None
        assert plant.lifecycle_state is LifecycleState.INACTIVE  # release does not activate
        plant.activate()
        plant.write(_full_speed(plant))
    finally:
        plant.shutdown()
    plant.emergency_stop("after shutdown")  # a finalized plant too


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("from_state", [LifecycleState.ACTIVE, LifecycleState.INACTIVE])
@pytest.mark.parametrize("fault", ["none", "before", "after"])
def test_robots_come_to_rest_after_an_emergency_stop(
    backend: str, from_state: LifecycleState, fault: str
) -> None:
    plant = _in_state(backend, LifecycleState.ACTIVE)
    try:
        _drive(plant, 1.0)
        assert _largest_speed(plant) > 0.3  # moving when the stop comes
        if from_state is LifecycleState.INACTIVE:
            plant.deactivate()  # commands refused; the robots still roll
        if fault == "before":
            plant.inject_fault(0, "motor driver overheated")
        plant.emergency_stop("collision ahead")
        if fault == "after":
            plant.inject_fault(0, "motor driver overheated")
        assert plant.lifecycle_state is LifecycleState.INACTIVE
        with pytest.raises(LifecycleError):
            plant.write(_full_speed(plant))
        _coast(plant, 3.0)
        assert _largest_speed(plant) < REST_M_S
        state = plant.read()
        assert np.abs(state.joint_velocity).max() < REST_M_S / 0.01  # wheels too (r ≥ 1 cm)
        if fault != "none":
            assert state.health_reason[0] == "motor driver overheated"
        plant.clear_fault(0)  # re-arming a robot does not release the stop
        with pytest.raises(LifecycleError, match="emergency stop"):
            plant.activate()
    finally:
        plant.shutdown()
