"""Worker pools (``base``: the interface; ``local``: processes; ``ray``: Ray actors) and choosing one by backend name."""

from __future__ import annotations

from typing import TYPE_CHECKING

from polsearch.service.pools.base import DispatchingPool, SerialPool, TaskOutcome, WorkerPool
from polsearch.service.pools.local import LocalPool

if TYPE_CHECKING:  # the settings (pydantic) stay out of a spawned worker, which imports this package
    from polsearch.service.config import Settings

__all__ = ["BACKENDS", "DispatchingPool", "LocalPool", "SerialPool", "TaskOutcome", "WorkerPool", "make_pool",
           "service_pool"]

BACKENDS = ("local", "ray")


def make_pool(backend: str, workers: int | None, *, timeout_s: float | None = None,
              ray_address: str | None = None, ray_runtime_env: dict | None = None,
              ray_tasks_per_call: int | None = None) -> WorkerPool:
    """A started pool of ``backend`` with ``workers`` workers (None: one per CPU).

    timeout_s: per-task limit in seconds (None: no limit).
    ray_address: Ray cluster to connect to (``ray`` only; None: ``$RAY_ADDRESS``
        or a local Ray instance).
    ray_runtime_env: Ray runtime environment of the workers (``ray`` only), e.g.
        ``{"py_modules": ["/path/to/plugin"]}``; see ``docs/ray.md``.
    ray_tasks_per_call: most tasks one actor call carries (``ray`` only; None: RayPool's default).

    Raises ValueError for an unknown backend, a Ray option without the ray
    backend, or the ray backend without Ray installed.
    """
    if backend == "local":
        for name, value in (("ray_address", ray_address), ("ray_runtime_env", ray_runtime_env),
                            ("ray_tasks_per_call", ray_tasks_per_call)):
            if value is not None:
                raise ValueError(f"{name} needs backend 'ray', got backend {backend!r}")
        return LocalPool(workers, timeout_s=timeout_s)
    if backend == "ray":
        from polsearch.service.pools.ray import RayPool
        try:
            extra = {} if ray_tasks_per_call is None else {"tasks_per_call": ray_tasks_per_call}
            return RayPool(workers, timeout_s=timeout_s, address=ray_address, runtime_env=ray_runtime_env, **extra)
        except ImportError as exc:
            raise ValueError(f"backend 'ray': {exc}") from None
    raise ValueError(f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")


def service_pool(settings: Settings, backend: str, workers: int | None, *,
                 ray_address: str | None = None) -> WorkerPool:
    """The pool of ``polsearch serve`` or ``worker``: ``backend`` with the operator's settings.

    ``workers`` None means ``settings.workers`` (itself None: one per CPU); the
    per-evaluation timeout and, on Ray, the runtime environment and tasks per call come from the settings.
    """
    on_ray = backend == "ray"
    return make_pool(backend, workers if workers is not None else settings.workers,
                     timeout_s=settings.eval_timeout_s, ray_address=ray_address,
                     ray_runtime_env=settings.ray_runtime_env if on_ray else None,
                     ray_tasks_per_call=settings.ray_tasks_per_call if on_ray else None)
