"""Episodic Reward-Weighted Regression (Dayan & Hinton 1997; Peters & Schaal 2007)."""

from __future__ import annotations

from typing import Any

from optimizers._gaussian import GaussianSearchOptimizer, exponential_weights, shifted_weights
from optimizers.base import check_choice, check_positive_float

TRANSFORMS = ("exponential", "shifted")


class RWR(GaussianSearchOptimizer):
    """Episodic reward-weighted regression: the weighted maximum-likelihood Gaussian of each population.

    Each iteration draws ``popsize`` candidates from ``N(mean, C)`` and turns
    their returns ``R`` into weights, either "exponential"
    ``w = exp(beta (R - max R) / (max R - min R))`` (scale-free: the best gets 1,
    the worst ``exp(-beta)``) or "shifted" ``w = R - min R``; the new mean is
    ``sum w x / sum w`` and ``C`` the weighted covariance around the new mean
    (the weighted maximum-likelihood estimate). A few candidates with large
    weight would make that estimate collapse within a few iterations, so its
    eigenvalues are floored at ``min_std^2`` and, relative to the current
    search, at ``(shrink_floor * std)^2`` along each principal axis of the old
    ``C``: no direction loses more than a factor ``shrink_floor`` of its
    standard deviation per iteration.

    Parameters
    ----------
    popsize: candidates per iteration (>= 2); None: 4 + floor(3 ln dim), at least 10.
    transform: how returns become weights: "exponential" (exp(beta (R - max R) / (max R - min R))) or "shifted" (R - min R).
    beta: inverse temperature of the exponential transform (> 0); larger concentrates the weight on the best candidates.
    shrink_floor: in [0, 1): the standard deviation along each principal axis shrinks at most by this factor per iteration (0: no relative floor).
    sigma0: initial standard deviation of every coordinate (C starts at sigma0^2 I).
    covariance: "full" (a dim x dim matrix that learns correlations) or "diagonal" (one variance per coordinate).
    min_std: absolute floor on the standard deviation along every principal axis (eigenvalues of C >= min_std^2).
    max_std: optional ceiling on the standard deviation along every principal axis (None: no ceiling).
    tol_std: stop (reason "tol_std") once the standard deviation of every coordinate is below this.
    """

    name = "rwr"
    summary = "Episodic reward-weighted regression: weighted maximum-likelihood mean and covariance (exponential or shifted returns)."

    def __init__(self, dim: int, x0: Any = None, seed: int = 0, *, popsize: int | None = None,
                 transform: str = "exponential", beta: float = 4.0, shrink_floor: float = 0.5,
                 sigma0: float = 1.0, covariance: str = "full", min_std: float = 0.0,
                 max_std: float | None = None, tol_std: float = 1e-12, bounds: Any = None) -> None:
        super().__init__(dim, x0, seed, popsize=popsize, sigma0=sigma0, covariance=covariance,
                         min_std=min_std, max_std=max_std, tol_std=tol_std, bounds=bounds)
        self.transform = check_choice("transform", transform, TRANSFORMS)
        self.beta = check_positive_float("beta", beta)
        self.shrink_floor = check_positive_float("shrink_floor", shrink_floor, allow_zero=True)
        if self.shrink_floor >= 1.0:
            raise ValueError(f"shrink_floor must be in [0, 1), got {shrink_floor!r}")

    def _default_popsize(self) -> int:
        return max(10, super()._default_popsize())

    def _tell(self, X, returns) -> None:
        if self.transform == "exponential":
            weights = exponential_weights(returns, self.beta)
        else:
            weights = shifted_weights(returns)
        self._refit(X, weights, around_old_mean=False, shrink_floor=self.shrink_floor)
