"""The ``gymnasium`` objective: a linear policy on a Gymnasium MuJoCo task.

The return of ``theta`` on scenario seed ``s`` is the (optionally shifted)
reward sum of one episode from ``env.reset(seed=s)``, run on the bare
environment of :mod:`simulators.locomotion` with the spec's time limit (by
:mod:`simulators.mujoco_episode`: its own step loop on Hopper, Walker2d,
Swimmer and HalfCheetah v5, ``env.step`` elsewhere), so it equals the return
through ``gymnasium.make(env_id)`` bit for bit.

With ``normalize_obs`` the policy sees ``(obs - mean) / std`` (ARS V2): every
rollout reports the statistics of the observations it fed the policy in
``ScenarioResult.extra["obs_stats"]``; the runner passes the *training*
results of each iteration to :meth:`GymnasiumObjective.update`, which merges
them into the running statistics; evaluation always uses the statistics the
object holds, frozen. :meth:`GymnasiumObjective.metadata` is what to store
beside the best parameters; :func:`policy_from_metadata` turns both back into
a :class:`policies.linear.LinearPolicy`.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np

from policies.linear import LinearPolicy, RunningStats, parameter_count
from simulators.locomotion import check_env_id, get_env, max_episode_steps
from simulators.mujoco_episode import episode_runner
from simulators.objective import Objective, ScenarioResult
from simulators.rollout import StochasticPolicy, Trajectory, collect_trajectories

POLICIES = ("linear",)
MAX_EPISODE_STEPS = 100_000
"""Upper limit of ``episode_steps`` (a request can not ask for endless episodes)."""


class GymnasiumObjective(Objective):
    """Return of a linear policy on a Gymnasium MuJoCo task, one episode per scenario seed.

    Parameters
    ----------
    env_id: registered Gymnasium MuJoCo id (Swimmer-v5, Hopper-v5, HalfCheetah-v5, Walker2d-v5, Ant-v5, ...).
    policy: policy structure; "linear": theta is the row-major (act_dim x obs_dim) matrix, then the bias.
    bias: add a bias vector to the linear policy (act_dim more parameters).
    normalize_obs: ARS-style running observation normalization, updated from training rollouts only and frozen for evaluation.
    episode_steps: time limit per episode in steps (default: the spec's max_episode_steps, as gymnasium.make applies).
    reward_shift: subtracted from every step's reward in the optimized return (ARS subtracts the alive bonus, e.g. 1.0 on Hopper, Walker2d and Ant); metrics["episode_return"] stays unshifted.
    """

    name = "gymnasium"

    def __init__(self, env_id: str = "Hopper-v5", policy: str = "linear", bias: bool = False,
                 normalize_obs: bool = True, episode_steps: int | None = None,
                 reward_shift: float = 0.0) -> None:
        check_env_id(env_id)
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(map(repr, POLICIES))}, got {policy!r}")
        for pname, flag in (("bias", bias), ("normalize_obs", normalize_obs)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{pname} must be true or false, got {flag!r}")
        if episode_steps is None:
            episode_steps = max_episode_steps(env_id)
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) \
                or not 1 <= episode_steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"episode_steps must be an integer in [1, {MAX_EPISODE_STEPS}], "
                             f"got {episode_steps!r}")
        if isinstance(reward_shift, bool) or not isinstance(reward_shift, (int, float, np.number)) \
                or not math.isfinite(reward_shift):
            raise ValueError(f"reward_shift must be a finite number, got {reward_shift!r}")
        env = get_env(env_id)
        self.env_id = env_id
        self.policy = policy
        self.bias = bool(bias)
        self.normalize_obs = bool(normalize_obs)
        self.episode_steps = int(episode_steps)
        self.reward_shift = float(reward_shift)
        self.obs_dim = int(env.observation_space.shape[0])
        self.act_dim = int(env.action_space.shape[0])
        self.action_low = np.array(env.action_space.low, dtype=float)
        self.action_high = np.array(env.action_space.high, dtype=float)
        self.dimension = parameter_count(self.obs_dim, self.act_dim, self.bias)
        self.obs_stats = RunningStats(self.obs_dim)

    def make_policy(self, theta: np.ndarray) -> LinearPolicy:
        """The policy of ``theta`` with the current (frozen) observation normalization."""
        theta = np.asarray(theta, dtype=float)
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta must be finite")
        return LinearPolicy.from_theta(theta, self.obs_dim, self.act_dim, self.action_low,
                                       self.action_high, bias=self.bias,
                                       stats=self.obs_stats if self.normalize_obs else None)

    def evaluate(self, theta: np.ndarray, seed: int) -> ScenarioResult:
        episode = episode_runner(self.env_id)(self.make_policy(theta), int(seed), self.episode_steps)
        extra = {}
        if self.normalize_obs and np.all(np.isfinite(episode.observations)):
            extra["obs_stats"] = RunningStats.of(episode.observations).to_dict()
        return ScenarioResult(value=episode.total - self.reward_shift * episode.steps,
                              steps=episode.steps,
                              metrics={"episode_return": episode.total, "terminated": episode.terminated},
                              extra=extra)

    def update(self, results: Sequence[ScenarioResult]) -> None:
        """Merge the observation statistics of training rollouts (in the order given)."""
        if not self.normalize_obs:
            return
        for result in results:
            stats = result.extra.get("obs_stats")
            if stats is not None:
                self.obs_stats.merge(RunningStats.from_dict(stats))

    def state_dict(self) -> dict[str, Any]:
        return {"obs_stats": self.obs_stats.to_dict()} if self.normalize_obs else {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if not self.normalize_obs:
            return
        if "obs_stats" not in state:
            raise ValueError("state must have 'obs_stats'")
        stats = RunningStats.from_dict(state["obs_stats"])
        if stats.dim != self.obs_dim:
            raise ValueError(f"obs_stats has dimension {stats.dim}, {self.env_id} observations {self.obs_dim}")
        self.obs_stats = stats

    def metadata(self) -> dict[str, Any]:
        """Everything needed beside theta to act: the env, the layout and the frozen normalization."""
        policy = self.make_policy(np.zeros(self.dimension)).to_dict()
        del policy["matrix"], policy["bias"]
        return {"env_id": self.env_id, "episode_steps": self.episode_steps,
                "policy": {**policy, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                           "bias": self.bias},
                **self.state_dict()}

    def trajectories(self, policy: StochasticPolicy, seeds: Iterable[int], *, seed: int,
                     timesteps: int | None = None, episodes: int | None = None) -> list[Trajectory]:
        """Stochastic rollouts for gradient methods (see :func:`simulators.rollout.collect_trajectories`).

        ``policy.sample`` draws from ``np.random.default_rng(seed)``; rewards are
        unshifted and observations raw (the policy normalizes if it wants to).
        """
        return collect_trajectories(get_env(self.env_id), policy, seeds,
                                    rng=np.random.default_rng(seed),
                                    max_episode_steps=self.episode_steps,
                                    timesteps=timesteps, episodes=episodes)


def policy_from_metadata(metadata: dict[str, Any], theta: Sequence[float]) -> LinearPolicy:
    """The :class:`LinearPolicy` of stored best parameters ``theta`` and their ``metadata``."""
    try:
        spec = metadata["policy"]
        obs_dim, act_dim, bias = spec["obs_dim"], spec["act_dim"], spec["bias"]
    except (KeyError, TypeError):
        raise ValueError("metadata must have policy.obs_dim, policy.act_dim and policy.bias") from None
    stats = RunningStats.from_dict(metadata["obs_stats"]) if "obs_stats" in metadata else None
    return LinearPolicy.from_theta(np.asarray(theta, dtype=float), obs_dim, act_dim,
                                   spec["action_low"], spec["action_high"], bias=bias, stats=stats)
