"""Simulation level of detail: a few robots articulated, the rest as reduced stand-ins.

Brogan & Hodgins (2002, "Simulation level of detail for multiagent control") run the
characters near what the viewer looks at as full dynamic simulations and the others as
simplified models that answer the same navigation with the same lag, so a group of
thousands costs little more than its few articulated members. Backend ``"mujoco_lod"``
(:class:`LevelOfDetailPlant`) does that for the MuJoCo characters:

* **Who is articulated** (:mod:`.selection`): every ``review_period_s``, the robots
  nearest the point of interest (a fixed point, the robot nearest the group's centre, or
  where the operator puts it: :meth:`LevelOfDetailPlant.set_point_of_interest`), at most
  ``articulated_robots`` of them within ``articulated_radius_m``, with a hysteresis so
  robots near the boundary do not switch back and forth. A stand-in whose footprint
  overlaps another robot that will be articulated waits for a later review (it would
  enter the physics interpenetrating).
* **The articulated robots** are one :class:`~herdsman.sim_backend.articulated.ArticulatedPlant`
  of just them, compiled anew whenever the set changes. A robot that stays carries its
  whole MuJoCo state into the new model (:mod:`herdsman.sim_backend.articulated_transfer`:
  joints, actuator filters, solver warm start), so it goes on exactly as it was; only the
  contact solver's shared state starts afresh.
* **A robot that switches to articulated** starts where its stand-in is, facing its
  heading, moving at its velocity, with its balance state re-initialised safely: upright,
  joints at rest, a hopper about to land, a bicycle rolling straight at its speed; the
  locomotion starts that robot's memory afresh
  (:class:`~herdsman.controller.locomotion.level_of_detail.LevelOfDetailLocomotion`).
* **A robot that switches to its stand-in** (:mod:`.stand_in`) continues from its
  articulated position, heading of motion and horizontal speed, and follows the desired
  velocity with its model's measured speed and heading lags and its mobility limits.
  Its state reports that motion at its model's standing height above the ground,
  upright (a bicycle leans into a turn as in a steady turn, tan φ = −v ω / g), its joints
  where the articulated model left them (at rest for a robot that never was), and its
  rolling joints (unbounded travel: a bicycle's crank) turning with its speed as the
  articulated model's do. Its efforts are zero: a stand-in has no legs to push.

What carries across a switch exactly: the horizontal position, and for a stand-in the
horizontal velocity. What does not: the height (a stand-in stands at its model's rest
height; a hopper mid-hop is within a hop's height of it), the attitude, the joints of a
robot entering articulated (at rest), and a bicycle entering articulated rolls along its
heading (a velocity off its heading loses that component).

Faults: a robot faulted while articulated (a fall, unstable physics, an injected fault)
stays in the physics where it lies while it is near the point of interest, then leaves it
and lies as it fell (its last height and attitude); a faulted stand-in brakes to a stop;
a faulted robot is never made articulated. Scheduled faults
fire at the first ``advance`` that reaches their time. Contacts: MuJoCo's between
articulated robots (they push each other); footprint overlaps that involve a stand-in
are reported and counted (stand-ins pass through each other, as the reduced-order
plant's robots do). The MuJoCo options apply to the articulated robots; the start noise
is applied to every robot once; gusts (``disturbance_force_std_n``) push articulated
robots only.
"""

from herdsman.sim_backend.level_of_detail.plant import LevelOfDetailPlant
from herdsman.sim_backend.level_of_detail.stand_in import LAGS_S, StandIns

__all__ = ["LAGS_S", "LevelOfDetailPlant", "StandIns"]
