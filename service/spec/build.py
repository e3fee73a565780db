"""Building a job spec: the objective, the optimizer (episodic or trajectory) and the operator's caps.

:func:`build` does what only building can check: it builds the objective and
the optimizer exactly as the runner will, so an unknown parameter, a wrong
``x0`` dimension or an absurd population is refused at submission with a
:class:`~service.spec.schema.SpecError` that names the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from polsearch import optimizers
from polsearch.optimizers.base import Optimizer
from polsearch.optimizers.scaled import scaled
from polsearch.service.config import Settings
from polsearch.service.spec.registry import ObjectiveRegistry, ParameterError
from polsearch.service.spec.schema import AggregateSpec, JobSpec, ObjectiveSpec, SpecError
from polsearch.simulators.aggregate import ScenarioAggregate
from polsearch.simulators.objective import Objective
from polsearch.simulators.trajectory_sources import trajectory_source

# Static limits on a trajectory job's sizes (memory of one batch and of the policy).
MAX_POLICY_PARAMETERS = 1_000_000
MAX_BATCH_TIMESTEPS = 1_000_000


@dataclass
class BuiltJob:
    """What the runner needs to run a spec: objective, optimizer and the sizes derived from them."""

    objective: Objective
    optimizer: Optimizer
    dimension: int
    popsize: int


def _non_finite_path(value: Any, loc: tuple[str | int, ...]) -> tuple[str | int, ...] | None:
    """The path of the first NaN/inf float inside ``value`` (None when all are finite)."""
    if isinstance(value, float) and not math.isfinite(value):
        return loc
    if isinstance(value, dict):
        for key, item in value.items():
            found = _non_finite_path(item, loc + (str(key),))
            if found:
                return found
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            found = _non_finite_path(item, loc + (i,))
            if found:
                return found
    return None


def _param_loc(prefix: tuple[str, ...], params: dict[str, Any], message: str) -> tuple[str | int, ...]:
    """The parameter a builder's error message starts with, else the params dict itself."""
    head = message.split(" ", 1)[0].rstrip(":")
    return prefix + (head,) if head in params else prefix


def build_objective(spec: ObjectiveSpec, registry: ObjectiveRegistry) -> Objective:
    """Build the objective of ``spec``; every failure is a :class:`SpecError` naming the field."""
    found = _non_finite_path(spec.params, ("objective", "params"))
    if found:
        raise SpecError(found, "must be a finite number (no NaN or inf)")
    try:
        entry = registry.get(spec.name)
    except ValueError as exc:
        raise SpecError(("objective", "name"), str(exc)) from None
    try:
        entry.factory()
    except Exception as exc:  # a missing or broken plugin module
        raise SpecError(("objective", "name"), f"objective {entry.name!r} is registered but cannot be loaded: "
                                               f"{type(exc).__name__}: {exc}") from None
    try:
        objective = registry.build(entry.name, dict(spec.params))
    except ParameterError as exc:
        raise SpecError(("objective", "params", exc.param), str(exc)) from None
    except (ValueError, TypeError) as exc:
        raise SpecError(_param_loc(("objective", "params"), spec.params, str(exc)), str(exc)) from None
    except Exception as exc:  # a plugin's factory may raise anything; the request still gets a 4xx
        raise SpecError(("objective", "params"), f"{type(exc).__name__}: {exc}") from None
    return objective  # a minimizing one comes wrapped in objectives.Maximized (returns -f)


def build(spec: JobSpec, registry: ObjectiveRegistry, settings: Settings) -> BuiltJob:
    """Build objective and optimizer of ``spec`` and check the operator's caps; :class:`SpecError` if not.

    A spec started from another job (``init``, resolved by :func:`~.warm_start.warm_started`) whose
    parameters do not fit is refused at ``init.from_job``, naming both sizes.
    """
    try:
        return _build(spec, registry, settings)
    except SpecError as exc:
        if spec.init is None or exc.loc != ("x0",) or spec.x0 is None:
            raise
        raise SpecError(("init", "from_job"), f"job {spec.init.from_job}'s best has {len(spec.x0)} parameters, "
                                              f"and this job's x0 {exc.message}") from None


def _build(spec: JobSpec, registry: ObjectiveRegistry, settings: Settings) -> BuiltJob:
    found = _non_finite_path(spec.algorithm.params, ("algorithm", "params"))
    if found:
        raise SpecError(found, "must be a finite number (no NaN or inf)")
    if spec.pegasus.scenarios + spec.pegasus.validation > settings.max_scenarios:
        raise SpecError(("pegasus",), f"scenarios + validation must be at most {settings.max_scenarios}, "
                                      f"got {spec.pegasus.scenarios + spec.pegasus.validation}")
    for key in ("max_evaluations", "max_iterations"):
        limit = getattr(spec.budget, key)
        if limit is not None and limit > settings.max_evaluations:
            raise SpecError(("budget", key), f"must be at most {settings.max_evaluations} (the stored-rows cap)")
    if spec.x0 is not None and len(spec.x0) > settings.max_dimension:
        raise SpecError(("x0",), f"has {len(spec.x0)} entries; at most {settings.max_dimension} are allowed")
    if spec.algorithm.name not in optimizers.names():
        raise SpecError(("algorithm", "name"), optimizers.unknown_name_message(
            "algorithm", spec.algorithm.name, optimizers.names()))
    # The population's size is checked before the optimizer allocates it (the built one is checked again below).
    popsize, directions = spec.algorithm.params.get("popsize"), spec.algorithm.params.get("num_directions")
    if isinstance(popsize, int) and popsize > settings.max_population:
        raise SpecError(("algorithm", "params", "popsize"), f"must be at most {settings.max_population}")
    if isinstance(directions, int) and 2 * directions > settings.max_population:  # up to 2 candidates each
        raise SpecError(("algorithm", "params", "num_directions"),
                        f"must be at most {settings.max_population // 2} (half the population cap "
                        f"{settings.max_population}: each direction may take two candidates)")

    if spec.pegasus.select == "validation" and spec.objective.name == "external":
        raise SpecError(("pegasus", "select"), "an ask/tell job has no held-out scenarios of the service's")
    if spec.pegasus.select == "validation" and spec.pegasus.validation == 0:
        raise SpecError(("pegasus", "select"), "validation selects the best by held-out scenarios: set "
                                               "pegasus.validation > 0")
    if spec.pegasus.aggregate != AggregateSpec() and (
            optimizers.kind(spec.algorithm.name) == optimizers.TRAJECTORY or spec.objective.name == "external"):
        raise SpecError(("pegasus", "aggregate"), "applies to episodic jobs (a value per candidate over its "
                                                  "scenarios); trajectory and ask/tell jobs score the mean")
    objective = build_objective(spec.objective, registry)
    if optimizers.kind(spec.algorithm.name) == optimizers.TRAJECTORY:  # told rollouts: no population
        optimizer = build_optimizer(spec, objective)
        return BuiltJob(objective, optimizer, optimizer.dim, 1)
    dimension = int(objective.dimension)
    if dimension > settings.max_dimension:
        raise SpecError(("objective", "params"), f"the objective has dimension {dimension}; "
                                                 f"at most {settings.max_dimension} is allowed")
    if spec.x0 is not None and len(spec.x0) != dimension:
        raise SpecError(("x0",), f"must have {dimension} entries (the objective's dimension), got {len(spec.x0)}")
    optimizer = build_optimizer(spec, objective)
    popsize = getattr(optimizer, "popsize", None)
    if not isinstance(popsize, int):  # ask a twin, so that the optimizer returned is untouched
        popsize = len(build_optimizer(spec, objective).ask())
    if popsize > settings.max_population:
        raise SpecError(("algorithm", "params"), f"population of {popsize} exceeds the cap {settings.max_population}")
    if popsize * dimension > settings.max_population_x_dimension:
        raise SpecError(("algorithm", "params"), f"population x dimension = {popsize} x {dimension} exceeds the cap "
                                                 f"{settings.max_population_x_dimension}")
    return BuiltJob(objective, optimizer, dimension, popsize)


def scenario_aggregate(spec: JobSpec) -> ScenarioAggregate:
    """The aggregate of ``spec``'s PEGASUS scenarios (the mean unless the spec asks otherwise)."""
    return ScenarioAggregate(**spec.pegasus.aggregate.model_dump())


def build_optimizer(spec: JobSpec, objective: Objective) -> Optimizer:
    """The optimizer of ``spec`` for ``objective`` (x0 and bounds from the objective unless given)."""
    params = dict(spec.algorithm.params)
    try:
        cls = optimizers.get_class(spec.algorithm.name)
    except ValueError as exc:
        raise SpecError(("algorithm", "name"), str(exc)) from None
    except (ImportError, AttributeError) as exc:
        raise SpecError(("algorithm", "name"), f"algorithm {spec.algorithm.name!r} is registered but cannot be "
                                               f"loaded: {type(exc).__name__}: {exc}") from None
    if optimizers.kind(spec.algorithm.name) == optimizers.TRAJECTORY:
        return build_trajectory_optimizer(spec, objective)
    if "bounds" not in params and objective.bounds is not None and "bounds" in optimizers.hyperparameters(cls):
        lower, upper = objective.bounds
        params["bounds"] = [np.asarray(lower, dtype=float).tolist(), np.asarray(upper, dtype=float).tolist()]
    allowed = list(optimizers.hyperparameters(cls))
    for key in params:
        if key not in allowed:
            raise SpecError(("algorithm", "params", key), optimizers.unknown_name_message(
                f"parameter for {spec.algorithm.name}:", key, allowed))
    try:
        x0 = np.asarray(spec.x0 if spec.x0 is not None else objective.x0, dtype=float)
        if getattr(objective, "scale", None) is not None:
            optimizer = scaled(spec.algorithm.name, objective.dimension, x0, objective.scale, spec.seed, **params)
        else:
            optimizer = optimizers.make(spec.algorithm.name, objective.dimension, x0, spec.seed, **params)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        loc = ("x0",) if message.startswith("x0") else _param_loc(("algorithm", "params"), params, message)
        raise SpecError(loc, message) from None
    except Exception as exc:  # e.g. a numerical library refusing the combination of parameters
        raise SpecError(("algorithm", "params"), f"{type(exc).__name__}: {exc}") from None
    try:
        objective.follow(optimizer)  # plugins' plain objects come wrapped in PluginObjective, an Objective
    except ValueError as exc:
        raise SpecError(_param_loc(("objective", "params"), spec.objective.params, str(exc)), str(exc)) from None
    return optimizer


def build_trajectory_optimizer(spec: JobSpec, objective: Any) -> Any:
    """The trajectory optimizer of ``spec`` with the policy its objective gives; :class:`SpecError` naming the field."""
    name = spec.algorithm.name
    cls = optimizers.get_class(name)
    try:
        source = trajectory_source(objective)
    except ValueError as exc:
        raise SpecError(("objective", "name"), f"{name} learns from trajectories; {exc}") from None
    params = dict(spec.algorithm.params)
    policy_params = {key: params.pop(key) for key in cls.policy_parameters if key in params}
    hyper = optimizers.hyperparameters(cls)
    for key in params:
        if key not in hyper:
            raise SpecError(("algorithm", "params", key), optimizers.unknown_name_message(
                f"parameter for {name}:", key, [*hyper, *cls.policy_parameters]))
    batch = params.get("batch_timesteps", hyper["batch_timesteps"].default)
    if isinstance(batch, int) and not isinstance(batch, bool):
        if batch > MAX_BATCH_TIMESTEPS:
            raise SpecError(("algorithm", "params", "batch_timesteps"), f"must be at most {MAX_BATCH_TIMESTEPS}")
        if spec.budget.max_timesteps is not None and spec.budget.max_timesteps < batch:
            raise SpecError(("budget", "max_timesteps"), f"must be at least one batch ({name} batch_timesteps "
                                                         f"= {batch}), got {spec.budget.max_timesteps}")
    try:
        policy = source.policy(**policy_params)
    except (ValueError, TypeError) as exc:
        raise SpecError(_param_loc(("algorithm", "params"), policy_params, str(exc)), str(exc)) from None
    if policy.n_params > MAX_POLICY_PARAMETERS:
        raise SpecError(("algorithm", "params", "hidden_sizes"), f"the policy would have {policy.n_params} "
                                                                 f"parameters; at most {MAX_POLICY_PARAMETERS}")
    x0 = spec.x0 if spec.x0 is not None else source.x0
    if spec.x0 is not None and len(spec.x0) != policy.n_mean_params:
        raise SpecError(("x0",), f"must have {policy.n_mean_params} entries (the policy's mean parameters), "
                                 f"got {len(spec.x0)}")
    try:
        optimizer = optimizers.make(name, policy.n_mean_params, x0, spec.seed, policy=policy, **params)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        loc = ("x0",) if message.startswith("x0") else _param_loc(("algorithm", "params"), params, message)
        raise SpecError(loc, message) from None
    if spec.init is not None:  # started from another job's best: its noise and normalization too
        warm = spec.init.policy.model_dump() if spec.init.policy is not None else {}
        try:
            optimizer.warm_start(**warm)
        except ValueError as exc:
            raise SpecError(("init", "from_job"), f"job {spec.init.from_job}: {exc}") from None
    return optimizer
