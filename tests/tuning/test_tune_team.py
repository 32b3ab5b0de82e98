"""A whole tuning run on the reduced-order plant: it beats poor gains on held-out seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from herdsman.config import TeamConfig, TypeGainsConfig, load_team, shipped_teams, team_from_dict
from herdsman.service.gains import apply_gains_file
from herdsman.service.tuning.evaluation import Scenario, TuningError, evaluate_scenarios
from herdsman.service.tuning.executors import InProcessExecutor
from herdsman.service.tuning.session import TuningPlan, tune_team
from herdsman.service.tuning.space import gain_space


def _sluggish_team(**tuning: object) -> TeamConfig:
    """Diff drives herding with gains far from good: a weak herding pull, a short look-ahead."""
    return team_from_dict(
        {
            "name": "sluggish",
            "seed": 11,
            "duration_s": 10.0,
            "course": {"file": "oval"},
            "navigation": {
                "nominal_speed_m_s": 1.0,
                "lookahead_s": 0.6,
                "herding": {"spacing_m": 1.5, "kp_per_s": 0.05, "speed_gain_per_s": 0.0},
            },
            "groups": [{"name": "wheels", "type": "diff_drive", "count": 6}],
            "tuning": tuning
            or {
                "bounds": {
                    "diff_drive.kp_per_s": [0.05, 2.0],
                    "diff_drive.speed_gain_per_s": [0.0, 1.5],
                }
            },
        }
    )


def test_tuned_gains_beat_poor_ones_on_held_out_seeds(tmp_path: Path) -> None:
    plan = TuningPlan(steps=6, chains=4, seeds=1, held_out_seeds=2, duration_s=10.0, seed=2)
    outcome = tune_team(_sluggish_team(), plan, InProcessExecutor(), tmp_path)
    held_out = outcome.held_out
    assert held_out["annealed"]["objective"] < held_out["current"]["objective"]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["evaluations"] == 4 * (1 + 6)
    assert len(report["random_search"]["history"]) == 7
    assert (tmp_path / "report.png").stat().st_size > 10_000
    # The gains file applies to the team and holds the annealed best.
    tuned = apply_gains_file(_sluggish_team(), tmp_path / "gains.toml")
    best = outcome.annealing.best
    assert tuned.types["diff_drive"].gains.kp_per_s == pytest.approx(best["diff_drive.kp_per_s"])


def test_an_interrupted_run_resumes_to_the_same_end(tmp_path: Path) -> None:
    plan = TuningPlan(steps=4, chains=2, seeds=1, held_out_seeds=1, duration_s=4.0, seed=5)
    whole = tune_team(_sluggish_team(), plan, InProcessExecutor(), tmp_path / "whole")
    # The first two steps, as a run stopped after them leaves its checkpoint.
    short = TuningPlan(steps=4, chains=2, seeds=1, held_out_seeds=1, duration_s=4.0, seed=5)
    folder = tmp_path / "resumed"
    from herdsman.service.tuning import session

    space = gain_space(_sluggish_team(), bounds=_sluggish_team().tuning.bounds)
    objective = session._CandidateObjective(
        _sluggish_team(), space, [11], short, InProcessExecutor()
    )
    folder.mkdir()
    session.make_annealer(space, objective, short).run(
        checkpoint=folder / session.CHECKPOINT_FILE, max_steps=2
    )
    resumed = tune_team(_sluggish_team(), short, InProcessExecutor(), folder, resume=True)
    assert resumed.annealing.best == whole.annealing.best
    assert resumed.annealing.history == whole.annealing.history


def test_bounds_for_a_parameter_that_is_not_tuned_are_refused() -> None:
    config = _sluggish_team(bounds={"diff_drive.kq": [0.0, 1.0]})
    with pytest.raises(TuningError, match=r"'diff_drive\.kq', which is not tuned"):
        gain_space(config, bounds=config.tuning.bounds)


def test_a_type_no_robot_uses_is_refused() -> None:
    with pytest.raises(TuningError, match="no robot of the team has type 'hopper'"):
        gain_space(_sluggish_team(), types=["hopper"])


def test_the_space_starts_at_the_teams_gains_within_the_bounds() -> None:
    config = _sluggish_team()
    space = gain_space(config, bounds=config.tuning.bounds)
    start = dict(zip(space.names, space.start, strict=True))
    assert start["diff_drive.kp_per_s"] == 0.05
    assert start["diff_drive.lookahead_s"] == 0.6
    assert start["diff_drive.heading_gain_per_s"] == config.navigation.heading_gain_per_s
    gains = space.gains_of(space.start)["diff_drive"]
    assert gains.kp_per_s == 0.05


def test_keys_limit_what_is_tuned() -> None:
    config = _sluggish_team()
    space = gain_space(config, keys=["kp_per_s", "heading_gain_per_s"])
    assert space.names == ("diff_drive.kp_per_s", "diff_drive.heading_gain_per_s")
    with pytest.raises(TuningError, match=r"no tuned key 'locomotion\.speed_gain_s'"):
        gain_space(config, keys=["locomotion.speed_gain_s"])


def test_the_shipped_wheeled_gains_beat_the_teams_own_on_held_out_seeds() -> None:
    tuned = load_team(shipped_teams()["wheeled_herd"])
    assert tuned.gains_file is not None
    untuned = tuned.model_copy(
        update={
            "types": {
                name: kind.model_copy(update={"gains": TypeGainsConfig()})
                for name, kind in tuned.types.items()
            }
        }
    )
    seeds = [2_000_001, 2_000_002]  # neither the tuning seeds nor the report's held-out ones
    duration_s = tuned.tuning.duration_s
    assert duration_s is not None

    def mean_objective(config: TeamConfig) -> float:
        scenarios = [Scenario({}, seed, slot) for slot, seed in enumerate(seeds)]
        results = evaluate_scenarios(config, scenarios, duration_s=duration_s)
        return sum(r.objective for r in results) / len(results)

    assert mean_objective(tuned) < mean_objective(untuned)
