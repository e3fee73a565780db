"""PPO: the clipped and KL-penalized objectives' gradients, the beta rule, reward scaling, state, learning."""

import json

import numpy as np
import pytest

from polsearch import optimizers
from polsearch.common.docstrings import parameter_docs
from polsearch.common.jsonable import jsonable
from polsearch.optimizers.ppo import PPO, adapt_kl_beta, clipped_surrogate
from polsearch.policies.mlp import GaussianMLP, gaussian_hover_policy
from polsearch.simulators.locomotion import get_env, max_episode_steps
from tests.test_trpo import PENDULUM, collect, finite_difference_gradient, make_trajectory, mean_policy_return

LOG_2PI = np.log(2.0 * np.pi)


def minibatch(policy, rng, n=40, spread=0.3):
    """Old and new parameters near each other, observations, sampled actions, old log-probs, advantages."""
    old = policy.initial_params(rng) + spread * rng.standard_normal(policy.n_params)
    new = old + 0.15 * rng.standard_normal(policy.n_params)
    obs = rng.standard_normal((n, policy.obs_dim))
    actions = policy.sample(old, obs, rng)
    return old, new, obs, actions, policy.log_prob(old, obs, actions), rng.standard_normal(n)


def ppo_at(old, **params):
    opt = PPO(GaussianMLP(3, 2, (4, 5), output_scale=1.0), seed=0, normalize_observations=False, **params)
    opt.params = old.copy()
    return opt


def normalized(a):
    return (a - a.mean()) / (a.std() + 1e-8)


@pytest.mark.parametrize("objective", ["clip", "kl_penalty"])
def test_policy_loss_gradient_matches_finite_differences(objective):
    policy = GaussianMLP(3, 2, (4, 5), output_scale=1.0)
    rng = np.random.default_rng(1)
    old, new, obs, actions, logp_old, adv = minibatch(policy, rng)
    opt = ppo_at(old, objective=objective, kl_beta=0.7, ent_coef=0.01)
    mu_old = policy.mean_action(old, obs)
    grad, info = opt._policy_gradient(new, policy.mean_function.on_rows(obs), np.arange(len(obs)), actions, logp_old,
                                      mu_old, adv)

    def loss(p):
        ratio = np.exp(policy.log_prob(p, obs, actions) - logp_old)
        a = normalized(adv)
        if objective == "clip":
            surrogate = np.mean(np.minimum(ratio * a, np.clip(ratio, 0.8, 1.2) * a))
        else:
            surrogate = np.mean(ratio * a) - 0.7 * policy.kl(old, p, obs)
        return -(surrogate + 0.01 * policy.entropy(p))

    numeric = finite_difference_gradient(loss, new)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-7)
    ratio = np.exp(policy.log_prob(new, obs, actions) - logp_old)
    if objective == "clip":  # the test means something only if some samples are clipped and some are not
        assert 0.1 < info["clip_fraction"] < 0.9
    assert info["approx_kl"] == pytest.approx(np.mean(ratio - 1 - np.log(ratio)))


def test_hover_controller_minibatches_match_its_mean_function():
    """The affine controller's rows (features computed once per batch) give its forward and backward passes."""
    policy = gaussian_hover_policy()
    rng = np.random.default_rng(3)
    obs = rng.standard_normal((12, policy.obs_dim))
    theta = policy.split(policy.initial_params(rng))[0] + 0.05 * rng.standard_normal(policy.n_mean_params)
    rows, idx = policy.mean_function.on_rows(obs), np.array([7, 2, 9])
    mu, cache = rows.forward(theta, idx)
    np.testing.assert_allclose(mu, policy.mean_function.forward(theta, obs[idx])[0], rtol=1e-12, atol=1e-12)
    g = rng.standard_normal(mu.shape)
    direct = policy.mean_function.backward(theta, policy.mean_function.forward(theta, obs[idx])[1], g)
    np.testing.assert_allclose(rows.backward(theta, cache, g), direct, rtol=1e-12, atol=1e-12)


def test_clipped_surrogate_holds_the_gradient_only_where_the_clip_binds():
    ratio = np.array([0.5, 0.5, 1.0, 1.5, 1.5])
    adv = np.array([1.0, -1.0, 2.0, 1.0, -1.0])
    value, d_ratio = clipped_surrogate(ratio, adv, 0.2)
    # r A: 0.5, -0.5, 2, 1.5, -1.5; clipped: 0.8, -0.8, 2, 1.2, -1.5 -> min: 0.5, -0.8, 2, 1.2, -1.5
    assert value == pytest.approx(np.mean([0.5, -0.8, 2.0, 1.2, -1.5]))
    np.testing.assert_allclose(d_ratio, np.array([1.0, 0.0, 2.0, 0.0, -1.0]) / 5)


@pytest.mark.parametrize("clip_range_vf", [None, 0.1])
def test_value_loss_gradient_matches_finite_differences(clip_range_vf):
    rng = np.random.default_rng(2)
    opt = ppo_at(GaussianMLP(3, 2, (4, 5)).initial_params(rng), clip_range_vf=clip_range_vf, value_hidden_sizes=(6,))
    obs, targets = rng.standard_normal((30, 3)), rng.standard_normal(30)
    old_values = opt.value_net.forward(opt.value_params, obs)[0][:, 0]
    params = opt.value_params + 0.2 * rng.standard_normal(opt.value_params.size)
    grad, loss = opt._value_gradient(params, obs, targets, old_values)

    def value_loss(p):
        v = opt.value_net.forward(p, obs)[0][:, 0]
        if clip_range_vf is None:
            return np.mean((v - targets) ** 2)
        clipped = old_values + np.clip(v - old_values, -clip_range_vf, clip_range_vf)
        return np.mean(np.maximum((v - targets) ** 2, (clipped - targets) ** 2))

    assert loss == pytest.approx(value_loss(params))
    np.testing.assert_allclose(grad, finite_difference_gradient(value_loss, params), rtol=1e-5, atol=1e-7)


def test_kl_beta_halves_below_and_doubles_above_the_band():
    assert adapt_kl_beta(1.0, 0.001, 0.01) == 0.5
    assert adapt_kl_beta(1.0, 0.02, 0.01) == 2.0
    assert adapt_kl_beta(1.0, 0.01, 0.01) == 1.0
    assert adapt_kl_beta(1.0, 0.0149, 0.01) == 1.0 and adapt_kl_beta(1.0, 0.0067, 0.01) == 1.0


def test_the_optimizer_adapts_beta_from_the_measured_kl_of_each_iteration():
    env, opt = pendulum_ppo(0, objective="kl_penalty", kl_beta=3.0, batch_timesteps=500)
    T = max_episode_steps(PENDULUM)
    for _ in range(4):
        beta = opt.beta
        stats = opt.tell(*collect(env, opt, T))
        assert stats["kl_beta"] == beta
        assert opt.beta == adapt_kl_beta(beta, stats["kl"], opt.kl_target)
    assert len({h["kl_beta"] for h in opt.history}) > 1  # it moved


def test_rewards_are_scaled_by_the_running_std_of_the_discounted_return():
    opt = PPO(GaussianMLP(2, 2, ()), seed=0, gamma=0.5, reward_clip=3.0)
    trajectories = [make_trajectory([1.0, 2.0, 4.0]), make_trajectory([8.0])]
    scaled = opt._learning_rewards(trajectories)
    discounted = np.array([1.0, 2.5, 5.25, 8.0])  # restarting at each episode
    np.testing.assert_allclose(np.concatenate(scaled), np.minimum(np.array([1.0, 2, 4, 8]) / discounted.std(), 3.0))
    again = opt._learning_rewards([make_trajectory([1.0])])  # the statistics run on over batches
    np.testing.assert_allclose(again[0], [1.0 / np.concatenate([discounted, [1.0]]).std()])
    unscaled = PPO(GaussianMLP(2, 2, ()), seed=0, normalize_rewards=False)._learning_rewards(trajectories)
    np.testing.assert_array_equal(unscaled[1], [8.0])


def pendulum_ppo(seed, **params):
    env = get_env(PENDULUM)
    policy = GaussianMLP(env.observation_space.shape[0], env.action_space.shape[0], (32, 32))
    return env, PPO(policy, seed=seed, **params)


@pytest.mark.parametrize("params", [
    dict(rollout_chunks=2),
    dict(objective="kl_penalty", target_kl=0.01, anneal_timesteps=5000),
    dict(clip_range_vf=0.2, normalize_rewards=False, normalize_observations=False),
])
def test_resume_through_json_is_bit_identical(params):
    """Policy, value net, Adam moments, beta, observation and return statistics, RNG: all survive JSON."""
    T = max_episode_steps(PENDULUM)
    env, full = pendulum_ppo(7, batch_timesteps=400, **params)
    for _ in range(4):
        full.tell(*collect(env, full, T))
    env, first = pendulum_ppo(7, batch_timesteps=400, **params)
    for _ in range(2):
        first.tell(*collect(env, first, T))
    first.ask()
    state = json.loads(json.dumps(jsonable(first.state_dict()), allow_nan=False))
    _, second = pendulum_ppo(7, batch_timesteps=400, **params)
    second.load_state_dict(state)
    assert json.dumps(second.state_dict()) == json.dumps(state)
    for _ in range(2):
        second.tell(*collect(env, second, T))
    assert json.dumps(second.state_dict()) == json.dumps(full.state_dict())
    if params.get("normalize_observations", True):
        assert second.observation_normalization is not None
        assert state["step"]["return_stats"]["count"] > 0 or params.get("normalize_rewards") is False


def test_a_damaged_step_state_is_refused_naming_the_field():
    _, opt = pendulum_ppo(0, batch_timesteps=200)
    state = json.loads(json.dumps(jsonable(opt.state_dict())))
    state["step"]["value_params"] = state["step"]["value_params"][:-1]
    with pytest.raises(ValueError, match="step.value_params"):
        pendulum_ppo(0, batch_timesteps=200)[1].load_state_dict(state)


def test_target_kl_stops_the_epochs_early_and_minibatches_count_updates():
    env, opt = pendulum_ppo(0, batch_timesteps=640, minibatch_size=64, epochs=3)
    T = max_episode_steps(PENDULUM)
    stats = opt.tell(*collect(env, opt, T))
    assert stats["updates"] == 30 and not stats["early_stopped"]
    env, tight = pendulum_ppo(0, batch_timesteps=640, minibatch_size=64, epochs=50, learning_rate=3e-3,
                              target_kl=1e-4)
    stats = tight.tell(*collect(env, tight, T))
    assert stats["early_stopped"] and stats["updates"] < 500


def test_learning_rate_anneals_linearly_to_zero_at_anneal_timesteps():
    env, opt = pendulum_ppo(0, batch_timesteps=500, anneal_timesteps=1000, learning_rate=1e-3)
    T = max_episode_steps(PENDULUM)
    rates = [opt.tell(*collect(env, opt, T))["learning_rate"] for _ in range(3)]
    assert rates == pytest.approx([5e-4, 0.0, 0.0])
    before = opt.params.copy()
    opt.tell(*collect(env, opt, T))
    np.testing.assert_array_equal(opt.params, before)  # step size 0: nothing moves


def test_short_run_improves_the_pendulum():
    env, opt = pendulum_ppo(0, batch_timesteps=1024)
    T = max_episode_steps(PENDULUM)
    start = mean_policy_return(env, opt, 5, T)
    for _ in range(15):
        opt.tell(*collect(env, opt, T))
    end = mean_policy_return(env, opt, 5, T)
    assert end >= 200 and end > 5 * start, (start, end)


def test_hover_policy_learns_raw_observations_by_default():
    opt = PPO(gaussian_hover_policy(), seed=0)
    assert not opt.normalize_observations and opt.observation_clip is None
    assert PPO(GaussianMLP(3, 2), seed=0).normalize_observations


@pytest.mark.parametrize("kwargs, field", [
    ({"objective": "kl"}, "objective"), ({"clip_range": 0}, "clip_range"), ({"clip_range": 1.5}, "clip_range"),
    ({"epochs": 0}, "epochs"), ({"minibatch_size": 0}, "minibatch_size"), ({"learning_rate": -1}, "learning_rate"),
    ({"max_grad_norm": 0}, "max_grad_norm"), ({"kl_target": 0}, "kl_target"), ({"target_kl": -0.1}, "target_kl"),
    ({"normalize_rewards": "yes"}, "normalize_rewards"), ({"anneal_timesteps": 0}, "anneal_timesteps"),
    ({"normalize_observations": 1}, "normalize_observations"), ({"value_hidden_sizes": [0]}, "value_hidden_sizes"),
    ({"baseline": "mlp"}, "baseline"),
])
def test_bad_hyperparameters_raise_naming_them(kwargs, field):
    policy = GaussianMLP(3, 2)
    with pytest.raises(ValueError, match=field):
        optimizers.make("ppo", policy.n_mean_params, policy=policy, **kwargs)


def test_every_hyperparameter_is_documented():
    docs = parameter_docs(PPO)
    missing = [name for name in optimizers.hyperparameters(PPO) if not docs.get(name)]
    assert not missing


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inverted_pendulum_solved_within_50k_timesteps(seed):
    """Issue 31's criterion: the mean policy >= 950 over 10 episodes within 50k steps, default hyperparameters.

    Measured: seeds 0, 1 and 2 first passed 950 at 16,384 steps (evaluated every 4 batches of 2048) and
    scored 1000 at every evaluation after it, up to 98,304 steps; 50k leaves three times the margin.
    """
    env = get_env(PENDULUM)
    T = max_episode_steps(PENDULUM)
    opt = PPO(GaussianMLP(env.observation_space.shape[0], env.action_space.shape[0]), seed=seed)
    while opt.timesteps + opt.batch_timesteps <= 50_000:
        opt.tell(*collect(env, opt, T))
    assert mean_policy_return(env, opt, 10, T) >= 950
