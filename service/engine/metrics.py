"""What the engine of this process counts for ``GET /metrics`` (prometheus-client's default registry).

Process-local: the figures of a ``polsearch serve`` include its own runner
and ask/tell requests; those of other runners on the same database are
in the job counts the API reads from the database.
"""

from __future__ import annotations

from typing import Any, Callable, Hashable, Iterable

from prometheus_client import Counter, Gauge, Histogram

EVALUATION_SECONDS = Histogram(
    "polsearch_evaluation_seconds", "Wall time of one candidate evaluation on the pool (all its scenarios)",
    buckets=(0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300, 600))
ITERATION_SECONDS = Histogram("polsearch_iteration_seconds", "Wall time of one job iteration",
                              buckets=(0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 300, 600, 3600))
POOL_WORKERS = Gauge("polsearch_pool_workers", "Workers of this process's job pool")
POOL_BUSY = Gauge("polsearch_pool_busy_workers", "Workers of this process's job pool running a task now")
TRIALS_LEASED = Counter("polsearch_trials_leased_total", "Ask/tell trials handed out (a re-issue counts again)")
TRIALS_REISSUED = Counter("polsearch_trials_reissued_total",
                          "Ask/tell trials handed out again because their lease had expired")
TRIALS_TOLD = Counter("polsearch_trials_told_total", "Ask/tell trials told, by outcome", ["outcome"])


class MeteredPool:
    """A worker pool whose batches are counted: its busy workers, each task's wall time."""

    def __init__(self, pool: Any) -> None:
        self.pool = pool
        POOL_WORKERS.set(pool.size)
        POOL_BUSY.set_function(lambda: pool.busy)

    @property
    def size(self) -> int:
        return self.pool.size

    def submit(self, fn: Callable[[Any], Any], items: Iterable[Any], *, owner: Hashable = None,
               on_done: Callable[[Any], None] | None = None) -> Any:
        """``pool.submit``; each task's wall time is observed when the batch completes."""
        def metered(batch: Any) -> None:
            for outcome in batch.outcomes:
                EVALUATION_SECONDS.observe(float(outcome.wall_s or 0.0))
            if on_done is not None:
                on_done(batch)

        return self.pool.submit(fn, items, owner=owner, on_done=metered)

    def cancel(self, batch: Any) -> None:
        """``pool.cancel``."""
        self.pool.cancel(batch)
