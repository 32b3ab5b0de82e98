"""Simulated annealing over bounded parameters, many chains evaluated as one batch.

The paper tuned its herding gains and look-ahead time by simulated annealing because
hand-set gains did not carry across character types. Evaluating one candidate at a time
wastes a vectorised plant, so :class:`BatchAnnealer` runs ``chains`` independent Markov
chains side by side: every step proposes one candidate per chain and hands all of them
to the objective in one call (which can simulate them as one group), then accepts or
rejects each by the Metropolis rule (Kirkpatrick, Gelatt & Vecchi, "Optimization by
simulated annealing", Science 1983).

* **Temperature** falls geometrically within a restart, from ``initial_temperature`` to
  ``final_temperature`` over ``steps_per_restart`` steps: ``T_k = T_0 (T_f/T_0)^(k/(K-1))``.
* **Proposals** are Gaussian per parameter, with standard deviation ``scale × (high − low)``
  shrunk by ``sqrt(T_k / T_0)`` as the chains cool, and reflected at the bounds, so every
  candidate is inside them.
* **Starts**: every chain at the parameters' starts, or (``spread_starts``) the first one
  there and the others drawn uniformly within the bounds.
* **Population resampling** (``resample``): after each step the chains are drawn anew
  from themselves with Boltzmann weights at the current temperature (population
  annealing: Hukushima & Iba, "Population annealing and its application to a spin glass",
  AIP Conf. Proc. 690, 2003), so the batch concentrates where the objective is low.
* **Restarts**: after each restart's steps every chain starts again from the best point
  found so far, at the initial temperature (the best so far is always kept).
* **Reproducible and resumable**: all draws come from one seeded generator; after every
  step the whole state (chains, best, step, the generator's state) can be written to a
  JSON checkpoint, and a run resumed from it continues exactly as the uninterrupted run
  would have.

scipy's ``dual_annealing`` evaluates one point at a time and cannot be checkpointed, which
is why this is written here.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from herdsman.controller.hal.types import FloatArray

__all__ = ["AnnealingResult", "AnnealingSchedule", "BatchAnnealer", "TunedParameter"]

_CHECKPOINT_VERSION: Final = 1


@dataclass(frozen=True)
class TunedParameter:
    """One parameter the annealer may change, within its bounds.

    Attributes:
        name: What it is (a dotted team-file key, say).
        low: Smallest value.
        high: Largest value.
        scale: Proposal standard deviation at the initial temperature, as a fraction of
            ``high - low``.
        start: Where the chains start (default: the middle of the bounds).

    Raises:
        ValueError: bounds not finite or not ``low < high``, a scale not in (0, 1], or a
            start outside the bounds.
    """

    name: str
    low: float
    high: float
    scale: float = 0.1
    start: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"{self.name}: bounds must be finite with low < high")
        if not 0.0 < self.scale <= 1.0:
            raise ValueError(f"{self.name}: scale must be in (0, 1], got {self.scale}")
        if self.start is not None and not self.low <= self.start <= self.high:
            raise ValueError(
                f"{self.name}: start {self.start} is outside [{self.low}, {self.high}]"
            )

    @property
    def initial(self) -> float:
        """The starting value."""
        return self.start if self.start is not None else (self.low + self.high) / 2.0


@dataclass(frozen=True)
class AnnealingSchedule:
    """How long and how hot.

    Attributes:
        initial_temperature: Temperature at the start of every restart (objective units).
        final_temperature: Temperature at its last step (> 0, below the initial one).
        steps_per_restart: Steps from hot to cold.
        restarts: How many times the chains cool down (1: no restart).

    Raises:
        ValueError: temperatures not ``0 < final < initial``, or counts below 1 (2 steps).
    """

    initial_temperature: float = 1.0
    final_temperature: float = 1e-3
    steps_per_restart: int = 50
    restarts: int = 1

    def __post_init__(self) -> None:
        if not 0.0 < self.final_temperature < self.initial_temperature < math.inf:
            raise ValueError("temperatures must satisfy 0 < final < initial")
        if self.steps_per_restart < 2 or self.restarts < 1:
            raise ValueError("steps_per_restart must be ≥ 2 and restarts ≥ 1")

    @property
    def total_steps(self) -> int:
        """Steps over every restart."""
        return self.steps_per_restart * self.restarts

    def temperature(self, step: int) -> float:
        """The temperature at ``step`` (0-based, counted over all restarts)."""
        k = step % self.steps_per_restart
        ratio = self.final_temperature / self.initial_temperature
        return float(self.initial_temperature * ratio ** (k / (self.steps_per_restart - 1)))


@dataclass
class AnnealingResult:
    """Where the annealer stands.

    Attributes:
        best: The best point found, by parameter name.
        best_value: Its objective value (lower is better).
        step: Steps done.
        evaluations: Candidates evaluated (chains × steps, plus the starts).
        history: Best value after each step.
        current: Each chain's current value.
    """

    best: dict[str, float]
    best_value: float
    step: int
    evaluations: int
    history: list[float] = field(default_factory=list)
    current: list[float] = field(default_factory=list)


Objective = Callable[[FloatArray], FloatArray]
"""(B, P) candidates → (B,) values, lower better; a non-finite value counts as +inf."""


class BatchAnnealer:
    """Simulated annealing with ``chains`` chains evaluated together (module docstring).

    Args:
        parameters: What is tuned.
        objective: Evaluates a (chains, parameters) batch at once.
        schedule: Temperatures, steps and restarts.
        chains: Chains run side by side (the batch size).
        seed: Seed of every draw.
        relative_temperature: Read the schedule's temperatures as fractions of the start's
            value (its magnitude; 1 if it is 0 or not finite), so one schedule suits
            objectives of any scale.
        spread_starts: Start the first chain at the parameters' starts and every other
            chain at a point drawn uniformly within the bounds, so the chains explore the
            whole box before they cool instead of all leaving from one point.
        resample: After each step, draw the chains anew from themselves with weights
            ``exp(−(f − f_min) / T)`` (population annealing): chains in poor regions are
            replaced by copies of good ones, more so as the temperature falls.

    Raises:
        ValueError: no parameters, duplicate names, or fewer than 1 chain.
    """

    def __init__(
        self,
        parameters: Sequence[TunedParameter],
        objective: Objective,
        *,
        schedule: AnnealingSchedule,
        chains: int = 8,
        seed: int = 0,
        relative_temperature: bool = False,
        spread_starts: bool = False,
        resample: bool = False,
    ) -> None:
        if not parameters:
            raise ValueError("nothing to tune: no parameters")
        names = [p.name for p in parameters]
        if len(set(names)) != len(names):
            raise ValueError("parameter names must be unique")
        if chains < 1:
            raise ValueError(f"chains must be ≥ 1, got {chains}")
        self.parameters = tuple(parameters)
        self.schedule = schedule
        self.chains = chains
        self._resample = resample
        self._objective = objective
        self._low = np.array([p.low for p in parameters])
        self._high = np.array([p.high for p in parameters])
        self._sigma = np.array([p.scale for p in parameters]) * (self._high - self._low)
        self._rng = np.random.default_rng(seed)
        self._step = 0
        self._evaluations = 0
        self._x = np.tile([p.initial for p in parameters], (chains, 1)).astype(np.float64)
        if spread_starts and chains > 1:
            draws = self._rng.random((chains - 1, len(self.parameters)))
            self._x[1:] = self._low + draws * (self._high - self._low)
        self._f = self._evaluate(self._x)
        best = int(np.argmin(self._f))
        self._best_x = self._x[best].copy()
        self._best_f = float(self._f[best])
        self._history: list[float] = []
        magnitude = abs(self._best_f)
        self._temperature_unit = (
            magnitude
            if relative_temperature and math.isfinite(magnitude) and magnitude > 0
            else 1.0
        )

    # --- running -----------------------------------------------------------------------------

    def run(
        self,
        *,
        checkpoint: Path | None = None,
        on_step: Callable[[AnnealingResult, float], None] | None = None,
        max_steps: int | None = None,
    ) -> AnnealingResult:
        """Step until the schedule ends (or ``max_steps`` more steps); the result so far.

        Args:
            checkpoint: Written (atomically) after every step; see :meth:`resume`.
            on_step: Called after every step with the result and the temperature (a
                progress bar).
            max_steps: Stop after this many steps of this call (an interrupted run).
        """
        done = 0
        while self._step < self.schedule.total_steps and (max_steps is None or done < max_steps):
            temperature = self._advance()
            done += 1
            if checkpoint is not None:
                self.save(checkpoint)
            if on_step is not None:
                on_step(self.result(), temperature)
        return self.result()

    def _advance(self) -> float:
        schedule = self.schedule
        if self._step > 0 and self._step % schedule.steps_per_restart == 0:
            # A restart: every chain from the best point so far.
            self._x[:] = self._best_x
            self._f[:] = self._best_f
        temperature = schedule.temperature(self._step) * self._temperature_unit
        shrink = math.sqrt(schedule.temperature(self._step) / schedule.initial_temperature)
        step = self._rng.normal(0.0, 1.0, self._x.shape) * (self._sigma * shrink)
        candidate = _reflect(self._x + step, self._low, self._high)
        value = self._evaluate(candidate)
        # Metropolis: always take a better candidate, a worse one with exp(-Δ/T).
        delta = value - self._f
        accept = (delta <= 0.0) | (
            self._rng.random(self.chains) < np.exp(-np.maximum(delta, 0.0) / temperature)
        )
        self._x[accept] = candidate[accept]
        self._f[accept] = value[accept]
        best = int(np.argmin(value))
        if value[best] < self._best_f:
            self._best_f = float(value[best])
            self._best_x = candidate[best].copy()
        if self._resample:
            self._resample_chains(temperature)
        self._step += 1
        self._history.append(self._best_f)
        return temperature

    def _resample_chains(self, temperature: float) -> None:
        """Systematic resampling of the chains by their Boltzmann weights."""
        finite = np.isfinite(self._f)
        if not finite.any():
            return
        excess = np.where(finite, self._f - self._f[finite].min(), np.inf)
        weight = np.exp(-excess / temperature)
        cumulative = np.cumsum(weight / weight.sum())
        cumulative[-1] = 1.0
        positions = (self._rng.random() + np.arange(self.chains)) / self.chains
        chosen = np.searchsorted(cumulative, positions)
        self._x = self._x[chosen].copy()
        self._f = self._f[chosen].copy()

    def _evaluate(self, candidates: FloatArray) -> FloatArray:
        values = np.asarray(self._objective(candidates.copy()), dtype=np.float64)
        if values.shape != (candidates.shape[0],):
            raise ValueError(
                f"the objective must return shape ({candidates.shape[0]},), got {values.shape}"
            )
        self._evaluations += candidates.shape[0]
        return np.where(np.isfinite(values), values, np.inf)

    def result(self) -> AnnealingResult:
        """The best point so far and the progress."""
        return AnnealingResult(
            best={p.name: float(v) for p, v in zip(self.parameters, self._best_x, strict=True)},
            best_value=self._best_f,
            step=self._step,
            evaluations=self._evaluations,
            history=list(self._history),
            current=self._f.tolist(),
        )

    # --- checkpoints -------------------------------------------------------------------------

    def save(self, path: Path) -> None:
        """Write the whole state to ``path`` (via a temporary file and a rename)."""
        state: dict[str, Any] = {
            "version": _CHECKPOINT_VERSION,
            "parameters": [p.name for p in self.parameters],
            "chains": self.chains,
            "step": self._step,
            "evaluations": self._evaluations,
            "x": self._x.tolist(),
            "f": [v if math.isfinite(v) else None for v in self._f.tolist()],
            "best_x": self._best_x.tolist(),
            "best_f": self._best_f if math.isfinite(self._best_f) else None,
            "history": [v if math.isfinite(v) else None for v in self._history],
            "rng": self._rng.bit_generator.state,
            "temperature_unit": self._temperature_unit,
        }
        temporary = path.with_name(path.name + ".tmp")
        temporary.write_text(json.dumps(state))
        os.replace(temporary, path)

    def resume(self, path: Path) -> None:
        """Take up the state saved in ``path`` (same parameters and chains).

        Everything the constructor set up (the chains' starts and their evaluation, the
        seeded generator) is replaced by the saved state, so the seed given to a resuming
        annealer does not matter.

        Raises:
            ValueError: a checkpoint of another version, other parameters or chain count.
        """
        state = json.loads(path.read_text())
        if state.get("version") != _CHECKPOINT_VERSION:
            raise ValueError(f"{path}: not a checkpoint of this version")
        if (
            state["parameters"] != [p.name for p in self.parameters]
            or state["chains"] != self.chains
        ):
            raise ValueError(f"{path}: a checkpoint of other parameters or chain count")

        def floats(values: list[float | None]) -> FloatArray:
            return np.array([math.inf if v is None else v for v in values], dtype=np.float64)

        self._step = int(state["step"])
        self._evaluations = int(state["evaluations"])
        self._x = np.array(state["x"], dtype=np.float64)
        self._f = floats(state["f"])
        self._best_x = np.array(state["best_x"], dtype=np.float64)
        self._best_f = math.inf if state["best_f"] is None else float(state["best_f"])
        self._history = floats(state["history"]).tolist()
        self._rng.bit_generator.state = state["rng"]
        self._temperature_unit = float(state["temperature_unit"])


def _reflect(values: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Fold values back into ``[low, high]`` by reflection at the bounds."""
    span = high - low
    folded = np.mod(values - low, 2.0 * span)
    return low + np.where(folded > span, 2.0 * span - folded, folded)
