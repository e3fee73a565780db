"""``/v1/jobs``: submit, list, inspect, cancel and delete jobs; learning curves, evaluations, best."""

from __future__ import annotations

import time
from typing import Literal

from fastapi import APIRouter, Query, Response

from polsearch.service.storage import store
from polsearch.service.api.auth import OwnJob, PrincipalDep, SubmitAccess
from polsearch.service.api.dependencies import (MAX_REQUEST_INTEGER, JobIdDep, Offset, OwnerFilter, RegistryDep,
                                                SessionDep, SettingsDep)
from polsearch.service.storage.models import JOB_STATES
from polsearch.service.api.schemas import (Best, EvaluationPublic, IterationPublic, JobPublic, Page, best_public, errors,
                                 evaluation_public, iteration_public, job_public)
from polsearch.service.engine import continuation
from polsearch.service.spec import JobSpec, SpecError, build
from polsearch.service.spec.schema import ContinueRequest
from polsearch.service.spec.warm_start import SourceBest, warm_started

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

# How long deleting a running job waits for its runner to stop it (a cancel takes effect within ~1 s).
DELETE_WAIT_S = 5.0

State = Literal[JOB_STATES]  # type: ignore[valid-type]


@router.post("", status_code=201, response_model=JobPublic, dependencies=SubmitAccess,
             responses=errors(400, 413, 429))
def submit_job(spec: JobSpec, session: SessionDep, settings: SettingsDep, registry: RegistryDep,
               principal: PrincipalDep) -> JobPublic:
    """Validate the spec by building its objective and optimizer, then queue the job.

    With ``init.from_job`` the job starts from that job's best: its parameters are written into
    the spec as ``x0`` (with a trajectory policy's noise and normalization under ``init.policy``).
    """
    if spec.init is not None:
        spec = warm_started(spec, _source_best(session, spec.init.from_job))
    build(spec, registry, settings)
    job = store.create_job(session, name=spec.display_name, spec=spec.model_dump(mode="json"), owner=principal.owner)
    return job_public(job)


@router.get("", response_model=Page[JobPublic], responses=errors())
def list_jobs(session: SessionDep, state: State | None = None, owner: OwnerFilter = None,
              limit: int = Query(50, ge=1, le=1000), offset: Offset = 0) -> Page[JobPublic]:
    """Jobs, newest first, optionally of one state and one owner."""
    items, total = store.list_jobs(session, state=state, owner=owner, limit=limit, offset=offset)
    return Page[JobPublic](items=[job_public(j) for j in items], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobPublic, responses=errors(404))
def get_job(job_id: JobIdDep, session: SessionDep) -> JobPublic:
    """State, progress against the budget, best so far, timestamps and error of one job."""
    return job_public(store.get_job(session, job_id=job_id))


@router.get("/{job_id}/iterations", response_model=Page[IterationPublic], responses=errors(404))
def list_iterations(job_id: JobIdDep, session: SessionDep, limit: int = Query(1000, ge=1, le=10000),
                    offset: Offset = 0) -> Page[IterationPublic]:
    """The learning curve: one row per iteration, in order."""
    items, total = store.list_iterations(session, job_id=job_id, limit=limit, offset=offset)
    return Page[IterationPublic](items=[iteration_public(r) for r in items], total=total, limit=limit,
                                 offset=offset)


@router.get("/{job_id}/evaluations", response_model=Page[EvaluationPublic], responses=errors(404))
def list_evaluations(job_id: JobIdDep, session: SessionDep,
                     iteration: int | None = Query(None, ge=0, le=MAX_REQUEST_INTEGER),
                     limit: int = Query(100, ge=1, le=10000),
                     offset: Offset = 0) -> Page[EvaluationPublic]:
    """Per-candidate rows by iteration and index, optionally of one iteration."""
    items, total = store.list_evaluations(session, job_id=job_id, iteration=iteration, limit=limit, offset=offset)
    return Page[EvaluationPublic](items=[evaluation_public(r) for r in items], total=total, limit=limit,
                                  offset=offset)


@router.get("/{job_id}/best", response_model=Best, responses=errors(404, 409))
def get_best(job_id: JobIdDep, session: SessionDep) -> Best:
    """The best parameters so far, their value and iteration, and the objective metadata they need."""
    best = best_public(store.get_job(session, job_id=job_id))
    if best is None:
        raise store.Conflict(f"job {job_id} has no finite result yet")  # the job exists: 409, as evaluate and replay
    return best


@router.post("/{job_id}/cancel", response_model=JobPublic, dependencies=OwnJob, responses=errors(404, 409))
def cancel_job(job_id: JobIdDep, session: SessionDep, principal: PrincipalDep) -> JobPublic:
    """Cancel a queued job now, or a running one after its current iteration (409 if finished)."""
    return job_public(store.cancel_job(session, job_id=job_id, by=principal.owner))


@router.post("/{job_id}/continue", response_model=JobPublic, dependencies=OwnJob,
             responses=errors(400, 404, 409))
def continue_job(job_id: JobIdDep, request: ContinueRequest, session: SessionDep, settings: SettingsDep,
                 registry: RegistryDep) -> JobPublic:
    """Give a job that succeeded by its budget a larger one: it goes on from its last checkpoint.

    Its curve and rows continue, and its result equals that of the same job submitted with the
    larger budget from the start. 409 for a job that is not finished, failed, was cancelled or
    stopped by its optimizer; 422 naming the limit the job has already reached.
    """
    job = store.get_job(session, job_id=job_id)
    spec = continuation.continued_spec(job, request.budget)
    built = build(spec, registry, settings)
    last = store.get_iteration(session, job_id=job_id, index=job.iterations - 1) if job.iterations else None
    continuation.check_room(job, spec, built.optimizer, settings.max_evaluations,
                            None if last is None else last.incumbent)
    return job_public(store.continue_job(session, job_id=job_id, spec=spec.model_dump(mode="json")))


def _source_best(session: SessionDep, job_id: int) -> SourceBest:
    """The best of job ``job_id`` for a warm start; 422 at ``init.from_job`` when there is no such job."""
    try:
        source = store.get_job(session, job_id=job_id)
    except store.NotFound:
        raise SpecError(("init", "from_job"), f"job {job_id} not found") from None
    return SourceBest(job_id=source.id, params=source.best_params, iteration=source.best_iteration,
                      metadata=source.best_metadata, timesteps=source.timesteps)


@router.delete("/{job_id}", status_code=204, dependencies=OwnJob, responses=errors(404, 409))
def delete_job(job_id: JobIdDep, session: SessionDep, principal: PrincipalDep) -> Response:
    """Delete a job with all its rows; a running one is cancelled first (409 if it has not stopped in time)."""
    if store.get_job(session, job_id=job_id).state == "running":
        try:
            store.cancel_job(session, job_id=job_id, by=principal.owner)  # its runner drops the iteration soon
        except store.Conflict:  # it has just ended by itself
            pass
        deadline = time.monotonic() + DELETE_WAIT_S
        while store.get_job(session, job_id=job_id).state == "running" and time.monotonic() < deadline:
            session.rollback()  # a fresh snapshot for the next look
            time.sleep(0.1)
    store.delete_job(session, job_id=job_id)
    return Response(status_code=204)
