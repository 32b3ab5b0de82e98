"""Navigation: from the group's state and the course to one desired velocity per robot.

* :mod:`~herdsman.controller.navigation.path` — the course's centre line (centripetal Catmull-Rom,
  arc-length parametrised) and batched projection of robots onto it.
* :mod:`~herdsman.controller.navigation.path_following` — the path-following term (look-ahead
  target, edges, braking at the end of an open path).
* :mod:`~herdsman.controller.navigation.terms` — the interface further terms (herding, obstacles,
  neighbour-velocity matching) implement.
* :mod:`~herdsman.controller.navigation.herding` — herding with the visible neighbours (the paper's
  eq. 3–5) and velocity matching, as terms.
* :mod:`~herdsman.controller.navigation.limits` — per-robot mobility clamps.
* :mod:`~herdsman.controller.navigation.controller` — the controller that combines the terms.

Everything is vectorised over the group: arrays of shape (N, …). For large groups the
heaviest passes over robots are split over the machine's cores where that measures faster
(:func:`set_threads`, or the environment variable ``HERDSMAN_THREADS``); the results are
the same either way.
"""

from herdsman.controller.navigation._split import (
    THREADS_ENVIRONMENT_VARIABLE,
    requested_threads,
    set_threads,
    split_threads,
)
from herdsman.controller.navigation.controller import (
    BRAKING_ACCEL_FRACTION,
    NavigationController,
    NavigationParameters,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import (
    HerdingParameters,
    HerdingTerm,
    VelocityMatchingTerm,
    herding_terms,
)
from herdsman.controller.navigation.limits import clamp_to_mobility
from herdsman.controller.navigation.obstacle_shapes import (
    Circle,
    MovingObstacle,
    Obstacles,
    OperatedCharacter,
    Polygon,
)
from herdsman.controller.navigation.obstacles import AvoidanceParameters, ObstacleTerm
from herdsman.controller.navigation.path import CatmullRomPath, PathProjection
from herdsman.controller.navigation.path_following import PathFollowing, PathTarget
from herdsman.controller.navigation.terms import NavigationContext, NavigationTerm, TermOutput

__all__ = [
    "BRAKING_ACCEL_FRACTION",
    "THREADS_ENVIRONMENT_VARIABLE",
    "AvoidanceParameters",
    "CatmullRomPath",
    "Circle",
    "DesiredVelocity",
    "HerdingParameters",
    "HerdingTerm",
    "MovingObstacle",
    "NavigationContext",
    "NavigationController",
    "NavigationParameters",
    "NavigationTerm",
    "ObstacleTerm",
    "Obstacles",
    "OperatedCharacter",
    "PathFollowing",
    "PathProjection",
    "PathTarget",
    "Polygon",
    "TermOutput",
    "VelocityMatchingTerm",
    "clamp_to_mobility",
    "herding_terms",
    "requested_threads",
    "set_threads",
    "split_threads",
]
