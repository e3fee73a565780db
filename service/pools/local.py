"""The local pool: worker processes on this machine, kept alive between calls."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import threading
import time
import weakref
from collections import deque
from multiprocessing.connection import wait
from typing import Any, Callable, Sequence

from service.pools import worker as pool_worker
from service.pools.base import DispatchingPool, PoolClosed, TaskOutcome, failed_outcome, positive_seconds

# A restarted worker that dies before it is ready this many times in a row
# means the workers cannot start at all: map raises instead of looping.
_MAX_START_FAILURES = 3
# How long close() lets idle workers exit on their own before killing them.
_STOP_GRACE_S = 1.0


class _Worker:
    """One worker process, the parent's end of its pipe and what it is doing."""

    def __init__(self, ctx: Any, slot: int, preload: Sequence[str]) -> None:
        self.conn, child_conn = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=pool_worker.worker_main, args=(child_conn, tuple(preload)),
                                   name=f"polsearch-pool-{slot}", daemon=True)
        self.process.start()
        child_conn.close()
        self.pid: int | None = self.process.pid
        self.ready = False
        self.task: int | None = None  # index into the current batch
        self.since = time.perf_counter()  # start of the process or of the task

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()

    def release(self) -> None:
        """Kill if needed, reap the process and close the pipe."""
        self.kill()
        self.process.join()
        self.conn.close()
        self.process.close()

    def death_message(self) -> str:
        self.process.join(timeout=1.0)
        code = self.process.exitcode
        if code is None:
            return "worker process died (exit status unknown)"
        if code < 0:
            try:
                return f"worker process died (signal {signal.Signals(-code).name})"
            except ValueError:
                return f"worker process died (signal {-code})"
        return f"worker process died (exit code {code})"


def _release_all(workers: list[_Worker]) -> None:
    for worker in workers:
        worker.release()


class LocalPool(DispatchingPool):
    """``workers`` processes on this machine, each running one task at a time.

    A task goes to whichever worker is free, so a slow task never holds up
    the others. Processes live until ``close()``: module-level caches in the
    objectives (built environments, trims) survive from one ``map`` to the
    next. A worker that times out or dies is replaced by a fresh process.

    Processes are started with the ``spawn`` method: a clean interpreter per
    worker, safe in a threaded server (``fork`` would copy the server's
    threads and locks half-way), with no long-lived helper process. Starting
    one costs about 0.05 s bare and 0.1 s with numpy and jsbsim imported
    (``forkserver`` saves about 0.04 s of the bare start, which only matters
    when replacing a worker). Like every ``spawn`` user, a script that creates
    a pool must keep its top-level code under ``if __name__ == "__main__":``.

    ``map`` is serialized: concurrent calls from several threads run one
    after the other. ``close()`` may be called from another thread during a
    ``map``: it kills the workers, the tasks not finished fail with "pool was
    closed", and ``close()`` returns once every process is reaped.

    Parameters:
        workers: number of worker processes (default: ``os.cpu_count()``).
        timeout_s: per-task limit in seconds, counted from the moment the task
            is handed to a worker; a task over it has its worker killed and
            replaced. None means no limit.
        preload: module names each worker imports before it reports ready
            (e.g. ``("jsbsim",)``), so that import time is not charged to the
            first task.
        start_timeout_s: how long a worker may take to start and import
            ``preload``; the constructor raises RuntimeError if one takes
            longer or fails.
    """

    def __init__(self, workers: int | None = None, *, timeout_s: float | None = None,
                 preload: Sequence[str] = (), start_timeout_s: float = 60.0) -> None:
        if workers is None:
            workers = os.cpu_count() or 1
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer or None, got {workers!r}")
        self._timeout_s = positive_seconds("timeout_s", timeout_s, allow_none=True)
        self._start_timeout_s = positive_seconds("start_timeout_s", start_timeout_s, allow_none=False)
        if isinstance(preload, str) or not all(isinstance(name, str) for name in preload):
            raise ValueError(f"preload must be a sequence of module names, got {preload!r}")
        self._preload = tuple(preload)
        self._ctx = multiprocessing.get_context("spawn")
        self._map_lock = threading.Lock()
        self._slots_lock = threading.Lock()  # guards _workers and _closed
        self._closed = False
        self._cancelled = threading.Event()
        self._start_failures = 0
        self._workers: list[_Worker] = [_Worker(self._ctx, slot, self._preload) for slot in range(workers)]
        self._finalizer = weakref.finalize(self, _release_all, self._workers)
        try:
            self._await_ready()
        except BaseException:
            self.close()
            raise

    @property
    def size(self) -> int:
        return len(self._workers)

    @property
    def pids(self) -> list[int | None]:
        """Process ids of the current workers, one per slot."""
        return [worker.pid for worker in self._workers]

    def _revive(self) -> None:
        for slot, worker in enumerate(self._workers):
            if not worker.process.is_alive():
                self._restart(slot)

    def _busy(self) -> bool:
        return any(w.task is not None for w in self._workers)

    def _kill_all(self) -> None:
        with self._slots_lock:
            for worker in self._workers:
                worker.kill()

    def _shut_down(self) -> None:
        self._stop_gracefully()
        self._finalizer()

    # -- internals ---------------------------------------------------------

    def _dispatch(self, fn: Callable[[Any], Any], items: list[Any], queue: deque[int],
                  outcomes: list[TaskOutcome | None]) -> None:
        """Hand the next queued tasks to the idle, ready workers."""
        for slot, worker in enumerate(self._workers):
            while queue and worker.ready and worker.task is None:
                index = queue.popleft()
                try:
                    payload = pickle.dumps((fn, items[index]))
                except Exception as exc:  # noqa: BLE001 - an unpicklable task is its own failure
                    outcomes[index] = failed_outcome(
                        f"task could not be pickled: {pool_worker.describe_exception(exc)}")
                    continue
                try:
                    worker.conn.send_bytes(payload)
                except OSError:  # died while idle: not the task's fault, run it elsewhere
                    queue.appendleft(index)
                    worker = self._restart(slot)
                    continue
                worker.task, worker.since = index, time.perf_counter()

    def _collect(self, outcomes: list[TaskOutcome | None]) -> None:
        """Wait for the next result, death, start or timeout, and act on it."""
        waiting = [w for w in self._workers if w.task is not None or not w.ready]
        if not waiting:
            return
        handles = [w.conn for w in waiting] + [w.process.sentinel for w in waiting]
        ready = set(wait(handles, timeout=self._next_deadline(waiting)))
        for worker in waiting:
            slot = self._workers.index(worker)
            if worker.conn in ready:
                self._receive(slot, worker, outcomes)
            elif worker.process.sentinel in ready:
                self._on_death(slot, worker, outcomes)
        now = time.perf_counter()
        for slot, worker in enumerate(self._workers):
            limit = self._limit(worker)
            if limit is not None and now - worker.since >= limit:
                if worker.task is not None:
                    outcomes[worker.task] = failed_outcome(f"timed out after {self._timeout_s:g} s",
                                                    now - worker.since, worker.pid)
                else:
                    self._count_start_failure(f"worker did not start within {self._start_timeout_s:g} s")
                self._restart(slot)

    def _receive(self, slot: int, worker: _Worker, outcomes: list[TaskOutcome | None]) -> None:
        try:
            message = worker.conn.recv_bytes()
        except (EOFError, OSError):
            self._on_death(slot, worker, outcomes)
            return
        if not worker.ready:
            kind, detail = pickle.loads(message)
            if kind != "ready":
                raise RuntimeError(f"worker process failed to start: {detail}")
            worker.ready, self._start_failures = True, 0
            return
        try:
            ok, value, error, wall_s = pickle.loads(message)
            outcome = TaskOutcome(ok, value, error, wall_s, worker.pid)
        except Exception as exc:  # noqa: BLE001 - e.g. the value's class is unknown here
            outcome = failed_outcome(f"result could not be unpickled: {pool_worker.describe_exception(exc)}",
                              time.perf_counter() - worker.since, worker.pid)
        outcomes[worker.task] = outcome
        worker.task = None

    def _on_death(self, slot: int, worker: _Worker, outcomes: list[TaskOutcome | None]) -> None:
        if self._closed:
            raise PoolClosed
        message = worker.death_message()
        if worker.task is not None:
            outcomes[worker.task] = failed_outcome(message, time.perf_counter() - worker.since, worker.pid)
        elif not worker.ready:
            self._count_start_failure(message)
        self._restart(slot)

    def _count_start_failure(self, message: str) -> None:
        self._start_failures += 1
        if self._start_failures >= _MAX_START_FAILURES:
            raise RuntimeError(f"worker processes keep failing to start; last: {message}")

    def _restart(self, slot: int) -> _Worker:
        """Replace the worker in ``slot`` by a fresh process (not yet ready)."""
        with self._slots_lock:
            if self._closed:
                raise PoolClosed
            self._workers[slot].release()
            self._workers[slot] = _Worker(self._ctx, slot, self._preload)
            return self._workers[slot]

    def _limit(self, worker: _Worker) -> float | None:
        if worker.task is not None:
            return self._timeout_s
        return None if worker.ready else self._start_timeout_s

    def _next_deadline(self, waiting: list[_Worker]) -> float | None:
        now = time.perf_counter()
        remaining = [w.since + limit - now for w in waiting if (limit := self._limit(w)) is not None]
        return max(0.0, min(remaining)) if remaining else None

    def _after_map(self) -> None:
        """Leave no task running: after an interruption, busy workers are replaced."""
        if self._closed:
            self._finalizer()
            return
        for slot, worker in enumerate(self._workers):
            if worker.task is not None:
                try:
                    self._restart(slot)
                except PoolClosed:
                    self._finalizer()
                    return

    def _await_ready(self) -> None:
        deadline = time.perf_counter() + self._start_timeout_s
        while not all(w.ready for w in self._workers):
            waiting = [w for w in self._workers if not w.ready]
            handles = [w.conn for w in waiting] + [w.process.sentinel for w in waiting]
            ready = set(wait(handles, timeout=max(0.0, deadline - time.perf_counter())))
            if not ready:
                raise RuntimeError(f"worker processes did not start within {self._start_timeout_s:g} s")
            for worker in waiting:
                if worker.conn in ready:
                    try:
                        kind, detail = pickle.loads(worker.conn.recv_bytes())
                    except (EOFError, OSError):
                        kind, detail = "died", worker.death_message()
                elif worker.process.sentinel in ready:
                    kind, detail = "died", worker.death_message()
                else:
                    continue
                if kind != "ready":
                    raise RuntimeError(f"worker process failed to start: {detail}")
                worker.ready = True

    def _stop_gracefully(self) -> None:
        """Ask idle workers to exit, give them a moment, then kill what is left."""
        asked = []
        for worker in self._workers:
            if worker.ready and worker.task is None:
                try:
                    worker.conn.send_bytes(pool_worker.STOP)
                    asked.append(worker)
                except OSError:
                    pass
        deadline = time.perf_counter() + _STOP_GRACE_S
        for worker in asked:
            worker.process.join(timeout=max(0.0, deadline - time.perf_counter()))


