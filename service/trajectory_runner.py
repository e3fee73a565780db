"""Jobs of trajectory algorithms (``trpo``): building them from a spec, and one iteration.

The rollout counterpart of ``JobRunner._iterate``; one iteration::

    request = opt.ask() -> pool: the request's rollout chunks in parallel
    -> opt.tell(request, trajectories) -> pool: the mean (deterministic)
    policy on the training and validation scenario seeds -> ONE transaction:
    iteration row (timesteps, stats: kl, entropy, value_loss, ...), the
    incumbent's evaluation row, the checkpoint (TRPO's state_dict), counters

The job's ``timesteps`` are the rollout steps the optimizer learned from
(the scoring episodes are not counted); a batch that would take them past
``budget.max_timesteps`` is not started. The job's best is the incumbent
with the highest training value, served with the metadata that rebuilds
the policy (layout, observation normalization; see
:func:`simulators.trajectory_sources.mean_policy_from_metadata`). Rollouts
and scores depend only on the checkpointed optimizer state and the
iteration index, so a resumed job computes what the dead runner would have.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

import optimizers
from service import store
from service.evaluation import scenario_summary
from service.spec import JobSpec, SpecError, _param_loc
from simulators.objective import mean_value
from simulators.trajectory_sources import collect_chunk, score_mean_policy, trajectory_source

log = logging.getLogger("polsearch.runner")

# Static limits on a trajectory job's sizes (memory of one batch and of the policy).
MAX_POLICY_PARAMETERS = 1_000_000
MAX_BATCH_TIMESTEPS = 1_000_000


def build_trajectory_optimizer(spec: JobSpec, objective: Any) -> Any:
    """The trajectory optimizer of ``spec`` with the policy its objective gives; :class:`SpecError` naming the field."""
    name = spec.algorithm.name
    cls = optimizers.get_class(name)
    try:
        source = trajectory_source(objective)
    except ValueError as exc:
        raise SpecError(("objective", "name"), f"{name} learns from trajectories; {exc}") from None
    params = dict(spec.algorithm.params)
    policy_params = {key: params.pop(key) for key in cls.policy_parameters if key in params}
    hyper = optimizers.hyperparameters(cls)
    for key in params:
        if key not in hyper:
            raise SpecError(("algorithm", "params", key), optimizers.unknown_name_message(
                f"parameter for {name}:", key, [*hyper, *cls.policy_parameters]))
    batch = params.get("batch_timesteps", hyper["batch_timesteps"].default)
    if isinstance(batch, int) and not isinstance(batch, bool):
        if batch > MAX_BATCH_TIMESTEPS:
            raise SpecError(("algorithm", "params", "batch_timesteps"), f"must be at most {MAX_BATCH_TIMESTEPS}")
        if spec.budget.max_timesteps is not None and spec.budget.max_timesteps < batch:
            raise SpecError(("budget", "max_timesteps"), f"must be at least one batch ({name} batch_timesteps "
                                                         f"= {batch}), got {spec.budget.max_timesteps}")
    try:
        policy = source.policy(**policy_params)
    except (ValueError, TypeError) as exc:
        raise SpecError(_param_loc(("algorithm", "params"), policy_params, str(exc)), str(exc)) from None
    if policy.n_params > MAX_POLICY_PARAMETERS:
        raise SpecError(("algorithm", "params", "hidden_sizes"), f"the policy would have {policy.n_params} "
                                                                 f"parameters; at most {MAX_POLICY_PARAMETERS}")
    x0 = spec.x0 if spec.x0 is not None else source.x0
    if spec.x0 is not None and len(spec.x0) != policy.n_mean_params:
        raise SpecError(("x0",), f"must have {policy.n_mean_params} entries (the policy's mean parameters), "
                                 f"got {len(spec.x0)}")
    try:
        return optimizers.make(name, policy.n_mean_params, x0, spec.seed, policy=policy, **params)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        loc = ("x0",) if message.startswith("x0") else _param_loc(("algorithm", "params"), params, message)
        raise SpecError(loc, message) from None


class TrajectoryIteration:
    """``iterate(job_id, spec, optimizer, objective, progress, scenarios)`` for a trajectory job of ``runner``.

    Same contract as ``JobRunner._iterate``: True to go on, False when the
    job is no longer this runner's (lost, or ended here: budget, failure).
    """

    def __init__(self, runner: Any) -> None:
        self.runner = runner

    def __call__(self, job_id: int, spec: JobSpec, optimizer: Any, objective: Any, progress: Any,
                 scenarios: Any) -> bool:
        runner = self.runner
        started = time.monotonic()
        index = progress.next_index
        request = optimizer.ask()
        limit = spec.budget.max_timesteps
        if limit is not None and progress.timesteps + request.timesteps * len(request.seeds) > limit:
            return self._end(job_id, "succeeded", stop_reason={"max_timesteps": limit})

        source, policy = trajectory_source(objective), optimizer.policy
        chunks = runner.pool.starmap(collect_chunk, [(source, policy, request, i) for i in range(len(request.seeds))])
        if runner.stop.is_set():  # shutting down: the pool may have been closed under this batch
            return True
        failed = next((f"rollout chunk {i} failed: {o.error}" for i, o in enumerate(chunks) if not o.ok), None)
        if failed:
            return self._end(job_id, "failed", error=failed)
        trajectories = [tr for outcome in chunks for tr in outcome.value]
        try:
            stats = optimizer.tell(request, trajectories)
        except ValueError as exc:  # e.g. a simulator that produced non-finite observations
            return self._end(job_id, "failed", error=f"unusable rollouts: {exc}")

        train, held_out = scenarios.training(index), scenarios.validation
        norm = optimizer.observation_normalization
        normalization = None if norm is None else (norm[0].tolist(), norm[1].tolist())
        params = optimizer.params.tolist()
        scored = runner.pool.starmap(score_mean_policy, [(source, policy, params, normalization, (s,))
                                                         for s in train + held_out])
        if runner.stop.is_set():
            return True
        row = _incumbent_row(optimizer.mean, scored[:len(train)], train)
        validation, validation_error = _value_of(scored[len(train):])

        returns = np.array([tr.episode_return for tr in trajectories if tr.complete])
        if row["error"]:
            stats["incumbent_error"] = row["error"]
        if validation_error:
            stats["validation_error"] = validation_error
        updates = {
            "iterations": index + 1, "evaluations": progress.evaluations + 1,
            "failed_evaluations": progress.failed + (row["status"] == "failed"),
            "timesteps": optimizer.timesteps, "elapsed_s": progress.elapsed_s + time.monotonic() - started,
        }
        value = row["value"]
        if value is not None and (progress.best_value is None or value > progress.best_value):
            updates.update(best_params=row["params"], best_value=value, best_iteration=index,
                           best_metadata=_best_metadata(source, optimizer, normalization))
        iteration = {
            "index": index, "evaluations": updates["evaluations"], "timesteps": updates["timesteps"],
            "best": float(returns.max()) if returns.size else None,
            "mean": float(returns.mean()) if returns.size else None,
            "std": float(returns.std()) if returns.size else None,
            "incumbent": value, "validation": validation, "wall_s": time.monotonic() - started, "stats": stats,
        }
        with runner.sessions() as session:
            written = store.record_iteration(
                session, job_id=job_id, runner_id=runner.runner_id, iteration=iteration, evaluations=[row],
                optimizer_state=optimizer.state_dict(), objective_state=objective.state_dict(),
                job_updates=updates, keep_checkpoints=runner.settings.keep_checkpoints,
                lease_s=runner.settings.lease_s)
        if not written:
            log.warning("runner %s lost job %s; another runner continues it", runner.runner_id, job_id)
            return False
        progress.apply(updates, incumbent=value, error=row["error"])
        if runner.on_iteration is not None:
            runner.on_iteration({"job_id": job_id, "iteration": iteration, "progress": progress.public(spec.budget),
                                 "best": {"params": progress.best_params, "value": progress.best_value,
                                          "iteration": progress.best_iteration}})
        return True

    def _end(self, job_id: int, state: str, *, error: str | None = None,
             stop_reason: dict[str, Any] | None = None) -> bool:
        with self.runner.sessions() as session:
            store.finish_job(session, job_id=job_id, runner_id=self.runner.runner_id, state=state, error=error,
                             stop_reason=stop_reason)
        return False


def _value_of(outcomes: list[Any]) -> tuple[float | None, str | None]:
    """(mean value, error) of one-seed scoring outcomes; (None, None) when there are none."""
    if not outcomes:
        return None, None
    error = next((o.error for o in outcomes if not o.ok), None)
    if error:
        return None, error
    return store.finite_or_none(mean_value([o.value[0] for o in outcomes])), None


def _incumbent_row(mean: np.ndarray, outcomes: list[Any], seeds: list[int]) -> dict[str, Any]:
    """The evaluation row of the mean policy on the training scenarios (one scoring outcome per seed)."""
    row: dict[str, Any] = {"index": 0, "params": [float(v) for v in mean], "value": None, "returns": [],
                           "steps": 0, "metrics": {}, "status": "failed", "error": None,
                           "wall_s": float(sum(o.wall_s or 0.0 for o in outcomes))}
    error = next((o.error for o in outcomes if not o.ok), None)
    if error:
        row["error"] = error
        return row
    results = [o.value[0] for o in outcomes]
    summary = scenario_summary(results)
    row.update(returns=summary["returns"], steps=summary["steps"], metrics=summary["metrics"])
    value = mean_value(results)
    if not math.isfinite(value):
        bad = [s for s, r in zip(seeds, summary["returns"]) if not math.isfinite(r)]
        row["error"] = f"non-finite return on scenario seed(s) {bad}"
        return row
    row.update(value=float(value), status="ok")
    return row


def _best_metadata(source: Any, optimizer: Any, normalization: tuple[list, list] | None) -> dict[str, Any]:
    """What using the best mean parameters needs: the policy layout, its normalization and noise level."""
    log_std = optimizer.policy.split(optimizer.params)[1]
    return {**source.metadata(optimizer.policy), "algorithm": optimizer.name,
            "obs_mean": None if normalization is None else normalization[0],
            "obs_std": None if normalization is None else normalization[1],
            "log_std": log_std.tolist()}
