"""The ask/tell contract shared by every optimizer.

Returns are *maximized*. A loop looks like pycma's::

    opt = optimizers.make("cem", dim=10, x0=np.zeros(10), seed=0)
    while not opt.done:
        X = opt.ask()
        opt.tell(X, [f(x) for x in X])
    params, value = opt.best
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar

import numpy as np

from common.checks import check_positive_int

NON_FINITE_POLICY = (
    "NaN and +/-inf returns are treated as the worst outcome: each is replaced by "
    "the lowest finite return of the batch minus max(1, spread of the finite returns) "
    "before the update (0.0 when no return of the batch is finite), and they never "
    "become the best."
)


class UpdateInterrupted(RuntimeError):
    """Raised inside ``tell`` when the optimizer's ``interrupt`` event was set: the update was abandoned half-way.

    The optimizer's state is then undefined: restore it from a checkpoint
    (the service drops the interrupted iteration and keeps its last one).
    """


def check_interrupt(interrupt: Any) -> None:
    """Raise :class:`UpdateInterrupted` if ``interrupt`` (a ``threading.Event`` or None) is set."""
    if interrupt is not None and interrupt.is_set():
        raise UpdateInterrupted("the update was interrupted")


# Caps on the hyperparameters that scale an optimizer's memory or time: checked before anything is
# allocated, so that no input makes one iteration unbounded (the service's operator caps are tighter).
MAX_DIRECTIONS = 100_000
MAX_INNER_ITERATIONS = 1_000  # conjugate-gradient iterations, Adam epochs or steps per batch
MAX_BACKTRACKS = 100
MAX_MEMORY = 100_000
MAX_LAYER_WIDTH = 4_096
MAX_LAYERS = 8


def sanitize_returns(returns: np.ndarray) -> np.ndarray:
    """Replace non-finite returns by a value worse than every finite one (see NON_FINITE_POLICY)."""
    finite = np.isfinite(returns)
    if finite.all():
        return returns
    out = returns.copy()
    if not finite.any():
        out[:] = 0.0
        return out
    lo, hi = returns[finite].min(), returns[finite].max()
    out[~finite] = lo - max(1.0, hi - lo)
    return out


class Optimizer(abc.ABC):
    """Base class of all ask/tell optimizers.

    Subclasses implement :meth:`_ask`, :meth:`_tell`, :attr:`mean` and the
    ``_get_state``/``_set_state`` pair; the base class validates input,
    handles non-finite returns, tracks the best candidate, clips to bounds
    and serializes the random generator. Every random draw must come from
    ``self.rng``.

    ``ask()`` is called once per iteration and returns a ``(n, dim)`` array;
    ``tell(X, returns)`` must follow with the same ``X``. Hyperparameters are
    keyword-only with defaults in the signature and are described in the
    class docstring's ``Parameters`` section (``name: text`` lines), which
    :func:`optimizers.describe` serves.

    Parameters
    ----------
    dim: number of parameters (>= 1).
    x0: initial mean, shape ``(dim,)``; zeros when omitted.
    seed: seed of the private random generator.
    bounds: optional ``(lower, upper)`` arrays (or scalars); candidates are clipped into them.
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""

    def __init__(self, dim: int, x0: Any = None, seed: int = 0, *, bounds: Any = None) -> None:
        self.dim = check_positive_int("dim", dim)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.x0 = self._check_x0(x0)
        self.lower, self.upper = self._check_bounds(bounds)
        if self.lower is not None and (np.any(self.x0 < self.lower) or np.any(self.x0 > self.upper)):
            raise ValueError("x0 must lie within bounds")
        self.rng = np.random.default_rng(self.seed)
        self.iteration = 0
        self.evaluations = 0
        self._best_x: np.ndarray | None = None
        self._best_value = -math.inf
        self._pending: np.ndarray | None = None

    # -- validation ---------------------------------------------------------------
    def _check_x0(self, x0: Any) -> np.ndarray:
        if x0 is None:
            return np.zeros(self.dim)
        try:
            arr = np.asarray(x0, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"x0 must be a list of {self.dim} numbers") from None
        if arr.shape != (self.dim,):
            raise ValueError(f"x0 must have shape ({self.dim},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("x0 must be finite (no NaN or inf)")
        return arr.copy()

    def _check_bounds(self, bounds: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        if bounds is None:
            return None, None
        try:
            lower, upper = bounds
            lower = np.broadcast_to(np.asarray(lower, dtype=float), (self.dim,)).copy()
            upper = np.broadcast_to(np.asarray(upper, dtype=float), (self.dim,)).copy()
        except (TypeError, ValueError):
            raise ValueError(f"bounds must be (lower, upper), each a number or {self.dim} numbers") from None
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)):
            raise ValueError("bounds must not contain NaN")
        if np.any(lower >= upper):
            raise ValueError("bounds: every lower bound must be below its upper bound")
        return lower, upper

    def clip(self, X: np.ndarray) -> np.ndarray:
        """Clip candidates into the bounds (no-op without bounds)."""
        if self.lower is None:
            return X
        return np.clip(X, self.lower, self.upper)

    # -- the contract -----------------------------------------------------------
    def ask(self) -> np.ndarray:
        """Return the next population of candidates, shape ``(n, dim)``."""
        X = np.array(self._ask(), dtype=float)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise RuntimeError(f"{type(self).__name__}._ask returned shape {X.shape}")
        self._pending = X
        return X.copy()

    def tell(self, X: Any, returns: Any) -> None:
        """Report the returns (higher is better) of the candidates ``X`` from :meth:`ask`."""
        X = np.asarray(X, dtype=float)
        returns = np.asarray(returns, dtype=float).reshape(-1)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"X must have shape (n, {self.dim}), got {X.shape}")
        if returns.shape[0] != X.shape[0]:
            raise ValueError(f"returns must have {X.shape[0]} entries, got {returns.shape[0]}")
        if self._pending is not None and not np.array_equal(X, self._pending):
            raise ValueError("X must be the array returned by the last ask()")
        finite = np.isfinite(returns)
        if finite.any():
            i = int(np.argmax(np.where(finite, returns, -np.inf)))
            if returns[i] > self._best_value:
                self._best_value = float(returns[i])
                self._best_x = X[i].copy()
        self._tell(X, sanitize_returns(returns))
        self._pending = None
        self.iteration += 1
        self.evaluations += X.shape[0]

    @property
    def done(self) -> bool:
        """True when the algorithm's own stopping criteria are met."""
        return bool(self.stop_reasons())

    def stop_reasons(self) -> dict[str, Any]:
        """The algorithm's own stopping criteria that are met (empty: go on)."""
        return {}

    @property
    def best(self) -> tuple[np.ndarray | None, float]:
        """``(params, value)`` of the best candidate told so far; ``(None, -inf)`` before any."""
        return (None if self._best_x is None else self._best_x.copy(), self._best_value)

    @property
    @abc.abstractmethod
    def mean(self) -> np.ndarray:
        """The current incumbent (mean of the search distribution)."""

    # -- serialization ------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """A JSON-able snapshot from which :meth:`load_state_dict` resumes exactly."""
        return {
            "algorithm": self.name,
            "dim": self.dim,
            "iteration": self.iteration,
            "evaluations": self.evaluations,
            "rng": self.rng.bit_generator.state,
            "best_x": None if self._best_x is None else self._best_x.tolist(),
            "best_value": self._best_value if math.isfinite(self._best_value) else None,
            "pending": None if self._pending is None else self._pending.tolist(),
            "algorithm_state": self._get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a snapshot taken by :meth:`state_dict` on an optimizer built with the same arguments."""
        if state.get("algorithm") != self.name or state.get("dim") != self.dim:
            raise ValueError(
                f"state is for {state.get('algorithm')!r} with dim {state.get('dim')}, "
                f"not {self.name!r} with dim {self.dim}"
            )
        self.iteration = int(state["iteration"])
        self.evaluations = int(state["evaluations"])
        self.rng.bit_generator.state = state["rng"]
        self._best_x = None if state["best_x"] is None else np.asarray(state["best_x"], dtype=float)
        self._best_value = -math.inf if state["best_value"] is None else float(state["best_value"])
        self._pending = None if state["pending"] is None else np.asarray(state["pending"], dtype=float)
        self._set_state(state["algorithm_state"])

    # -- what subclasses provide -------------------------------------------------
    @abc.abstractmethod
    def _ask(self) -> np.ndarray:
        """Draw the population (use ``self.rng``; apply ``self.clip``)."""

    @abc.abstractmethod
    def _tell(self, X: np.ndarray, returns: np.ndarray) -> None:
        """Update from finite returns (non-finite ones are already replaced)."""

    @abc.abstractmethod
    def _get_state(self) -> Any:
        """JSON-able algorithm state (arrays as lists)."""

    @abc.abstractmethod
    def _set_state(self, state: Any) -> None:
        """Inverse of :meth:`_get_state`."""
