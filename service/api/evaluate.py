"""``POST /v1/evaluate``: score given parameters of an objective, or a job's best, on given scenario seeds."""

from __future__ import annotations

import math

from typing import Any

import numpy as np
from fastapi import APIRouter, Request

from polsearch import optimizers
from polsearch.service.errors import BadState
from polsearch.service.storage import store
from polsearch.service.api.auth import PrincipalDep, SubmitAccess, require_owner
from polsearch.service.api.dependencies import RegistryDep, SettingsDep
from polsearch.service.engine.tasks import EvaluationTask, evaluate_task
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.pools import SerialPool
from polsearch.service.api.schemas import (AggregatePublic, EvaluateRequest, EvaluateResponse, RiskFigures,
                                           ScenarioPublic, errors)
from polsearch.service.spec import SEED_MAX, JobSpec, SpecError, build_objective, build_optimizer
from polsearch.service.spec.build import scenario_aggregate
from polsearch.common.jsonable import finite_or_none, jsonable
from polsearch.simulators.aggregate import MEAN, ScenarioAggregate, risk_figures
from polsearch.simulators.objective import mean_value
from polsearch.simulators.rollout import evaluate
from polsearch.simulators.trajectory_sources import policy_from_metadata, score_bound_policy, trajectory_source

router = APIRouter(prefix="/v1", tags=["evaluate"])


@router.post("/evaluate", response_model=EvaluateResponse, dependencies=SubmitAccess,
             responses=errors(400, 404, 409, 413, 503))
def evaluate_params(body: EvaluateRequest, request: Request, settings: SettingsDep, registry: RegistryDep,
                    principal: PrincipalDep) -> EvaluateResponse:
    """The mean return and per-scenario outcomes of ``params``, or of the best of ``job``.

    Runs in the service's evaluation worker (in process when there is none).
    An objective that raises, crashes or times out yields 422 naming ``params`` (or ``job``);
    an unknown job is a 404, a job without a best yet a 409, and so is a job whose stored best
    cannot be scored (its spec no longer builds, its metadata does not rebuild the policy).
    Below the admin role, ``job`` must be the caller's own (403).
    """
    if len(body.scenarios) > settings.max_evaluate_scenarios:
        raise SpecError(("scenarios",), f"at most {settings.max_evaluate_scenarios} scenarios per request")
    for i, seed in enumerate(body.scenarios):
        if not 0 <= seed <= SEED_MAX:
            raise SpecError(("scenarios", i), f"must be a seed in [0, {SEED_MAX}], got {seed}")
    pool = request.app.state.evaluate_pool or SerialPool()
    aggregate = MEAN if body.aggregate is None else ScenarioAggregate(**body.aggregate.model_dump())
    if body.job is not None:
        with request.app.state.sessions() as session:
            job = store.get_job(session, job_id=body.job)
            spec, params, metadata = job.spec, job.best_params, job.best_metadata
        require_owner(principal, job.owner, f"job {body.job}")
        if params is None:
            raise store.Conflict(f"job {body.job} has no best parameters yet")
        job_spec = JobSpec.model_validate(spec)
        if body.aggregate is None:
            aggregate = scenario_aggregate(job_spec)
        fn, args = _best_of_job(body.job, job_spec, params, metadata or {}, registry, tuple(body.scenarios))
        outcome = pool.starmap(fn, [args])[0]
        failed_field = "job"
    else:
        objective = build_objective(body.objective, registry)
        if len(body.params) != objective.dimension:
            raise SpecError(("params",), f"must have {objective.dimension} entries (the objective's dimension), "
                                         f"got {len(body.params)}")
        task = EvaluationTask(objective, tuple(body.params), tuple(body.scenarios))
        outcome = pool.map(evaluate_task, [task])[0]
        failed_field = "params"
    if not outcome.ok:  # the objective's own failure on these parameters
        raise SpecError((failed_field,), f"evaluation failed: {outcome.error}")
    results = outcome.value
    scenarios = [
        ScenarioPublic(seed=seed, return_=finite_or_none(r.value), steps=int(r.steps), metrics=jsonable(r.metrics))
        for seed, r in zip(body.scenarios, results)
    ]
    value, scored = mean_value(results), aggregate(results)
    return EvaluateResponse(value=value if math.isfinite(value) else None, scenarios=scenarios,
                            aggregate=AggregatePublic(**aggregate.to_dict(), value=finite_or_none(scored)),
                            figures=RiskFigures(**risk_figures(results)))


def _best_of_job(job_id: int, spec: JobSpec, params: list[float], metadata: dict[str, Any],
                 registry: ObjectiveRegistry, seeds: tuple[int, ...]) -> tuple[Any, tuple]:
    """The pool function and arguments that score a job's best as the job scored its candidates.

    Episodic jobs: the job's objective configured by its algorithm (``Objective.follow``) with the
    adaptive state frozen with the best (``best.metadata``, e.g. observation statistics). Trajectory
    jobs: the mean action of the policy that the metadata stored with the best describes (layout,
    observation normalization: :func:`~simulators.trajectory_sources.policy_from_metadata`), which
    must fit the job's objective; a best without such metadata is a :class:`~service.errors.BadState` (409).
    """
    try:
        objective = build_objective(spec.objective, registry)
        optimizer = build_optimizer(spec, objective)
    except SpecError as exc:
        raise BadState(f"job {job_id} can no longer be built: {exc}") from None
    if optimizers.kind(spec.algorithm.name) == optimizers.TRAJECTORY:
        try:
            bound = policy_from_metadata(metadata, params)
        except ValueError as exc:
            raise BadState(f"job {job_id}: the metadata stored with its best does not rebuild its policy: "
                           f"{exc}") from None
        stored, built = [(p.obs_dim, p.act_dim, p.n_mean_params) for p in (bound.policy, optimizer.policy)]
        if stored != built:
            raise BadState(f"job {job_id}: the policy stored with its best (observations, actions, mean "
                           f"parameters: {stored}) does not fit the job's objective {built}")
        return score_bound_policy, (trajectory_source(objective), bound, seeds)
    try:
        objective.load_state_dict(metadata)
    except (KeyError, TypeError, ValueError) as exc:
        raise BadState(f"job {job_id}: the state stored with its best does not fit its objective: {exc}") from None
    return evaluate, (objective, np.asarray(params, dtype=float), seeds)
