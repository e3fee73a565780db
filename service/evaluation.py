"""The unit of work of the pool: one parameter vector on a list of scenario seeds.

:func:`evaluate_task` is a module-level function (the pool pickles it by
reference and runs it in a worker process); this module imports nothing of
the web or database layers, so workers start light.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from simulators.objective import Objective, ScenarioResult
from simulators.rollout import evaluate

TRAIN_SEED_RANGE = (0, 2**30)
VALIDATION_SEED_RANGE = (2**30, 2**31)


@dataclass(frozen=True)
class EvaluationTask:
    """``theta`` of ``objective`` to be evaluated on each of ``seeds``."""

    objective: Objective
    theta: tuple[float, ...]
    seeds: tuple[int, ...]


def evaluate_task(task: EvaluationTask) -> list[ScenarioResult]:
    """Run one task in a worker: one :class:`ScenarioResult` per seed."""
    return evaluate(task.objective, np.asarray(task.theta, dtype=float), task.seeds)


def training_seeds(seed: int, count: int, iteration: int | None = None) -> list[int]:
    """The job's PEGASUS training scenarios: fixed (``iteration=None``) or resampled for ``iteration``.

    Training and validation seeds come from disjoint ranges, so the held-out
    set never overlaps a training set, fixed or resampled.
    """
    key = [seed, 0] if iteration is None else [seed, 2, iteration]
    return _draw(np.random.default_rng(key), count, TRAIN_SEED_RANGE)


def validation_seeds(seed: int, count: int) -> list[int]:
    """The job's held-out validation scenarios (fixed for the whole job)."""
    return _draw(np.random.default_rng([seed, 1]), count, VALIDATION_SEED_RANGE)


def _draw(rng: np.random.Generator, count: int, bounds: tuple[int, int]) -> list[int]:
    """``count`` distinct integers in ``[low, high)``."""
    low, high = bounds
    return [int(v) + low for v in rng.choice(high - low, size=count, replace=False)]


def scenario_summary(results: Sequence[ScenarioResult]) -> dict:
    """Per-scenario returns, total steps, and metrics over scenarios.

    A metric that is a number (or flag) in every scenario is averaged (a flag
    becomes the share of scenarios where it was true); any other metric is kept
    as the list of its per-scenario values.
    """
    returns = [float(r.value) for r in results]
    metrics: dict = {}
    keys = {k for r in results for k in r.metrics}
    for key in sorted(keys):
        values = [r.metrics.get(key) for r in results]
        if all(isinstance(v, (int, float, np.integer, np.floating)) for v in values):
            metrics[key] = float(np.mean([float(v) for v in values]))
        else:
            metrics[key] = values
    return {"returns": returns, "steps": int(sum(int(r.steps) for r in results)), "metrics": metrics}
