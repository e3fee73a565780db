"""Plain-object plugins for tests/test_plugins.py, registered through ``POLSEARCH_PLUGINS``.

Nothing in the test process imports this module: a test checks that naming it
in a request does not make the server import it either.
"""

from __future__ import annotations

import numpy as np


class Bowl:
    """A plugin without the Objective base that minimizes: ``|theta - center|^2`` plus a seeded offset.

    Parameters
    ----------
    center: the minimizer, the same in every coordinate.
    dimension: number of parameters.
    """

    direction = "minimize"

    def __init__(self, center: float = 1.5, dimension: int = 3) -> None:
        self.center, self.dimension = float(center), int(dimension)

    def evaluate(self, theta: np.ndarray, seed: int) -> dict:
        offset = np.random.default_rng(seed).uniform(0.0, 0.01)
        return {"value": float(np.sum((theta - self.center) ** 2) + offset), "offset": offset}


def bowl(center: float = 1.5) -> Bowl:
    """A factory function (not a class) returning a :class:`Bowl` in 3 dimensions.

    Parameters
    ----------
    center: the minimizer, the same in every coordinate.
    """
    return Bowl(center, 3)


class Sideways(Bowl):
    """A plugin whose direction is neither maximize nor minimize: refused at submission."""

    direction = "sideways"
