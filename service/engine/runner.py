"""The job runner: claims jobs and drives several at once over one pool, persisting each iteration in one transaction.

One iteration of any job::

    verdict (cancel, failures, budget) -> strategy: ask, evaluate on the
    pool, tell -> JobProgress.record: iteration row, job counters, best ->
    ONE transaction (store.record_iteration): iteration row, evaluation rows,
    checkpoint, job counters, lease

A runner holds up to ``max_running_jobs`` jobs (default: the pool's size).
Each job's iterations are a generator (:meth:`JobRunner._job_steps` over the
strategy's ``yield Tasks(...)``): it runs until it needs a batch evaluated,
the batch goes to the shared pool tagged with the job, and when the batch
completes the job's next step runs on a small, fixed set of step threads
(``_STEP_THREADS``, whatever the number of jobs). The pool shares its workers
fairly between the jobs' batches, so while one job computes its update or
waits for its slowest evaluation, the others' tasks keep the workers busy.
One watcher thread per runner renews the leases of all its jobs in one
statement, reads their cancel requests in one query, and ends an iteration
in progress within moments of a cancel, of ``max_seconds`` or of the
runner's stop. Each iteration's write also reads the job's cancel request,
so a job whose iterations are shorter than the watcher's poll still ends
after the iteration in flight when it was cancelled.

The strategy is the episodic one (:mod:`polsearch.service.engine.episodic`) or the
trajectory one (:mod:`polsearch.service.engine.trajectory`); jobs of the external
objective are driven by ask/tell requests instead (:mod:`polsearch.service.engine.asktell`),
which count, write and stop through the same :class:`JobProgress` and store.

Results do not depend on the company a job keeps: a job's steps see only
its own optimizer, objective and the outcomes of its own batches, in the
order of its tasks. Crash safety: everything the next iteration depends on
(optimizer state, objective state, counters) is written in that one
transaction, and the scenario seeds are a function of the job seed and the
iteration index, so a runner that resumes from the last checkpoint computes
exactly what the dead one would have. The unique keys on iteration and
evaluation rows make a duplicate write impossible.

Another runner takes over a running job when its lease expired, or at once
when the holder was a process on this machine that no longer exists. An idle
runner claims a job at once when this process's API queued it or, on
PostgreSQL, when any process did (:mod:`polsearch.service.storage.wakeups`);
otherwise (SQLite shared by processes, an expired lease) within ``poll_s``.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Generator

import psutil
from sqlalchemy import Engine
from sqlalchemy.exc import IntegrityError, OperationalError

from polsearch import optimizers
from polsearch.service.config import Settings
from polsearch.service.engine.episodic import EpisodicIteration
from polsearch.service.engine.job import RunningJob, Tasks
from polsearch.service.engine.metrics import ITERATION_SECONDS, MeteredPool
from polsearch.service.engine.progress import IterationOutcome, JobEnd, JobProgress
from polsearch.service.engine.seeds import Scenarios
from polsearch.service.engine.sweep_driver import SweepDriver
from polsearch.service.engine.trajectory import TrajectoryIteration
from polsearch.service.pools.base import Batch, TaskOutcome
from polsearch.service.spec import JobSpec, SpecError, build_objective, build_optimizer
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.storage import store, wakeups
from polsearch.service.storage.db import session_factory

log = logging.getLogger("polsearch.runner")
# How long, beyond one heartbeat interval, a stopping runner waits for its last heartbeat to end.
_SIGN_OFF_WAIT_S = 5.0
# Threads that run the jobs' steps (ask, tell, the database write): a fixed number, however many jobs run.
_STEP_THREADS = 4
# How often the watcher looks for cancel requests, max_seconds and the runner's stop.
_WATCH_S = 0.25


def _context(job_id: int | None, runner_id: str) -> dict[str, Any]:
    """The structured fields of a runner's log record (``job_id``, ``runner_id``; see ``launch.configure_logging``)."""
    return {"job_id": job_id, "runner_id": runner_id}


def new_runner_id() -> str:
    """``host:pid:token``: unique, and tells whether the holder is a process on this host."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host runs; a zombie (killed, not yet reaped) is dead for our purpose."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:  # ZombieProcess is one too
        return False
    except psutil.AccessDenied:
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


class _ActiveJob:
    """A job this runner drives: its steps, the batch it has out, and why it must stop (when it must)."""

    def __init__(self, job_id: int) -> None:
        self.job_id = job_id
        self.running: RunningJob | None = None  # once built
        self.steps: Generator[Tasks, list[TaskOutcome] | None, None] | None = None
        self.batch: Batch | None = None
        self.iteration_started: float | None = None
        self.reason: JobEnd | None = None  # how the job ends, decided by the watcher
        self.lost = False  # another runner holds the job now
        self.halt = threading.Event()
        self.stepping = threading.Lock()  # one step at a time: the next waits until this one has set ``batch``


class _Watcher(threading.Thread):
    """The runner's one watch over all its jobs: leases, cancel requests, ``max_seconds`` and the runner's stop.

    Every ``_WATCH_S`` it halts the jobs that must end now (their batch is
    cut short, a TRPO update interrupted); every ``heartbeat_s`` it renews
    the leases of all of them in one statement and halts the ones another
    runner took.
    """

    def __init__(self, runner: JobRunner) -> None:
        super().__init__(daemon=True, name="job-watcher")
        self.runner = runner
        self.done = threading.Event()

    def run(self) -> None:
        runner = self.runner
        next_beat = time.monotonic() + runner.settings.heartbeat_s
        while not self.done.wait(_WATCH_S):
            jobs = runner.active_jobs()
            if runner.stop.is_set():
                for job in jobs:
                    runner.halt(job)
                runner.wake()  # the claim loop ends without waiting out its poll
                continue
            now = time.monotonic()
            for job in jobs:
                started = job.iteration_started
                if job.running is not None and started is not None and \
                        job.running.progress.out_of_time(job.running.spec.budget, now - started):
                    runner.halt(job, JobEnd("succeeded", stop_reason={"max_seconds": job.running.spec.budget.max_seconds}))
            try:
                self._read_cancels(jobs)
                if now >= next_beat:
                    next_beat = now + runner.settings.heartbeat_s
                    self._renew(jobs)
            except Exception:  # a database hiccup: look again at the next poll
                log.exception("watch of the running jobs failed", extra=_context(None, runner.runner_id))

    def _read_cancels(self, jobs: list[_ActiveJob]) -> None:
        with self.runner.sessions() as session:
            cancelled = store.cancel_requests(session, job_ids=[job.job_id for job in jobs])
        for job in jobs:
            if job.job_id in cancelled:
                self.runner.halt(job, JobEnd("cancelled"))

    def _renew(self, jobs: list[_ActiveJob]) -> None:
        runner = self.runner
        with runner.sessions() as session:
            held = store.renew_leases(session, job_ids=[job.job_id for job in jobs], runner_id=runner.runner_id,
                                      lease_s=runner.settings.lease_s)
        for job in jobs:
            if job.job_id not in held and not job.halt.is_set():
                job.lost = True
                runner.halt(job)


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
    """Runs jobs from the database on one worker pool, up to ``max_running_jobs`` of them at once.

    ``max_running_jobs`` defaults to ``settings.max_running_jobs``, and that
    (None) to the pool's size: enough jobs that even jobs of one candidate
    each keep every worker busy. ``backend`` names the pool's kind for
    ``GET /v1/workers``.
    """

    def __init__(self, *, settings: Settings, engine: Engine, pool: Any, registry: ObjectiveRegistry,
                 on_iteration: Callable[[dict[str, Any]], None] | None = None, backend: str = "local",
                 max_running_jobs: int | None = None) -> None:
        self.settings, self.pool, self.registry = settings, MeteredPool(pool), registry
        self.engine, self.sessions = engine, session_factory(engine)
        self.runner_id = new_runner_id()
        self.sweeps = SweepDriver(self.sessions)
        self.on_iteration = on_iteration
        self.backend = backend
        self.max_running_jobs = max_running_jobs or settings.max_running_jobs or pool.size
        self.stop = threading.Event()
        self._lock = threading.Lock()  # guards _active
        self._active: dict[int, _ActiveJob] = {}
        self._changed = threading.Event()  # a job ended, or a step raised what must end the runner
        self._fatal: BaseException | None = None
        self._database_error: OperationalError | None = None  # the last one that left a job to its lease
        self._steps: ThreadPoolExecutor | None = None

    # -- the outer loop ----------------------------------------------------------------
    def run_forever(self) -> None:
        """Claim and run jobs until :attr:`stop` is set, registered in ``runners`` with a heartbeat."""
        self._beat()
        beat = _RunnerBeat(self._beat, self.settings.heartbeat_s)
        beat.start()
        # a queued job wakes the claim loop at once (this process's API; PostgreSQL's NOTIFY from elsewhere)
        listener = wakeups.listen_for_queued_jobs(self.engine, self._changed, self.settings.poll_s)
        try:
            with wakeups.woken_by_queued_jobs(self._changed):
                self._drive(keep_claiming=True)
        finally:
            if listener is not None:
                listener.close()
            beat.halt.set()
            beat.join(self.settings.heartbeat_s + _SIGN_OFF_WAIT_S)  # its last beat must not undo the sign-off
            self._sign_off()
            log.info("runner %s stopped", self.runner_id, extra=_context(None, self.runner_id))

    def run_next(self) -> bool:
        """Claim one job and run it to its end (or until stopped); False when none was waiting.

        Raises the database's OperationalError when it went away under the
        job (the job is kept: its lease runs out and it resumes).
        """
        self._database_error = None
        ran = self._drive(keep_claiming=False)
        if self._database_error is not None:
            raise self._database_error
        return ran

    def wake(self) -> None:
        """Make the claim loop look at once (for room, the queue and :attr:`stop`) rather than at its next poll."""
        self._changed.set()

    def active_jobs(self) -> list[_ActiveJob]:
        """The jobs this runner drives now."""
        with self._lock:
            return list(self._active.values())

    def halt(self, job: _ActiveJob, reason: JobEnd | None = None) -> None:
        """End ``job``'s iteration in progress now; ``reason``: how the job then ends (None: it is given back)."""
        if job.halt.is_set():
            return
        job.reason = reason
        job.halt.set()
        if job.batch is not None:
            self.pool.cancel(job.batch)
        interrupt = getattr(job.running.optimizer, "interrupt", None) if job.running is not None else None
        if interrupt is not None:
            interrupt.set()

    def _drive(self, *, keep_claiming: bool) -> bool:
        """Claim jobs while there is room and run them until none is left (``keep_claiming``: until stopped)."""
        watcher = _Watcher(self)
        watcher.start()
        self._steps = ThreadPoolExecutor(max_workers=_STEP_THREADS, thread_name_prefix="job-steps")
        claimed_any = False
        try:
            while True:
                if self._fatal is not None:
                    raise self._fatal
                if not self.stop.is_set() and (keep_claiming or not claimed_any):
                    room = self.max_running_jobs - len(self.active_jobs()) if keep_claiming else 1
                    try:
                        if keep_claiming:  # the sweeps' new jobs and promotions, claimed in this same pass
                            self.sweeps.step()
                        claimed_any |= self._claim(room) > 0
                    except Exception:  # the database went away for a moment; never die of it
                        log.exception("runner loop error", extra=_context(None, self.runner_id))
                if not self.active_jobs() and (not keep_claiming or self.stop.is_set()):
                    return claimed_any
                self._changed.wait(self.settings.poll_s)
                self._changed.clear()
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM of `polsearch worker`: the jobs go back to the queue now
            log.info("runner %s interrupted: giving back %d job(s)", self.runner_id, len(self.active_jobs()),
                     extra=_context(None, self.runner_id))
            self._give_back_all()
            raise
        finally:
            watcher.done.set()
            if self._fatal is not None:  # the process "dies": nothing more of its jobs may reach the database
                self._steps.shutdown(wait=False, cancel_futures=True)
            else:
                self._steps.shutdown(wait=True)

    def _claim(self, room: int) -> int:
        """Claim up to ``room`` jobs and start them; how many were claimed."""
        if room < 1:
            return 0
        with self._lock:
            driven = list(self._active)
        with self.sessions() as session:
            dead = dead_local_runners(store.running_runner_ids(session))
            job_ids = store.claim_jobs(session, runner_id=self.runner_id, lease_s=self.settings.lease_s, limit=room,
                                       dead_runners=dead, exclude=driven)
        for job_id in job_ids:
            log.info("runner %s took job %s", self.runner_id, job_id, extra=_context(job_id, self.runner_id))
            active = _ActiveJob(job_id)
            with self._lock:
                self._active[job_id] = active
            self._steps.submit(self._step, active, None)
        return len(job_ids)

    def _give_back_all(self) -> None:
        self.stop.set()
        for job in self.active_jobs():
            self.halt(job)
            with self.sessions() as session:
                store.release_job(session, job_id=job.job_id, runner_id=self.runner_id)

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

    # -- one job's steps ---------------------------------------------------------------------
    def _step(self, job: _ActiveJob, batch: Batch | None) -> None:
        """Run ``job`` until it needs its next batch (or ends), on a step thread; ``batch``: the one it waited for."""
        with job.stepping:
            self._step_once(job, batch)

    def _step_once(self, job: _ActiveJob, batch: Batch | None) -> None:
        if self._fatal is not None:
            return
        try:
            if job.steps is None:
                job.steps = self._job_steps(job)
                tasks = next(job.steps)
            else:
                tasks = job.steps.send(batch.result())
        except StopIteration:
            self._end(job)
            return
        except OperationalError as exc:  # the database is away: keep the job; its lease runs out and it resumes
            log.exception("database error while running job %s", job.job_id, extra=_context(job.job_id, self.runner_id))
            self._database_error = exc
            self._end(job)
            return
        except Exception as exc:  # a bug or a broken objective must fail the job, not the runner
            self._fail(job, exc)
            return
        except BaseException as exc:  # noqa: BLE001 - the process is dying: the runner's thread re-raises it
            self._fatal = exc
            self._changed.set()
            return
        try:
            job.batch = self.pool.submit(tasks.fn, tasks.items, owner=job.job_id,
                                         on_done=lambda done: self._steps.submit(self._step, job, done))
        except Exception as exc:  # the pool is closed (the runner stops) or broken
            self._fail(job, exc)
            return
        if job.halt.is_set():  # halted while this step ran: cut the new batch short too
            self.pool.cancel(job.batch)

    def _fail(self, job: _ActiveJob, exc: Exception) -> None:
        try:
            if self.stop.is_set():  # stopping: the pool may have been closed under the job; it goes back
                with self.sessions() as session:
                    store.release_job(session, job_id=job.job_id, runner_id=self.runner_id)
            else:
                log.exception("job %s failed", job.job_id, exc_info=exc, extra=_context(job.job_id, self.runner_id))
                self._finish(job.job_id, JobEnd("failed", error=f"internal error: {type(exc).__name__}: {exc}"))
        except Exception:  # the database is away too: the lease runs out and the job resumes elsewhere
            log.exception("job %s could not be ended", job.job_id, extra=_context(job.job_id, self.runner_id))
        self._end(job)

    def _end(self, job: _ActiveJob) -> None:
        """``job`` is no longer this runner's to drive (ended, given back or lost)."""
        job.halt.set()  # the watcher leaves it alone
        with self._lock:
            self._active.pop(job.job_id, None)
        self._changed.set()

    def _finish(self, job_id: int, end: JobEnd) -> None:
        with self.sessions() as session:
            store.finish_job(session, job_id=job_id, runner_id=self.runner_id, state=end.state, error=end.error,
                             stop_reason=end.stop_reason)

    def _job_steps(self, active: _ActiveJob) -> Generator[Tasks, list[TaskOutcome] | None, None]:
        """Build the job (resumed from its checkpoint), then iterate it to its end; yields the batches it needs."""
        job_id = active.job_id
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
            try:  # a checkpoint is data; one that is not what its job's optimizer and objective wrote ends the job
                optimizer.load_state_dict(checkpoint.optimizer_state)
                objective.load_state_dict(checkpoint.objective_state or {})
            except (ValueError, TypeError, KeyError) as exc:
                self._finish(job_id, JobEnd("failed", error=f"checkpoint of iteration {checkpoint.iteration} "
                                                            f"cannot be loaded: {exc}"))
                return
            progress.next_index, progress.last_incumbent = checkpoint.iteration + 1, last_row.incumbent
        running = RunningJob(spec, objective, optimizer, Scenarios(spec.seed, spec.pegasus), progress,
                             halt=active.halt)
        active.running = running
        strategy_class = (EpisodicIteration if optimizers.kind(spec.algorithm.name) == optimizers.EPISODIC
                          else TrajectoryIteration)
        iterate = strategy_class(self.settings)
        while True:
            if self.stop.is_set() or active.lost:
                with self.sessions() as session:
                    store.release_job(session, job_id=job_id, runner_id=self.runner_id)
                return
            end = active.reason or progress.verdict(spec.budget, optimizer, self.settings)
            if end is not None:
                self._finish(job_id, end)
                return
            started, index = time.monotonic(), progress.next_index
            active.iteration_started = started
            outcome = yield from iterate(index, running)
            active.iteration_started = None
            if outcome is None:  # interrupted: the iteration is dropped, the job keeps its last complete one
                continue  # the loop's top ends the job (the watcher's reason) or gives it back
            if isinstance(outcome, JobEnd):
                self._finish(job_id, outcome)
                return
            if not self._record(active, index, outcome, time.monotonic() - started):
                return

    def _record(self, active: _ActiveJob, index: int, outcome: IterationOutcome, wall_s: float) -> bool:
        """Count and write one iteration; False when the job is no longer this runner's."""
        job_id, job = active.job_id, active.running
        iteration, updates = job.progress.record(index, outcome, wall_s)
        ITERATION_SECONDS.observe(wall_s)
        try:
            with self.sessions() as session:
                written = store.record_iteration(
                    session, job_id=job_id, runner_id=self.runner_id, iteration=iteration, evaluations=outcome.rows,
                    optimizer_state=job.optimizer.state_dict(), objective_state=job.objective.state_dict(),
                    job_updates=updates, keep_checkpoints=self.settings.keep_checkpoints,
                    lease_s=self.settings.lease_s)
        except IntegrityError:  # a driver that lost its lease under load wrote this iteration first
            written = None
        if written is None:
            log.warning("runner %s lost job %s; another runner continues it", self.runner_id, job_id,
                        extra=_context(job_id, self.runner_id))
            return False
        if written.cancel_requested:  # no further iteration, whenever the watcher would have seen it
            self.halt(active, JobEnd("cancelled"))
        progress = job.progress
        progress.apply(updates, outcome)
        if self.on_iteration is not None:
            self.on_iteration({"job_id": job_id, "iteration": iteration, "progress": progress.public(job.spec.budget),
                               "best": {"params": progress.best_params, "value": progress.best_value,
                                        "iteration": progress.best_iteration}})
        return True
