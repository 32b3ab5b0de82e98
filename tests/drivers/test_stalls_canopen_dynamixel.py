"""A stalled control loop, at every phase, on CANopen drives and Dynamixel servos.

The plant's loop is read → compute → write → advance. Each phase is stalled once for
:data:`STALL_S` (five times ``[hardware] watchdog_s`` = 0.1 s), on the emulated clock:

* ``read`` / ``write``: inside the bus call, after the plant took its time sample (the
  device clock runs on while the driver is frozen; the driver's ``now_s`` is stale);
* ``compute``: between the read and the write (where navigation runs);
* ``advance``: the wait for the next cycle overruns.

The devices really react (CiA 402 drives: RPDO timeout EMCY 0x8250 and quick stop;
Dynamixel: Bus Watchdog trip, goals refused). What each driver's module docstring
documents for every phase: it recognises the gap as its own, re-enables (CANopen: the next
RPDO's "enable operation", transition 16; Dynamixel: clear and re-arm the Bus Watchdog
before the next goal), no robot is faulted, and the robots drive on. The Dynamixel servos
are the project's emulator (dynamixel_sdk is a client, there is no independent device);
the CANopen stalls run against an independent double too, in
``tests/drivers/canopen/test_scenarios.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from herdsman.controller.hal.types import Health
from herdsman.sim_backend.emulated_hardware import EmulatedHardwarePlant
from tests.drivers import hil
from tests.drivers.canopen import test_hil_canopen as canopen_hil

STALL_S = 0.5
PHASES = ("read", "compute", "write", "advance")


def _dynamixel() -> EmulatedHardwarePlant:
    made = hil.emulated_team().create_plant()
    assert isinstance(made, EmulatedHardwarePlant)
    return made


def _canopen() -> EmulatedHardwarePlant:
    return canopen_hil._plant()


FAMILIES: dict[str, tuple[Callable[[], EmulatedHardwarePlant], float, float]] = {
    # plant, cycle period (s), wheel speed (rad/s)
    "dynamixel": (_dynamixel, 0.02, 3.0),
    "canopen": (_canopen, 0.01, 4.0),
}


@pytest.fixture(params=sorted(FAMILIES))
def family(request: pytest.FixtureRequest) -> Iterator[tuple[str, EmulatedHardwarePlant]]:
    make, _, _ = FAMILIES[request.param]
    plant = make()
    plant.configure()
    plant.activate()
    try:
        yield str(request.param), plant
    finally:
        plant.shutdown()


def _stall_inside(plant: EmulatedHardwarePlant, method: str) -> None:
    """The next ``bus.<method>`` call first lets the emulated clock run ``STALL_S`` on."""
    bus: Any = plant.buses[0]
    original = getattr(bus, method)

    def frozen(*args: Any) -> Any:
        plant.time.advance(plant.time.now_s() + STALL_S)
        setattr(bus, method, original)
        return original(*args)

    setattr(bus, method, frozen)


def _run(
    plant: EmulatedHardwarePlant, seconds: float, period_s: float, wheel_rad_s: float, stall: str
) -> list[Any]:
    """The plant loop for ``seconds``; its first cycle stalls in phase ``stall``."""
    states = []
    for k in range(round(seconds / period_s)):
        stalling = stall if k == 0 else ""
        if stalling == "read":
            _stall_inside(plant, "read")
        states.append(plant.read())
        if stalling == "compute":
            plant.time.advance(plant.time.now_s() + STALL_S)
        if stalling == "write":
            _stall_inside(plant, "write")
        plant.write(hil.forward(plant, wheel_rad_s))
        if stalling == "advance":
            plant.advance(plant.time.now_s() + STALL_S)
        plant.advance(plant.time.now_s() + period_s)
    states.append(plant.read())
    return states


@pytest.mark.parametrize("phase", PHASES)
def test_a_stall_at_any_phase_is_recovered_without_faulting_any_robot(
    family: tuple[str, EmulatedHardwarePlant], phase: str
) -> None:
    name, plant = family
    _, period_s, wheel_rad_s = FAMILIES[name]
    _run(plant, 0.3, period_s, wheel_rad_s, "")
    states = _run(plant, 0.6, period_s, wheel_rad_s, phase)
    # The devices did react to the stall …
    if name == "canopen":
        emulator = plant.emulated_buses["can"]
        assert [emulator.node(k).rpdo_deadline_trips for k in range(1, 5)] == [1] * 4  # type: ignore[attr-defined]
    # … and no robot was faulted: the driver re-enabled them by itself.
    faulted = [(s.time_s, s.health_reason) for s in states if np.any(s.health == Health.FAULT)]
    assert not faulted, faulted[:3]
    assert plant.buses[0].watchdog_rearms == 1  # type: ignore[attr-defined]
    end = states[-1]
    assert np.all(end.health == Health.OK)
    np.testing.assert_allclose(end.joint_velocity, wheel_rad_s, rtol=0.03)
    if name == "dynamixel":
        chain = plant.chains["chain"]
        assert not any(chain.servo(k).watchdog_tripped for k in range(1, 7))
