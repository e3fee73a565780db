"""``POST /v1/jobs/{id}/continue``: which finished jobs may go on, and the budget they go on with.

A job that succeeded by its budget goes on from its last checkpoint: its
iterations are a function of the checkpoint and the iteration index (scenario
seeds included), so the continued job computes exactly what a job submitted
with the larger budget from the start would have computed past that point.
"""

from __future__ import annotations

from typing import Any

from polsearch.service.engine.progress import JobProgress
from polsearch.service.errors import Conflict
from polsearch.service.spec.schema import BUDGET_LIMITS, BudgetChange, JobSpec, SpecError


def continued_spec(job: Any, change: BudgetChange) -> JobSpec:
    """The spec of job row ``job`` with ``change`` applied to its budget; :class:`Conflict` if it cannot go on."""
    if job.external:
        raise Conflict(f"job {job.id} is an ask/tell job: its client drives it, not a budget")
    if job.sweep_id is not None:
        raise Conflict(f"job {job.id} belongs to sweep {job.sweep_id}, whose rungs decide its budget")
    if job.state != "succeeded":
        raise Conflict(f"job {job.id} is {job.state}: only a job that succeeded by its budget can be continued")
    others = sorted(set(job.stop_reason or {}) - set(BUDGET_LIMITS))
    if others:
        raise Conflict(f"job {job.id} stopped by {', '.join(others)}, not by its budget: a larger budget "
                       f"would not run it further")
    spec = JobSpec.model_validate(job.spec)
    budget = {**spec.budget.model_dump(), **change.model_dump(include=change.model_fields_set)}
    try:
        return JobSpec.model_validate({**spec.model_dump(mode="json"), "budget": budget})
    except ValueError as exc:  # every limit removed: no budget left
        raise SpecError(("budget",), str(exc).splitlines()[-1].strip()) from None


def check_room(job: Any, spec: JobSpec, optimizer: Any, eval_cap: int, last_incumbent: float | None) -> None:
    """:class:`SpecError` at the first limit of ``spec``'s budget that job row ``job`` has already reached."""
    progress = JobProgress.of(job, last_incumbent=last_incumbent)
    chunks = getattr(optimizer, "rollout_chunks", None)  # a trajectory job's next batch must fit its timesteps
    upcoming = 0 if chunks is None else optimizer.batch_timesteps // chunks * chunks
    reached = progress.limits_reached(spec.budget, eval_cap, upcoming_timesteps=upcoming)
    done = {"max_evaluations": f"{job.evaluations} evaluations", "max_iterations": f"{job.iterations} iterations",
            "max_timesteps": f"{job.timesteps} timesteps" + (f" and a batch of {upcoming}" if upcoming else ""),
            "max_seconds": f"{job.elapsed_s:.1f} s", "target": f"an incumbent of {last_incumbent}"}
    for key in reached:
        if key == "stored_evaluations_cap":
            raise SpecError(("budget",), f"job {job.id} has stored {job.evaluations} evaluations, the cap "
                                         f"{eval_cap}: it cannot go on")
        raise SpecError(("budget", key), f"job {job.id} has already reached {reached[key]} with {done[key]}: "
                                         f"the continued budget must go beyond it")
