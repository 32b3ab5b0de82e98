"""The joint controller of the paper's Figure 3: PD from joint targets to efforts, with limits.

Every character (hopper, bicycle rider, …) turns its locomotion's desired joint positions
into joint efforts with the same law, per joint ``j``::

    τ_j = clip(k_j (q*_j − q_j) + b_j (q̇*_j − q̇_j) + τff_j,  −τmax_j, +τmax_j)

with ``k`` the stiffness (N·m/rad for a revolute joint, N/m for a prismatic one), ``b`` the
damping (N·m·s/rad or N·s/m), ``q̇*`` the target velocity (0 when not given), ``τff`` an
optional feedforward effort and ``τmax`` the effort limit (N·m or N).

Everything is vectorised over joints: one call serves every joint of every robot of a
model. A joint whose inputs are not all finite gets **zero effort** (a released joint is
safer than a joint driven by garbage); the other joints are unaffected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import FloatArray

__all__ = ["JointGains", "pd_efforts"]


@dataclass(frozen=True, kw_only=True)
class JointGains:
    """PD gains and effort limits of a set of joints.

    All three arrays are converted to float64 and must have the same shape (J,). Gains must
    be finite and ≥ 0, limits finite and ≥ 0 (a limit of 0 releases the joint).

    Attributes:
        stiffness: (J,) position gain, N·m/rad (revolute) or N/m (prismatic).
        damping: (J,) velocity gain, N·m·s/rad (revolute) or N·s/m (prismatic).
        effort_limit: (J,) largest effort magnitude, N·m or N.

    Raises:
        ValueError: shapes differ, or a value is negative or not finite.
    """

    stiffness: FloatArray
    damping: FloatArray
    effort_limit: FloatArray

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("stiffness", "damping", "effort_limit"):
            array = np.array(getattr(self, name), dtype=np.float64, ndmin=1)
            if array.ndim != 1:
                raise ValueError(f"JointGains.{name} must be one-dimensional, got {array.shape}")
            if not np.all(np.isfinite(array) & (array >= 0.0)):
                raise ValueError(f"JointGains.{name} must be finite and ≥ 0, got {array}")
            array.setflags(write=False)
            arrays[name] = array
        shapes = {array.shape for array in arrays.values()}
        if len(shapes) != 1:
            raise ValueError(
                "JointGains arrays must have the same shape, got "
                + ", ".join(f"{name} {array.shape}" for name, array in arrays.items())
            )
        for name, array in arrays.items():
            object.__setattr__(self, name, array)

    @property
    def n_joints(self) -> int:
        """Number of joints J."""
        return int(self.stiffness.shape[0])

    @classmethod
    def uniform(
        cls, n_joints: int, *, stiffness: float, damping: float, effort_limit: float
    ) -> JointGains:
        """The same gains and limit on ``n_joints`` joints."""
        return cls(
            stiffness=np.full(n_joints, stiffness),
            damping=np.full(n_joints, damping),
            effort_limit=np.full(n_joints, effort_limit),
        )


def _finite(value: FloatArray) -> npt.NDArray[np.bool_]:
    finite: npt.NDArray[np.bool_] = np.isfinite(value)
    return finite


def pd_efforts(
    gains: JointGains,
    *,
    target_position: npt.ArrayLike,
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    target_velocity: npt.ArrayLike | None = None,
    feedforward_effort: npt.ArrayLike | None = None,
) -> FloatArray:
    """Efforts that remove each joint's position and velocity error, within its limit.

    Args:
        gains: Stiffness, damping and effort limit of the J joints.
        target_position: (J,) desired positions q* (rad or m).
        position: (J,) measured positions q (rad or m).
        velocity: (J,) measured velocities q̇ (rad/s or m/s).
        target_velocity: (J,) desired velocities q̇* (rad/s or m/s); 0 if omitted.
        feedforward_effort: (J,) effort added before clipping (N·m or N); 0 if omitted.

    Returns:
        (J,) efforts in [−limit, +limit]; 0 on every joint with a non-finite input.

    Raises:
        ValueError: an input does not have the gains' shape (J,).

    Example:
        >>> gains = JointGains.uniform(2, stiffness=100.0, damping=10.0, effort_limit=5.0)
        >>> pd_efforts(gains, target_position=[0.01, 1.0], position=[0.0, 0.0],
        ...            velocity=[0.0, 0.0]).tolist()
        [1.0, 5.0]
    """
    shape = gains.stiffness.shape
    q_target = np.asarray(target_position, dtype=np.float64)
    q = np.asarray(position, dtype=np.float64)
    dq = np.asarray(velocity, dtype=np.float64)
    inputs = {"target_position": q_target, "position": q, "velocity": dq}
    if target_velocity is not None:
        inputs["target_velocity"] = np.asarray(target_velocity, dtype=np.float64)
    if feedforward_effort is not None:
        inputs["feedforward_effort"] = np.asarray(feedforward_effort, dtype=np.float64)
    for name, array in inputs.items():
        if array.shape != shape:
            raise ValueError(f"pd_efforts: {name} has shape {array.shape}, expected {shape}")
    ok = _finite(q_target) & _finite(q) & _finite(dq)
    velocity_error = -dq
    if target_velocity is not None:
        dq_target = inputs["target_velocity"]
        ok &= _finite(dq_target)
        velocity_error = dq_target - dq
    with np.errstate(invalid="ignore", over="ignore"):
        effort = gains.stiffness * (q_target - q) + gains.damping * velocity_error
        if feedforward_effort is not None:
            feedforward = inputs["feedforward_effort"]
            ok &= _finite(feedforward)
            effort = effort + feedforward
    # inf − inf inside the sum is NaN even when every input was finite: screened here too.
    ok &= _finite(effort)
    limit = gains.effort_limit
    clipped: FloatArray = np.where(ok, np.clip(np.where(ok, effort, 0.0), -limit, limit), 0.0)
    return clipped
