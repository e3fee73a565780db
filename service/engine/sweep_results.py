"""A sweep's leaderboard and rung decisions, from its stored decisions (no job rows needed).

Each configuration is ranked at the highest rung it was judged at (a higher
rung first), by the mean over the sweep's seeds of its held-out (or
incumbent) values there, with a percentile bootstrap interval over seeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from polsearch.service.analysis import statistics
from polsearch.service.engine.sweeps import SweepState, highest_rungs
from polsearch.service.spec.sweep import SweepSpec, configured

BOOTSTRAP_RESAMPLES = 1000
INTERVALS = 20  # leaderboard rows with a bootstrap interval (about 20 ms each)


def leaderboard(spec: SweepSpec, state: SweepState) -> list[dict[str, Any]]:
    """Every judged configuration, best first: values, rung, budget, per-seed values, mean, and for the
    first :data:`INTERVALS` rows the bootstrap interval of the mean (None beyond: bounded work per request)."""
    budgets, rows = spec.schedule.budgets, []
    for config, (rung, values) in highest_rungs(state).items():
        rows.append({"config": config, "values": state.configs[config]["values"], "rung": rung,
                     "budget": budgets[rung], "seed_values": values, "interval": None,
                     "mean": None if values is None else float(np.mean(values))})
    rows.sort(key=lambda r: (r["mean"] is None, -r["rung"], -(r["mean"] or 0.0), r["config"]))
    rng = np.random.default_rng(spec.bootstrap_seed)
    for row in rows[:INTERVALS]:
        if row["mean"] is not None:
            array = np.asarray(row["seed_values"], dtype=float)
            row["interval"] = (list(statistics.bootstrap_interval(array, statistics.mean, rng, BOOTSTRAP_RESAMPLES))
                               if array.size > 1 else [row["mean"], row["mean"]])
    return rows


def rung_decisions(spec: SweepSpec, state: SweepState) -> list[dict[str, Any]]:
    """Per rung: its budget, its entries in order (configuration, mean once judged) and whom it promoted."""
    rungs = []
    for k, (budget, entries) in enumerate(zip(spec.schedule.budgets, state.rungs)):
        promoted = [e["config"] for e in state.rungs[k + 1]] if k + 1 < len(state.rungs) else []
        rungs.append({"budget": budget, "judged": state.judged[k], "promoted": promoted,
                      "entries": [{"config": e["config"], "judged": i < state.judged[k],
                                   "mean": None if e["values"] is None else float(np.mean(e["values"]))}
                                  for i, e in enumerate(entries)]})
    return rungs


def best_spec(spec: SweepSpec, state: SweepState) -> dict[str, Any] | None:
    """The base job spec with the leader's values at the full budget (None before any configuration is judged)."""
    board = [row for row in leaderboard(spec, state) if row["mean"] is not None]
    if not board:
        return None
    leader = board[0]
    return configured(spec.base.model_dump(mode="json"), leader["values"], seed=spec.seeds[0],
                      resource=spec.schedule.resource, budget=spec.schedule.max_budget,
                      name=f"{spec.name[:150]}/best")
