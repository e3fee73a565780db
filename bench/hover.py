"""CMA-ES tunes the linear hover controller in light turbulence (PEGASUS scenarios).

8 fixed training scenarios (every candidate sees the same ones), 16 held-out
scenarios score the incumbent (CMA-ES mean). CMA-ES searches in gain units
scaled by the default gains: ``theta = x0 + |x0| * z``. Printed: the learning
curve (evaluations, best and mean training return, held-out return and RMS
position error of the incumbent) and the final held-out figures of the default
and of the tuned gains. Target: held-out RMS position error <= 0.25 m within
1000 evaluations, no crashes.

    python bench/hover.py [--evaluations 1000] [--workers 2] [--popsize 12]
"""

from __future__ import annotations

import argparse
import multiprocessing
import pathlib
import sys
import time

import numpy as np

# Run as ``python bench/hover.py``, the script's folder comes first on sys.path and
# bench/optimizers.py would shadow the optimizers package: put the project root there.
sys.path[0] = str(pathlib.Path(__file__).resolve().parents[1])

import optimizers  # noqa: E402
from simulators.hover_objective import HelicopterHover  # noqa: E402

TRAIN_SEEDS = list(range(1000, 1008))
HELD_OUT_SEEDS = list(range(2000, 2016))


def evaluate_on(args):
    """(returns, metrics) of one candidate on a list of scenario seeds (worker function)."""
    objective, theta, seeds = args
    results = [objective.evaluate(theta, seed) for seed in seeds]
    return [r.value for r in results], [r.metrics for r in results]


def summary(pool, objective, theta) -> dict:
    """Mean held-out return, mean RMS position error (m), RMS yaw (deg), crashes, saturation."""
    chunks = [HELD_OUT_SEEDS[i::4] for i in range(4)]
    outcomes = pool.map(evaluate_on, [(objective, theta, c) for c in chunks])
    values = [v for vals, _ in outcomes for v in vals]
    metrics = [m for _, ms in outcomes for m in ms]
    return {
        "return": float(np.mean(values)),
        "rms_position_m": float(np.mean([m["rms_position_m"] for m in metrics])),
        "rms_yaw_deg": float(np.mean([m["rms_yaw_deg"] for m in metrics])),
        "crashes": sum(m["crashed"] for m in metrics),
        "saturated_fraction": float(np.mean([m["saturated_fraction"] for m in metrics])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--popsize", type=int, default=12)
    parser.add_argument("--sigma0", type=float, default=0.25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--validate-every", type=int, default=5, help="iterations between held-out scores")
    args = parser.parse_args()

    objective = HelicopterHover(turbulence="light")
    x0 = objective.x0
    scale = np.abs(x0)
    opt = optimizers.make("cmaes", dim=objective.dimension, x0=np.zeros(objective.dimension),
                          seed=args.seed, sigma0=args.sigma0, popsize=args.popsize)
    start = time.perf_counter()
    evaluations, iteration = 0, 0
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        default = summary(pool, objective, x0)
        print(f"default gains, held-out: return {default['return']:.2f}  rms position "
              f"{default['rms_position_m']:.3f} m  rms yaw {default['rms_yaw_deg']:.2f} deg  "
              f"crashes {default['crashes']}/{len(HELD_OUT_SEEDS)}")
        print(f"{'iter':>4} {'evals':>6} {'best train':>11} {'mean train':>11} "
              f"{'held-out':>9} {'rms pos m':>9} {'crashes':>7} {'time s':>7}")
        while evaluations + args.popsize <= args.evaluations and not opt.done:
            Z = opt.ask()
            jobs = [(objective, x0 + scale * z, TRAIN_SEEDS) for z in Z]
            returns = np.array([np.mean(vals) for vals, _ in pool.map(evaluate_on, jobs)])
            opt.tell(Z, returns)
            evaluations += len(Z)
            iteration += 1
            line = (f"{iteration:4d} {evaluations:6d} {returns.max():11.2f} {returns.mean():11.2f}")
            if iteration % args.validate_every == 0 or evaluations + args.popsize > args.evaluations:
                held = summary(pool, objective, x0 + scale * opt.mean)
                line += f" {held['return']:9.2f} {held['rms_position_m']:9.3f} {held['crashes']:7d}"
            else:
                line += " " * 27
            print(line + f" {time.perf_counter() - start:7.0f}", flush=True)
        tuned = x0 + scale * opt.mean
        final = summary(pool, objective, tuned)
    print()
    print(f"after {evaluations} evaluations ({evaluations * len(TRAIN_SEEDS)} episodes of 30 s), "
          f"{time.perf_counter() - start:.0f} s with {args.workers} workers")
    for label, figures in (("default", default), ("tuned", final)):
        print(f"{label:8s} held-out ({len(HELD_OUT_SEEDS)} scenarios): return {figures['return']:9.2f}  "
              f"rms position {figures['rms_position_m']:.3f} m  rms yaw {figures['rms_yaw_deg']:.2f} deg  "
              f"saturated {100 * figures['saturated_fraction']:.2f}%  crashes {figures['crashes']}")
    print(f"target: rms position <= 0.25 m, no crashes -> "
          f"{'met' if final['rms_position_m'] <= 0.25 and final['crashes'] == 0 else 'NOT met'}")
    print("tuned gains:", np.array2string(tuned, precision=4, separator=", "))


if __name__ == "__main__":
    main()
