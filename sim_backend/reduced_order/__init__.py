r"""Vectorised reduced-order plant: differential-drive robots and planar point masses.

Every robot of the group lives in one set of numpy arrays per model; ``read``, ``write``
and ``advance`` loop over the two models and over physics steps, never over robots.

The package is organised by domain: :mod:`.plant` (the lifecycle hooks, ``read``,
``write``, ``advance`` and fault injection), :mod:`.group` (what both models share),
:mod:`.diff_drive` and :mod:`.point_mass` (each model, its compiled passes beside it in
:mod:`.diff_drive_kernels` and :mod:`.point_mass`), :mod:`.contacts` (footprint contacts)
and :mod:`.options`. The scheduled-fault option is parsed by :mod:`herdsman.sim_backend.faults`,
shared with the articulated plant.

The per-tick work is compiled (numba, no fastmath): each hook is one or a few passes that
fuse whole-array numpy passes with the same operations in the same order, so the state is
the same to the bit, and write into arrays kept between ticks (``read`` alone allocates:
the state it returns owns fresh arrays, which nothing the plant keeps aliases). The numpy
formulations are test oracles (``tests/sim_backend/reduced_order_reference.py``), which
``tests/sim_backend/test_reduced_order_fused.py`` compares with the plant over every
layout of the model groups. The yaw stays numpy's ``arctan2`` (its SIMD loop differs from
libm's ``atan2`` by an ulp on some angles, and is faster). A physics step of the diff
drives without effort commands is a few loops the compiler vectorises; with effort
commands, and for the point masses, a step stays numpy passes. The contact check is
compiled too (:mod:`herdsman.sim_backend.reduced_order.contacts`).

Models (per robot; ``dt`` is the physics step, ``τ`` the motor time constant,
``c`` = :data:`ROLLING_DAMPING_1_S`)
-------------------------------------------------------------------------------------------

**diff_drive** (joints ``wheel_left``, ``wheel_right``; wheel radius ``r``, track ``b``,
mass ``m``, yaw inertia ``I = m·R²/2`` of a uniform disc of the footprint radius ``R``)::

    body velocity      v = r (ω_R + ω_L) / 2            ω_z = r (ω_R − ω_L) / b
    VELOCITY (goal ω*) ω ← ω + (ω* − ω) (1 − e^(−dt/τ))          exact first-order lag
    EFFORT   (torque)  F = (τ_L + τ_R) / r                T_z = (τ_R − τ_L) b / (2 r)
                       dv/dt = F/m − c v                  dω_z/dt = T_z/I − c ω_z
                       ω_{L,R} ← ω_{L,R} + dt (dv/dt ∓ (b/2) dω_z/dt) / r
    DISABLED / fault   ω ← ω e^(−dt/τ)             torque off: friction stops the wheel
    pose (exact arc)   φ = ω_z dt,   s = sinc(φ/2) = sin(φ/2)/(φ/2)
                       x += v dt s cos(ψ + φ/2),   y += v dt s sin(ψ + φ/2),   ψ += φ

**point_mass** (joints ``drive_x``, ``drive_y`` = world-frame components of the drive)::

    VELOCITY (goal u*) u ← u + (u* − u) (1 − e^(−dt/τ))       per world component
    EFFORT   (force F) u ← u + dt (F/m − c u)
    DISABLED / fault   u ← u e^(−dt/τ)
    position           p += u dt
    heading            once per advance, ψ turns toward atan2(u_y, u_x) by at most
                       max_turn_rate · elapsed while |u| > HEADING_MIN_SPEED_M_S (the
                       heading does not act on the motion of a point mass)

Each joint follows its own mode; a robot whose two joints are in different modes mixes the
two rules (the effort wheel's acceleration is computed with the other wheel's torque taken
as zero). Effort is applied without lag: the motor time constant is the velocity loop's.

Order of the mobility limits (after the actuator update and the optional noise, every
physics step; ``v₀`` is the previous step's forward speed / velocity vector)::

    1. yaw rate      |ω_z| ≤ max_turn_rate_rad_s             (diff drive)
    2. speed         |v| ≤ max_speed_m_s                      (vector norm for point masses)
    3. acceleration  |v − v₀| ≤ max_accel_m_s2 · dt           (vector norm for point masses)
    4. diff drive: the wheel speeds are those of the limited (v, ω_z),
       ω_L = (v − ω_z b/2)/r,  ω_R = (v + ω_z b/2)/r, so wheels and body always agree.

Step 3 moves the velocity toward ``v₀``, which already satisfies step 2, so both hold
after it. The limits bind every mode: a faulted or disabled robot coasting through the
motor lag decelerates at most at ``max_accel_m_s2``.

Time and integration
--------------------

``advance(until_s)`` takes fixed steps of ``physics_step_s`` from the current plant time;
when ``until_s`` is not a whole number of steps away (within a relative 1e-9, so
``k·0.01 − (k−1)·0.01`` still counts as two 5 ms steps) the last step is shorter, and plant
time is set to ``until_s`` exactly, so it never drifts. Velocities are updated first and
the pose then follows the new velocity over the step (semi-implicit Euler; exact arcs for
the diff drive). Headings are kept as unit vectors (cos ψ, sin ψ): a rotation per step
needs no angle wrapping, and yaw is computed in ``read``. The diff drive's state is its
body velocity (v, ω_z): both wheels of a robot share one time constant, so the lag on the
wheel speeds is the same lag on (v, ω_z), and the wheels follow from it.

What the state reports
----------------------

* ``position_world_m``: x, y integrated; z stays at its initial value on a flat course, and
  is the ground's height under the robot on a course with elevation (below); roll = pitch =
  0 (the body is not tilted with the ground); yaw wrapped to (−π, π].
* ``velocity_world_m_s``: the body velocity in the world frame; angular z = yaw rate.
* ``joint_position``: wheel angle (rad, integrated) for a wheel; world x or y (m) for a
  point-mass drive joint. ``joint_velocity``: wheel speed (rad/s) / drive velocity (m/s).
* ``joint_effort``: in EFFORT mode the commanded torque (N·m) / force (N); in VELOCITY mode
  the inverse-dynamics estimate of what the velocity loop had to deliver in the last
  physics step (``m (dv/dt + c v)``, split over the wheels with the yaw torque); 0 when
  DISABLED or faulted.
* ``contact_pairs``: pairs whose footprints overlap after the last ``advance`` (see
  :mod:`herdsman.sim_backend.reduced_order.contacts`). This is a reduced-order plant:
  there is **no collision response**, robots pass through each other; contacts are
  reported and counted only.

A course with elevation (``PlantSetup.terrain``)
-------------------------------------------------

The ground is the course's height grid (:mod:`herdsman.sim_backend.terrain`, the same one
the MuJoCo plant builds its height field from): heights h(x, y), slopes ∇h. The plant keeps
its horizontal kinematics (road grades are small: cos θ ≥ 0.99 up to 14 %, so v is both the
speed along the ground and its horizontal projection) and adds gravity's pull along the
ground::

    diff drive   sin θ = t / √(1 + t²),  t = ∇h · (cos ψ, sin ψ)    (θ > 0 uphill)
                 EFFORT:   dv/dt = F/m − c v − g sin θ
    point mass   EFFORT:   du/dt = F/m − c u − g ∇h / √(1 + |∇h|²)
    z            the ground's height h(x, y), after every advance

In VELOCITY mode the velocity loop holds its goal on the slope too: the drive supplies the
gravity term, and ``joint_effort`` reports it (the inverse-dynamics estimate gains
``m g sin θ``, split over the wheels as ``(m r / 2) g sin θ``, or ``m g ∇h_k / √(1 + |∇h|²)``
on a point mass's drive k). DISABLED drives brake as on the level. ``g`` is
:data:`~herdsman.sim_backend.reduced_order.options.GRAVITY_M_S2`. Without a terrain, or with
a level one, none of this runs: a flat course gives the same state to the bit.

Options (``PlantSetup.options``)
--------------------------------

The options are :class:`~herdsman.config.backends.SimOptions`:

* ``velocity_noise_std_m_s`` (float ≥ 0, default 0): actuator noise. Every physics step,
  each wheel's rim speed (diff drive) or each world velocity component (point mass) gets
  an independent zero-mean Gaussian perturbation of this standard deviation, drawn from
  ``np.random.default_rng(setup.seed)`` before the limits are applied.

An unknown key or a value out of range raises :class:`~herdsman.controller.hal.SpecError`
(a team file's options are checked when it is loaded). The setup's scheduled faults
(``PlantSetup.scheduled_faults``) each fire at the first physics-step boundary at or after
their time, so dry runs can demonstrate fault isolation.
"""

from herdsman.sim_backend.reduced_order.diff_drive import half_angle_terms
from herdsman.sim_backend.reduced_order.group import heading_yaw_rad
from herdsman.sim_backend.reduced_order.options import (
    HEADING_MIN_SPEED_M_S,
    ROLLING_DAMPING_1_S,
)
from herdsman.sim_backend.reduced_order.plant import ReducedOrderPlant

__all__ = [
    "HEADING_MIN_SPEED_M_S",
    "ROLLING_DAMPING_1_S",
    "ReducedOrderPlant",
    "half_angle_terms",
    "heading_yaw_rad",
]
