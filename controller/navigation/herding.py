r"""Herding: keep a spacing D from the visible neighbours (the paper's eq. 3–5), as terms.

Two navigation terms (:class:`~herdsman.controller.navigation.terms.NavigationTerm`) share one
neighbour search per update:

* :class:`HerdingTerm` — the paper's herding: a *herding position* from the visible
  neighbours (eq. 3), a heading toward it by the PD law of eq. 4–5, and a speed from the
  nominal speed and the position error.
* :class:`VelocityMatchingTerm` — alignment: head the way the visible neighbours go.

Everything is computed for the whole group at once over the ``k = n_neighbours`` nearest
visible neighbours of each robot, by compiled loops over robots
(``_herding_kernels``); no Python loop over robots.

Visibility
----------
Each robot sees up to ``n_neighbours`` others within ``view_radius_m`` and within a forward
field of view of ``fov_deg`` centred on its heading
(:func:`~herdsman.controller.navigation.neighbours.find_neighbours`). With ``same_group_only`` (the
default) it herds only with robots of its own group: one neighbour search per group with
at least two active robots (a loop over groups, not robots); robots of other groups are
bodies in the way, for the obstacle term. Robots that are not active (faulted) are no herd
mates: they neither herd nor count as anyone's neighbour, so a stopped robot does not hold
its group back.

Of those, a neighbour standing *behind* a nearer one is hidden and left out
(:func:`hidden_neighbours`): j is hidden from A when another neighbour i stands inside the
circle whose diameter is A–j (the Gabriel-graph test: the angle at i of the triangle A, i,
j is obtuse). That is the paper's "visible" taken literally, and it matters: the k nearest
robots of one at the edge of a group include second-ring robots farther than D, whose
pull toward the group is not balanced from outside, so the group contracts. Measured on
the reduced-order plant (30 diff-drive robots, s_bend, D = 2 m, 6 neighbours, mean
nearest-neighbour distance after 30 s), the group settled at 0.64 D with the plain mean of
eq. 3's points, 0.71 D with inverse-distance weights, and 0.88 D with inverse-distance
weights and hidden neighbours left out (0.79 D with no herding at all; 0.94 D on a closed
twisting loop over 120 s). The nearest neighbour is never hidden.

Desired position relative to the neighbours (eq. 3)
---------------------------------------------------
For robot A at ``x_A`` and each visible neighbour i at ``x_i``, distance ``d_i``, the paper
places a desired position at distance D from i on the line through i and A, on A's side::

    p_i = x_i + D · u_i,        u_i = (x_A − x_i) / d_i

so ``|p_i − x_i| = D``: standing at ``p_i``, A would be exactly D from i. The points are
combined with inverse-distance weights::

    h = Σ_i w_i p_i / Σ_i w_i,  w_i = 1 / max(d_i, ε),  ε = WEIGHT_DISTANCE_FLOOR_FRACTION · D

Why inverse distance rather than the plain mean: near neighbours dominate, and they are
the ones that set the spacing and risk contact. A robot squeezed between a neighbour at
``d₁ < D`` and one at ``d₂`` on a line moves away from the near one by
``D (d₂ − d₁) / (d₁ + d₂)`` — the plain mean's ``(d₂ − d₁) / 2`` when ``d₁ + d₂ = 2D``,
and more when the pair is crowded. A robot whose neighbours all stand at D (a hexagonal
lattice) has ``h = x_A``: a lattice of spacing D is an equilibrium for any weighting.
One neighbour gives ``h = p_1``. ``ε`` only keeps a coincident neighbour's weight finite.

Coincident robots
-----------------
Where ``d_i`` is below :data:`~herdsman.controller.navigation.desired.MIN_VECTOR_NORM` the line
through i and A is undefined. A rule that is deterministic and permutation-equivariant
cannot separate an exactly coincident pair: swapping the two leaves the state unchanged,
so such a rule gives both the same desired position. The tie is broken by index: ``u_i`` is
``±n_A``, the path's left normal at A's projection, ``+`` when A's index is larger than
i's. The pair then separates across the path (A to one side of i, i to the other), the
rule is invariant under rotating and translating the scene, and only exactly coincident
robots depend on their order.

Desired velocity: the PD law (eq. 4–5)
--------------------------------------
With the robot's velocity ``v = (ẋ, ẏ)``, the position error ``e = h − x_A`` and its rate
``ė``, the herding direction is (:func:`herd_direction_xy`)::

    herd_yaw = atan2(ẏ + k_p e_y + k_d ė_y,  ẋ + k_p e_x + k_d ė_x)

with ``k_p`` in 1/s (``kp_per_s``) and ``k_d`` dimensionless (``kd``), so the bracket is a
velocity. The error rate is taken as the herding position's velocity when the neighbours
translate, minus the robot's own::

    ė = Σ_i w_i v_i / Σ_i w_i − v          (the same weights as h)

since ``h`` moves with the neighbours it is built from: this is exactly ``dh/dt − v`` while
the neighbourhood translates rigidly (the lines through the robots keep their direction,
the weights their value) and neglects the slower turning of those lines. It needs no
differencing across updates, so it carries no noise from the update rate and no state.
Note ``v + k_d ė = (1 − k_d) v + k_d v̄``: with ``k_d = 1`` the robot's own velocity drops
out and the law asks for the neighbours' velocity plus ``k_p e``.

The vote's weight is ``weight · min(1, |b| / v_ref)``, with ``b`` the bracket above and
``v_ref`` the path term's speed (the reference below): a heading is only as trustworthy as
the velocity it stands for, so a group at rest does not vote with the direction of a few
centimetres of spawn jitter, while a moving group (``|b| ≈ v``) votes with full weight.

Speed
-----
The herding term asks for ``v_herd = max(v_ref + k_v (e · f), 0)`` (:func:`herd_speed_m_s`),
with ``f`` the robot's forward unit vector, ``k_v`` = ``speed_gain_per_s`` and ``v_ref`` the
path-following term's speed (the nominal speed, lowered only by the braking profile at the
end of an open path): a robot behind its herding position speeds up, one ahead of it
slows down. The navigation controller averages it with the nominal speed (weights
``weight`` and 1), so the effective gain is ``k_v · weight / (1 + weight)``, and clamps the
result to the robot type's limits afterwards.

Velocity matching
-----------------
:class:`VelocityMatchingTerm` votes for the direction of the plain mean velocity of the
visible neighbours (each neighbour counts once, as in Reynolds's alignment), with weight
``velocity_matching_weight · min(1, |v̄| / v_ref)``: neighbours standing still give no
direction. It asks for no speed of its own.

Robots without any visible neighbour (alone in their group, or a single robot) get no vote
from either term (weight 0). Every output is finite for finite inputs of the magnitudes the
navigation controller passes (positions within 10⁹ m, speeds within 10⁶ m/s).

Cost
----
Per update: one neighbour search per group (a
:class:`~herdsman.controller.navigation.neighbours.NeighbourTracker` per group, which reuses
candidate lists between updates and gives exactly the fresh search's answer), then one
compiled pass over each robot's row of
k neighbours that does all the per-(robot, neighbour) work of both terms — the hidden test
(O(k²) per robot, on the row's offsets read once), the compaction, eq. 3 with its weights,
ė's weighted mean velocity and velocity matching's plain mean — and one O(N) pass for
eq. 4–5, the speed and the vote weights: the numpy code it replaced spent its time on
memory traffic over (N, k) temporaries, several times the pass's. The numpy code is kept
as the reference in ``tests/navigation/test_herding_kernels.py``, which the kernels match
to 1e-9.

That pass runs on blocks of 64 robots, slot by slot, so that its square roots, divisions
and hidden tests become SIMD loops without branches (the per-robot form, kept as
``_herding_kernels.herd_neighbourhood_rows``, spends its time on mispredicted branches in
front of dependent divisions), with the same results to the bit. Inside a
:class:`~herdsman.controller.navigation.controller.NavigationController` whose terms start
with the herding term (and its velocity-matching term), the votes of both and the path
term's are summed in one more pass (:meth:`HerdingTerm.vote_sums`) instead of
building each vote and adding it; ``tests/navigation/test_fused_navigation.py`` checks
both against the step-by-step code, to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from herdsman.controller.hal.types import BoolArray, FloatArray, IntArray
from herdsman.controller.navigation import _herding_kernels, _trig
from herdsman.controller.navigation._split import run_rows
from herdsman.controller.navigation.herding_parameters import HerdingGains, HerdingParameters
from herdsman.controller.navigation.neighbours import Neighbourhood, NeighbourTracker
from herdsman.controller.navigation.terms import NavigationContext, NavigationTerm, TermOutput

__all__ = [
    "WEIGHT_DISTANCE_FLOOR_FRACTION",
    "HerdPositions",
    "HerdingGains",
    "HerdingParameters",
    "HerdingTerm",
    "VelocityMatchingTerm",
    "herd_direction_xy",
    "herd_positions",
    "herd_speed_m_s",
    "herding_terms",
    "hidden_neighbours",
]

WEIGHT_DISTANCE_FLOOR_FRACTION: Final = 0.1
"""Neighbours nearer than this fraction of D weigh as if they were that far (eq. 3 weights)."""

# Reference speeds below this (m/s) count as this in the vote-confidence ratio, so that the
# ratio stays finite where the path term asks for 0 (the end of an open path).
_MIN_REFERENCE_SPEED_M_S: Final = 1e-3


@dataclass(frozen=True)
class HerdPositions:
    """Eq. 3 for every robot: per-neighbour desired positions and their combination.

    Attributes:
        herd_xy_m: (N, 2) herding position h of each robot, in m; the robot's own position
            where it has no neighbour (zero error).
        neighbour_target_xy_m: (N, k, 2) the per-neighbour points ``p_i``, in m (padding
            entries hold the robot's own position).
        weight: (N, k) normalised weights of the points: each row sums to 1 over the real
            neighbours, 0 on padding and for robots without neighbours.
        has_neighbours: (N,) whether a robot sees at least one neighbour.
    """

    herd_xy_m: FloatArray
    neighbour_target_xy_m: FloatArray
    weight: FloatArray
    has_neighbours: BoolArray


@dataclass
class _HerdState:
    """What one update's neighbourhood gives both terms (computed once per context).

    Attributes:
        found: The herd mates the search found (global indices).
        visible: (N, k) which entries of ``found`` are visible (not hidden).
        herd_xy_m: (N, 2) herding positions h, in m (a robot's own without neighbours).
        error_xy_m: (N, 2) e = h − x, in m (0 without neighbours).
        error_rate_xy_m_s: (N, 2) ė = Σ w_i v_i − v, in m/s (0 without neighbours).
        mean_velocity_xy_m_s: (N, 2) plain mean velocity of the neighbours, in m/s (0
            without neighbours).
        has_neighbours: (N,) whether a robot sees at least one neighbour.
    """

    found: Neighbourhood
    visible: BoolArray
    herd_xy_m: FloatArray
    error_xy_m: FloatArray
    error_rate_xy_m_s: FloatArray
    mean_velocity_xy_m_s: FloatArray
    has_neighbours: BoolArray
    _compacted: Neighbourhood | None = None

    @property
    def neighbourhood(self) -> Neighbourhood:
        """The visible herd mates, compacted (global indices); built at the first ask.

        Navigation itself never needs it: only callers asking who herded with whom.
        """
        if self._compacted is None:
            n, k = self.visible.shape
            index = np.empty((n, k), dtype=np.intp)
            distance = np.empty((n, k))
            _herding_kernels.compact_visible(
                self.found.index, self.found.distance_m, self.visible, index, distance
            )
            self._compacted = Neighbourhood(index, distance)
        return self._compacted


def _check_indices(index: IntArray, n: int) -> None:
    """Raise ValueError unless every index is padding (negative) or a robot (< n).

    The kernels do not check bounds, so an index past the end must not reach them.
    """
    if index.size and int(index.max()) >= n:
        raise ValueError(f"neighbour_index holds {int(index.max())}, there are {n} robots")


def hidden_neighbours(position_xy_m: npt.ArrayLike, neighbour_index: npt.ArrayLike) -> BoolArray:
    """Which listed neighbours stand hidden behind a nearer one (the Gabriel-graph test).

    Neighbour j of robot A is hidden when another listed neighbour i stands strictly inside
    the circle whose diameter is the segment A–j, i.e. when the angle at i of the triangle
    A, i, j is obtuse. With ``r = x − x_A`` that is ``r_i · r_j > |r_i|²``. The nearest
    neighbour is never hidden, nor is a neighbour standing on A (nor does it hide others).

    Args:
        position_xy_m: (N, 2) finite robot positions, in m.
        neighbour_index: (N, k) neighbour indices, ``-1`` padded.

    Returns:
        (N, k) True where a real neighbour is hidden (False on padding).

    Raises:
        ValueError: arrays of the wrong shape, or an index past the last robot.

    Example:
        Three robots in a line: the far one is hidden from the end robot by the middle one.

        >>> hidden_neighbours([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], [[1, 2], [0, 2], [1, 0]])
        array([[False,  True],
               [False, False],
               [False,  True]])
    """
    position = np.asarray(position_xy_m, dtype=np.float64)
    index = np.asarray(neighbour_index, dtype=np.intp)
    n = position.shape[0]
    if position.shape != (n, 2) or index.ndim != 2 or index.shape[0] != n:
        raise ValueError(
            f"position_xy_m must be (N, 2) and neighbour_index (N, k), got {position.shape} "
            f"and {index.shape}"
        )
    _check_indices(index, n)
    hidden: BoolArray = np.zeros(index.shape, dtype=np.bool_)
    _herding_kernels.hidden_mask(
        np.ascontiguousarray(position), np.ascontiguousarray(index), hidden
    )
    return hidden


def herd_positions(
    position_xy_m: npt.ArrayLike,
    neighbour_index: npt.ArrayLike,
    *,
    spacing_m: float,
    coincident_direction_xy: npt.ArrayLike,
) -> HerdPositions:
    """The herding position of every robot from its visible neighbours (eq. 3).

    Per neighbour i of robot A: ``p_i = x_i + D (x_A − x_i) / |x_A − x_i|``; combined as
    ``h = Σ w_i p_i / Σ w_i`` with ``w_i = 1 / max(d_i, 0.1 D)`` (see the module docstring
    for why, and for the coincident-robot rule).

    Args:
        position_xy_m: (N, 2) finite robot positions, in m.
        neighbour_index: (N, k) indices of each robot's neighbours, ``-1`` padded (as
            :attr:`Neighbourhood.index`); a robot must not list itself.
        spacing_m: The spacing D, in m (> 0).
        coincident_direction_xy: (N, 2) or (2,) unit vector per robot A used as ``u_i``
            (with the sign of ``index(A) − i``) where neighbour i stands on A; the path's
            left normal at A in :class:`HerdingTerm`.

    Returns:
        The herding positions; finite for finite inputs.

    Raises:
        ValueError: arrays of the wrong shape, an index past the last robot, or a spacing
            that is not positive.

    Example:
        Two robots 3 m apart with D = 2 m: each wants to be 2 m from the other, on its
        own side, so each moves 1 m toward the other.

        >>> out = herd_positions([[0.0, 0.0], [3.0, 0.0]], [[1], [0]], spacing_m=2.0,
        ...                      coincident_direction_xy=[0.0, 1.0])
        >>> out.herd_xy_m.tolist()
        [[1.0, 0.0], [2.0, 0.0]]
    """
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise ValueError(f"spacing_m must be positive and finite, got {spacing_m}")
    position = np.asarray(position_xy_m, dtype=np.float64)
    index = np.asarray(neighbour_index, dtype=np.intp)
    n = position.shape[0]
    if position.shape != (n, 2) or index.ndim != 2 or index.shape[0] != n:
        raise ValueError(
            f"position_xy_m must be (N, 2) and neighbour_index (N, k), got {position.shape} "
            f"and {index.shape}"
        )
    _check_indices(index, n)
    fallback = np.broadcast_to(np.asarray(coincident_direction_xy, dtype=np.float64), (n, 2))
    k = index.shape[1]
    herd = np.empty((n, 2))
    targets = np.empty((n, k, 2))
    weight = np.empty((n, k))
    has = np.empty(n, dtype=np.bool_)
    _herding_kernels.herd_positions(
        np.ascontiguousarray(position),
        np.ascontiguousarray(index),
        spacing_m,
        WEIGHT_DISTANCE_FLOOR_FRACTION * spacing_m,
        np.ascontiguousarray(fallback),
        herd,
        targets,
        weight,
        has,
    )
    return HerdPositions(herd, targets, weight, has)


def herd_direction_xy(
    velocity_xy_m_s: npt.ArrayLike,
    error_xy_m: npt.ArrayLike,
    error_rate_xy_m_s: npt.ArrayLike,
    *,
    kp_per_s: float,
    kd: float,
) -> FloatArray:
    """The PD herding vector of eq. 4–5, whose direction is the herding yaw.

    ``b = v + k_p e + k_d ė``, and ``herd_yaw = atan2(b_y, b_x)``.

    Args:
        velocity_xy_m_s: (N, 2) robot velocities (ẋ, ẏ), in m/s.
        error_xy_m: (N, 2) position errors e = herding position − position, in m.
        error_rate_xy_m_s: (N, 2) error rates ė, in m/s.
        kp_per_s: k_p, in 1/s.
        kd: k_d, dimensionless.

    Returns:
        (N, 2) the vector b, in m/s (its length is how fast the law would like to go).

    Example:
        >>> herd_direction_xy([[1.0, 0.0]], [[0.0, 2.0]], [[0.0, -0.5]], kp_per_s=0.5, kd=1.0)
        array([[1. , 0.5]])
    """
    velocity = np.asarray(velocity_xy_m_s, dtype=np.float64)
    error = np.asarray(error_xy_m, dtype=np.float64)
    rate = np.asarray(error_rate_xy_m_s, dtype=np.float64)
    vector: FloatArray = velocity + kp_per_s * error + kd * rate
    return vector


def herd_speed_m_s(
    reference_speed_m_s: npt.ArrayLike,
    error_xy_m: npt.ArrayLike,
    forward_xy: npt.ArrayLike,
    *,
    speed_gain_per_s: float,
) -> FloatArray:
    """The herding speed: ``max(v_ref + k_v (e · f), 0)``.

    Args:
        reference_speed_m_s: (N,) or scalar nominal speed to adjust, in m/s.
        error_xy_m: (N, 2) position errors e, in m.
        forward_xy: (N, 2) unit vectors f along each robot's heading.
        speed_gain_per_s: k_v, in 1/s.

    Returns:
        (N,) speeds in m/s, never negative (not yet clamped to any limit).

    Example:
        >>> herd_speed_m_s(1.0, [[0.4, 3.0], [-4.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]],
        ...                speed_gain_per_s=0.5)
        array([1.2, 0. ])
    """
    error = np.asarray(error_xy_m, dtype=np.float64)
    forward = np.asarray(forward_xy, dtype=np.float64)
    along = error[:, 0] * forward[:, 0] + error[:, 1] * forward[:, 1]
    speed: FloatArray = np.maximum(
        np.asarray(reference_speed_m_s, dtype=np.float64) + speed_gain_per_s * along, 0.0
    )
    return speed


def _float_xy(values: npt.ArrayLike) -> FloatArray:
    """(N, 2) float64 ``values`` as the kernels take them: any strides, no copy.

    A plant's ``position_xy_m`` is a strided view of its (N, 3) array. The kernels index
    it as it is (the herding pass is as fast on the view as on a copy), so no update copies
    it to make it contiguous.
    """
    array: FloatArray = np.asarray(values, dtype=np.float64)
    return array


def _per_robot(values: npt.ArrayLike, n: int) -> FloatArray:
    """(n,) float64 values (a scalar is repeated), as the kernels take them (any strides)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64 and values.shape == (n,):
        return values  # every update's case (maybe a strided view): no broadcast, no copy
    array: FloatArray = np.ascontiguousarray(
        np.broadcast_to(np.asarray(values, dtype=np.float64), (n,))
    )
    return array


def _heading_sin_cos(context: NavigationContext, n: int) -> tuple[FloatArray, FloatArray]:
    """(N,) sines and cosines of the headings, for the herding speed's ``e · f``.

    In one SIMD pass (:func:`herdsman.controller.navigation._trig.sin_cos_rows`, within two ulps of
    libm, split over threads where that pays): libm's pair was three quarters of the vote
    pass.
    """
    sine = np.empty(n)
    cosine = np.empty(n)
    run_rows(
        _trig.sin_cos_rows,
        _trig.sin_cos_rows_split,
        n,
        _per_robot(context.heading_rad, n),
        sine,
        cosine,
    )
    return sine, cosine


def _vote_weights(
    vector_xy: FloatArray,
    reference_speed_m_s: FloatArray,
    has_neighbours: BoolArray,
    context: NavigationContext,
    weight: FloatArray,
) -> FloatArray:
    """``weight · min(1, |vector| / v_ref)`` where a robot votes, else 0 (module docstring).

    ``weight`` is (N,), one per robot.

    A heading is only as trustworthy as the velocity it stands for; ``v_ref`` counts as at
    least ``_MIN_REFERENCE_SPEED_M_S``. Robots without neighbours or inactive get 0.
    """
    n = vector_xy.shape[0]
    out = np.empty(n)
    _herding_kernels.vote_weights(
        vector_xy,
        reference_speed_m_s,
        has_neighbours,
        np.ascontiguousarray(np.broadcast_to(np.asarray(context.active, dtype=np.bool_), (n,))),
        weight,
        _MIN_REFERENCE_SPEED_M_S,
        out,
    )
    return out


class HerdingTerm:
    """The paper's herding as a navigation term (eq. 3–5, see the module docstring).

    Args:
        parameters: Spacing, visibility and gains.
        group_index: (N,) integer group of each robot (robots herd only within their group
            when ``parameters.same_group_only``); None: one group.
        gains: Each robot's own gains, replacing those of ``parameters``; None: every
            robot has the gains of ``parameters``.

    Raises:
        ValueError: ``group_index`` not one-dimensional integers, or ``gains`` for another
            number of robots than ``group_index``.

    Example:
        >>> term = HerdingTerm(HerdingParameters(spacing_m=2.0), group_index=[0, 0, 1])
        >>> term.parameters.spacing_m
        2.0
    """

    def __init__(
        self,
        parameters: HerdingParameters,
        group_index: npt.ArrayLike | None = None,
        *,
        gains: HerdingGains | None = None,
    ) -> None:
        self._parameters = parameters
        self._gains = gains
        # The gains of ``parameters`` for the last group size seen, made once.
        self._uniform_gains: HerdingGains | None = None
        if group_index is None:
            self._group_index: IntArray | None = None
        else:
            groups = np.asarray(group_index)
            if groups.ndim != 1 or not (
                groups.size == 0 or np.issubdtype(groups.dtype, np.integer)
            ):
                raise ValueError(
                    f"group_index must be (N,) integers, got shape {groups.shape} of {groups.dtype}"
                )
            self._group_index = groups.astype(np.intp)
            self._group_index.setflags(write=False)
            if gains is not None and gains.n_robots != groups.size:
                raise ValueError(
                    f"gains are for {gains.n_robots} robots, group_index for {groups.size}"
                )
        # One neighbour tracker per herd, with the herd's members it was last used for.
        self._trackers: dict[int, tuple[IntArray | None, NeighbourTracker]] = {}
        self._context: NavigationContext | None = None
        self._shared: _HerdState | None = None
        self._herd_xy_m: FloatArray | None = None
        self._error_xy_m: FloatArray | None = None
        self._velocity: FloatArray | None = None

    @property
    def parameters(self) -> HerdingParameters:
        """The term's parameters."""
        return self._parameters

    @property
    def group_index(self) -> IntArray | None:
        """(N,) group of each robot (read-only), or None for one group."""
        return self._group_index

    def gains(self, n_robots: int) -> HerdingGains:
        """Each robot's gains, for a group of ``n_robots``.

        Raises:
            ValueError: the term has per-robot gains for another number of robots.
        """
        if self._gains is not None:
            if self._gains.n_robots != n_robots:
                raise ValueError(
                    f"herding gains are for {self._gains.n_robots} robots, the group has {n_robots}"
                )
            return self._gains
        uniform = self._uniform_gains
        if uniform is None or uniform.n_robots != n_robots:
            uniform = HerdingGains.uniform(self._parameters, n_robots)
            self._uniform_gains = uniform
        return uniform

    @property
    def last_neighbourhood(self) -> Neighbourhood | None:
        """Who each robot herded with at the latest update (global indices), or None."""
        return None if self._shared is None else self._shared.neighbourhood

    @property
    def last_herd_position_xy_m(self) -> FloatArray | None:
        """(N, 2) herding positions h at the latest :meth:`compute`, in m, or None."""
        return self._herd_xy_m

    @property
    def last_error_xy_m(self) -> FloatArray | None:
        """(N, 2) position errors e = h − x at the latest :meth:`compute`, in m, or None."""
        return self._error_xy_m

    def found_neighbours(self, context: NavigationContext) -> Neighbourhood:
        """Who the search found for every robot at this update, hidden ones included.

        The k nearest herd mates within the view radius and field of view (global indices,
        nearest first, ``-1`` padded), before the hidden-neighbour filter: what obstacle
        avoidance keeps out of contact (a robot's nearest mate is never hidden).

        Args:
            context: The group's state at this update.

        Returns:
            The search's neighbourhood (shared: do not modify it).

        Raises:
            ValueError: ``group_index`` was given for another number of robots.
        """
        return self._state(context).found

    def neighbourhood(self, context: NavigationContext) -> Neighbourhood:
        """The herd mates of every robot at this update (searched once per context).

        Args:
            context: The group's state at this update.

        Returns:
            (N, k) neighbours by global robot index, nearest first, ``-1`` padded: active
            robots of the same group (any group if not ``same_group_only``) within the
            view radius and field of view. Inactive robots have no neighbours and are
            nobody's neighbour.

        Raises:
            ValueError: ``group_index`` was given for another number of robots.
        """
        return self._state(context).neighbourhood

    def compute(self, context: NavigationContext) -> TermOutput:
        """The herding vote of every robot.

        Args:
            context: The group's state at this update.

        Returns:
            Direction ``b`` of eq. 4–5, weight ``weight · min(1, |b| / v_ref)`` (0 without
            neighbours or when inactive) and the herding speed.

        Raises:
            ValueError: ``group_index`` was given for another number of robots.
        """
        state = self._state(context)
        n = state.has_neighbours.shape[0]
        gains = self.gains(n)
        reference = _per_robot(context.path_target.speed_m_s, n)
        direction = np.empty((n, 2))
        speed = np.empty(n)
        _herding_kernels.herding_votes(
            self._velocity_xy_m_s(context),
            state.error_xy_m,
            state.error_rate_xy_m_s,
            *_heading_sin_cos(context, n),
            reference,
            gains.kp_per_s,
            gains.kd,
            gains.speed_gain_per_s,
            direction,
            speed,
        )
        weight = _vote_weights(direction, reference, state.has_neighbours, context, gains.weight)
        self._herd_xy_m = state.herd_xy_m
        self._error_xy_m = state.error_xy_m
        return TermOutput(direction_xy=direction, weight=weight, speed_m_s=speed)

    def vote_sums(
        self,
        context: NavigationContext,
        *,
        nominal_speed_m_s: float,
        matching: VelocityMatchingTerm | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Path following's vote plus this term's (and ``matching``'s), summed in one pass.

        What :class:`~herdsman.controller.navigation.controller.NavigationController` would sum from
        path following, :meth:`compute` and ``matching.compute`` (in that order), without
        the intermediate votes (``_herding_kernels.herding_vote_sums``):
        the same operations, so the same sums to the bit. The controller uses it when its
        terms start with this term (and its velocity-matching term).

        Args:
            context: The group's state at this update.
            nominal_speed_m_s: The navigation's nominal speed (path following's speed
                vote, weight 1).
            matching: The velocity-matching term sharing this term's neighbours, or None.

        Returns:
            ``(dx, dy, speed_sum, speed_weight)``, (N,) each: the summed direction
            components, the weighted sum of speeds and the sum of speed weights.

        Raises:
            ValueError: ``group_index`` was given for another number of robots, or
                ``matching`` shares another herding term's neighbours.
        """
        if matching is not None and matching.herding is not self:
            raise ValueError("the velocity-matching term belongs to another herding term")
        state = self._state(context)
        target = context.path_target
        n = state.has_neighbours.shape[0]
        gains = self.gains(n)
        sums = (np.empty(n), np.empty(n), np.empty(n), np.empty(n))
        run_rows(
            _herding_kernels.herding_vote_sums,
            _herding_kernels.herding_vote_sums_split,
            n,
            target.direction_xy,
            target.edge_urgency,
            nominal_speed_m_s,
            self._velocity_xy_m_s(context),
            state.error_xy_m,
            state.error_rate_xy_m_s,
            state.mean_velocity_xy_m_s,
            state.has_neighbours,
            np.asarray(context.active, dtype=np.bool_),
            *_heading_sin_cos(context, n),
            _per_robot(target.speed_m_s, n),
            gains.kp_per_s,
            gains.kd,
            gains.speed_gain_per_s,
            gains.weight,
            matching is not None,
            gains.velocity_matching_weight,
            _MIN_REFERENCE_SPEED_M_S,
            *sums,
        )
        self._herd_xy_m = state.herd_xy_m
        self._error_xy_m = state.error_xy_m
        return sums

    # --- helpers --------------------------------------------------------------------------

    def _state(self, context: NavigationContext) -> _HerdState:
        """Search, hidden-neighbour filter, eq. 3 and neighbour velocities, once per context.

        Everything after the search is one compiled pass over each robot's neighbour row
        (``_herding_kernels.herd_neighbourhood``); both terms read it.
        """
        if context is self._context and self._shared is not None:
            return self._shared
        found = self._search(context)
        position = _float_xy(context.position_xy_m)
        velocity = _float_xy(context.velocity_xy_m_s)
        self._velocity = velocity
        tangent = context.path_target.projection.tangent_xy
        left_normal = np.empty((tangent.shape[0], 2))  # (−t_y, t_x), column by column
        np.negative(tangent[:, 1], out=left_normal[:, 0])
        left_normal[:, 1] = tangent[:, 0]
        n, k = found.index.shape
        found = Neighbourhood(
            np.ascontiguousarray(found.index, dtype=np.intp),
            np.ascontiguousarray(found.distance_m, dtype=np.float64),
        )
        visible = np.empty((n, k), dtype=np.bool_)
        herd = np.empty((n, 2))
        error = np.empty((n, 2))
        error_rate = np.empty((n, 2))
        mean_velocity = np.empty((n, 2))
        has = np.empty(n, dtype=np.bool_)
        spacing_m = self._parameters.spacing_m
        run_rows(
            _herding_kernels.herd_neighbourhood,
            _herding_kernels.herd_neighbourhood_split,
            n,
            position,
            velocity,
            found.index,
            spacing_m,
            WEIGHT_DISTANCE_FLOOR_FRACTION * spacing_m,
            left_normal,
            visible,
            herd,
            error,
            error_rate,
            mean_velocity,
            has,
        )
        state = _HerdState(
            found=found,
            visible=visible,
            herd_xy_m=herd,
            error_xy_m=error,
            error_rate_xy_m_s=error_rate,
            mean_velocity_xy_m_s=mean_velocity,
            has_neighbours=has,
        )
        self._context = context
        self._shared = state
        return state

    def _velocity_xy_m_s(self, context: NavigationContext) -> FloatArray:
        """(N, 2) contiguous velocities of ``context``, copied once with :meth:`_state`."""
        self._state(context)
        assert self._velocity is not None
        return self._velocity

    def _herds(self, active: BoolArray) -> list[IntArray]:
        """Global indices of the active robots of each herd (one array per group)."""
        looking = np.flatnonzero(active)
        groups = self._group_index
        if groups is None or not self._parameters.same_group_only:
            return [looking]
        codes = groups[looking]
        order = np.argsort(codes, kind="stable")
        cuts = np.flatnonzero(np.diff(codes[order])) + 1
        return list(np.split(looking[order], cuts))

    def _tracker(self, herd: int, members: IntArray | None) -> NeighbourTracker:
        """The neighbour tracker of herd number ``herd``, fresh if its members changed.

        The tracker's answers do not depend on its history (see
        :class:`~herdsman.controller.navigation.neighbours.NeighbourTracker`): a new one only
        spares it rebuilding lists for robots that are no longer the same.
        """
        kept = self._trackers.get(herd)
        if kept is not None:
            known, tracker = kept
            same = (known is None and members is None) or (
                known is not None
                and members is not None
                and known.shape == members.shape
                and bool(np.array_equal(known, members))
            )
            if same:
                return tracker
        parameters = self._parameters
        tracker = NeighbourTracker(
            k=parameters.n_neighbours,
            view_radius_m=parameters.view_radius_m,
            fov_rad=parameters.fov_rad,
        )
        self._trackers[herd] = (members, tracker)
        return tracker

    def _search(self, context: NavigationContext) -> Neighbourhood:
        parameters = self._parameters
        position = context.position_xy_m
        n = position.shape[0]
        if self._group_index is not None and self._group_index.shape[0] != n:
            raise ValueError(
                f"group_index has {self._group_index.shape[0]} robots, the context has {n}"
            )
        k = parameters.n_neighbours
        heading = context.heading_rad if parameters.fov_deg < 360.0 else None
        active = np.asarray(context.active, dtype=np.bool_)
        herds = self._herds(active)
        if len(herds) == 1 and herds[0].size == n and n >= 2:  # one herd: no copies
            found = self._tracker(0, None).find(position, heading_rad=heading)
            return Neighbourhood(found.index, found.distance_m)
        index = np.full((n, k), -1, dtype=np.intp)
        distance = np.full((n, k), np.inf)
        for number, members in enumerate(herds):
            if members.size < 2:
                continue
            found = self._tracker(number, members).find(
                position[members], heading_rad=None if heading is None else heading[members]
            )
            local = found.index
            index[members] = np.where(local >= 0, members[np.maximum(local, 0)], -1)
            distance[members] = found.distance_m
        return Neighbourhood(index, distance)


class VelocityMatchingTerm:
    """Alignment: head the way the visible neighbours go (see the module docstring).

    Shares the neighbour search of a :class:`HerdingTerm` (one search per update whichever
    term runs first) and its parameters (``velocity_matching_weight``).

    Args:
        herding: The herding term whose herd mates are matched.
    """

    def __init__(self, herding: HerdingTerm) -> None:
        self._herding = herding

    @property
    def herding(self) -> HerdingTerm:
        """The herding term this term shares its neighbours with."""
        return self._herding

    def compute(self, context: NavigationContext) -> TermOutput:
        """The velocity-matching vote of every robot.

        Args:
            context: The group's state at this update.

        Returns:
            Direction of the neighbours' mean velocity, weight
            ``velocity_matching_weight · min(1, |v̄| / v_ref)`` (0 without neighbours or
            when inactive), no speed.

        Raises:
            ValueError: the herding term's ``group_index`` has another number of robots.
        """
        state = self._herding._state(context)  # shares the herding term's pass
        mean = state.mean_velocity_xy_m_s
        n = mean.shape[0]
        reference = _per_robot(context.path_target.speed_m_s, n)
        weight = self._herding.gains(n).velocity_matching_weight
        votes = _vote_weights(mean, reference, state.has_neighbours, context, weight)
        return TermOutput(direction_xy=mean, weight=votes)


def herding_terms(
    parameters: HerdingParameters,
    group_index: npt.ArrayLike | None = None,
    *,
    gains: HerdingGains | None = None,
) -> Sequence[NavigationTerm]:
    """The herding term, and the velocity-matching term when some robot's weight is not 0.

    Args:
        parameters: Herding parameters.
        group_index: (N,) integer group of each robot, or None for one group.
        gains: Each robot's own gains (see :class:`HerdingTerm`), or None.

    Returns:
        ``(HerdingTerm,)`` or ``(HerdingTerm, VelocityMatchingTerm)`` sharing one neighbour
        search, to pass as ``NavigationController(..., terms=…)``.

    Example:
        >>> [type(term).__name__ for term in herding_terms(HerdingParameters())]
        ['HerdingTerm', 'VelocityMatchingTerm']
    """
    herding = HerdingTerm(parameters, group_index, gains=gains)
    matching_weight = (
        parameters.velocity_matching_weight
        if gains is None
        else float(gains.velocity_matching_weight.max(initial=0.0))
    )
    if matching_weight > 0.0:
        return (herding, VelocityMatchingTerm(herding))
    return (herding,)
