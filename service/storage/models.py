"""SQLAlchemy 2 ORM models: jobs, their iterations, evaluations and optimizer checkpoints; runners; studies; sweeps;
API keys and dashboard sessions.

Schema choices:

- Datetimes are naive UTC: SQLite has no time-zone type, and one convention
  for both databases keeps comparisons (lease expiry) simple. The API adds
  the UTC offset when it serializes them.
- Parameter vectors, per-scenario returns and metrics are JSON columns:
  they are read whole, never queried element by element, and JSON works the
  same on SQLite and PostgreSQL. Non-finite floats are stored as null (JSON
  has no NaN); the ``status`` column says why a value is missing.
- ``(job_id, index)`` of iterations and ``(job_id, iteration, index)`` of
  evaluations are unique: a runner that resumes after a crash cannot write
  an iteration twice, the second insert fails and its transaction rolls back.
- Children are deleted with their job (``ON DELETE CASCADE``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (JSON, BigInteger, Boolean, DateTime, Float, ForeignKey, Index, Integer, String, Text,
                        UniqueConstraint)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.sql.expression import false

NAME_LENGTH = 200
STATE_LENGTH = 16
RUNNER_ID_LENGTH = 200
STATUS_LENGTH = 16
HOST_LENGTH = 255
BACKEND_LENGTH = 16
ARM_LENGTH = 100
OWNER_LENGTH = 100  # an API key's name, which is the owner of what it creates
ROLE_LENGTH = 16
HASH_LENGTH = 64  # a SHA-256 digest in hex
PREFIX_LENGTH = 32

JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")
FINISHED_STATES = ("succeeded", "failed", "cancelled")


def utcnow() -> dt.datetime:
    """The current time as naive UTC (the convention of every datetime column)."""
    return dt.datetime.now(dt.timezone.utc).replace(tzinfo=None)


class Base(DeclarativeBase):
    """Declarative base of the polsearch models."""


class JobModel(Base):
    """One optimization job: its spec, state, counters, best candidate and runner lease."""

    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH))
    # Indexed: runners look for queued jobs and the list endpoint filters by state.
    state: Mapped[str] = mapped_column(String(STATE_LENGTH), index=True)
    # The validated, normalized job spec (what GET /v1/jobs/{id} shows as "spec").
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    # Why a succeeded job stopped, e.g. {"max_evaluations": 300}.
    stop_reason: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # Counters are written in the same transaction as each iteration, so they
    # always agree with the iteration and evaluation rows.
    iterations: Mapped[int] = mapped_column(Integer, default=0)
    evaluations: Mapped[int] = mapped_column(Integer, default=0)
    failed_evaluations: Mapped[int] = mapped_column(Integer, default=0)
    timesteps: Mapped[int] = mapped_column(BigInteger, default=0)
    # Sum of the iterations' wall times: survives restarts, drives max_seconds.
    elapsed_s: Mapped[float] = mapped_column(Float, default=0.0)
    best_params: Mapped[list[float] | None] = mapped_column(JSON, nullable=True)
    best_value: Mapped[float | None] = mapped_column(Float, nullable=True)
    best_iteration: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # What is needed beside best_params to use them, e.g. a frozen observation normalization.
    best_metadata: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    # The runner lease: who runs the job ("host:pid:token") and until when the
    # claim holds without a heartbeat. A running job with an expired lease, or
    # whose runner process on this host is gone, is taken over by another runner.
    runner_id: Mapped[str | None] = mapped_column(String(RUNNER_ID_LENGTH), nullable=True)
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    # True for the "external" objective: the API's ask/tell drives the job, no runner ever claims it.
    external: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    # The study the job belongs to (one job per arm and seed), and its arm's name; null for a plain job.
    study_id: Mapped[int | None] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE", name="fk_jobs_study_id"),
                                                 nullable=True, index=True)
    study_arm: Mapped[str | None] = mapped_column(String(ARM_LENGTH), nullable=True)
    # The sweep the job belongs to (one job per configuration and seed), and its configuration's index.
    sweep_id: Mapped[int | None] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE", name="fk_jobs_sweep_id"),
                                                 nullable=True, index=True)
    sweep_config: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # The name of the API key that created it (null: created without authentication), and of the one that asked
    # for its cancel.
    owner: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True, index=True)
    cancelled_by: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True)


class StudyModel(Base):
    """A study: several arms (algorithms) on one objective over seeds, as one job per (arm, seed).

    Its state and progress are those of its jobs; ``spec`` is the normalized study spec.
    """

    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    # The name of the API key that created it (null: created without authentication), and of the one that asked
    # for its cancel.
    owner: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True, index=True)
    cancelled_by: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True)


class SweepModel(Base):
    """A sweep: configurations of one base job over seeds, run by successive halving as one job per (config, seed).

    ``decisions`` is the coordinator's state (``service.engine.sweeps.SweepState``); ``version`` is
    raised by every write of it, so two processes never carry out one decision twice.
    """

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH))
    state: Mapped[str] = mapped_column(String(STATE_LENGTH), index=True)  # running, succeeded, cancelled
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    decisions: Mapped[dict[str, Any]] = mapped_column(JSON)
    version: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    # The name of the API key that created it (null: created without authentication), and of the one that asked
    # for its cancel.
    owner: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True, index=True)
    cancelled_by: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True)


class IterationModel(Base):
    """One learning-curve row: an optimizer iteration after its evaluations were told."""

    __tablename__ = "iterations"
    __table_args__ = (UniqueConstraint("job_id", "index", name="uq_iterations_job_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    # Cumulative over the job (what the learning curve is plotted against).
    evaluations: Mapped[int] = mapped_column(Integer)
    timesteps: Mapped[int] = mapped_column(BigInteger)
    # Of this iteration's finite candidate returns; null when none was finite.
    best: Mapped[float | None] = mapped_column(Float, nullable=True)
    mean: Mapped[float | None] = mapped_column(Float, nullable=True)
    std: Mapped[float | None] = mapped_column(Float, nullable=True)
    # The incumbent (search-distribution mean that generated this population)
    # on the training scenarios and on the held-out validation scenarios.
    incumbent: Mapped[float | None] = mapped_column(Float, nullable=True)
    validation: Mapped[float | None] = mapped_column(Float, nullable=True)
    wall_s: Mapped[float] = mapped_column(Float)
    stats: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class EvaluationModel(Base):
    """One candidate of one iteration evaluated on the training scenarios."""

    __tablename__ = "evaluations"
    __table_args__ = (
        UniqueConstraint("job_id", "iteration", "index", name="uq_evaluations_job_iteration_index"),
        # The best endpoint and the best-matches-rows check order by value.
        Index("ix_evaluations_job_value", "job_id", "value"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    iteration: Mapped[int] = mapped_column(Integer)
    index: Mapped[int] = mapped_column(Integer)
    params: Mapped[list[float]] = mapped_column(JSON)
    # Mean return over the training scenarios; null for a failed evaluation.
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    returns: Mapped[list[float | None]] = mapped_column(JSON, default=list)
    # The scenario seed of each return (null for rows written before seeds were recorded).
    seeds: Mapped[list[int | None] | None] = mapped_column(JSON, nullable=True)
    steps: Mapped[int] = mapped_column(BigInteger, default=0)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    status: Mapped[str] = mapped_column(String(STATUS_LENGTH))
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    wall_s: Mapped[float] = mapped_column(Float, default=0.0)


class CheckpointModel(Base):
    """Optimizer and objective state after an iteration: where a resumed job continues."""

    __tablename__ = "checkpoints"
    # Not unique on (job_id, iteration) by design: only the newest few rows are
    # kept, and they are written in the iteration's own transaction, whose
    # iteration row is already unique.
    __table_args__ = (Index("ix_checkpoints_job_iteration", "job_id", "iteration"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    iteration: Mapped[int] = mapped_column(Integer)
    optimizer_state: Mapped[Any] = mapped_column(JSON)
    objective_state: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class RunnerModel(Base):
    """One job runner process: where it runs, its pool, and when it last gave a sign of life.

    Upserted at start and on every heartbeat; ``stopped_at`` is set on a
    graceful exit. A runner is live while its heartbeat is younger than the
    lease. The jobs it holds are the running jobs whose ``runner_id`` is its id.
    """

    __tablename__ = "runners"

    # "host:pid:token", the same id the runner writes into jobs.runner_id.
    id: Mapped[str] = mapped_column(String(RUNNER_ID_LENGTH), primary_key=True)
    host: Mapped[str] = mapped_column(String(HOST_LENGTH))
    pid: Mapped[int] = mapped_column(Integer)
    backend: Mapped[str] = mapped_column(String(BACKEND_LENGTH))
    # Pool size (processes or Ray actors); null when the pool did not say.
    workers: Mapped[int | None] = mapped_column(Integer, nullable=True)
    started_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    # Indexed: the workers endpoint filters live runners by it.
    last_heartbeat: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow, index=True)
    stopped_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)


TRIAL_STATES = ("pending", "leased", "done", "failed")


class TrialModel(Base):
    """One candidate of an external job's population on one scenario, handed out by ask, reported by tell.

    The id is the public ``trial_id``. Rows of past populations are kept, so a
    late tell is answered "already told" (409) rather than "unknown" (404).
    ``(job_id, iteration, index, scenario)`` is unique: a population is
    written once, even when two asks race to create it.
    """

    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("job_id", "iteration", "index", "scenario", name="uq_trials_job_iteration_index_scenario"),
        # ask looks up the open trials of the current population.
        Index("ix_trials_job_iteration_state", "job_id", "iteration", "state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    iteration: Mapped[int] = mapped_column(Integer)
    # The candidate's index in its population, and the position of its scenario seed.
    index: Mapped[int] = mapped_column(Integer)
    scenario: Mapped[int] = mapped_column(Integer, default=0)
    seed: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    params: Mapped[list[float]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(STATUS_LENGTH), default="pending")
    leases: Mapped[int] = mapped_column(Integer, default=0)
    leased_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    # As told (the objective's own direction); null until told, and for a failure.
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    steps: Mapped[int] = mapped_column(BigInteger, default=0)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    told_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)



class ApiKeyModel(Base):
    """An API key: its name (the owner of what it creates), role and lifetime; never the secret itself.

    ``prefix`` is the public part of the key (shown in listings, used to find the row); ``secret_hash``
    the SHA-256 of the whole key. A key is never deleted, only revoked, so that the owners it named stay known.
    """

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(OWNER_LENGTH), index=True)
    role: Mapped[str] = mapped_column(String(ROLE_LENGTH))
    prefix: Mapped[str] = mapped_column(String(PREFIX_LENGTH), unique=True)
    secret_hash: Mapped[str] = mapped_column(String(HASH_LENGTH))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    created_by: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True)
    expires_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    revoked_by: Mapped[str | None] = mapped_column(String(OWNER_LENGTH), nullable=True)


class SessionModel(Base):
    """A dashboard sign-in: the SHA-256 of its opaque cookie value, the credential it was made from, its CSRF token.

    ``key_id`` is the API key signed in with (null: the built-in ``POLSEARCH_API_TOKEN``, whose hash is
    ``credential_hash``); the session ends with its expiry, its sign-out, or the key's revocation or expiry.
    """

    __tablename__ = "auth_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    token_hash: Mapped[str] = mapped_column(String(HASH_LENGTH), unique=True)
    key_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE",
                                                          name="fk_auth_sessions_key_id"), nullable=True)
    credential_hash: Mapped[str] = mapped_column(String(HASH_LENGTH))
    name: Mapped[str] = mapped_column(String(OWNER_LENGTH))
    role: Mapped[str] = mapped_column(String(ROLE_LENGTH))
    csrf_token: Mapped[str] = mapped_column(String(HASH_LENGTH))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(DateTime, index=True)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
