"""Pydantic schemas of the REST API's requests and responses (the public shapes of SPEC.md)."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from polsearch.service.engine.progress import progress_dict
from polsearch.service.engine.sweeps import SweepState, planned
from polsearch.service.storage.models import (EvaluationModel, IterationModel, JobModel, RunnerModel, StudyModel,
                                              SweepModel)
from polsearch.service.storage.studies import study_state
from polsearch.service.spec import ObjectiveSpec
from polsearch.service.spec.schema import AggregateSpec
from polsearch.service.spec.sweep import SweepSpec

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
    400: "the request cannot be parsed",
    401: "missing, wrong, revoked or expired API key (once authentication is on: docs/security.md)",
    403: "the caller's role (or ownership) does not allow it; the message names the role needed",
    404: "no such job (or trial, or study)", 409: "the job's (or study's jobs') state does not allow it", 413: "the body is over the size limit",
    429: "over a limit of the service (running jobs, replays flying, failed authentications); retry later",
    503: "the database is unavailable, read-only or full, or the evaluation worker failed: nothing was changed",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses`` of a route that may answer ``codes``, besides 401, 403, 429 (authentication), 503 (the
    database) and 422 (FastAPI's)."""
    return {code: {"model": ErrorResponse, "description": _ERROR_MEANINGS[code]}
            for code in sorted({401, 403, 429, 503, *codes})}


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
    # The name of the API key that submitted it (null: submitted without authentication), and of the one that
    # asked for its cancel.
    owner: str | None = None
    cancelled_by: str | None = None
    # The runner ("host:pid:token", see GET /v1/workers) that holds the job while it runs.
    runner: str | None = None
    # The study the job belongs to (GET /v1/studies/{id}), and its arm there; null for a plain job.
    study: int | None = None
    arm: str | None = None
    # The sweep the job belongs to (GET /v1/sweeps/{id}), and its configuration's index there.
    sweep: int | None = None
    sweep_config: int | None = None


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
        cancel_requested=job.cancel_requested, owner=job.owner, cancelled_by=job.cancelled_by, runner=job.runner_id,
        study=job.study_id, arm=job.study_arm, sweep=job.sweep_id, sweep_config=job.sweep_config)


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
    seeds: list[int | None] | None = Field(None, description="the scenario seed of each return")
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
    aggregate: AggregateSpec = Field(None, description="also score the returns with this aggregate (default: the "  # type: ignore[assignment]
                                                       "job's, or the mean for params)")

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


class AggregatePublic(BaseModel):
    """An aggregate of the returns (the request's, the job's, or the mean) and its value (null if not finite)."""

    kind: str
    alpha: float
    crash_penalty: float
    value: float | None


class RiskFigures(BaseModel):
    """The returns' mean, median, worst and CVaR at 0.25 (null if any return was not finite), and the crashes."""

    mean: float | None
    median: float | None
    worst: float | None
    cvar_25: float | None
    crashes: int


class EvaluateResponse(BaseModel):
    """The mean return over the scenarios (null if any was not finite), each scenario's outcome, the
    aggregate the job (or the request) scores with, and the risk figures."""

    value: float | None
    scenarios: list[ScenarioPublic]
    aggregate: AggregatePublic
    figures: RiskFigures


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


class StudyJob(BaseModel):
    """One job of a study: its arm and seed, state, progress and best so far."""

    id: int
    arm: str
    seed: int
    state: str
    progress: Progress
    best_value: float | None


class StudyProgress(BaseModel):
    """How far a study is: jobs by state and the mean used fraction of their budgets."""

    jobs: int
    states: dict[str, int]
    fraction: float | None


class StudyPublic(BaseModel):
    """A study as the API shows it: its spec, state (that of its jobs), and its jobs."""

    id: int
    name: str
    state: str
    spec: dict[str, Any]
    created_at: dt.datetime
    owner: str | None = Field(None, description="the name of the API key that created it")
    cancelled_by: str | None = None
    progress: StudyProgress
    arms: list[str]
    seeds: list[int]
    jobs: list[StudyJob]


def study_public(study: StudyModel, jobs: list[JobModel]) -> StudyPublic:
    """The public view of a study row and its jobs."""
    views = []
    for job in jobs:
        public = job_public(job)
        views.append(StudyJob(id=job.id, arm=job.study_arm or "", seed=job.spec["seed"], state=job.state,
                              progress=public.progress, best_value=job.best_value))
    fractions = [v.progress.fraction for v in views if v.progress.fraction is not None]
    states = dict(Counter(job.state for job in jobs))
    return StudyPublic(id=study.id, name=study.name, state=study_state([job.state for job in jobs]), spec=study.spec,
                       created_at=as_utc(study.created_at), owner=study.owner, cancelled_by=study.cancelled_by,
                       progress=StudyProgress(jobs=len(jobs), states=states,
                                              fraction=sum(fractions) / len(fractions) if fractions else None),
                       arms=[arm["name"] for arm in study.spec["arms"]], seeds=list(study.spec["seeds"]), jobs=views)


class StudyRun(BaseModel):
    """One run (job) of an arm: its final value (see ``compared_on``) and when its incumbent reached the target."""

    seed: int
    job_id: int
    state: str
    final: float | None
    evaluations_to_target: int | None
    timesteps_to_target: int | None


class ArmResult(BaseModel):
    """An arm's final values over seeds: mean and IQM with 95 % bootstrap intervals."""

    name: str
    algorithm: dict[str, Any]
    runs: list[StudyRun]
    n: int
    mean: float | None
    mean_interval: list[float] | None
    iqm: float | None
    iqm_interval: list[float] | None
    median: float | None
    reached_target: int | None
    evaluations_to_target_median: float | None
    timesteps_to_target_median: float | None


class PairResult(BaseModel):
    """Arm ``a`` against arm ``b``: paired difference on common seeds, share of wins, probability of improvement."""

    a: str
    b: str
    seeds: int
    mean_difference: float | None
    difference_interval: list[float] | None
    wins: float | None
    probability_of_improvement: float | None
    probability_interval: list[float] | None


class CurveBand(BaseModel):
    """The median of the runs' values (see ``compared_on``) and their interquartile band on a grid of one x axis."""

    x: list[float]
    median: list[float | None]
    low: list[float | None]
    high: list[float | None]
    runs: list[int]


class BootstrapSettings(BaseModel):
    """Resamples and seed of the bootstrap (from the study spec)."""

    resamples: int
    seed: int


class StudyResults(BaseModel):
    """``GET /v1/studies/{id}/results`` (see ``polsearch.service.analysis.study_results`` for the definitions)."""

    study_id: int
    state: str
    compared_on: Literal["validation", "incumbent"] = Field(
        description="what the final values, pairs and curves are: the incumbent's held-out value (`validation`), "
                    "or, in a study without held-out scenarios (`pegasus.validation` 0), its value on the "
                    "training scenarios (`incumbent`)")
    target: float | None
    level: float
    bootstrap: BootstrapSettings
    arms: list[ArmResult]
    pairs: list[PairResult]
    curves: dict[str, dict[str, CurveBand]]


class SweepProgress(BaseModel):
    """How far a sweep is: configurations planned and started, entries judged per rung, jobs by state."""

    configurations: int
    started: int
    judged: list[int]
    jobs: int
    states: dict[str, int]


class SweepPublic(BaseModel):
    """A sweep as the API shows it: its spec, state, progress and what its rungs compare."""

    id: int
    name: str
    state: str
    spec: dict[str, Any]
    measured_on: Literal["validation", "incumbent"]
    budgets: list[int]
    created_at: dt.datetime
    finished_at: dt.datetime | None
    owner: str | None = Field(None, description="the name of the API key that created it (and owns its jobs)")
    cancelled_by: str | None = None
    progress: SweepProgress


class LeaderboardRow(BaseModel):
    """One configuration at the highest rung it reached."""

    config: int
    values: dict[str, Any]
    rung: int
    budget: int
    seed_values: list[float] | None
    mean: float | None
    interval: list[float] | None


class RungEntry(BaseModel):
    """A configuration that entered a rung: judged yet, and its mean over seeds there (None: failed or not yet)."""

    config: int
    judged: bool
    mean: float | None


class RungDecisions(BaseModel):
    """One rung: its budget, its entries in order, how many are judged, whom it promoted."""

    budget: int
    judged: int
    promoted: list[int]
    entries: list[RungEntry]


class SweepResults(BaseModel):
    """A sweep's leaderboard (best first) and every rung's decisions."""

    sweep_id: int
    state: str
    measured_on: Literal["validation", "incumbent"]
    leaderboard: list[LeaderboardRow]
    rungs: list[RungDecisions]


def sweep_public(sweep: SweepModel, jobs: list[JobModel]) -> SweepPublic:
    """The public view of a sweep row and its jobs."""
    spec, state = SweepSpec.model_validate(sweep.spec), SweepState.from_dict(sweep.decisions)
    return SweepPublic(id=sweep.id, name=sweep.name, state=sweep.state, spec=sweep.spec, measured_on=spec.measured_on,
                       budgets=spec.schedule.budgets, created_at=as_utc(sweep.created_at),
                       finished_at=as_utc(sweep.finished_at), owner=sweep.owner, cancelled_by=sweep.cancelled_by,
                       progress=SweepProgress(configurations=planned(spec, state), started=state.started,
                                              judged=state.judged, jobs=len(jobs),
                                              states=dict(Counter(job.state for job in jobs))))
