"""The local pool: worker processes on this machine, kept alive between batches."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import selectors
import signal
import time
import weakref
from typing import Any, Sequence

from polsearch.service.pools import worker as pool_worker
from polsearch.service.pools.base import DispatchingPool, Slot, SlotEvent, checked_workers

# How long close() lets idle workers exit on their own before killing them.
_STOP_GRACE_S = 1.0


class _Worker(Slot):
    """One worker process and the parent's end of its pipe."""

    def __init__(self, ctx: Any, preload: Sequence[str]) -> None:
        super().__init__()
        self.conn, child_conn = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=pool_worker.worker_main, args=(child_conn, tuple(preload)),
                                   name="polsearch-pool-worker", daemon=True)
        self.process.start()
        child_conn.close()
        self.pid = self.process.pid
        self.released = False

    def kill(self) -> None:
        if not self.released:
            self.process.kill()  # a SIGKILL only (no waitpid): safe from any thread

    def release(self) -> None:
        """Kill if needed, reap the process and close the pipe (once)."""
        if self.released:
            return
        self.kill()
        self.process.join()
        self.conn.close()
        self.process.close()
        self.released = True

    def event(self, readable: set[str]) -> SlotEvent | None:
        """What the worker says, if its pipe (``"conn"``) or its sentinel (``"sentinel"``) is ``readable``."""
        if "conn" in readable:
            try:
                message = self.conn.recv_bytes()
            except (EOFError, OSError):
                return self, "died", self.death_message()
            if self.ready:
                return self, "result", [message]
            kind, detail = pickle.loads(message)
            return (self, "ready", detail) if kind == "ready" else (self, "start_error", detail)
        if "sentinel" in readable:
            return self, "died", self.death_message()
        return None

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
    the others, and batches of several callers run side by side. Processes
    live until ``close()``: module-level caches in the objectives (built
    environments, trims) survive from one batch to the next. A worker that
    times out or dies is replaced by a fresh process, also one that dies
    while idle.

    Processes are started with the ``spawn`` method: a clean interpreter per
    worker, safe in a threaded server (``fork`` would copy the server's
    threads and locks half-way), with no long-lived helper process. Starting
    one costs about 0.05 s bare and 0.1 s with numpy and jsbsim imported.
    Like every ``spawn`` user, a script that creates a pool must keep its
    top-level code under ``if __name__ == "__main__":``.

    ``close()`` may be called from another thread while batches run: it
    kills the workers, the tasks not finished fail with "pool was closed",
    and ``close()`` returns once every process is reaped.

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
        count = checked_workers(workers) or os.cpu_count() or 1
        super().__init__(timeout_s=timeout_s, start_timeout_s=start_timeout_s)
        if isinstance(preload, str) or not all(isinstance(name, str) for name in preload):
            raise ValueError(f"preload must be a sequence of module names, got {preload!r}")
        self._preload = tuple(preload)
        self._ctx = multiprocessing.get_context("spawn")
        self._wake_reader, self._wake_writer = os.pipe()
        os.set_blocking(self._wake_writer, False)
        # One epoll set of every worker's pipe and sentinel, kept up to date as workers come and go:
        # a wait costs one system call whatever the number of workers.
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._wake_reader, selectors.EVENT_READ, None)
        self._all: list[_Worker] = []  # every process not yet released, for the finalizer
        self._finalizer = weakref.finalize(self, _release_all, self._all)
        try:
            self._start_slots(count)
        except BaseException:
            self.close()
            raise

    def _new_slot(self) -> _Worker:
        worker = _Worker(self._ctx, self._preload)
        self._all.append(worker)
        self._selector.register(worker.conn, selectors.EVENT_READ, (worker, "conn"))
        self._selector.register(worker.process.sentinel, selectors.EVENT_READ, (worker, "sentinel"))
        return worker

    def _send(self, slot: _Worker, payloads: list[bytes]) -> bool:  # type: ignore[override]
        (payload,) = payloads  # one task per call: a pipe's round trip is cheap
        try:
            slot.conn.send_bytes(payload)
        except OSError:
            return False
        return True

    def _wait(self, slots: list[_Worker], timeout: float | None) -> Any:  # type: ignore[override]
        readable: dict[_Worker, set[str]] = {}
        for key, _ in self._selector.select(timeout):
            if key.data is None:  # the wake-up pipe
                try:
                    os.read(self._wake_reader, 4096)
                except BlockingIOError:
                    pass
            else:
                worker, handle = key.data
                readable.setdefault(worker, set()).add(handle)
        return readable

    def _events(self, waited: Any) -> list[SlotEvent]:
        return [event for worker, handles in waited.items()
                if not worker.retired and (event := worker.event(handles)) is not None]

    def _wake(self) -> None:
        try:
            os.write(self._wake_writer, b"x")
        except (BlockingIOError, OSError):  # already woken (the pipe is full) or closed
            pass

    def _kill(self, slot: _Worker) -> None:  # type: ignore[override]
        slot.kill()

    def _reap(self, slot: _Worker) -> None:  # type: ignore[override]
        self._forget(slot)
        slot.release()
        self._all.remove(slot)

    def _forget(self, worker: _Worker) -> None:
        """Take the worker's handles out of the wait set (before they are closed)."""
        for handle in (worker.conn, worker.process.sentinel):
            try:
                self._selector.unregister(handle)
            except (KeyError, ValueError):
                pass

    def _shut_down(self) -> None:
        self._stop_gracefully()
        for worker in self._all:
            self._forget(worker)
        self._finalizer()
        self._selector.close()
        for fd in (self._wake_reader, self._wake_writer):
            os.close(fd)

    def _stop_gracefully(self) -> None:
        """Ask idle workers to exit, give them a moment, then kill what is left."""
        asked = []
        for worker in self._all:
            if worker.ready and worker.call is None and not worker.retired and not worker.released:
                try:
                    worker.conn.send_bytes(pool_worker.STOP)
                    asked.append(worker)
                except OSError:
                    pass
        deadline = time.perf_counter() + _STOP_GRACE_S
        for worker in asked:
            worker.process.join(timeout=max(0.0, deadline - time.perf_counter()))
