"""Where scenario batches run: in this process, in worker processes, or on a Ray cluster.

An executor cuts a batch of scenarios into one contiguous chunk per worker and runs each
chunk as one side-by-side group (:func:`~herdsman.service.tuning.evaluation.evaluate_scenarios`).
A scenario's slot, not its chunk, fixes where it runs, so every executor gives the same
results for the same scenarios (on the reduced-order plant, to the last bit).

* :class:`InProcessExecutor` — the whole batch as one group, here.
* :class:`ProcessExecutor` — ``workers`` processes of this machine (the default).
* :class:`RayExecutor` — the tasks of a Ray cluster (``pip install 'herdsman[ray]'``):
  ``address=None`` starts a local Ray instance, ``"auto"`` or ``"ray://host:10001"``
  joins a running cluster. Ray is imported only when this executor is made.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from collections.abc import Sequence
from typing import Any, Protocol

from herdsman.config import TeamConfig
from herdsman.controller.tuning.objective import ObjectiveWeights
from herdsman.service.tuning.evaluation import (
    Scenario,
    ScenarioResult,
    TuningError,
    evaluate_scenarios,
)

__all__ = [
    "Executor",
    "InProcessExecutor",
    "ProcessExecutor",
    "RayExecutor",
    "chunked",
    "make_executor",
]


class Executor(Protocol):
    """Runs batches of scenarios and returns their results in order."""

    def evaluate(
        self,
        base: TeamConfig,
        scenarios: Sequence[Scenario],
        *,
        duration_s: float,
        weights: ObjectiveWeights,
    ) -> list[ScenarioResult]:
        """One result per scenario, in the order given."""
        ...

    def close(self) -> None:
        """Release workers (the executor is not used again)."""
        ...


def chunked(scenarios: Sequence[Scenario], parts: int) -> list[list[Scenario]]:
    """``scenarios`` cut into at most ``parts`` contiguous chunks of near-equal size."""
    count = max(1, min(parts, len(scenarios)))
    size, extra = divmod(len(scenarios), count)
    chunks, start = [], 0
    for index in range(count):
        stop = start + size + (1 if index < extra else 0)
        chunks.append(list(scenarios[start:stop]))
        start = stop
    return [chunk for chunk in chunks if chunk]


def _evaluate_chunk(
    base: TeamConfig, scenarios: list[Scenario], duration_s: float, weights: ObjectiveWeights
) -> list[ScenarioResult]:
    return evaluate_scenarios(base, scenarios, duration_s=duration_s, weights=weights)


class InProcessExecutor:
    """Every batch as one side-by-side group in this process."""

    def evaluate(
        self,
        base: TeamConfig,
        scenarios: Sequence[Scenario],
        *,
        duration_s: float,
        weights: ObjectiveWeights,
    ) -> list[ScenarioResult]:
        """One result per scenario, in order."""
        return _evaluate_chunk(base, list(scenarios), duration_s, weights)

    def close(self) -> None:
        """Nothing to release."""


class ProcessExecutor:
    """Batches cut into ``workers`` chunks, each run in a worker process of this machine.

    Workers are started with ``spawn`` (a fresh interpreter each): a forked child of a
    process whose compiled kernels used OpenMP threads can hang.

    Raises:
        ValueError: fewer than one worker.
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {workers}")
        self.workers = workers
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        )

    def evaluate(
        self,
        base: TeamConfig,
        scenarios: Sequence[Scenario],
        *,
        duration_s: float,
        weights: ObjectiveWeights,
    ) -> list[ScenarioResult]:
        """One result per scenario, in order."""
        futures = [
            self._pool.submit(_evaluate_chunk, base, chunk, duration_s, weights)
            for chunk in chunked(scenarios, self.workers)
        ]
        return [result for future in futures for result in future.result()]

    def close(self) -> None:
        """Stop the worker processes."""
        self._pool.shutdown(cancel_futures=True)


class RayExecutor:
    """Batches cut into ``workers`` chunks, each a task of a Ray cluster.

    Args:
        workers: Chunks per batch (at most this many tasks run at once).
        address: Cluster to join (``"auto"``, ``"ray://host:port"``), or None to start
            a local instance.

    Raises:
        TuningError: Ray is not installed (``pip install 'herdsman[ray]'``).
        ValueError: fewer than one worker.
    """

    def __init__(self, workers: int, address: str | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {workers}")
        try:
            import ray
        except ImportError as err:
            raise TuningError("the ray executor needs Ray: pip install 'herdsman[ray]'") from err
        self.workers = workers
        self._ray: Any = ray
        self._started = not ray.is_initialized()
        if self._started:
            ray.init(address=address, num_cpus=None if address else workers, log_to_driver=False)
        self._task = ray.remote(_evaluate_chunk)

    def evaluate(
        self,
        base: TeamConfig,
        scenarios: Sequence[Scenario],
        *,
        duration_s: float,
        weights: ObjectiveWeights,
    ) -> list[ScenarioResult]:
        """One result per scenario, in order."""
        ray = self._ray
        base_ref = ray.put(base)
        refs = [
            self._task.remote(base_ref, chunk, duration_s, weights)
            for chunk in chunked(scenarios, self.workers)
        ]
        return [result for chunk in ray.get(refs) for result in chunk]

    def close(self) -> None:
        """Leave the cluster (shut the local instance down if this executor started it)."""
        if self._started:
            self._ray.shutdown()


def make_executor(kind: str, *, workers: int, address: str | None = None) -> Executor:
    """The executor ``kind`` names: ``"process"``, ``"ray"`` or ``"inline"``.

    Raises:
        TuningError: an unknown kind, or Ray missing for ``"ray"``.
    """
    if kind == "inline":
        return InProcessExecutor()
    if kind == "process":
        return ProcessExecutor(workers) if workers > 1 else InProcessExecutor()
    if kind == "ray":
        return RayExecutor(workers, address)
    raise TuningError(f"unknown executor {kind!r}: use 'process', 'ray' or 'inline'")
