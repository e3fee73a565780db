"""``POST /v1/evaluate``: score given parameters of an objective on given scenario seeds."""

from __future__ import annotations

import math

from fastapi import APIRouter, Request

from service.api.deps import RegistryDep, SettingsDep, WriteAccess
from service.evaluation import EvaluationTask, evaluate_task
from service.pool import SerialPool
from service.schemas import EvaluateRequest, EvaluateResponse, ScenarioPublic
from service.spec import SEED_MAX, SpecError, build_objective
from service.store import finite_or_none, jsonable
from simulators.objective import mean_value

router = APIRouter(prefix="/v1", tags=["evaluate"])


@router.post("/evaluate", response_model=EvaluateResponse, dependencies=WriteAccess)
def evaluate_params(body: EvaluateRequest, request: Request, settings: SettingsDep,
                    registry: RegistryDep) -> EvaluateResponse:
    """The mean return and per-scenario outcomes of ``params``.

    Runs in the service's evaluation worker (in process when there is none).
    An objective that raises, crashes or times out yields 422 naming ``params``.
    """
    if len(body.scenarios) > settings.max_evaluate_scenarios:
        raise SpecError(("scenarios",), f"at most {settings.max_evaluate_scenarios} scenarios per request")
    for i, seed in enumerate(body.scenarios):
        if not 0 <= seed <= SEED_MAX:
            raise SpecError(("scenarios", i), f"must be a seed in [0, {SEED_MAX}], got {seed}")
    objective = build_objective(body.objective, registry)
    if len(body.params) != objective.dimension:
        raise SpecError(("params",), f"must have {objective.dimension} entries (the objective's dimension), "
                                     f"got {len(body.params)}")
    task = EvaluationTask(objective, tuple(body.params), tuple(body.scenarios))
    pool = request.app.state.evaluate_pool
    outcome = (pool or SerialPool()).map(evaluate_task, [task])[0]
    if not outcome.ok:  # the objective's own failure on these parameters
        raise SpecError(("params",), f"evaluation failed: {outcome.error}")
    results = outcome.value
    scenarios = [
        ScenarioPublic(seed=seed, return_=finite_or_none(r.value), steps=int(r.steps), metrics=jsonable(r.metrics))
        for seed, r in zip(body.scenarios, results)
    ]
    value = mean_value(results)
    return EvaluateResponse(value=value if math.isfinite(value) else None, scenarios=scenarios)
