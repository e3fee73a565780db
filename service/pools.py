"""Choose a worker pool by backend name: ``local`` (processes on this machine) or ``ray`` (Ray actors)."""

from __future__ import annotations

from service.pool import LocalPool, WorkerPool

BACKENDS = ("local", "ray")


def make_pool(backend: str, workers: int | None, *, timeout_s: float | None = None,
              ray_address: str | None = None) -> WorkerPool:
    """A started pool of ``backend`` with ``workers`` workers (None: one per CPU).

    timeout_s: per-task limit in seconds (None: no limit).
    ray_address: Ray cluster to connect to (``ray`` only; None: ``$RAY_ADDRESS``
        or a local Ray instance).

    Raises ValueError for an unknown backend, a ``ray_address`` without the
    ray backend, or the ray backend without Ray installed.
    """
    if backend == "local":
        if ray_address is not None:
            raise ValueError(f"ray_address needs backend 'ray', got backend {backend!r}")
        return LocalPool(workers, timeout_s=timeout_s)
    if backend == "ray":
        from service.ray_pool import RayPool
        try:
            return RayPool(workers, timeout_s=timeout_s, address=ray_address)
        except ImportError as exc:
            raise ValueError(f"backend 'ray': {exc}") from None
    raise ValueError(f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
