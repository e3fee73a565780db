"""HoverEnv steps/s with the linear hover controller vs a bare ``fdm.run()`` loop.

Both run the same ``ah1s`` model at the same dt from the same trimmed hover, in
the same turbulence; the bare loop writes nothing and reads nothing. Printed:
steps/s of each and their ratio (target >= 0.6), with and without the per-episode
set-up (fresh JSBSim instance + cached trim).

    python bench/simulators_hover.py [--turbulence light] [--episodes 5] [--duration 30]
"""

from __future__ import annotations

import argparse
import time

from policies.hover import LinearHoverController
from simulators.helicopter import HoverEnv


def bare_steps_per_s(env: HoverEnv, episodes: int) -> float:
    """Steps/s of a bare ``fdm.run()`` loop on the instance ``env.reset`` prepared."""
    steps, elapsed = 0, 0.0
    for seed in range(episodes):
        env.reset(seed=seed)
        run = env.fdm.run
        start = time.perf_counter()
        for _ in range(env.max_steps):
            run()
        elapsed += time.perf_counter() - start
        steps += env.max_steps
    return steps / elapsed


def env_steps_per_s(env: HoverEnv, episodes: int) -> tuple[float, float]:
    """Steps/s of ``env.step(controller(obs))``: stepping only, and including ``reset``."""
    controller = LinearHoverController(LinearHoverController.default_gains())
    steps, stepping, total = 0, 0.0, 0.0
    for seed in range(episodes):
        t0 = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        t1 = time.perf_counter()
        while True:
            obs, _, terminated, truncated, _ = env.step(controller(obs))
            steps += 1
            if terminated or truncated:
                break
        t2 = time.perf_counter()
        stepping += t2 - t1
        total += t2 - t0
    return steps / stepping, steps / total


def rollout_steps_per_s(env: HoverEnv, episodes: int) -> tuple[float, float]:
    """Steps/s of ``env.rollout`` (the objective's tight loop): stepping only, and per episode."""
    controller = LinearHoverController(LinearHoverController.default_gains())
    steps, stepping, total = 0, 0.0, 0.0
    for seed in range(episodes):
        t0 = time.perf_counter()
        env.reset(seed=seed)
        t1 = time.perf_counter()
        n = env.rollout(controller.act_values, seed)[1]
        t2 = time.perf_counter()
        steps += n
        stepping += (t2 - t1) - (t1 - t0)        # the rollout's own reset costs as much
        total += t2 - t1
    return steps / stepping, steps / total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--turbulence", default="light")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--duration", type=float, default=30.0)
    args = parser.parse_args()
    env = HoverEnv(turbulence=args.turbulence, duration_s=args.duration)
    env.reset(seed=0)                               # trims cached before timing
    for seed in range(args.episodes):
        env.reset(seed=seed)
    bare = bare_steps_per_s(env, args.episodes)
    stepping, with_reset = env_steps_per_s(env, args.episodes)
    tight, tight_with_reset = rollout_steps_per_s(env, args.episodes)
    bare_again = bare_steps_per_s(env, args.episodes)
    bare = max(bare, bare_again)
    print(f"turbulence={args.turbulence} episodes={args.episodes} x {args.duration:g} s, dt={env.dt:.5f}")
    print(f"bare fdm.run() loop        : {bare:10.0f} steps/s")
    print(f"HoverEnv + linear control  : {stepping:10.0f} steps/s   ratio {stepping / bare:.2f} (target >= 0.6)")
    print(f"  including reset per ep.  : {with_reset:10.0f} steps/s   ratio {with_reset / bare:.2f}")
    print(f"HoverEnv.rollout (objective): {tight:8.0f} steps/s   ratio {tight / bare:.2f} (target >= 0.6)")
    print(f"  including reset per ep.  : {tight_with_reset:10.0f} steps/s   ratio {tight_with_reset / bare:.2f}")


if __name__ == "__main__":
    main()
