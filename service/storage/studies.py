"""Plain database functions for studies: a study row and its jobs, one per (arm, seed).

A study has no state column: its state is its jobs' (:func:`study_state`),
so cancelling, finishing or resuming the jobs is all there is to it. Errors
are :class:`~service.storage.store.NotFound` and ``Conflict``, as for jobs.
"""

from __future__ import annotations

from typing import Any, Sequence

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from polsearch.service.storage import store
from polsearch.service.storage.models import FINISHED_STATES, IterationModel, JobModel, StudyModel, utcnow


def create_study(session: Session, *, name: str, spec: dict[str, Any], jobs: Sequence[tuple[str, str, dict[str, Any]]],
                 owner: str | None = None) -> StudyModel:
    """Insert the study and its queued jobs, given as ``(arm, job name, job spec)``, all owned by ``owner``, in one
    transaction."""
    study = StudyModel(name=name, spec=spec, created_at=utcnow(), owner=owner)
    session.add(study)
    session.flush()
    session.add_all(store.new_job(name=job_name, spec=job_spec, owner=owner, study_id=study.id, study_arm=arm)
                    for arm, job_name, job_spec in jobs)
    store.commit_queued(session)
    return study


def get_study(session: Session, *, study_id: int) -> StudyModel:
    """The study ``study_id``; :class:`~service.storage.store.NotFound` if there is none."""
    study = session.get(StudyModel, study_id)
    if study is None:
        raise store.NotFound(f"study {study_id} not found")
    return study


def list_studies(session: Session, *, owner: str | None = None, limit: int = 50,
                 offset: int = 0) -> tuple[Sequence[StudyModel], int]:
    """Studies, newest first, optionally of one owner, with the total count."""
    where = [] if owner is None else [StudyModel.owner == owner]
    items = session.scalars(select(StudyModel).where(*where).order_by(StudyModel.id.desc()).limit(limit)
                            .offset(offset)).all()
    return items, int(session.scalar(select(func.count()).select_from(StudyModel).where(*where)) or 0)


def study_jobs(session: Session, *, study_id: int) -> Sequence[JobModel]:
    """The study's jobs in creation order (arm by arm, seed by seed)."""
    return session.scalars(select(JobModel).where(JobModel.study_id == study_id).order_by(JobModel.id)).all()


def jobs_of_studies(session: Session, *, study_ids: Sequence[int]) -> dict[int, list[JobModel]]:
    """The jobs of each of ``study_ids`` in creation order, read in one query (a page of studies)."""
    jobs: dict[int, list[JobModel]] = {study_id: [] for study_id in study_ids}
    if jobs:
        for job in session.scalars(select(JobModel).where(JobModel.study_id.in_(list(jobs))).order_by(JobModel.id)):
            jobs[job.study_id].append(job)
    return jobs


CURVE_COLUMNS = ("evaluations", "timesteps", "incumbent", "validation", "wall_s")


def study_curves(session: Session, *, job_ids: Sequence[int]) -> dict[int, list[dict[str, Any]]]:
    """Each job's learning-curve rows with the columns a study's results use (:data:`CURVE_COLUMNS`), in order."""
    curves: dict[int, list[dict[str, Any]]] = {job_id: [] for job_id in job_ids}
    columns = [getattr(IterationModel, name) for name in CURVE_COLUMNS]
    rows = session.execute(select(IterationModel.job_id, *columns).where(IterationModel.job_id.in_(list(curves)))
                           .order_by(IterationModel.job_id, IterationModel.index))
    for job_id, *values in rows:  # plain tuples of the columns a result needs, not ORM rows
        curves[job_id].append(dict(zip(CURVE_COLUMNS, values)))
    return curves


def study_state(states: Sequence[str]) -> str:
    """A study's state from its jobs': queued, running, and once all have ended failed, cancelled or succeeded."""
    if all(state == "queued" for state in states):
        return "queued"
    if any(state not in FINISHED_STATES for state in states):
        return "running"
    for ended in ("failed", "cancelled"):
        if ended in states:
            return ended
    return "succeeded"


def cancel_study(session: Session, *, study_id: int, by: str | None = None) -> StudyModel:
    """Cancel every job of the study that has not ended, as asked by ``by`` (409 when all have)."""
    study = get_study(session, study_id=study_id)
    if not store.cancel_unfinished(session, where=JobModel.study_id == study_id, by=by):
        session.rollback()
        raise store.Conflict(f"every job of study {study_id} has already ended")
    study.cancelled_by = by
    session.commit()
    return session.get(StudyModel, study_id, populate_existing=True)


def delete_study(session: Session, *, study_id: int) -> None:
    """Delete the study with all its jobs and their rows; 409 while one of them runs.

    The jobs are locked first by a conditional UPDATE (none running), as
    :func:`~service.storage.store.delete_job` does for one job.
    """
    get_study(session, study_id=study_id)
    job_ids = [job.id for job in study_jobs(session, study_id=study_id)]
    locked = session.execute(update(JobModel).where(JobModel.study_id == study_id, JobModel.state != "running")
                             .values(state=JobModel.state).execution_options(synchronize_session=False))
    if locked.rowcount != len(job_ids):
        session.rollback()
        raise store.Conflict(f"{len(job_ids) - locked.rowcount} job(s) of study {study_id} are running; "
                             "cancel the study first")
    store.delete_rows(session, job_ids=job_ids)
    session.execute(delete(StudyModel).where(StudyModel.id == study_id))
    session.commit()
