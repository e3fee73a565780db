"""Runners wake when a job becomes claimable, instead of waiting out their poll.

The transaction that queues a job (a submission, a study, a job given back)
calls :func:`notify` before its commit and :func:`wake_here` after it. That
wakes every runner of this process at once, and on PostgreSQL every runner
elsewhere too: ``NOTIFY`` on :data:`CHANNEL`, which the database delivers at
commit to the runners' :class:`QueueListener`. A runner's ``poll_s`` stays
the safety net: a lease that runs out, several processes on one SQLite file
(SQLite has no notifications), a listener that reconnects.
"""

from __future__ import annotations

import logging
import threading
from contextlib import contextmanager
from typing import Iterator

from sqlalchemy import text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

log = logging.getLogger("polsearch.runner")

CHANNEL = "polsearch_jobs_queued"
# How often a listener looks up from its wait to see whether it must stop.
_LISTEN_TIMEOUT_S = 1.0

_here: set[threading.Event] = set()
_here_lock = threading.Lock()


def notify(session: Session) -> None:
    """In the transaction that queues a job: tell the runners of other processes at its commit (PostgreSQL)."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_notify(:channel, '')"), {"channel": CHANNEL})


def wake_here() -> None:
    """After that commit: wake the runners of this process."""
    with _here_lock:
        events = list(_here)
    for event in events:
        event.set()


@contextmanager
def woken_by_queued_jobs(event: threading.Event) -> Iterator[None]:
    """While inside, :func:`wake_here` sets ``event``."""
    with _here_lock:
        _here.add(event)
    try:
        yield
    finally:
        with _here_lock:
            _here.discard(event)


class QueueListener(threading.Thread):
    """``LISTEN`` on :data:`CHANNEL` of a PostgreSQL database; sets ``event`` at every notification.

    A lost connection is retried every ``retry_s`` (the database restarts);
    meanwhile the runner polls as before. :meth:`close` ends it within about a second.
    """

    def __init__(self, engine: Engine, event: threading.Event, retry_s: float) -> None:
        super().__init__(daemon=True, name="queue-listener")
        self.engine, self.event, self.retry_s = engine, event, retry_s
        self.halt = threading.Event()

    def run(self) -> None:
        failed = False
        while not self.halt.is_set():
            try:
                connection = self.engine.raw_connection()
                driver = connection.driver_connection
                connection.detach()  # ours until closed: never back in the pool with LISTEN on it
                try:
                    driver.autocommit = True
                    driver.execute(f"LISTEN {CHANNEL}")
                    if failed:
                        log.info("listening for queued jobs again")
                        failed = False
                    self.event.set()  # a job queued while not listening is claimed now
                    while not self.halt.is_set():
                        for _ in driver.notifies(timeout=_LISTEN_TIMEOUT_S):
                            self.event.set()
                finally:
                    connection.close()
            except Exception as exc:  # the database is away: poll meanwhile, listen again later
                if not failed:
                    log.warning("not listening for queued jobs (runners poll meanwhile): %s",
                                " ".join(str(exc).split()))
                    failed = True
                self.halt.wait(self.retry_s)

    def close(self) -> None:
        """Stop listening (the thread ends at its next look-up)."""
        self.halt.set()


def listen_for_queued_jobs(engine: Engine, event: threading.Event, retry_s: float) -> QueueListener | None:
    """A started :class:`QueueListener` on a PostgreSQL ``engine``; None on other databases."""
    if engine.dialect.name != "postgresql":
        return None
    listener = QueueListener(engine, event, retry_s)
    listener.start()
    return listener
