"""Service settings, read once from ``POLSEARCH_*`` environment variables.

``get_settings()`` returns the process-wide :class:`Settings`; tests and the
CLI build their own ``Settings(...)`` and pass it down explicitly.
"""

from __future__ import annotations

from typing import Any

import functools
import os
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATABASE_URL = "sqlite:///./polsearch.db"
# The longest lease of an ask/tell trial, by setting or by request: a week (a longer one overflows no clock, but
# is no lease any more).
MAX_TRIAL_LEASE_S = 7 * 24 * 3600.0


class Settings(BaseSettings):
    """Everything an operator can set; each field is ``POLSEARCH_<FIELD>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="POLSEARCH_", extra="ignore")

    database_url: str = Field(DEFAULT_DATABASE_URL, description="SQLAlchemy URL: sqlite:///path or postgresql+psycopg://...")
    auto_migrate: bool | None = Field(
        None, description="migrate the schema to head at start; None: only for SQLite databases")
    workers: int | None = Field(None, ge=1, description="worker processes of the local pool (None: CPU count)")
    eval_timeout_s: float | None = Field(600.0, gt=0, description="per-evaluation time limit in seconds (None: none)")
    max_failed_fraction: float = Field(
        0.5, ge=0, le=1, description="a job fails once more than this share of its evaluations failed")
    min_evaluations_before_failing: int = Field(
        10, ge=1, description="the failed share is only judged after this many evaluations; at most max_evaluations "
                              "(beyond it no job would ever be failed for its failed evaluations)")
    max_running_jobs: int | None = Field(
        None, ge=1, description="jobs one runner drives at once over its pool (None: the pool's worker count, so "
                                "that even jobs of one candidate keep every worker busy)")
    lease_s: float = Field(30.0, gt=0, description="how long a runner's claim on a job (and its runner row) lasts "
                                                   "without a heartbeat; more than heartbeat_s")
    heartbeat_s: float = Field(5.0, gt=0, description="how often a runner renews its leases; less than lease_s (else "
                                                      "every lease lapses between two heartbeats and another runner "
                                                      "takes the job), best a few times less")
    poll_s: float = Field(2.0, gt=0, description="how often an idle runner looks for claimable jobs: queued ones "
                                                 "wake it at once when its own process's API queued them or, on "
                                                 "PostgreSQL, any process did (LISTEN/NOTIFY); jobs whose lease ran "
                                                 "out, and jobs queued by another process on SQLite, wait for this "
                                                 "poll (any value fits any lease: leases are renewed by heartbeat_s)")
    keep_checkpoints: int = Field(2, ge=1, description="optimizer checkpoints kept per job (the newest ones)")
    max_dimension: int = Field(5000, ge=1, description="largest accepted parameter dimension")
    max_study_jobs: int = Field(200, ge=1, description="most jobs (arms x seeds) one study may create")
    max_population: int = Field(10_000, ge=1, description="largest accepted population (candidates per iteration)")
    max_population_x_dimension: int = Field(
        1_000_000, ge=1, description="largest accepted population times dimension (numbers stored per iteration)")
    max_scenarios: int = Field(1000, ge=1, description="largest accepted number of training plus validation scenarios")
    max_evaluations: int = Field(
        1_000_000, ge=1, description="evaluation rows stored per job at most; a job stops when it reaches them")
    max_evaluate_scenarios: int = Field(100, ge=1, description="scenarios accepted by one POST /v1/evaluate")
    plugins: str = Field(
        "", description="extra objectives, comma-separated 'name=module:factory' entries (operator only)")
    api_token: str | None = Field(
        None, description="a built-in admin key (named 'api-token'): when set, or once an API key exists "
                          "('polsearch keys create'), every change needs 'Authorization: Bearer <key>'")
    protect_reads: bool = Field(
        False, description="reads (GET) need a key (or a dashboard sign-in) too, except /healthz, the sign-in and "
                           "the dashboard's pages and assets")
    session_ttl_s: float = Field(
        8 * 3600.0, gt=0, le=30 * 24 * 3600.0,
        description="how long a dashboard sign-in lasts (at most the key's own expiry; sign-out ends it sooner)")
    auth_failure_limit: int = Field(
        10, ge=1, description="failed authentications per client address within auth_failure_window_s before its "
                              "requests with credentials get 429")
    auth_failure_window_s: float = Field(60.0, gt=0, description="the window of auth_failure_limit, in seconds")
    ray_runtime_env: dict[str, Any] | None = Field(
        None, description="Ray runtime environment of the workers with --backend ray, as JSON, e.g. "
                          '{"py_modules": ["/path/to/my_plugin"]} (docs/ray.md)')
    ray_tasks_per_call: int = Field(
        16, ge=1, le=1000, description="most tasks one Ray actor call carries when more are queued than there are "
                                        "actors and the tasks are short (1: one task per call; docs/ray.md)")
    access_log: bool = Field(
        False, description="log one line per HTTP request (off by default, as in gunicorn: dashboards poll "
                           "and ask/tell clients make hundreds of requests a second; costs ~6% of ask/tell speed)")
    max_request_bytes: int = Field(4 * 1024 * 1024, ge=1024, description="largest accepted request body (413 above)")
    max_active_jobs: int = Field(
        1000, ge=1, description="queued plus running jobs at most; a submission beyond it gets 429")
    max_sweep_jobs: int = Field(
        2000, ge=1, description="jobs one sweep may create at most (configurations x seeds)")
    max_sweep_budget: int = Field(
        10**10, ge=1, description="configurations x seeds x max_budget of one sweep at most (its worst case)")
    trial_lease_s: float = Field(
        300.0, gt=0, le=MAX_TRIAL_LEASE_S,
        description="how long an asked trial of an external job stays leased before it is handed out again (at most "
                    "a week, as a lease_s an ask may request; unrelated to lease_s, which is a runner's)")

    @field_validator("database_url")
    @classmethod
    def _normalize_database_url(cls, url: str) -> str:
        """Accept ``postgres://`` and ``postgresql://`` and use psycopg 3 for them."""
        url = url.strip()
        for prefix in ("postgres://", "postgresql://"):
            if url.startswith(prefix):
                return "postgresql+psycopg://" + url[len(prefix):]
        return url

    @model_validator(mode="after")
    def _no_contradiction(self) -> Settings:
        """Refuse settings that contradict each other, in one line that names both of each pair."""
        problems = []
        if self.heartbeat_s >= self.lease_s:
            problems.append(f"POLSEARCH_HEARTBEAT_S ({self.heartbeat_s:g} s) must be less than POLSEARCH_LEASE_S "
                            f"({self.lease_s:g} s): every lease would lapse between two heartbeats")
        if self.min_evaluations_before_failing > self.max_evaluations:
            problems.append(f"POLSEARCH_MIN_EVALUATIONS_BEFORE_FAILING ({self.min_evaluations_before_failing}) must "
                            f"be at most POLSEARCH_MAX_EVALUATIONS ({self.max_evaluations}): no job would ever be "
                            "failed for its failed evaluations")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @property
    def is_sqlite(self) -> bool:
        """True for the embedded SQLite database."""
        return self.database_url.startswith("sqlite")

    @property
    def migrate_at_start(self) -> bool:
        """Whether the service upgrades the schema itself (default: SQLite only)."""
        return self.is_sqlite if self.auto_migrate is None else self.auto_migrate

    def failure_error(self, failed: int, total: int, last_error: str | None, what: str = "evaluations") -> str | None:
        """The error that fails a job once more than ``max_failed_fraction`` of its ``total`` ``what`` failed.

        None (the job goes on) before ``min_evaluations_before_failing`` or within the allowed share.
        """
        if total < self.min_evaluations_before_failing:
            return None
        share = failed / total
        if share <= self.max_failed_fraction:
            return None
        return (f"{failed} of {total} {what} failed ({share:.0%}, more than the allowed "
                f"{self.max_failed_fraction:.0%}, POLSEARCH_MAX_FAILED_FRACTION); last error: "
                f"{last_error or 'see the evaluations'}")

    def plugin_entries(self) -> dict[str, str]:
        """``POLSEARCH_PLUGINS`` as ``{name: "module:factory"}``; ``ValueError`` on a malformed entry."""
        entries: dict[str, str] = {}
        for item in filter(None, (part.strip() for part in self.plugins.split(","))):
            name, sep, target = item.partition("=")
            if not sep or ":" not in target or not name.strip():
                raise ValueError(f"POLSEARCH_PLUGINS entry {item!r} must look like 'name=module:factory'")
            entries[name.strip()] = target.strip()
        return entries


@functools.lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The settings of this process (read from the environment on first use)."""
    return Settings()


def sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///`` URL (None for in-memory or other databases)."""
    if not url.startswith("sqlite"):
        return None
    path = url.split(":///", 1)[-1].split("?", 1)[0]
    return None if path in ("", ":memory:") else Path(os.path.expanduser(path))
