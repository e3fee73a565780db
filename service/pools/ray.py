"""A worker pool of Ray actors: the same outcomes as :class:`polsearch.service.pools.LocalPool`, on a cluster.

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
killer) gives ``"worker process died (...)"`` and is replaced. A task whose
actor died with its node (the node left the cluster) is not the task's fault:
it runs again on another actor, so losing a node changes no result. Right
after a node is killed the cluster may report its actors' deaths before it
has marked the node dead, so a death whose cause nobody can name yet (not
``ray.kill``, not a node Ray lists as dead) runs the task once more on
another actor; a task whose second actor dies too has killed both, and
fails. Neither ``submit`` nor ``map`` raises because of a task.

Each actor call costs a round trip through Ray, so when more tasks are
queued than there are actors and the tasks are short (a few milliseconds to
tens of milliseconds), one call carries several tasks of one batch, which
the actor runs one after another (see
:class:`~polsearch.service.pools.base.DispatchingPool`): each task still has
its own outcome and its own timeout, and a call that hangs or whose actor
dies runs its tasks again one per call, so no outcome depends on which
tasks shared a call.

Tasks and their results travel as the same pickles as in the local pool and
run through the same function (``polsearch.service.pools.worker.run_task``), so for the
same tasks both pools return the same values, bit for bit, as long as the
worker processes import the same code and numerical libraries (see below).

Ray is optional (``pip install polsearch[ray]``); this module imports it only
when a pool is created.

Getting objectives and plugins to the workers
---------------------------------------------
A task is pickled by reference: an actor unpickles ``evaluate_task`` and the
objective object by importing their modules (``polsearch.service.engine.tasks``,
``polsearch.simulators.hover_objective``, a plugin module named in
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
import threading
import time
from typing import Any

from polsearch.service.pools import worker as pool_worker
from polsearch.service.pools.base import (NOT_THE_TASK, TASKS_FAULT, UNEXPLAINED, DispatchingPool, Slot, SlotEvent,
                                          checked_workers)

__all__ = ["RayPool", "RAY_MISSING"]

RAY_MISSING = "the ray backend needs `pip install polsearch[ray]` (Ray is not installed)"

# Longest single wait on the actors: a new batch is dispatched at most this late to an actor that is free
# while others run (ray.wait cannot be woken; 5 ms of waiting costs about 0.1 ms of CPU).
_POLL_S = 0.005
# An actor idle for longer than this is pinged before its next call (one idle for less gets it at once).
_IDLE_CHECK_S = 1.0
# Object store of a local instance started by the pool: results are small, keep it modest.
_LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024
# How much of Ray's explanation of an actor's death goes into the outcome's error.
_MAX_REASON_CHARS = 300
# What Ray's explanation of an actor's death says when its node died, and when ray.kill stopped it.
_NODE_DIED = "its node has died"
_KILLED = "killed by `ray.kill`"


def _import_ray() -> Any:
    """The ``ray`` module, or ImportError with the install hint."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_MISSING) from exc
    return ray


class _Executor:
    """The body of one actor: a long-lived process that runs the pool's tasks one at a time."""

    def ping(self) -> tuple[int, str]:
        """The actor's process id and node id (answers once the actor is up)."""
        import ray

        return os.getpid(), ray.get_runtime_context().get_node_id()

    def run(self, payloads: list[bytes]) -> list[bytes]:
        """Pickled ``(fn, item)`` tasks, one after another -> their pickled ``(ok, value, error, wall_s)``.

        Each task runs as in a local worker, and as it would in a call of its own.
        """
        return [pool_worker.run_task(payload) for payload in payloads]


class _Actor(Slot):
    """One actor handle and the call in flight (a ping or a task; None when idle)."""

    def __init__(self, handle: Any) -> None:
        super().__init__()
        self.handle = handle
        self.node_id: str | None = None
        self.ref: Any = handle.ping.remote()

    def check(self) -> None:
        """Ping an actor that sat idle: one that died meanwhile is found before it gets a task."""
        self.ready, self.ref, self.since = False, self.handle.ping.remote(), time.perf_counter()


class RayPool(DispatchingPool):
    """``workers`` Ray actors, each a long-lived process running one task at a time.

    Same interface and outcomes as :class:`~service.pools.LocalPool` (see the
    module docstring for the cluster set-up). An actor that sat idle for
    more than ``_IDLE_CHECK_S`` is pinged before its next task, so one that
    died meanwhile is replaced without costing a task (one that died in a
    shorter pause is an unexplained death: its task runs again elsewhere). A replacement that cannot be placed (the cluster
    lost the node's CPUs) waits for a free CPU while the other actors go on;
    only when no actor at all has started for ``start_timeout_s`` (three
    times over) does the pool break (its batches raise RuntimeError).

    ``close()`` may be called from another thread while batches run: it
    kills the actors, the unfinished tasks fail with "pool was closed".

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
        tasks_per_call: most tasks one actor call carries when more tasks
            are queued than there are actors and the tasks are short (each
            call costs a round trip through Ray, about a millisecond of the
            driver's CPU, a 20 ms task's twentieth); 1 sends one task per call.
    """

    _noun = "Ray workers"
    _fresh_slots_wait_for_capacity = True

    def __init__(self, workers: int | None = None, *, timeout_s: float | None = None,
                 address: str | None = None, cpus_per_worker: float = 1.0,
                 runtime_env: dict | None = None, start_timeout_s: float = 120.0, tasks_per_call: int = 16) -> None:
        checked_workers(workers)
        if isinstance(tasks_per_call, bool) or not isinstance(tasks_per_call, int) or tasks_per_call < 1:
            raise ValueError(f"tasks_per_call must be a positive integer, got {tasks_per_call!r}")
        self._max_tasks_per_call = tasks_per_call
        super().__init__(timeout_s=timeout_s, start_timeout_s=start_timeout_s)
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
        self._woken = threading.Event()
        self._owns_ray = False
        try:
            self._owns_ray = self._init_ray(workers, address, runtime_env)
            self._actor_class = ray.remote(_Executor).options(
                num_cpus=self._cpus_per_worker, max_restarts=0, max_task_retries=0,
                runtime_env=None if self._owns_ray else runtime_env)
            self._start_slots(workers if workers is not None else self._default_workers())
        except BaseException:
            self.close()
            raise

    @property
    def tasks_per_call(self) -> int:
        """The most tasks one actor call carries."""
        return self._max_tasks_per_call

    @property
    def node_ids(self) -> list[str | None]:
        """Ray node ids of the current actors, one per slot (None while one starts)."""
        return [slot.node_id for slot in self._slots]  # type: ignore[attr-defined]

    @property
    def actors(self) -> list[Any]:
        """Ray actor handles of the current actors, one per slot."""
        return [slot.handle for slot in self._slots]  # type: ignore[attr-defined]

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

    def _start_timeout_message(self) -> str:
        pending = sum(not slot.ready for slot in self._slots)
        return (f"{pending} of {len(self._slots)} Ray workers did not start within {self._start_timeout_s:g} s "
                f"(each needs {self._cpus_per_worker:g} CPUs; the cluster has "
                f"{self._ray.cluster_resources().get('CPU', 0):g})")

    # -- the slot operations ---------------------------------------------------------------------
    def _new_slot(self) -> _Actor:
        return _Actor(self._actor_class.remote())

    def _can_take_task(self, slot: _Actor) -> bool:  # type: ignore[override]
        if not slot.idle or time.perf_counter() - slot.since < _IDLE_CHECK_S:
            return True
        slot.idle = False
        slot.check()
        return False

    def _send(self, slot: _Actor, payloads: list[bytes]) -> bool:  # type: ignore[override]
        slot.ref = slot.handle.run.remote(payloads)
        return True

    def _wait(self, slots: list[_Actor], timeout: float | None) -> Any:  # type: ignore[override]
        calls = {slot.ref: slot for slot in slots if slot.ref is not None and not slot.retired}
        if not calls:
            self._woken.wait(timeout)
            self._woken.clear()
            return {}
        limit = _POLL_S if timeout is None else min(timeout, _POLL_S)
        ready, _ = self._ray.wait(list(calls), num_returns=1, timeout=limit)
        if ready and len(calls) > 1:  # take every answer that is in, not one per wait
            ready, _ = self._ray.wait(list(calls), num_returns=len(calls), timeout=0)
        return {ref: calls[ref] for ref in ready}

    def _events(self, waited: Any) -> list[SlotEvent]:
        ray = self._ray
        current = {ref: slot for ref, slot in waited.items() if not slot.retired and slot.ref is ref}
        try:  # one call for every answer that is in; one at a time only when some actor died
            answers = dict(zip(current, ray.get(list(current))))
        except ray.exceptions.RayError:
            answers = {}
        events: list[SlotEvent] = []
        for ref, slot in current.items():
            slot.ref = None
            try:
                answer = answers[ref] if ref in answers else ray.get(ref)
            except ray.exceptions.RayError as exc:
                events.append((slot, "died", _death_message(exc)))
                continue
            if slot.call is None:  # a ping
                slot.node_id = answer[1]
                events.append((slot, "ready", answer[0]))
            else:
                events.append((slot, "result", answer))
        return events

    def _death_cause(self, slot: _Actor, message: str) -> str:  # type: ignore[override]
        """Its node died (Ray says so, or lists the node dead): not the task; ``ray.kill``: the task's
        (someone meant to stop it); any other death: unexplained, since right after a node is
        killed the cluster may report its actors' deaths before it has marked the node dead."""
        if _NODE_DIED in message:
            return NOT_THE_TASK
        if _KILLED in message:
            return TASKS_FAULT
        if slot.node_id is not None:
            try:
                nodes = self._ray.nodes()
            except Exception:  # noqa: BLE001 - the cluster cannot say
                return UNEXPLAINED
            if any(node.get("NodeID") == slot.node_id and not node.get("Alive", True) for node in nodes):
                return NOT_THE_TASK
        return UNEXPLAINED

    def _wake(self) -> None:
        self._woken.set()

    def _kill(self, slot: _Actor) -> None:  # type: ignore[override]
        try:
            self._ray.kill(slot.handle, no_restart=True)
        except Exception:  # noqa: BLE001 - already dead or Ray gone: nothing left to kill
            pass

    def _reap(self, slot: _Actor) -> None:  # type: ignore[override]
        """Nothing to release: Ray reclaims a killed actor's process."""

    def _shut_down(self) -> None:
        for slot in self._slots:
            self._kill(slot)
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray = False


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
