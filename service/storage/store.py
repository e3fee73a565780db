"""Plain database functions over the models (keyword-only arguments, no web types).

Errors: :class:`~service.errors.NotFound` (no such job) and
:class:`~service.errors.Conflict` (the job's state does not allow the
operation), re-exported here; the API turns them into 404 and 409.
Functions that change data commit their own transaction unless noted.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any, Sequence

from polsearch.common.jsonable import jsonable
from sqlalchemy import ColumnElement, case, delete, func, insert, or_, select, update
from sqlalchemy.orm import Session

from polsearch.service.errors import Conflict, NotFound  # callers also know them as store.NotFound, store.Conflict
from polsearch.service.storage import wakeups
from polsearch.service.storage.models import (FINISHED_STATES, CheckpointModel, EvaluationModel, IterationModel, JobModel,
                                    RunnerModel, TrialModel, utcnow)


# Jobs of this objective are driven by the API's ask/tell (service.engine.asktell), never by a runner.
EXTERNAL_OBJECTIVE = "external"


# -- jobs ------------------------------------------------------------------------------
def commit_queued(session: Session) -> None:
    """Commit a transaction that queued jobs, and wake the runners for them (:mod:`~.wakeups`)."""
    wakeups.notify(session)
    session.commit()
    wakeups.wake_here()


def new_job(*, name: str, spec: dict[str, Any], owner: str | None = None, study_id: int | None = None,
            study_arm: str | None = None, sweep_id: int | None = None, sweep_config: int | None = None) -> JobModel:
    """A job row to insert: queued, or running for the ``external`` objective (ask/tell drives it)."""
    external = spec.get("objective", {}).get("name") == EXTERNAL_OBJECTIVE
    return JobModel(name=name, state="running" if external else "queued", spec=spec, iterations=0, evaluations=0,
                    failed_evaluations=0, timesteps=0, elapsed_s=0.0, cancel_requested=False, created_at=utcnow(),
                    external=external, owner=owner, study_id=study_id, study_arm=study_arm, sweep_id=sweep_id,
                    sweep_config=sweep_config)


def create_job(session: Session, *, name: str, spec: dict[str, Any], owner: str | None = None) -> JobModel:
    """Insert a queued job owned by ``owner`` (see :func:`new_job`)."""
    job = new_job(name=name, spec=spec, owner=owner)
    session.add(job)
    commit_queued(session)
    return job


def get_job(session: Session, *, job_id: int) -> JobModel:
    """The job ``job_id``; :class:`NotFound` if there is none."""
    job = session.get(JobModel, job_id)
    if job is None:
        raise NotFound(f"job {job_id} not found")
    return job


def list_jobs(session: Session, *, state: str | None = None, owner: str | None = None, limit: int = 50,
              offset: int = 0) -> tuple[Sequence[JobModel], int]:
    """Jobs, newest first, optionally of one state and one owner; with the total count."""
    query = select(JobModel)
    count = select(func.count()).select_from(JobModel)
    for column, wanted in ((JobModel.state, state), (JobModel.owner, owner)):
        if wanted is not None:
            query = query.where(column == wanted)
            count = count.where(column == wanted)
    items = session.scalars(query.order_by(JobModel.id.desc()).limit(limit).offset(offset)).all()
    return items, int(session.scalar(count) or 0)


def count_active_jobs(session: Session) -> int:
    """How many jobs are queued or running."""
    return int(session.scalar(select(func.count()).select_from(JobModel)
                              .where(JobModel.state.not_in(FINISHED_STATES))) or 0)


def cancel_job(session: Session, *, job_id: int, by: str | None = None) -> JobModel:
    """Cancel a queued job at once, or ask the runner of a running one to stop after this iteration.

    One conditional UPDATE decides: a job that ends meanwhile (its runner
    writes ``succeeded``) is a 409, never turned into ``cancelled``. ``by``
    (who asked) is recorded in ``cancelled_by``.
    """
    changed = cancel_unfinished(session, where=JobModel.id == job_id, by=by)
    if changed != 1:
        session.rollback()
        raise Conflict(f"job {job_id} is already {get_job(session, job_id=job_id).state}")
    session.commit()
    return session.get(JobModel, job_id, populate_existing=True)


def cancel_unfinished(session: Session, *, where: ColumnElement[bool], by: str | None = None) -> int:
    """Cancel the jobs matching ``where`` that have not ended, as asked by ``by`` (no commit): queued and
    external ones at once, running ones by their runner after its iteration; how many were not ended."""
    ends_now = or_(JobModel.state == "queued", JobModel.external.is_(True))  # an external job has no runner
    changed = session.execute(
        update(JobModel).where(where, JobModel.state.notin_(FINISHED_STATES))
        .values(cancel_requested=True, cancelled_by=by, state=case((ends_now, "cancelled"), else_=JobModel.state),
                finished_at=case((ends_now, utcnow()), else_=JobModel.finished_at))
        .execution_options(synchronize_session=False))
    return changed.rowcount


def requeue_succeeded(session: Session, *, job_id: int, spec: dict[str, Any]) -> bool:
    """Queue a succeeded job again with ``spec`` (no commit); False when it is not (or no longer) succeeded.

    One conditional UPDATE decides, so two continues of one job cannot both queue it.
    """
    changed = session.execute(
        update(JobModel).where(JobModel.id == job_id, JobModel.state == "succeeded", JobModel.external.is_(False))
        .values(spec=spec, state="queued", finished_at=None, stop_reason=None, error=None, cancel_requested=False)
        .execution_options(synchronize_session=False))
    return changed.rowcount == 1


def continue_job(session: Session, *, job_id: int, spec: dict[str, Any]) -> JobModel:
    """Queue a succeeded job again with ``spec`` (its larger budget); it resumes from its last checkpoint.

    A second continue of the same job, once it is queued, is a 409.
    """
    if not requeue_succeeded(session, job_id=job_id, spec=spec):
        session.rollback()
        raise Conflict(f"job {job_id} is {get_job(session, job_id=job_id).state}, no longer succeeded")
    commit_queued(session)
    return session.get(JobModel, job_id, populate_existing=True)


def delete_job(session: Session, *, job_id: int) -> None:
    """Delete a job that is not running, with its iterations, evaluations, checkpoints and trials.

    The job is locked by a conditional UPDATE first (not running), so a
    runner cannot claim it between the check and the delete.
    """
    locked = session.execute(update(JobModel).where(JobModel.id == job_id, JobModel.state != "running")
                             .values(state=JobModel.state).execution_options(synchronize_session=False))
    if locked.rowcount != 1:
        session.rollback()
        get_job(session, job_id=job_id)
        raise Conflict(f"job {job_id} is running; cancel it first")
    delete_rows(session, job_ids=[job_id])
    session.commit()


def delete_rows(session: Session, *, job_ids: Sequence[int]) -> None:
    """Delete these jobs with their iterations, evaluations, checkpoints and trials (no commit, no state check)."""
    for model in (EvaluationModel, IterationModel, CheckpointModel, TrialModel):
        session.execute(delete(model).where(model.job_id.in_(list(job_ids))))
    session.execute(delete(JobModel).where(JobModel.id.in_(list(job_ids))))


# -- learning curve and evaluations ----------------------------------------------------------
def list_iterations(session: Session, *, job_id: int, limit: int = 1000,
                    offset: int = 0) -> tuple[Sequence[IterationModel], int]:
    """The job's iteration rows in order, with their total count."""
    get_job(session, job_id=job_id)
    where = IterationModel.job_id == job_id
    items = session.scalars(select(IterationModel).where(where).order_by(IterationModel.index)
                            .limit(limit).offset(offset)).all()
    return items, int(session.scalar(select(func.count()).select_from(IterationModel).where(where)) or 0)


def list_evaluations(session: Session, *, job_id: int, iteration: int | None = None, limit: int = 100,
                     offset: int = 0) -> tuple[Sequence[EvaluationModel], int]:
    """The job's evaluation rows by (iteration, index), optionally of one iteration, with the total."""
    get_job(session, job_id=job_id)
    where = [EvaluationModel.job_id == job_id]
    if iteration is not None:
        where.append(EvaluationModel.iteration == iteration)
    items = session.scalars(select(EvaluationModel).where(*where)
                            .order_by(EvaluationModel.iteration, EvaluationModel.index)
                            .limit(limit).offset(offset)).all()
    return items, int(session.scalar(select(func.count()).select_from(EvaluationModel).where(*where)) or 0)


def get_iteration(session: Session, *, job_id: int, index: int) -> IterationModel:
    """Iteration row ``index`` of the job; :class:`NotFound` if it was not written."""
    row = session.scalars(select(IterationModel).where(IterationModel.job_id == job_id,
                                                       IterationModel.index == index)).first()
    if row is None:
        raise NotFound(f"iteration {index} of job {job_id} not found")
    return row


def latest_checkpoint(session: Session, *, job_id: int) -> CheckpointModel | None:
    """The newest checkpoint of the job (None before its first iteration)."""
    return session.scalars(select(CheckpointModel).where(CheckpointModel.job_id == job_id)
                           .order_by(CheckpointModel.iteration.desc()).limit(1)).first()


# -- the runner's lease --------------------------------------------------------------------
def db_now(session: Session) -> dt.datetime:
    """The database's current time as naive UTC: the one clock of every lease and heartbeat.

    Runners on several machines share a PostgreSQL server, so leases are
    timed by its clock (``now()``, the transaction's start), never by each
    runner's own. SQLite lives on one machine, whose clock it is anyway.
    """
    clock = db_clock(session.get_bind().dialect.name)
    return utcnow() if clock is None else session.scalar(select(clock))


def db_clock(dialect: str) -> ColumnElement[dt.datetime] | None:
    """The SQL of :func:`db_now` on ``dialect``, to fetch with another statement; None: the clock is this machine's."""
    if dialect == "postgresql":
        return func.timezone("UTC", func.now())
    return None


def claim_job(session: Session, *, runner_id: str, lease_s: float,
              dead_runners: Sequence[str] = (), exclude: Sequence[int] = ()) -> JobModel | None:
    """Take the oldest queued job, or a running one whose lease expired or whose runner is dead.

    ``exclude``: the jobs the claiming runner drives already. A lease of its
    own that ran out under load must not give it a second driver of the job.

    The candidate is read with ``FOR UPDATE SKIP LOCKED`` (PostgreSQL) and
    taken with a compare-and-set update that repeats every condition, so two
    runners never both win the same job, also on SQLite (which has no row
    locks but runs one writing statement at a time).
    """
    now = db_now(session)
    takeover = or_(JobModel.lease_expires_at < now, JobModel.runner_id.in_(list(dead_runners)))
    claimable = or_(JobModel.state == "queued", (JobModel.state == "running") & takeover) & ~JobModel.external
    if exclude:
        claimable = claimable & JobModel.id.not_in(list(exclude))
    candidate = session.scalars(
        select(JobModel).where(claimable)
        .order_by(JobModel.id).limit(1).with_for_update(skip_locked=True)).first()
    if candidate is None:
        session.rollback()
        return None
    taken = session.execute(
        update(JobModel).where(JobModel.id == candidate.id, JobModel.state == candidate.state, claimable,
                               (JobModel.runner_id == candidate.runner_id) if candidate.runner_id is not None
                               else JobModel.runner_id.is_(None))
        .values(state="running", runner_id=runner_id, lease_expires_at=now + dt.timedelta(seconds=lease_s),
                started_at=candidate.started_at or now)
        .execution_options(synchronize_session=False))
    session.commit()
    if taken.rowcount != 1:
        return None
    session.refresh(candidate)
    return candidate


def claim_jobs(session: Session, *, runner_id: str, lease_s: float, limit: int,
               dead_runners: Sequence[str] = (), exclude: Sequence[int] = ()) -> list[int]:
    """The ids of up to ``limit`` jobs taken as :func:`claim_job` takes one, oldest first (fewer when fewer wait)."""
    claimed: list[int] = []
    while len(claimed) < limit:
        job = claim_job(session, runner_id=runner_id, lease_s=lease_s, dead_runners=dead_runners, exclude=exclude)
        if job is None:
            break
        claimed.append(job.id)
    return claimed


def running_runner_ids(session: Session) -> list[str]:
    """The runner ids holding running jobs."""
    return [r for r in session.scalars(select(JobModel.runner_id).where(JobModel.state == "running")) if r]


def renew_lease(session: Session, *, job_id: int, runner_id: str, lease_s: float) -> bool:
    """Extend this runner's lease on the job; False when the runner no longer holds it."""
    return job_id in renew_leases(session, job_ids=[job_id], runner_id=runner_id, lease_s=lease_s)


def renew_leases(session: Session, *, job_ids: Sequence[int], runner_id: str, lease_s: float) -> set[int]:
    """Extend this runner's leases on ``job_ids`` in one statement; returns the ids it still holds."""
    if not job_ids:
        return set()
    held = JobModel.id.in_(list(job_ids)) & (JobModel.runner_id == runner_id) & (JobModel.state == "running")
    session.execute(update(JobModel).where(held)
                    .values(lease_expires_at=db_now(session) + dt.timedelta(seconds=lease_s))
                    .execution_options(synchronize_session=False))
    kept = set(session.scalars(select(JobModel.id).where(held)))
    session.commit()
    return kept


def cancel_requests(session: Session, *, job_ids: Sequence[int]) -> set[int]:
    """Which of ``job_ids`` someone asked to cancel, or deleted (one query)."""
    if not job_ids:
        return set()
    found = dict(session.execute(select(JobModel.id, JobModel.cancel_requested)
                                 .where(JobModel.id.in_(list(job_ids)))).all())
    session.rollback()
    return {job_id for job_id in job_ids if found.get(job_id, True)}


def _owned_job(session: Session, *, job_id: int, runner_id: str) -> JobModel | None:
    """The job if this runner still holds it, else None; it stays locked until the caller's commit.

    The check is a conditional UPDATE, not a SELECT: it takes the write lock
    at once (the row on PostgreSQL, the whole database on SQLite, whose
    driver would run a SELECT outside any transaction), so no other runner
    can take the job over between the check and the caller's writes.
    """
    held = session.execute(update(JobModel).where(JobModel.id == job_id, JobModel.runner_id == runner_id,
                                                  JobModel.state == "running")
                           .values(runner_id=runner_id).execution_options(synchronize_session=False))
    return session.get(JobModel, job_id, populate_existing=True) if held.rowcount == 1 else None


@dataclass(frozen=True)
class RecordedIteration:
    """What :func:`record_iteration` saw of its job as it wrote: whether someone asked to cancel it."""

    cancel_requested: bool


def record_iteration(session: Session, *, job_id: int, runner_id: str, iteration: dict[str, Any],
                     evaluations: Sequence[dict[str, Any]], optimizer_state: Any, objective_state: dict[str, Any],
                     job_updates: dict[str, Any], keep_checkpoints: int,
                     lease_s: float) -> RecordedIteration | None:
    """A runner's iteration: its rows, checkpoint, job counters and renewed lease in ONE transaction; commits.

    The job's counters and lease are set by one conditional UPDATE that is
    also the ownership check (it takes the write lock at once, as
    :func:`_owned_job` explains) and reads whether a cancel was asked for,
    so that the runner ends a cancelled job before its next iteration.
    Returns None (and writes nothing) when this runner no longer holds the job.
    """
    values = {**jsonable(job_updates), "lease_expires_at": db_now(session) + dt.timedelta(seconds=lease_s)}
    held = session.execute(update(JobModel).where(JobModel.id == job_id, JobModel.runner_id == runner_id,
                                                  JobModel.state == "running")
                           .values(**values).returning(JobModel.cancel_requested)
                           .execution_options(synchronize_session=False)).first()
    if held is None:
        session.rollback()
        return None
    _insert_iteration(session, job_id, iteration=iteration, evaluations=evaluations, optimizer_state=optimizer_state,
                      objective_state=objective_state, keep_checkpoints=keep_checkpoints, now=utcnow())
    session.commit()
    return RecordedIteration(cancel_requested=bool(held.cancel_requested))


def write_iteration(session: Session, job: JobModel, *, iteration: dict[str, Any],
                    evaluations: Sequence[dict[str, Any]], optimizer_state: Any, objective_state: dict[str, Any],
                    job_updates: dict[str, Any], keep_checkpoints: int, now: dt.datetime | None = None) -> None:
    """Write one iteration of a job the caller has locked (ask/tell): its rows, checkpoint, job counters.

    Does not commit. The runner writes through :func:`record_iteration`;
    both insert through one function, the only writer of iterations,
    evaluations and checkpoints.
    """
    _insert_iteration(session, job.id, iteration=iteration, evaluations=evaluations, optimizer_state=optimizer_state,
                      objective_state=objective_state, keep_checkpoints=keep_checkpoints, now=now or utcnow())
    for key, value in jsonable(job_updates).items():
        setattr(job, key, value)


def _insert_iteration(session: Session, job_id: int, *, iteration: dict[str, Any],
                      evaluations: Sequence[dict[str, Any]], optimizer_state: Any, objective_state: dict[str, Any],
                      keep_checkpoints: int, now: dt.datetime) -> None:
    """The iteration row, its evaluation rows and its checkpoint; the checkpoints of the newest
    ``keep_checkpoints`` iterations are kept, older ones deleted."""
    index = iteration["index"]
    connection = session.connection()
    connection.execute(insert(IterationModel.__table__), {"job_id": job_id, "created_at": now, **jsonable(iteration)})
    if evaluations:  # one multi-row INSERT, not an ORM object per row
        connection.execute(insert(EvaluationModel.__table__), [{"job_id": job_id, "iteration": index, **jsonable(row)}
                                                               for row in evaluations])
    connection.execute(insert(CheckpointModel.__table__), {
        "job_id": job_id, "iteration": index, "optimizer_state": jsonable(optimizer_state),
        "objective_state": jsonable(objective_state), "created_at": now})
    connection.execute(delete(CheckpointModel.__table__).where(CheckpointModel.job_id == job_id,
                                                               CheckpointModel.iteration <= index - keep_checkpoints))


def end_job(job: JobModel, state: str, *, error: str | None = None, stop_reason: dict[str, Any] | None = None) -> None:
    """Mark a job the caller has locked as ended (succeeded, failed or cancelled); does not commit."""
    job.state, job.error, job.stop_reason = state, error, jsonable(stop_reason)
    job.finished_at, job.runner_id, job.lease_expires_at = utcnow(), None, None


def finish_job(session: Session, *, job_id: int, runner_id: str, state: str, error: str | None = None,
               stop_reason: dict[str, Any] | None = None) -> bool:
    """End a job this runner holds (succeeded, failed or cancelled) and drop the lease."""
    job = _owned_job(session, job_id=job_id, runner_id=runner_id)
    if job is None:
        session.rollback()
        return False
    end_job(job, state, error=error, stop_reason=stop_reason)
    session.commit()
    return True


def release_job(session: Session, *, job_id: int, runner_id: str) -> bool:
    """Give a running job back to the queue (the runner stops); it resumes from its checkpoint."""
    job = _owned_job(session, job_id=job_id, runner_id=runner_id)
    if job is None:
        session.rollback()
        return False
    job.state, job.runner_id, job.lease_expires_at = "queued", None, None
    commit_queued(session)
    return True


# -- runners -----------------------------------------------------------------------------------
# Rows of runners silent for longer are deleted when a runner starts.
RUNNER_RETENTION = dt.timedelta(days=7)


def beat_runner(session: Session, *, runner_id: str, host: str, pid: int, backend: str,
                workers: int | None) -> None:
    """Insert this runner's row (at its start) or renew its heartbeat (upsert; only it writes its row).

    A stopped runner stays stopped: a beat that comes after the sign-off changes nothing.
    """
    now = db_now(session)
    row = session.get(RunnerModel, runner_id)
    if row is None:  # a start: forget runners that have not been heard of for long
        session.execute(delete(RunnerModel).where(RunnerModel.last_heartbeat < now - RUNNER_RETENTION))
        session.add(RunnerModel(id=runner_id, host=host, pid=pid, backend=backend, workers=workers,
                                started_at=now, last_heartbeat=now))
    elif row.stopped_at is None:
        row.backend, row.workers, row.last_heartbeat = backend, workers, now
    session.commit()


def stop_runner(session: Session, *, runner_id: str) -> None:
    """Mark the runner as stopped (its graceful exit); it leaves the live list at once."""
    session.execute(update(RunnerModel).where(RunnerModel.id == runner_id).values(stopped_at=db_now(session)))
    session.commit()


def live_runners(session: Session, *, lease_s: float) -> list[tuple[RunnerModel, list[int]]]:
    """Runners not stopped whose last heartbeat is younger than ``lease_s``, oldest first, with their running jobs."""
    since = db_now(session) - dt.timedelta(seconds=lease_s)
    runners = session.scalars(select(RunnerModel).where(RunnerModel.stopped_at.is_(None),
                                                        RunnerModel.last_heartbeat >= since)
                              .order_by(RunnerModel.started_at, RunnerModel.id)).all()
    held: dict[str, list[int]] = {r.id: [] for r in runners}
    if held:
        for job_id, runner_id in session.execute(
                select(JobModel.id, JobModel.runner_id).where(JobModel.state == "running",
                                                              JobModel.runner_id.in_(list(held)))
                .order_by(JobModel.id)):
            held[runner_id].append(job_id)
    session.rollback()
    return [(r, held[r.id]) for r in runners]
