"""`herdsman serve --herder`: the character the operator drives is the one robots flee."""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.config import team_from_dict
from herdsman.controller.navigation.flee import FleeTerm
from herdsman.controller.navigation.obstacle_shapes import OperatedCharacter
from herdsman.controller.navigation.pursuit import PursuingHerder
from herdsman.service.assembly import assemble
from herdsman.service.operation.session import HERDER_NAME, operable_team
from tests.navigation.test_flee import _context as flee_context

TEAM = {
    "name": "t",
    "course": {"file": "corridor"},
    "groups": [{"name": "herd", "type": "diff_drive", "count": 4}],
}


def _flee_term(team: object) -> FleeTerm:
    (term,) = [t for t in team.navigation().terms if isinstance(t, FleeTerm)]  # type: ignore[attr-defined]
    return term


def test_the_added_herder_is_fled_from_and_moves_as_the_operator_says() -> None:
    team = operable_team(assemble(team_from_dict(TEAM)), herder=True)
    assert team.obstacles.herder_names == (HERDER_NAME,)
    term = _flee_term(team)
    (herder,) = term.herders
    assert isinstance(herder, OperatedCharacter)
    assert herder.name == HERDER_NAME
    # The operator puts it 1 m behind the first robot: that robot (only) is told to flee.
    robot_xy = team.setup.initial_position_world_m[:, :2]
    herder.command_target(robot_xy[0] + np.array([-1.0, 0.0]), 0.0)
    herder.command_velocity([0.0, 0.0], 100.0)
    assert herder.position_at(100.0).tolist() == pytest.approx(
        [robot_xy[0, 0] - 1.0, robot_xy[0, 1]]
    )
    vote = term.compute(flee_context(robot_xy, time_s=100.0))
    assert vote.weight[0] > 0.0
    assert vote.direction_xy[0, 0] > 0.0  # away: +x
    far = np.hypot(*(robot_xy - herder.position_at(100.0)).T) > term.parameters.flight_distance_m
    assert (vote.weight[far] == 0.0).all()


def test_a_team_with_a_herder_hands_that_one_to_the_operator() -> None:
    data = {
        **TEAM,
        "corral": {"points_m": [[80, -5], [90, -5], [90, 5], [80, 5]]},
        "herder": {"name": "collie"},
    }
    team = operable_team(assemble(team_from_dict(data)), herder=True)
    (collie,) = team.obstacles.characters  # no second herder
    assert isinstance(collie, OperatedCharacter)
    assert isinstance(collie.script, PursuingHerder)  # it pursues until taken over
    assert team.obstacles.herder_names == ("collie",)
    assert _flee_term(team).herders == (collie,)
    # Without --herder it is still operable, and still fled from.
    plain = operable_team(assemble(team_from_dict(data)))
    assert plain.obstacles.herder_names == ("collie",)
