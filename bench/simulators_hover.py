"""HoverEnv steps/s with the linear hover controller vs a bare ``fdm.run()`` loop.

All loops run the same ``ah1s`` model at the same dt from the same trimmed
hover, in the same turbulence, one after the other on each scenario seed (so a
busy machine slows them alike), timed in CPU seconds of this process
(``time.process_time``) so that other processes on a shared machine weigh less.
The bare loop only calls ``fdm.run()``.
Printed: steps/s of each and the ratios to the bare loop, for
``HoverEnv.step`` (the Gymnasium path: arrays and info dicts every step; the step itself in
C, ``simulators/_hover_loop.c``'s ``Stepper``; target >= 0.6), the same through
``gymnasium.make("polsearch/HelicopterHover-v0")`` (Gymnasium's wrappers on top), and
``HoverEnv.step`` with a policy that costs nothing (the trim sticks: the environment's own cost;
without feedback the helicopter drifts out of the box early, so its figure with the reset weighs
the reset more),
``HoverEnv.rollout`` (the Python loop, the reference) and ``HoverEnv.fly``
(the objective's path: the same episode in the C loop of
``simulators/_hover_loop.c``; target >= 0.9 including the reset), stepping
only and including the per-episode set-up; and that set-up's parts: loading a
fresh JSBSim instance, and the rest (3 s held-down rotor spin-up, initial
conditions; the trim is cached per wind).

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

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

from polsearch.policies.hover import LinearHoverController  # noqa: E402
from polsearch.simulators._jsbsim import new_fdm  # noqa: E402
from polsearch.simulators.helicopter import HoverEnv  # noqa: E402

ENV_ID = "polsearch/HelicopterHover-v0"  # registered by importing polsearch.simulators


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


class HoldTrim:
    """A policy that costs nothing: zero stick offsets (the trim), one array for every step."""

    def __init__(self) -> None:
        self.action = np.zeros(4)

    def __call__(self, obs) -> np.ndarray:
        return self.action


def made_env_seconds(env_id: str, params: dict, controller: LinearHoverController, seed: int):
    """(steps, seconds stepping, seconds including reset) of ``gymnasium.make(env_id, **params)``'s step:
    the environment a user trains on, with Gymnasium's wrappers (order enforcing, the passive checker)."""
    made = gymnasium.make(env_id, **params)
    result = step_seconds(made, controller, seed)
    made.close()
    return result


def fly_seconds(env: HoverEnv, controller: LinearHoverController, seed: int):
    """(steps, seconds stepping, seconds including reset) of ``env.fly``."""
    t0 = time.process_time()
    env.reset(seed=seed)
    t1 = time.process_time()
    steps = env.fly(controller, seed)[1]
    t2 = time.process_time()
    return steps, (t2 - t1) - (t1 - t0), t2 - t1     # fly resets itself: subtract one reset


def load_seconds(dt: float) -> float:
    """Seconds to load one fresh JSBSim instance of the model (part of every reset)."""
    t0 = time.process_time()
    new_fdm(dt)
    return time.process_time() - t0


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
    step_alone: tuple[float, float]
    made: tuple[float, float]
    rollout: tuple[float, float]
    fly: tuple[float, float]
    reset_ms: float
    load_ms: float

    def ratio(self, path: tuple[float, float]) -> tuple[float, float]:
        """``path``'s rates over the bare loop's."""
        return path[0] / self.bare, path[1] / self.bare


def measure(turbulence: str = "light", episodes: int = 6, duration_s: float = 30.0) -> HoverSpeed:
    """Run the three loops interleaved on scenario seeds 0 .. episodes-1."""
    params = {"turbulence": turbulence, "duration_s": duration_s}
    env = HoverEnv(**params)
    controller = LinearHoverController(LinearHoverController.default_gains())
    for seed in range(episodes):
        env.reset(seed=seed)                        # trims cached before timing
    bare = [0, 0.0]
    step = [0, 0.0, 0.0]
    alone = [0, 0.0, 0.0]
    made = [0, 0.0, 0.0]
    tight = [0, 0.0, 0.0]
    fast = [0, 0.0, 0.0]
    reset_s = load_s = 0.0
    for seed in range(episodes):
        bare[0] += env.max_steps
        bare[1] += bare_seconds(env, seed)
        for totals, result in ((step, step_seconds(env, controller, seed)),
                               (alone, step_seconds(env, HoldTrim(), seed)),
                               (made, made_env_seconds(ENV_ID, params, controller, seed)),
                               (tight, rollout_seconds(env, controller, seed)),
                               (fast, fly_seconds(env, controller, seed))):
            for i, x in enumerate(result):
                totals[i] += x
        t0 = time.process_time()
        env.reset(seed=seed)
        reset_s += time.process_time() - t0
        load_s += load_seconds(env.dt)
    return HoverSpeed(turbulence, episodes, duration_s, env.dt, bare[0] / bare[1],
                      (step[0] / step[1], step[0] / step[2]),
                      (alone[0] / alone[1], alone[0] / alone[2]), (made[0] / made[1], made[0] / made[2]), (tight[0] / tight[1], tight[0] / tight[2]),
                      (fast[0] / fast[1], fast[0] / fast[2]), 1000 * reset_s / episodes, 1000 * load_s / episodes)


def report(speed: HoverSpeed) -> None:
    """Print the rates and their ratios to the bare loop."""
    print(f"turbulence={speed.turbulence}, {speed.episodes} episodes x {speed.duration_s:g} s, "
          f"dt={speed.dt:.5f} s")
    print(f"bare fdm.run() loop          : {speed.bare:8.0f} steps/s")
    for label, path in (("HoverEnv.step + controller", speed.step),
                        ("HoverEnv.step, trim sticks", speed.step_alone),
                        ("gymnasium.make(...) + controller", speed.made),
                        ("HoverEnv.rollout (Python loop)", speed.rollout),
                        ("HoverEnv.fly (objective, C)", speed.fly)):
        stepping, with_reset = speed.ratio(path)
        print(f"{label:30s}: {path[0]:8.0f} steps/s  ratio {stepping:.2f}"
              f"   with reset per episode {path[1]:8.0f} steps/s  ratio {with_reset:.2f}")
    episode_ms = 1000 * round(speed.duration_s / speed.dt) / speed.bare
    print(f"reset per episode: {speed.reset_ms:.1f} ms (loading a fresh instance {speed.load_ms:.1f} ms, spin-up "
          f"and initial conditions {speed.reset_ms - speed.load_ms:.1f} ms) against {episode_ms:.1f} ms of bare "
          f"stepping: at most {episode_ms / (episode_ms + speed.reset_ms):.2f} with the reset")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--turbulence", default="light")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--duration", type=float, default=30.0)
    args = parser.parse_args()
    report(measure(args.turbulence, args.episodes, args.duration))


if __name__ == "__main__":
    main()
