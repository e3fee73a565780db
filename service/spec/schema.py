"""The job spec's pydantic schema: shapes and types, strict (no silent coercion of "5" to 5, no NaN or inf).

What only building can check (parameters, dimensions, caps) is
:mod:`polsearch.service.spec.build`'s; both raise errors that name the field.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from polsearch.service.errors import BadInput

NAME_MAX_LENGTH = 200
SEED_MAX = 2**32 - 1
# Static upper limits that no setting can raise (the operator's caps are in Settings).
_ABSURD = 10**12


# A job spec field is invalid: the spec layer's name for the service's one bad-input error (a 422 naming ``loc``).
SpecError = BadInput


class Strict(BaseModel):
    """A request model that refuses unknown fields, type coercion, NaN and inf."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class AlgorithmSpec(Strict):
    """Which optimizer to run, with its hyperparameters (see ``GET /v1/algorithms``)."""

    name: str = Field(min_length=1, max_length=100)
    params: dict[str, Any] = Field(default_factory=dict)


class ObjectiveSpec(Strict):
    """Which registered objective to optimize, with its parameters (see ``GET /v1/objectives``)."""

    name: str = Field(min_length=1, max_length=100)
    params: dict[str, Any] = Field(default_factory=dict)


class AggregateSpec(Strict):
    """How a candidate's returns over its scenarios become its value (``simulators.aggregate``)."""

    kind: Literal["mean", "worst", "cvar"] = Field(
        "mean", description="mean: the average return; worst: the lowest; cvar: the mean of the lowest alpha fraction")
    alpha: float = Field(0.25, gt=0, le=1, description="cvar's fraction of scenarios (at least one is averaged)")
    crash_penalty: float = Field(0.0, ge=0, le=1e12,
                                 description="taken off the return of every scenario that crashed (an objective's "
                                             "metrics['crashed']), before the aggregate")


class PegasusSpec(Strict):
    """PEGASUS scenarios: training seeds per candidate, held-out validation seeds, resampling, the aggregate."""

    scenarios: int = Field(8, ge=1, le=_ABSURD, description="training scenario seeds every candidate is evaluated on")
    validation: int = Field(0, ge=0, le=_ABSURD, description="held-out scenario seeds that score the incumbent")
    resample: bool = Field(False, description="draw a fresh training set each iteration instead of a fixed one")
    validation_seed: int | None = Field(None, ge=0, le=2**32 - 1,
                                        description="seed the held-out set is drawn from (default: the job's seed; "
                                                    "a study gives all its jobs one)")
    select: Literal["training", "validation"] = Field(
        "training", description="what picks the job's best: the evaluation row with the best training value, or "
                                "(validation) the incumbent with the best held-out value, scored every iteration "
                                "on the validation scenarios (needs validation > 0)")
    aggregate: AggregateSpec = Field(
        default_factory=AggregateSpec,
        description="how a candidate's returns over the scenarios become its value (told, stored, compared for "
                    "the best; the incumbent's training and held-out values too); episodic jobs only")


BUDGET_LIMITS = ("max_evaluations", "max_iterations", "max_timesteps", "max_seconds", "target")


class _BudgetLimits(Strict):
    """The limits a job stops at (each optional here)."""

    max_evaluations: int | None = Field(None, ge=1, le=_ABSURD, description="candidate evaluations")
    max_iterations: int | None = Field(None, ge=1, le=_ABSURD, description="optimizer iterations")
    max_timesteps: int | None = Field(None, ge=1, le=10**18, description="simulator steps of the candidates")
    max_seconds: float | None = Field(None, gt=0, le=_ABSURD, description="running time in seconds")
    target: float | None = Field(None, description="stop once an iteration's incumbent value (its mean, scored on the training scenarios) reaches it")


class BudgetSpec(_BudgetLimits):
    """When a job stops: the first limit reached (at least one is required)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={"anyOf": [
        {"required": [key], "properties": {key: {"type": "number"}}} for key in BUDGET_LIMITS]})

    @model_validator(mode="after")
    def _at_least_one(self) -> BudgetSpec:
        if all(v is None for v in self.model_dump().values()):
            raise ValueError(f"at least one of {', '.join(BUDGET_LIMITS)} is required")
        return self


class BudgetChange(_BudgetLimits):
    """The limits to change when a job goes on (``POST /v1/jobs/{id}/continue``); null removes one."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={"anyOf": [
        {"required": [key]} for key in BUDGET_LIMITS]})

    @model_validator(mode="after")
    def _at_least_one(self) -> BudgetChange:
        if not self.model_fields_set:
            raise ValueError(f"name at least one of {', '.join(BUDGET_LIMITS)}")
        return self


class ContinueRequest(Strict):
    """``POST /v1/jobs/{id}/continue``: a finished job goes on from its last checkpoint with a larger budget."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={"examples": [
        {"budget": {"max_evaluations": 2000}}]})

    budget: BudgetChange


class WarmPolicySpec(Strict):
    """What a trajectory job takes from its source's best beside the mean parameters (filled in from the source)."""

    log_std: list[float] | None = Field(None, min_length=1, description="the source policy's log standard deviations")
    obs_mean: list[float] | None = Field(None, min_length=1, description="its observation normalization: mean")
    obs_std: list[float] | None = Field(None, min_length=1, description="its observation normalization: std")
    obs_count: int | None = Field(None, ge=2, le=10**18, description="observations behind that normalization")


class InitSpec(Strict):
    """Where a job starts: another job's best (its parameters become ``x0``; a trajectory policy its noise and normalization)."""

    from_job: int = Field(ge=1, le=2**63 - 1, description="the job whose best this job starts from")
    best_iteration: int | None = Field(None, ge=0, description="the source's iteration whose best was taken "
                                                                "(filled in at submission)")
    policy: WarmPolicySpec | None = Field(None, description="filled in at submission from the source's best, for "
                                                            "trajectory jobs")


class JobSpec(Strict):
    """A job as submitted to ``POST /v1/jobs`` (and ``polsearch run``)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, json_schema_extra={"examples": [
        {"name": "sphere-cmaes", "algorithm": {"name": "cmaes", "params": {"popsize": 6, "sigma0": 0.5}},
         "objective": {"name": "sphere", "params": {"dimension": 3}}, "budget": {"max_iterations": 3}, "seed": 0}]})

    name: str | None = Field(None, min_length=1, max_length=NAME_MAX_LENGTH)
    algorithm: AlgorithmSpec
    objective: ObjectiveSpec
    pegasus: PegasusSpec = Field(default_factory=PegasusSpec)
    budget: BudgetSpec
    seed: int = Field(0, ge=0, le=SEED_MAX)
    x0: list[float] | None = Field(None, min_length=1, description="starting point (default: the objective's)")
    init: InitSpec | None = Field(None, description="start from another job's best instead of x0 (the service "
                                                    "records the parameters it took as x0)")

    @property
    def display_name(self) -> str:
        """The job's name, or ``<objective>-<algorithm>`` when none was given."""
        return self.name or f"{self.objective.name}-{self.algorithm.name}"
