"""A job's counters, its best, its learning-curve row and its stop rules: the same for every iteration strategy.

Each strategy (episodic, trajectory, ask/tell) hands an
:class:`IterationOutcome` to :meth:`JobProgress.record`, which returns the
iteration row and the job row's new counters; :meth:`JobProgress.verdict`
then says whether the job ends. The budget keys mean, for every job:

- ``max_evaluations``: evaluation rows written (candidates; a trajectory job
  writes one per iteration, its incumbent);
- ``max_iterations``: iterations completed;
- ``max_timesteps``: simulator steps the optimizer learned from (a trajectory
  job does not start a batch that would pass it);
- ``max_seconds``: the iterations' summed wall time;
- ``target``: an iteration's incumbent value (the optimizer's mean, scored
  on the training scenarios) reached it.

The job's best is the evaluation row with the highest value ever written
(the first of equal values), with the metadata that rebuilds its controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

from polsearch.common.jsonable import jsonable
from polsearch.service.engine.rows import curve_statistics, row_values


@dataclass
class IterationOutcome:
    """What one iteration produced, before it is counted and written.

    rows: the evaluation rows (see :func:`polsearch.service.engine.rows.evaluation_row`).
    stats: the iteration's statistics (the optimizer's, population size, errors).
    incumbent, validation: the incumbent's training and held-out values (None: not scored).
    metadata: what rebuilds a row's controller, stored with the job's best when a row becomes it.
    curve_values: what the curve's best/mean/std summarize (None: the rows' values).
    timesteps: the job's timesteps after this iteration (None: add the ok rows' steps).
    best_from: the rows the job's best is picked from (None: ``rows``); the incumbent with its held-out
        value when the job selects by validation (``pegasus.select``).
    """

    rows: list[dict[str, Any]]
    stats: dict[str, Any]
    incumbent: float | None = None
    validation: float | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    curve_values: Sequence[float] | None = None
    timesteps: int | None = None
    best_from: list[dict[str, Any]] | None = None


@dataclass(frozen=True)
class JobEnd:
    """How a job ends: ``succeeded`` (with the budget keys reached), ``failed`` (with an error) or ``cancelled``."""

    state: str
    error: str | None = None
    stop_reason: dict[str, Any] | None = None


def progress_dict(*, iterations: int, evaluations: int, timesteps: int, elapsed_s: float, failed: int,
                  budget: dict[str, Any]) -> dict[str, Any]:
    """A job's progress: counters and the fraction of its tightest countable budget (None if only a target)."""
    done = {"max_evaluations": evaluations, "max_iterations": iterations, "max_timesteps": timesteps,
            "max_seconds": elapsed_s}
    fractions = [done[k] / budget[k] for k in done if budget.get(k)]
    return {"iterations": iterations, "evaluations": evaluations, "timesteps": timesteps,
            "failed_evaluations": failed, "elapsed_s": elapsed_s,
            "fraction": min(1.0, max(fractions)) if fractions else None}


@dataclass
class JobProgress:
    """A job's counters as last written to its row, and what the stop rules need."""

    next_index: int
    evaluations: int
    failed: int
    timesteps: int
    elapsed_s: float
    best_params: list[float] | None
    best_value: float | None
    best_iteration: int | None
    last_incumbent: float | None = None
    last_error: str | None = None

    @classmethod
    def of(cls, job: Any, *, last_incumbent: float | None = None) -> JobProgress:
        """The counters of a job row (fresh, or resumed with its last iteration's incumbent value)."""
        return cls(next_index=job.iterations, evaluations=job.evaluations, failed=job.failed_evaluations,
                   timesteps=job.timesteps, elapsed_s=job.elapsed_s, best_params=job.best_params,
                   best_value=job.best_value, best_iteration=job.best_iteration, last_incumbent=last_incumbent)

    def record(self, index: int, outcome: IterationOutcome, wall_s: float) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(iteration row, job row updates)`` of iteration ``index``: counters, curve, and the best if beaten."""
        rows = outcome.rows
        ok = [r for r in rows if r["status"] == "ok"]
        timesteps = (self.timesteps + sum(int(r["steps"]) for r in ok) if outcome.timesteps is None
                     else int(outcome.timesteps))
        updates: dict[str, Any] = {
            "iterations": index + 1, "evaluations": self.evaluations + len(rows),
            "failed_evaluations": self.failed + len(rows) - len(ok), "timesteps": timesteps,
            "elapsed_s": self.elapsed_s + wall_s,
        }
        bids = ok if outcome.best_from is None else outcome.best_from
        top = max(bids, key=lambda r: r["value"], default=None)  # max keeps the first of equal values
        if top is not None and (self.best_value is None or top["value"] > self.best_value):
            updates.update(best_params=list(top["params"]), best_value=float(top["value"]), best_iteration=index,
                           best_metadata=jsonable(outcome.metadata))
        values = row_values(rows) if outcome.curve_values is None else outcome.curve_values
        iteration = {"index": index, "evaluations": updates["evaluations"], "timesteps": timesteps,
                     **curve_statistics(values), "incumbent": outcome.incumbent, "validation": outcome.validation,
                     "wall_s": wall_s, "stats": outcome.stats}
        return iteration, updates

    def apply(self, updates: dict[str, Any], outcome: IterationOutcome) -> None:
        """Adopt what was written for an iteration."""
        self.next_index, self.evaluations = updates["iterations"], updates["evaluations"]
        self.failed, self.timesteps, self.elapsed_s = (updates["failed_evaluations"], updates["timesteps"],
                                                       updates["elapsed_s"])
        if "best_value" in updates:
            self.best_params, self.best_value = updates["best_params"], updates["best_value"]
            self.best_iteration = updates["best_iteration"]
        self.last_incumbent = outcome.incumbent
        self.last_error = next((r["error"] for r in reversed(outcome.rows) if r["error"]), None) or self.last_error

    def stop_reason(self, budget: Any, optimizer: Any, eval_cap: int, *,
                    upcoming_timesteps: int = 0) -> dict[str, Any] | None:
        """Which limits are reached before the next iteration (None: go on).

        ``upcoming_timesteps``: the steps the next iteration would take (a
        trajectory batch); ``max_timesteps`` is reached when they do not fit.
        """
        reached = self.limits_reached(budget, eval_cap, upcoming_timesteps=upcoming_timesteps)
        if not reached:
            reached.update({f"optimizer:{k}": v for k, v in optimizer.stop_reasons().items()})
        return jsonable(reached) or None

    def limits_reached(self, budget: Any, eval_cap: int, *, upcoming_timesteps: int = 0) -> dict[str, Any]:
        """The budget's limits (and the stored-rows cap) reached before the next iteration, with their values."""
        reached = {}
        if budget.max_evaluations is not None and self.evaluations >= budget.max_evaluations:
            reached["max_evaluations"] = budget.max_evaluations
        if budget.max_iterations is not None and self.next_index >= budget.max_iterations:
            reached["max_iterations"] = budget.max_iterations
        if budget.max_timesteps is not None and (self.timesteps >= budget.max_timesteps or
                                                 self.timesteps + upcoming_timesteps > budget.max_timesteps):
            reached["max_timesteps"] = budget.max_timesteps
        if self.out_of_time(budget):
            reached["max_seconds"] = budget.max_seconds
        if budget.target is not None and self.last_incumbent is not None and self.last_incumbent >= budget.target:
            reached["target"] = budget.target
        if self.evaluations >= eval_cap:
            reached["stored_evaluations_cap"] = eval_cap
        return reached

    def out_of_time(self, budget: Any, running_s: float = 0.0) -> bool:
        """Whether ``max_seconds`` is reached, counting ``running_s`` of an iteration in progress."""
        return budget.max_seconds is not None and self.elapsed_s + running_s >= budget.max_seconds

    def verdict(self, budget: Any, optimizer: Any, settings: Any, *, cancelled: bool = False,
                upcoming_timesteps: int = 0) -> JobEnd | None:
        """How the job ends now, if it does: cancelled, failed (too many failed evaluations), or a limit reached."""
        if cancelled:
            return JobEnd("cancelled")
        error = settings.failure_error(self.failed, self.evaluations, self.last_error)
        if error:
            return JobEnd("failed", error=error)
        reason = self.stop_reason(budget, optimizer, settings.max_evaluations, upcoming_timesteps=upcoming_timesteps)
        return JobEnd("succeeded", stop_reason=reason) if reason else None

    def public(self, budget: Any) -> dict[str, Any]:
        """Iterations, evaluations, timesteps and the fraction of the budget used (as the API shows them)."""
        return progress_dict(iterations=self.next_index, evaluations=self.evaluations, timesteps=self.timesteps,
                             elapsed_s=self.elapsed_s, failed=self.failed, budget=budget.model_dump())

def held_out_bid(spec: Any, incumbent: list[float], validation: float | None) -> list[dict[str, Any]] | None:
    """What a job that selects its best by validation offers for it: the incumbent at its held-out value
    (nothing when that value is missing); None for a job that selects by training rows."""
    if spec.pegasus.select != "validation":
        return None
    return [] if validation is None else [{"params": list(incumbent), "value": float(validation)}]
