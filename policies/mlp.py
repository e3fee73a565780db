"""Gaussian policies for TRPO: a differentiable mean function plus a state-independent log-std.

The action distribution is ``N(mean(theta_m, obs), diag(exp(log_std))^2)``.
The flat parameter vector is ``[theta_m, log_std]``; only ``theta_m`` is
needed to act deterministically (the mean action).

A *mean function* is any object with the :class:`MeanFunction` interface:
``forward`` (batch of observations -> batch of means, plus a cache),
``backward`` (vector-Jacobian product J^T u summed over the batch) and
``jvp`` (Jacobian-vector product J v per observation). Two are provided:

- :class:`MLPMean`: a tanh multilayer perceptron (no hidden layer = linear),
  with hand-written backpropagation and forward-mode products.
- :class:`AffineInParamsMean`: any controller whose action is affine in its
  parameters for a fixed observation, ``u = c(obs) + Phi(obs) @ theta``
  (e.g. ``polsearch.policies.hover.LinearHoverController``, whose error saturations act
  on the observation only). Its Jacobian is the feature matrix ``Phi(obs)``.
  :func:`gaussian_hover_policy` builds one over the hover controller's gains;
  the controller's final clip of the sticks is left to the environment.

:class:`GaussianMLP` is the usual MLP policy; :class:`BoundGaussianPolicy`
fixes the parameters (and an observation normalization) and acts on single
observations, for rollouts. Everything is numpy; no automatic differentiation.
"""

from __future__ import annotations

import abc
import math
from typing import Any, Callable, Sequence

import numpy as np

from polsearch.policies.hover import IZ, LinearHoverController

LOG_2PI = math.log(2.0 * math.pi)


class MeanFunction(abc.ABC):
    """A differentiable map ``(theta, obs batch) -> action-mean batch``.

    Attributes: ``obs_dim``, ``act_dim``, ``n_params``. ``obs`` arrays are
    ``(N, obs_dim)``, means ``(N, act_dim)``, parameter vectors ``(n_params,)``.
    """

    obs_dim: int
    act_dim: int
    n_params: int

    @abc.abstractmethod
    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """Default starting parameters (may draw from ``rng``)."""

    @abc.abstractmethod
    def forward(self, theta: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, Any]:
        """Means ``(N, act_dim)`` and a cache for :meth:`backward` / :meth:`jvp`."""

    @abc.abstractmethod
    def backward(self, theta: np.ndarray, cache: Any, grad_mean: np.ndarray) -> np.ndarray:
        """``sum_n J_n^T grad_mean[n]``: the gradient of ``sum(grad_mean * mean)`` w.r.t. theta."""

    @abc.abstractmethod
    def jvp(self, theta: np.ndarray, cache: Any, v: np.ndarray) -> np.ndarray:
        """``J_n v`` for every observation: the directional derivative of the means, ``(N, act_dim)``."""

    def on_rows(self, obs: np.ndarray) -> "RowMean":
        """This mean function over the rows of one fixed batch (minibatches of it by row index)."""
        return RowMean(self, obs)


class RowMean:
    """A :class:`MeanFunction` over the rows of a fixed observation batch: ``forward(theta, rows)``.

    For minibatch methods (PPO) that differentiate many subsets of one batch;
    a mean function may precompute what does not depend on ``theta``.
    """

    def __init__(self, mean: MeanFunction, obs: np.ndarray) -> None:
        self.mean, self.obs = mean, obs

    def forward(self, theta: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, Any]:
        """Means of the observations ``obs[rows]`` and a cache for :meth:`backward`."""
        return self.mean.forward(theta, self.obs[rows])

    def backward(self, theta: np.ndarray, cache: Any, grad_mean: np.ndarray) -> np.ndarray:
        """As :meth:`MeanFunction.backward`, with the cache of :meth:`forward`."""
        return self.mean.backward(theta, cache, grad_mean)


def _orthogonal(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A random ``(rows, cols)`` matrix with orthonormal rows or columns (QR of a Gaussian, sign-fixed)."""
    a = rng.standard_normal((max(rows, cols), min(rows, cols)))
    q, r = np.linalg.qr(a)
    q *= np.sign(np.diag(r))
    return q if rows >= cols else q.T


class MLPMean(MeanFunction):
    """tanh MLP ``obs -> mean``; the output layer is linear; ``hidden_sizes=()`` is a linear map.

    Parameter layout: for each layer in order, its weight matrix
    ``(out, in)`` row-major, then its bias ``(out,)``.

    ``init`` picks the initial weights: ``"orthogonal"`` (random orthogonal
    matrices, gain sqrt(2) on hidden layers and ``output_scale`` on the
    output layer, as Stable-Baselines3's ``ortho_init``) or ``"glorot"``
    (Glorot-uniform, the output layer times ``output_scale``). Biases start at 0.
    """

    INITS = ("orthogonal", "glorot")
    HIDDEN_GAIN = math.sqrt(2.0)

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (64, 64),
                 *, output_scale: float = 0.01, init: str = "orthogonal") -> None:
        sizes = [obs_dim, *hidden_sizes, act_dim]
        if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1 for s in sizes):
            raise ValueError(f"hidden_sizes must be positive integers, got {list(hidden_sizes)!r}")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.output_scale = float(output_scale)
        if init not in self.INITS:
            raise ValueError(f"init must be one of {list(self.INITS)}, got {init!r}")
        self.init = init
        self._shapes = [(int(o), int(i)) for i, o in zip(sizes[:-1], sizes[1:])]
        self.n_params = sum(o * i + o for o, i in self._shapes)

    def _layers(self, theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        layers, k = [], 0
        for o, i in self._shapes:
            W = theta[k:k + o * i].reshape(o, i)
            k += o * i
            layers.append((W, theta[k:k + o]))
            k += o
        return layers

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """Weights as ``init`` says, zero biases; the output layer scaled by ``output_scale``."""
        parts = []
        for n, (o, i) in enumerate(self._shapes):
            output = n == len(self._shapes) - 1
            if self.init == "orthogonal":
                W = _orthogonal(rng, o, i) * (self.output_scale if output else self.HIDDEN_GAIN)
            else:
                limit = math.sqrt(6.0 / (i + o))
                W = rng.uniform(-limit, limit, size=(o, i)) * (self.output_scale if output else 1.0)
            parts += [W.ravel(), np.zeros(o)]
        return np.concatenate(parts)

    def forward(self, theta: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Means and the list of layer inputs (the cache)."""
        h = obs
        inputs = []
        layers = self._layers(theta)
        for n, (W, b) in enumerate(layers):
            inputs.append(h)
            h = h @ W.T + b
            if n < len(layers) - 1:
                h = np.tanh(h)
        return h, inputs

    def backward(self, theta: np.ndarray, cache: list[np.ndarray], grad_mean: np.ndarray) -> np.ndarray:
        """Backpropagation of ``grad_mean`` through the layers."""
        layers = self._layers(theta)
        grads: list[np.ndarray] = []
        g = grad_mean
        for n in range(len(layers) - 1, -1, -1):
            W, _ = layers[n]
            h_in = cache[n]
            grads = [(g.T @ h_in).ravel(), g.sum(axis=0)] + grads
            if n > 0:
                g = (g @ W) * (1.0 - h_in ** 2)  # h_in = tanh(z) of the layer below
        return np.concatenate(grads)

    def jvp(self, theta: np.ndarray, cache: list[np.ndarray], v: np.ndarray) -> np.ndarray:
        """Forward-mode propagation of the parameter direction ``v``."""
        layers = self._layers(theta)
        dlayers = self._layers(v)
        dh = None
        for n, ((W, _), (dW, db)) in enumerate(zip(layers, dlayers)):
            h_in = cache[n]
            dz = h_in @ dW.T + db
            if dh is not None:
                dz = dz + dh @ W.T
            if n < len(layers) - 1:
                h_out = cache[n + 1]
                dh = (1.0 - h_out ** 2) * dz
            else:
                return dz
        raise AssertionError("unreachable: an MLP has at least one layer")


class AffineInParamsMean(MeanFunction):
    """Mean ``c(obs) + Phi(obs) @ theta`` of a controller affine in its parameters.

    ``act(theta, obs)`` is the controller's deterministic action for one
    observation (a picklable callable). The offset ``c`` and the feature
    matrix ``Phi`` (the Jacobian) are read off the controller itself:
    ``c = act(0, obs)``, ``Phi[:, j] = act(e_j, obs) - c``, so nothing of its
    structure is copied here. :meth:`check_affine` verifies the structure on
    given observations (a saturation of the *output* breaks it; saturations
    of the observation do not). The features of the last batch are cached,
    since TRPO differentiates the same batch many times.
    """

    def __init__(self, act: Callable[[np.ndarray, np.ndarray], np.ndarray], n_params: int,
                 obs_dim: int, act_dim: int, x0: Any = None) -> None:
        self.act = act
        self.n_params, self.obs_dim, self.act_dim = int(n_params), int(obs_dim), int(act_dim)
        self.x0 = np.zeros(self.n_params) if x0 is None else np.asarray(x0, dtype=float).copy()
        if self.x0.shape != (self.n_params,):
            raise ValueError(f"x0 must have shape ({self.n_params},), got {self.x0.shape}")
        self._cached: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_cached": None}

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """The controller's own default parameters (``x0``); ``rng`` is not used."""
        return self.x0.copy()

    def features(self, obs: np.ndarray) -> np.ndarray:
        """Feature matrices ``(N, act_dim, n_params)`` (the Jacobian at each observation)."""
        return self.offsets_and_features(obs)[1]

    def offsets_and_features(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offsets ``c(obs)`` ``(N, act_dim)`` and feature matrices ``(N, act_dim, n_params)``."""
        key = obs.shape.__repr__().encode() + np.ascontiguousarray(obs).tobytes()
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1], self._cached[2]
        basis = np.vstack([np.zeros(self.n_params), np.eye(self.n_params)])
        out = np.array([[np.asarray(self.act(b, o), dtype=float) for b in basis] for o in obs])
        offsets = out[:, 0, :]
        phi = np.transpose(out[:, 1:, :] - out[:, :1, :], (0, 2, 1))
        self._cached = (key, offsets, phi)
        return offsets, phi

    def on_rows(self, obs: np.ndarray) -> "AffineRows":
        """Minibatches of ``obs`` with the offsets and features computed once for the whole batch."""
        return AffineRows(self, obs)

    def check_affine(self, obs: np.ndarray, rng: np.random.Generator, scale: float = 1.0,
                     atol: float = 1e-8) -> None:
        """Raise ``ValueError`` if ``act`` is not affine in theta at these observations."""
        phi = self.features(obs)
        offset = np.array([np.asarray(self.act(np.zeros(self.n_params), o), dtype=float) for o in obs])
        theta = self.x0 + scale * rng.standard_normal(self.n_params)
        direct = self.forward(theta, obs)[0]
        err = float(np.max(np.abs(direct - offset - phi @ theta)))
        if err > atol * max(1.0, float(np.max(np.abs(direct)))):
            raise ValueError(f"the controller is not affine in its parameters (deviation {err:.3g})")

    def forward(self, theta: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means by calling the controller; the observations are the cache."""
        return np.array([np.asarray(self.act(theta, o), dtype=float) for o in obs]), obs

    def backward(self, theta: np.ndarray, cache: np.ndarray, grad_mean: np.ndarray) -> np.ndarray:
        """``sum_n Phi_n^T grad_mean[n]``."""
        return np.einsum("nap,na->p", self.features(cache), grad_mean)

    def jvp(self, theta: np.ndarray, cache: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``Phi_n v``."""
        return self.features(cache) @ v


class AffineRows(RowMean):
    """:class:`RowMean` of an :class:`AffineInParamsMean`: ``c + Phi theta`` from features computed once."""

    def __init__(self, mean: AffineInParamsMean, obs: np.ndarray) -> None:
        super().__init__(mean, obs)
        self.offsets, self.phi = mean.offsets_and_features(obs)

    def forward(self, theta: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``c_n + Phi_n theta`` for the rows; their feature matrices are the cache."""
        phi = self.phi[rows]
        return self.offsets[rows] + phi @ theta, phi

    def backward(self, theta: np.ndarray, cache: np.ndarray, grad_mean: np.ndarray) -> np.ndarray:
        """``sum_n Phi_n^T grad_mean[n]``."""
        return np.einsum("nap,na->p", cache, grad_mean)


class GaussianPolicy:
    """Diagonal Gaussian policy around a :class:`MeanFunction` with a state-independent log-std.

    Parameter vector: ``[mean parameters (mean.n_params), log_std (act_dim)]``.
    All batch methods take ``obs`` of shape ``(N, obs_dim)`` (already
    normalized, if the caller normalizes) and ``actions`` ``(N, act_dim)``.
    """

    def __init__(self, mean: MeanFunction, *, init_log_std: float = 0.0) -> None:
        if not math.isfinite(init_log_std):
            raise ValueError(f"init_log_std must be finite, got {init_log_std!r}")
        self.mean_function = mean
        self.obs_dim, self.act_dim = mean.obs_dim, mean.act_dim
        self.n_mean_params = mean.n_params
        self.n_params = mean.n_params + mean.act_dim
        self.init_log_std = float(init_log_std)

    # -- parameters ----------------------------------------------------------------
    def initial_params(self, rng: np.random.Generator, mean_params: Any = None) -> np.ndarray:
        """Starting vector: ``mean_params`` (or the mean function's default) and ``init_log_std``."""
        m = self.mean_function.initial_params(rng) if mean_params is None else np.asarray(mean_params, float)
        if m.shape != (self.n_mean_params,):
            raise ValueError(f"mean parameters must have shape ({self.n_mean_params},), got {m.shape}")
        return np.concatenate([m, np.full(self.act_dim, self.init_log_std)])

    def split(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mean parameters, log_std)`` views of a flat parameter vector."""
        params = np.asarray(params, dtype=float)
        if params.shape != (self.n_params,):
            raise ValueError(f"params must have shape ({self.n_params},), got {params.shape}")
        return params[:self.n_mean_params], params[self.n_mean_params:]

    # -- acting --------------------------------------------------------------------
    def mean_action(self, params: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Deterministic (mean) actions for a batch of observations."""
        theta, _ = self.split(params)
        return self.mean_function.forward(theta, np.atleast_2d(obs))[0]

    def sample(self, params: np.ndarray, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Actions drawn from the policy for a batch of observations."""
        mu = self.mean_action(params, obs)
        log_std = self.split(params)[1]
        return mu + np.exp(log_std) * rng.standard_normal(mu.shape)

    # -- likelihood ----------------------------------------------------------------
    def log_prob(self, params: np.ndarray, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``log pi(a_n | s_n)`` for each row, shape ``(N,)``."""
        return self.log_prob_at_means(params, self.mean_action(params, obs), actions)

    def log_prob_at_means(self, params: np.ndarray, means: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """:meth:`log_prob` from the mean actions ``(N, act_dim)`` already computed at ``params``."""
        log_std = self.split(params)[1]
        z = (actions - means) / np.exp(log_std)
        return -0.5 * np.sum(z ** 2, axis=1) - np.sum(log_std) - 0.5 * self.act_dim * LOG_2PI

    def log_prob_grad(self, params: np.ndarray, obs: np.ndarray, actions: np.ndarray,
                      weights: np.ndarray) -> np.ndarray:
        """``sum_n weights[n] * grad log pi(a_n | s_n)`` w.r.t. the flat parameters."""
        theta, log_std = self.split(params)
        mu, cache = self.mean_function.forward(theta, obs)
        inv_var = np.exp(-2.0 * log_std)
        diff = actions - mu
        w = np.asarray(weights, dtype=float)[:, None]
        g_mean = self.mean_function.backward(theta, cache, w * diff * inv_var)
        g_log_std = np.sum(w * (diff ** 2 * inv_var - 1.0), axis=0)
        return np.concatenate([g_mean, g_log_std])

    def entropy(self, params: np.ndarray) -> float:
        """Differential entropy of the action distribution (the same in every state)."""
        log_std = self.split(params)[1]
        return float(np.sum(log_std) + 0.5 * self.act_dim * (1.0 + LOG_2PI))

    def kl(self, params_old: np.ndarray, params_new: np.ndarray, obs: np.ndarray) -> float:
        """Mean over ``obs`` of ``KL(pi_old(.|s) || pi_new(.|s))``."""
        ls_old, ls_new = self.split(params_old)[1], self.split(params_new)[1]
        d_mu = self.mean_action(params_old, obs) - self.mean_action(params_new, obs)
        var_old, var_new = np.exp(2 * ls_old), np.exp(2 * ls_new)
        per_dim = ls_new - ls_old + (var_old + d_mu ** 2) / (2.0 * var_new) - 0.5
        return float(np.mean(np.sum(per_dim, axis=1)))

    def fisher_vector_product(self, params: np.ndarray, obs: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``F v`` with ``F = mean_n J_n^T M J_n`` (Gauss-Newton form, the Hessian of the mean KL).

        ``J_n`` is the Jacobian of ``(mean, log_std)`` at ``s_n``; ``M`` is the
        Fisher of the Gaussian in those outputs: ``1/sigma^2`` for the mean,
        ``2`` for each log-std.
        """
        return self.fisher_operator(params, obs)(v)

    def fisher_operator(self, params: np.ndarray, obs: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """``v -> F v`` at ``params`` over ``obs`` (see :meth:`fisher_vector_product`), the forward pass done once."""
        theta, log_std = self.split(params)
        _, cache = self.mean_function.forward(theta, obs)
        inv_var, n = np.exp(-2.0 * log_std), obs.shape[0]

        def product(v: np.ndarray) -> np.ndarray:
            v_mean, v_log_std = self.split(v)
            Jv = self.mean_function.jvp(theta, cache, v_mean)
            return np.concatenate([self.mean_function.backward(theta, cache, Jv * inv_var) / n, 2.0 * v_log_std])
        return product


class GaussianMLP(GaussianPolicy):
    """Gaussian policy whose mean is a tanh MLP (``hidden_sizes=()`` gives a linear policy).

    Parameters
    ----------
    obs_dim: observation size.
    act_dim: action size.
    hidden_sizes: widths of the tanh hidden layers; empty for a linear mean.
    init_log_std: initial log standard deviation of every action dimension.
    output_scale: factor on the initial output-layer weights (small: near-zero initial mean).
    init: initial weights, "orthogonal" or "glorot" (see :class:`MLPMean`).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (64, 64), *,
                 init_log_std: float = 0.0, output_scale: float = 0.01, init: str = "orthogonal") -> None:
        super().__init__(MLPMean(obs_dim, act_dim, hidden_sizes, output_scale=output_scale, init=init),
                         init_log_std=init_log_std)
        self.hidden_sizes = self.mean_function.hidden_sizes


class HoverGainsAct:
    """``act(theta, obs)`` of ``polsearch.policies.hover.LinearHoverController`` without its output clip.

    The controller's gains enter linearly; only its final clip to
    ``+-action_limit`` is not affine, so it is left to the environment (the
    rollouts clip actions to the action space, ``Box(-1, 1)`` for the hover,
    which is what the controller's default ``action_limit=1`` does).
    """

    UNCLIPPED = 1e300

    def __init__(self, *, integral: bool = False, position_limit_m: float = 3.0,
                 integral_limit_ms: float = 10.0) -> None:
        self.kwargs = {"integral": integral, "position_limit_m": position_limit_m,
                       "integral_limit_ms": integral_limit_ms, "action_limit": self.UNCLIPPED}
        LinearHoverController(LinearHoverController.default_gains(integral), **self.kwargs)  # validates

    def __call__(self, theta: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The controller's stick offsets for one observation, unclipped."""
        return LinearHoverController(theta, **self.kwargs)(obs)


HOVER_STICK_STD = 0.05
"""Default exploration noise on the sticks (std, stick units): at 120 Hz white noise of std 0.1 costs
more control-rate penalty than the whole deterministic hover return; 0.05 is what the TRPO hover runs
of ``bench/trpo.py`` start from."""


def gaussian_hover_policy(*, integral: bool = False, init_log_std: float = math.log(HOVER_STICK_STD),
                          position_limit_m: float = 3.0, integral_limit_ms: float = 10.0) -> GaussianPolicy:
    """Gaussian policy whose mean is the hover controller: TRPO tunes the same gains as CMA-ES.

    The mean parameters are the controller's gain vector (12, or 15 with
    ``integral``), starting from its documented default gains; the
    observation is ``polsearch.simulators.helicopter.HoverEnv``'s (15 entries).
    """
    act = HoverGainsAct(integral=integral, position_limit_m=position_limit_m,
                        integral_limit_ms=integral_limit_ms)
    gains = LinearHoverController.default_gains(integral)
    mean = AffineInParamsMean(act, gains.shape[0], obs_dim=IZ + 1, act_dim=4, x0=gains)  # HoverEnv layout
    return GaussianPolicy(mean, init_log_std=init_log_std)


def clip_observations(obs: np.ndarray, bound: float | None) -> np.ndarray:
    """``obs`` clipped to ``[-bound, bound]``; unchanged when ``bound`` is None."""
    return obs if bound is None else np.clip(obs, -bound, bound)


class BoundGaussianPolicy:
    """A :class:`GaussianPolicy` with fixed parameters and observation normalization, acting on one observation.

    ``sample(obs, rng)`` draws an action (the stochastic-rollout interface of
    ``polsearch.simulators.rollout.collect_trajectories``); ``act(obs)`` is the mean
    action. Observations are normalized as ``(obs - obs_mean) / obs_std``
    before the mean function (identity when both are None), then clipped to
    ``+-obs_clip`` when it is given.
    """

    def __init__(self, policy: GaussianPolicy, params: Any, obs_mean: Any = None, obs_std: Any = None,
                 obs_clip: float | None = None) -> None:
        self.policy = policy
        self.params = np.asarray(params, dtype=float).copy()
        self.std = np.exp(policy.split(self.params)[1])
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=float)
        self.obs_std = None if obs_std is None else np.asarray(obs_std, dtype=float)
        self.obs_clip = None if obs_clip is None else float(obs_clip)

    def _normalize(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        if self.obs_mean is not None:
            obs = obs - self.obs_mean
        if self.obs_std is not None:
            obs = obs / self.obs_std
        return clip_observations(obs, self.obs_clip)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The mean action for one observation."""
        return self.policy.mean_action(self.params, self._normalize(obs)[None, :])[0]

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """An action drawn from the policy for one observation."""
        return self.act(obs) + self.std * rng.standard_normal(self.std.shape[0])
