"""Pydantic schemas of the REST API's requests and responses (the public shapes of SPEC.md)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Generic, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from service.engine.progress import progress_dict
from service.storage.models import EvaluationModel, IterationModel, JobModel, RunnerModel
from service.spec import ObjectiveSpec

T = TypeVar("T")


def integral(value: Any) -> Any:
    """A float with no fraction as the int it is (JSON Schema's integers include 3.0), anything else unchanged."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


# An integer field of a request that takes 3.0 as 3, as JSON Schema does, and still refuses "3", 3.5 and true.
JsonInt = Annotated[int, BeforeValidator(integral)]


class ErrorResponse(BaseModel):
    """Every error answer but 422: one sentence naming the problem."""

    detail: str


_ERROR_MEANINGS = {
    400: "the request cannot be parsed", 401: "missing or wrong API token (when POLSEARCH_API_TOKEN is set)",
    404: "no such job (or trial)", 409: "the job's state does not allow it", 413: "the body is over the size limit",
    429: "over a limit of the service (running jobs, replays flying); retry later",
    503: "the database is unavailable, read-only or full, or the evaluation worker failed: nothing was changed",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses`` of a route that may answer ``codes``, besides 401, 503 (the database) and 422 (FastAPI's)."""
    return {code: {"model": ErrorResponse, "description": _ERROR_MEANINGS[code]}
            for code in sorted({401, 503, *codes})}


def as_utc(value: dt.datetime | None) -> dt.datetime | None:
    """A stored naive-UTC datetime with its offset made explicit."""
    return None if value is None else value.replace(tzinfo=dt.timezone.utc)


class Page(BaseModel, Generic[T]):
    """One page of a list: ``items`` and the ``total`` number of rows matching."""

    items: list[T]
    total: int
    limit: int
    offset: int


class Progress(BaseModel):
    """How far a job is: counters and the used fraction of its tightest countable budget."""

    iterations: int
    evaluations: int
    timesteps: int
    failed_evaluations: int
    elapsed_s: float
    fraction: float | None


class Best(BaseModel):
    """The best candidate so far; ``metadata`` is what using it needs (e.g. observation normalization)."""

    params: list[float]
    value: float
    iteration: int
    metadata: dict[str, Any] = Field(default_factory=dict)


class JobPublic(BaseModel):
    """A job as the API shows it."""

    id: int
    name: str
    state: str
    spec: dict[str, Any]
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    progress: Progress
    budget: dict[str, Any]
    best: Best | None
    error: str | None
    stop_reason: dict[str, Any] | None
    cancel_requested: bool
    # The runner ("host:pid:token", see GET /v1/workers) that holds the job while it runs.
    runner: str | None = None


def best_public(job: JobModel) -> Best | None:
    """The job's best candidate, or None before the first finite return."""
    if job.best_params is None or job.best_value is None:
        return None
    return Best(params=job.best_params, value=job.best_value, iteration=job.best_iteration or 0,
                metadata=job.best_metadata or {})


def job_public(job: JobModel) -> JobPublic:
    """The public view of a job row."""
    budget = job.spec.get("budget", {})
    return JobPublic(
        id=job.id, name=job.name, state=job.state, spec=job.spec, created_at=as_utc(job.created_at),
        started_at=as_utc(job.started_at), finished_at=as_utc(job.finished_at),
        progress=Progress(**progress_dict(iterations=job.iterations, evaluations=job.evaluations,
                                          timesteps=job.timesteps, elapsed_s=job.elapsed_s,
                                          failed=job.failed_evaluations, budget=budget)),
        budget=budget, best=best_public(job), error=job.error, stop_reason=job.stop_reason,
        cancel_requested=job.cancel_requested, runner=job.runner_id)


class IterationPublic(BaseModel):
    """One learning-curve row."""

    model_config = ConfigDict(from_attributes=True)

    index: int
    evaluations: int
    timesteps: int
    best: float | None
    mean: float | None
    std: float | None
    incumbent: float | None
    validation: float | None
    wall_s: float
    stats: dict[str, Any]


class EvaluationPublic(BaseModel):
    """One candidate's evaluation on the training scenarios."""

    model_config = ConfigDict(from_attributes=True)

    iteration: int
    index: int
    params: list[float]
    value: float | None
    returns: list[float | None]
    steps: int
    metrics: dict[str, Any]
    status: str
    error: str | None
    wall_s: float


def iteration_public(row: IterationModel) -> IterationPublic:
    """The public view of an iteration row."""
    return IterationPublic.model_validate(row)


def evaluation_public(row: EvaluationModel) -> EvaluationPublic:
    """The public view of an evaluation row."""
    return EvaluationPublic.model_validate(row)


class EvaluateRequest(BaseModel):
    """``POST /v1/evaluate``: score ``params`` of an objective, or a job's best, on the given scenario seeds.

    Either ``objective`` and ``params``, or ``job``: the best parameters of that job, scored exactly
    as the job scores them (its objective parameters, policy structure and the normalization frozen
    with the best).
    """

    # exactly one of the two forms (both at once match both alternatives)
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={
        "oneOf": [{"required": ["job"]}, {"required": ["objective", "params"]}]})

    # Absent, not null, when unused (the schema says so: a null would be a third form).
    objective: ObjectiveSpec = Field(None, description="the objective to score params on")  # type: ignore[assignment]
    params: list[float] = Field(None, min_length=1, description="the parameters to score")  # type: ignore[assignment]
    job: int = Field(None, ge=1, le=10**18, description="score this job's best parameters")  # type: ignore[assignment]
    scenarios: list[int] = Field(default_factory=lambda: [0], min_length=1)

    @model_validator(mode="after")
    def _one_form(self) -> EvaluateRequest:
        if self.job is not None and (self.objective is not None or self.params is not None):
            raise ValueError("give either job, or objective and params, not both")
        if self.job is None and (self.objective is None or self.params is None):
            raise ValueError("give objective and params (or job: the id of a job whose best to score)")
        return self


class ScenarioPublic(BaseModel):
    """One scenario's outcome (``return`` is null when it was not finite)."""

    model_config = ConfigDict(populate_by_name=True)

    seed: int
    return_: float | None = Field(serialization_alias="return", validation_alias="return")
    steps: int
    metrics: dict[str, Any]


class EvaluateResponse(BaseModel):
    """The mean return over the scenarios (null if any was not finite) and each scenario's outcome."""

    value: float | None
    scenarios: list[ScenarioPublic]


class Health(BaseModel):
    """``GET /healthz``: the service answers and its database is reachable at the right schema."""

    status: str
    database: str
    schema_revision: str | None


class WorkerPublic(BaseModel):
    """A live job runner (``polsearch worker`` or the runner of ``polsearch serve``)."""

    id: str
    host: str
    pid: int
    backend: str
    workers: int | None
    jobs: list[int]
    started_at: dt.datetime
    last_heartbeat: dt.datetime


def worker_public(runner: RunnerModel, jobs: list[int]) -> WorkerPublic:
    """The public view of a runner row and the ids of the jobs it holds."""
    return WorkerPublic(id=runner.id, host=runner.host, pid=runner.pid, backend=runner.backend,
                        workers=runner.workers, jobs=jobs, started_at=as_utc(runner.started_at),
                        last_heartbeat=as_utc(runner.last_heartbeat))
