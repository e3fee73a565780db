"""Ask/tell optimizers for policy search (numpy only, returns maximized).

Two kinds (:func:`kind`): ``episodic`` optimizers ask for parameter vectors
and are told one return each (:class:`polsearch.optimizers.base.Optimizer`);
``trajectory`` ones (``trpo``, ``vpg``, ``ppo``) ask for rollouts of a stochastic policy and
are told the trajectories, so they are built with a policy.

``make(name, dim, x0, seed, **params)`` builds one; ``describe()`` lists them
with their kind, hyperparameters and defaults; ``names()`` gives the registry
keys, ``episodic_names()`` those of the episodic kind.
"""

from __future__ import annotations

import difflib
import functools
import importlib
import inspect
from typing import Any

import numpy as np

from polsearch.common.docstrings import parameter_docs
from polsearch.common.jsonable import jsonable
from polsearch.common.checks import recorded_rules
from polsearch.optimizers.base import NON_FINITE_POLICY, Optimizer

# name -> "module:Class"; modules are imported on first use.
_REGISTRY: dict[str, str] = {
    "cem": "polsearch.optimizers.cem:CEM",
    "cmaes": "polsearch.optimizers.cmaes:CMAES",
    "rwr": "polsearch.optimizers.rwr:RWR",
    "pi2": "polsearch.optimizers.pi2:PI2",
    "power": "polsearch.optimizers.power:PoWER",
    "fd": "polsearch.optimizers.fd:FiniteDifferences",
    "ars": "polsearch.optimizers.ars:ARS",
    "trpo": "polsearch.optimizers.trpo:TRPO",
    "vpg": "polsearch.optimizers.vpg:VPG",
    "ppo": "polsearch.optimizers.ppo:PPO",
}

EPISODIC = "episodic"
TRAJECTORY = "trajectory"
TRAJECTORY_NON_FINITE = ("a trajectory with a non-finite observation, action or reward is refused (ValueError "
                         "from tell), so a job's iteration with one fails the job with that error")

__all__ = ["Optimizer", "make", "describe", "names", "episodic_names", "kind", "get_class", "NON_FINITE_POLICY",
           "EPISODIC", "TRAJECTORY"]


def names() -> list[str]:
    """Registered algorithm names, in registry order."""
    return list(_REGISTRY)


def kind(name: str) -> str:
    """``"episodic"`` (told one return per candidate) or ``"trajectory"`` (told rollouts); from the class's ``kind``."""
    return getattr(get_class(name), "kind", EPISODIC)


def episodic_names() -> list[str]:
    """Registered names of the episodic optimizers (ask parameter vectors, tell returns)."""
    return [name for name in names() if kind(name) == EPISODIC]


def unknown_name_message(kind: str, name: Any, known: list[str]) -> str:
    """``unknown <kind> 'x'; did you mean 'y'?`` with the list of known names."""
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {kind} {name!r}{hint} (known: {', '.join(known)})"


def get_class(name: str) -> type[Optimizer]:
    """The optimizer class registered as ``name``; ``ValueError`` for unknown names."""
    if name not in _REGISTRY:
        raise ValueError(unknown_name_message("algorithm", name, names()))
    module_name, class_name = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def hyperparameters(cls: type[Optimizer]) -> dict[str, inspect.Parameter]:
    """The keyword-only hyperparameters of an optimizer class (besides dim, x0, seed).

    A constructor that passes ``**kwargs`` on to its base class has the base's too (its own first).
    """
    found: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(vars(klass)["__init__"]).parameters.values()
        found.update({p.name: p for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in found})
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
            break
    return found


def make(name: str, dim: int, x0: Any = None, seed: int = 0, *, policy: Any = None, **params: Any) -> Any:
    """Build the optimizer ``name``; unknown hyperparameters raise ``ValueError`` naming them.

    A trajectory optimizer needs ``policy`` (a ``polsearch.policies.mlp.GaussianPolicy``
    with ``dim`` mean parameters); an episodic one takes none.
    """
    cls = get_class(name)
    allowed = hyperparameters(cls)
    for key in params:
        if key not in allowed:
            raise ValueError(unknown_name_message(f"parameter for {name}:", key, list(allowed)))
    if kind(name) == EPISODIC:
        if policy is not None:
            raise ValueError(f"policy: {name} is episodic (it optimizes a parameter vector) and takes no policy")
        return cls(dim, x0, seed, **params)
    if policy is None:
        raise ValueError(f"policy: {name} learns from trajectories, so it needs a stochastic policy: "
                         f"make({name!r}, dim, policy=policies.mlp.GaussianMLP(...)), or run it as a job on an "
                         f"objective that gives trajectories (gymnasium, helicopter-hover)")
    n_mean = getattr(policy, "n_mean_params", None)
    if isinstance(dim, bool) or not isinstance(dim, int) or dim != n_mean:
        raise ValueError(f"dim must be the policy's number of mean parameters ({n_mean}), got {dim!r}")
    return cls(policy, x0, seed, **params)


@functools.cache
def parameter_rules(name: str) -> dict[str, dict[str, Any]]:
    """``{hyperparameter: JSON schema}`` of what algorithm ``name``'s constructor checks, read off the checks.

    The constructor runs once with its defaults (a 2-D problem; a small MLP
    policy for a trajectory algorithm). A list's per-item check (``x[0]``)
    becomes the list's ``items``; a parameter only checked when it is set
    (a None default) has no rule.
    """
    if kind(name) == TRAJECTORY:
        from polsearch.policies.mlp import GaussianMLP  # here: this registry imports no algorithm's dependencies up front

        policy = GaussianMLP(2, 1, (4,))
        build = lambda: make(name, policy.n_mean_params, None, 0, policy=policy)  # noqa: E731
    else:
        build = lambda: make(name, 2, np.zeros(2), 0)  # noqa: E731
    with recorded_rules() as rules:
        build()
    names = hyperparameters(get_class(name))
    out: dict[str, dict[str, Any]] = {}
    for key, schema in rules.items():
        base, bracket, _ = key.partition("[")
        if base in names:  # not the constructor's own arguments (dim)
            out.setdefault(base, {"type": "array", "items": schema} if bracket else schema)
    return out


def describe() -> list[dict[str, Any]]:
    """Each algorithm with its summary, kind and hyperparameters (default, description, and the rule it is checked by).

    A trajectory optimizer's list ends with its ``policy_parameters``: what a
    job spec sets to choose the policy the job builds for it.
    """
    out = []
    for name in names():
        cls = get_class(name)
        docs, rules = parameter_docs(cls), parameter_rules(name)
        params = [
            {
                "name": pname,
                "default": jsonable(p.default),
                "description": docs.get(pname, ""),
                **({"schema": rules[pname]} if pname in rules else {}),
            }
            for pname, p in hyperparameters(cls).items()
        ]
        params += [{"name": pname, "default": jsonable(default), "description": text}
                   for pname, (default, text) in getattr(cls, "policy_parameters", {}).items()]
        out.append({"name": name, "summary": cls.summary, "kind": kind(name), "parameters": params,
                    "non_finite_returns": NON_FINITE_POLICY if kind(name) == EPISODIC else TRAJECTORY_NON_FINITE})
    return out
