"""``polsearch serve``: the API, a job runner and its worker pool in one process."""

from __future__ import annotations

import logging
import threading

import uvicorn

from service.app import create_app
from service.config import Settings, get_settings
from service.db import prepare
from service.pools import service_pool
from service.runner import JobRunner, configure_logging, registry_for
from service.security import exposure_warning

log = logging.getLogger("polsearch.server")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
# How long shutdown waits for the runner to reach the end of an iteration.
_RUNNER_STOP_WAIT_S = 5.0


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
    warning = exposure_warning(host, settings)
    if warning:
        log.warning(warning)
    engine = prepare(settings)
    registry = registry_for(settings)
    runner = pool = thread = None
    if run_jobs:
        pool = service_pool(settings, backend, workers, ray_address=ray_address)
        runner = JobRunner(settings=settings, engine=engine, pool=pool, registry=registry, backend=backend)
        thread = threading.Thread(target=runner.run_forever, name="job-runner", daemon=True)
    # POST /v1/evaluate runs in a pool of its own: an objective that crashes or hangs
    # must not take the API down, and it need not wait for the runner's batch.
    evaluate_pool = service_pool(settings, backend, 1, ray_address=ray_address)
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
