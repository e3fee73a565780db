"""The rows an iteration writes: one evaluation row per scored parameter vector, and the curve's statistics.

Every iteration strategy (episodic, trajectory, ask/tell) builds its
evaluation rows here, so a row means the same whoever evaluated it.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from polsearch.common.jsonable import finite_or_none
from polsearch.simulators.aggregate import MEAN, ScenarioAggregate
from polsearch.simulators.objective import ScenarioResult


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


def evaluation_row(index: int, params: Sequence[float], results: Sequence[ScenarioResult] | None, *,
                   seeds: Sequence[int | None], wall_s: float, error: str | None = None,
                   aggregate: ScenarioAggregate = MEAN) -> dict[str, Any]:
    """The evaluation row of one parameter vector from its per-scenario results, or failed with ``error``.

    The row is ``ok`` with the ``aggregate`` of its returns (the job's; the
    mean by default) as ``value`` when every scenario's return is finite; a
    result the objective made unusable, or a non-finite return (named by its
    scenario seed), fails the row.
    """
    row: dict[str, Any] = {"index": index, "params": [float(v) for v in params], "value": None, "returns": [],
                           "seeds": [None if s is None else int(s) for s in seeds],
                           "steps": 0, "metrics": {}, "status": "failed", "error": None, "wall_s": float(wall_s)}
    if error is not None:
        row["error"] = error
        return row
    try:
        results = list(results or ())
        summary = scenario_summary(results)
        value = aggregate(results)
    except Exception as exc:  # the objective returned something unusable
        row["error"] = f"unusable result: {type(exc).__name__}: {exc}"
        return row
    row.update(returns=summary["returns"], steps=summary["steps"], metrics=summary["metrics"])
    if not math.isfinite(value):
        bad = [s for s, r in zip(seeds, summary["returns"]) if not math.isfinite(r)]
        row["error"] = f"non-finite return on scenario seed(s) {bad}"
        return row
    row.update(value=float(value), status="ok")
    return row


def row_values(rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """The rows' values, NaN for a failed row (what the optimizer is told for it)."""
    return np.array([math.nan if r["value"] is None else r["value"] for r in rows], dtype=float)


def curve_statistics(values: Sequence[float]) -> dict[str, float | None]:
    """``best``, ``mean`` and ``std`` of the finite values of an iteration (None when there is none)."""
    array = np.asarray(values, dtype=float)
    finite = array[np.isfinite(array)]
    if not finite.size:
        return {"best": None, "mean": None, "std": None}
    return {"best": float(finite.max()), "mean": float(finite.mean()), "std": float(finite.std())}


def aggregate_or_none(results: Sequence[ScenarioResult], aggregate: ScenarioAggregate = MEAN) -> float | None:
    """The ``aggregate`` (mean by default) of ``results``' returns, None when there are none or one is not finite."""
    return finite_or_none(aggregate(results)) if results else None
