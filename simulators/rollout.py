"""Episode rollouts: a policy, an environment and a scenario seed become a return."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from simulators.objective import Objective, ScenarioResult, to_result


def run_episode(env: Any, act: Callable[[np.ndarray], np.ndarray], seed: int,
                max_steps: int | None = None) -> tuple[float, int, dict[str, Any]]:
    """Run one episode of ``env`` (Gymnasium API) from ``reset(seed=seed)``.

    Returns ``(total reward, steps, info of the last step)``. Stops on
    termination, truncation or after ``max_steps``.
    """
    obs, info = env.reset(seed=int(seed))
    total, steps = 0.0, 0
    while max_steps is None or steps < max_steps:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return total, steps, info


def evaluate(objective: Objective, theta: Any, seeds: Sequence[int]) -> list[ScenarioResult]:
    """Evaluate ``theta`` on every scenario seed; one :class:`ScenarioResult` per seed."""
    theta = np.asarray(theta, dtype=float)
    return [to_result(objective.evaluate(theta, int(s))) for s in seeds]
