"""TRPO (optimizers.trpo) and VPG (optimizers.vpg), their Gaussian policies (policies.mlp), GAE and value baselines."""

import json

import numpy as np
import pytest

from polsearch import optimizers
from polsearch.common.jsonable import jsonable
from polsearch.common.docstrings import parameter_docs
from polsearch.optimizers._baselines import LinearFeatureBaseline, MLPValueFunction
from polsearch.optimizers._gae import gae
from polsearch.optimizers._policy_gradient import RolloutRequest
from polsearch.optimizers.trpo import TRPO, conjugate_gradient
from polsearch.optimizers.vpg import VPG
from polsearch.policies.mlp import BoundGaussianPolicy, GaussianMLP, gaussian_hover_policy
from polsearch.simulators.hover_objective import HelicopterHover
from polsearch.simulators.locomotion import get_env, max_episode_steps
from polsearch.simulators.rollout import Trajectory, collect_trajectories, run_episode

PENDULUM = "InvertedPendulum-v5"


def random_point(policy, rng, spread=0.3):
    """Parameters away from the initial ones (non-trivial log-std, non-zero output layer)."""
    params = policy.initial_params(rng)
    return params + spread * rng.standard_normal(params.shape)


def finite_difference_gradient(f, x, h=1e-6):
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


# -- policy derivatives --------------------------------------------------------------

POLICIES = {
    "linear": lambda: GaussianMLP(3, 2, ()),
    "mlp": lambda: GaussianMLP(3, 2, (4, 5), output_scale=1.0),
    "hover": lambda: gaussian_hover_policy(),
}


@pytest.mark.parametrize("name", POLICIES)
def test_log_likelihood_gradient_matches_finite_differences(name):
    policy = POLICIES[name]()
    rng = np.random.default_rng(0)
    params = random_point(policy, rng, spread=0.05 if name == "hover" else 0.3)
    obs = rng.standard_normal((9, policy.obs_dim)) * (2.0 if name == "hover" else 1.0)
    actions = policy.sample(params, obs, rng)
    weights = rng.standard_normal(9)
    analytic = policy.log_prob_grad(params, obs, actions, weights)
    numeric = finite_difference_gradient(lambda p: float(weights @ policy.log_prob(p, obs, actions)), params)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(numeric).max()))


def explicit_fisher(policy, params, obs, h=1e-6):
    """mean_n J_n^T M J_n with J_n the finite-difference Jacobian of the mean, M = diag(1/sigma^2); 2 I for log-std."""
    n_mean = policy.n_mean_params
    log_std = policy.split(params)[1]
    F = np.zeros((policy.n_params, policy.n_params))
    for o in obs:
        J = np.empty((policy.act_dim, n_mean))
        for j in range(n_mean):
            e = np.zeros(policy.n_params)
            e[j] = h
            J[:, j] = (policy.mean_action(params + e, o[None])[0] - policy.mean_action(params - e, o[None])[0]) / (2 * h)
        F[:n_mean, :n_mean] += J.T @ np.diag(np.exp(-2 * log_std)) @ J / len(obs)
    F[n_mean:, n_mean:] = 2.0 * np.eye(policy.act_dim)
    return F


@pytest.mark.parametrize("name", ["linear", "mlp"])
def test_fisher_vector_product_matches_explicit_fisher_and_kl_hessian(name):
    policy = POLICIES[name]()
    rng = np.random.default_rng(1)
    params = random_point(policy, rng)
    obs = rng.standard_normal((6, policy.obs_dim))
    by_products = np.column_stack([policy.fisher_vector_product(params, obs, e) for e in np.eye(policy.n_params)])
    np.testing.assert_allclose(by_products, explicit_fisher(policy, params, obs), atol=1e-7)
    # The Gauss-Newton matrix is the Hessian of the mean KL at identical parameters.
    kl_grad = lambda p: finite_difference_gradient(lambda q: policy.kl(params, q, obs), p, h=1e-5)  # noqa: E731
    v = rng.standard_normal(policy.n_params)
    hessian_v = (kl_grad(params + 1e-4 * v) - kl_grad(params - 1e-4 * v)) / 2e-4
    np.testing.assert_allclose(policy.fisher_vector_product(params, obs, v), hessian_v, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("name", POLICIES)
def test_kl_is_zero_with_zero_gradient_at_identical_params(name):
    policy = POLICIES[name]()
    rng = np.random.default_rng(2)
    params = random_point(policy, rng, spread=0.05)
    obs = rng.standard_normal((8, policy.obs_dim))
    assert policy.kl(params, params, obs) == 0.0
    grad = finite_difference_gradient(lambda q: policy.kl(params, q, obs), params, h=1e-5)
    assert np.abs(grad).max() < 1e-8
    other = params + 0.1 * rng.standard_normal(params.shape)
    assert policy.kl(params, other, obs) > 1e-4
    assert np.abs(finite_difference_gradient(lambda q: policy.kl(params, q, obs), other)).max() > 1e-3


def test_entropy_is_the_gaussian_entropy():
    policy = GaussianMLP(2, 3, ())
    params = policy.initial_params(np.random.default_rng(0))
    params[-3:] = [0.0, np.log(2.0), np.log(0.5)]
    assert policy.entropy(params) == pytest.approx(1.5 * (1 + np.log(2 * np.pi)))


def test_hover_controller_mean_is_affine_in_the_gains():
    policy = gaussian_hover_policy()
    rng = np.random.default_rng(3)
    obs = rng.standard_normal((20, 15)) * 4.0  # position errors beyond the 3 m saturation
    policy.mean_function.check_affine(obs, rng)
    gains = policy.split(policy.initial_params(rng))[0]
    from polsearch.policies.hover import LinearHoverController

    np.testing.assert_array_equal(gains, LinearHoverController.default_gains())
    small = obs * 0.01  # inside the controller's +-1 output clip: same actions as the controller
    np.testing.assert_allclose(BoundGaussianPolicy(policy, policy.initial_params(rng)).act(small[0]),
                               LinearHoverController(gains)(small[0]))


def test_conjugate_gradient_solves_a_positive_definite_system():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((6, 6))
    A = A @ A.T + 6 * np.eye(6)
    b = rng.standard_normal(6)
    np.testing.assert_allclose(conjugate_gradient(lambda v: A @ v, b, 6), np.linalg.solve(A, b), rtol=1e-8)


# -- GAE and baselines -----------------------------------------------------------------

def test_gae_by_hand_terminated_and_truncated():
    gamma, lam = 0.5, 0.5
    # Terminated after 2 steps: no bootstrap (the final value 99 must be ignored).
    # deltas: 1 + 0.5*1 - 0.5 = 1, 2 + 0 - 1 = 1  ->  A = [1 + 0.25*1, 1]
    np.testing.assert_allclose(gae([1, 2], [0.5, 1.0], 99.0, True, gamma, lam), [1.25, 1.0])
    # Truncated after 3 steps with V(final obs) = 4:
    # deltas: 1 + 0.5*2 - 1 = 1, 0 + 0.5*3 - 2 = -0.5, 1 + 0.5*4 - 3 = 0
    np.testing.assert_allclose(gae([1, 0, 1], [1, 2, 3], 4.0, False, gamma, lam), [0.875, -0.5, 0.0])
    # The same steps terminated: last delta 1 - 3 = -2.
    np.testing.assert_allclose(gae([1, 0, 1], [1, 2, 3], 4.0, True, gamma, lam), [0.75, -1.0, -2.0])


def make_trajectory(rewards, obs_dim=2, terminated=False, complete=True, seed=0):
    T = len(rewards)
    rng = np.random.default_rng(seed)
    term = np.zeros(T, bool)
    trunc = np.zeros(T, bool)
    (term if terminated else trunc)[-1] = True
    return Trajectory(seed=seed, observations=rng.standard_normal((T, obs_dim)), actions=rng.standard_normal((T, 1)),
                      rewards=np.asarray(rewards, float), terminated=term, truncated=trunc,
                      final_observation=rng.standard_normal(obs_dim), complete=complete)


def test_trpo_bootstraps_from_the_final_observation_only_at_truncation():
    opt = TRPO(GaussianMLP(2, 1, ()), gamma=0.9, gae_lambda=0.8)
    opt.baseline.coeffs = np.arange(1.0, 9.0) / 10  # a fitted linear baseline
    cut, ended = make_trajectory([1, 2, 3], seed=1), make_trajectory([1, 2, 3], terminated=True, seed=1)
    adv_cut, targets_cut, values = opt._advantages([cut], opt.ask())
    adv_end, _, _ = opt._advantages([ended], opt.ask())
    final_value = opt.baseline.predict(cut.final_observation[None], np.array([3]))[0]
    np.testing.assert_allclose(adv_cut, gae(cut.rewards, values, final_value, False, 0.9, 0.8))
    np.testing.assert_allclose(adv_end, gae(cut.rewards, values, 0.0, True, 0.9, 0.8))
    np.testing.assert_allclose(adv_cut - adv_end, (0.9 * 0.8) ** np.arange(2, -1, -1) * 0.9 * final_value)
    np.testing.assert_allclose(targets_cut, adv_cut + values)


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_value_baselines_fit_a_smooth_function(kind):
    rng = np.random.default_rng(5)
    obs = rng.uniform(-1, 1, (2000, 3))
    t = rng.integers(0, 200, 2000)
    if kind == "linear":  # inside the feature span: exact up to the ridge term
        targets = 100.0 + 30.0 * obs[:, 0] ** 2 - 30.0 * obs[:, 1] + 0.5 * (t / 100.0) ** 3
        baseline = LinearFeatureBaseline(3)
    else:
        targets = 100.0 + 30.0 * np.sin(2 * obs[:, 0]) - 30.0 * obs[:, 1]
        baseline = MLPValueFunction(3, rng, epochs=20)
    baseline.fit(obs, t, targets, rng)
    unexplained = np.mean((baseline.predict(obs, t) - targets) ** 2) / np.var(targets)
    assert unexplained < (1e-9 if kind == "linear" else 0.1)


def test_mlp_value_function_rescaling_keeps_predictions():
    rng = np.random.default_rng(6)
    vf = MLPValueFunction(2, rng)
    obs = rng.standard_normal((300, 2))
    vf.fit(obs, np.zeros(300), 50 + 10 * obs[:, 0], rng)
    before = vf.predict(obs, np.zeros(300))
    old = vf._target_scale()
    vf.target_stats.merge(type(vf.target_stats).of(np.full((300, 1), 500.0)))
    vf._rescale_output(old, vf._target_scale())
    np.testing.assert_allclose(vf.predict(obs, np.zeros(300)), before, rtol=1e-10)


# -- the optimizer ----------------------------------------------------------------------

def collect(env, opt, max_steps):
    """Run the rollouts a TRPO request asks for."""
    request = opt.ask()
    trajectories = []
    for seeds, rng, steps in request.streams():
        trajectories += collect_trajectories(env, request.bind(opt.policy), seeds, rng=rng, timesteps=steps,
                                             max_episode_steps=max_steps)
    return request, trajectories


def mean_policy_return(env, opt, episodes, max_steps):
    norm = opt.observation_normalization or (None, None)
    policy = BoundGaussianPolicy(opt.policy, opt.params, *norm)
    return float(np.mean([run_episode(env, policy.act, 10_000 + i, max_steps)[0] for i in range(episodes)]))


def pendulum_trpo(seed, algorithm=TRPO, **params):
    env = get_env(PENDULUM)
    policy = GaussianMLP(env.observation_space.shape[0], env.action_space.shape[0], (32, 32))
    return env, algorithm(policy, seed=seed, **params)


def test_short_learning_run_improves_and_every_accepted_step_is_in_the_trust_region():
    env, opt = pendulum_trpo(0, batch_timesteps=2000, max_kl=0.01)
    T = max_episode_steps(PENDULUM)
    start = mean_policy_return(env, opt, 5, T)
    for _ in range(20):
        request, trajectories = collect(env, opt, T)
        obs = np.concatenate([tr.observations for tr in trajectories])
        stats = opt.tell(request, trajectories)
        kl = opt.policy.kl(request.params, opt.params, obs)  # recomputed from the two parameter vectors
        if stats["accepted"]:
            assert kl <= opt.max_kl
            assert stats["kl"] == pytest.approx(kl, rel=1e-12)
            assert stats["surrogate_improvement"] > 0
        else:
            assert kl == 0.0
    assert [h["iteration"] for h in opt.history] == list(range(1, 21))
    assert sum(h["accepted"] for h in opt.history) >= 15
    end = mean_policy_return(env, opt, 5, T)
    assert end >= 300 and end > 5 * start, (start, end)
    assert opt.best[1] > 100 and opt.best[0].shape == (opt.policy.n_mean_params,)
    json.dumps(opt.history)


def test_short_hover_run_improves_the_held_out_return_of_the_default_gains():
    """Issue 5's hover criterion, CI-sized: 40k steps on 5 s hovers with nominal sensor noise (bench/trpo.py runs longer).

    Under the cost it was set with, the environment's (w_position = 1; the objective's default is 4 since issue 11,
    as is examples/hover-trpo.json's).
    """
    objective = HelicopterHover(duration_s=5.0, sensor_noise=1.0, w_position=1.0)
    held_out = [2_000_000 + i for i in range(8)]  # TRPO's rollouts draw their own scenario seeds

    def returns(gains):
        return np.array([objective.evaluate(gains, seed).value for seed in held_out])

    opt = TRPO(gaussian_hover_policy(init_log_std=np.log(0.05)), seed=0, batch_timesteps=5000, gamma=0.998)
    default = returns(opt.mean)
    np.testing.assert_array_equal(opt.mean, objective.x0)
    for _ in range(8):
        opt.tell(*collect(objective.env(), opt, None))
    change = returns(opt.mean) - default
    assert change.mean() >= 0.5 and np.all(change > 0), (default.mean(), change)


@pytest.mark.parametrize("algorithm, params", [
    (TRPO, dict(baseline="mlp", normalize_observations=True, rollout_chunks=2)),
    (TRPO, dict(baseline="mlp", normalize_observations=True, observation_clip=0.5)),
    (TRPO, dict(baseline="linear")),
    (VPG, dict(baseline="mlp", normalize_observations=True, rollout_chunks=2, learning_rate=1e-3)),
    (VPG, dict(baseline="linear", policy_steps=3)),
])
def test_resume_through_json_is_bit_identical(algorithm, params):
    """Every piece of state (policy, Adam moments, baseline, normalization statistics, best, RNG) survives JSON."""
    T = max_episode_steps(PENDULUM)
    env, full = pendulum_trpo(7, algorithm, batch_timesteps=400, **params)
    reference = []
    for _ in range(4):
        request, trajectories = collect(env, full, T)
        full.tell(request, trajectories)
        reference.append(request.to_dict())

    env, first = pendulum_trpo(7, algorithm, batch_timesteps=400, **params)
    for _ in range(2):
        first.tell(*collect(env, first, T))
    first.ask()  # checkpoint between ask and tell: the pending request survives
    state = json.loads(json.dumps(jsonable(first.state_dict()), allow_nan=False))  # as a checkpoint row
    _, second = pendulum_trpo(7, algorithm, batch_timesteps=400, **params)
    second.load_state_dict(state)
    assert json.dumps(second.state_dict()) == json.dumps(state)
    resumed = []
    for _ in range(2):
        request, trajectories = collect(env, second, T)
        second.tell(request, trajectories)
        resumed.append(request.to_dict())
    assert resumed == reference[2:]  # same rollout requests: same parameters and frozen normalization
    assert json.dumps(second.state_dict()) == json.dumps(full.state_dict())
    np.testing.assert_array_equal(second.mean, full.mean)
    if params.get("normalize_observations"):
        assert second.observation_normalization is not None
        for a, b in zip(second.best_observation_normalization, full.best_observation_normalization):
            np.testing.assert_array_equal(a, b)
    else:
        assert second.best_observation_normalization is None


def test_state_of_one_algorithm_is_refused_by_the_other():
    _, trpo = pendulum_trpo(0, TRPO, batch_timesteps=200)
    _, vpg = pendulum_trpo(0, VPG, batch_timesteps=200)
    with pytest.raises(ValueError, match="trpo"):
        vpg.load_state_dict(trpo.state_dict())


def test_vpg_short_run_improves_without_a_trust_region():
    env, opt = pendulum_trpo(0, VPG, batch_timesteps=1000, learning_rate=1e-2)
    T = max_episode_steps(PENDULUM)
    start = mean_policy_return(env, opt, 5, T)
    for _ in range(30):
        stats = opt.tell(*collect(env, opt, T))
        assert stats["accepted"] and stats["kl"] >= 0 and "line_search_steps" not in stats
    end = mean_policy_return(env, opt, 5, T)
    assert end > 3 * start, (start, end)
    assert opt.adam.steps == 30


def test_vpg_takes_policy_steps_adam_steps_per_batch_and_a_bigger_rate_moves_further():
    moves = {}
    for lr, steps in ((1e-3, 1), (1e-3, 4), (1e-2, 1)):
        env, opt = pendulum_trpo(2, VPG, batch_timesteps=500, learning_rate=lr, policy_steps=steps)
        before = opt.params.copy()
        opt.tell(*collect(env, opt, 1000))
        assert opt.adam.steps == steps
        moves[lr, steps] = float(np.linalg.norm(opt.params - before))
    assert moves[1e-3, 1] < moves[1e-3, 4] and moves[1e-3, 1] < moves[1e-2, 1]
    # Adam's first step moves every coordinate by about the learning rate
    assert moves[1e-3, 1] == pytest.approx(1e-3 * np.sqrt(opt.params.size), rel=0.05)


def test_fixed_log_std_moves_only_the_mean():
    env, opt = pendulum_trpo(3, batch_timesteps=500, learn_log_std=False)
    start = opt.params.copy()
    for _ in range(2):
        opt.tell(*collect(env, opt, 1000))
    assert sum(h["accepted"] for h in opt.history) >= 1
    n = opt.policy.n_mean_params
    np.testing.assert_array_equal(opt.params[n:], start[n:])
    assert not np.array_equal(opt.params[:n], start[:n])


def test_tell_needs_the_pending_request():
    env, opt = pendulum_trpo(0, batch_timesteps=200)
    request, trajectories = collect(env, opt, 1000)
    request.params = request.params + 1.0
    with pytest.raises(ValueError, match="request"):
        opt.tell(request, trajectories)
    with pytest.raises(ValueError, match="trajectories"):
        opt.tell(opt.ask(), [])


@pytest.mark.parametrize("kwargs, field", [
    (dict(max_kl=0.0), "max_kl"), (dict(cg_iters=0), "cg_iters"), (dict(gamma=1.5), "gamma"),
    (dict(gae_lambda=-0.1), "gae_lambda"), (dict(baseline="quadratic"), "baseline"),
    (dict(fvp_subsample=0.0), "fvp_subsample"), (dict(backtrack_ratio=1.0), "backtrack_ratio"),
    (dict(value_hidden_sizes=[64, 0]), "value_hidden_sizes"), (dict(batch_timesteps=10, rollout_chunks=11), "rollout_chunks"),
    (dict(normalize_observations="yes"), "normalize_observations"), (dict(learn_log_std=1), "learn_log_std"), (dict(x0=[1.0, 2.0]), "x0"),
    (dict(normalize_observations=True, observation_clip=0.0), "observation_clip"),
    (dict(observation_clip=10.0), "observation_clip"),
])
def test_bad_hyperparameters_raise_value_error_naming_them(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TRPO(GaussianMLP(4, 1, ()), **kwargs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(learning_rate=0.0), "learning_rate"), (dict(policy_steps=0), "policy_steps"), (dict(gamma=1.5), "gamma"),
    (dict(baseline="quadratic"), "baseline"), (dict(max_kl=0.01), "max_kl"),
])
def test_bad_vpg_hyperparameters_raise_naming_them(kwargs, field):
    with pytest.raises((ValueError, TypeError), match=field):
        VPG(GaussianMLP(4, 1, ()), **kwargs)


def test_observation_clip_bounds_what_the_policy_sees_in_rollouts_and_updates():
    policy = GaussianMLP(2, 1, (), output_scale=1.0)
    params = np.array([1.0, 1.0, 0.0, np.log(1e-9)])  # mean action = sum of the normalized observation
    mean, std = np.zeros(2), np.full(2, 0.5)
    bound = BoundGaussianPolicy(policy, params, mean, std, 3.0)
    assert bound.act(np.array([0.5, -4.0]))[0] == pytest.approx(1.0 - 3.0)  # (1, -8) clipped to (1, -3)
    assert BoundGaussianPolicy(policy, params, mean, std).act(np.array([0.5, -4.0]))[0] == pytest.approx(-7.0)

    env, opt = pendulum_trpo(0, batch_timesteps=200, normalize_observations=True, observation_clip=0.5)
    opt.tell(*collect(env, opt, 1000))  # the statistics now exist
    request = opt.ask()
    assert request.obs_clip == 0.5 and opt.observation_clip == 0.5
    assert RolloutRequest.from_dict(request.to_dict()).obs_clip == 0.5
    wide = (request.obs_mean + 40 * request.obs_std)[None, :]
    np.testing.assert_allclose(opt._normalize(wide, request), 0.5)
    np.testing.assert_allclose(request.bind(opt.policy).act(wide[0]),
                               request.bind(opt.policy).act(request.obs_mean + 0.5 * request.obs_std))


def test_affine_controller_refuses_observation_normalization():
    with pytest.raises(ValueError, match="normalize_observations"):
        TRPO(gaussian_hover_policy(), normalize_observations=True)


@pytest.mark.parametrize("algorithm", [TRPO, VPG])
def test_every_hyperparameter_is_documented(algorithm):
    docs = parameter_docs(algorithm)
    names = optimizers.hyperparameters(algorithm)
    assert {"batch_timesteps", "gae_lambda", "value_epochs"} <= set(names)  # the shared ones, from the base class
    for name in names:
        assert docs.get(name), name


def test_vpg_shares_trpos_hyperparameters_but_the_trust_region():
    trpo, vpg = (set(optimizers.hyperparameters(c)) for c in (TRPO, VPG))
    assert trpo - vpg == {"max_kl", "cg_iters", "cg_damping", "fvp_subsample", "backtrack_ratio", "max_backtracks"}
    assert vpg - trpo == {"learning_rate", "policy_steps"}


@pytest.mark.parametrize("sizes", [(64, 64), (5, 20), ()])
def test_orthogonal_initialisation_has_orthonormal_rows_or_columns_times_the_gain(sizes):
    policy = GaussianMLP(11, 3, sizes)
    layers = policy.mean_function._layers(policy.mean_function.initial_params(np.random.default_rng(0)))
    for n, (W, b) in enumerate(layers):
        gain = 0.01 if n == len(layers) - 1 else np.sqrt(2.0)
        small = min(W.shape)
        gram = W @ W.T if W.shape[0] == small else W.T @ W
        np.testing.assert_allclose(gram, gain ** 2 * np.eye(small), atol=1e-12)
        assert not b.any()
    glorot = GaussianMLP(11, 3, sizes, init="glorot").mean_function
    W = glorot._layers(glorot.initial_params(np.random.default_rng(0)))[0][0]
    assert np.abs(W).max() <= np.sqrt(6.0 / sum(W.shape))
    with pytest.raises(ValueError, match="init"):
        GaussianMLP(11, 3, sizes, init="xavier")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inverted_pendulum_solved_within_150k_timesteps(seed):
    """Issue 5's criterion: mean policy >= 950 over 10 episodes within 150k steps (default hyperparameters)."""
    env = get_env(PENDULUM)
    T = max_episode_steps(PENDULUM)
    opt = TRPO(GaussianMLP(env.observation_space.shape[0], env.action_space.shape[0]), seed=seed)
    while opt.timesteps < 150_000:
        opt.tell(*collect(env, opt, T))
    assert opt.timesteps <= 150_000
    assert mean_policy_return(env, opt, 10, T) >= 950
