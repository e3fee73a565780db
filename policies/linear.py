"""Linear policies with ARS-style running observation normalization (numpy only).

``action = clip(M @ ((obs - mean) / std) + b, low, high)`` where ``M`` is the
(act_dim x obs_dim) matrix read row-major from ``theta`` and ``b`` the
optional bias that follows it (Mania, Guy & Recht 2018, "Simple random search
provides a competitive approach to reinforcement learning", ARS V2).

A stored policy is usable without polsearch::

    d = policy.to_dict()                  # JSON-able: matrix, bias, bounds, mean, std
    obs = np.asarray(obs, float)
    a = np.clip(np.asarray(d["matrix"]) @ ((obs - d["obs_mean"]) / d["obs_std"])
                + d["bias"], d["action_low"], d["action_high"])
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

STD_FLOOR = 1e-8
"""Coordinates whose running std is below this are not scaled (std taken as 1)."""


class RunningStats:
    """Per-coordinate count, mean and sum of squared deviations (``m2``) of observations.

    Batches are merged with the parallel form of Welford's algorithm (Chan,
    Golub & LeVeque 1979), so merging per-rollout statistics in any grouping
    gives the statistics of all the observations together (up to rounding).
    """

    def __init__(self, dim: int) -> None:
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"dim must be an integer >= 1, got {dim!r}")
        self.count = 0
        self.mean = np.zeros(int(dim))
        self.m2 = np.zeros(int(dim))

    @property
    def dim(self) -> int:
        """Number of coordinates."""
        return self.mean.shape[0]

    @classmethod
    def of(cls, observations: np.ndarray) -> "RunningStats":
        """Statistics of a (n, dim) batch of observations."""
        x = np.asarray(observations, dtype=float)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"observations must be a non-empty (n, dim) array, got shape {x.shape}")
        stats = cls(x.shape[1])
        stats.count = x.shape[0]
        stats.mean = x.mean(axis=0)
        stats.m2 = ((x - stats.mean) ** 2).sum(axis=0)
        return stats

    def merge(self, other: "RunningStats") -> None:
        """Absorb ``other`` (statistics of further observations) in place."""
        if other.dim != self.dim:
            raise ValueError(f"cannot merge statistics of dimension {other.dim} into {self.dim}")
        if other.count == 0:
            return
        total = self.count + other.count
        delta = other.mean - self.mean
        self.mean = self.mean + delta * (other.count / total)
        self.m2 = self.m2 + other.m2 + delta * delta * (self.count * other.count / total)
        self.count = total

    @property
    def std(self) -> np.ndarray:
        """Population std per coordinate; 1 where fewer than 2 samples or std < STD_FLOOR."""
        if self.count < 2:
            return np.ones(self.dim)
        std = np.sqrt(self.m2 / self.count)
        return np.where(std < STD_FLOOR, 1.0, std)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form: ``{"count", "mean", "m2"}``."""
        return {"count": int(self.count), "mean": self.mean.tolist(), "m2": self.m2.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunningStats":
        """Inverse of :meth:`to_dict`; ``ValueError`` on inconsistent fields."""
        try:
            count, mean, m2 = data["count"], data["mean"], data["m2"]
        except (KeyError, TypeError):
            raise ValueError("observation statistics need 'count', 'mean' and 'm2'") from None
        mean = np.asarray(mean, dtype=float)
        m2 = np.asarray(m2, dtype=float)
        if mean.ndim != 1 or mean.shape != m2.shape or mean.size == 0:
            raise ValueError(f"mean and m2 must be equal-length vectors, got {mean.shape} and {m2.shape}")
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
            raise ValueError(f"count must be an integer >= 0, got {count!r}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(m2)) and np.all(m2 >= 0)):
            raise ValueError("mean must be finite and m2 finite and >= 0")
        stats = cls(mean.size)
        stats.count, stats.mean, stats.m2 = int(count), mean, m2
        return stats


def parameter_count(obs_dim: int, act_dim: int, bias: bool) -> int:
    """Length of theta for a linear policy: act_dim * obs_dim (+ act_dim with a bias)."""
    return act_dim * obs_dim + (act_dim if bias else 0)


class LinearPolicy:
    """``action = clip(M @ ((obs - obs_mean) / obs_std) + b, action_low, action_high)``.

    Parameters
    ----------
    matrix: (act_dim, obs_dim) gain matrix M.
    action_low: lower action bounds, (act_dim,).
    action_high: upper action bounds, (act_dim,).
    bias: (act_dim,) offset b, or None for no bias (b = 0).
    obs_mean: observation mean subtracted before M (default zeros: no centering).
    obs_std: observation std divided out before M (default ones: no scaling).

    The normalization is frozen inside the policy; the running statistics
    that produce it live with whoever trains the policy
    (:class:`RunningStats`, updated from training rollouts only).
    """

    def __init__(self, matrix: np.ndarray, action_low: np.ndarray, action_high: np.ndarray, *,
                 bias: np.ndarray | None = None, obs_mean: np.ndarray | None = None,
                 obs_std: np.ndarray | None = None) -> None:
        matrix = np.array(matrix, dtype=float)
        if matrix.ndim != 2 or matrix.size == 0:
            raise ValueError(f"matrix must be a non-empty 2-D array, got shape {matrix.shape}")
        act_dim, obs_dim = matrix.shape
        self.matrix = matrix
        self.action_low = _vector("action_low", action_low, act_dim)
        self.action_high = _vector("action_high", action_high, act_dim)
        if np.any(self.action_low > self.action_high):
            raise ValueError("action_low must be <= action_high in every coordinate")
        self.bias = None if bias is None else _vector("bias", bias, act_dim)
        self.obs_mean = np.zeros(obs_dim) if obs_mean is None else _vector("obs_mean", obs_mean, obs_dim)
        self.obs_std = np.ones(obs_dim) if obs_std is None else _vector("obs_std", obs_std, obs_dim)
        if np.any(self.obs_std <= 0):
            raise ValueError("obs_std must be > 0 in every coordinate")

    @classmethod
    def from_theta(cls, theta: np.ndarray, obs_dim: int, act_dim: int, action_low: np.ndarray,
                   action_high: np.ndarray, *, bias: bool = False,
                   stats: RunningStats | None = None) -> "LinearPolicy":
        """Build from a flat theta (row-major M, then b if ``bias``) and frozen ``stats``."""
        theta = np.asarray(theta, dtype=float)
        n = parameter_count(obs_dim, act_dim, bias)
        if theta.shape != (n,):
            raise ValueError(f"theta must have shape ({n},) for a {act_dim}x{obs_dim} linear policy"
                             f"{' with bias' if bias else ''}, got {theta.shape}")
        matrix = theta[: act_dim * obs_dim].reshape(act_dim, obs_dim)
        b = theta[act_dim * obs_dim:] if bias else None
        mean, std = (None, None) if stats is None else (stats.mean, stats.std)
        return cls(matrix, action_low, action_high, bias=b, obs_mean=mean, obs_std=std)

    @property
    def obs_dim(self) -> int:
        """Observation length."""
        return self.matrix.shape[1]

    @property
    def act_dim(self) -> int:
        """Action length."""
        return self.matrix.shape[0]

    @property
    def theta(self) -> np.ndarray:
        """The flat parameter vector (row-major M, then b if present)."""
        parts = [self.matrix.ravel()] + ([] if self.bias is None else [self.bias])
        return np.concatenate(parts)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action for one observation."""
        action = self.matrix @ ((obs - self.obs_mean) / self.obs_std)
        if self.bias is not None:
            action += self.bias
        return np.minimum(np.maximum(action, self.action_low), self.action_high)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (see the module docstring for using it without polsearch)."""
        return {
            "kind": "linear",
            "matrix": self.matrix.tolist(),
            "bias": None if self.bias is None else self.bias.tolist(),
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "obs_mean": self.obs_mean.tolist(),
            "obs_std": self.obs_std.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LinearPolicy":
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict) or data.get("kind") != "linear":
            raise ValueError("a linear policy dict must have kind 'linear'")
        missing = [k for k in ("matrix", "action_low", "action_high") if k not in data]
        if missing:
            raise ValueError(f"a linear policy dict is missing {', '.join(missing)}")
        return cls(data["matrix"], data["action_low"], data["action_high"], bias=data.get("bias"),
                   obs_mean=data.get("obs_mean"), obs_std=data.get("obs_std"))


def _vector(name: str, value: Sequence[float] | np.ndarray, size: int) -> np.ndarray:
    """``value`` as a finite float vector of length ``size``, or ``ValueError`` naming ``name``."""
    v = np.array(value, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v
