"""A character an operator drives: script until taken over, then velocity or target."""

from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.navigation import MovingObstacle, Obstacles, OperatedCharacter


def test_it_follows_its_script_until_taken_over_then_the_velocity_from_there() -> None:
    script = MovingObstacle([[0, 0], [10, 0]], radius_m=0.5, speed_m_s=1.0, loop=False)
    character = OperatedCharacter(radius_m=0.5, speed_m_s=2.0, script=script)
    assert character.position_at(3.0).tolist() == [3.0, 0.0]
    assert not character.operated
    character.command_velocity([0.0, 5.0], 3.0)  # clamped to the top speed
    assert character.operated
    assert character.position_at(4.0).tolist() == pytest.approx([3.0, 2.0])
    assert character.velocity_at(4.0).tolist() == pytest.approx([0.0, 2.0])


def test_a_target_is_reached_at_the_top_speed_and_held() -> None:
    character = OperatedCharacter([1.0, 1.0], radius_m=0.3, speed_m_s=1.0)
    assert character.position_at(5.0).tolist() == [1.0, 1.0]
    character.command_target([4.0, 5.0], 2.0)  # 5 m away
    assert character.position_at(4.5).tolist() == pytest.approx([2.5, 3.0])
    assert character.position_at(9.0).tolist() == [4.0, 5.0]
    assert character.velocity_at(9.0).tolist() == [0.0, 0.0]
    character.command_velocity([0.0, 0.0], 9.0)
    assert character.position_at(20.0).tolist() == [4.0, 5.0]


def test_bad_commands_are_refused() -> None:
    character = OperatedCharacter(radius_m=0.3, speed_m_s=1.0)
    with pytest.raises(ValueError, match="finite"):
        character.command_velocity([np.nan, 0.0], 0.0)
    with pytest.raises(ValueError, match="within"):
        character.command_target([1e12, 0.0], 0.0)
    with pytest.raises(ValueError, match="radius_m"):
        OperatedCharacter(radius_m=0.0, speed_m_s=1.0)


def test_robots_overlapping_it_are_found_like_a_scripted_one() -> None:
    character = OperatedCharacter([0.0, 0.0], radius_m=0.5, speed_m_s=1.0, name="herder")
    obstacles = Obstacles(characters=[character])
    assert obstacles.overlapping([[0.6, 0.0], [3.0, 0.0]], 0.2, 0.0).tolist() == [[0, 0]]
    character.command_target([3.0, 0.0], 0.0)
    assert obstacles.overlapping([[0.6, 0.0], [3.0, 0.0]], 0.2, 10.0).tolist() == [[1, 0]]
