"""Side-by-side scenario evaluation: the same figures as alone, as a run, on any executor."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from multiprocessing import resource_tracker
from pathlib import Path

import pytest

from herdsman.config import TeamConfig, TypeGainsConfig, team_from_dict
from herdsman.controller.tuning.objective import ObjectiveWeights, objective_value
from herdsman.service.run import run_team
from herdsman.service.tuning.evaluation import (
    Scenario,
    TuningError,
    evaluate_scenarios,
    scenario_config,
)
from herdsman.service.tuning.executors import ProcessExecutor, chunked

_DURATION_S = 6.0


@pytest.fixture(autouse=True, scope="module")
def _resource_tracker_running() -> None:
    """multiprocessing's resource tracker, process-wide, started before fds are counted.

    Worker processes started with ``spawn`` start it once for the life of this process;
    its pipe is not a leak of the test that happened to start it.
    """
    resource_tracker.ensure_running()


def _team(**herding: float) -> TeamConfig:
    return team_from_dict(
        {
            "name": "tuning-small",
            "seed": 3,
            "duration_s": _DURATION_S,
            "course": {"file": "oval"},
            "navigation": {"nominal_speed_m_s": 1.0, "herding": {"spacing_m": 1.5, **herding}},
            "obstacles": [
                {"name": "post", "shape": "circle", "centre_m": [12.0, 1.0], "radius_m": 0.4}
            ],
            "groups": [
                {"name": "wheels", "type": "diff_drive", "count": 4, "backend": "sim"},
                {"name": "dots", "type": "point_mass", "count": 3, "backend": "sim"},
            ],
        }
    )


def _candidates() -> list[dict[str, TypeGainsConfig]]:
    return [
        {},
        {"diff_drive": TypeGainsConfig(kp_per_s=0.3, lookahead_s=1.0, heading_gain_per_s=4.0)},
        {"point_mass": TypeGainsConfig(kd=0.2, herding_weight=2.0)},
    ]


def _scenarios() -> list[Scenario]:
    return [
        Scenario(gains, seed, slot=2 * index + s)
        for index, gains in enumerate(_candidates())
        for s, seed in enumerate((5, 6))
    ]


def test_a_scenario_gives_the_same_figures_alone_as_beside_others() -> None:
    base = _team()
    scenarios = _scenarios()
    together = evaluate_scenarios(base, scenarios)
    alone = [evaluate_scenarios(base, [scenario])[0] for scenario in scenarios]
    for batched, single in zip(together, alone, strict=True):
        assert batched.summary == single.summary
        assert batched.objective == single.objective
    # Different gains do change the figures (else the test could not fail).
    assert len({result.objective for result in together}) > 2


def test_worker_processes_give_the_results_of_one_batch() -> None:
    base = _team()
    scenarios = _scenarios()
    inline = evaluate_scenarios(base, scenarios)
    executor = ProcessExecutor(2)
    try:
        pooled = executor.evaluate(
            base, scenarios, duration_s=_DURATION_S, weights=ObjectiveWeights()
        )
    finally:
        executor.close()
    assert [r.summary for r in pooled] == [r.summary for r in inline]


def test_a_scenario_is_judged_by_the_figures_of_its_run(tmp_path: Path) -> None:
    base = _team()
    gains = _candidates()[1]
    result = evaluate_scenarios(base, [Scenario(gains, 8, slot=0)])[0]
    outputs = run_team(scenario_config(base, gains, 8), tmp_path / "run")
    summary = outputs.summary
    for key in ("collisions", "obstacle_penetrations", "robots_faulted", "n_robots"):
        assert result.summary[key] == summary[key]
    for key in (
        "path_outside_fraction",
        "speed_error_mean_m_s",
        "nominal_speed_error_mean_m_s",
        "spacing_error_mean_m",
        "heading_oscillation_rad_s",
    ):
        assert result.summary[key] == pytest.approx(summary[key], rel=1e-3, abs=1e-4), key
    assert result.objective == pytest.approx(objective_value(summary), rel=1e-3)


def test_chunks_cover_the_batch_in_order() -> None:
    scenarios = _scenarios()
    for parts in (1, 2, 4, 10):
        chunks = chunked(scenarios, parts)
        assert [s for chunk in chunks for s in chunk] == scenarios
        assert len(chunks) == min(parts, len(scenarios))


def test_scenarios_need_their_own_slots() -> None:
    base = _team()
    with pytest.raises(TuningError, match="own slot"):
        evaluate_scenarios(base, [Scenario({}, 1, 0), Scenario({}, 2, 0)])


def test_a_type_the_team_lacks_is_refused() -> None:
    with pytest.raises(TuningError, match="no robot type 'walker'"):
        scenario_config(_team(), {"walker": TypeGainsConfig(kd=1.0)}, 1)


def test_objectives_are_finite() -> None:
    results = evaluate_scenarios(_team(), _scenarios()[:2])
    assert all(math.isfinite(r.objective) for r in results)


_RAY_CHILD = """
import json, sys
from tests.tuning.test_evaluation import _DURATION_S, _scenarios, _team
from herdsman.controller.tuning.objective import ObjectiveWeights
from herdsman.service.tuning.executors import RayExecutor

executor = RayExecutor(2)
try:
    results = executor.evaluate(
        _team(), _scenarios()[:4], duration_s=_DURATION_S, weights=ObjectiveWeights()
    )
finally:
    executor.close()
json.dump([r.summary for r in results], sys.stdout)
"""


@pytest.mark.timeout(400)  # starting a Ray instance takes a while on a loaded machine
def test_a_local_ray_instance_gives_the_results_of_worker_processes() -> None:
    pytest.importorskip("ray", reason="the test extra installs Ray")
    # Ray's in-process core worker keeps its descriptors and threads for the life of the
    # process, even after ray.shutdown(): the Ray side runs in a child process.
    child = subprocess.run(
        [sys.executable, "-c", _RAY_CHILD],
        capture_output=True,
        text=True,
        timeout=360,
        cwd=Path(__file__).resolve().parents[2],
        check=False,
    )
    assert child.returncode == 0, child.stderr[-2000:]
    on_ray = json.loads(child.stdout)
    processes = ProcessExecutor(2)
    try:
        pooled = processes.evaluate(
            _team(), _scenarios()[:4], duration_s=_DURATION_S, weights=ObjectiveWeights()
        )
    finally:
        processes.close()
    assert on_ray == [r.summary for r in pooled]
