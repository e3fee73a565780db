"""Finite-difference gradient ascent on the returns.

Each iteration perturbs the incumbent ``theta`` along ``n`` directions,
estimates the gradient by least squares on the measured return differences
(Peters & Schaal 2008, "Policy gradient methods for robotics"), and steps
uphill. Along coordinate axes the least-squares estimate is the textbook
difference quotient ``(U(theta + eps e_j) - U(theta - eps e_j)) / (2 eps)``.
Combined with PEGASUS scenarios (a fixed set of scenario seeds) the
objective is deterministic, and so is the estimated gradient.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from optimizers.base import Optimizer, check_choice, check_positive_float, check_positive_int


def check_decay(name: str, value: Any) -> float:
    """Return ``value`` as a float in [0, 1), or raise ``ValueError`` naming ``name``."""
    value = check_positive_float(name, value, allow_zero=True)
    if value >= 1:
        raise ValueError(f"{name} must be in [0, 1), got {value!r}")
    return value


def random_orthonormal_directions(rng: np.random.Generator, dim: int, n: int) -> np.ndarray:
    """``n`` unit directions, shape ``(n, dim)``: rows of uniformly random orthonormal bases.

    Consecutive blocks of ``dim`` rows form one orthonormal basis each (QR of a
    Gaussian matrix with the sign fix that makes the basis uniformly distributed).
    """
    blocks = []
    for _ in range(math.ceil(n / dim)):
        q, r = np.linalg.qr(rng.standard_normal((dim, dim)))
        blocks.append((q * np.where(np.diag(r) < 0, -1.0, 1.0)).T)
    return np.concatenate(blocks)[:n]


def least_squares_gradient(displacements: np.ndarray, differences: np.ndarray) -> np.ndarray:
    """The gradient ``g`` minimizing ``|displacements @ g - differences|`` (minimum norm if under-determined)."""
    g = np.linalg.lstsq(displacements, differences, rcond=None)[0]
    return g if np.all(np.isfinite(g)) else np.zeros(displacements.shape[1])


class FiniteDifferences(Optimizer):
    """Finite-difference gradient ascent with a fixed or normalized step, optionally Adam.

    The population asked is the set of perturbed points: with ``central``
    differences ``theta + eps u_i`` then ``theta - eps u_i`` (``2 n``
    candidates); with ``forward`` differences ``theta`` itself first, then
    ``theta + eps u_i`` (``n + 1`` candidates). Candidates are clipped into the
    bounds and the gradient is fitted to the displacements actually evaluated.
    With fewer directions than ``dim`` the estimate is the gradient's
    projection onto the sampled subspace. The step is ``theta += lr * d``,
    where ``d`` is the estimate ``g`` (``fixed``) or ``g / |g|``
    (``normalized``), passed through Adam when ``adam`` is on. :attr:`mean` is
    ``theta``, the incumbent; with central differences ``theta`` itself is never
    evaluated, so :attr:`best` (the best evaluated candidate) stays about
    ``epsilon`` away from it. There is no stopping criterion of its own (use
    the job budget).

    Parameters
    ----------
    difference: "central" (second-order accurate, 2 evaluations per direction) or "forward" (1 per direction, plus theta).
    epsilon: perturbation size: distance of each perturbed point from theta.
    directions: "random" (a fresh uniformly random orthonormal basis every iteration, from the seed) or "axes" (the coordinate axes, the same every iteration).
    num_directions: directions per iteration; None means dim (for "axes" at most dim, taken in order).
    learning_rate: step length factor lr.
    step: "fixed" (theta += lr * g) or "normalized" (theta += lr * g / |g|, a step of length lr).
    adam: pass the step direction through Adam (Kingma & Ba 2015) before scaling by lr.
    beta1: Adam's decay of the first-moment (mean) estimate, in [0, 1).
    beta2: Adam's decay of the second-moment estimate, in [0, 1).
    adam_eps: Adam's denominator offset (> 0).
    """

    name = "fd"
    summary = "Finite-difference gradient ascent: central or forward differences, fixed or normalized step, optional Adam."

    def __init__(self, dim: int, x0: Any = None, seed: int = 0, *, difference: str = "central",
                 epsilon: float = 0.05, directions: str = "random", num_directions: int | None = None,
                 learning_rate: float = 0.1, step: str = "fixed", adam: bool = False,
                 beta1: float = 0.9, beta2: float = 0.999, adam_eps: float = 1e-8,
                 bounds: Any = None) -> None:
        super().__init__(dim, x0, seed, bounds=bounds)
        self.difference = check_choice("difference", difference, ("central", "forward"))
        self.epsilon = check_positive_float("epsilon", epsilon)
        self.directions = check_choice("directions", directions, ("random", "axes"))
        self.num_directions = self.dim if num_directions is None else check_positive_int("num_directions", num_directions)
        if self.directions == "axes" and self.num_directions > self.dim:
            raise ValueError(f"num_directions must be <= dim ({self.dim}) with directions='axes', got {num_directions!r}")
        self.learning_rate = check_positive_float("learning_rate", learning_rate)
        self.step = check_choice("step", step, ("fixed", "normalized"))
        if not isinstance(adam, bool):
            raise ValueError(f"adam must be true or false, got {adam!r}")
        self.adam = adam
        self.beta1 = check_decay("beta1", beta1)
        self.beta2 = check_decay("beta2", beta2)
        self.adam_eps = check_positive_float("adam_eps", adam_eps)
        self.theta = self.x0.copy()
        self._m = np.zeros(self.dim)
        self._v = np.zeros(self.dim)
        self._adam_steps = 0

    def _draw_directions(self) -> np.ndarray:
        if self.directions == "axes":
            return np.eye(self.dim)[: self.num_directions]
        return random_orthonormal_directions(self.rng, self.dim, self.num_directions)

    def _ask(self) -> np.ndarray:
        offsets = self.epsilon * self._draw_directions()
        if self.difference == "central":
            return self.clip(np.concatenate([self.theta + offsets, self.theta - offsets]))
        return self.clip(np.concatenate([self.theta[None, :], self.theta + offsets]))

    def gradient(self, X: np.ndarray, returns: np.ndarray) -> np.ndarray:
        """The gradient estimate from a population of :meth:`ask` and its returns."""
        if self.difference == "central":
            n = X.shape[0] // 2
            return least_squares_gradient((X[:n] - X[n:]) / 2.0, (returns[:n] - returns[n:]) / 2.0)
        return least_squares_gradient(X[1:] - X[0], returns[1:] - returns[0])

    def _direction(self, g: np.ndarray) -> np.ndarray:
        if self.step == "normalized":
            norm = float(np.linalg.norm(g))
            g = g / norm if norm > 0 else g
        if not self.adam:
            return g
        self._adam_steps += 1
        self._m = self.beta1 * self._m + (1.0 - self.beta1) * g
        self._v = self.beta2 * self._v + (1.0 - self.beta2) * g * g
        m_hat = self._m / (1.0 - self.beta1 ** self._adam_steps)
        v_hat = self._v / (1.0 - self.beta2 ** self._adam_steps)
        return m_hat / (np.sqrt(v_hat) + self.adam_eps)

    def _tell(self, X: np.ndarray, returns: np.ndarray) -> None:
        theta = self.theta + self.learning_rate * self._direction(self.gradient(X, returns))
        if np.all(np.isfinite(theta)):
            self.theta = self.clip(theta)

    @property
    def mean(self) -> np.ndarray:
        return self.theta.copy()

    def _get_state(self) -> dict[str, Any]:
        return {"theta": self.theta.tolist(), "m": self._m.tolist(), "v": self._v.tolist(),
                "adam_steps": self._adam_steps}

    def _set_state(self, state: dict[str, Any]) -> None:
        self.theta = np.asarray(state["theta"], dtype=float)
        self._m = np.asarray(state["m"], dtype=float)
        self._v = np.asarray(state["v"], dtype=float)
        self._adam_steps = int(state["adam_steps"])
