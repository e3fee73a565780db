"""A sweep's decisions from its jobs' results: which configurations start, which go on; pure, so it replays.

Asynchronous successive halving (ASHA; Li et al., "A System for Massively
Parallel Hyperparameter Tuning", 2020) judges each configuration at a rung as
soon as its jobs have reached the rung's budget and promotes it when it is
among the top ``1/eta`` of the configurations judged at that rung so far. Here
a rung judges its entries in the order they entered it (rung 0: the order the
configurations started), each once all the entries before it are judged. A
decision then depends on the values alone, never on which job finished first,
so a sweep makes the same decisions on one worker or a thousand, and after a
``kill -9`` the next :func:`advance` on the stored state makes exactly the
decisions the dead process would have made.

The state is plain JSON (:class:`SweepState`), stored with the sweep and
rewritten in the transaction that carries out the decisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from polsearch import optimizers
from polsearch.service.spec.schema import JobSpec
from polsearch.service.spec.sweep import SweepSpec, configured, decode, grid


@dataclass(frozen=True)
class JobView:
    """What a decision reads of one of the sweep's jobs."""

    job_id: int
    config: int
    seed: int
    state: str
    budget: int | None  # the job's current value of the schedule's resource
    value: float | None  # its last iteration's held-out (or incumbent) value
    can_go_on: bool  # stopped by the resource alone: a larger one runs it further


@dataclass
class Actions:
    """What one :func:`advance` decided: jobs to create ``(config, seed, spec)`` and configurations to continue."""

    create: list[tuple[int, int, dict[str, Any]]] = field(default_factory=list)
    promote: list[tuple[int, int]] = field(default_factory=list)  # (config, the next rung's budget)

    def __bool__(self) -> bool:
        return bool(self.create or self.promote)


@dataclass
class SweepState:
    """A sweep's decisions so far (JSON via :meth:`to_dict` / :meth:`from_dict`).

    configs: each configuration's parameter values (and, for a model searcher, its point ``u`` of the unit cube).
    started: configurations 0 .. started-1 have jobs.
    rungs: per rung, its entries in the order they entered it: ``{"config", "values": per-seed values or None}``
        (``values`` is set when judged; None inside: the configuration failed at that rung).
    judged: per rung, how many of its entries are judged.
    searcher: the model searcher's optimizer state (None for grid and random); told: generations told to it.
    done: every configuration is settled and none is left to try.
    """

    configs: list[dict[str, Any]]
    started: int
    rungs: list[list[dict[str, Any]]]
    judged: list[int]
    searcher: dict[str, Any] | None = None
    told: int = 0
    done: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The stored form."""
        return {"configs": self.configs, "started": self.started, "rungs": self.rungs, "judged": self.judged,
                "searcher": self.searcher, "told": self.told, "done": self.done}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SweepState:
        """Inverse of :meth:`to_dict`."""
        return cls(configs=list(data["configs"]), started=int(data["started"]),
                   rungs=[list(r) for r in data["rungs"]], judged=list(data["judged"]), searcher=data["searcher"],
                   told=int(data["told"]), done=bool(data["done"]))


def initial_state(spec: SweepSpec) -> SweepState:
    """A new sweep's state: every configuration of a grid or random searcher drawn now (a model's come later)."""
    rungs = len(spec.schedule.budgets)
    state = SweepState(configs=[], started=0, rungs=[[] for _ in range(rungs)], judged=[0] * rungs)
    if spec.searcher.name == "grid":
        state.configs = [{"values": values, "u": None} for values in grid(spec.space)]
    elif spec.searcher.name == "random":
        rng = np.random.default_rng([spec.searcher.seed, 7])
        state.configs = [{"values": decode(spec.space, u), "u": None}
                         for u in rng.random((spec.searcher.configurations, len(spec.space)))]
    else:
        state.searcher = _searcher(spec).state_dict()
    return state


def _searcher(spec: SweepSpec, state: dict[str, Any] | None = None) -> Any:
    """The CMA-ES or CEM optimizer over the unit cube that proposes configurations (restored from ``state``)."""
    dim = len(spec.space)
    params: dict[str, Any] = {"bounds": [[0.0] * dim, [1.0] * dim], "sigma0": 0.3}
    if spec.searcher.popsize is not None:
        params["popsize"] = spec.searcher.popsize
    optimizer = optimizers.make(spec.searcher.name, dim, np.full(dim, 0.5), spec.searcher.seed, **params)
    if state is not None:
        optimizer.load_state_dict(state)
    return optimizer


def advance(spec: SweepSpec, state: SweepState, jobs: Sequence[JobView]) -> Actions:
    """Judge what the jobs have reached, promote, tell and ask the searcher, start configurations; in place.

    Idempotent: with no new results it decides nothing.
    """
    budgets, actions = spec.schedule.budgets, Actions()
    by_config: dict[int, list[JobView]] = {}
    for job in jobs:
        by_config.setdefault(job.config, []).append(job)
    for k, budget in enumerate(budgets):
        _judge_rung(spec, state, k, budget, by_config, actions)
    in_flight = _in_flight(state)
    if not in_flight and state.started == len(state.configs):
        _propose(spec, state)
    room = spec.schedule.parallel - len(in_flight)
    while room > 0 and state.started < len(state.configs):
        config = state.started
        for seed in spec.seeds:
            job_spec = configured(spec.base.model_dump(mode="json"), state.configs[config]["values"], seed=seed,
                                  resource=spec.schedule.resource, budget=budgets[0],
                                  name=f"{spec.name[:150]}/{config}/{seed}")
            actions.create.append((config, seed, JobSpec.model_validate(job_spec).model_dump(mode="json")))
        state.rungs[0].append({"config": config, "values": None})
        state.started += 1
        room -= 1
    if not actions and not in_flight and state.started == len(state.configs) == planned(spec, state):
        state.done = True
    return actions


def _judge_rung(spec: SweepSpec, state: SweepState, k: int, budget: int, by_config: dict[int, list[JobView]],
                actions: Actions) -> None:
    """Judge rung ``k``'s entries in order while their jobs are done, promoting the top 1/eta so far."""
    entries, last = state.rungs[k], k == len(state.rungs) - 1
    promoted = set() if last else {e["config"] for e in state.rungs[k + 1]}
    while state.judged[k] < len(entries):
        entry = entries[state.judged[k]]
        values = _rung_values(by_config.get(entry["config"], []), budget, len(spec.seeds))
        if values is False:
            return  # not done yet: the entries after it wait
        entry["values"] = values
        state.judged[k] += 1
        if last:
            continue
        judged = entries[:state.judged[k]]
        ranked = sorted((i for i, e in enumerate(judged) if e["values"] is not None),
                        key=lambda i: (-float(np.mean(judged[i]["values"])), i))
        for i in ranked[:len(judged) // spec.schedule.eta]:
            config = judged[i]["config"]
            if config not in promoted:
                promoted.add(config)
                state.rungs[k + 1].append({"config": config, "values": None})
                actions.promote.append((config, spec.schedule.budgets[k + 1]))


def _rung_values(jobs: list[JobView], budget: int, seeds: int) -> list[float] | None | bool:
    """Per-seed values of a configuration at a rung; None if it failed there; False while a job still runs."""
    if len(jobs) < seeds:  # a job of it was deleted: the configuration cannot be judged
        return None
    values = []
    for job in sorted(jobs, key=lambda j: j.seed):
        if job.state in ("failed", "cancelled"):
            return None
        if job.state != "succeeded" or (job.budget != budget and job.can_go_on):
            return False  # queued, running, or not yet continued to this rung
        if job.value is None or not math.isfinite(job.value):
            return None
        values.append(float(job.value))
    return values


def _in_flight(state: SweepState) -> set[int]:
    """The started configurations not yet judged at the highest rung they entered (one pass over the rungs)."""
    seen: set[int] = set()
    waiting: set[int] = set()
    for k in range(len(state.rungs) - 1, -1, -1):
        for i, entry in enumerate(state.rungs[k]):
            if entry["config"] not in seen:
                seen.add(entry["config"])
                if i >= state.judged[k]:
                    waiting.add(entry["config"])
    return waiting


def planned(spec: SweepSpec, state: SweepState) -> int:
    """How many configurations the sweep will try in all."""
    return len(state.configs) if state.searcher is None else spec.searcher.configurations


def _propose(spec: SweepSpec, state: SweepState) -> None:
    """A model searcher, with every configuration it proposed settled: tell it the last generation's scores, then
    ask the next generation while configurations are left to try."""
    if state.searcher is None:
        return
    generation = state.told
    members = [i for i, c in enumerate(state.configs) if c["generation"] == generation]
    if members:
        if len(members) == state.configs[members[-1]]["asked"]:  # a last generation cut short is not told
            optimizer = _searcher(spec, state.searcher)
            reached = highest_rungs(state)
            optimizer.tell(np.array([state.configs[i]["u"] for i in members]),
                           np.array([score(*reached.get(i, (-1, None))) for i in members]))
            state.searcher = optimizer.state_dict()
        state.told += 1
    room = spec.searcher.configurations - len(state.configs)
    if room > 0:
        optimizer = _searcher(spec, state.searcher)
        points = optimizer.ask()
        state.searcher = optimizer.state_dict()
        state.configs.extend({"values": decode(spec.space, u), "u": [float(x) for x in u], "generation": state.told}
                             for u in points[:room])
        state.configs[-1]["asked"] = len(points)


def highest_rungs(state: SweepState) -> dict[int, tuple[int, list[float] | None]]:
    """Each judged configuration's highest judged rung with its per-seed values there (one pass over the rungs)."""
    reached: dict[int, tuple[int, list[float] | None]] = {}
    for k in range(len(state.rungs) - 1, -1, -1):
        for entry in state.rungs[k][:state.judged[k]]:
            reached.setdefault(entry["config"], (k, entry["values"]))
    return reached


def score(rung: int, values: list[float] | None) -> float:
    """What the searcher is told of a configuration judged at ``rung`` with ``values``: its highest rung first,
    then its value there (higher is better)."""
    if values is None:
        return -1e300
    value = float(np.mean(values))
    return rung * 1e12 + max(-1e11, min(1e11, value))  # a higher rung always ranks above a lower one
