"""One iteration of a trajectory job (``trpo``, ``vpg``, ``ppo``: algorithms that learn from rollouts)::

    request = opt.ask() -> pool: the request's rollout chunks in parallel
    -> opt.tell(request, trajectories) -> pool: the mean (deterministic)
    policy on the training and validation scenario seeds

The runner counts and writes what it returns: the incumbent's evaluation
row, the curve's statistics over the batch's episode returns, and the
optimizer's stats (kl, entropy, value_loss, ...). The job's ``timesteps``
are the rollout steps the optimizer learned from (the scoring episodes are
not counted); a batch that would take them past ``budget.max_timesteps`` is
not started. The incumbent's row carries the metadata that rebuilds the
policy (layout, observation normalization; see
:func:`polsearch.simulators.trajectory_sources.mean_policy_from_metadata`). Rollouts
and scores depend only on the checkpointed optimizer state and the
iteration index, so a resumed job computes what the dead runner would have.
"""

from __future__ import annotations

from typing import Any

from polsearch.optimizers.base import UpdateInterrupted
from polsearch.service.engine.job import Iteration, RunningJob, Tasks
from polsearch.service.engine.progress import IterationOutcome, JobEnd, held_out_bid
from polsearch.service.engine.rows import aggregate_or_none, evaluation_row
from polsearch.simulators.trajectory_sources import collect_chunk, score_mean_policy, trajectory_source


class TrajectoryIteration:
    """``yield from iterate(index, job)``: rollouts, one update, the incumbent scored; None when halted meanwhile."""

    def __init__(self, settings: Any) -> None:
        self.settings = settings

    def __call__(self, index: int, job: RunningJob) -> Iteration:
        optimizer, objective = job.optimizer, job.objective
        request = optimizer.ask()
        reason = job.progress.stop_reason(job.spec.budget, optimizer, self.settings.max_evaluations,
                                          upcoming_timesteps=request.timesteps * len(request.seeds))
        if reason:
            return JobEnd("succeeded", stop_reason=reason)

        source, policy = trajectory_source(objective), optimizer.policy
        chunks = yield Tasks.star(collect_chunk, [(source, policy, request, i) for i in range(len(request.seeds))])
        if job.halt.is_set():  # cancelled, out of time or stopping: the batch was cut short
            return None
        failed = next((f"rollout chunk {i} failed: {o.error}" for i, o in enumerate(chunks) if not o.ok), None)
        if failed:
            return JobEnd("failed", error=failed)
        trajectories = [tr for outcome in chunks for tr in outcome.value]
        try:
            stats = optimizer.tell(request, trajectories)
        except UpdateInterrupted:  # cancelled or out of time mid-update: this iteration is dropped
            return None
        except ValueError as exc:  # e.g. a simulator that produced non-finite observations
            return JobEnd("failed", error=f"unusable rollouts: {exc}")

        train, held_out = job.scenarios.training(index), job.scenarios.validation
        normalization = optimizer.scoring_normalization
        params = optimizer.params.tolist()
        scored = yield Tasks.star(score_mean_policy, [(source, policy, params, normalization, (s,))
                                                      for s in train + held_out])
        if job.halt.is_set():
            return None
        row = _scored_row(optimizer.mean, scored[:len(train)], train)
        validation, validation_error = _validation_value(scored[len(train):])
        if row["error"]:
            stats["incumbent_error"] = row["error"]
        if validation_error:
            stats["validation_error"] = validation_error
        return IterationOutcome([row], stats, incumbent=row["value"], validation=validation,
                                metadata=policy_metadata(source, optimizer, normalization),
                                curve_values=[tr.episode_return for tr in trajectories if tr.complete],
                                timesteps=optimizer.timesteps,
                                best_from=held_out_bid(job.spec, list(row["params"]), validation))


def _scored_row(mean: Any, outcomes: list[Any], seeds: list[int]) -> dict[str, Any]:
    """The evaluation row of the mean policy from its one-seed scoring outcomes."""
    error = next((o.error for o in outcomes if not o.ok), None)
    return evaluation_row(0, mean, None if error else [o.value[0] for o in outcomes], seeds=seeds,
                          wall_s=sum(o.wall_s or 0.0 for o in outcomes), error=error)


def _validation_value(outcomes: list[Any]) -> tuple[float | None, str | None]:
    """(mean value, error) of the held-out one-seed scoring outcomes; (None, None) when there are none."""
    error = next((o.error for o in outcomes if not o.ok), None)
    if error:
        return None, error
    return aggregate_or_none([o.value[0] for o in outcomes]), None


def policy_metadata(source: Any, optimizer: Any, normalization: tuple[list, list, float | None] | None
                     ) -> dict[str, Any]:
    """What using the mean parameters needs: the policy layout, its normalization and noise level."""
    log_std = optimizer.policy.split(optimizer.params)[1]
    return {**source.metadata(optimizer.policy), "algorithm": optimizer.name,
            "obs_mean": None if normalization is None else normalization[0],
            "obs_std": None if normalization is None else normalization[1],
            "obs_clip": None if normalization is None else normalization[2],
            "log_std": log_std.tolist()}
