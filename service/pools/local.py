"""The local pool: worker processes on this machine, kept alive between batches."""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import time
import weakref
from multiprocessing.connection import Connection, wait
from typing import Any, Sequence

from service.pools import worker as pool_worker
from service.pools.base import DispatchingPool, Slot, SlotEvent, worker_count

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

    def event(self, readable: set[Any]) -> SlotEvent | None:
        """What the worker says, if its pipe or its sentinel is among the ``readable`` handles."""
        if self.conn in readable:
            try:
                message = self.conn.recv_bytes()
            except (EOFError, OSError):
                return self, "died", self.death_message()
            if self.ready:
                return self, "result", message
            kind, detail = pickle.loads(message)
            return (self, "ready", detail) if kind == "ready" else (self, "start_error", detail)
        if self.process.sentinel in readable:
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
        count = worker_count(workers, lambda: os.cpu_count() or 1)
        super().__init__(timeout_s=timeout_s, start_timeout_s=start_timeout_s)
        if isinstance(preload, str) or not all(isinstance(name, str) for name in preload):
            raise ValueError(f"preload must be a sequence of module names, got {preload!r}")
        self._preload = tuple(preload)
        self._ctx = multiprocessing.get_context("spawn")
        self._wake_reader, self._wake_writer = os.pipe()
        os.set_blocking(self._wake_writer, False)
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
        return worker

    def _send(self, slot: _Worker, payload: bytes) -> bool:  # type: ignore[override]
        try:
            slot.conn.send_bytes(payload)
        except OSError:
            return False
        return True

    def _wait(self, slots: list[_Worker], timeout: float | None) -> Any:  # type: ignore[override]
        live = [w for w in slots if not w.released]
        handles: list[Any] = [self._wake_reader]
        for worker in live:
            handles += [worker.conn, worker.process.sentinel]
        try:
            readable = set(wait(handles, timeout=timeout))
        except OSError:  # a handle was closed under the wait: look again
            return live, set()
        if self._wake_reader in readable:
            try:
                os.read(self._wake_reader, 4096)
            except BlockingIOError:
                pass
        return live, readable

    def _events(self, waited: Any) -> list[SlotEvent]:
        live, readable = waited
        return [event for worker in live if not worker.retired and (event := worker.event(readable)) is not None]

    def _wake(self) -> None:
        try:
            os.write(self._wake_writer, b"x")
        except (BlockingIOError, OSError):  # already woken (the pipe is full) or closed
            pass

    def _kill(self, slot: _Worker) -> None:  # type: ignore[override]
        slot.kill()

    def _reap(self, slot: _Worker) -> None:  # type: ignore[override]
        slot.release()
        self._all.remove(slot)

    def _shut_down(self) -> None:
        self._stop_gracefully()
        self._finalizer()
        for fd in (self._wake_reader, self._wake_writer):
            os.close(fd)

    def _stop_gracefully(self) -> None:
        """Ask idle workers to exit, give them a moment, then kill what is left."""
        asked = []
        for worker in self._all:
            if worker.ready and worker.task is None and not worker.retired and not worker.released:
                try:
                    worker.conn.send_bytes(pool_worker.STOP)
                    asked.append(worker)
                except OSError:
                    pass
        deadline = time.perf_counter() + _STOP_GRACE_S
        for worker in asked:
            worker.process.join(timeout=max(0.0, deadline - time.perf_counter()))
