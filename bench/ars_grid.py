"""ARS hyperparameter grid per task, scored like Mania, Guy & Recht 2018 tuned their presets.

    python bench/ars_grid.py --task swimmer [--seeds 0 1 2] [--workers 2] [--cap-episodes N]
                             [--out /tmp/ars-grid-swimmer.jsonl] [--grid 'N,b,alpha,nu;...']

Every configuration (directions ``N``, top directions ``b``, step size ``alpha``, noise
``nu``; the version stays the preset's: V1 on Swimmer, V2-t on Hopper and HalfCheetah) is
trained with each seed exactly as ``bench/ars.py`` trains a preset (its ``run``: the
preset's job spec with these parameters, built by the service, evaluated every
``--eval-every`` iterations on ``--eval-episodes`` held-out episodes). Its score is the
mean over the seeds of the training episodes at the first evaluation at or above the
task's threshold (numerator: rollouts of perturbed policies, evaluation episodes not
counted; a seed that misses within ``--cap-episodes`` counts as the cap), and the figure
it is compared with (denominator) is Table 1 of the paper for the preset's version (ARS V1
on Swimmer-v1: 100 episodes to 325; V2-t on Hopper-v1: 1973 to 3120, on HalfCheetah-v1:
1707 to 3430; here the -v5 tasks). The configuration with the lowest score wins (ties: the earlier in the grid).

Early stop (exact, it never changes the winner): the seeds of a configuration run one
after the other (in ``--seeds`` order: the mean does not depend on it, so the seed that
failed with the old preset goes first), and a seed's training stops as soon as the episodes of the seeds done so
far plus its own reach ``len(seeds)`` x the best score found so far (shared by the worker
processes): from there the configuration can at best tie. Such a configuration is printed
as ``pruned`` with its lower bound. Configurations run in parallel, one per ``--workers``
process (each rollout is one single-threaded MuJoCo episode; run under ``nice -n 19``
beside other work). Each finished configuration is appended to ``--out`` as one JSON
line, and a rerun with the same ``--out`` skips the completed ones and resumes a pruned
one from its finished seeds (its bound was against the best, or ``--bound``, of its time).
``--bound`` starts the early stop from a given mean rather than the cap (the tasks whose
episodes are dear: 1.5 x Table 1), so a configuration worse than that is only bounded.
The evaluation screen (``--screen-episodes 5 --screen-fraction 0.8``, bench/ars.py's
``run``) scores an evaluation on its first 5 held-out episodes when their mean is below
0.8 x the threshold; ``--screen-episodes 0`` evaluates exactly as bench/ars.py does.
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing
import pathlib
import sys
import time

sys.path[0] = str(pathlib.Path(__file__).resolve().parent)

from ars import TASKS, run  # noqa: E402

# The grids (subsets of the paper's appendix grids, chosen for a 2-core machine; see
# docs/algorithms.md, "ARS presets"): N, b, alpha, nu per configuration, the preset first.
GRIDS = {
    # V1 (b = N; V1-t where b < N). With N = 1 the step is 2 alpha |delta| along the sign of
    # delta that did better, so alpha sets the speed and nu which sign is taken.
    "swimmer": [(1, 1, 0.02, 0.01)] + [
        (1, 1, a, nu) for a, nu in itertools.product((0.02, 0.04, 0.08), (0.01, 0.03))
        if (a, nu) != (0.02, 0.01)] + [
        # second round: nu = 0.01 left seed 1 short of the threshold at every alpha, 0.03 seed 0
        (1, 1, 0.02, 0.02), (2, 2, 0.02, 0.03), (2, 2, 0.04, 0.03), (2, 1, 0.04, 0.03),
        # third round: larger noise, and step sizes from 0.01 to 0.16 (no earlier one had all three seeds)
        (1, 1, 0.04, 0.05), (1, 1, 0.08, 0.05), (1, 1, 0.02, 0.05), (1, 1, 0.04, 0.1), (1, 1, 0.08, 0.1),
        (1, 1, 0.16, 0.05), (1, 1, 0.16, 0.1), (1, 1, 0.01, 0.03), (1, 1, 0.01, 0.05),
        # fourth round, around the first configuration that took all three seeds there under 2.5 x Table 1
        (1, 1, 0.005, 0.03), (1, 1, 0.0075, 0.03), (1, 1, 0.015, 0.03), (1, 1, 0.01, 0.02), (1, 1, 0.01, 0.04),
        (1, 1, 0.005, 0.02), (2, 2, 0.01, 0.03), (2, 1, 0.01, 0.03), (1, 1, 0.0075, 0.02), (1, 1, 0.015, 0.02),
        # fifth round, around the fourth's best (0.01, 0.04: 147), the slow seed 2 first
        (1, 1, 0.0125, 0.04), (1, 1, 0.02, 0.04), (1, 1, 0.01, 0.045), (1, 1, 0.0125, 0.035), (1, 1, 0.0075, 0.04),
        (1, 1, 0.015, 0.04), (2, 2, 0.01, 0.04), (2, 1, 0.01, 0.04), (1, 1, 0.01, 0.06), (1, 1, 0.0125, 0.05),
        # sixth round, around the fifth's best (0.015, 0.04: 133)
        (1, 1, 0.0175, 0.04), (1, 1, 0.015, 0.045), (1, 1, 0.015, 0.035), (1, 1, 0.0175, 0.045), (1, 1, 0.015, 0.05),
        (1, 1, 0.02, 0.045), (1, 1, 0.0175, 0.035), (1, 1, 0.0125, 0.045),
        # seventh round: larger noise (0.05 to 0.1), and 2 or 4 directions
        (1, 1, 0.005, 0.04), (1, 1, 0.0075, 0.05), (1, 1, 0.01, 0.08), (1, 1, 0.015, 0.06), (1, 1, 0.02, 0.06),
        (1, 1, 0.015, 0.1), (1, 1, 0.03, 0.06), (2, 2, 0.015, 0.04), (2, 2, 0.02, 0.04), (2, 1, 0.015, 0.04),
        (2, 1, 0.02, 0.04), (4, 4, 0.02, 0.04), (4, 2, 0.02, 0.04), (2, 2, 0.03, 0.04)],
    # V2-t, the most promising first (the early stop bites sooner): the step size before the
    # rest, since the preset's two good seeds needed ~1.5 x Table 1 and its third none.
    "hopper": [(8, 4, 0.01, 0.025), (8, 4, 0.02, 0.025), (8, 4, 0.02, 0.03), (4, 2, 0.02, 0.025),
               (16, 8, 0.02, 0.03), (8, 4, 0.015, 0.025), (8, 8, 0.02, 0.025), (4, 2, 0.01, 0.025),
               (16, 8, 0.01, 0.025), (8, 4, 0.01, 0.03)],
    # V2-t: fewer directions than the Zoo's 32 (its seed 1 needed 6,400 episodes), more top directions.
    "halfcheetah": [(32, 4, 0.02, 0.03), (16, 4, 0.02, 0.03), (16, 8, 0.03, 0.03), (8, 4, 0.02, 0.03),
                    (32, 4, 0.03, 0.03), (16, 4, 0.03, 0.03), (8, 4, 0.03, 0.03), (32, 8, 0.02, 0.03),
                    (16, 4, 0.02, 0.02)] + [
        # second round, around the first's best (16, 8, 0.03, 0.03: 2,133), under --bound 2133
        (16, 8, 0.04, 0.03), (8, 8, 0.03, 0.03), (16, 16, 0.03, 0.03), (16, 8, 0.03, 0.02), (8, 8, 0.04, 0.03),
        (16, 8, 0.025, 0.03), (16, 8, 0.03, 0.04), (8, 8, 0.03, 0.04), (8, 8, 0.025, 0.03),
        # third round: more directions and fewer, the noise between, b from N / 4 to N
        (32, 16, 0.03, 0.03), (8, 8, 0.03, 0.025), (16, 8, 0.03, 0.025), (16, 12, 0.03, 0.03), (12, 6, 0.03, 0.03),
        (24, 12, 0.03, 0.03), (8, 8, 0.035, 0.03), (16, 8, 0.035, 0.03), (8, 8, 0.03, 0.035), (16, 8, 0.03, 0.035),
        (4, 4, 0.03, 0.03), (4, 4, 0.02, 0.03), (4, 2, 0.02, 0.03), (32, 8, 0.03, 0.03), (32, 16, 0.02, 0.03),
        (8, 6, 0.03, 0.03)],
    "walker2d": [(40, 30, 0.03, 0.025)],
}
PAPER = {"swimmer": 100, "hopper": 1973, "halfcheetah": 1707}
"""Table 1 of Mania et al. 2018, the preset's version (Swimmer V1, the others V2-t)."""

_best = None


def _init(best) -> None:
    global _best
    _best = best


def _config(args: tuple) -> dict:
    task, (n, b, alpha, nu), seeds, cap, eval_every, eval_episodes, screen, finished = args
    params = {"num_directions": n, "top_directions": b, "step_size": alpha, "noise": nu}
    start, done, pruned = time.perf_counter(), list(finished), False
    total = float(sum(cap if s["episodes"] is None else s["episodes"] for s in done))
    for seed in seeds:
        if any(s["seed"] == seed for s in done):
            continue
        before = total

        def limit(before: float = before) -> float:
            return len(seeds) * _best.value - before

        r = run(task, seed, cap, eval_every, eval_episodes, params, limit, screen)
        print(f"  {task} N={n} b={b} alpha={alpha} nu={nu} seed {seed}: {r['episodes'] or '>' + str(r['trained'])} "
              f"(best held-out {r['best'] if r['best'] is None else round(r['best'])}, "
              f"{r['seconds']:.0f} s)", flush=True)
        count = r["episodes"] if r["episodes"] is not None else None
        if count is None and r["trained"] < cap:  # stopped by the bound, not by the cap
            done.append({"seed": seed, "episodes": None, "trained": r["trained"], "best": r["best"]})
            total += r["trained"]
            pruned = True
            break
        done.append({"seed": seed, "episodes": count, "trained": r["trained"], "best": r["best"]})
        total += cap if count is None else count
        if len(done) < len(seeds) and total >= len(seeds) * _best.value:
            pruned = True
            break
    mean = total / len(seeds)
    if not pruned:
        with _best.get_lock():
            _best.value = min(_best.value, mean)
    return {"task": task, "N": n, "b": b, "alpha": alpha, "nu": nu, "mean": None if pruned else mean,
            "lower_bound": mean, "pruned": pruned, "seeds": done, "seconds": time.perf_counter() - start}


def parse_grid(text: str) -> list[tuple]:
    out = []
    for part in text.split(";"):
        n, b, a, nu = part.split(",")
        out.append((int(n), int(b), float(a), float(nu)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=sorted(GRIDS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cap-episodes", type=int, default=None, help="default: bench/ars.py's per task")
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--screen-episodes", type=int, default=5, help="0: every evaluation on all episodes")
    parser.add_argument("--screen-fraction", type=float, default=0.8)
    parser.add_argument("--bound", type=float, default=None,
                        help="start the early stop from this mean instead of the cap (e.g. 1.5 x Table 1): "
                             "configurations above it are only bounded, never scored")
    parser.add_argument("--grid", default=None, help="'N,b,alpha,nu;...' instead of the task's grid")
    parser.add_argument("--out", default=None, help="JSON lines, one per configuration; rerun skips those in it")
    args = parser.parse_args()
    task, cap = args.task, args.cap_episodes or TASKS[args.task][3]
    grid = parse_grid(args.grid) if args.grid else GRIDS[task]
    out = pathlib.Path(args.out or f"/tmp/ars-grid-{task}.jsonl")
    previous = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.exists() else []
    # A pruned configuration goes on from its finished seeds (reached, or missed at the cap)
    # when it is in the grid again: its bound was against the best (or --bound) of its time.
    key = lambda p: (p["N"], p["b"], p["alpha"], p["nu"])  # noqa: E731
    resumed = {key(p): [s for s in p["seeds"] if s["episodes"] is not None or s["trained"] >= cap]
               for p in previous if p["pruned"]}
    previous = [p for p in previous if not p["pruned"]]
    seen = {key(p) for p in previous}
    best = multiprocessing.get_context("spawn").Value("d", min(
        (p["mean"] for p in previous if p["mean"] is not None), default=float(cap)))
    if args.bound is not None:
        best.value = min(best.value, args.bound)
    screen = (args.screen_episodes, args.screen_fraction) if args.screen_episodes else None
    jobs = [(task, c, args.seeds, cap, args.eval_every, args.eval_episodes, screen, resumed.get(c, []))
            for c in grid if c not in seen]
    results = list(previous)
    with multiprocessing.get_context("spawn").Pool(args.workers, initializer=_init, initargs=(best,)) as pool:
        for r in pool.imap_unordered(_config, jobs):
            results.append(r)
            with out.open("a") as f:
                f.write(json.dumps(r) + "\n")
            per_seed = ", ".join(str(s["episodes"] or f">{s['trained']}") for s in r["seeds"])
            score = f"pruned (>= {r['lower_bound']:.0f})" if r["pruned"] else f"mean {r['mean']:.0f}"
            print(f"{task} N={r['N']} b={r['b']} alpha={r['alpha']} nu={r['nu']}: {score}; per seed {per_seed} "
                  f"({r['seconds']:.0f} s)", flush=True)
    order = {c: i for i, c in enumerate(grid)}
    ranked = sorted((r for r in results if r["mean"] is not None),
                    key=lambda r: (r["mean"], order.get((r["N"], r["b"], r["alpha"], r["nu"]), len(order))))
    print(f"\n{'N':>3s} {'b':>3s} {'alpha':>6s} {'nu':>6s} {'mean':>7s} {'Table 1':>7s} {'ratio':>6s}  per seed")
    for r in ranked:
        per_seed = ", ".join(str(s["episodes"] or f">{s['trained']}") for s in r["seeds"])
        print(f"{r['N']:3d} {r['b']:3d} {r['alpha']:6.3f} {r['nu']:6.3f} {r['mean']:7.0f} {PAPER.get(task, 0):7d} "
              f"{r['mean'] / PAPER[task] if task in PAPER else float('nan'):6.2f}  {per_seed}")
    print(f"pruned: {sum(r['pruned'] for r in results)} of {len(results)}")


if __name__ == "__main__":
    main()
