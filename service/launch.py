"""The composition roots: ``serve`` (API + runner + pool), ``worker`` (runner + pool), ``run`` (one job inline).

The only modules that wire the layers together: settings, database, objective
registry, worker pool, job runner and, for ``serve``, the API app."""

from __future__ import annotations

import faulthandler
import logging
import signal
import sys
import tempfile
import threading
from typing import Any, Callable

import uvicorn

from polsearch.service.api.app import create_app
from polsearch.service.api.schemas import job_public
from polsearch.service.api.security import exposure_warning
from polsearch.service.auth import credentials
from polsearch.service.config import Settings, get_settings
from polsearch.service.engine.runner import JobRunner
from polsearch.service.pools import service_pool
from polsearch.service.spec import JobSpec, SpecError, build
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.storage import keys, store
from polsearch.service.storage.db import prepare, session_factory, upgrade

log = logging.getLogger("polsearch.server")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
# How long shutdown waits for the runner to reach the end of an iteration.
_RUNNER_STOP_WAIT_S = 5.0
# The GIL's switch interval in processes that run jobs (Python's default: 5 ms). The pool's dispatcher
# thread wakes for every answer of a worker and must get the GIL from the jobs' step threads (tell, the
# database write) at once to hand that worker its next task: with 5 ms it waits up to 5 ms per answer,
# a quarter of a 20 ms evaluation (bench/cluster.py: utilization 0.66-0.73 at 5 ms, 0.75 at 0.5 ms).
_GIL_SWITCH_INTERVAL_S = 0.0005


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, workers: int | None = None, backend: str = "local",
          *, settings: Settings | None = None, run_jobs: bool = True, ray_address: str | None = None) -> None:
    """Serve the API on ``host:port`` and run jobs on a pool of ``workers`` processes; blocking.

    On shutdown (Ctrl-C, SIGTERM) the runner stops after its current
    iteration, or gives the job back to the queue; it resumes from its
    checkpoint at the next start. ``run_jobs=False`` serves the API only
    (the jobs are run by ``polsearch worker`` processes on the same database).
    ``ray_address``: the Ray cluster of the ``ray`` backend (None: ``$RAY_ADDRESS`` or a local Ray).
    """
    configure_logging()
    settings = settings or get_settings()
    engine = prepare(settings)
    with session_factory(engine)() as session:
        warning = exposure_warning(host, settings, keys_exist=keys.any_key(session))
    if warning:
        log.warning(warning)
    registry = registry_for(settings)
    runner = pool = thread = None
    if run_jobs:
        sys.setswitchinterval(_GIL_SWITCH_INTERVAL_S)
        pool = service_pool(settings, backend, workers, ray_address=ray_address)
        runner = JobRunner(settings=settings, engine=engine, pool=pool, registry=registry, backend=backend)
        thread = threading.Thread(target=runner.run_forever, name="job-runner", daemon=True)
    # POST /v1/evaluate and replays run in a pool of their own: an objective that crashes or hangs
    # must not take the API down, and they need not wait for the runner's batch. It is one local
    # process whatever the backend: a Ray actor of its own would compete with the runner's for the
    # CPUs of a one-machine Ray, and never be placed (the API builds every objective here anyway).
    evaluate_pool = service_pool(settings, "local", 1)
    if thread is not None:
        thread.start()
    try:
        app = create_app(settings=settings, engine=engine, registry=registry, evaluate_pool=evaluate_pool)
        uvicorn.run(app, host=host, port=port, log_level="info", access_log=settings.access_log)
    finally:
        if thread is not None:
            runner.stop.set()
            thread.join(_RUNNER_STOP_WAIT_S)
            pool.close()  # a batch still running fails; the runner then gives its job back
            thread.join(_RUNNER_STOP_WAIT_S)
        evaluate_pool.close()
        engine.dispose()


class _ContextFields(logging.Filter):
    """Appends a record's ``job_id`` and ``runner_id`` (when the engine gave them) as ``key=value`` fields."""

    def filter(self, record: logging.LogRecord) -> bool:
        fields = [f"{key}={getattr(record, key)}" for key in ("job_id", "runner_id")
                  if getattr(record, key, None) is not None]
        record.context = (" " + " ".join(fields)) if fields else ""
        return True


class _RedactKeys(logging.Filter):
    """Hides the secret of any API key in a log line (a client that put one in a URL, say); never drops a line."""

    def filter(self, record: logging.LogRecord) -> bool:
        if credentials.KEY_PREFIX not in record.getMessage():
            return True
        # the arguments one by one first: a formatter may read them (uvicorn's access log does)
        if isinstance(record.msg, str):
            record.msg = credentials.redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(credentials.redact(a) if isinstance(a, str) else a for a in record.args)
        message = record.getMessage()
        if credentials.redact(message) != message:  # a key inside an argument that is no string
            record.msg, record.args = credentials.redact(message), None
        return True


# Loggers that write to handlers of their own, which the root handlers' filters do not see.
_OWN_HANDLER_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access")


def configure_logging() -> None:
    """INFO-level log lines with time, source and the job and runner they concern, on stderr (the entry points).

    No line shows an API key's secret (:func:`~polsearch.service.auth.credentials.redact`). Also ``kill -USR1 <pid>`` prints every thread's stack on stderr (a runner
    that seems stuck shows where), in the main thread of a process started here.
    """
    if threading.current_thread() is threading.main_thread():
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (ValueError, OSError):  # stderr is no file (captured in process): no dumps then
            pass
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s%(context)s %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, _ContextFields) for f in handler.filters):
            handler.addFilter(_ContextFields())
        if not any(isinstance(f, _RedactKeys) for f in handler.filters):
            handler.addFilter(_RedactKeys())
    for name in _OWN_HANDLER_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _RedactKeys) for f in logger.filters):
            logger.addFilter(_RedactKeys())


def registry_for(settings: Settings) -> ObjectiveRegistry:
    """The objective registry of a service with these settings; plugins that cannot load are logged."""
    registry = ObjectiveRegistry(settings.plugin_entries())
    for name, error in registry.load_errors().items():
        log.error("objective plugin %r cannot be loaded and stays unavailable: %s", name, error)
    return registry


def _interrupt(signum: int, _frame: Any) -> None:
    """A signal handler that stops the main thread as Ctrl-C does."""
    raise KeyboardInterrupt(f"signal {signum}")


def work(workers: int | None, backend: str = "local", *, settings: Settings | None = None,
         ray_address: str | None = None) -> None:
    """Run a job runner with its own pool until interrupted (``polsearch worker``); blocking.

    ``ray_address``: the Ray cluster of the ``ray`` backend (None: ``$RAY_ADDRESS`` or a local Ray).
    """
    configure_logging()
    settings = settings or get_settings()
    engine = prepare(settings)
    registry = registry_for(settings)
    sys.setswitchinterval(_GIL_SWITCH_INTERVAL_S)
    pool = service_pool(settings, backend, workers, ray_address=ray_address)
    runner = JobRunner(settings=settings, engine=engine, pool=pool, registry=registry, backend=backend)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)  # `kill`, systemd, docker stop: shut down as Ctrl-C does
        # Ctrl-C and `kill -INT` too, also where the shell started us with SIGINT ignored (`polsearch worker &`
        # in a script), which Python would otherwise keep
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        runner.run_forever()
    except KeyboardInterrupt:
        pass
    finally:
        pool.close()
        engine.dispose()


def run_inline(spec: dict[str, Any], *, workers: int | None = None,
               on_iteration: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run one job in this process on a temporary SQLite database (``polsearch run``).

    ``on_iteration`` gets ``{"job_id", "iteration": row, "progress": {...}, "best": {...}}``
    after every iteration. Returns the final job as ``GET /v1/jobs/{id}`` shows it.
    A bad spec raises :class:`~service.spec.SpecError` (a ``ValueError``).
    """
    base = get_settings()
    with tempfile.TemporaryDirectory(prefix="polsearch-run-") as tmp:
        settings = base.model_copy(update={"database_url": f"sqlite:///{tmp}/run.db", "auto_migrate": True})
        upgrade(settings.database_url)
        engine = prepare(settings)
        registry = registry_for(settings)
        parsed = JobSpec.model_validate(spec)
        build(parsed, registry, settings)
        if parsed.objective.name == store.EXTERNAL_OBJECTIVE:
            raise SpecError(("objective", "name"), "the external objective is evaluated by a client over ask/tell: "
                                                   "submit the job to a server (polsearch serve) instead")
        sessions = session_factory(engine)
        with sessions() as session:
            job = store.create_job(session, name=parsed.display_name, spec=parsed.model_dump())
        pool = service_pool(settings, "local", workers)
        try:
            runner = JobRunner(settings=settings, engine=engine, pool=pool, registry=registry,
                               on_iteration=on_iteration)
            runner.run_next()
        finally:
            pool.close()
        with sessions() as session:
            result = job_public(store.get_job(session, job_id=job.id)).model_dump(mode="json")
        engine.dispose()
        return result
