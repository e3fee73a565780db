"""Generalized Advantage Estimation (Schulman, Moritz, Levine, Jordan & Abbeel 2016).

``delta_t = r_t + gamma * V(s_{t+1}) - V(s_t)`` and
``A_t = sum_k (gamma * lambda)^k delta_{t+k}`` along one trajectory. What
follows the last step decides ``V(s_T)``: a *terminated* episode (the MDP's
own end: a fall, a crash) has no future, so ``V(s_T) = 0``; a *truncated*
one (a time limit, the end of the batch) would have gone on, so the future
is bootstrapped from ``V(s_T)`` of the final observation.
"""

from __future__ import annotations

import numpy as np


def gae(rewards: np.ndarray, values: np.ndarray, final_value: float, terminated: bool,
        gamma: float, lam: float) -> np.ndarray:
    """Advantages ``(T,)`` of one trajectory.

    ``values[t] = V(s_t)`` for its T steps; ``final_value = V(s_T)`` of the
    observation after the last step, used only when ``terminated`` is False.
    ``advantages + values`` are the lambda-returns (value-function targets).
    """
    rewards = np.asarray(rewards, dtype=float)
    values = np.asarray(values, dtype=float)
    if rewards.shape != values.shape or rewards.ndim != 1:
        raise ValueError(f"rewards and values must be equal-length vectors, got {rewards.shape} and {values.shape}")
    next_values = np.append(values[1:], 0.0 if terminated else float(final_value))
    deltas = rewards + gamma * next_values - values
    advantages = np.empty_like(deltas)
    running = 0.0
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * running
        advantages[t] = running
    return advantages
