"""Proximal Policy Optimization with GAE, in numpy: the clipped surrogate or the adaptive KL penalty.

Schulman, Wolski, Dhariwal, Radford & Klimov 2017, "Proximal Policy
Optimization Algorithms". Each iteration collects ``batch_timesteps`` steps
(the horizon) and makes ``epochs`` passes of minibatch Adam over them, on one
loss of the policy and its value function together::

    loss = -surrogate - ent_coef * entropy + vf_coef * mean((V(s) - R)^2)

with the global gradient norm clipped to ``max_grad_norm``. The surrogate is

- ``"clip"``: ``mean(min(r A, clip(r, 1 - eps, 1 + eps) A))``, ``r`` the ratio
  of the new policy's probability of the sampled action to the old one's;
- ``"kl_penalty"``: ``mean(r A) - beta * KL(old || new)``, ``beta`` halved after
  an iteration whose measured KL was below ``kl_target / 1.5`` and doubled when
  above ``1.5 kl_target`` (the paper's section 4).

What the continuous-control references (OpenAI Baselines ``ppo2``, CleanRL,
Stable-Baselines3 with the RL Zoo's settings) also rely on, and PPO does here:
advantages standardized per minibatch; observations normalized with running
statistics and clipped to +-10; rewards divided by the running std of the
discounted return (clipped to +-10); orthogonal initialization; a
state-independent log-std; the sampled action's log-probability trained while
the environment gets it clipped; bootstrapping at time-limit truncation. The
running statistics are frozen for the length of an iteration (rollout chunks
may run in parallel), where the references update them every step.

The value function is a tanh MLP of its own (``value_hidden_sizes``) on the
policy's normalized observations, trained with the policy; everything else
(rollouts, GAE, observation statistics, the best, checkpoints) is
:class:`polsearch.optimizers._policy_gradient.PolicyGradient`'s.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Sequence

import numpy as np

from polsearch.optimizers._adam import AdamMoments
from polsearch.optimizers._baselines import load_stats
from polsearch.optimizers._policy_gradient import ADV_EPS, Batch, PolicyGradient, RolloutRequest
from polsearch.common.checks import check_bool, check_choice, check_positive_float, check_positive_int
from polsearch.optimizers.base import (MAX_INNER_ITERATIONS, array_data, check_interrupt, load_array, load_fields,
                                       load_float)
from polsearch.policies.linear import RunningStats
from polsearch.policies.mlp import LOG_2PI, GaussianPolicy, MLPMean, RowMean

__all__ = ["PPO", "clipped_surrogate", "adapt_kl_beta"]

OBJECTIVES = ("clip", "kl_penalty")
ADAM_EPS = 1e-5  # Stable-Baselines3's PPO (and Baselines' ppo2) use Adam with eps 1e-5
KL_EARLY_STOP_FACTOR = 1.5  # an epoch loop stops once a minibatch's approximate KL passes 1.5 x target_kl


def clipped_surrogate(ratio: np.ndarray, advantages: np.ndarray, clip_range: float) -> tuple[float, np.ndarray]:
    """``mean(min(r A, clip(r, 1-eps, 1+eps) A))`` and ``d/dr`` of it per sample.

    The derivative is ``A / N`` where the unclipped term is the smaller one
    (or ``r`` lies inside the range) and 0 where the clip holds the term.
    """
    n = ratio.shape[0]
    unclipped = ratio * advantages
    clipped = np.clip(ratio, 1.0 - clip_range, 1.0 + clip_range) * advantages
    active = (unclipped <= clipped) | ((ratio >= 1.0 - clip_range) & (ratio <= 1.0 + clip_range))
    return float(np.mean(np.minimum(unclipped, clipped))), np.where(active, advantages, 0.0) / n


def _log_prob(diff: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    """``log N(a; mu, diag(exp(log_std))^2)`` per row from ``diff = a - mu``."""
    return -0.5 * np.sum(diff ** 2 * np.exp(-2.0 * log_std), axis=1) - np.sum(log_std) - 0.5 * log_std.size * LOG_2PI


def adapt_kl_beta(beta: float, kl: float, kl_target: float) -> float:
    """The KL penalty coefficient after an iteration whose mean KL was ``kl`` (the paper's rule)."""
    if kl < kl_target / 1.5:
        return beta / 2.0
    if kl > kl_target * 1.5:
        return beta * 2.0
    return beta


class PPO(PolicyGradient):
    """PPO with GAE: epochs of minibatch Adam on the clipped (or KL-penalized) surrogate and the value loss.

    ``policy``, ``x0``, ``seed`` and the rollout settings (batch, chunks, GAE,
    observation normalization, log-std learning) are
    :class:`polsearch.optimizers._policy_gradient.PolicyGradient`'s; the
    defaults are the PPO paper's MuJoCo settings (and the RL Zoo's).

    Parameters
    ----------
    objective: 'clip' (the clipped surrogate) or 'kl_penalty' (the surrogate minus beta * KL, beta adapted to kl_target).
    clip_range: epsilon of the clipped surrogate (objective 'clip').
    kl_target: d_targ, the KL per iteration the penalty's beta is adapted to hold (objective 'kl_penalty').
    kl_beta: the penalty coefficient beta of the first iteration (objective 'kl_penalty'); halved or doubled after each.
    target_kl: stop an iteration's epochs once a minibatch's approximate KL exceeds 1.5 x this (null: never), as Stable-Baselines3's target_kl.
    epochs: passes over the batch per iteration (at most 1000).
    minibatch_size: steps per Adam step.
    learning_rate: Adam step size of the policy and the value function.
    anneal_timesteps: decay the step size linearly to 0 at this many timesteps (the job's budget, for the references' annealing); null: constant.
    normalize_advantage: standardize the advantages within each minibatch.
    vf_coef: weight of the value loss in the joint loss.
    ent_coef: weight of the entropy bonus.
    clip_range_vf: clip each value prediction to within this of the batch's old prediction, taking the larger of the clipped and unclipped losses (Baselines' ppo2); null: no clip.
    max_grad_norm: clip the global norm of the joint gradient (policy and value function) to this.
    normalize_rewards: learn from rewards divided by the running std of the discounted return (VecNormalize's norm_reward); reported returns stay raw.
    reward_clip: clip each scaled reward to +-this (with normalize_rewards).
    value_hidden_sizes: tanh hidden layer widths of the value function (at most 8 layers of at most 4096).
    batch_timesteps: simulator steps collected per iteration, the horizon (over all chunks).
    rollout_chunks: independent chunks the batch is split into, each of batch_timesteps // rollout_chunks steps with its own seed (they may run in parallel; the result does not depend on how).
    gamma: discount factor.
    gae_lambda: GAE lambda.
    normalize_observations: feed the policy and the value function (obs - mean) / std with running statistics, frozen during each iteration; null: on for MLP policies, off for affine-in-parameters means (the hover controller, whose gains refer to raw observations).
    observation_clip: clip each normalized observation to +-this (applies only when observations are normalized); null: no clip.
    learn_log_std: adapt the exploration noise (log-std) too; false keeps it at the policy's init_log_std.
    """

    name: ClassVar[str] = "ppo"
    summary: ClassVar[str] = ("Proximal Policy Optimization with GAE: epochs of minibatch Adam on the clipped "
                              "(or adaptive-KL) surrogate of a Gaussian policy and its value function (learns "
                              "from trajectories).")

    def __init__(self, policy: GaussianPolicy, x0: Any = None, seed: int = 0, *, objective: str = "clip",
                 clip_range: float = 0.2, kl_target: float = 0.01, kl_beta: float = 1.0,
                 target_kl: float | None = None, epochs: int = 10, minibatch_size: int = 64,
                 learning_rate: float = 3e-4, anneal_timesteps: int | None = None,
                 normalize_advantage: bool = True, vf_coef: float = 0.5, ent_coef: float = 0.0,
                 clip_range_vf: float | None = None, max_grad_norm: float = 0.5, normalize_rewards: bool = True,
                 reward_clip: float = 10.0, value_hidden_sizes: Sequence[int] = (64, 64),
                 batch_timesteps: int = 2048, rollout_chunks: int = 1, gamma: float = 0.99,
                 gae_lambda: float = 0.95, normalize_observations: bool | None = None,
                 observation_clip: float | None = 10.0, learn_log_std: bool = True) -> None:
        self.objective = check_choice("objective", objective, OBJECTIVES)
        self.clip_range = check_positive_float("clip_range", clip_range, maximum=1.0)
        self.kl_target = check_positive_float("kl_target", kl_target)
        self.kl_beta = check_positive_float("kl_beta", kl_beta)
        self.target_kl = None if target_kl is None else check_positive_float("target_kl", target_kl)
        self.epochs = check_positive_int("epochs", epochs, maximum=MAX_INNER_ITERATIONS)
        self.minibatch_size = check_positive_int("minibatch_size", minibatch_size)
        self.learning_rate = check_positive_float("learning_rate", learning_rate)
        self.anneal_timesteps = (None if anneal_timesteps is None
                                 else check_positive_int("anneal_timesteps", anneal_timesteps))
        self.normalize_advantage = check_bool("normalize_advantage", normalize_advantage)
        self.vf_coef = check_positive_float("vf_coef", vf_coef)
        self.ent_coef = check_positive_float("ent_coef", ent_coef, allow_zero=True)
        self.clip_range_vf = None if clip_range_vf is None else check_positive_float("clip_range_vf", clip_range_vf)
        self.max_grad_norm = check_positive_float("max_grad_norm", max_grad_norm)
        self.normalize_rewards = check_bool("normalize_rewards", normalize_rewards)
        self.reward_clip = check_positive_float("reward_clip", reward_clip)
        if normalize_observations is None:
            normalize_observations = isinstance(getattr(policy, "mean_function", None), MLPMean)
        elif not isinstance(normalize_observations, (bool, np.bool_)):
            raise ValueError(f"normalize_observations must be true, false or null, got {normalize_observations!r}")
        super().__init__(policy, x0, seed, batch_timesteps=batch_timesteps, rollout_chunks=rollout_chunks,
                         gamma=gamma, gae_lambda=gae_lambda, standardize_advantages=False,
                         normalize_observations=bool(normalize_observations),
                         observation_clip=observation_clip if normalize_observations else None,
                         learn_log_std=learn_log_std, value_hidden_sizes=value_hidden_sizes)
        self.value_net = MLPMean(policy.obs_dim, 1, self.value_hidden_sizes, output_scale=1.0)
        self.value_params = self.value_net.initial_params(self.rng)
        self.adam = AdamMoments(self.params.size + self.value_params.size, eps=ADAM_EPS)
        self.beta = self.kl_beta
        self.return_stats = RunningStats(1)

    # -- what PPO changes in the shared iteration -------------------------------------------
    def _make_baseline(self) -> None:
        """None: PPO's value function is its own network, trained with the policy in :meth:`_update`."""
        return None

    def _values(self, observations: np.ndarray, steps: np.ndarray, request: RolloutRequest) -> np.ndarray:
        """``V(s)`` of the value network on the observations normalized as the policy sees them."""
        return self.value_net.forward(self.value_params, self._normalize(observations, request))[0][:, 0]

    def _learning_rewards(self, trajectories: list[Any]) -> list[np.ndarray]:
        """Rewards divided by the running std of the discounted return (which takes in this batch first)."""
        if not self.normalize_rewards:
            return [tr.rewards for tr in trajectories]
        discounted = []
        for tr in trajectories:  # every trajectory starts an episode: the discounted return restarts at 0
            running, out = 0.0, np.empty_like(tr.rewards)
            for t, r in enumerate(tr.rewards):
                running = running * self.gamma + r
                out[t] = running
            discounted.append(out)
        self.return_stats.merge(RunningStats.of(np.concatenate(discounted)[:, None]))
        scale = math.sqrt(float(self.return_stats.m2[0]) / self.return_stats.count + 1e-8)
        return [np.clip(tr.rewards / scale, -self.reward_clip, self.reward_clip) for tr in trajectories]

    def _step_size(self, batch_steps: int) -> float:
        """The learning rate of this iteration, annealed by the timesteps including this batch's."""
        if self.anneal_timesteps is None:
            return self.learning_rate
        return self.learning_rate * max(0.0, 1.0 - (self.timesteps + batch_steps) / self.anneal_timesteps)

    def _update(self, batch: Batch) -> dict[str, Any]:
        """``epochs`` passes of minibatch Adam on the joint loss; then the KL penalty's beta is adapted."""
        policy, old = self.policy, self.params
        obs, actions, n = batch.policy_observations, batch.actions, batch.actions.shape[0]
        mu_old = policy.mean_action(old, obs)
        logp_old = policy.log_prob_at_means(old, mu_old, actions)
        rows = policy.mean_function.on_rows(obs)
        n_policy = self.params.size
        lr = self._step_size(n)
        params, value_params = self.params.copy(), self.value_params.copy()
        clipped_fraction, approx_kls, value_losses, updates, stopped = [], [], [], 0, False
        for _ in range(self.epochs):
            order = self.rng.permutation(n)
            for start in range(0, n, self.minibatch_size):
                check_interrupt(self.interrupt)
                idx = order[start:start + self.minibatch_size]
                grad_policy, info = self._policy_gradient(params, rows, idx, actions[idx], logp_old[idx],
                                                          mu_old[idx], batch.advantages[idx])
                if self.target_kl is not None and info["approx_kl"] > KL_EARLY_STOP_FACTOR * self.target_kl:
                    stopped = True
                    break
                grad_value, value_loss = self._value_gradient(value_params, obs[idx], batch.targets[idx],
                                                              batch.values[idx])
                grad = np.concatenate([grad_policy, self.vf_coef * grad_value])
                norm = float(np.linalg.norm(grad))
                if norm > self.max_grad_norm:
                    grad *= self.max_grad_norm / norm
                step = self.adam.step(grad, lr)
                params -= step[:n_policy]
                value_params -= step[n_policy:]
                clipped_fraction.append(info["clip_fraction"])
                approx_kls.append(info["approx_kl"])
                value_losses.append(value_loss)
                updates += 1
            if stopped:
                break
        stats: dict[str, Any] = {"accepted": bool(np.all(np.isfinite(params)) and np.all(np.isfinite(value_params))),
                                 "updates": updates, "early_stopped": stopped, "learning_rate": lr}
        if stats["accepted"]:
            self.params, self.value_params = params, value_params
        kl = policy.kl(old, self.params, obs)
        stats.update(kl=kl, approx_kl=float(np.mean(approx_kls)) if approx_kls else 0.0,
                     clip_fraction=float(np.mean(clipped_fraction)) if clipped_fraction else 0.0,
                     value_loss=float(np.mean(value_losses)) if value_losses else None,
                     entropy=policy.entropy(self.params))
        if self.objective == "kl_penalty":
            stats["kl_beta"] = self.beta
            self.beta = adapt_kl_beta(self.beta, kl, self.kl_target)
        return stats

    def _policy_gradient(self, params: np.ndarray, rows: RowMean, idx: np.ndarray, actions: np.ndarray,
                         logp_old: np.ndarray, mu_old: np.ndarray,
                         advantages: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The gradient of the policy loss (the negated objective) of minibatch ``idx`` at ``params``, and its statistics."""
        policy = self.policy
        theta, log_std = policy.split(params)
        mu, cache = rows.forward(theta, idx)
        inv_var = np.exp(-2.0 * log_std)
        diff = actions - mu
        log_ratio = _log_prob(diff, log_std) - logp_old
        ratio = np.exp(log_ratio)
        if self.normalize_advantage and advantages.shape[0] > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + ADV_EPS)
        if self.objective == "clip":
            _, d_ratio = clipped_surrogate(ratio, advantages, self.clip_range)
        else:
            d_ratio = advantages / advantages.shape[0]
        w = (d_ratio * ratio)[:, None]  # d objective / d log pi per sample
        g_mu = w * diff * inv_var  # d objective / d mean
        g_log_std = np.sum(w * (diff ** 2 * inv_var - 1.0), axis=0)
        if self.objective == "kl_penalty":  # minus beta * mean KL(old || new): its gradient in (mean, log-std)
            var_old = np.exp(2.0 * policy.split(self.params)[1])  # self.params is the old policy until the end
            d_mu = mu - mu_old
            n = idx.shape[0]
            g_mu = g_mu - self.beta * d_mu * inv_var / n
            g_log_std = g_log_std - self.beta * np.sum(1.0 - (var_old + d_mu ** 2) * inv_var, axis=0) / n
        g_log_std = g_log_std + self.ent_coef  # d entropy / d log_std = 1 per dimension
        grad = np.concatenate([rows.backward(theta, cache, g_mu),
                               g_log_std if self.learn_log_std else np.zeros_like(g_log_std)])
        outside = np.abs(ratio - 1.0) > self.clip_range
        info = {"approx_kl": float(np.mean(ratio - 1.0 - log_ratio)), "clip_fraction": float(np.mean(outside))}
        return -grad, info

    def _value_gradient(self, value_params: np.ndarray, obs: np.ndarray, targets: np.ndarray,
                        old_values: np.ndarray) -> tuple[np.ndarray, float]:
        """The gradient of the minibatch's value loss ``mean((V - R)^2)`` (clipped if asked) and the loss."""
        pred, cache = self.value_net.forward(value_params, obs)
        v = pred[:, 0]
        error = v - targets
        if self.clip_range_vf is None:
            d_v = 2.0 * error / v.shape[0]
            loss = float(np.mean(error ** 2))
        else:
            v_clipped = old_values + np.clip(v - old_values, -self.clip_range_vf, self.clip_range_vf)
            error_clipped = v_clipped - targets
            use_clipped = error_clipped ** 2 > error ** 2
            inside = np.abs(v - old_values) <= self.clip_range_vf
            d_v = np.where(use_clipped, 2.0 * error_clipped * inside, 2.0 * error) / v.shape[0]
            loss = float(np.mean(np.maximum(error ** 2, error_clipped ** 2)))
        return self.value_net.backward(value_params, cache, d_v[:, None]), loss

    # -- state -----------------------------------------------------------------------------
    def _step_state(self) -> dict[str, Any]:
        return {"value_params": array_data(self.value_params), "adam": self.adam.state_dict(),
                "beta": self.beta, "return_stats": self.return_stats.to_dict()}

    def _load_step_state(self, state: Any) -> None:
        fields = load_fields(state, "step", ("value_params", "adam", "beta", "return_stats"))
        value_params = load_array(fields["value_params"], "step.value_params", self.value_params.shape)
        beta = load_float(fields["beta"], "step.beta", finite=True)
        return_stats = load_stats(fields["return_stats"], "step.return_stats", 1)
        self.adam.load_state_dict(fields["adam"], "step.adam")
        self.value_params, self.beta, self.return_stats = value_params, beta, return_stats
