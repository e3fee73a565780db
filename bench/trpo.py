"""TRPO (optimizers.trpo) on Swimmer-v5 and Hopper-v5: learning curve and final return.

    python bench/trpo.py                                  # both tasks, 1M steps each, seed 0
    python bench/trpo.py --env Hopper-v5 --timesteps 200000 --seeds 0 1
    python bench/trpo.py --env hover --timesteps 300000    # the 12 hover gains (policies.hover)

Prints, per iteration, the timesteps so far, the mean return of the batch's
complete episodes (stochastic policy), the accepted KL, the entropy, the
line-search steps and the value function's explained variance; every
``--eval-every`` iterations the mean return of the deterministic (mean)
policy over ``--eval-episodes`` episodes; and at the end the final
deterministic return and the average return over all training episodes,
next to the published TRPO figures below.

Published figures to compare with (Duan, Chen, Houthooft, Schulman & Abbeel
2016, "Benchmarking Deep Reinforcement Learning for Continuous Control",
ICML, Table 1, column TRPO; mean +- std over 5 seeds):

- Swimmer:  96.0 +- 0.2
- Hopper: 1183.3 +- 150.0

They are NOT directly comparable with this benchmark's numbers, and the
script prints them only as the reference point they are:
- Duan et al. used rllab's own MuJoCo models and rewards, not Gymnasium's
  ``-v5`` environments (Hopper-v5 runs 1000-step episodes with a healthy
  reward of 1 per step; rllab's episodes were shorter);
- as far as this author knows, their figure is the average return over all
  training iterations (a measure of learning speed and final return
  together), with a far larger budget (batches of tens of thousands of steps
  for hundreds of iterations) than the default here; the matching number
  printed below is "average over all training episodes". These setup details
  are quoted from memory and should be checked against the paper.

``--env hover`` tunes the 12 gains of ``policies.hover.LinearHoverController``
(the structure CMA-ES tunes) with TRPO, Gaussian exploration noise on the
sticks, on ``helicopter-hover`` episodes of ``--hover-duration`` seconds, and
prints the held-out return (``--eval-episodes`` validation scenarios, through
the ``helicopter-hover`` objective) of the default gains and of TRPO's gains.
No published figure exists for this task.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

# Run as ``python bench/trpo.py`` the script's folder is first on sys.path, where
# bench/optimizers.py would shadow the optimizers package: put the repository root there.
sys.path[0] = str(pathlib.Path(__file__).resolve().parents[1])

from optimizers.trpo import TRPO  # noqa: E402
from policies.mlp import BoundGaussianPolicy, GaussianMLP, gaussian_hover_policy  # noqa: E402
from simulators.locomotion import get_env, max_episode_steps  # noqa: E402
from simulators.rollout import collect_trajectories, run_episode  # noqa: E402

PUBLISHED = {  # Duan et al. 2016, Table 1, TRPO (rllab models; see the module docstring)
    "Swimmer-v5": ("Duan et al. 2016 Table 1, TRPO, rllab Swimmer", 96.0, 0.2),
    "Hopper-v5": ("Duan et al. 2016 Table 1, TRPO, rllab Hopper", 1183.3, 150.0),
}


def deterministic_return(env, opt, episodes: int, max_steps: int) -> float:
    """Mean return of the mean-action policy over held-out scenario seeds."""
    norm = opt.observation_normalization or (None, None)
    policy = BoundGaussianPolicy(opt.policy, opt.params, *norm)
    return float(np.mean([run_episode(env, policy.act, 1_000_000 + i, max_steps)[0] for i in range(episodes)]))


def run(env_id: str, seed: int, args: argparse.Namespace) -> dict[str, float]:
    """One TRPO run; prints the learning curve and returns the summary figures."""
    env = get_env(env_id)
    T = max_episode_steps(env_id)
    policy = GaussianMLP(env.observation_space.shape[0], env.action_space.shape[0], tuple(args.hidden))
    opt = TRPO(policy, seed=seed, batch_timesteps=args.batch, max_kl=args.max_kl, gamma=args.gamma,
               gae_lambda=args.gae_lambda, baseline=args.baseline,
               normalize_observations=args.normalize_observations)
    print(f"\n== {env_id} seed {seed}: {args.timesteps} steps, batch {args.batch}, hidden {tuple(args.hidden)}, "
          f"baseline {args.baseline}, max_kl {args.max_kl}, gamma {args.gamma}, lambda {args.gae_lambda}")
    print(f"{'iter':>4} {'steps':>8} {'batch_ret':>9} {'kl':>7} {'entropy':>7} {'ls':>3} {'expl_var':>8} "
          f"{'det_ret':>8} {'wall_s':>7}")
    start = time.perf_counter()
    all_returns: list[float] = []
    while opt.timesteps < args.timesteps:
        request = opt.ask()
        trajectories = []
        for seeds, rng, steps in request.streams():
            trajectories += collect_trajectories(env, request.bind(policy), seeds, rng=rng, timesteps=steps,
                                                 max_episode_steps=T)
        all_returns += [tr.episode_return for tr in trajectories if tr.complete]
        s = opt.tell(request, trajectories)
        det = (deterministic_return(env, opt, args.eval_episodes, T)
               if s["iteration"] % args.eval_every == 0 else float("nan"))
        ret = float("nan") if s["mean_return"] is None else s["mean_return"]
        ev = float("nan") if s["explained_variance"] is None else s["explained_variance"]
        print(f"{s['iteration']:>4} {s['timesteps']:>8} {ret:>9.1f} {s['kl']:>7.4f} {s['entropy']:>7.3f} "
              f"{s['line_search_steps']:>3} {ev:>8.2f} {det:>8.1f} {time.perf_counter() - start:>7.1f}", flush=True)
    final = deterministic_return(env, opt, args.eval_episodes, T)
    return {"final": final, "average": float(np.mean(all_returns)) if all_returns else float("nan"),
            "wall_s": time.perf_counter() - start, "steps_per_s": opt.timesteps / (time.perf_counter() - start)}


def run_hover(seed: int, args: argparse.Namespace) -> dict[str, float]:
    """TRPO on the hover gains; prints the curve and the held-out return of default and tuned gains."""
    from simulators.hover_objective import HelicopterHover  # JSBSim only for this task

    objective = HelicopterHover(duration_s=args.hover_duration)
    env = objective.env()
    policy = gaussian_hover_policy(init_log_std=float(np.log(args.hover_std)))
    opt = TRPO(policy, seed=seed, batch_timesteps=args.batch, max_kl=args.max_kl, gamma=args.gamma,
               gae_lambda=args.gae_lambda, baseline=args.baseline)
    validation = [2_000_000 + i for i in range(args.eval_episodes)]

    def held_out(gains: np.ndarray) -> float:
        return float(np.mean([objective.evaluate(gains, s).value for s in validation]))

    default = held_out(opt.mean)
    print(f"\n== hover seed {seed}: {args.timesteps} steps, batch {args.batch}, {args.hover_duration} s episodes, "
          f"stick noise std {args.hover_std}, gamma {args.gamma}; held-out return of the default gains {default:.2f}")
    print(f"{'iter':>4} {'steps':>8} {'batch_ret':>9} {'kl':>7} {'entropy':>7} {'held_out':>8} {'wall_s':>7}")
    start = time.perf_counter()
    while opt.timesteps < args.timesteps:
        request = opt.ask()
        trajectories = []
        for seeds, rng, steps in request.streams():
            trajectories += collect_trajectories(env, request.bind(policy), seeds, rng=rng, timesteps=steps)
        s = opt.tell(request, trajectories)
        det = held_out(opt.mean) if s["iteration"] % args.eval_every == 0 else float("nan")
        ret = float("nan") if s["mean_return"] is None else s["mean_return"]
        print(f"{s['iteration']:>4} {s['timesteps']:>8} {ret:>9.2f} {s['kl']:>7.4f} {s['entropy']:>7.3f} "
              f"{det:>8.2f} {time.perf_counter() - start:>7.1f}", flush=True)
    final = held_out(opt.mean)
    print(f"hover: held-out return default gains {default:.2f}, TRPO gains {final:.2f} "
          f"(change {final - default:+.2f}); gains {np.round(opt.mean, 3).tolist()}")
    return {"final": final, "default": default, "wall_s": time.perf_counter() - start,
            "steps_per_s": opt.timesteps / (time.perf_counter() - start)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", nargs="+", default=["Swimmer-v5", "Hopper-v5"])
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="budget per run (simulator steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--batch", type=int, default=5000, help="timesteps per iteration")
    parser.add_argument("--hidden", type=int, nargs="*", default=[64, 64], help="policy hidden sizes")
    parser.add_argument("--baseline", choices=["linear", "mlp"], default="mlp")
    parser.add_argument("--max-kl", type=float, default=0.01)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--gae-lambda", type=float, default=0.97)
    parser.add_argument("--normalize-observations", action="store_true")
    parser.add_argument("--eval-every", type=int, default=10, help="iterations between deterministic evaluations")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--hover-duration", type=float, default=10.0, help="hover episode length (s)")
    parser.add_argument("--hover-std", type=float, default=0.05, help="initial stick noise std (hover)")
    args = parser.parse_args()

    summary = []
    for env_id in args.env:
        for seed in args.seeds:
            result = run_hover(seed, args) if env_id == "hover" else run(env_id, seed, args)
            summary.append((env_id, seed, result))
    print(f"\n{'env':<12} {'seed':>4} {'final det.':>10} {'avg train':>10} {'steps/s':>8}  published TRPO")
    for env_id, seed, r in summary:
        if env_id == "hover":
            print(f"{env_id:<12} {seed:>4} {r['final']:>10.2f} {'-':>10} {r['steps_per_s']:>8.0f}  "
                  f"none (held-out return of the default gains: {r['default']:.2f})")
            continue
        source, mean, std = PUBLISHED.get(env_id, ("(none)", float("nan"), float("nan")))
        print(f"{env_id:<12} {seed:>4} {r['final']:>10.1f} {r['average']:>10.1f} {r['steps_per_s']:>8.0f}  "
              f"{mean:.1f} +- {std:.1f} ({source}; ratio avg/published {r['average'] / mean:.2f})")


if __name__ == "__main__":
    main()
