"""Plain database functions for sweeps: the sweep row, its decisions, and its jobs (one per configuration and seed).

:func:`apply_decisions` writes what one step of the coordinator decided in
one transaction, guarded by the sweep's version: the new jobs, the jobs
continued to the next rung, and the decisions themselves. A process that
decided from an older version writes nothing (another one has already done
it). Errors are :class:`~service.storage.store.NotFound` and ``Conflict``, as
for jobs.
"""

from __future__ import annotations

from typing import Any, Sequence

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from polsearch.service.storage import store
from polsearch.service.storage.models import IterationModel, JobModel, SweepModel, utcnow


def create_sweep(session: Session, *, name: str, spec: dict[str, Any], decisions: dict[str, Any],
                 owner: str | None = None) -> SweepModel:
    """Insert a running sweep owned by ``owner`` with its first decisions (its jobs come from the coordinator,
    owned by the same owner)."""
    sweep = SweepModel(name=name, state="running", spec=spec, decisions=decisions, version=0, created_at=utcnow(),
                       owner=owner)
    session.add(sweep)
    store.commit_queued(session)  # the runners' next look starts its first configurations
    return sweep


def get_sweep(session: Session, *, sweep_id: int) -> SweepModel:
    """The sweep ``sweep_id``; :class:`~service.storage.store.NotFound` if there is none."""
    sweep = session.get(SweepModel, sweep_id)
    if sweep is None:
        raise store.NotFound(f"sweep {sweep_id} not found")
    return sweep


def list_sweeps(session: Session, *, owner: str | None = None, limit: int = 50,
                offset: int = 0) -> tuple[Sequence[SweepModel], int]:
    """Sweeps, newest first, optionally of one owner, with the total count."""
    where = [] if owner is None else [SweepModel.owner == owner]
    items = session.scalars(select(SweepModel).where(*where).order_by(SweepModel.id.desc()).limit(limit)
                            .offset(offset)).all()
    return items, int(session.scalar(select(func.count()).select_from(SweepModel).where(*where)) or 0)


def running_sweeps(session: Session) -> Sequence[SweepModel]:
    """The sweeps the coordinator still decides for."""
    return session.scalars(select(SweepModel).where(SweepModel.state == "running").order_by(SweepModel.id)).all()


def jobs_of_sweeps(session: Session, *, sweep_ids: Sequence[int]) -> dict[int, list[JobModel]]:
    """The jobs of each sweep in creation order, read in one query."""
    jobs: dict[int, list[JobModel]] = {sweep_id: [] for sweep_id in sweep_ids}
    if jobs:
        for job in session.scalars(select(JobModel).where(JobModel.sweep_id.in_(list(jobs))).order_by(JobModel.id)):
            jobs[job.sweep_id].append(job)
    return jobs


def last_values(session: Session, *, sweep_ids: Sequence[int]) -> dict[int, tuple[float | None, float | None]]:
    """``job id -> (incumbent, validation)`` of each sweep job's last iteration, in one query."""
    if not sweep_ids:
        return {}
    rows = session.execute(
        select(IterationModel.job_id, IterationModel.incumbent, IterationModel.validation)
        .join(JobModel, JobModel.id == IterationModel.job_id)
        .where(JobModel.sweep_id.in_(list(sweep_ids)), IterationModel.index == JobModel.iterations - 1))
    return {job_id: (incumbent, validation) for job_id, incumbent, validation in rows}


def apply_decisions(session: Session, *, sweep_id: int, version: int, decisions: dict[str, Any], done: bool,
                    create: Sequence[tuple[int, str, dict[str, Any]]],
                    requeue: Sequence[tuple[int, dict[str, Any]]]) -> bool:
    """Write one step of the coordinator: new jobs ``(config, name, spec)``, jobs ``(id, spec)`` continued, the
    decisions; False (nothing written) when the sweep is no longer at ``version`` or no longer running."""
    changed = session.execute(
        update(SweepModel).where(SweepModel.id == sweep_id, SweepModel.version == version,
                                 SweepModel.state == "running")
        .values(decisions=decisions, version=version + 1, state="succeeded" if done else "running",
                finished_at=utcnow() if done else None)
        .execution_options(synchronize_session=False))
    if changed.rowcount != 1:
        session.rollback()
        return False
    owner = session.scalar(select(SweepModel.owner).where(SweepModel.id == sweep_id)) if create else None
    session.add_all(store.new_job(name=name, spec=spec, owner=owner, sweep_id=sweep_id, sweep_config=config)
                    for config, name, spec in create)
    for job_id, spec in requeue:
        if not store.requeue_succeeded(session, job_id=job_id, spec=spec):
            session.rollback()  # the job was deleted or changed meanwhile: decide again from what is there
            return False
    store.commit_queued(session)
    return True


def cancel_sweep(session: Session, *, sweep_id: int, by: str | None = None) -> SweepModel:
    """End a running sweep as cancelled, as asked by ``by``, and cancel its jobs that have not ended (409 if it
    has ended)."""
    changed = session.execute(update(SweepModel).where(SweepModel.id == sweep_id, SweepModel.state == "running")
                              .values(state="cancelled", finished_at=utcnow(), version=SweepModel.version + 1,
                                      cancelled_by=by)
                              .execution_options(synchronize_session=False))
    if changed.rowcount != 1:
        session.rollback()
        raise store.Conflict(f"sweep {sweep_id} is already {get_sweep(session, sweep_id=sweep_id).state}")
    store.cancel_unfinished(session, where=JobModel.sweep_id == sweep_id, by=by)
    session.commit()
    return session.get(SweepModel, sweep_id, populate_existing=True)


def delete_sweep(session: Session, *, sweep_id: int) -> None:
    """Delete a sweep that has ended, with its jobs and their rows (409 while a job of it runs)."""
    sweep = get_sweep(session, sweep_id=sweep_id)
    if sweep.state == "running":
        raise store.Conflict(f"sweep {sweep_id} is running; cancel it first")
    job_ids = list(session.scalars(select(JobModel.id).where(JobModel.sweep_id == sweep_id)))
    locked = session.execute(update(JobModel).where(JobModel.id.in_(job_ids), JobModel.state == "running")
                             .values(state=JobModel.state).execution_options(synchronize_session=False))
    if locked.rowcount:
        session.rollback()
        raise store.Conflict(f"sweep {sweep_id} has running jobs; they stop within moments of its cancel")
    store.delete_rows(session, job_ids=job_ids)
    session.delete(sweep)
    session.commit()

