"""What every worker pool is: run picklable tasks of several callers at once, every failure a :class:`TaskOutcome`.

``pool.submit(fn, items, owner=...)`` queues ``fn(item)`` for every item and
returns a :class:`Batch` at once; the batch completes when every task has an
outcome, in the order of ``items``, and then calls its ``on_done``. Batches of
several owners (the jobs of one runner) run side by side and share the
workers fairly. ``pool.map(fn, items)`` is ``submit(...).result()``. A task
that raises, times out or kills its worker yields a failed outcome; neither
call raises because of a task. The pool does not look at the values: a task
that returns NaN is ``ok`` here, and deciding what a NaN return means is the
caller's business (the iteration strategies').

- :class:`WorkerPool`: the interface;
- :class:`SerialPool`: the same calls run at once in the calling process (tests, debugging);
- :class:`DispatchingPool`: one dispatcher thread that hands calls of tasks to its slots (one task per call,
  or several of one batch where each call costs a round trip), shared by
  :class:`~service.pools.local.LocalPool` (processes) and :class:`~service.pools.ray.RayPool` (Ray actors).
"""

from __future__ import annotations

import abc
import collections
import functools
import heapq
import itertools
import logging
import math
import os
import pickle
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Iterable, Sequence

from polsearch.service.pools import worker as pool_worker

log = logging.getLogger("polsearch.pool")

# Fresh workers that fail to start this many times in a row mean they cannot start at all.
_MAX_START_FAILURES = 3
_BATCH_NUMBERS = itertools.count()
# Longest a call of several tasks should run, at the tasks' mean wall time (DispatchingPool._call_size).
_CALL_TARGET_S = 0.2
# How many kinds of task (owner, function) the pool keeps the mean wall time of, the most recent ones.
_TIMED_KINDS = 4096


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
    """A failed :class:`TaskOutcome` with ``error``."""
    return TaskOutcome(ok=False, value=None, error=error, wall_s=wall_s, pid=pid)


# Whose fault a worker's death was (DispatchingPool._death_cause).
TASKS_FAULT, NOT_THE_TASK, UNEXPLAINED = "task", "not the task", "unexplained"


class Batch:
    """The tasks of one :meth:`WorkerPool.submit`: their outcomes, in the order of the items, once all are in.

    ``owner`` is who the batch is for (a job id): the pool shares its
    workers fairly between owners. ``on_done(batch)`` is called once, when
    the batch completes (in the pool's dispatcher thread, or in the caller's
    for a :class:`SerialPool`); it must be quick.
    """

    def __init__(self, payloads: list[bytes | TaskOutcome], owner: Hashable,
                 on_done: Callable[[Batch], None] | None, kind: str = "") -> None:
        self.owner, self.number = owner, next(_BATCH_NUMBERS)
        self.kind = (owner, kind)  # what its tasks are (owner, function): tasks of a kind take similar times
        self.payloads = payloads  # pickled (fn, item), or the outcome of a task that could not be pickled
        self.outcomes: list[TaskOutcome | None] = [p if isinstance(p, TaskOutcome) else None for p in payloads]
        self.pending: deque[int] = deque(i for i, p in enumerate(payloads) if not isinstance(p, TaskOutcome))
        self.running = 0
        self.error: str | None = None  # the pool broke before the batch could complete
        self.unexplained_deaths: set[int] = set()  # tasks whose worker died once of a cause nobody could name
        self.solo: set[int] = set()  # tasks whose call of several failed as a whole: each runs alone now
        self._missing = len(self.pending)
        self._on_done = on_done
        self._done = threading.Event()

    def done(self) -> bool:
        """Whether every task has its outcome."""
        return self._done.is_set()

    def result(self, timeout: float | None = None) -> list[TaskOutcome]:
        """The outcomes, waiting up to ``timeout`` seconds; RuntimeError if the pool broke under the batch."""
        if not self._done.wait(timeout):
            raise TimeoutError(f"the batch did not complete within {timeout:g} s")
        if self.error is not None:
            raise RuntimeError(self.error)
        return list(self.outcomes)  # type: ignore[arg-type]

    def settle(self, index: int, outcome: TaskOutcome) -> bool:
        """Record the outcome of task ``index``; True when that was the last one missing."""
        if self.outcomes[index] is None:
            self.outcomes[index] = outcome
            self._missing -= 1
        return self._missing == 0

    def close_out(self, missing: str) -> None:
        """Give every task without an outcome the failed outcome ``missing``; nothing more will run."""
        self.pending.clear()
        for index, outcome in enumerate(self.outcomes):
            if outcome is None:
                self.outcomes[index] = failed_outcome(missing)
        self._missing = 0

    def complete(self) -> None:
        """Mark the batch done and call ``on_done`` (outside every pool lock)."""
        self._done.set()
        if self._on_done is not None:
            self._on_done(self)


def _pickled(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[bytes | TaskOutcome]:
    """Each task as the bytes a worker runs, or its failed outcome when it cannot be pickled."""
    payloads: list[bytes | TaskOutcome] = []
    for item in items:
        try:
            payloads.append(pickle.dumps((fn, item)))
        except Exception as exc:  # noqa: BLE001 - an unpicklable task is its own failure
            payloads.append(failed_outcome(f"task could not be pickled: {pool_worker.describe_exception(exc)}"))
    return payloads


class WorkerPool(abc.ABC):
    """A set of workers that evaluates picklable tasks for one or several callers at once.

    ``close`` ends the workers; a closed pool refuses new batches with
    RuntimeError. Pools are context managers that close on exit.
    """

    @property
    @abc.abstractmethod
    def size(self) -> int:
        """Number of tasks the pool runs at the same time."""

    @property
    def busy(self) -> int:
        """Number of workers running a task now."""
        return 0

    @abc.abstractmethod
    def submit(self, fn: Callable[[Any], Any], items: Iterable[Any], *, owner: Hashable = None,
               on_done: Callable[[Batch], None] | None = None) -> Batch:
        """Queue ``fn(item)`` for every item and return their :class:`Batch` at once.

        ``fn`` must be a module-level function (picklable by reference) and
        every item picklable; a task that is not gets a failed outcome.
        """

    def cancel(self, batch: Batch) -> None:
        """End ``batch`` now: queued tasks are not started, running ones die with their workers (replaced).

        The batch completes within moments, its unfinished tasks failed with
        ``"batch cancelled"``; other batches go on. For a job cancelled
        mid-iteration. A pool that cannot cut a task short (this default) lets it finish.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """End the workers, killing any that are still busy; calling it again does nothing."""

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[TaskOutcome]:
        """``fn(item)`` for every item, blocking; outcomes in the order of ``items``."""
        return self.submit(fn, items).result()

    def starmap(self, fn: Callable[..., Any], items: Iterable[Sequence[Any]]) -> list[TaskOutcome]:
        """``fn(*args)`` for every tuple ``args`` in ``items``, e.g. ``(objective, theta, seeds)``."""
        return self.map(star(fn), items)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def star(fn: Callable[..., Any]) -> Callable[[Sequence[Any]], Any]:
    """The one-argument task that calls ``fn(*args)`` (picklable when ``fn`` is)."""
    return functools.partial(pool_worker.call_with_args, fn)


class SerialPool(WorkerPool):
    """Runs each task in the calling process, one after another, when it is submitted.

    Same outcomes as :class:`LocalPool` for returns and exceptions; there is
    no timeout and nothing protects the caller from a task that crashes the
    process. Meant for tests and debugging.
    """

    def __init__(self) -> None:
        self._closed = False

    @property
    def size(self) -> int:
        return 1

    def submit(self, fn: Callable[[Any], Any], items: Iterable[Any], *, owner: Hashable = None,
               on_done: Callable[[Batch], None] | None = None) -> Batch:
        if self._closed:
            raise RuntimeError("pool is closed")
        batch = Batch([self._run(fn, item) for item in items], owner, on_done)  # every outcome is in
        batch.complete()
        return batch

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


class Slot:
    """One worker of a :class:`DispatchingPool`: starting or ready, and the call it runs.

    Subclasses add the worker's handles. ``call`` is ``(batch, indices)``
    while a call is out: the tasks of one batch that the worker runs one
    after another; ``since`` is when the worker started or the call (or a
    check) was sent; ``fresh`` until the worker first reports ready;
    ``retired`` once the pool has killed it (its late events are ignored).
    """

    def __init__(self) -> None:
        self.ready = False
        self.fresh = True
        self.retired = False
        self.idle = False  # went without work after its last task
        self.pid: int | None = None
        self.call: tuple[Batch, list[int]] | None = None
        self.since = time.perf_counter()


# What a slot reports to the dispatcher: ("ready", pid), ("result", [pickled answer per task of the call]),
# ("died", message), ("start_error", message) (the worker cannot start at all: every restart would fail the same way).
SlotEvent = tuple[Slot, str, Any]


class DispatchingPool(WorkerPool):
    """A pool whose dispatcher thread hands calls of tasks to its slots; shared by the local and Ray pools.

    The dispatcher alternates handing queued tasks to free slots and waiting
    for the slots' answers, deaths and deadlines. The next call for a free
    slot comes from the batch whose owner has the fewest tasks running (the
    oldest batch among equals), so a job with a large population cannot
    starve one with a small one. A task over ``timeout_s`` has its worker
    killed and replaced; a worker that dies is replaced; ``_MAX_START_FAILURES``
    failed starts in a row (or one worker that reports it cannot start)
    break the pool: its batches then raise RuntimeError with the reason.

    A call is one task, or several tasks of one batch where a call costs a
    round trip (``_max_tasks_per_call`` > 1: Ray): only when the batches
    hold more tasks than there are slots and the tasks are short (see
    :meth:`_call_size`); the worker runs them one after another, as it would
    run them in separate calls, so values do not depend on company. Each
    task keeps its own outcome: an exception fails that task alone, and a
    task that ran longer than ``timeout_s`` is timed out alone. A call of
    ``n`` tasks may take ``n x timeout_s``; one over that (some task hung) or
    whose worker died has its worker replaced and every one of its tasks
    queued again to run alone, where each meets its own timeout and death.

    Subclasses call :meth:`_start_slots` at the end of their constructor
    and implement the slot operations (``_new_slot``, ``_send``, ``_wait``,
    ``_wake``, ``_kill``, ``_reap``, ``_shut_down``).
    """

    _noun = "worker processes"  # what the workers are called in errors
    _fresh_slots_wait_for_capacity = False  # a slot that cannot start while others run waits (Ray: a lost CPU)
    _max_tasks_per_call = 1  # more where each call costs a round trip (Ray)

    def __init__(self, *, timeout_s: float | None, start_timeout_s: float) -> None:
        self._timeout_s = positive_seconds("timeout_s", timeout_s, allow_none=True)
        self._start_timeout_s = positive_seconds("start_timeout_s", start_timeout_s, allow_none=False)
        self._lock = threading.Condition()  # guards everything below
        self._closed = False
        self._broken: str | None = None
        self._start_failures = 0
        self._slots: list[Slot] = []
        self._retired: list[Slot] = []
        self._batches: dict[int, Batch] = {}  # by number: the active ones, oldest first
        self._thread: threading.Thread | None = None
        self._calls = 0
        # Running mean of the tasks' wall times by Batch.kind, the most recent kinds (sizes the calls).
        self._task_s: collections.OrderedDict[tuple[Hashable, str], float] = collections.OrderedDict()

    @property
    def size(self) -> int:
        return len(self._slots)

    @property
    def busy(self) -> int:
        return sum(slot.call is not None for slot in self._slots)

    @property
    def calls(self) -> int:
        """Calls sent to the workers so far, each of one task or several (tasks per call: see the class docstring)."""
        return self._calls

    @property
    def pids(self) -> list[int | None]:
        """Process ids of the current workers, one per slot (None while one starts)."""
        return [slot.pid for slot in self._slots]

    # -- the callers' side ------------------------------------------------------------------
    def submit(self, fn: Callable[[Any], Any], items: Iterable[Any], *, owner: Hashable = None,
               on_done: Callable[[Batch], None] | None = None) -> Batch:
        batch = Batch(_pickled(fn, items), owner, on_done, task_kind(fn))
        nothing_to_run = not batch.pending  # decided now: the dispatcher empties ``pending`` as it hands tasks out
        with self._lock:
            if self._closed:
                raise RuntimeError("pool is closed")
            if self._broken is not None:
                raise RuntimeError(self._broken)
            if not nothing_to_run:
                self._batches[batch.number] = batch
                self._wake()
        if nothing_to_run:
            batch.complete()
        return batch

    def cancel(self, batch: Batch) -> None:
        with self._lock:
            if self._batches.pop(batch.number, None) is None:
                return
            for slot in list(self._slots):
                if slot.call is not None and slot.call[0] is batch:
                    self._replace(slot)
            batch.close_out("batch cancelled")
            self._wake()
        batch.complete()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for slot in self._slots:
                if slot.call is not None or not slot.ready:
                    self._kill(slot)  # idle ones end in _shut_down, gracefully where they can
            self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        with self._lock:
            left = list(self._batches.values())
            self._batches.clear()
        for batch in left:
            batch.close_out("pool was closed")
            batch.complete()
        self._shut_down()

    # -- start -------------------------------------------------------------------------------
    def _start_slots(self, count: int) -> None:
        """Start ``count`` workers and the dispatcher; return once all are ready (RuntimeError if they are not)."""
        with self._lock:
            self._slots = [self._new_slot() for _ in range(count)]
        self._thread = threading.Thread(target=self._dispatch_forever, daemon=True,
                                        name=f"{type(self).__name__.lower()}-dispatcher")
        self._thread.start()
        deadline = time.perf_counter() + self._start_timeout_s
        with self._lock:
            while self._broken is None and not all(slot.ready for slot in self._slots):
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    raise RuntimeError(self._start_timeout_message())
                self._lock.wait(remaining)
            if self._broken is not None:
                raise RuntimeError(self._broken)

    def _start_timeout_message(self) -> str:
        return f"{self._noun} did not start within {self._start_timeout_s:g} s"

    # -- the dispatcher thread ----------------------------------------------------------------
    def _dispatch_forever(self) -> None:
        while True:
            with self._lock:
                if self._closed or self._broken is not None:
                    return
                self._dispatch()
                slots = list(self._slots)
                timeout = self._next_deadline()
            waited = self._wait(slots, timeout)
            with self._lock:
                if self._closed:
                    return
                done = self._handle(self._events(waited)) + self._sweep_deadlines()
                self._reap_retired()
                self._lock.notify_all()  # _start_slots waits for the slots to be ready
            _complete(done)

    def _dispatch(self) -> None:
        """Hand queued tasks to the free slots, the owner with the fewest running tasks first."""
        free = [slot for slot in self._slots if slot.ready and slot.call is None]
        waiting = [batch for batch in self._batches.values() if batch.pending]
        if not waiting:
            for slot in free:
                slot.idle = True
            return
        running: dict[Hashable, int] = {}
        for batch in self._batches.values():
            running[batch.owner] = running.get(batch.owner, 0) + batch.running
        heap = [(running[batch.owner], batch.number, batch) for batch in waiting]
        heapq.heapify(heap)
        for slot in free:
            if not heap:
                slot.idle = True
                continue
            if not self._can_take_task(slot):
                continue
            _, number, batch = heapq.heappop(heap)
            indices = _take(batch, self._call_size(batch))
            if not self._send(slot, [batch.payloads[index] for index in indices]):  # died while idle
                batch.pending.extendleft(reversed(indices))  # not the tasks' fault
                self._replace(slot)
            else:
                slot.call, slot.since, slot.idle = (batch, indices), time.perf_counter(), False
                self._calls += 1
                batch.running += len(indices)
                running[batch.owner] += len(indices)
            if batch.pending:
                heapq.heappush(heap, (running[batch.owner], number, batch))

    def _call_size(self, batch: Batch) -> int:
        """How many tasks of ``batch`` the next call carries.

        One, unless calls may carry several (``_max_tasks_per_call``) and
        tasks of the batch's kind (its owner's, of its function) are known
        to be short: then the batch's fair share of the slots sets it (a
        batch of ``n`` tasks beside ``b - 1`` other active batches on ``s``
        slots goes out in about ``s / b`` calls, so one job alone still
        spreads over every slot and sixteen jobs on 32 slots send two calls
        each), and at most what runs in ``_CALL_TARGET_S`` at that kind's
        mean wall time, so that no call leaves a long tail. A kind never
        timed runs one task per call until its first outcomes are in, so a
        short task rarely waits behind a long one in a call.
        """
        task_s = self._task_s.get(batch.kind)
        if self._max_tasks_per_call == 1 or task_s is None:
            return 1
        share = math.ceil(len(batch.outcomes) * len(self._batches) / len(self._slots))
        short = int(_CALL_TARGET_S / max(task_s, 1e-6))
        return max(1, min(self._max_tasks_per_call, share, short))

    def _handle(self, events: list[SlotEvent]) -> list[Batch]:
        done: list[Batch] = []
        for slot, kind, detail in events:
            if slot.retired:
                continue
            if kind == "ready":
                slot.ready, slot.fresh, slot.pid, slot.since = True, False, detail, time.perf_counter()
                self._start_failures = 0
            elif kind == "result":
                batch = slot.call[0]  # type: ignore[index]
                self._settle(slot, [self._judged(batch, self._decode(slot, answer)) for answer in detail], done)
            elif kind == "start_error":
                done += self._break(f"{self._noun} failed to start: {detail}")
            elif kind == "died":
                done += self._on_death(slot, detail)
        return done

    def _judged(self, batch: Batch, outcome: TaskOutcome) -> TaskOutcome:
        """``outcome``, or a timeout if the task ran longer than ``timeout_s`` (as if its worker had been killed).

        Its wall time joins the mean of its batch's kind.
        """
        mean = self._task_s.pop(batch.kind, None)
        self._task_s[batch.kind] = outcome.wall_s if mean is None else 0.8 * mean + 0.2 * outcome.wall_s
        if len(self._task_s) > _TIMED_KINDS:
            self._task_s.popitem(last=False)
        if self._timeout_s is not None and outcome.wall_s > self._timeout_s:
            return failed_outcome(f"timed out after {self._timeout_s:g} s", outcome.wall_s, outcome.pid)
        return outcome

    def _on_death(self, slot: Slot, message: str) -> list[Batch]:
        done: list[Batch] = []
        if slot.call is not None:
            batch, indices = slot.call
            cause = self._death_cause(slot, message) if len(indices) == 1 else None
            if cause is None:  # a call of several: which task killed the worker, each run alone will tell
                self._requeue(slot, alone=True)
            elif cause == NOT_THE_TASK or (cause == UNEXPLAINED and indices[0] not in batch.unexplained_deaths):
                # its node left the cluster, or a first death nobody can explain yet: run it elsewhere
                if cause == UNEXPLAINED:
                    batch.unexplained_deaths.add(indices[0])
                self._requeue(slot, alone=False)
            else:
                self._settle(slot, [failed_outcome(message, time.perf_counter() - slot.since, slot.pid)], done)
        elif slot.fresh:
            done += self._count_start_failure(message)
        if self._broken is None:
            self._replace(slot)
        return done

    def _sweep_deadlines(self) -> list[Batch]:
        """Time out the calls over their limit and the workers that do not start."""
        done: list[Batch] = []
        now = time.perf_counter()
        for slot in list(self._slots):
            limit = self._limit(slot)
            if limit is None or now - slot.since < limit or self._broken is not None:
                continue
            if slot.call is not None and len(slot.call[1]) > 1:
                self._requeue(slot, alone=True)  # some task of it hung: each run alone meets its own timeout
            elif slot.call is not None:
                self._settle(slot, [failed_outcome(f"timed out after {self._timeout_s:g} s", now - slot.since,
                                                   slot.pid)], done)
            elif slot.fresh and self._fresh_slots_wait_for_capacity and any(not s.fresh for s in self._slots):
                slot.since = now  # most likely waiting for a CPU the cluster lost: it starts when one frees
                continue
            elif slot.fresh:
                done += self._count_start_failure(f"no worker started within {self._start_timeout_s:g} s")
                if self._broken is not None:
                    continue
            self._replace(slot)
        return done

    def _settle(self, slot: Slot, outcomes: list[TaskOutcome], done: list[Batch]) -> None:
        """Record the outcomes of the tasks of ``slot``'s call, in the call's order; the slot is free again."""
        batch, indices = slot.call  # type: ignore[misc]
        slot.call, slot.since = None, time.perf_counter()
        batch.running -= len(indices)
        complete = False
        for index, outcome in zip(indices, outcomes):
            complete = batch.settle(index, outcome)
        if complete and self._batches.pop(batch.number, None) is not None:
            done.append(batch)

    def _requeue(self, slot: Slot, *, alone: bool) -> None:
        """Queue the tasks of ``slot``'s call again, at the front (``alone``: each in a call of its own)."""
        batch, indices = slot.call  # type: ignore[misc]
        slot.call = None
        batch.running -= len(indices)
        if alone:
            batch.solo.update(indices)
        batch.pending.extendleft(reversed(indices))

    def _decode(self, slot: Slot, answer: bytes) -> TaskOutcome:
        try:
            ok, value, error, wall_s = pickle.loads(answer)
            return TaskOutcome(ok, value, error, wall_s, slot.pid)
        except Exception as exc:  # noqa: BLE001 - e.g. the value's class is unknown here
            return failed_outcome(f"result could not be unpickled: {pool_worker.describe_exception(exc)}",
                                  time.perf_counter() - slot.since, slot.pid)

    def _count_start_failure(self, message: str) -> list[Batch]:
        self._start_failures += 1
        if self._start_failures >= _MAX_START_FAILURES:
            return self._break(f"{self._noun} keep failing to start; last: {message}")
        return []

    def _break(self, reason: str) -> list[Batch]:
        """The workers cannot start: every batch, now and later, fails with ``reason``."""
        log.error("worker pool broken: %s", reason)
        self._broken = reason
        done = list(self._batches.values())
        self._batches.clear()
        for batch in done:
            batch.error = reason
            batch.close_out(reason)
        return done

    def _replace(self, slot: Slot) -> None:
        """Kill the worker in ``slot`` and start a fresh one in its place (reaped by the dispatcher)."""
        slot.retired = True
        self._kill(slot)
        self._retired.append(slot)
        if not self._closed:
            self._slots[self._slots.index(slot)] = self._new_slot()

    def _reap_retired(self) -> None:
        for slot in self._retired:
            self._reap(slot)
        self._retired.clear()

    def _limit(self, slot: Slot) -> float | None:
        if slot.call is not None:
            return None if self._timeout_s is None else self._timeout_s * len(slot.call[1])
        return None if slot.ready else self._start_timeout_s

    def _next_deadline(self) -> float | None:
        now = time.perf_counter()
        remaining = [s.since + limit - now for s in self._slots if (limit := self._limit(s)) is not None]
        return max(0.0, min(remaining)) if remaining else None

    # -- what each kind of worker does ---------------------------------------------------------
    def _can_take_task(self, slot: Slot) -> bool:
        """Whether a free, ready slot may get a task now (Ray first pings an actor that sat idle)."""
        return True

    def _death_cause(self, slot: Slot, message: str) -> str:
        """Whose fault the death of ``slot``'s worker running a task was (``message``: the death's explanation).

        :data:`TASKS_FAULT` (the default: a local worker dies of its task, or of the OOM killer it
        provoked) fails the task; :data:`NOT_THE_TASK` (its node left the cluster) runs it again
        elsewhere; :data:`UNEXPLAINED` (nobody can tell yet) runs it again once, and a task whose
        second worker dies too fails.
        """
        return TASKS_FAULT

    @abc.abstractmethod
    def _new_slot(self) -> Slot:
        """Start a worker (not yet ready) and return its slot."""

    @abc.abstractmethod
    def _send(self, slot: Slot, payloads: list[bytes]) -> bool:
        """Hand a call of pickled tasks (at most ``_max_tasks_per_call``) to the slot's worker; False if it is gone.

        Its ``"result"`` event carries one pickled answer per task, in order.
        """

    @abc.abstractmethod
    def _wait(self, slots: list[Slot], timeout: float | None) -> Any:
        """Wait up to ``timeout`` seconds (None: until something happens) for news of ``slots`` or a wake-up.

        Runs without the pool's lock; what it returns goes to :meth:`_events`, which runs with it.
        """

    @abc.abstractmethod
    def _events(self, waited: Any) -> list[SlotEvent]:
        """The slots' events in what :meth:`_wait` returned (read under the pool's lock)."""

    @abc.abstractmethod
    def _wake(self) -> None:
        """Make a :meth:`_wait` in the dispatcher return now (a new batch, a cancel, close)."""

    @abc.abstractmethod
    def _kill(self, slot: Slot) -> None:
        """Kill the slot's worker at once (any thread)."""

    @abc.abstractmethod
    def _reap(self, slot: Slot) -> None:
        """Release what a killed worker holds (the dispatcher thread, after its wait)."""

    @abc.abstractmethod
    def _shut_down(self) -> None:
        """End every worker and release what the pool holds; ``close`` calls it once."""


def task_kind(fn: Callable[[Any], Any]) -> str:
    """The name of what ``fn`` runs: its module and qualified name, a partial's function and callable arguments."""
    if isinstance(fn, functools.partial):
        return ":".join([task_kind(fn.func)] + [task_kind(arg) for arg in fn.args if callable(arg)])
    return f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', type(fn).__qualname__)}"


def _take(batch: Batch, size: int) -> list[int]:
    """Up to ``size`` queued tasks of ``batch`` for one call; a task that must run alone goes alone."""
    indices = [batch.pending.popleft()]
    if indices[0] in batch.solo:
        return indices
    while len(indices) < size and batch.pending and batch.pending[0] not in batch.solo:
        indices.append(batch.pending.popleft())
    return indices


def _complete(batches: list[Batch]) -> None:
    for batch in batches:
        batch.complete()


def positive_seconds(name: str, value: float | None, *, allow_none: bool) -> float | None:
    """``value`` as a float of seconds > 0 (or None where allowed); ValueError naming ``name`` otherwise."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        allowed = "a positive number of seconds or None" if allow_none else "a positive number of seconds"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return float(value)


def checked_workers(workers: int | None) -> int | None:
    """``workers`` if it is a positive integer or None; ValueError naming ``workers`` otherwise."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive integer or None, got {workers!r}")
    return workers
