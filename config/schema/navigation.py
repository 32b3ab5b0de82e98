"""How each robot chooses its desired velocity: path following, herding, avoidance.

``[navigation]`` holds the path-following parameters and ``[navigation.herding]`` the
herding term; ``[avoidance]`` says how robots steer around obstacles and other groups.
"""

from __future__ import annotations

from typing import Final

from pydantic import Field, model_validator

from herdsman.config._messages import rule_error
from herdsman.config._model import ConfigModel

__all__ = ["MAX_HERD_NEIGHBOURS", "AvoidanceConfig", "HerdingConfig", "NavigationConfig"]

MAX_HERD_NEIGHBOURS: Final = 64
"""Most neighbours a robot may herd with (``navigation.herding.n_neighbours``)."""


class HerdingConfig(ConfigModel):
    """Herding: keep a spacing D from the visible neighbours (``[navigation.herding]``).

    Each robot looks at its ``n_neighbours`` nearest neighbours within ``view_radius_m`` and
    the field of view, wants to stand ``spacing_m`` from each, and steers toward that
    herding position by the paper's PD law ``atan2(ẏ + kp·e_y + kd·ė_y, ẋ + kp·e_x +
    kd·ė_x)``; its speed is the nominal speed plus ``speed_gain_per_s`` times the error
    along its heading. See :mod:`herdsman.controller.navigation.herding`. ``spacing_m`` must be less
    than ``view_radius_m``.
    """

    enabled: bool = Field(default=True, description="whether robots herd at all")
    spacing_m: float = Field(
        default=2.0, gt=0, description="desired distance D to each visible neighbour, in m"
    )
    n_neighbours: int = Field(
        default=6,
        ge=1,
        le=MAX_HERD_NEIGHBOURS,
        description=f"most neighbours a robot herds with, 1 to {MAX_HERD_NEIGHBOURS}",
    )
    view_radius_m: float = Field(
        default=5.0, gt=0, description="farthest distance at which a neighbour is seen, in m"
    )
    fov_deg: float = Field(
        default=360.0,
        gt=0,
        le=360,
        description="full angle of the forward field of view, in degrees (360: all round)",
    )
    kp_per_s: float = Field(
        default=1.0, ge=0, description="proportional gain of the herding PD law, in 1/s"
    )
    kd: float = Field(
        default=1.0, ge=0, description="derivative gain of the herding PD law (dimensionless)"
    )
    weight: float = Field(
        default=1.0, ge=0, description="weight of the herding vote relative to path following"
    )
    velocity_matching_weight: float = Field(
        default=0.5,
        ge=0,
        description="weight of the vote to go the neighbours' way (0: off)",
    )
    speed_gain_per_s: float = Field(
        default=0.5,
        ge=0,
        description="speed change per metre of herding error along the heading, in 1/s",
    )
    same_group_only: bool = Field(
        default=True, description="herd only with robots of the same group"
    )

    @model_validator(mode="after")
    def _spacing_within_view(self) -> HerdingConfig:
        if self.spacing_m >= self.view_radius_m:
            raise rule_error(
                [
                    (
                        ("spacing_m",),
                        f"must be less than view_radius_m ({self.view_radius_m!r}), or no "
                        f"robot sees a neighbour at that distance; got {self.spacing_m!r}",
                    )
                ]
            )
        return self


class NavigationConfig(ConfigModel):
    """Parameters of the navigation controller (one desired velocity per robot)."""

    nominal_speed_m_s: float = Field(
        default=1.0, gt=0, description="speed the group travels at when unhindered, in m/s"
    )
    lookahead_s: float = Field(
        default=2.0, gt=0, description="how far ahead along the path a robot aims, in seconds"
    )
    edge_margin_m: float = Field(
        default=1.0,
        ge=0,
        description="distance inside the edge at which a robot starts steering back, in metres",
    )
    heading_gain_per_s: float = Field(
        default=2.0,
        gt=0,
        description="yaw rate per radian of heading error used by locomotion, in 1/s",
    )
    keep_lane: bool = Field(
        default=True,
        description="follow the course at each robot's own lateral offset (true) or "
        "converge onto the centre line (false)",
    )
    herding: HerdingConfig = Field(
        default_factory=HerdingConfig,
        description="herding with the visible neighbours ([navigation.herding] table)",
    )


class AvoidanceConfig(ConfigModel):
    """How robots avoid obstacles and robots of other groups (``[avoidance]``).

    A robot steers around an obstacle once its clearance (the distance from its footprint
    to the obstacle) is below ``influence_m``, or will be within ``lookahead_s`` at its
    current velocity; the vote has ``weight`` (relative to path following) at contact. See
    :mod:`herdsman.controller.navigation.obstacles`.
    """

    influence_m: float = Field(
        default=1.5,
        gt=0,
        description="clearance in metres below which a robot steers away from an obstacle",
    )
    weight: float = Field(
        default=2.0,
        ge=0,
        description="weight of the avoidance vote at contact, relative to path following (1)",
    )
    lookahead_s: float = Field(
        default=1.0,
        ge=0,
        description="how far ahead in time a robot checks its course for obstacles, in s",
    )
    avoid_other_groups: bool = Field(
        default=True, description="steer around robots of other groups as moving obstacles"
    )
    mate_clearance_m: float = Field(
        default=0.4,
        ge=0,
        description=(
            "clearance in metres below which a robot also steers away from a herd mate "
            "(0: never; herding keeps the spacing, this stops contact in a squeeze)"
        ),
    )
    character_lookahead_s: float = Field(
        default=2.0,
        ge=0,
        description=(
            "how far ahead in time a robot follows a moving character's predicted track "
            "to get out of its way, in s"
        ),
    )
