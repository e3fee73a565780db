"""A worker pool of Ray actors: the same outcomes as :class:`service.pools.LocalPool`, on a cluster.

:class:`RayPool` keeps one long-lived Ray actor per worker (by default one
per CPU of the cluster). Each actor is a Python process that runs one task at
a time and lives until it is replaced or the pool closes, so the module-level
caches of the objectives (built JSBSim or MuJoCo environments, trims) survive
from one ``map`` to the next, exactly as in the local pool. A new task goes to
whichever actor is idle (work stealing); outcomes come back in the order of
the items, with the local pool's semantics and error strings: an exception is
a failed outcome ``"Type: message (at file:line in function)"``; a task over
``timeout_s`` is ``"timed out after X s"`` and its actor is killed and
replaced; an actor that dies (``ray.kill``, ``os._exit``, a segfault, the OOM
killer, a lost node) gives ``"worker process died (...)"`` and is replaced.
``map`` never raises because of a task.

Tasks and their results travel as the same pickles as in the local pool and
run through the same function (``service.pools.worker.run_task``), so for the
same tasks both pools return the same values, bit for bit, as long as the
worker processes import the same code and numerical libraries (see below).

Ray is optional (``pip install polsearch[ray]``); this module imports it only
when a pool is created.

Getting objectives and plugins to the workers
---------------------------------------------
A task is pickled by reference: an actor unpickles ``evaluate_task`` and the
objective object by importing their modules (``service.engine.tasks``,
``simulators.hover_objective``, a plugin module named in
``POLSEARCH_PLUGINS``, ...). Every module a task needs must therefore be
importable inside each Ray worker process, on every node:

1. Install the same polsearch (and every plugin package, JSBSim, MuJoCo) on
   every node, in the Python environment the Ray nodes run with; the same
   versions as on the machine that runs ``polsearch serve`` / ``worker``.
   This is the usual way for a fixed cluster and the only one that needs no
   upload per job.
2. Or let Ray ship the code: ``RayPool(runtime_env={"py_modules": [...]})``
   uploads local package directories (or wheels) to every worker of the
   job, and ``{"pip": ["my-plugin==1.2"]}`` installs packages into a per-job
   environment on each node (slow the first time; raise ``start_timeout_s``).
   Environment variables a plugin reads go in ``{"env_vars": {...}}``. The
   pool passes ``runtime_env`` to ``ray.init`` (Ray uploads local
   directories only at that level), so it takes effect when the pool is what
   initializes Ray in the process, as in ``polsearch serve`` / ``worker``.

A local Ray instance started by the pool runs on this machine and sees its
installed packages; the driver's current directory and script directory are
on the workers' ``sys.path`` as well, but other entries added to ``sys.path``
at run time are not.

Bit-identical results need identical numerics in both kinds of workers: Ray
sets ``OMP_NUM_THREADS`` to the CPUs of an actor (1) unless it is already set,
whereas local workers inherit this process's value. The built-in objectives
do not use multithreaded BLAS at their sizes; for a plugin that does, set
``OMP_NUM_THREADS`` in the environment of both (or in ``env_vars``).

Running on a cluster
--------------------
Start a head node and join the others to it (same Python environment on all)::

    ray start --head --port=6379 --num-cpus=16      # on the head node
    ray start --address=HEAD_IP:6379                # on every other node

then point polsearch at it: ``polsearch serve --backend ray --ray-address
HEAD_IP:6379`` (API, runner and pool) or ``polsearch worker --backend ray
--ray-address HEAD_IP:6379`` (runner and pool), on a machine that is part of
the cluster or can reach it; ``auto`` finds a cluster started on this machine.
``--workers N`` caps the actors (default: one per CPU of the cluster). Without
``--ray-address`` (and without ``$RAY_ADDRESS``) the pool starts a private
local Ray instance with one CPU per worker and stops it on close.
"""

from __future__ import annotations

import logging
import math
import os
import pickle
import threading
import time
from collections import deque
from typing import Any, Callable, Iterable

from service.pools import worker as pool_worker
from service.pools.base import DispatchingPool, PoolClosed, TaskOutcome, failed_outcome, positive_seconds

__all__ = ["RayPool", "RAY_MISSING"]

RAY_MISSING = "the ray backend needs `pip install polsearch[ray]` (Ray is not installed)"

# Fresh actors that fail to start this many times in a row mean they cannot start at all.
_MAX_START_FAILURES = 3
# Longest single wait inside map, so that a close() from another thread is seen promptly.
_POLL_S = 0.5
# Object store of a local instance started by the pool: results are small, keep it modest.
_LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024
# How much of Ray's explanation of an actor's death goes into the outcome's error.
_MAX_REASON_CHARS = 300


def _import_ray() -> Any:
    """The ``ray`` module, or ImportError with the install hint."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_MISSING) from exc
    return ray


class _Executor:
    """The body of one actor: a long-lived process that runs the pool's tasks one at a time."""

    def ping(self) -> int:
        """The actor's process id (answers once the actor is up)."""
        return os.getpid()

    def run(self, payload: bytes) -> bytes:
        """One pickled ``(fn, item)`` -> pickled ``(ok, value, error, wall_s)``, as in a local worker."""
        return pool_worker.run_task(payload)


class _Slot:
    """One actor handle and what it is doing: answering a ping, idle, or running a task."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle
        self.pid: int | None = None
        self.fresh = True  # until the first ping answers: failures until then count as start failures
        self.ref: Any = handle.ping.remote()  # the ping or the task in flight, None when idle
        self.task: int | None = None  # index into the current batch while a task is out
        self.since = time.perf_counter()  # when the ping or the task was sent

    def check(self) -> None:
        """Send a ping: an idle actor that died since the last batch is found before it gets a task."""
        self.ref, self.since = self.handle.ping.remote(), time.perf_counter()


class RayPool(DispatchingPool):
    """``workers`` Ray actors, each a long-lived process running one task at a time.

    Same interface and outcomes as :class:`~service.pools.LocalPool` (see the
    module docstring for the cluster set-up). Before each batch every actor is
    pinged, so one that died while idle is replaced without costing a task.
    A replacement that cannot be placed (the cluster lost the node's CPUs)
    waits for a free CPU while the other actors go on; only when no actor at
    all has started for ``start_timeout_s`` (three times over) does ``map``
    raise RuntimeError.

    ``map`` is serialized: concurrent calls run one after the other.
    ``close()`` may be called from another thread during a ``map``: it kills
    the actors, the unfinished tasks fail with "pool was closed".

    Parameters:
        workers: number of actors (default: as many as the cluster's CPUs
            hold, ``os.cpu_count()`` CPUs for a local instance).
        timeout_s: per-task limit in seconds from the moment the task is sent
            to its actor; a task over it has its actor killed and replaced.
            None means no limit.
        address: Ray cluster to connect to (``"HOST:6379"``, ``"auto"``,
            ``"ray://HOST:10001"``); None uses ``$RAY_ADDRESS`` if set, else
            starts a local instance that this pool stops on close. A Ray
            already initialized in this process is used as it is.
        cpus_per_worker: Ray CPUs each actor reserves (1: one actor per CPU;
            a whole number for a multithreaded simulator, a fraction in (0, 1)
            to run several actors per CPU).
            Actors the cluster has no CPUs left for never start.
        runtime_env: Ray runtime environment of the actors, e.g.
            ``{"py_modules": ["/path/to/my_plugin"], "env_vars": {...}}``; it
            becomes the job's environment when this pool initializes Ray. With
            a Ray already initialized it applies to the actors only, and Ray
            then accepts no local directories in it (only remote URIs).
        start_timeout_s: how long the actors may take to start (including
            building a runtime environment); the constructor raises
            RuntimeError if they take longer.
    """

    def __init__(self, workers: int | None = None, *, timeout_s: float | None = None,
                 address: str | None = None, cpus_per_worker: float = 1.0,
                 runtime_env: dict | None = None, start_timeout_s: float = 120.0) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ValueError(f"workers must be a positive integer or None, got {workers!r}")
        self._timeout_s = positive_seconds("timeout_s", timeout_s, allow_none=True)
        self._start_timeout_s = positive_seconds("start_timeout_s", start_timeout_s, allow_none=False)
        if isinstance(cpus_per_worker, bool) or not isinstance(cpus_per_worker, (int, float)) \
                or not math.isfinite(cpus_per_worker) or cpus_per_worker <= 0 \
                or (cpus_per_worker > 1 and not float(cpus_per_worker).is_integer()):
            raise ValueError(f"cpus_per_worker must be a fraction in (0, 1] or a whole number, "
                             f"got {cpus_per_worker!r}")
        self._cpus_per_worker = float(cpus_per_worker)
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(f"address must be a Ray cluster address or None, got {address!r}")
        if runtime_env is not None and not isinstance(runtime_env, dict):
            raise ValueError(f"runtime_env must be a dict or None, got {type(runtime_env).__name__}")
        ray = self._ray = _import_ray()
        self._map_lock = threading.Lock()
        self._slots_lock = threading.Lock()  # guards _slots and _closed
        self._closed = False
        self._cancelled = threading.Event()
        self._start_failures = 0
        self._slots: list[_Slot] = []
        self._owns_ray = False
        try:
            self._owns_ray = self._init_ray(workers, address, runtime_env)
            self._actor_class = ray.remote(_Executor).options(
                num_cpus=self._cpus_per_worker, max_restarts=0, max_task_retries=0,
                runtime_env=None if self._owns_ray else runtime_env)
            count = workers if workers is not None else self._default_workers()
            self._slots = [self._new_slot() for _ in range(count)]
            self._await_ready()
        except BaseException:
            self.close()
            raise

    @property
    def size(self) -> int:
        return len(self._slots)

    @property
    def pids(self) -> list[int | None]:
        """Process ids of the current actors, one per slot (None while one starts)."""
        return [slot.pid for slot in self._slots]

    @property
    def actors(self) -> list[Any]:
        """Ray actor handles of the current actors, one per slot."""
        return [slot.handle for slot in self._slots]

    def _revive(self) -> None:
        for slot in self._slots:
            if slot.ref is None:
                slot.check()

    def _busy(self) -> bool:
        return any(slot.task is not None for slot in self._slots)

    def _shut_down(self) -> None:
        self._kill_all()
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray = False

    # -- internals ---------------------------------------------------------

    def _init_ray(self, workers: int | None, address: str | None, runtime_env: dict | None) -> bool:
        """Connect to or start Ray; True if this pool did (and so shuts it down on close)."""
        ray = self._ray
        if ray.is_initialized():
            return False
        address = address or os.environ.get("RAY_ADDRESS") or None
        common = dict(log_to_driver=False, logging_level=logging.WARNING, runtime_env=runtime_env)
        if address is None:
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            cpus = math.ceil(workers * self._cpus_per_worker) if workers else os.cpu_count() or 1
            ray.init(address="local", num_cpus=cpus, include_dashboard=False,
                     object_store_memory=_LOCAL_OBJECT_STORE_BYTES, **common)
        else:
            ray.init(address=address, **common)
        return True

    def _default_workers(self) -> int:
        """As many actors as the cluster's CPUs hold."""
        count = int(self._ray.cluster_resources().get("CPU", 0) // self._cpus_per_worker)
        if count < 1:
            raise RuntimeError(f"the Ray cluster has too few CPUs for a worker of {self._cpus_per_worker:g} CPUs")
        return count

    def _new_slot(self) -> _Slot:
        return _Slot(self._actor_class.remote())

    def _dispatch(self, fn: Callable[[Any], Any], items: list[Any], queue: deque[int],
                  outcomes: list[TaskOutcome | None]) -> None:
        """Hand the next queued tasks to the idle actors."""
        for slot in self._slots:
            while queue and slot.ref is None:
                index = queue.popleft()
                try:
                    payload = pickle.dumps((fn, items[index]))
                except Exception as exc:  # noqa: BLE001 - an unpicklable task is its own failure
                    outcomes[index] = failed_outcome(f"task could not be pickled: {pool_worker.describe_exception(exc)}")
                    continue
                slot.ref, slot.task, slot.since = slot.handle.run.remote(payload), index, time.perf_counter()

    def _collect(self, outcomes: list[TaskOutcome | None]) -> None:
        """Wait for the next answer or deadline and act on it."""
        waiting = {slot.ref: index for index, slot in enumerate(self._slots) if slot.ref is not None}
        if not waiting:
            return
        refs = list(waiting)
        timeout = self._wait_s(self._slots[index] for index in waiting.values())
        ready, _ = self._ray.wait(refs, num_returns=1, timeout=timeout)
        if ready and len(refs) > 1:  # take every answer that is in, not one per wait
            ready, _ = self._ray.wait(refs, num_returns=len(refs), timeout=0)
        if self._closed:
            raise PoolClosed
        for ref in ready:
            self._answer(waiting[ref], outcomes)
        now = time.perf_counter()
        for index, slot in enumerate(self._slots):
            limit = self._limit(slot)
            if slot.ref is None or limit is None or now - slot.since < limit:
                continue
            if slot.task is not None:
                outcomes[slot.task] = failed_outcome(f"timed out after {self._timeout_s:g} s", now - slot.since, slot.pid)
            elif slot.fresh and any(not other.fresh for other in self._slots):
                # Most likely waiting for a CPU the cluster lost: the others go on, it starts when one frees.
                slot.since = now
                continue
            elif slot.fresh:
                self._count_start_failure(f"no Ray worker started within {self._start_timeout_s:g} s")
            self._replace(index)

    def _answer(self, index: int, outcomes: list[TaskOutcome | None]) -> None:
        """The ping or task of slot ``index`` has an answer (or the actor is dead)."""
        ray = self._ray
        slot = self._slots[index]
        try:
            answer = ray.get(slot.ref)
        except ray.exceptions.RayError as exc:
            message = _death_message(exc)
            if slot.task is not None:
                outcomes[slot.task] = failed_outcome(message, time.perf_counter() - slot.since, slot.pid)
            elif slot.fresh:
                self._count_start_failure(message)
            self._replace(index)
            return
        if slot.task is None:
            slot.pid, slot.ref = answer, None
            if slot.fresh:
                slot.fresh, self._start_failures = False, 0
            return
        try:
            ok, value, error, wall_s = pickle.loads(answer)
            outcome = TaskOutcome(ok, value, error, wall_s, slot.pid)
        except Exception as exc:  # noqa: BLE001 - e.g. the value's class is unknown here
            outcome = failed_outcome(f"result could not be unpickled: {pool_worker.describe_exception(exc)}",
                              time.perf_counter() - slot.since, slot.pid)
        outcomes[slot.task] = outcome
        slot.ref = slot.task = None

    def _count_start_failure(self, message: str) -> None:
        self._start_failures += 1
        if self._start_failures >= _MAX_START_FAILURES:
            raise RuntimeError(f"Ray workers keep failing to start; last: {message}")

    def _replace(self, index: int) -> None:
        """Kill the actor in slot ``index`` and start a fresh one there."""
        with self._slots_lock:
            if self._closed:
                raise PoolClosed
            self._kill(self._slots[index].handle)
            self._slots[index] = self._new_slot()

    def _kill(self, handle: Any) -> None:
        try:
            self._ray.kill(handle, no_restart=True)
        except Exception:  # noqa: BLE001 - already dead or Ray gone: nothing left to kill
            pass

    def _kill_all(self) -> None:
        with self._slots_lock:
            for slot in self._slots:
                self._kill(slot.handle)

    def _limit(self, slot: _Slot) -> float | None:
        return self._timeout_s if slot.task is not None else self._start_timeout_s

    def _wait_s(self, slots: Iterable[_Slot]) -> float:
        now = time.perf_counter()
        remaining = [s.since + limit - now for s in slots if (limit := self._limit(s)) is not None]
        return max(0.0, min([_POLL_S, *remaining]))

    def _after_map(self) -> None:
        """Leave no task running: after an interruption, busy actors are replaced."""
        for index, slot in enumerate(self._slots):
            if slot.task is not None:
                try:
                    self._replace(index)
                except PoolClosed:
                    return

    def _await_ready(self) -> None:
        """Wait until every fresh actor has answered its first ping."""
        deadline = time.perf_counter() + self._start_timeout_s
        while any(slot.fresh for slot in self._slots):
            pending = {slot.ref: index for index, slot in enumerate(self._slots) if slot.fresh}
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                raise RuntimeError(
                    f"{len(pending)} of {len(self._slots)} Ray workers did not start within "
                    f"{self._start_timeout_s:g} s (each needs {self._cpus_per_worker:g} CPUs; the cluster has "
                    f"{self._ray.cluster_resources().get('CPU', 0):g})")
            ready, _ = self._ray.wait(list(pending), num_returns=1, timeout=remaining)
            for ref in ready:
                self._answer(pending[ref], [])


def _death_message(exc: Exception) -> str:
    """``"worker process died (...)"`` with Ray's reason, in one line."""
    text = " ".join(str(getattr(exc, "error_msg", None) or exc).split())
    marker = "The actor is dead because "
    if marker in text:
        text = text.split(marker, 1)[1]
    text = text.split(" Some common causes", 1)[0].rstrip(". ")
    if len(text) > _MAX_REASON_CHARS:
        text = text[:_MAX_REASON_CHARS - 3] + "..."
    return f"worker process died (Ray {type(exc).__name__}: {text})"
