"""``/v1/studies``: compare algorithms on one objective over seeds and common scenarios (one job per arm and seed)."""

from __future__ import annotations

import time
from fastapi import APIRouter, HTTPException, Query, Response
from sqlalchemy.orm import Session

from polsearch.service.analysis.study_results import Run, study_results
from polsearch.service.api.auth import OwnStudy, PrincipalDep, SubmitAccess
from polsearch.service.api.dependencies import Offset, OwnerFilter, RegistryDep, SessionDep, SettingsDep, StudyIdDep
from polsearch.service.api.schemas import Page, StudyPublic, StudyResults, errors, study_public
from polsearch.service.spec.study import StudySpec, check_study
from polsearch.service.storage import store, studies
from polsearch.service.storage.models import StudyModel

router = APIRouter(prefix="/v1/studies", tags=["studies"])

# How long deleting a study with running jobs waits for their runners to stop them.
DELETE_WAIT_S = 10.0


def _public(session: Session, study: StudyModel) -> StudyPublic:
    return study_public(study, studies.study_jobs(session, study_id=study.id))


@router.post("", status_code=201, response_model=StudyPublic, dependencies=SubmitAccess,
             responses=errors(400, 413, 429))
def create_study(spec: StudySpec, session: SessionDep, settings: SettingsDep, registry: RegistryDep,
                 principal: PrincipalDep) -> StudyPublic:
    """Check the study (every arm's job is built), then queue one job per arm and seed."""
    check_study(spec, registry, settings)
    jobs = [(arm.name, f"{spec.name}/{arm.name}/{seed}", spec.job_spec(arm, seed))
            for arm in spec.arms for seed in spec.seeds]
    active = store.count_active_jobs(session)
    if active + len(jobs) > settings.max_active_jobs:
        raise HTTPException(status_code=429, detail=f"{active} jobs are queued or running and the study adds "
                                                    f"{len(jobs)}; the limit is {settings.max_active_jobs} "
                                                    "(POLSEARCH_MAX_ACTIVE_JOBS)")
    study = studies.create_study(session, name=spec.name, spec=spec.model_dump(mode="json"), jobs=jobs,
                                 owner=principal.owner)
    return _public(session, study)


@router.get("", response_model=Page[StudyPublic], responses=errors())
def list_studies(session: SessionDep, owner: OwnerFilter = None, limit: int = Query(50, ge=1, le=1000),
                 offset: Offset = 0) -> Page[StudyPublic]:
    """Studies, newest first, optionally of one owner."""
    items, total = studies.list_studies(session, owner=owner, limit=limit, offset=offset)
    jobs = studies.jobs_of_studies(session, study_ids=[s.id for s in items])  # one query for the page's jobs
    return Page[StudyPublic](items=[study_public(s, jobs[s.id]) for s in items], total=total, limit=limit,
                             offset=offset)


@router.get("/{study_id}", response_model=StudyPublic, responses=errors(404))
def get_study(study_id: StudyIdDep, session: SessionDep) -> StudyPublic:
    """State, arms, their jobs and progress."""
    return _public(session, studies.get_study(session, study_id=study_id))


@router.get("/{study_id}/results", response_model=StudyResults, responses=errors(404))
def get_results(study_id: StudyIdDep, session: SessionDep) -> StudyResults:
    """Per arm the final held-out (or, without held-out scenarios, incumbent) value with intervals,
    pairwise comparisons, and curves with bands (so far)."""
    study = studies.get_study(session, study_id=study_id)
    jobs = studies.study_jobs(session, study_id=study_id)
    curves = studies.study_curves(session, job_ids=[job.id for job in jobs])
    runs = [Run(arm=job.study_arm, seed=job.spec["seed"], job_id=job.id, state=job.state, curve=curves[job.id])
            for job in jobs]
    return StudyResults(study_id=study.id, state=studies.study_state([job.state for job in jobs]),
                        **study_results(study.spec, runs))


@router.post("/{study_id}/cancel", response_model=StudyPublic, dependencies=OwnStudy,
             responses=errors(404, 409))
def cancel_study(study_id: StudyIdDep, session: SessionDep, principal: PrincipalDep) -> StudyPublic:
    """Cancel every job of the study that has not ended (409 if all have)."""
    return _public(session, studies.cancel_study(session, study_id=study_id, by=principal.owner))


@router.delete("/{study_id}", status_code=204, dependencies=OwnStudy, responses=errors(404, 409))
def delete_study(study_id: StudyIdDep, session: SessionDep, principal: PrincipalDep) -> Response:
    """Delete the study and all its jobs; running jobs are cancelled first (409 if they have not stopped in time)."""
    jobs = studies.study_jobs(session, study_id=studies.get_study(session, study_id=study_id).id)
    if any(job.state == "running" for job in jobs):
        try:
            studies.cancel_study(session, study_id=study_id, by=principal.owner)
        except store.Conflict:  # they have just ended by themselves
            pass
        deadline = time.monotonic() + DELETE_WAIT_S
        while time.monotonic() < deadline and any(
                job.state == "running" for job in studies.study_jobs(session, study_id=study_id)):
            session.rollback()  # a fresh snapshot for the next look
            time.sleep(0.1)
    studies.delete_study(session, study_id=study_id)
    return Response(status_code=204)
