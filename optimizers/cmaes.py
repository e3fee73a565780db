"""CMA-ES through pycma (``cma.CMAEvolutionStrategy``); returns are maximized.

pycma minimizes, so the sign of the returns is flipped only where pycma's
``tell`` is called. pycma's normal draws come from this optimizer's own
generator (pycma's ``randn`` option), never from the global ``np.random``,
so several instances in one process stay independent and deterministic.
The state is pycma's own checkpoint (``pickle_dumps``), base64-encoded.
"""

from __future__ import annotations

import base64
import math
import pickle
import warnings
from typing import Any

import numpy as np

from common.checks import check_positive_float, check_positive_int
from optimizers.base import Optimizer

with warnings.catch_warnings():
    # pycma warns at import when matplotlib is missing; its plotting is not used here.
    warnings.simplefilter("ignore", UserWarning)
    import cma


class _NormalDraws:
    """pycma's ``randn(lam, N)`` option, drawing from an ``np.random.Generator``.

    The generator is not pickled with pycma's state: it is the optimizer's
    ``rng``, saved by the base class and re-attached on load.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)

    def __getstate__(self) -> dict[str, Any]:
        return {}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.rng = None


def _encode(es: cma.CMAEvolutionStrategy) -> str:
    return base64.b64encode(es.pickle_dumps()).decode("ascii")


def _decode(text: str) -> cma.CMAEvolutionStrategy:
    # The state comes from this service's own checkpoints; never load one from an untrusted source.
    return pickle.loads(base64.b64decode(text))


class CMAES(Optimizer):
    """Covariance Matrix Adaptation Evolution Strategy (Hansen), run by pycma.

    ``done`` is true when pycma's own termination criteria are met;
    :meth:`stop_reasons` returns pycma's dict (e.g. ``{"tolfun": 1e-11}``).
    Bounds go to pycma's boundary handling (``BoundTransform``): candidates
    are always feasible and the distribution lives in the transformed space;
    :attr:`mean` is pycma's mean mapped back into the original space.

    Parameters
    ----------
    sigma0: initial step size (std of the search distribution in every coordinate).
    popsize: candidates per iteration (>= 2); None uses pycma's default 4 + floor(3 ln dim).
    active: use the active (negative) covariance update of pycma (CMA_active).
    diagonal: keep the covariance matrix diagonal throughout (separable CMA-ES, cheaper in high dimension).
    tolfun: stop when the spread of recent and current returns falls below this (pycma's tolfun; 0 disables).
    tolx: stop when every coordinate's step size falls below this (pycma's tolx; 0 disables).
    bounds: optional ``(lower, upper)`` arrays (or scalars), handled by pycma's BoundTransform: every candidate is feasible.
    """

    name = "cmaes"
    summary = "CMA-ES through pycma: adapts a full covariance and step size; bounds via pycma's BoundTransform."

    def __init__(self, dim: int, x0: Any = None, seed: int = 0, *, sigma0: float = 0.5,
                 popsize: int | None = None, active: bool = True, diagonal: bool = False,
                 tolfun: float = 1e-11, tolx: float = 1e-11, bounds: Any = None) -> None:
        super().__init__(dim, x0, seed, bounds=bounds)
        self.sigma0 = check_positive_float("sigma0", sigma0)
        # None leaves pycma its default, 4 + floor(3 ln dim), which the same check accepts
        check_positive_int("popsize", 4 + int(3 * math.log(self.dim)) if popsize is None else popsize, minimum=2)
        self.popsize = None if popsize is None else int(popsize)
        for pname, flag in (("active", active), ("diagonal", diagonal)):
            if not isinstance(flag, bool):
                raise ValueError(f"{pname} must be true or false, got {flag!r}")
        self.active, self.diagonal = active, diagonal
        self.tolfun = check_positive_float("tolfun", tolfun, allow_zero=True)
        self.tolx = check_positive_float("tolx", tolx, allow_zero=True)
        self._es = cma.CMAEvolutionStrategy(self.x0, self.sigma0, self._options())
        self._asked: list[np.ndarray] | None = None
        self._before_ask: tuple[str, dict[str, Any]] | None = None

    def _options(self) -> dict[str, Any]:
        opts: dict[str, Any] = {
            "randn": _NormalDraws(self.rng),
            "seed": np.nan,  # pycma must not touch the global np.random seed
            "CMA_active": self.active,
            "CMA_diagonal": self.diagonal,
            "tolfun": self.tolfun,
            "tolx": self.tolx,
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        if self.popsize is not None:
            opts["popsize"] = self.popsize
        if self.lower is not None:
            opts["bounds"] = [self.lower.tolist(), self.upper.tolist()]
        return opts

    def _ask(self) -> np.ndarray:
        # pycma keys its asked solutions by a per-process hash; keeping the
        # pre-ask checkpoint lets a resumed process repeat this ask exactly.
        self._before_ask = (_encode(self._es), self.rng.bit_generator.state)
        self._asked = self._es.ask()
        return self.clip(np.array(self._asked))

    def _tell(self, X: np.ndarray, returns: np.ndarray) -> None:
        if self._asked is None:
            raise ValueError("tell() needs the candidates of the last ask()")
        self._es.tell(self._asked, (-returns).tolist())
        self._asked = None
        self._before_ask = None

    def stop_reasons(self) -> dict[str, Any]:
        """pycma's termination criteria that are met (``es.stop()``), e.g. ``{"tolfun": 1e-11}``."""
        return dict(self._es.stop())

    @property
    def mean(self) -> np.ndarray:
        return np.array(self._es.gp.pheno(self._es.mean, into_bounds=self._es.boundary_handler.repair), dtype=float)

    @property
    def sigma(self) -> float:
        """pycma's current overall step size."""
        return float(self._es.sigma)

    def _get_state(self) -> dict[str, Any]:
        if self._before_ask is not None:
            es_text, rng_state = self._before_ask
            return {"es": es_text, "pending_ask": True, "rng_before_ask": rng_state}
        return {"es": _encode(self._es), "pending_ask": False}

    def _set_state(self, state: dict[str, Any]) -> None:
        self._es = _decode(state["es"])
        self._es.opts["randn"].rng = self.rng
        self._asked = None
        self._before_ask = None
        if state["pending_ask"]:
            rng_after_ask = self.rng.bit_generator.state
            self.rng.bit_generator.state = state["rng_before_ask"]
            pending = self._pending
            self._ask()
            if pending is None or not np.array_equal(self.clip(np.array(self._asked)), pending):
                raise ValueError("state: the pending candidates do not match pycma's checkpoint")
            if self.rng.bit_generator.state != rng_after_ask:
                raise ValueError("state: the random generator does not match pycma's checkpoint")
