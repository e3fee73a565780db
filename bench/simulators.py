"""Simulator speed criteria in one run: (a) the hover rollout vs bare JSBSim, (b) MuJoCo vs gymnasium.make.

    python bench/simulators.py [--hover-episodes 6] [--mujoco-episodes 300] [--env Hopper-v5]

(a) ``bench/simulators_hover.py``: HoverEnv steps/s with the linear hover
controller vs a bare ``fdm.run()`` loop on the same model: the objective's
path ``HoverEnv.fly`` (the C loop) including the per-episode reset (target
>= 0.9), and the Python loop ``HoverEnv.rollout`` it is tested against.
(b) ``bench/simulators_mujoco.py``: linear-policy rollout steps/s of
``GymnasiumObjective.evaluate`` vs the same episode loop through
``gymnasium.make`` (target >= 1.2) and vs bare ``mj_step`` x frame_skip
(reported). Each part interleaves its loops episode by episode and times
them in CPU seconds of this process; the summary prints every ratio with its
target. (Not ``bench/simulators.py``: a file of that name in ``bench/``
would shadow the ``simulators`` package for every script run from here.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
# This script shares its name with the package it measures: the repository root, not bench/,
# comes first on the import path; bench/ goes last, for the two parts this script runs.
sys.path[0] = str(BENCH.parent)
sys.path.append(str(BENCH))

import simulators_hover  # noqa: E402
import simulators_mujoco  # noqa: E402

HOVER_TARGET = 0.9
MUJOCO_TARGET = 1.2


def verdict(ratio: float, target: float) -> str:
    """``"met"`` or ``"NOT met"`` against a ``>= target`` criterion."""
    return "met" if ratio >= target else "NOT met"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hover-episodes", type=int, default=6)
    parser.add_argument("--turbulence", default="light")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--mujoco-episodes", type=int, default=300)
    parser.add_argument("--env", default="Hopper-v5")
    args = parser.parse_args()

    print("(a) hover")
    hover = simulators_hover.measure(args.turbulence, args.hover_episodes, args.duration)
    simulators_hover.report(hover)
    print("\n(b) MuJoCo")
    mujoco = simulators_mujoco.measure(args.env, args.mujoco_episodes)
    simulators_mujoco.report(mujoco)

    fly, fly_with_reset = hover.ratio(hover.fly)
    rollout, rollout_with_reset = hover.ratio(hover.rollout)
    vs_make = mujoco.ratio("gymnasium.make")
    print("\nsummary (ratios of steps per CPU second, measured above)")
    print(f"  (a) HoverEnv.fly with reset / bare fdm.run(): {fly_with_reset:.2f}  target >= {HOVER_TARGET}  "
          f"{verdict(fly_with_reset, HOVER_TARGET)}   (stepping only {fly:.2f}; the Python loop "
          f"HoverEnv.rollout {rollout_with_reset:.2f}, stepping only {rollout:.2f})")
    print(f"  (b) {args.env} polsearch / gymnasium.make: {vs_make:.2f}  target >= {MUJOCO_TARGET}  "
          f"{verdict(vs_make, MUJOCO_TARGET)}   (returns and steps identical: {mujoco.identical})")
    print(f"      {args.env} polsearch / bare mj_step:   {mujoco.ratio('bare mj_step'):.2f}  (reported)")


if __name__ == "__main__":
    main()
