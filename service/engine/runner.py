"""The job runner: claims jobs, drives their iterations through a strategy, persists each in one transaction.

One iteration of any job::

    verdict (cancel, failures, budget) -> strategy: ask, evaluate on the
    pool, tell -> JobProgress.record: iteration row, job counters, best ->
    ONE transaction (store.record_iteration): iteration row, evaluation rows,
    checkpoint, job counters, lease

The strategy is the episodic one (:mod:`service.engine.episodic`) or the
trajectory one (:mod:`service.engine.trajectory`); jobs of the external
objective are driven by ask/tell requests instead (:mod:`service.engine.asktell`),
which count, write and stop through the same :class:`JobProgress` and store.

Crash safety: everything the next iteration depends on (optimizer state,
objective state, counters) is written in that one transaction, and the
scenario seeds are a function of the job seed and the iteration index, so a
runner that resumes from the last checkpoint computes exactly what the dead
one would have. The unique keys on iteration and evaluation rows make a
duplicate write impossible.

A job is held under a lease that a heartbeat thread renews; another runner
takes over a running job when its lease expired, or at once when the
holder was a process on this machine that no longer exists.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable

from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

import optimizers
from service.config import Settings
from service.engine.episodic import EpisodicIteration
from service.engine.job import RunningJob
from service.engine.metrics import ITERATION_SECONDS, MeteredPool
from service.engine.progress import IterationOutcome, JobEnd, JobProgress
from service.engine.seeds import Scenarios
from service.engine.trajectory import TrajectoryIteration
from service.spec import JobSpec, SpecError, build_objective, build_optimizer
from service.spec.registry import ObjectiveRegistry
from service.storage import store
from service.storage.db import session_factory

log = logging.getLogger("polsearch.runner")
# How long, beyond one heartbeat interval, a stopping runner waits for its last heartbeat to end.
_SIGN_OFF_WAIT_S = 5.0


def _context(job_id: int | None, runner_id: str) -> dict[str, Any]:
    """The structured fields of a runner's log record (``job_id``, ``runner_id``; see ``launch.configure_logging``)."""
    return {"job_id": job_id, "runner_id": runner_id}


def new_runner_id() -> str:
    """``host:pid:token``: unique, and tells whether the holder is a process on this host."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (killed, not yet reaped) is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return True


def dead_local_runners(runner_ids: list[str]) -> list[str]:
    """The runner ids of processes on this host that no longer exist."""
    host = socket.gethostname()
    dead = []
    for rid in runner_ids:
        parts = rid.rsplit(":", 2)
        if len(parts) == 3 and parts[0] == host and parts[1].isdigit() and not _process_alive(int(parts[1])):
            dead.append(rid)
    return dead


class _Heartbeat(threading.Thread):
    """Renews a job's lease every ``interval`` seconds until stopped; ``lost`` if the lease was taken."""

    def __init__(self, sessions: sessionmaker[Session], job_id: int, runner_id: str, lease_s: float,
                 interval: float) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{job_id}")
        self.sessions, self.job_id, self.runner_id = sessions, job_id, runner_id
        self.lease_s, self.interval = lease_s, interval
        self.halt = threading.Event()
        self.lost = False

    def run(self) -> None:
        while not self.halt.wait(self.interval):
            try:
                with self.sessions() as session:
                    if not store.renew_lease(session, job_id=self.job_id, runner_id=self.runner_id,
                                             lease_s=self.lease_s):
                        self.lost = True
                        return
            except Exception:  # a database hiccup: try again at the next beat
                log.exception("heartbeat of job %s failed", self.job_id, extra=_context(self.job_id, self.runner_id))


class _Interrupter(threading.Thread):
    """Ends a running iteration within moments of a cancel request, of ``max_seconds``, or of the runner's stop.

    Polls every ``interval`` seconds; when one happens it records why
    (``reason``), sets ``halt`` (what the iteration strategies watch), ends
    the pool's batch and interrupts the optimizer's update. The interrupted
    iteration is not written: the job keeps its last complete one.
    """

    def __init__(self, runner: JobRunner, job_id: int, job: RunningJob, interval: float = 0.25) -> None:
        super().__init__(daemon=True, name=f"interrupter-{job_id}")
        self.runner, self.job_id, self.job, self.interval = runner, job_id, job, interval
        self.halt, self.done = threading.Event(), threading.Event()
        self.iteration_started: float | None = None
        self.reason: JobEnd | None = None

    def run(self) -> None:
        while not self.done.wait(self.interval):
            try:
                self.reason = self._reason()
            except Exception:  # a database hiccup: look again at the next poll
                log.exception("cancel check of job %s failed", self.job_id,
                              extra=_context(self.job_id, self.runner.runner_id))
                continue
            if self.reason is not None or self.runner.stop.is_set():
                self.halt.set()
                self.runner.pool.cancel_batches()
                interrupt = getattr(self.job.optimizer, "interrupt", None)
                if interrupt is not None:
                    interrupt.set()
                return

    def _reason(self) -> JobEnd | None:
        budget, started = self.job.spec.budget, self.iteration_started
        if started is not None and self.job.progress.out_of_time(budget, time.monotonic() - started):
            return JobEnd("succeeded", stop_reason={"max_seconds": budget.max_seconds})
        with self.runner.sessions() as session:
            return JobEnd("cancelled") if store.cancel_requested(session, job_id=self.job_id) else None


class _RunnerBeat(threading.Thread):
    """Calls ``beat`` every ``interval`` seconds until halted: the runner's sign of life in ``runners``."""

    def __init__(self, beat: Callable[[], None], interval: float) -> None:
        super().__init__(daemon=True, name="runner-heartbeat")
        self.beat, self.interval = beat, interval
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.wait(self.interval):
            self.beat()


class JobRunner:
    """Runs jobs from the database on a worker pool, one at a time.

    ``backend`` names the pool's kind for ``GET /v1/workers``.
    """

    def __init__(self, *, settings: Settings, engine: Engine, pool: Any, registry: ObjectiveRegistry,
                 on_iteration: Callable[[dict[str, Any]], None] | None = None, backend: str = "local") -> None:
        self.settings, self.pool, self.registry = settings, MeteredPool(pool), registry
        self.sessions = session_factory(engine)
        self.runner_id = new_runner_id()
        self.on_iteration = on_iteration
        self.backend = backend
        self.stop = threading.Event()

    # -- the outer loop ----------------------------------------------------------------
    def run_forever(self) -> None:
        """Claim and run jobs until :attr:`stop` is set, registered in ``runners`` with a heartbeat."""
        self._beat()
        beat = _RunnerBeat(self._beat, self.settings.heartbeat_s)
        beat.start()
        try:
            while not self.stop.is_set():
                try:
                    ran = self.run_next()
                except Exception:  # the database went away for a moment; never die of it
                    log.exception("runner loop error")
                    ran = False
                if not ran:
                    self.stop.wait(self.settings.poll_s)
        finally:
            beat.halt.set()
            beat.join(self.settings.heartbeat_s + _SIGN_OFF_WAIT_S)  # its last beat must not undo the sign-off
            self._sign_off()

    def _beat(self) -> None:
        """Upsert this runner's row (host, pid, backend, pool size, heartbeat); a database hiccup only logs."""
        try:
            with self.sessions() as session:
                store.beat_runner(session, runner_id=self.runner_id, host=socket.gethostname(), pid=os.getpid(),
                                  backend=self.backend, workers=self.pool.size)
        except Exception:
            log.exception("heartbeat of runner %s failed", self.runner_id, extra=_context(None, self.runner_id))

    def _sign_off(self) -> None:
        """Mark this runner stopped (a graceful exit); a database that is away only logs."""
        try:
            with self.sessions() as session:
                store.stop_runner(session, runner_id=self.runner_id)
        except Exception:
            log.exception("runner %s could not sign off", self.runner_id, extra=_context(None, self.runner_id))

    def run_next(self) -> bool:
        """Claim one job and run it to its end (or until stopped); False when none was waiting."""
        with self.sessions() as session:
            dead = dead_local_runners(store.running_runner_ids(session))
            job = store.claim_job(session, runner_id=self.runner_id, lease_s=self.settings.lease_s,
                                  dead_runners=dead)
        if job is None:
            return False
        log.info("runner %s took job %s", self.runner_id, job.id, extra=_context(job.id, self.runner_id))
        heartbeat = _Heartbeat(self.sessions, job.id, self.runner_id, self.settings.lease_s, self.settings.heartbeat_s)
        heartbeat.start()
        try:
            self._run_job(job.id, heartbeat)
        except OperationalError:  # the database is away: keep the job; its lease runs out and it resumes
            log.exception("database error while running job %s", job.id, extra=_context(job.id, self.runner_id))
            raise
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM of `polsearch worker`: the job goes back to the queue now
            with self.sessions() as session:
                store.release_job(session, job_id=job.id, runner_id=self.runner_id)
            raise
        except Exception as exc:  # a bug or a broken objective must fail the job, not the runner
            log.exception("job %s failed", job.id, extra=_context(job.id, self.runner_id))
            with self.sessions() as session:
                store.finish_job(session, job_id=job.id, runner_id=self.runner_id, state="failed",
                                 error=f"internal error: {type(exc).__name__}: {exc}")
        finally:
            heartbeat.halt.set()
        return True

    def _finish(self, job_id: int, end: JobEnd) -> None:
        with self.sessions() as session:
            store.finish_job(session, job_id=job_id, runner_id=self.runner_id, state=end.state, error=end.error,
                             stop_reason=end.stop_reason)

    # -- one job -------------------------------------------------------------------------
    def _run_job(self, job_id: int, heartbeat: _Heartbeat) -> None:
        with self.sessions() as session:
            job = store.get_job(session, job_id=job_id)
            checkpoint = store.latest_checkpoint(session, job_id=job_id)
            last_row = None if checkpoint is None else store.get_iteration(
                session, job_id=job_id, index=checkpoint.iteration)
        try:
            spec = JobSpec.model_validate(job.spec)
            objective = build_objective(spec.objective, self.registry)
            optimizer = build_optimizer(spec, objective)
        except (SpecError, ValueError) as exc:
            self._finish(job_id, JobEnd("failed", error=f"the job can no longer be built: {exc}"))
            return
        progress = JobProgress.of(job)
        if checkpoint is not None:
            optimizer.load_state_dict(checkpoint.optimizer_state)
            objective.load_state_dict(checkpoint.objective_state or {})
            progress.next_index, progress.last_incumbent = checkpoint.iteration + 1, last_row.incumbent
        running = RunningJob(spec, objective, optimizer, Scenarios(spec.seed, spec.pegasus), progress)
        interrupter = _Interrupter(self, job_id, running)
        strategy_class = (EpisodicIteration if optimizers.kind(spec.algorithm.name) == optimizers.EPISODIC
                          else TrajectoryIteration)
        iterate = strategy_class(self.pool, interrupter.halt, self.settings)
        self.pool.resume_batches()
        interrupter.start()
        try:
            self._iterate_until_the_end(job_id, heartbeat, running, iterate, interrupter)
        finally:
            interrupter.done.set()

    def _iterate_until_the_end(self, job_id: int, heartbeat: _Heartbeat, running: RunningJob, iterate: Any,
                               interrupter: _Interrupter) -> None:
        spec, optimizer, progress = running.spec, running.optimizer, running.progress
        while True:
            if self.stop.is_set() or heartbeat.lost:
                with self.sessions() as session:
                    store.release_job(session, job_id=job_id, runner_id=self.runner_id)
                return
            with self.sessions() as session:
                cancelled = store.cancel_requested(session, job_id=job_id)
            end = progress.verdict(spec.budget, optimizer, self.settings, cancelled=cancelled)
            if end is not None:
                self._finish(job_id, end)
                return
            started, index = time.monotonic(), progress.next_index
            interrupter.iteration_started = started
            outcome = iterate(index, running)
            interrupter.iteration_started = None
            if outcome is None:  # interrupted: the iteration is dropped, the job keeps its last complete one
                if interrupter.reason is not None:
                    self._finish(job_id, interrupter.reason)
                    return
                continue  # the runner stops: the loop gives the job back
            if isinstance(outcome, JobEnd):
                self._finish(job_id, outcome)
                return
            if not self._record(job_id, running, index, outcome, time.monotonic() - started):
                return

    def _record(self, job_id: int, job: RunningJob, index: int, outcome: IterationOutcome, wall_s: float) -> bool:
        """Count and write one iteration; False when the job is no longer this runner's."""
        iteration, updates = job.progress.record(index, outcome, wall_s)
        ITERATION_SECONDS.observe(wall_s)
        with self.sessions() as session:
            written = store.record_iteration(
                session, job_id=job_id, runner_id=self.runner_id, iteration=iteration, evaluations=outcome.rows,
                optimizer_state=job.optimizer.state_dict(), objective_state=job.objective.state_dict(),
                job_updates=updates, keep_checkpoints=self.settings.keep_checkpoints, lease_s=self.settings.lease_s)
        if not written:
            log.warning("runner %s lost job %s; another runner continues it", self.runner_id, job_id,
                        extra=_context(job_id, self.runner_id))
            return False
        progress = job.progress
        progress.apply(updates, outcome)
        if self.on_iteration is not None:
            self.on_iteration({"job_id": job_id, "iteration": iteration, "progress": progress.public(job.spec.budget),
                               "best": {"params": progress.best_params, "value": progress.best_value,
                                        "iteration": progress.best_iteration}})
        return True
