"""The MuJoCo bicycle against the Whipple benchmark's linear stability analysis.

Reference: J. P. Meijaard, J. M. Papadopoulos, A. Ruina, A. L. Schwab (2007), "Linearized
dynamics equations for the balance and steer of a bicycle: a benchmark and review", Proc.
R. Soc. A 463:1955-1982. For its benchmark bicycle (Table 1, ``[benchmark]`` in
config/data/bicycles.toml) the paper prints the coefficient matrices of the linearised
equations M q̈ + v C1 q̇ + (g K0 + v² K2) q = 0, q = (roll φ, steer δ) (section 4, eq. 4.1
and the numbers below), and the speeds where the riderless bicycle with its rigid rider
becomes self-stable: weave speed v_w ≈ 4.292 m/s, capsize speed v_c ≈ 6.024 m/s.

The test builds the benchmark bicycle from its fragment with the plant's own MJCF writer
(the integrator, cone and solver the plant gives a bicycle, at a 1 ms step), kicks it with
a small roll rate while it rolls at speed v, and identifies its lean-and-steer eigenvalues
from the simulated motion (a least-squares second-order vector autoregression on (φ, δ)
sampled every 10 ms). Those must match the eigenvalues of the published linear model: the
MuJoCo model with rolling, non-slipping ellipsoid wheels is the Whipple bicycle.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from herdsman.controller.hal.types import FloatArray
from herdsman.sim_backend.articulated_mjcf import PhysicsOptions, group_mjcf
from herdsman.sim_backend.articulated_model import explicit_damping_is_accurate
from herdsman.sim_backend.characters.bicycle import Bicycle, bicycle_fragment
from herdsman.sim_backend.characters.bicycle_parameters import load_bicycle

GRAVITY = 9.81
# Meijaard et al. (2007), section 4: the benchmark's coefficient matrices.
M = np.array([[80.81722, 2.31941332208709], [2.31941332208709, 0.29784188199686]])
C1 = np.array([[0.0, 33.86641391492494], [-0.85035641456978, 1.68540397397560]])
K0 = np.array([[-80.95, -2.59951685249872], [-2.59951685249872, -0.80329488458618]])
K2 = np.array([[0.0, 76.59734589573222], [0.0, 2.65431523794604]])
WEAVE_SPEED_M_S = 4.292  # Meijaard et al. (2007), section 4
CAPSIZE_SPEED_M_S = 6.024

SAMPLE_S = 0.01
STEP_S = 0.001


def linear_eigenvalues(speed_m_s: float) -> FloatArray:
    """Eigenvalues (1/s) of the benchmark's linearised lean-and-steer dynamics at a speed."""
    stiffness = np.linalg.solve(M, GRAVITY * K0 + speed_m_s**2 * K2)
    damping = np.linalg.solve(M, speed_m_s * C1)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-stiffness, -damping]])
    return np.linalg.eigvals(a)


def weave(eigenvalues: FloatArray) -> complex:
    """The oscillatory (weave) eigenvalue with positive imaginary part."""
    oscillatory = [value for value in eigenvalues if value.imag > 1e-3]
    assert len(oscillatory) == 1, eigenvalues
    return complex(oscillatory[0])


def capsize(eigenvalues: FloatArray) -> float:
    """The slowest real eigenvalue (the capsize mode above the weave speed)."""
    real = [value.real for value in eigenvalues if abs(value.imag) < 1e-6]
    return float(min(real, key=abs))


def simulate(speed_m_s: float, *, duration_s: float, roll_rate_rad_s: float) -> FloatArray:
    """(K, 2) roll and steer of the benchmark bicycle every 10 ms after a roll-rate kick."""
    fragment = bicycle_fragment(
        load_bicycle("benchmark"),
        None,
        prefix="b/",
        position_world_m=np.zeros(3),
        yaw_rad=0.0,
        speed_m_s=speed_m_s,
        crank_angle_rad=0.0,
        effort_limits={"steer": 50.0},
    )
    # As the plant integrates a group of bicycles: explicit damping (Euler) when the
    # character allows it (Bicycle.explicit_damping); the benchmark has no damping at all.
    model = mujoco.MjModel.from_xml_string(
        group_mjcf(
            [fragment],
            PhysicsOptions(timestep_s=STEP_S, explicit_damping=Bicycle.explicit_damping),
        )
    )
    assert explicit_damping_is_accurate(model)
    data = mujoco.MjData(model)
    for name, value in fragment.initial_qvel.items():
        joint, _, component = name.partition(":")
        dof = model.jnt_dofadr[model.joint(joint).id] + (int(component) if component else 0)
        data.qvel[dof] = value
    root_dof = model.jnt_dofadr[model.joint("b/root").id]
    # Roll about the ground line through the contacts: the hub moves sideways by −φ̇ r.
    data.qvel[root_dof + 3] = roll_rate_rad_s
    data.qvel[root_dof + 1] = -roll_rate_rad_s * load_bicycle("benchmark").rear_wheel_radius_m
    root = model.body("b/root").id
    steer = model.jnt_qposadr[model.joint("b/steer").id]
    per_sample = round(SAMPLE_S / STEP_S)
    samples = []
    for _ in range(round(duration_s / SAMPLE_S)):
        mujoco.mj_step(model, data, nstep=per_sample)
        w, x, y, z = data.xquat[root]
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        samples.append((roll, data.qpos[steer]))
    return np.array(samples)


def identified_eigenvalues(speed_m_s: float) -> FloatArray:
    """Lean-and-steer eigenvalues (1/s) identified from a simulated small kick."""
    x = simulate(speed_m_s, duration_s=6.0, roll_rate_rad_s=0.1)
    regressors = np.hstack([x[1:-1], x[:-2]])
    coefficients, *_ = np.linalg.lstsq(regressors, x[2:], rcond=None)
    companion = np.zeros((4, 4))
    companion[:2, :] = coefficients.T
    companion[2:, :2] = np.eye(2)
    return np.log(np.linalg.eigvals(companion).astype(complex)) / SAMPLE_S


def test_published_matrices_give_the_published_speed_band() -> None:
    # The reference itself: the weave pair crosses into the left half-plane at v_w and
    # the capsize eigenvalue into the right one at v_c.
    assert weave(linear_eigenvalues(WEAVE_SPEED_M_S - 0.01)).real > 0.0
    assert weave(linear_eigenvalues(WEAVE_SPEED_M_S + 0.01)).real < 0.0
    assert capsize(linear_eigenvalues(CAPSIZE_SPEED_M_S - 0.01)) < 0.0
    assert capsize(linear_eigenvalues(CAPSIZE_SPEED_M_S + 0.01)) > 0.0


@pytest.mark.parametrize("speed_m_s", [4.6, 5.0, 5.5, 7.0])
def test_weave_and_capsize_eigenvalues_match_the_linear_analysis(speed_m_s: float) -> None:
    # Measured: weave within 1 % in frequency and 0.07 1/s in growth rate from 4.6 to
    # 7 m/s, capsize within 8 % (0.01 1/s above 5 m/s). Below the weave speed the weave
    # grows at about half the linear rate (0.20 against 0.41 1/s at 4 m/s); its onset
    # speed is still right, see the next test.
    expected = linear_eigenvalues(speed_m_s)
    found = identified_eigenvalues(speed_m_s)
    expected_weave, found_weave = weave(expected), weave(found)
    assert found_weave.imag == pytest.approx(expected_weave.imag, rel=0.03)
    assert found_weave.real == pytest.approx(expected_weave.real, abs=0.1)
    assert capsize(found) == pytest.approx(capsize(expected), rel=0.1, abs=0.01)


def test_self_stable_between_the_published_weave_and_capsize_speeds() -> None:
    # Each speed is found by interpolating the identified eigenvalue across a 0.4 m/s
    # bracket; measured: weave speed 4.28, capsize speed 6.02 m/s (published 4.29, 6.02).
    low, high = 4.1, 4.5
    weave_low, weave_high = (weave(identified_eigenvalues(v)).real for v in (low, high))
    assert weave_low > 0.0 > weave_high
    weave_speed = low + (high - low) * weave_low / (weave_low - weave_high)
    assert weave_speed == pytest.approx(WEAVE_SPEED_M_S, abs=0.06)
    low, high = 5.8, 6.2
    capsize_low, capsize_high = (capsize(identified_eigenvalues(v)) for v in (low, high))
    assert capsize_low < 0.0 < capsize_high
    capsize_speed = low + (high - low) * (-capsize_low) / (capsize_high - capsize_low)
    assert capsize_speed == pytest.approx(CAPSIZE_SPEED_M_S, abs=0.06)


def test_roll_perturbation_decays_inside_the_band() -> None:
    roll = simulate(5.0, duration_s=6.0, roll_rate_rad_s=0.5)[:, 0]
    assert np.abs(roll).max() < 0.15
    assert np.abs(roll[-100:]).max() < 0.5 * np.abs(roll[:100]).max()


@pytest.mark.parametrize("speed_m_s", [2.0, 3.0])
def test_falls_well_below_the_weave_speed(speed_m_s: float) -> None:
    roll = simulate(speed_m_s, duration_s=4.0, roll_rate_rad_s=0.5)[:, 0]
    assert np.abs(roll).max() > 1.0
