"""Helpers of the service tests: polling jobs, reading a database's rows directly, the CLI run in-process."""

from __future__ import annotations

import contextlib
import datetime as dt
import io
import os
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import httpx
from sqlalchemy import select

from sqlalchemy.orm import Session, sessionmaker

from polsearch.service.config import Settings
from polsearch.service.storage import keys
from polsearch.service.storage.db import make_engine, prepare, session_factory, upgrade
from polsearch.service.storage.models import Base

FINISHED = ("succeeded", "failed", "cancelled")


def wait_for(client: httpx.Client, job_id: int, *, states: tuple[str, ...] = FINISHED, timeout_s: float = 120.0,
             until=None) -> dict[str, Any]:
    """Poll the job until its state is one of ``states`` (or ``until(job)`` holds); fail on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(f"/v1/jobs/{job_id}").raise_for_status().json()
        if (until(job) if until else job["state"] in states):
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['state']} after {timeout_s} s: {job}")
        time.sleep(0.05)


def all_pages(client: httpx.Client, path: str, page: int = 1000, **params: Any) -> list[dict[str, Any]]:
    """Every item of a paged list endpoint."""
    items: list[dict[str, Any]] = []
    while True:
        body = client.get(path, params={"limit": page, "offset": len(items), **params}).raise_for_status().json()
        items.extend(body["items"])
        if len(items) >= body["total"] or not body["items"]:
            return items


@contextmanager
def migrated_sessions(url: str) -> Iterator[sessionmaker[Session]]:
    """Sessions on the database at ``url``, migrated to head first; the engine is disposed on the way out."""
    upgrade(url)
    engine = make_engine(url)
    try:
        yield session_factory(engine)
    finally:
        engine.dispose()


def dump_database(url: str) -> dict[str, list[tuple]]:
    """Every row of every polsearch table but ``runners`` (whose heartbeats change by the second), in key order."""
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return {name: [tuple(r) for r in conn.execute(select(table).order_by(*table.primary_key.columns))]
                    for name, table in Base.metadata.tables.items() if name != "runners"}
    finally:
        engine.dispose()


def curve_without_timing(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Learning-curve rows without their wall times (the only part allowed to differ between runs)."""
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


@contextmanager
def environment(env: Mapping[str, str]) -> Iterator[None]:
    """``os.environ`` is exactly ``env`` inside the block, and what it was afterwards."""
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def run_cli(argv: Sequence[str], *, env: Mapping[str, str] | None = None,
            cwd: str | Path | None = None) -> subprocess.CompletedProcess:
    """``polsearch ARGV`` in this process through ``main(argv)``: its exit code, stdout and stderr.

    What a subprocess of the console script would give, without starting an
    interpreter: ``env`` replaces the environment (the settings cache is
    cleared before and after), ``cwd`` the working directory, and argparse's
    usage errors (``SystemExit``) become their exit code.
    """
    from polsearch.service.cli.main import main
    from polsearch.service.config import get_settings

    out, err = io.StringIO(), io.StringIO()
    with contextlib.ExitStack() as stack:
        if env is not None:
            stack.enter_context(environment(env))
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        get_settings.cache_clear()
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            get_settings.cache_clear()
    return subprocess.CompletedProcess(["polsearch", *argv], code, out.getvalue(), err.getvalue())


def make_key(database_url: str, name: str, role: str, expires_at: dt.datetime | None = None) -> tuple[int, str]:
    """A key made straight in the database (as ``polsearch keys create`` does): its id and the key."""
    engine = prepare(Settings(database_url=database_url, auto_migrate=True))
    try:
        with session_factory(engine)() as session:
            row, key = keys.create_key(session, name=name, role=role, expires_at=expires_at, created_by="test")
            return row.id, key
    finally:
        engine.dispose()
