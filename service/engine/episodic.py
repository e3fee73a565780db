"""One iteration of an episodic job (every algorithm told one return per candidate)::

    X = opt.ask() -> pool: the incumbent (the optimizer's mean) on training and
    validation scenarios, and every candidate on the training scenarios
    -> opt.tell(X, training values) -> objective.update(results)

The runner counts and writes what it returns (:class:`IterationOutcome`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from polsearch.service.engine.job import Iteration, RunningJob, Tasks
from polsearch.service.engine.progress import IterationOutcome, held_out_bid
from polsearch.service.engine.rows import aggregate_or_none, evaluation_row
from polsearch.service.engine.tasks import EvaluationTask, evaluate_task
from polsearch.service.spec.build import scenario_aggregate
from polsearch.simulators.aggregate import ScenarioAggregate


class EpisodicIteration:
    """``yield from iterate(index, job)``: one ask/evaluate/tell round; None when ``job.halt`` was set meanwhile."""

    def __init__(self, settings: Any) -> None:
        self.settings = settings

    def __call__(self, index: int, job: RunningJob) -> Iteration:
        optimizer, objective, aggregate = job.optimizer, job.objective, scenario_aggregate(job.spec)
        train, held_out = job.scenarios.training(index), job.scenarios.validation
        incumbent = optimizer.mean.copy()
        X = optimizer.ask()
        outcomes = yield Tasks(evaluate_task, iteration_tasks(objective, X, incumbent, train, held_out))
        if job.halt.is_set():  # cancelled, out of time or stopping: the batch was cut short
            return None

        rows, train_results, told = [], [], []
        for i, (x, outcome) in enumerate(zip(X, outcomes[1:])):
            row = evaluation_row(i, x, outcome.value if outcome.ok else None, seeds=train,
                                 wall_s=outcome.wall_s or 0.0,
                                 error=None if outcome.ok else outcome.error or "evaluation failed",
                                 aggregate=aggregate)
            rows.append(row)
            if row["status"] == "ok":
                results = list(outcome.value)
                train_results.extend(results)
                told.append(aggregate(results, training=True))
            else:
                told.append(math.nan)
        incumbent_value, validation_value, incumbent_error = _incumbent_values(outcomes[0], len(train), aggregate)

        metadata = objective.metadata()  # what the candidates of this iteration were evaluated with
        optimizer.tell(X, np.array(told, dtype=float))
        objective.update(train_results)

        stats: dict[str, Any] = {"popsize": len(rows), "failed": sum(r["status"] == "failed" for r in rows)}
        stats.update(dict(getattr(optimizer, "stats", None) or {}))
        if incumbent_error:
            stats["incumbent_error"] = incumbent_error
        return IterationOutcome(rows, stats, incumbent=incumbent_value, validation=validation_value,
                                metadata=metadata,
                                best_from=held_out_bid(job.spec, incumbent.tolist(), validation_value))


def iteration_tasks(objective: Any, X: np.ndarray, incumbent: np.ndarray, train: list[int],
                    held_out: list[int]) -> list[EvaluationTask]:
    """The pool's tasks of one iteration: the incumbent on training + validation seeds first, then each candidate.

    The incumbent's task is the longest (it has the held-out seeds too): handed
    out first, it ends with the candidates instead of after them, so that no
    worker idles at the end of the iteration.
    """
    tasks = [EvaluationTask(objective, tuple(map(float, incumbent)), tuple(train + held_out))]
    tasks.extend(EvaluationTask(objective, tuple(map(float, x)), tuple(train)) for x in X)
    return tasks


def _incumbent_values(outcome: Any, n_train: int,
                      aggregate: ScenarioAggregate) -> tuple[float | None, float | None, str | None]:
    """(training value, validation value, error) of the incumbent's evaluation on training + validation seeds."""
    if not outcome.ok:
        return None, None, outcome.error
    try:
        results = list(outcome.value)
        return aggregate_or_none(results[:n_train], aggregate), aggregate_or_none(results[n_train:], aggregate), None
    except Exception as exc:
        return None, None, f"{type(exc).__name__}: {exc}"

