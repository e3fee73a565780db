"""HoverEnv steps/s with the linear hover controller vs a bare ``fdm.run()`` loop.

All loops run the same ``ah1s`` model at the same dt from the same trimmed
hover, in the same turbulence, one after the other on each scenario seed (so a
busy machine slows them alike), timed in CPU seconds of this process
(``time.process_time``) so that other processes on a shared machine weigh less.
The bare loop only calls ``fdm.run()``.
Printed: steps/s of each and the ratios to the bare loop (target >= 0.6), for
``HoverEnv.step`` (the Gymnasium path: arrays and info dicts every step) and
``HoverEnv.rollout`` (the objective's tight loop), stepping only and including
the per-episode set-up (fresh JSBSim instance + cached trim).

    python bench/simulators_hover.py [--turbulence light] [--episodes 6] [--duration 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# bench/simulators.py shadows the package of that name: put the repository root, not bench/,
# first on the import path.
sys.path[0] = str(Path(__file__).resolve().parents[1])

from policies.hover import LinearHoverController  # noqa: E402
from simulators.helicopter import HoverEnv  # noqa: E402


def bare_seconds(env: HoverEnv, seed: int) -> float:
    """Seconds of ``max_steps`` bare ``fdm.run()`` calls on the instance ``reset`` prepared."""
    env.reset(seed=seed)
    run = env.fdm.run
    start = time.process_time()
    for _ in range(env.max_steps):
        run()
    return time.process_time() - start


def step_seconds(env: HoverEnv, controller: LinearHoverController, seed: int):
    """(steps, seconds stepping, seconds including reset) of ``env.step(controller(obs))``."""
    t0 = time.process_time()
    obs, _ = env.reset(seed=seed)
    t1 = time.process_time()
    steps = 0
    while True:
        obs, _, terminated, truncated, _ = env.step(controller(obs))
        steps += 1
        if terminated or truncated:
            break
    t2 = time.process_time()
    return steps, t2 - t1, t2 - t0


def rollout_seconds(env: HoverEnv, controller: LinearHoverController, seed: int):
    """(steps, seconds stepping, seconds including reset) of ``env.rollout``."""
    t0 = time.process_time()
    env.reset(seed=seed)
    t1 = time.process_time()
    steps = env.rollout(controller.act_values, seed)[1]
    t2 = time.process_time()
    return steps, (t2 - t1) - (t1 - t0), t2 - t1     # rollout resets itself: subtract one reset


@dataclass
class HoverSpeed:
    """Steps per CPU second of the bare loop and of the two HoverEnv paths (stepping, with reset)."""

    turbulence: str
    episodes: int
    duration_s: float
    dt: float
    bare: float
    step: tuple[float, float]
    rollout: tuple[float, float]

    def ratio(self, path: tuple[float, float]) -> tuple[float, float]:
        """``path``'s rates over the bare loop's."""
        return path[0] / self.bare, path[1] / self.bare


def measure(turbulence: str = "light", episodes: int = 6, duration_s: float = 30.0) -> HoverSpeed:
    """Run the three loops interleaved on scenario seeds 0 .. episodes-1."""
    env = HoverEnv(turbulence=turbulence, duration_s=duration_s)
    controller = LinearHoverController(LinearHoverController.default_gains())
    for seed in range(episodes):
        env.reset(seed=seed)                        # trims cached before timing
    bare = [0, 0.0]
    step = [0, 0.0, 0.0]
    tight = [0, 0.0, 0.0]
    for seed in range(episodes):
        bare[0] += env.max_steps
        bare[1] += bare_seconds(env, seed)
        for totals, result in ((step, step_seconds(env, controller, seed)),
                               (tight, rollout_seconds(env, controller, seed))):
            for i, x in enumerate(result):
                totals[i] += x
    return HoverSpeed(turbulence, episodes, duration_s, env.dt, bare[0] / bare[1],
                      (step[0] / step[1], step[0] / step[2]), (tight[0] / tight[1], tight[0] / tight[2]))


def report(speed: HoverSpeed) -> None:
    """Print the rates and their ratios to the bare loop."""
    print(f"turbulence={speed.turbulence}, {speed.episodes} episodes x {speed.duration_s:g} s, "
          f"dt={speed.dt:.5f} s")
    print(f"bare fdm.run() loop          : {speed.bare:8.0f} steps/s")
    for label, path in (("HoverEnv.step + controller", speed.step),
                        ("HoverEnv.rollout (objective)", speed.rollout)):
        stepping, with_reset = speed.ratio(path)
        print(f"{label:29s}: {path[0]:8.0f} steps/s  ratio {stepping:.2f}"
              f"   with reset per episode {path[1]:8.0f} steps/s  ratio {with_reset:.2f}   (target >= 0.6)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--turbulence", default="light")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--duration", type=float, default=30.0)
    args = parser.parse_args()
    report(measure(args.turbulence, args.episodes, args.duration))


if __name__ == "__main__":
    main()
