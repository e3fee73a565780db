"""How a candidate's returns over its PEGASUS scenarios become one value: the mean, the worst, or CVaR.

PEGASUS scores a policy on a fixed set of scenarios. Their mean rewards a
controller that is good on average, even if it crashes in one scenario;
a risk-aware aggregate does not: ``worst`` is the lowest return, ``cvar``
the mean of the lowest ``alpha`` fraction (conditional value at risk, at
least one scenario), and ``crash_penalty`` is taken off the return of every
scenario whose result says it crashed (``metrics["crashed"]``), before any
aggregate. Returns are in the service's direction (higher is better; a
minimized objective's are negated before they get here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from polsearch.simulators.objective import ScenarioResult

AGGREGATES = ("mean", "worst", "cvar")


@dataclass(frozen=True)
class ScenarioAggregate:
    """One value from per-scenario returns: ``kind`` (mean, worst, cvar) at level ``alpha``, less crash penalties."""

    kind: str = "mean"
    alpha: float = 0.25
    crash_penalty: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in AGGREGATES:
            raise ValueError(f"kind must be one of {', '.join(AGGREGATES)}, got {self.kind!r}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha!r}")
        if not (math.isfinite(self.crash_penalty) and self.crash_penalty >= 0.0):
            raise ValueError(f"crash_penalty must be a finite number >= 0, got {self.crash_penalty!r}")

    @property
    def is_mean(self) -> bool:
        """Whether this is the plain mean (no crash penalty): the value every job had before aggregates."""
        return self.kind == "mean" and self.crash_penalty == 0.0

    def of_values(self, values: Sequence[float], crashed: Sequence[bool] = ()) -> float:
        """The aggregate of ``values`` (``crashed[i]``: scenario ``i`` crashed); NaN if one is not finite."""
        array = np.asarray(values, dtype=float)
        if not array.size or not np.all(np.isfinite(array)):
            return math.nan
        if self.crash_penalty and len(crashed):
            array = array - self.crash_penalty * np.asarray(crashed, dtype=float)
        if self.kind == "worst":
            return float(array.min())
        if self.kind == "cvar":
            count = max(1, math.ceil(self.alpha * array.size - 1e-9))
            return float(np.sort(array)[:count].mean())
        return float(array.mean())

    def __call__(self, results: Sequence[ScenarioResult], *, training: bool = False) -> float:
        """The aggregate of ``results`` (``training``: of the returns the optimizer is told)."""
        values = [r.training_value if training and r.training_value is not None else r.value for r in results]
        return self.of_values(values, [bool(r.metrics.get("crashed")) for r in results])

    def to_dict(self) -> dict[str, float | str]:
        """The JSON form recorded with the job and its figures."""
        return {"kind": self.kind, "alpha": self.alpha, "crash_penalty": self.crash_penalty}


MEAN = ScenarioAggregate()


def risk_figures(results: Sequence[ScenarioResult]) -> dict[str, float | int | None]:
    """The mean, median and worst return, CVaR at 0.25 and the crash count of ``results``."""
    values = [float(r.value) for r in results]
    crashes = sum(bool(r.metrics.get("crashed")) for r in results)
    if not values or not all(math.isfinite(v) for v in values):
        return {"mean": None, "median": None, "worst": None, "cvar_25": None, "crashes": crashes}
    return {"mean": float(np.mean(values)), "median": float(np.median(values)), "worst": float(min(values)),
            "cvar_25": ScenarioAggregate("cvar", 0.25).of_values(values), "crashes": crashes}
