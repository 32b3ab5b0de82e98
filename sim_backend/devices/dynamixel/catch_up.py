"""Closed forms of the emulated servo motor over many sub-steps with constant inputs.

Between two instructions nothing changes a servo's goals, so its motor follows the same
sub-step recurrence again and again. Where that recurrence is linear, ``n`` sub-steps have an
exact solution, which lets a servo that stayed silent for seconds answer as fast as one that
did not (a real servo answers within its Return Delay Time, however long the bus was idle):

- one state, ``ω ← a ω + c`` then ``θ ← θ + ω dt``: the velocity loop with a constant goal,
  the freewheeling shaft, PWM control and unsaturated current control
  (:func:`affine_velocity_jump`; :func:`ramp_velocity_jump` when ``a = 1``);
- two states, the position loop while it neither saturates at its speed limit nor is held
  by its acceleration limit: ``x ← A x`` for ``x = (θ − θ_goal, ω)``
  (:class:`PositionLoop`). The bound that shows it stays linear for every sub-step comes
  from the eigen-decomposition ``x_k = Σ_i v_i z_i λ_i^k`` with ``|λ_i| < 1``:
  ``|f·x_k| ≤ Σ_i |f·v_i| |z_i|`` for any linear read-out ``f`` of the state.

The results equal stepping one sub-step at a time up to floating-point rounding.
"""

from __future__ import annotations

import cmath
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "PositionLoop",
    "affine_velocity_jump",
    "position_loop",
    "prefix_length",
    "ramp_velocity_jump",
]


def affine_velocity_jump(
    omega_rad_s: float, fixed_rad_s: float, decay: float, n_steps: int, dt_s: float
) -> tuple[float, float]:
    """``n_steps`` of ``ω ← ω_f + (ω − ω_f)·decay``, ``θ ← θ + ω dt``.

    Args:
        omega_rad_s: Speed before the first sub-step.
        fixed_rad_s: The recurrence's fixed point ``ω_f``.
        decay: ``a``, in ``[0, 1)``.
        n_steps: Sub-steps.
        dt_s: Sub-step length.

    Returns:
        The speed after the last sub-step and the angle travelled.
    """
    offset = omega_rad_s - fixed_rad_s
    if decay == 0.0:
        return fixed_rad_s, dt_s * n_steps * fixed_rad_s
    # 1 − a^n through expm1: exact enough when a is close to 1 (slow decays).
    shortfall = -math.expm1(n_steps * math.log(decay))
    power = 1.0 - shortfall
    # Σ_{k=1..n} a^k = a (1 − a^n) / (1 − a)
    series = decay * shortfall / (1.0 - decay)
    return fixed_rad_s + offset * power, dt_s * (n_steps * fixed_rad_s + offset * series)


def ramp_velocity_jump(
    omega_rad_s: float, rate_rad_s: float, n_steps: int, dt_s: float
) -> tuple[float, float]:
    """``n_steps`` of ``ω ← ω + rate·dt``, ``θ ← θ + ω dt`` (constant torque, no friction).

    Returns:
        The speed after the last sub-step and the angle travelled.
    """
    increment = rate_rad_s * dt_s
    travelled = dt_s * (n_steps * omega_rad_s + increment * n_steps * (n_steps + 1) / 2.0)
    return omega_rad_s + n_steps * increment, travelled


@dataclass(frozen=True)
class PositionLoop:
    """The unsaturated position loop's sub-step map ``x ← A x``, ``x = (θ − θ_goal, ω)``.

    From ``ω* = −y/τ_p`` (``y = θ − θ_goal``), ``ω ← ω* + (ω − ω*)·d`` with
    ``d = e^(−dt/τ_v)``, then ``y ← y + ω dt``.

    Attributes:
        decay: ``d``.
        position_time_constant_s: ``τ_p``.
        lambdas: The two eigenvalues of ``A``.
        vectors: The eigenvectors, as ``((v1_y, v1_ω), (v2_y, v2_ω))``.
        inverse: Rows of the inverse of the eigenvector matrix.
    """

    decay: float
    position_time_constant_s: float
    lambdas: tuple[complex, complex]
    vectors: tuple[tuple[complex, complex], tuple[complex, complex]]
    inverse: tuple[tuple[complex, complex], tuple[complex, complex]]

    def coefficients(self, y: float, omega: float) -> tuple[complex, complex]:
        """The state in eigen-coordinates, ``z = V⁻¹ x``."""
        (p, q), (r, s) = self.inverse
        return p * y + q * omega, r * y + s * omega

    def bound(self, z: tuple[complex, complex], f_y: float, f_omega: float) -> float:
        """An upper bound of ``|f_y·y_k + f_ω·ω_k|`` over every sub-step ``k ≥ 0``."""
        total = 0.0
        for vector, coefficient in zip(self.vectors, z, strict=True):
            total += abs(f_y * vector[0] + f_omega * vector[1]) * abs(coefficient)
        return total

    def after(self, z: tuple[complex, complex], n_steps: int) -> tuple[float, float]:
        """The state ``(y, ω)`` after ``n_steps`` sub-steps."""
        y = 0j
        omega = 0j
        for vector, coefficient, eigenvalue in zip(self.vectors, z, self.lambdas, strict=True):
            term = coefficient * eigenvalue**n_steps
            y += vector[0] * term
            omega += vector[1] * term
        return y.real, omega.real


@functools.lru_cache(maxsize=32)
def position_loop(
    dt_s: float, velocity_time_constant_s: float, position_time_constant_s: float
) -> PositionLoop | None:
    """The position loop's map for these constants, or ``None`` if it has no usable closed form.

    ``None`` when the two eigenvalues (nearly) coincide, so the eigenvectors do not span the
    plane, or when the map is not strictly stable.
    """
    decay = math.exp(-dt_s / velocity_time_constant_s)
    gain = (1.0 - decay) / position_time_constant_s
    a11, a12 = 1.0 - dt_s * gain, dt_s * decay
    a21, a22 = -gain, decay
    half_trace = (a11 + a22) / 2.0
    root = cmath.sqrt(half_trace * half_trace - (a11 * a22 - a12 * a21))
    lambda1, lambda2 = half_trace + root, half_trace - root
    if max(abs(lambda1), abs(lambda2)) >= 1.0 or abs(lambda1 - lambda2) < 1e-9:
        return None
    v1 = (complex(a12), lambda1 - a11)
    v2 = (complex(a12), lambda2 - a11)
    determinant = v1[0] * v2[1] - v2[0] * v1[1]
    inverse = (
        (v2[1] / determinant, -v2[0] / determinant),
        (-v1[1] / determinant, v1[0] / determinant),
    )
    return PositionLoop(
        decay=decay,
        position_time_constant_s=position_time_constant_s,
        lambdas=(lambda1, lambda2),
        vectors=(v1, v2),
        inverse=inverse,
    )


def prefix_length(n_steps: int, holds_before: Callable[[int], bool]) -> int:
    """How many of the sub-steps ``0 … n_steps − 1`` start in a regime, by bisection.

    ``holds_before(k)`` must be true for a prefix, then false: a regime that, once left, is
    never re-entered.
    """
    low, high = 0, n_steps
    while low < high:
        middle = (low + high) // 2
        if holds_before(middle):
            low = middle + 1
        else:
            high = middle
    return low
