"""What every worker pool is: run picklable tasks and turn every failure into a :class:`TaskOutcome`.

``pool.map(fn, items)`` calls ``fn(item)`` for every item and returns one
:class:`TaskOutcome` per item, in the order of ``items``. A task that raises,
times out or kills its worker yields a failed outcome; ``map`` never raises
because of a task. The pool does not look at the values: a task that
returns NaN is ``ok`` here, and deciding what a NaN return means is the
caller's business (the iteration strategies').

- :class:`WorkerPool`: the interface;
- :class:`SerialPool`: the same calls in the calling process (tests, debugging, ``POST /v1/evaluate``);
- :class:`DispatchingPool`: the batch loop of pools that hand one task at a time to each slot
  (:class:`~service.pools.local.LocalPool`, :class:`~service.pools.ray.RayPool`).
"""

from __future__ import annotations

import abc
import functools
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from service.pools import worker as pool_worker




@dataclass(frozen=True)
class TaskOutcome:
    """What became of one task.

    Attributes:
        ok: True when the function returned.
        value: the function's return value (None when not ok).
        error: None when ok; otherwise one line: ``"Type: message (at file:line
            in function)"`` for an exception, ``"timed out after X s"``, or
            ``"worker process died (signal SIGSEGV)"`` / ``"(exit code N)"``.
        wall_s: seconds the task ran (in the worker; measured by the pool for
            timeouts and deaths).
        pid: process id of the worker that ran it (None if it never reached one).
    """

    ok: bool
    value: Any
    error: str | None
    wall_s: float
    pid: int | None


def failed_outcome(error: str, wall_s: float = 0.0, pid: int | None = None) -> TaskOutcome:
    return TaskOutcome(ok=False, value=None, error=error, wall_s=wall_s, pid=pid)


class WorkerPool(abc.ABC):
    """A set of workers that evaluates picklable tasks.

    ``map`` is called by the job runner once per batch (one optimizer
    iteration); it blocks until every task has an outcome. ``close`` ends the
    workers; a closed pool refuses ``map`` with RuntimeError. Pools are
    context managers that close on exit.
    """

    @property
    @abc.abstractmethod
    def size(self) -> int:
        """Number of tasks the pool runs at the same time."""

    @abc.abstractmethod
    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[TaskOutcome]:
        """``fn(item)`` for every item; outcomes in the order of ``items``.

        ``fn`` must be a module-level function (picklable by reference) and
        every item picklable.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """End the workers, killing any that are still busy; calling it again does nothing."""

    def cancel_batches(self) -> None:
        """End the batch a map runs in another thread as soon as possible, until :meth:`resume_batches`.

        A pool that cannot cut a batch short (this default, :class:`SerialPool`) lets it finish.
        """

    def resume_batches(self) -> None:
        """Run batches normally again after :meth:`cancel_batches`."""

    def starmap(self, fn: Callable[..., Any], items: Iterable[Sequence[Any]]) -> list[TaskOutcome]:
        """``fn(*args)`` for every tuple ``args`` in ``items``, e.g. ``(objective, theta, seeds)``."""
        return self.map(functools.partial(pool_worker.call_with_args, fn), items)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class SerialPool(WorkerPool):
    """Runs each task in the calling process, one after another.

    Same outcomes as :class:`LocalPool` for returns and exceptions; there is
    no timeout and nothing protects the caller from a task that crashes the
    process. Meant for tests and debugging (``polsearch run``).
    """

    def __init__(self) -> None:
        self._closed = False

    @property
    def size(self) -> int:
        return 1

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[TaskOutcome]:
        if self._closed:
            raise RuntimeError("pool is closed")
        return [self._run(fn, item) for item in items]

    @staticmethod
    def _run(fn: Callable[[Any], Any], item: Any) -> TaskOutcome:
        start = time.perf_counter()
        try:
            value = fn(item)
        except Exception as exc:  # noqa: BLE001 - a task's exception is its outcome
            return failed_outcome(pool_worker.describe_exception(exc), time.perf_counter() - start, os.getpid())
        return TaskOutcome(True, value, None, time.perf_counter() - start, os.getpid())

    def close(self) -> None:
        self._closed = True


class DispatchingPool(WorkerPool):
    """The batch loop shared by the pools that hand one task at a time to each of their slots.

    ``map`` revives dead slots, then alternates ``_dispatch`` (queued tasks to
    free slots) and ``_collect`` (answers, deaths, timeouts) until every task
    has an outcome; ``close`` kills busy slots when a map runs in another
    thread, then shuts the pool down; ``cancel_batches`` ends the running
    batch (and any later one) at once but keeps the pool. Subclasses set
    ``_map_lock``, ``_slots_lock``, ``_closed`` and ``_cancelled`` (an Event)
    and implement the slot operations.
    """

    _map_lock: threading.Lock
    _slots_lock: threading.Lock
    _closed: bool
    _cancelled: threading.Event  # set by cancel_batches until resume_batches

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[TaskOutcome]:
        items = list(items)
        with self._map_lock:
            if self._closed:
                raise RuntimeError("pool is closed")
            outcomes: list[TaskOutcome | None] = [None] * len(items)
            queue = deque(range(len(items)))
            try:
                self._revive()
                while queue or self._busy():
                    if self._cancelled.is_set():  # start nothing more; the running tasks die with their slots
                        queue.clear()
                        if not self._busy():
                            break
                    self._dispatch(fn, items, queue, outcomes)
                    self._collect(outcomes)
            except PoolClosed:
                pass
            finally:
                self._after_map()
            missing = "batch cancelled" if self._cancelled.is_set() else "pool was closed"
            return [o if o is not None else failed_outcome(missing) for o in outcomes]

    def cancel_batches(self) -> None:
        """End the batch a map runs in another thread now, and refuse to start tasks until :meth:`resume_batches`.

        Queued tasks are not started and running ones are killed with their
        slots (replaced before the next batch): the map returns within moments,
        with those outcomes failed. For a job that is cancelled mid-iteration.
        """
        self._cancelled.set()
        if self._map_lock.locked():
            self._kill_all()

    def resume_batches(self) -> None:
        """Run batches again after :meth:`cancel_batches` (the next job)."""
        self._cancelled.clear()

    def close(self) -> None:
        with self._slots_lock:
            if self._closed:
                return
            self._closed = True
        if not self._map_lock.acquire(blocking=False):
            # A map runs in another thread: its tasks fail as their slots die, then it returns.
            self._kill_all()
            self._map_lock.acquire()
        try:
            self._shut_down()
        finally:
            self._map_lock.release()

    @abc.abstractmethod
    def _revive(self) -> None:
        """Replace the slots that died while idle, before a batch."""

    @abc.abstractmethod
    def _busy(self) -> bool:
        """Whether a slot still runs a task of this batch."""

    @abc.abstractmethod
    def _dispatch(self, fn: Callable[[Any], Any], items: list[Any], queue: deque[int],
                  outcomes: list[TaskOutcome | None]) -> None:
        """Hand queued tasks to free slots (a task that cannot be sent gets its failed outcome)."""

    @abc.abstractmethod
    def _collect(self, outcomes: list[TaskOutcome | None]) -> None:
        """Wait for the next answers, deaths or timeouts and record their outcomes."""

    @abc.abstractmethod
    def _after_map(self) -> None:
        """Leave no task running after the batch (an interruption replaces busy slots)."""

    @abc.abstractmethod
    def _kill_all(self) -> None:
        """Kill every slot at once (``close`` during a map in another thread)."""

    @abc.abstractmethod
    def _shut_down(self) -> None:
        """End every slot and release what the pool holds; ``close`` calls it once."""


class PoolClosed(Exception):
    """Raised inside a DispatchingPool's map when close() was called from another thread."""


def positive_seconds(name: str, value: float | None, *, allow_none: bool) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        allowed = "a positive number of seconds or None" if allow_none else "a positive number of seconds"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return float(value)
