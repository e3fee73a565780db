"""PPO presets on the MuJoCo tasks beside OpenAI Baselines' ppo2 and CleanRL; PPO's speed beside TRPO's.

    python bench/ppo.py --envs Hopper-v5 HalfCheetah-v5 Walker2d-v5 Swimmer-v5 --seeds 0 1 2 10 11
    python bench/ppo.py --envs Hopper-v5 --seeds 0 --timesteps 200000 --set objective=kl_penalty   # an ablation
    python bench/ppo.py --summarize /tmp/ppo-bench                  # the table of the finished runs
    python bench/ppo.py --compare-trpo --envs Hopper-v5 --timesteps 100000   # steps/s of PPO and TRPO, one run

Each (task, seed) is one process (``--workers`` at a time) that runs the preset
``examples/ppo-<task>.json`` with that seed, validated and built by the service's
``JobSpec`` and ``polsearch.service.spec.build`` and collected with the job runner's own
units of work (``polsearch.simulators.trajectory_sources.collect_chunk``), so its learning
curve is the one a job of that preset records. A run stops, as the job does, before a
batch that would pass ``--timesteps`` (1M by default). It writes its curve to
``<log-dir>/<task>-<algorithm>-s<seed>.log`` as it goes and its figures to ``.json``.

Scores, as the references report them:

- ``last 100``: the mean raw (unscaled) return of the last 100 training episodes, the
  figure Baselines' and CleanRL's learning curves end with (numerator of the ratio);
- ``held-out``: the deterministic return (mean action, the normalization the policy was
  trained with) of the final policy on ``--eval-episodes`` (20) episodes of scenario
  seeds 1000000 + i, scored by the functions ``POST /v1/evaluate {"job"}`` scores a
  trajectory job's best with: the policy rebuilt from the metadata the job stores with
  it (``policy_from_metadata``), flown by ``score_bound_policy``.

Reference figures (the denominator), 1M steps: OpenAI Baselines ``ppo2`` on the MuJoCo
-v2 tasks, 6 seeds (Baselines' benchmark page, ``benchmarks_mujoco1M``): HalfCheetah 1669,
Hopper 2316, Walker2d 3425, Swimmer 111; CleanRL ``ppo_continuous_action`` on -v4, 3 seeds
(CleanRL's PPO documentation): HalfCheetah 1443, Hopper 2383, Walker2d 2288. The target
of a task is the higher of the two.

``--compare-trpo`` runs the PPO and the TRPO preset of each task for ``--timesteps``
with the same seed, at the same time (one process each, so both see the same machine),
and prints steps/s of each and their ratio (PPO / TRPO), with the split of each run's
wall time: rollout (simulation and the policy's forward passes), update (the
optimizer's ``tell``) and write (serializing the checkpoint, ``state_dict`` to JSON, as
the runner does after every iteration).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import pathlib
import sys
import time
from typing import Any

# One BLAS thread per run (set before numpy loads; the spawned runs inherit it): a run's matrices are small, and
# with --workers runs on as many cores, BLAS's own threads oversubscribe them (PPO's update took 2.5x as long).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

# Run as ``python bench/ppo.py`` the script's folder is first on sys.path, where
# bench/optimizers.py would shadow the optimizers package: put the repository root there.
sys.path[0] = str(pathlib.Path(__file__).resolve().parents[1])

from bench.trpo import parse_overrides  # noqa: E402
from polsearch.common.jsonable import jsonable  # noqa: E402
from polsearch.service.config import Settings  # noqa: E402
from polsearch.service.engine.trajectory import policy_metadata  # noqa: E402
from polsearch.service.spec import JobSpec, build  # noqa: E402
from polsearch.service.spec.registry import ObjectiveRegistry  # noqa: E402
from polsearch.simulators.trajectory_sources import (collect_chunk, policy_from_metadata,  # noqa: E402
                                                     score_bound_policy, trajectory_source)

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRESETS = {"Hopper-v5": "hopper", "HalfCheetah-v5": "halfcheetah", "Walker2d-v5": "walker2d", "Swimmer-v5": "swimmer"}
# 1M steps. Baselines ppo2 (-v2, 6 seeds) and CleanRL ppo_continuous_action (-v4, 3 seeds); None: not reported.
BASELINES_PPO2 = {"Hopper-v5": 2316.0, "HalfCheetah-v5": 1669.0, "Walker2d-v5": 3425.0, "Swimmer-v5": 111.0}
CLEANRL_PPO = {"Hopper-v5": 2383.0, "HalfCheetah-v5": 1443.0, "Walker2d-v5": 2288.0, "Swimmer-v5": None}
EVAL_SEED_BASE = 1_000_000
LAST_EPISODES = 100
TUNED_SEEDS = (0, 1, 2)  # the seeds the presets were chosen on; others are reported as unseen


def target(env_id: str) -> float:
    """The higher of the two references."""
    return max(v for v in (BASELINES_PPO2[env_id], CLEANRL_PPO[env_id]) if v is not None)


def preset_spec(env_id: str, algorithm: str, seed: int, timesteps: int, overrides: dict[str, Any]) -> JobSpec:
    """``examples/<algorithm>-<task>.json`` with this seed, budget and parameter overrides."""
    spec = json.loads((ROOT / "examples" / f"{algorithm}-{PRESETS[env_id]}.json").read_text())
    spec["algorithm"]["params"].update(overrides)
    spec.update(seed=seed, budget={"max_timesteps": timesteps})
    return JobSpec.model_validate(spec)


def held_out_return(source: Any, opt: Any, episodes: int) -> float:
    """The final mean policy rebuilt from the metadata a job stores with its best, on the held-out episodes."""
    metadata = json.loads(json.dumps(policy_metadata(source, opt, opt.scoring_normalization)))
    bound = policy_from_metadata(metadata, opt.mean.tolist())
    return float(np.mean([r.value for r in score_bound_policy(source, bound,
                                                              [EVAL_SEED_BASE + i for i in range(episodes)])]))


def run_preset(env_id: str, algorithm: str, seed: int, timesteps: int, overrides: dict[str, Any],
               eval_episodes: int, log_dir: str) -> dict[str, Any]:
    """One preset run; writes its curve to the log as it goes and returns (and saves) its figures."""
    spec = preset_spec(env_id, algorithm, seed, timesteps, overrides)
    job = build(spec, ObjectiveRegistry(entry_points=False), Settings())
    opt, source = job.optimizer, trajectory_source(job.objective)
    stem = pathlib.Path(log_dir) / f"{PRESETS[env_id]}-{algorithm}-s{seed}"
    phases = {"rollout": 0.0, "update": 0.0, "write": 0.0}
    episodes: list[float] = []
    curve: list[list[Any]] = []
    start = time.perf_counter()
    with open(f"{stem}.log", "w") as log:
        log.write(f"{env_id} {algorithm} seed {seed}: {json.dumps(spec.algorithm.params)}\n"
                  f"{'iter':>4} {'steps':>8} {'last100':>8} {'kl':>7} {'clip':>5} {'entropy':>7} {'expl_var':>8} "
                  f"{'wall_s':>7}\n")
        while True:
            request = opt.ask()
            if opt.timesteps + request.timesteps * len(request.seeds) > timesteps:  # the job's budget rule
                break
            t0 = time.perf_counter()
            trajectories = [tr for i in range(len(request.seeds)) for tr in collect_chunk(source, opt.policy, request, i)]
            t1 = time.perf_counter()
            stats = opt.tell(request, trajectories)
            t2 = time.perf_counter()
            json.dumps(jsonable(opt.state_dict()), allow_nan=False)
            t3 = time.perf_counter()
            for name, seconds in zip(phases, (t1 - t0, t2 - t1, t3 - t2)):
                phases[name] += seconds
            episodes += [tr.episode_return for tr in trajectories if tr.complete]
            last = float(np.mean(episodes[-LAST_EPISODES:])) if episodes else None
            curve.append([stats["timesteps"], last])
            fmt = lambda v, f: "-".rjust(int(f.split(".")[0][1:])) if v is None else format(v, f)  # noqa: E731
            log.write(f"{stats['iteration']:>4} {stats['timesteps']:>8} {fmt(last, '>8.1f')} "
                      f"{fmt(stats.get('kl'), '>7.4f')} {fmt(stats.get('clip_fraction'), '>5.2f')} "
                      f"{stats['entropy']:>7.3f} {fmt(stats['explained_variance'], '>8.2f')} "
                      f"{time.perf_counter() - start:>7.1f}\n")
            log.flush()
        train_wall = time.perf_counter() - start
        final = held_out_return(source, opt, eval_episodes)
        log.write(f"last {LAST_EPISODES} training episodes {curve[-1][1]:.1f}; held-out deterministic return "
                  f"{final:.1f} ({eval_episodes} episodes); {train_wall:.0f} s\n")
    result = {"env": env_id, "algorithm": algorithm, "seed": seed, "overrides": overrides, "timesteps": opt.timesteps,
              "last100": curve[-1][1], "held_out": final, "episodes": len(episodes), "curve": curve,
              "wall_s": train_wall, "steps_per_s": opt.timesteps / train_wall, "phases_s": phases}
    pathlib.Path(f"{stem}.json").write_text(json.dumps(result))
    return result


def _run_preset(args: tuple) -> dict[str, Any]:
    return run_preset(*args)


def mean_se(values: list[float]) -> str:
    """``mean +- standard error`` (no s.e. for one value)."""
    a = np.asarray(values, dtype=float)
    se = a.std(ddof=1) / math.sqrt(a.size) if a.size > 1 else float("nan")
    return f"{a.mean():.0f} +- {se:.0f}" if a.size > 1 else f"{a.mean():.0f}"


def print_summary(results: list[dict[str, Any]]) -> None:
    """Per task: last-100 and held-out figures over the tuned seeds and the unseen ones, next to the references."""
    print(f"\n{'task':<15} {'seeds':<8} {'last 100 episodes':>17} {'held-out (20)':>14} {'Baselines':>9} "
          f"{'CleanRL':>7} {'target':>6} {'ratio':>5}  {'unseen seeds: last 100 / held-out':<34} steps/s")
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault(r["env"], []).append(r)
    for env_id, runs in groups.items():
        runs.sort(key=lambda r: r["seed"])
        tuned = [r for r in runs if r["seed"] in TUNED_SEEDS]
        unseen = [r for r in runs if r["seed"] not in TUNED_SEEDS]
        main = tuned or runs
        last = [r["last100"] for r in main]
        cleanrl = CLEANRL_PPO[env_id]
        unseen_text = ", ".join(f"s{r['seed']} {r['last100']:.0f} / {r['held_out']:.0f}" for r in unseen) or "-"
        print(f"{env_id:<15} {','.join(str(r['seed']) for r in main):<8} {mean_se(last):>17} "
              f"{mean_se([r['held_out'] for r in main]):>14} {BASELINES_PPO2[env_id]:>9.0f} "
              f"{'-' if cleanrl is None else f'{cleanrl:.0f}':>7} {target(env_id):>6.0f} "
              f"{np.mean(last) / target(env_id):>5.2f}  {unseen_text:<34} "
              f"{np.mean([r['steps_per_s'] for r in runs]):.0f}")
        per_seed = ", ".join(f"s{r['seed']} {r['last100']:.0f}" for r in runs)
        print(f"{'':<15} per seed (last 100): {per_seed}")


def print_comparison(results: list[dict[str, Any]]) -> None:
    """Steps/s of PPO and TRPO per task, their ratio, and where each run's time went."""
    print(f"\n{'task':<15} {'alg':<5} {'steps':>8} {'wall_s':>7} {'steps/s':>8} {'PPO/TRPO':>8}  "
          f"{'rollout':>8} {'update':>8} {'write':>8}")
    by_task: dict[str, dict[str, dict[str, Any]]] = {}
    for r in results:
        by_task.setdefault(r["env"], {})[r["algorithm"]] = r
    for env_id, runs in by_task.items():
        ratio = runs["ppo"]["steps_per_s"] / runs["trpo"]["steps_per_s"]
        for algorithm in ("ppo", "trpo"):
            r = runs[algorithm]
            shares = [100 * r["phases_s"][p] / r["wall_s"] for p in ("rollout", "update", "write")]
            print(f"{env_id:<15} {algorithm:<5} {r['timesteps']:>8} {r['wall_s']:>7.0f} {r['steps_per_s']:>8.0f} "
                  f"{f'{ratio:.2f}' if algorithm == 'ppo' else '':>8}  " + " ".join(f"{s:>7.1f}%" for s in shares))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 10, 11])
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="budget per run")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="PPO parameter overrides")
    parser.add_argument("--workers", type=int, default=2, help="runs at the same time")
    parser.add_argument("--log-dir", default="/tmp/ppo-bench")
    parser.add_argument("--summarize", metavar="DIR", help="only print the table of the runs saved in DIR")
    parser.add_argument("--skip-existing", action="store_true", help="reuse the runs already in --log-dir")
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out episodes of the final policy")
    parser.add_argument("--compare-trpo", action="store_true",
                        help="steps/s of the PPO and TRPO presets, run side by side (seed: the first of --seeds)")
    args = parser.parse_args()
    if args.summarize:
        print_summary([json.loads(p.read_text()) for p in sorted(pathlib.Path(args.summarize).glob("*-ppo-s*.json"))])
        return
    pathlib.Path(args.log_dir).mkdir(parents=True, exist_ok=True)
    overrides = parse_overrides(args.set)
    if args.compare_trpo:
        jobs = [(env_id, algorithm, args.seeds[0], args.timesteps, overrides if algorithm == "ppo" else {},
                 args.eval_episodes, args.log_dir) for env_id in args.envs for algorithm in ("ppo", "trpo")]
        with multiprocessing.get_context("spawn").Pool(2) as pool:
            print_comparison(pool.map(_run_preset, jobs))
        return
    jobs = [(env_id, "ppo", seed, args.timesteps, overrides, args.eval_episodes, args.log_dir)
            for env_id in args.envs for seed in args.seeds]
    results = []
    if args.skip_existing:
        saved = [pathlib.Path(args.log_dir) / f"{PRESETS[job[0]]}-ppo-s{job[2]}.json" for job in jobs]
        results = [json.loads(path.read_text()) for path in saved if path.exists()]
        jobs = [job for job, path in zip(jobs, saved) if not path.exists()]
    print(f"{len(jobs)} runs, {args.workers} at a time; curves in {args.log_dir}/<task>-ppo-s<seed>.log", flush=True)
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for r in pool.imap_unordered(_run_preset, jobs):
            results.append(r)
            print(f"{r['env']} seed {r['seed']}: last 100 {r['last100']:.1f}, held-out {r['held_out']:.1f} "
                  f"in {r['wall_s']:.0f} s", flush=True)
    print_summary(results)


if __name__ == "__main__":
    main()
