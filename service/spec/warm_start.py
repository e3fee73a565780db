"""``init.from_job``: a job spec that starts from another job's best, resolved once, when it is submitted.

What the new job takes is written into its spec (``x0``, and for a trajectory
source ``init.policy``: the policy's noise and observation normalization), so
the job rebuilds and resumes the same whatever later happens to its source.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from polsearch.service.spec.schema import InitSpec, JobSpec, SpecError, WarmPolicySpec


@dataclass(frozen=True)
class SourceBest:
    """What a warm start reads of its source job: the best, its metadata and how many steps it learned from."""

    job_id: int
    params: list[float] | None
    iteration: int | None
    metadata: dict[str, Any] | None
    timesteps: int


def warm_started(spec: JobSpec, source: SourceBest) -> JobSpec:
    """``spec`` with ``x0`` = the source's best and ``init`` filled in; :class:`SpecError` naming the field."""
    if spec.init is None:
        return spec
    if spec.x0 is not None:
        raise SpecError(("x0",), "give x0 or init.from_job, not both")
    if source.params is None:
        raise SpecError(("init", "from_job"), f"job {source.job_id} has no best yet")
    init = InitSpec(from_job=source.job_id, best_iteration=source.iteration, policy=_policy(source))
    return spec.model_copy(update={"x0": [float(v) for v in source.params], "init": init})


def _policy(source: SourceBest) -> WarmPolicySpec | None:
    """The noise and normalization of a trajectory job's best (None for an episodic source)."""
    metadata = source.metadata or {}
    if metadata.get("log_std") is None:
        return None
    normalized = metadata.get("obs_mean") is not None and metadata.get("obs_std") is not None
    return WarmPolicySpec(log_std=metadata["log_std"],
                          obs_mean=metadata["obs_mean"] if normalized else None,
                          obs_std=metadata["obs_std"] if normalized else None,
                          obs_count=max(2, int(source.timesteps)) if normalized else None)
