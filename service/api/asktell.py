"""``POST /v1/jobs/{id}/ask`` and ``/tell``: the external objective's candidates, evaluated by the client.

A job of the ``external`` objective is driven by these two calls (see
:mod:`polsearch.service.engine.asktell`): ask leases trials of the optimizer's current
population, tell reports their values; the optimizer advances when the
population is complete. Both need the submit role and, below the admin role, the job's owner.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from fastapi import APIRouter, Response

from polsearch.service.engine import asktell
from polsearch.service.api.auth import OwnJob
from polsearch.service.api.dependencies import MAX_REQUEST_INTEGER, JobIdDep, RegistryDep, SessionsDep, SettingsDep
from polsearch.service.api.schemas import JsonInt, as_utc, errors, integral
from polsearch.service.config import MAX_TRIAL_LEASE_S
from polsearch.service.spec import SpecError

router = APIRouter(prefix="/v1/jobs", tags=["ask/tell"])

MAX_ERROR_LENGTH = 10_000
# Trials one ask may lease and one tell may report.
MAX_ASK = 10_000


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class AskRequest(_Body):
    """How many trials to lease, and for how long (default: the service's ``POLSEARCH_TRIAL_LEASE_S``)."""

    n: JsonInt = Field(1, ge=1, le=MAX_ASK, strict=True, description="trials wanted at most")
    lease_s: float | None = Field(None, gt=0, le=MAX_TRIAL_LEASE_S, description="lease length in seconds")


class TrialPublic(BaseModel):
    """One candidate to evaluate: tell its value by ``trial_id`` before ``lease_expires_at``."""

    trial_id: int
    iteration: int
    index: int
    params: list[float]
    seed: int | None
    lease: int = Field(description="which handout of this trial this is (1: first; more: an expired lease re-issued)")
    lease_expires_at: dt.datetime


class AskResponse(BaseModel):
    """Leased trials (empty while the population waits for results leased to others)."""

    trials: list[TrialPublic]
    iteration: int
    outstanding: int = Field(description="trials of the population not told yet, besides those returned: while "
                                         "trials is empty and this is > 0, ask again later")


class TellResult(_Body):
    """A trial's value (in the objective's own direction), or the error that kept it from having one."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"oneOf": [
        {"required": ["value"], "properties": {"value": {"type": "number"}, "error": {"type": "null"}}},
        {"required": ["error"], "properties": {"error": {"type": "string"}, "value": {"type": "null"}}},
    ]})

    trial_id: JsonInt = Field(ge=0, le=MAX_REQUEST_INTEGER, strict=True)
    value: float | None = None
    error: str | None = Field(None, min_length=1, max_length=MAX_ERROR_LENGTH)
    steps: JsonInt = Field(0, ge=0, le=MAX_REQUEST_INTEGER, strict=True,
                       description="simulator steps it took (counts toward max_timesteps)")
    metrics: dict[str, Any] = Field(default_factory=dict, description="JSON extras stored with the evaluation")
    # JsonInt spelled out: inside an Optional, bounds given to Field would reach the schema as "ge"/"le"
    lease: Annotated[int, Field(ge=1, le=MAX_REQUEST_INTEGER), BeforeValidator(integral)] | None = Field(
        None, strict=True, description="the lease number ask gave (flags late tells)")

    @model_validator(mode="after")
    def _value_or_error(self) -> TellResult:
        if (self.value is None) == (self.error is None):
            raise ValueError("give exactly one of value or error")
        return self


class TellRequest(_Body):
    """Results of leased trials."""

    results: list[TellResult] = Field(min_length=1, max_length=MAX_ASK)


class TellResponse(BaseModel):
    """What was recorded: all results (or none: then the answer is 404/409/422)."""

    accepted: int
    late: list[int] = Field(description="trials told after their lease ran out (still counted: nobody else told them)")
    iteration: int
    iteration_completed: bool
    state: str


def _json(body: BaseModel) -> Response:
    """``body`` as the response, serialized here: FastAPI would validate a returned model again in another thread."""
    return Response(body.model_dump_json(), media_type="application/json")


@router.post("/{job_id}/ask", response_model=AskResponse, dependencies=OwnJob,
             responses=errors(400, 404, 409, 413))
def ask(job_id: JobIdDep, body: AskRequest, sessions: SessionsDep, settings: SettingsDep,
        registry: RegistryDep) -> Response:
    """Lease up to ``n`` trials of the current population; 409 when the job has ended or is not external."""
    if body.n > settings.max_population:
        raise SpecError(("n",), f"must be at most {settings.max_population} (POLSEARCH_MAX_POPULATION)")
    with sessions() as session:
        leased = asktell.ask(session, job_id=job_id, n=body.n, lease_s=body.lease_s or settings.trial_lease_s,
                              registry=registry)
    trials = [TrialPublic(trial_id=t.id, iteration=t.iteration, index=t.index, params=t.params, seed=t.seed,
                          lease=t.leases, lease_expires_at=as_utc(t.lease_expires_at)) for t in leased["trials"]]
    return _json(AskResponse(trials=trials, iteration=leased["iteration"], outstanding=leased["outstanding"]))


@router.post("/{job_id}/tell", response_model=TellResponse, dependencies=OwnJob,
             responses=errors(400, 404, 409, 413))
def tell(job_id: JobIdDep, body: TellRequest, sessions: SessionsDep, settings: SettingsDep,
         registry: RegistryDep) -> Response:
    """Report trial results; 404: unknown trial; 409: told before, never asked, or the job has ended."""
    if len(body.results) > settings.max_population * settings.max_scenarios:
        raise SpecError(("results",), "holds more results than a population has trials")
    seen: set[int] = set()
    for i, result in enumerate(body.results):
        if result.trial_id in seen:
            raise SpecError(("results", i, "trial_id"), f"trial {result.trial_id} appears twice in one tell")
        seen.add(result.trial_id)
    reports = [asktell.Report(r.trial_id, r.value, r.error, r.steps, r.metrics, r.lease) for r in body.results]
    with sessions() as session:
        told = asktell.tell(session, job_id=job_id, reports=reports, registry=registry, settings=settings)
    return _json(TellResponse(**told))
