"""A 30-robot herd on twisting courses, through the real stack on the reduced-order plant.

Team data → :func:`herdsman.config.team_from_dict` → :func:`herdsman.service.assembly.assemble` →
the simulated plant, navigation (path following + herding + velocity matching) and
locomotion in the :class:`~herdsman.controller.runtime.loop.ControlLoop`, for 60 s of plant time.
The spacing is measured independently of the code under test (a scipy k-d tree).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from herdsman.config import team_from_dict
from herdsman.controller.hal.types import Health
from herdsman.controller.metrics import GroupMetrics
from herdsman.controller.navigation.herding import HerdingTerm
from herdsman.controller.runtime.loop import ControlLoop, CycleRecord
from herdsman.service.assembly import assemble
from tests.navigation.courses import loop_points

DURATION_S = 60.0
SETTLED_AFTER_S = 30.0
NOMINAL_SPEED_M_S = 1.0


class _Formation:
    """Mean nearest-neighbour distance and mean speed of the OK robots after settling."""

    def __init__(self) -> None:
        self.nearest_m: list[float] = []
        self.speed_m_s: list[float] = []

    def on_cycle(self, record: CycleRecord) -> None:
        if not record.navigated or record.time_s < SETTLED_AFTER_S:
            return
        state = record.state
        xy = state.position_xy_m[state.health == Health.OK]
        distance, _ = cKDTree(xy).query(xy, k=2)
        self.nearest_m.append(float(distance[:, 1].mean()))
        self.speed_m_s.append(float(state.speed_m_s[state.health == Health.OK].mean()))


def _team(course: dict[str, Any], along_m: float) -> dict[str, Any]:
    return {
        "name": "herd30",
        "seed": 4,
        "duration_s": DURATION_S,
        "course": course,
        "navigation": {"nominal_speed_m_s": NOMINAL_SPEED_M_S, "herding": {"spacing_m": 2.0}},
        "spawn": {"along_m": along_m, "spacing_m": 2.0},
        "groups": [{"name": "herd", "type": "diff_drive", "count": 30}],
    }


COURSES = {
    "s_bend": _team({"file": "s_bend"}, along_m=30.0),
    "twisting_loop": _team(
        {"name": "twisting_loop", "closed": True, "points_m": loop_points().tolist()},
        along_m=30.0,
    ),
}


@pytest.mark.parametrize("data", list(COURSES.values()), ids=list(COURSES))
def test_a_herd_of_30_stays_on_the_course_without_collisions_at_spacing_d(
    data: dict[str, Any],
) -> None:
    config = team_from_dict(data)
    team = assemble(config)
    navigation = team.navigation()
    assert any(isinstance(term, HerdingTerm) for term in navigation.terms)
    metrics = GroupMetrics(
        team.spec,
        navigation,
        nominal_speed_m_s=NOMINAL_SPEED_M_S,
        path_length_m=team.path.length_m,
        half_width_m=team.path.half_width_m,
    )
    formation = _Formation()
    with team.create_plant() as plant:
        plant.configure()
        plant.activate()
        loop = ControlLoop(
            plant, navigation, team.locomotion(), rates=team.rates, observers=[metrics, formation]
        )
        result = loop.run(duration_s=DURATION_S)
    summary = metrics.summary()
    assert result.observer_errors == []
    assert summary["collisions"] == 0
    assert summary["path_outside_fraction"] < 0.02
    spacing_m = config.navigation.herding.spacing_m
    nearest_m = float(np.mean(formation.nearest_m))
    assert 0.75 * spacing_m <= nearest_m <= 1.25 * spacing_m, nearest_m
    # The herd still travels along the course at about the nominal speed.
    assert float(np.mean(formation.speed_m_s)) == pytest.approx(NOMINAL_SPEED_M_S, rel=0.1)
    progress = np.array([robot["progress_m"] for robot in summary["robots"]])
    assert (progress > 0.8 * NOMINAL_SPEED_M_S * DURATION_S).all()
