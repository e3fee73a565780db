"""A job's PEGASUS scenario seeds: functions of the job seed and the iteration index, nothing else.

So a job resumed from its checkpoint evaluates its candidates on exactly
the scenarios the interrupted run would have used.
"""

from __future__ import annotations

import numpy as np

TRAIN_SEED_RANGE = (0, 2**30)
VALIDATION_SEED_RANGE = (2**30, 2**31)


def training_seeds(seed: int, count: int, iteration: int | None = None) -> list[int]:
    """The job's PEGASUS training scenarios: fixed (``iteration=None``) or resampled for ``iteration``.

    Training and validation seeds come from disjoint ranges, so the held-out
    set never overlaps a training set, fixed or resampled.
    """
    key = [seed, 0] if iteration is None else [seed, 2, iteration]
    return _draw(np.random.default_rng(key), count, TRAIN_SEED_RANGE)


def validation_seeds(seed: int, count: int) -> list[int]:
    """The job's held-out validation scenarios (fixed for the whole job)."""
    return _draw(np.random.default_rng([seed, 1]), count, VALIDATION_SEED_RANGE)


def _draw(rng: np.random.Generator, count: int, bounds: tuple[int, int]) -> list[int]:
    """``count`` distinct integers in ``[low, high)``."""
    low, high = bounds
    return [int(v) + low for v in rng.choice(high - low, size=count, replace=False)]


class Scenarios:
    """The seeds of one job: a training set per iteration (fixed or resampled) and the validation set.

    ``pegasus`` is the job spec's ``pegasus`` section (``scenarios``, ``validation``, ``resample`` and
    ``validation_seed``, the seed of the held-out set when it is not the job's own: a study's jobs share one).
    """

    def __init__(self, seed: int, pegasus: object) -> None:
        self.seed = seed
        self.count, self.resample = pegasus.scenarios, pegasus.resample
        self.fixed = training_seeds(seed, self.count)
        held_out_seed = pegasus.validation_seed
        self.validation = validation_seeds(seed if held_out_seed is None else held_out_seed, pegasus.validation)

    def training(self, index: int) -> list[int]:
        """The training seeds of iteration ``index``."""
        return training_seeds(self.seed, self.count, index) if self.resample else list(self.fixed)
