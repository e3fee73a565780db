"""What the trajectory optimizers (TRPO, VPG, PPO) share: rollout requests, GAE advantages, the value baseline.

Usage of every subclass::

    opt = TRPO(GaussianMLP(obs_dim, act_dim), seed=0)          # or VPG(...), PPO(...)
    while timesteps < budget:
        request = opt.ask()                          # RolloutRequest
        trajectories = []
        for seeds, rng, steps in request.streams():  # one stream per rollout chunk
            trajectories += collect_trajectories(env, request.bind(opt.policy), seeds,
                                                 rng=rng, timesteps=steps, max_episode_steps=T)
        opt.tell(request, trajectories)              # simulators.rollout.Trajectory records
    opt.mean, opt.best, opt.stats, opt.state_dict()

One iteration: advantages by GAE(gamma, lambda) with the value baseline
(bootstrapped from V(final observation) where an episode was truncated, 0
where it terminated), standardized; the subclass's policy step on them
(observations normalized with the statistics frozen for the iteration); then
the baseline is fit to the lambda-returns of the batch and the observation
statistics take in the batch.
"""

from __future__ import annotations

import abc
import math
import threading
from dataclasses import dataclass
from typing import Any, ClassVar, Iterator, Sequence

import numpy as np

from polsearch.optimizers._baselines import LinearFeatureBaseline, MLPValueFunction, ValueBaseline, load_stats
from polsearch.optimizers._gae import gae
from polsearch.common.checks import check_choice, check_fraction, check_positive_float, check_positive_int
from polsearch.optimizers.base import (MAX_INNER_ITERATIONS, MAX_LAYER_WIDTH, MAX_LAYERS, CheckpointError, array_data,
                             check_interrupt, load_array, load_fields, load_float, load_int, load_rng_state, rng_data)
from polsearch.policies.linear import RunningStats
from polsearch.policies.mlp import BoundGaussianPolicy, GaussianPolicy, MLPMean, clip_observations

ADV_EPS = 1e-8


@dataclass
class RolloutRequest:
    """What :meth:`PolicyGradient.ask` wants collected: ``timesteps`` steps per chunk seed under ``params``.

    ``params`` is the full policy vector (mean parameters and log-std);
    ``obs_mean``/``obs_std`` the frozen observation normalization (None when
    off) and ``obs_clip`` the bound of the normalized observation (None: no
    clip). Each entry of ``seeds`` is one independent chunk of ``timesteps``
    steps (see :meth:`streams`); chunks may run in parallel, and the batch
    is the concatenation of their trajectories in chunk order.
    """

    iteration: int
    params: np.ndarray
    obs_mean: np.ndarray | None
    obs_std: np.ndarray | None
    seeds: list[int]
    timesteps: int
    obs_clip: float | None = None

    def bind(self, policy: GaussianPolicy) -> BoundGaussianPolicy:
        """The stochastic policy to roll out (``sample(obs, rng)``)."""
        return BoundGaussianPolicy(policy, self.params, self.obs_mean, self.obs_std, self.obs_clip)

    def streams(self) -> list[tuple[Iterator[int], np.random.Generator, int]]:
        """Per chunk: an endless iterator of episode scenario seeds, the action-noise generator, the steps."""
        out = []
        for seed in self.seeds:
            episode_ss, noise_ss = np.random.SeedSequence(seed).spawn(2)
            out.append((_seed_stream(np.random.default_rng(episode_ss)), np.random.default_rng(noise_ss),
                        self.timesteps))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "iteration": self.iteration,
            "params": self.params.tolist(),
            "obs_mean": None if self.obs_mean is None else self.obs_mean.tolist(),
            "obs_std": None if self.obs_std is None else self.obs_std.tolist(),
            "seeds": list(self.seeds),
            "timesteps": self.timesteps,
            "obs_clip": self.obs_clip,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RolloutRequest":
        """Inverse of :meth:`to_dict`."""
        arr = lambda v: None if v is None else np.asarray(v, dtype=float)  # noqa: E731
        return cls(int(data["iteration"]), arr(data["params"]), arr(data["obs_mean"]), arr(data["obs_std"]),
                   [int(s) for s in data["seeds"]], int(data["timesteps"]), data.get("obs_clip"))


@dataclass
class Batch:
    """One iteration's steps, concatenated over its trajectories, as the update sees them.

    ``observations`` raw (N, obs_dim); ``policy_observations`` as the policy
    saw them (normalized with the iteration's frozen statistics, clipped);
    ``actions`` as sampled; ``steps`` each row's time index in its episode;
    ``advantages`` by GAE (not standardized), ``targets`` the lambda-returns
    and ``values`` the baseline's predictions they were computed with.
    """

    observations: np.ndarray
    policy_observations: np.ndarray
    actions: np.ndarray
    steps: np.ndarray
    advantages: np.ndarray
    targets: np.ndarray
    values: np.ndarray


def _seed_stream(rng: np.random.Generator) -> Iterator[int]:
    while True:
        yield int(rng.integers(0, 2 ** 31 - 1))


def _check_sizes(name: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{name} must be a list of positive integers, got {value!r}")
    if len(value) > MAX_LAYERS:
        raise ValueError(f"{name} must have at most {MAX_LAYERS} layers, got {len(value)}")
    return tuple(check_positive_int(f"{name}[{i}]", v, maximum=MAX_LAYER_WIDTH) for i, v in enumerate(value))


class PolicyGradient(abc.ABC):
    """What TRPO, VPG and PPO share: rollout requests, GAE advantages, the value baseline, state; not a job itself.

    A subclass sets ``name`` and ``summary`` and implements :meth:`_policy_step`
    (how one batch's advantages change the policy parameters); it lists its own
    keyword-only hyperparameters and passes the rest on as ``**common``. One that
    trains its own value function with the policy (PPO) overrides :meth:`_update`,
    :meth:`_values` and :meth:`_make_baseline` instead, and may rescale the rewards
    it learns from (:meth:`_learning_rewards`).

    ``policy`` is a :class:`polsearch.policies.mlp.GaussianPolicy` (``GaussianMLP``, or
    an ``AffineInParamsMean`` such as the hover controller's gains); ``x0``
    its starting mean parameters (the mean function's default if omitted);
    the log-std starts at the policy's ``init_log_std``. ``mean`` and
    ``best[0]`` are mean-function parameters: the deterministic policy.

    Parameters
    ----------
    batch_timesteps: simulator steps collected per iteration (over all chunks).
    rollout_chunks: independent chunks the batch is split into, each of batch_timesteps // rollout_chunks steps with its own seed (they may run in parallel; the result does not depend on how).
    gamma: discount factor.
    gae_lambda: GAE lambda (0: one-step TD advantages, 1: Monte-Carlo returns minus the baseline).
    standardize_advantages: scale the batch's advantages to mean 0, std 1.
    normalize_observations: feed the policy (obs - mean) / std with running statistics, frozen during each iteration; not for affine-in-parameters means, whose gains refer to raw observations.
    observation_clip: clip each normalized observation to +-this (Stable-Baselines3's VecNormalize clip_obs, 10 in the RL Zoo's runs); null: no clip. Needs normalize_observations.
    learn_log_std: adapt the exploration noise (log-std) too; false keeps it at the policy's init_log_std and spends every step on the mean.
    baseline: value baseline: 'linear' (rllab feature regression) or 'mlp' (tanh MLP fit by Adam).
    value_hidden_sizes: hidden layer widths of the 'mlp' baseline (at most 8 layers of at most 4096).
    value_epochs: Adam passes over the batch per iteration for the 'mlp' baseline (at most 1000).
    value_learning_rate: Adam step size of the 'mlp' baseline.
    value_batch_size: Adam minibatch size of the 'mlp' baseline.
    """

    name: ClassVar[str]
    kind: ClassVar[str] = "trajectory"
    summary: ClassVar[str]
    # What a job spec sets besides the hyperparameters: how the job builds the policy (name -> default, text).
    policy_parameters: ClassVar[dict[str, tuple[Any, str]]] = {
        "hidden_sizes": ((64, 64), "tanh hidden layer widths of the GaussianMLP policy mean on gymnasium "
                                   "objectives ([] for a linear mean); not for helicopter-hover, whose mean is "
                                   "the hover controller with its gains"),
        "init": (None, "initial weights of the GaussianMLP mean on gymnasium objectives: 'orthogonal' (default; "
                       "gain sqrt(2) on hidden layers, 0.01 on the output, as Stable-Baselines3) or 'glorot'"),
        "init_log_std": (None, "initial log standard deviation of the Gaussian action noise (default: 0 for "
                               "gymnasium, log 0.05 = -3.0 for helicopter-hover: stick units)"),
    }

    def __init__(self, policy: GaussianPolicy, x0: Any = None, seed: int = 0, *,
                 batch_timesteps: int = 5000, rollout_chunks: int = 1, gamma: float = 0.99,
                 gae_lambda: float = 0.97, standardize_advantages: bool = True,
                 normalize_observations: bool = False, observation_clip: float | None = None,
                 learn_log_std: bool = True, baseline: str = "linear",
                 value_hidden_sizes: Sequence[int] = (64, 64), value_epochs: int = 5,
                 value_learning_rate: float = 1e-3, value_batch_size: int = 64) -> None:
        if not isinstance(policy, GaussianPolicy):
            raise ValueError(f"policy must be a policies.mlp.GaussianPolicy, got {type(policy).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.policy = policy
        self.seed = int(seed)
        self.batch_timesteps = check_positive_int("batch_timesteps", batch_timesteps)
        self.rollout_chunks = check_positive_int("rollout_chunks", rollout_chunks)
        if self.rollout_chunks > self.batch_timesteps:
            raise ValueError(f"rollout_chunks must be <= batch_timesteps ({self.batch_timesteps}), "
                             f"got {rollout_chunks!r}")
        self.gamma = check_fraction("gamma", gamma)
        self.gae_lambda = check_fraction("gae_lambda", gae_lambda, allow_zero=True)
        for name, flag in (("standardize_advantages", standardize_advantages),
                           ("normalize_observations", normalize_observations),
                           ("learn_log_std", learn_log_std)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        self.standardize_advantages = bool(standardize_advantages)
        self.normalize_observations = bool(normalize_observations)
        self.learn_log_std = bool(learn_log_std)
        if self.normalize_observations and not isinstance(policy.mean_function, MLPMean):
            raise ValueError("normalize_observations is only for MLP/linear GaussianMLP policies: the "
                             "parameters of an affine-in-parameters controller refer to raw observations")
        self.observation_clip = (None if observation_clip is None
                                 else check_positive_float("observation_clip", observation_clip))
        if self.observation_clip is not None and not self.normalize_observations:
            raise ValueError("observation_clip bounds normalized observations: it needs normalize_observations")
        self.baseline_kind = check_choice("baseline", baseline, ("linear", "mlp"))
        self.value_hidden_sizes = _check_sizes("value_hidden_sizes", value_hidden_sizes)
        self.value_epochs = check_positive_int("value_epochs", value_epochs, maximum=MAX_INNER_ITERATIONS)
        self.value_learning_rate = check_positive_float("value_learning_rate", value_learning_rate)
        self.value_batch_size = check_positive_int("value_batch_size", value_batch_size)

        self.rng = np.random.default_rng(self.seed)
        self.interrupt = threading.Event()  # set from another thread: tell raises UpdateInterrupted soon after
        self.x0 = self._check_x0(x0)
        self.params = policy.initial_params(self.rng, self.x0)
        self.baseline = self._make_baseline()
        self.obs_stats = RunningStats(policy.obs_dim)
        self.iteration = 0
        self.timesteps = 0
        self.episodes = 0
        self.history: list[dict[str, Any]] = []
        self._best_x: np.ndarray | None = None
        self._best_value = -math.inf
        self._best_norm: tuple[np.ndarray, np.ndarray] | None = None
        self._pending: RolloutRequest | None = None

    def _check_x0(self, x0: Any) -> np.ndarray | None:
        if x0 is None:
            return None
        try:
            arr = np.asarray(x0, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"x0 must be a list of {self.policy.n_mean_params} numbers") from None
        if arr.shape != (self.policy.n_mean_params,):
            raise ValueError(f"x0 must have shape ({self.policy.n_mean_params},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("x0 must be finite (no NaN or inf)")
        return arr.copy()

    def _make_baseline(self) -> ValueBaseline | None:
        if self.baseline_kind == "linear":
            return LinearFeatureBaseline(self.policy.obs_dim)
        return MLPValueFunction(self.policy.obs_dim, self.rng, hidden_sizes=self.value_hidden_sizes,
                                epochs=self.value_epochs, learning_rate=self.value_learning_rate,
                                batch_size=self.value_batch_size)

    def warm_start(self, *, log_std: Any = None, obs_mean: Any = None, obs_std: Any = None,
                   obs_count: int | None = None) -> None:
        """Take another run's exploration noise and observation normalization (before the first :meth:`ask`).

        ``log_std``: one per action (None keeps ``init_log_std``); ``obs_mean``,
        ``obs_std``, ``obs_count``: the normalization the starting parameters
        were trained under, required exactly when this run normalizes its
        observations. ``ValueError`` naming the part that does not fit.
        """
        if self.iteration or self._pending is not None:
            raise ValueError("warm_start comes before the first ask")
        mean_params, current = self.policy.split(self.params)
        if log_std is not None:
            noise = np.asarray(log_std, dtype=float)
            if noise.shape != current.shape or not np.all(np.isfinite(noise)):
                raise ValueError(f"log_std must be {current.size} finite numbers (one per action), got {noise.shape}")
            self.params = np.concatenate([mean_params, noise])
        given = obs_mean is not None and obs_std is not None and obs_count is not None
        if self.normalize_observations and not given:
            raise ValueError("the starting policy was trained on raw observations, and this run normalizes them "
                             "(normalize_observations): its parameters would not mean the same")
        if given and not self.normalize_observations:
            raise ValueError("the starting policy was trained on normalized observations: set normalize_observations")
        if given:
            mean, std = np.asarray(obs_mean, dtype=float), np.asarray(obs_std, dtype=float)
            shape = (self.policy.obs_dim,)
            if mean.shape != shape or std.shape != shape or not np.all(np.isfinite(mean)) or \
                    not np.all(np.isfinite(std)) or np.any(std <= 0) or int(obs_count) < 2:
                raise ValueError(f"the normalization must be {shape[0]} finite means and {shape[0]} positive stds "
                                 f"over at least 2 observations")
            self.obs_stats = RunningStats.from_dict({"count": int(obs_count), "mean": mean.tolist(),
                                                     "m2": (std * std * int(obs_count)).tolist()})

    # -- what the service reads ---------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of mean-function parameters (the deterministic policy's parameter vector)."""
        return self.policy.n_mean_params

    @property
    def mean(self) -> np.ndarray:
        """Current mean-function parameters: the deterministic (mean-action) policy."""
        return self.policy.split(self.params)[0].copy()

    @property
    def best(self) -> tuple[np.ndarray | None, float]:
        """``(mean parameters, value)`` of the iteration whose batch had the highest mean episode return.

        The value is the average return of the complete episodes the
        *stochastic* policy ran in that batch; ``(None, -inf)`` before any.
        """
        return (None if self._best_x is None else self._best_x.copy(), self._best_value)

    @property
    def done(self) -> bool:
        """Always False: no stopping rule of its own; the job budget ends it."""
        return False

    def stop_reasons(self) -> dict[str, Any]:
        """Always empty (see :attr:`done`)."""
        return {}

    @property
    def stats(self) -> dict[str, Any]:
        """Statistics of the last iteration (empty before the first); ``history`` holds them all."""
        return dict(self.history[-1]) if self.history else {}

    @property
    def observation_normalization(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(mean, std)`` the policy currently applies to observations, None when off."""
        if not self.normalize_observations:
            return None
        return self.obs_stats.mean.copy(), self.obs_stats.std.copy()

    @property
    def scoring_normalization(self) -> tuple[list[float], list[float], float | None] | None:
        """``(mean, std, clip)`` as plain lists for scoring the current mean policy, None when off."""
        norm = self.observation_normalization
        return None if norm is None else (norm[0].tolist(), norm[1].tolist(), self.observation_clip)

    @property
    def best_observation_normalization(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(mean, std)`` that go with ``best[0]`` (the normalization of that iteration), None when off."""
        return None if self._best_norm is None else (self._best_norm[0].copy(), self._best_norm[1].copy())

    # -- ask / tell -----------------------------------------------------------------
    def ask(self) -> RolloutRequest:
        """The rollouts wanted under the current policy (the same request again until told)."""
        if self._pending is None:
            seeds = [int(s) for s in self.rng.integers(0, 2 ** 63 - 1, size=self.rollout_chunks)]
            norm = self.observation_normalization
            self._pending = RolloutRequest(
                self.iteration, self.params.copy(), None if norm is None else norm[0],
                None if norm is None else norm[1], seeds, self.batch_timesteps // self.rollout_chunks,
                self.observation_clip)
        return RolloutRequest.from_dict(self._pending.to_dict())

    def tell(self, request: RolloutRequest, trajectories: Sequence[Any]) -> dict[str, Any]:
        """Update from the trajectories collected for ``request``; returns this iteration's statistics.

        Each trajectory has ``observations`` (T, obs_dim), ``actions``
        (T, act_dim) as sampled, ``rewards`` (T,), ``terminated`` (T,) with the
        last entry True when the episode terminated, ``final_observation`` and
        ``complete`` (as ``polsearch.simulators.rollout.Trajectory``).
        """
        if self._pending is None or request.to_dict() != self._pending.to_dict():
            raise ValueError("request must be the RolloutRequest returned by the last ask()")
        trajectories = self._check_trajectories(trajectories)
        obs = np.concatenate([tr.observations for tr in trajectories])
        check_interrupt(self.interrupt)
        advantages, targets, values = self._advantages(trajectories, request)
        batch = Batch(observations=obs, policy_observations=self._normalize(obs, request),
                      actions=np.concatenate([tr.actions for tr in trajectories]),
                      steps=np.concatenate([np.arange(len(tr.rewards)) for tr in trajectories]),
                      advantages=advantages, targets=targets, values=values)
        step_stats = self._update(batch)
        if self.normalize_observations:
            self.obs_stats.merge(RunningStats.of(obs))

        returns = [float(np.sum(tr.rewards)) for tr in trajectories if tr.complete]
        mean_return = float(np.mean(returns)) if returns else None
        if mean_return is not None and mean_return > self._best_value:
            self._best_value = mean_return
            self._best_x = self.policy.split(request.params)[0].copy()
            if request.obs_mean is not None:
                self._best_norm = (request.obs_mean.copy(), request.obs_std.copy())
        self.iteration += 1
        self.timesteps += int(obs.shape[0])
        self.episodes += len(returns)
        stats = {
            "iteration": self.iteration,
            "timesteps": self.timesteps,
            "batch_timesteps": int(obs.shape[0]),
            "episodes": len(returns),
            "mean_return": mean_return,
            **step_stats,
            "explained_variance": _explained_variance(values, targets),
        }
        self.history.append(stats)
        self._pending = None
        return dict(stats)

    def _check_trajectories(self, trajectories: Sequence[Any]) -> list[Any]:
        trajectories = list(trajectories)
        if not trajectories:
            raise ValueError("trajectories must not be empty")
        for i, tr in enumerate(trajectories):
            T = np.asarray(tr.rewards).shape[0]
            shapes = {
                "observations": (np.shape(tr.observations), (T, self.policy.obs_dim)),
                "actions": (np.shape(tr.actions), (T, self.policy.act_dim)),
                "terminated": (np.shape(tr.terminated), (T,)),
                "final_observation": (np.shape(tr.final_observation), (self.policy.obs_dim,)),
            }
            if T == 0:
                raise ValueError(f"trajectories[{i}] has no steps")
            for field, (got, want) in shapes.items():
                if got != want:
                    raise ValueError(f"trajectories[{i}].{field} must have shape {want}, got {got}")
            for field in ("observations", "actions", "rewards", "final_observation"):
                if not np.all(np.isfinite(getattr(tr, field))):
                    raise ValueError(f"trajectories[{i}].{field} must be finite")
        return trajectories

    def _normalize(self, obs: np.ndarray, request: RolloutRequest) -> np.ndarray:
        if request.obs_mean is None:
            return obs
        return clip_observations((obs - request.obs_mean) / request.obs_std, request.obs_clip)

    def _update(self, batch: "Batch") -> dict[str, Any]:
        """Change the policy (and the baseline) from one batch; the step's statistics (``value_loss`` among them).

        By default: the batch's advantages standardized if asked, the subclass's
        :meth:`_policy_step`, then the baseline fit to the lambda-returns.
        """
        advantages = batch.advantages
        if self.standardize_advantages:
            advantages = (advantages - advantages.mean()) / (advantages.std() + ADV_EPS)
        stats = self._policy_step(batch.policy_observations, batch.actions, advantages)
        check_interrupt(self.interrupt)
        self.baseline.fit(batch.observations, batch.steps, batch.targets, self.rng, interrupt=self.interrupt)
        predictions = self.baseline.predict(batch.observations, batch.steps)
        return {**stats, "value_loss": float(np.mean((predictions - batch.targets) ** 2))}

    def _values(self, observations: np.ndarray, steps: np.ndarray, request: RolloutRequest) -> np.ndarray:
        """The baseline's ``V(s_t)`` of raw observations at their time steps (under ``request``'s normalization)."""
        return self.baseline.predict(observations, steps)

    def _learning_rewards(self, trajectories: list[Any]) -> list[np.ndarray]:
        """The rewards the advantages are computed from, per trajectory: the rewards as received by default."""
        return [tr.rewards for tr in trajectories]

    def _advantages(self, trajectories: list[Any],
                    request: RolloutRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """GAE advantages, lambda-return targets and the baseline's values, concatenated over trajectories."""
        advs, values = [], []
        for tr, rewards in zip(trajectories, self._learning_rewards(trajectories)):
            T = rewards.shape[0]
            v = self._values(tr.observations, np.arange(T), request)
            terminated = bool(tr.terminated[-1])
            final = 0.0 if terminated else float(self._values(tr.final_observation[None, :], np.array([T]),
                                                              request)[0])
            advs.append(gae(rewards, v, final, terminated, self.gamma, self.gae_lambda))
            values.append(v)
        adv, val = np.concatenate(advs), np.concatenate(values)
        return adv, adv + val, val

    def _log_prob_gradient(self, obs: np.ndarray, actions: np.ndarray,
                           advantages: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``log pi_old(a|s)`` per step and the gradient of the surrogate ``mean(ratio * A)`` at the old parameters.

        With ``learn_log_std`` off the log-std part of the gradient is zero.
        """
        policy, old = self.policy, self.params
        logp_old = policy.log_prob(old, obs, actions)
        grad = policy.log_prob_grad(old, obs, actions, advantages / obs.shape[0])
        if not self.learn_log_std:  # F is block-diagonal (mean | log-std): the step keeps log-std fixed
            grad[policy.n_mean_params:] = 0.0
        return logp_old, grad

    def _policy_step(self, obs: np.ndarray, actions: np.ndarray, advantages: np.ndarray) -> dict[str, Any]:
        """Change ``self.params`` from one batch (normalized observations, sampled actions, advantages);
        the step's statistics (``entropy`` among them). What the default :meth:`_update` calls: a
        subclass implements it, or overrides :meth:`_update` (PPO)."""
        raise NotImplementedError(f"{type(self).__name__} implements neither _policy_step nor _update")

    def _step_state(self) -> dict[str, Any]:
        """The subclass's own state for :meth:`state_dict` (none by default)."""
        return {}

    def _load_step_state(self, state: Any) -> None:
        """Inverse of :meth:`_step_state`, checking the fields (named ``step.<name>``)."""
        load_fields(state, "step", ())

    # -- serialization ------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """A JSON-able snapshot (plain data) from which :meth:`load_state_dict` resumes exactly."""
        return {
            "algorithm": self.name,
            "n_params": self.policy.n_params,
            "iteration": self.iteration,
            "timesteps": self.timesteps,
            "episodes": self.episodes,
            "rng": rng_data(self.rng),
            "params": array_data(self.params),
            "baseline": None if self.baseline is None else self.baseline.state_dict(),
            "obs_stats": self.obs_stats.to_dict(),
            "best_x": None if self._best_x is None else array_data(self._best_x),
            "best_value": self._best_value if math.isfinite(self._best_value) else None,
            "best_norm": None if self._best_norm is None else [array_data(a) for a in self._best_norm],
            "pending": None if self._pending is None else self._pending.to_dict(),
            "history": [dict(h) for h in self.history],
            "step": self._step_state(),
        }

    def load_state_dict(self, state: Any) -> None:
        """Restore a snapshot taken by :meth:`state_dict` on an optimizer built with the same arguments.

        Only plain data is accepted and every field is checked first: anything
        else raises :class:`polsearch.optimizers.base.CheckpointError` (a ``ValueError``)
        naming the field. After a refused state, build a new optimizer.
        """
        fields = load_fields(state, "state", _STATE_FIELDS, ("step",))
        if fields["algorithm"] != self.name or fields["n_params"] != self.policy.n_params:
            raise CheckpointError(f"{'algorithm' if fields['algorithm'] != self.name else 'n_params'}: the state is "
                                  f"for {fields['algorithm']!r:.40} with {fields['n_params']!r:.20} policy "
                                  f"parameters, not {self.name!r} with {self.policy.n_params}")
        obs_dim, n_mean = self.policy.obs_dim, self.policy.n_mean_params
        counters = {name: load_int(fields[name], name) for name in ("iteration", "timesteps", "episodes")}
        rng_state = load_rng_state(self.rng, fields["rng"], "rng")
        params = load_array(fields["params"], "params", (self.policy.n_params,))
        obs_stats = load_stats(fields["obs_stats"], "obs_stats", obs_dim)
        best_x = load_array(fields["best_x"], "best_x", (n_mean,), optional=True)
        best_value = load_float(fields["best_value"], "best_value", optional=True)
        best_norm = fields["best_norm"]
        if best_norm is not None:
            if not isinstance(best_norm, list) or len(best_norm) != 2:
                raise CheckpointError(f"best_norm: must be [mean, std] or null, got {best_norm!r:.60}")
            best_norm = tuple(load_array(a, f"best_norm[{i}]", (obs_dim,)) for i, a in enumerate(best_norm))
        pending = None if fields["pending"] is None else self._load_request(fields["pending"], "pending")
        history = _load_history(fields["history"], "history")
        if self.baseline is None:  # the subclass's value function is in its step state
            if fields["baseline"] is not None:
                raise CheckpointError(f"baseline: must be null for {self.name}, got {fields['baseline']!r:.60}")
        else:
            self.baseline.load_state_dict(fields["baseline"], "baseline")
        self._load_step_state(fields.get("step", {}))
        self.iteration, self.timesteps, self.episodes = (counters[k] for k in ("iteration", "timesteps", "episodes"))
        self.rng.bit_generator.state = rng_state
        self.params, self.obs_stats = params, obs_stats
        self._best_x, self._best_norm = best_x, best_norm
        self._best_value = -math.inf if best_value is None else best_value
        self._pending, self.history = pending, history

    def _load_request(self, value: Any, field: str) -> RolloutRequest:
        """A pending :class:`RolloutRequest` from its ``to_dict`` form, every field checked."""
        value = load_fields(value, field, ("iteration", "params", "obs_mean", "obs_std", "seeds", "timesteps"),
                            ("obs_clip",))
        obs_dim = self.policy.obs_dim
        seeds = value["seeds"]
        if not isinstance(seeds, list) or not seeds:
            raise CheckpointError(f"{field}.seeds: must be a non-empty list of seeds, got {seeds!r:.60}")
        return RolloutRequest(
            load_int(value["iteration"], f"{field}.iteration"),
            load_array(value["params"], f"{field}.params", (self.policy.n_params,)),
            load_array(value["obs_mean"], f"{field}.obs_mean", (obs_dim,), optional=True),
            load_array(value["obs_std"], f"{field}.obs_std", (obs_dim,), optional=True),
            [load_int(s, f"{field}.seeds[{i}]") for i, s in enumerate(seeds)],
            load_int(value["timesteps"], f"{field}.timesteps", minimum=1),
            load_float(value.get("obs_clip"), f"{field}.obs_clip", optional=True, finite=True))


_STATE_FIELDS = ("algorithm", "n_params", "iteration", "timesteps", "episodes", "rng", "params", "baseline",
                 "obs_stats", "best_x", "best_value", "best_norm", "pending", "history")


def _load_history(value: Any, field: str) -> list[dict[str, Any]]:
    """The per-iteration statistics: a list of objects of numbers, strings, booleans and nulls."""
    if not isinstance(value, list):
        raise CheckpointError(f"{field}: must be a list of objects, got {value!r:.60}")
    for i, row in enumerate(value):
        if not isinstance(row, dict):
            raise CheckpointError(f"{field}[{i}]: must be an object, got {row!r:.60}")
        for key, v in row.items():
            if not isinstance(key, str) or not (v is None or isinstance(v, (bool, int, float, str))):
                raise CheckpointError(f"{field}[{i}].{key}: must be a number, string, boolean or null, got {v!r:.60}")
    return [dict(row) for row in value]


def _explained_variance(predictions: np.ndarray, targets: np.ndarray) -> float | None:
    """``1 - Var[targets - predictions] / Var[targets]``; None when the targets do not vary."""
    var = float(np.var(targets))
    if var == 0:
        return None
    return float(1.0 - np.var(targets - predictions) / var)
