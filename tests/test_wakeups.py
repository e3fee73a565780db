"""An idle runner claims a queued job at once, not at its next poll: in its own process, and over PostgreSQL's NOTIFY.

Each runner here polls every 60 s, so a claim within seconds can only come
from a wake-up. On PostgreSQL the job is queued with the NOTIFY alone (no
wake-up of this process), as another machine's API would queue it.
"""

from __future__ import annotations

import threading
import time

import pytest

from polsearch.service.config import Settings
from polsearch.service.engine.runner import JobRunner
from polsearch.service.launch import registry_for
from polsearch.service.pools import SerialPool
from polsearch.service.storage import store, wakeups
from polsearch.service.storage.db import prepare, session_factory
from tests.conftest import DATABASES, TEST_PLUGINS, make_database

POLL_S = 60.0
SPEC = {"name": "woken", "algorithm": {"name": "cmaes", "params": {"popsize": 4}},
        "objective": {"name": "sphere", "params": {"dimension": 2}}, "budget": {"max_iterations": 2}, "seed": 1}


def _queue_as_another_process_would(session) -> int:
    """Insert a queued job and commit with the NOTIFY, but without waking this process's runners."""
    job = store.new_job(name="woken", spec=SPEC)
    session.add(job)
    wakeups.notify(session)
    session.commit()
    return job.id


@pytest.mark.parametrize("kind", DATABASES)
def test_an_idle_runner_claims_a_new_job_at_once(kind, tmp_path):
    with make_database(kind, tmp_path) as url:
        settings = Settings(database_url=url, auto_migrate=True, plugins=TEST_PLUGINS, poll_s=POLL_S)
        engine = prepare(settings)
        runner = JobRunner(settings=settings, engine=engine, pool=SerialPool(), registry=registry_for(settings))
        thread = threading.Thread(target=runner.run_forever, daemon=True)
        thread.start()
        sessions = session_factory(engine)
        try:
            time.sleep(2.0)  # the runner's first look at the (empty) queue is over: it waits for its poll
            with sessions() as session:
                if kind == "postgresql":
                    job_id = _queue_as_another_process_would(session)
                else:
                    job_id = store.create_job(session, name="woken", spec=SPEC).id
            queued_at = time.monotonic()
            while True:
                with sessions() as session:
                    job = store.get_job(session, job_id=job_id)
                    if job.state != "queued":
                        break
                assert time.monotonic() - queued_at < 20, "the runner waited for its poll"
                time.sleep(0.05)
            claimed_after = time.monotonic() - queued_at
            print(f"{kind}: claimed {claimed_after:.2f} s after it was queued (poll {POLL_S:g} s)")
            assert claimed_after < 20
        finally:
            runner.stop.set()
            thread.join(30)
            engine.dispose()
        assert not thread.is_alive()

