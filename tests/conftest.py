"""Shared fixtures: databases (SQLite and PostgreSQL) and a live polsearch server on a free port.

``live_server`` (module scope, parametrized ``sqlite`` / ``postgresql``) is
``polsearch serve`` as a real subprocess: uvicorn on 127.0.0.1, a runner and
a 2-process pool, its own database, the test objectives of
``tests/service_objectives.py`` registered through ``POLSEARCH_PLUGINS``.
It has ``.url``, ``.database_url``, ``.kill()`` (SIGKILL to the whole
process group), ``.stop()`` and ``.log()``. It is for the modules whose
subject is what the database does (claims, leases, locks); the modules that
only submit jobs and read what the API answers share ``shared_server``
(session scope: one SQLite server for the whole run, or per xdist worker),
and leave no job running on it. ``start_server(database_url,
tmp_dir, **env)`` starts more of them, ``start_worker(...)`` a
``polsearch.service.engine.runner.work`` process (runner and pool without the API).

PostgreSQL: database ``test`` at 127.0.0.1:5432 as user postgres or root
(``POLSEARCH_TEST_POSTGRES_URL`` overrides); each database fixture gets a
fresh schema that is dropped afterwards.
Without a server the PostgreSQL cases are skipped with the reason, except
when ``CI`` is set: there a missing PostgreSQL fails.

Parallel runs (``scripts/test.sh`` runs pytest-xdist workers): the tests of a
module that share a module- or session-scoped fixture (a server, a pool) stay
on one worker (an ``xdist_group`` per module, ``--dist loadgroup``) so that it
starts once, and the rest spread over the workers; the Ray tests share the group
``ray`` (one Ray at a time). Every PostgreSQL schema is held under a shared
file lock and the test that restarts the server takes it exclusively
(``postgres_to_myself``), so no other worker's database goes away under it.
"""

from __future__ import annotations

import fcntl
import functools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
# The test server trusts local connections as postgres or as root, whichever role exists.
POSTGRES_URLS = ([os.environ["POLSEARCH_TEST_POSTGRES_URL"]] if os.environ.get("POLSEARCH_TEST_POSTGRES_URL") else
                 [f"postgresql+psycopg://{user}@127.0.0.1:5432/test" for user in ("postgres", "root")])
TEST_PLUGINS = ",".join(f"{name}=tests.service_objectives:{factory}" for name, factory in (
    ("slow-sphere", "SlowSphere"), ("flaky", "Flaky")))
DATABASES = ["sqlite", "postgresql"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _psycopg_dsn(url: str) -> str:
    return url.replace("postgresql+psycopg://", "postgresql://", 1)


@functools.lru_cache(maxsize=1)
def postgres_url() -> tuple[str | None, str | None]:
    """``(url, None)`` of the first PostgreSQL URL that answers, else ``(None, why not)``."""
    try:
        import psycopg
    except ImportError:
        return None, "psycopg is not installed"
    reason = None
    for url in POSTGRES_URLS:
        try:
            with psycopg.connect(_psycopg_dsn(url), connect_timeout=3):
                return url, None
        except Exception as exc:
            reason = f"no PostgreSQL at {url}: {type(exc).__name__}: {exc}".splitlines()[0]
    return None, reason


# A readers-writer lock over the PostgreSQL server, across processes (xdist workers, other pytest runs):
# a schema in use holds it shared; a test that restarts the server holds it exclusively. The writer first
# takes the turnstile, which readers pass through before they take their share, so that it is not starved.
_PG_LOCK = Path(tempfile.gettempdir()) / f"polsearch-tests-postgresql-{os.getuid()}.lock"
_PG_TURNSTILE = _PG_LOCK.with_suffix(".turnstile")
_pg_holds = {"shared": 0, "exclusive": False}
_pg_guard = threading.Lock()
_pg_file = None


@contextmanager
def _postgres_in_use() -> Iterator[None]:
    """Hold the PostgreSQL server shared (re-entrant in a process; nothing if this process holds it exclusively)."""
    global _pg_file
    with _pg_guard:
        if _pg_holds["exclusive"] or _pg_holds["shared"]:
            _pg_holds["shared"] += 1
            first = False
        else:
            first = True
    if first:
        with open(_PG_TURNSTILE, "a") as turnstile:  # waits while a restart waits or runs
            fcntl.flock(turnstile, fcntl.LOCK_EX)
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        handle = open(_PG_LOCK, "a")
        fcntl.flock(handle, fcntl.LOCK_SH)
        with _pg_guard:
            _pg_file = handle
            _pg_holds["shared"] += 1
    try:
        yield
    finally:
        with _pg_guard:
            _pg_holds["shared"] -= 1
            if not _pg_holds["shared"] and _pg_file is not None:
                fcntl.flock(_pg_file, fcntl.LOCK_UN)
                _pg_file.close()
                _pg_file = None


@pytest.fixture
def postgres_to_myself() -> Iterator[None]:
    """The PostgreSQL server for this test alone: no other test (worker, pytest run) holds a schema meanwhile."""
    with _pg_guard:
        assert not _pg_holds["shared"], "this process still holds a PostgreSQL schema"
    with open(_PG_TURNSTILE, "a") as turnstile, open(_PG_LOCK, "a") as lock:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        fcntl.flock(lock, fcntl.LOCK_EX)
        _pg_holds["exclusive"] = True
        try:
            yield
        finally:
            _pg_holds["exclusive"] = False


@contextmanager
def postgres_schema() -> Iterator[str]:
    """A fresh PostgreSQL schema; yields a URL whose connections use it, drops it afterwards."""
    import psycopg

    with _postgres_in_use():
        url, reason = postgres_url()
        if url is None:
            if os.environ.get("CI"):
                pytest.fail(f"CI is set and PostgreSQL is required: {reason}")
            pytest.skip(reason)
        schema = f"polsearch_test_{uuid.uuid4().hex[:10]}"
        with psycopg.connect(_psycopg_dsn(url), autocommit=True) as conn:
            conn.execute(f'CREATE SCHEMA "{schema}"')
        sep = "&" if "?" in url else "?"
        try:
            yield f"{url}{sep}options=-csearch_path%3D{schema}"
        finally:
            with psycopg.connect(_psycopg_dsn(url), autocommit=True) as conn:
                conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


@contextmanager
def make_database(kind: str, tmp: Path) -> Iterator[str]:
    """An empty database of ``kind`` (``sqlite`` or ``postgresql``); yields its URL."""
    if kind == "sqlite":
        yield f"sqlite:///{tmp / f'polsearch-{uuid.uuid4().hex[:6]}.db'}"
    else:
        with postgres_schema() as url:
            yield url


def service_env(database_url: str, **extra: str) -> dict[str, str]:
    """A service subprocess's environment: no inherited POLSEARCH_* settings, test plugins, 1 s heartbeat and poll."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLSEARCH_")}
    env.update(POLSEARCH_DATABASE_URL=database_url, POLSEARCH_AUTO_MIGRATE="true", POLSEARCH_PLUGINS=TEST_PLUGINS,
               POLSEARCH_HEARTBEAT_S="1", POLSEARCH_POLL_S="1", PYTHONPATH=str(ROOT))
    env.update(extra)
    return env


class ServiceProcess:
    """A service subprocess in its own process group (so that a kill takes its pool workers too)."""

    def __init__(self, code: str, database_url: str, log_path: Path, env: dict[str, str]) -> None:
        self.database_url = database_url
        self.log_path = log_path
        with open(log_path, "wb") as log:
            self.process = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT,
                                            env=service_env(database_url, **env), stdout=log,
                                            stderr=subprocess.STDOUT, start_new_session=True)

    def log(self) -> str:
        """What the process printed so far."""
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL the process and its worker processes at once (a crash), and reap it."""
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait(timeout=30)

    def stop(self) -> None:
        """Shut down as Ctrl-C would; kill what is left if it does not exit in time (its stacks go to the log first)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.send_signal(signal.SIGUSR1)  # every thread's stack into the log: where it hangs
                time.sleep(1)
        self.kill()


class LiveServer(ServiceProcess):
    """``serve()`` (API, runner, 2-process pool) on a free port of 127.0.0.1; ready when /healthz answers."""

    def __init__(self, database_url: str, tmp: Path, env: dict[str, str]) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        super().__init__(f"from polsearch.service.launch import serve; serve('127.0.0.1', {self.port}, 2)", database_url,
                         tmp / f"serve-{self.port}.log", env)
        self._wait_ready()

    def _wait_ready(self, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.kill()
        raise RuntimeError(f"server did not answer within {timeout_s} s:\n{self.log()}")


def start_worker(database_url: str, tmp: Path, **env: str) -> ServiceProcess:
    """``polsearch.service.engine.runner.work(2)`` (runner and pool, no API) on ``database_url``."""
    return ServiceProcess("from polsearch.service.launch import work; work(2)", database_url,
                          tmp / f"worker-{uuid.uuid4().hex[:6]}.log", env)


def start_server(database_url: str, tmp: Path, **env: str) -> LiveServer:
    """Start a live server on ``database_url`` with extra ``POLSEARCH_*`` settings in ``env``."""
    return LiveServer(database_url, tmp, env)


@contextmanager
def sqlite_server(tmp: Path, **env: str) -> Iterator[LiveServer]:
    """A live server on a fresh SQLite file under ``tmp`` (extra settings in ``env``), stopped afterwards."""
    with make_database("sqlite", tmp) as url:
        server = start_server(url, tmp, **env)
        try:
            yield server
        finally:
            server.stop()


@pytest.fixture(scope="module", params=DATABASES)
def database_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """An empty database per module: SQLite file, or a fresh PostgreSQL schema."""
    with make_database(request.param, tmp_path_factory.mktemp(request.param)) as url:
        yield url


@pytest.fixture(scope="module")
def live_server(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A running polsearch server on ``database_url`` (shared by the tests of a module)."""
    server = start_server(database_url, tmp_path_factory.mktemp("server"))
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="session")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One live server on SQLite, default settings, for the modules that only submit jobs and read answers.

    The database does not matter to them, and a server start is several
    interpreters; a module using it must leave no job running or queued on it
    (other modules may count on the runner's two slots being free).
    """
    with sqlite_server(tmp_path_factory.mktemp("shared")) as server:
        yield server


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "xdist_group(name): run on the same pytest-xdist worker as the group's other "
                                       "tests (--dist loadgroup); every other test is grouped by its module")


def _shares_a_fixture_of_ours(item: pytest.Item) -> bool:
    """Whether the test uses one of this suite's fixtures of module or wider scope (a server, a pool)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return True
    return any(defs and defs[-1].scope != "function" and defs[-1].func.__module__.startswith("tests")
               for defs in info.name2fixturedefs.values())


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist loadgroup`` (scripts/test.sh) the tests of a module that use a module- or
    session-scoped fixture of this suite go to one worker together, so that it starts once; the others
    (each starts what it needs) go wherever a worker is free. Explicit ``xdist_group`` marks (``ray``) stand."""
    rank = {}
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            rank[item.nodeid] = 0
        elif _shares_a_fixture_of_ours(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
            rank[item.nodeid] = 1
        else:
            rank[item.nodeid] = 2
    # Longest first: the explicit groups (Ray: several minutes on one worker), then the modules kept
    # together, then the single tests that fill the gaps at the end (the order within each stays).
    items.sort(key=lambda item: rank[item.nodeid])
