"""The sweep spec: tune a job's own settings (``algorithm.params``, ``objective.params``) with early stopping.

A sweep runs one ordinary job per (configuration, seed). A configuration is
the base job spec with some of its parameters set from the search space; its
jobs start at the smallest rung's budget and, when successive halving
promotes the configuration, go on (``POST /v1/jobs/{id}/continue``) to the
next rung's. Every configuration runs on the same seeds, so their jobs see
the same training and held-out scenarios: comparisons are paired.

The search space is encoded in the unit cube, one coordinate per parameter
(:func:`decode`), so the service's own optimizers (CMA-ES, CEM) can search
it as they search any box.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from polsearch.service.config import Settings
from polsearch.service.spec.build import build
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.spec.schema import NAME_MAX_LENGTH, SEED_MAX, JobSpec, SpecError, Strict

MAX_PARAMETERS = 20
MAX_CONFIGURATIONS = 1000
MAX_SEEDS = 20
MAX_CHOICES = 100
MAX_RUNGS = 10
# The parts of a job spec a sweep may set: an algorithm's or an objective's own parameters.
SEARCHABLE = ("algorithm.params.", "objective.params.")
SEARCHERS = ("grid", "random", "cmaes", "cem")
RESOURCES = ("max_evaluations", "max_iterations", "max_timesteps")


class _Range(Strict):
    """What a float and an int range share: ``low < high``, and ``low > 0`` on a log scale."""

    @model_validator(mode="after")
    def _ordered(self) -> _Range:
        if not self.low < self.high:
            raise ValueError("low must be below high")
        if self.log and self.low <= 0:
            raise ValueError("a log scale needs low > 0")
        return self


class FloatRange(_Range):
    """A number in ``[low, high]``, on a linear or a log scale; ``steps`` grid points for the grid searcher."""

    type: Literal["float"]
    low: float
    high: float
    log: bool = False
    steps: int = Field(5, ge=2, le=MAX_CHOICES, description="grid points (grid searcher only)")


class IntRange(_Range):
    """An integer in ``[low, high]``, on a linear or a log scale; ``steps`` grid points for the grid searcher."""

    type: Literal["int"]
    low: int = Field(ge=-10**12, le=10**12)
    high: int = Field(ge=-10**12, le=10**12)
    log: bool = False
    steps: int = Field(5, ge=2, le=MAX_CHOICES, description="grid points at most (grid searcher only)")


class Choice(Strict):
    """One of a list of JSON values."""

    type: Literal["choice"]
    values: list[Any] = Field(min_length=1, max_length=MAX_CHOICES)


Dimension = Annotated[FloatRange | IntRange | Choice, Field(discriminator="type")]


class SearcherSpec(Strict):
    """How configurations are proposed: a grid, random draws, or CMA-ES / CEM over the encoded space."""

    name: Literal["grid", "random", "cmaes", "cem"] = "random"
    configurations: int = Field(16, ge=1, le=MAX_CONFIGURATIONS,
                                description="configurations to try (the grid: at most this many of its points)")
    popsize: int | None = Field(None, ge=2, le=100, description="cmaes/cem: configurations per generation "
                                                                "(default: the optimizer's for the dimension)")
    seed: int = Field(0, ge=0, le=SEED_MAX, description="seed of the searcher's draws")


class ScheduleSpec(Strict):
    """Successive halving: rungs at ``min_budget * eta**k`` of ``resource`` up to ``max_budget``."""

    resource: Literal["max_evaluations", "max_iterations", "max_timesteps"] = "max_evaluations"
    min_budget: int = Field(ge=1, le=10**15)
    max_budget: int = Field(ge=1, le=10**15)
    eta: int = Field(3, ge=2, le=10, description="the top 1/eta of each rung is promoted")
    parallel: int = Field(8, ge=1, le=1000, description="configurations in flight at once")

    @model_validator(mode="after")
    def _ordered(self) -> ScheduleSpec:
        if self.max_budget < self.min_budget:
            raise ValueError("max_budget must be at least min_budget")
        if len(self.budgets) > MAX_RUNGS:
            raise ValueError(f"at most {MAX_RUNGS} rungs: raise eta or min_budget")
        return self

    @property
    def budgets(self) -> list[int]:
        """The rungs' budgets: ``min_budget * eta**k`` below ``max_budget``, then ``max_budget``."""
        budgets, budget = [], self.min_budget
        while budget < self.max_budget and len(budgets) <= MAX_RUNGS:
            budgets.append(budget)
            budget *= self.eta
        return budgets + [self.max_budget]


class SweepSpec(Strict):
    """A sweep as submitted to ``POST /v1/sweeps`` (and ``polsearch sweep``)."""

    name: str = Field(min_length=1, max_length=NAME_MAX_LENGTH)
    base: JobSpec = Field(description="the job every configuration starts from; its seed is replaced by each of "
                                      "seeds and its budget's resource by each rung's")
    space: dict[str, Dimension] = Field(min_length=1, max_length=MAX_PARAMETERS,
                                        description="dotted paths under algorithm.params or objective.params")
    seeds: list[Annotated[int, Field(ge=0, le=SEED_MAX)]] = Field([0], min_length=1, max_length=MAX_SEEDS)
    searcher: SearcherSpec = Field(default_factory=SearcherSpec)
    schedule: ScheduleSpec
    bootstrap_seed: int = Field(0, ge=0, le=SEED_MAX, description="seed of the leaderboard's bootstrap intervals")

    @model_validator(mode="after")
    def _paths(self) -> SweepSpec:
        for path in self.space:
            if not path.startswith(SEARCHABLE) or not path.split(".", 2)[2] or "." in path.split(".", 2)[2]:
                raise ValueError(f"space: {path!r} must be algorithm.params.NAME or objective.params.NAME")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError("seeds must be distinct")
        return self

    @property
    def measured_on(self) -> str:
        """What a rung compares: ``validation`` (held-out) when the base has held-out scenarios, else ``incumbent``."""
        return "validation" if self.base.pegasus.validation > 0 else "incumbent"


def decode(space: dict[str, Any], u: Any) -> dict[str, Any]:
    """The parameter values at the point ``u`` of the unit cube (one coordinate per dimension, clipped to [0, 1])."""
    values = {}
    for (path, dim), x in zip(space.items(), np.clip(np.asarray(u, dtype=float), 0.0, 1.0)):
        if dim.type == "choice":
            values[path] = dim.values[min(int(x * len(dim.values)), len(dim.values) - 1)]
            continue
        if dim.log:
            value = math.exp(math.log(dim.low) + float(x) * (math.log(dim.high) - math.log(dim.low)))
        else:
            value = dim.low + float(x) * (dim.high - dim.low)
        values[path] = min(max(int(round(value)), dim.low), dim.high) if dim.type == "int" else \
            min(max(value, dim.low), dim.high)
    return values


def grid(space: dict[str, Any]) -> list[dict[str, Any]]:
    """Every point of the grid (choices: each value; ranges: ``steps`` points, ends included), first key slowest."""
    axes = []
    for dim in space.values():
        if dim.type == "choice":
            axes.append([(i + 0.5) / len(dim.values) for i in range(len(dim.values))])
        else:
            axes.append(list(np.linspace(0.0, 1.0, dim.steps)))
    points, seen = [], set()
    for u in itertools.product(*axes):
        values = decode(space, u)
        key = repr(sorted(values.items()))
        if key not in seen:  # an integer range with more steps than integers gives each integer once
            seen.add(key)
            points.append(values)
    return points


def configured(base: dict[str, Any], values: dict[str, Any], *, seed: int, resource: str, budget: int,
               name: str) -> dict[str, Any]:
    """The job spec of one configuration on one seed at one rung's budget (a plain dict, as stored)."""
    spec = {**base, "name": name, "seed": seed,
            "algorithm": {**base["algorithm"], "params": dict(base["algorithm"]["params"])},
            "objective": {**base["objective"], "params": dict(base["objective"]["params"])},
            "budget": {**base["budget"], resource: budget}}
    for path, value in values.items():
        section, _, key = path.split(".", 2)
        spec[section]["params"][key] = value
    return spec


def check_sweep(sweep: SweepSpec, registry: ObjectiveRegistry, settings: Settings) -> None:
    """Caps and the first configuration's job built as the runner will; :class:`SpecError` naming the field."""
    if sweep.base.objective.name == "external":
        raise SpecError(("base", "objective", "name"), "an ask/tell job is driven by its client, not by a sweep")
    if sweep.base.init is not None:
        raise SpecError(("base", "init"), "a sweep's jobs start from the base spec itself")
    if sweep.base.x0 is not None and any(path.startswith("objective.") for path in sweep.space):
        raise SpecError(("base", "x0"), "an objective parameter may change the dimension: leave x0 out")
    points = grid(sweep.space) if sweep.searcher.name == "grid" else [decode(sweep.space, [0.5] * len(sweep.space))]
    if sweep.searcher.name == "grid" and len(points) > sweep.searcher.configurations:
        raise SpecError(("searcher", "configurations"),
                        f"the grid has {len(points)} points; raise configurations or use fewer steps")
    jobs = sweep.searcher.configurations * len(sweep.seeds)
    total = jobs * sweep.schedule.max_budget
    if sweep.schedule.resource in ("max_evaluations", "max_iterations") and \
            sweep.schedule.max_budget > settings.max_evaluations:
        raise SpecError(("schedule", "max_budget"), f"must be at most {settings.max_evaluations} (the stored-rows cap)")
    if jobs > settings.max_sweep_jobs:
        raise SpecError(("searcher", "configurations"), f"configurations x seeds = {jobs} jobs; at most "
                                                        f"{settings.max_sweep_jobs} (POLSEARCH_MAX_SWEEP_JOBS)")
    if total > settings.max_sweep_budget:
        raise SpecError(("schedule", "max_budget"), f"configurations x seeds x max_budget = {total}; at most "
                                                    f"{settings.max_sweep_budget} (POLSEARCH_MAX_SWEEP_BUDGET)")
    first = points[0]
    spec = configured(sweep.base.model_dump(mode="json"), first, seed=sweep.seeds[0],
                      resource=sweep.schedule.resource, budget=sweep.schedule.budgets[0], name=sweep.name)
    try:
        build(JobSpec.model_validate(spec), registry, settings)
    except SpecError as exc:
        raise SpecError(("base", *exc.loc), exc.message) from None
    except ValueError as exc:
        raise SpecError(("space",), f"the configuration {first} is not a valid job: {exc}") from None
