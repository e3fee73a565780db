"""Sweeps through the service against the ARS Swimmer grid of ``bench/ars_grid.py`` and Optuna (issue 34).

    nice -n 19 python bench/sweep.py [--out /tmp/sweep-bench.jsonl] [--seeds 0 1 2 3 4]
                                     [--methods grid,random,cmaes,tpe-sha,tpe-hyperband] [--table]

The problem is the one the grid tuned the Swimmer preset on: ARS V1 on Swimmer-v5 (the
preset ``examples/ars-swimmer.json``), seeds 0, 1 and 2, and the score of a setting is the
grid's own: the mean over those seeds of the training episodes at the first evaluation whose
held-out return reaches 325 (``bench/ars.py``'s ``run``: an evaluation every 10 iterations on
20 held-out episodes, screened on their first 5 at 0.8 x the threshold as the grid was;
evaluation episodes are not counted). Lower is better.

Methods, each searching step size, noise and directions with successive halving on the
held-out return after 20, 60 and 120 training episodes per seed (``eta`` 3):

- ``grid``, ``random``, ``cmaes``: polsearch sweeps, ``examples/sweep-ars-swimmer-{grid,random,cmaes}.json``
  with ``searcher.seed`` set to the sweep seed, submitted with ``Client.sweep`` to a real
  ``polsearch serve --workers 1`` on a temporary SQLite database (``bench/live_server.py``),
  waited for with ``Client.wait_sweep``; the best is the leaderboard's first row
  (``Client.sweep_best_spec``). The grid has no randomness: it runs once, for every seed.
- ``tpe-sha``, ``tpe-hyperband``: Optuna's TPE sampler (seeded with the sweep seed) with its
  ``SuccessiveHalvingPruner`` (min resource 20, reduction factor 3) or ``HyperbandPruner``
  (20 to 120, factor 3) through ``study.ask()`` / ``trial.report`` / ``trial.should_prune()``
  / ``study.tell()``, over the same space (``optuna.distributions`` of the random sweep's
  file). A trial trains ARS in this process exactly as a sweep's job does (the job spec built by
  ``polsearch.service.spec.build``, one fresh PEGASUS scenario per iteration, the optimizer told
  the training returns) and reports, at 20, 60 and 120 episodes per seed, the mean over the
  three seeds of the held-out return the job would have had at that budget (its last
  iteration's validation episode, on the job's own held-out seed). Trials are asked until the
  next step would take the episodes past the budget: the larger of what the random and the
  CMA-ES sweep of the same seed spent (``--optuna-budget`` when neither has run); the trial
  cut short there is told FAIL. The best is
  ``study.best_trial``. Optuna is not a dependency of polsearch: install it into the virtualenv
  for this bench only (``.venv/bin/pip install optuna``; measured with 5.1.0).

Figures (the table printed at the end, medians over the sweep seeds):
- best score: the score above of each method's best setting (numerator) against the grid's
  best, 93 (denominator; N 1, b 1, alpha 0.02, nu 0.06, docs/algorithms.md). A scoring stops once
  the mean over the seeds must exceed ``--bound`` (default 300, 3.2 x 93), shown as ``> 300``.
- episodes: the training episodes the method spent (numerator): for a sweep the sum of the
  ``evaluations`` of all its jobs (one PEGASUS scenario per evaluation, so one episode each),
  for Optuna the episodes of its trials; held-out validation episodes and the incumbent's
  training-scenario episode of each iteration are not counted, as the grid did not count its
  evaluations. Denominator: the grid's total, the sum of the episodes every configuration of
  the grid spent per seed as docs/algorithms.md's "ARS presets" tables record them (``> X``
  counts X); ``GRID_SPENT`` holds those figures. Three of the grid's 61 settings (the second
  round's N = 2 ones) have no recorded figures, so the total is a lower bound.
- targets: a sweep's median best <= 1.1 x 93 with median episodes <= 1/3 of the grid's total;
  a sweep's median best <= the median best of each Optuna method at its (equal) budget.

Every finished run and every score is appended to ``--out`` as a JSON line; a rerun skips the
runs and scores already there (``--table`` only prints). Run under ``nice -n 19``: one worker,
one core (a Swimmer-v5 episode takes about 0.075 s on the 2-core development machine).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import statistics
import sys
import time
from typing import Any

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from ars import TASKS, run  # noqa: E402
from live_server import served  # noqa: E402
from polsearch.service.config import Settings  # noqa: E402
from polsearch.service.engine.seeds import training_seeds, validation_seeds  # noqa: E402
from polsearch.service.spec import JobSpec, build  # noqa: E402
from polsearch.service.spec.registry import ObjectiveRegistry  # noqa: E402
from polsearch.service.spec.sweep import configured  # noqa: E402
from polsearch.simulators.objective import mean_value  # noqa: E402

ROOT = HERE.parent
SEEDS = [0, 1, 2]
GRID_BEST = 93.0  # N 1, b 1, alpha 0.02, nu 0.06: 120, 60, 100 episodes on seeds 2, 1, 0
SWEEPS = ("grid", "random", "cmaes")
OPTUNA = ("tpe-sha", "tpe-hyperband")
METHODS = SWEEPS + OPTUNA

# The grid's spending: (N, b, alpha, nu) -> the training episodes each seed it ran spent, as the
# Swimmer tables of docs/algorithms.md ("ARS presets") record them, in the order they were run
# ("> X": X spent without reaching 325; a seed not run spent nothing). 58 of the 61 settings of
# bench/ars_grid.py's GRIDS["swimmer"]; (2, 2, 0.02, 0.03), (2, 2, 0.04, 0.03), (2, 1, 0.04, 0.03)
# have no recorded figures.
GRID_SPENT: dict[tuple[int, int, float, float], tuple[int, ...]] = {
    # first and second round, seeds 1, 0, 2
    (1, 1, 0.02, 0.01): (2500, 220, 140), (1, 1, 0.02, 0.03): (80, 480, 640), (1, 1, 0.02, 0.02): (1200,),
    (1, 1, 0.04, 0.01): (600,), (1, 1, 0.04, 0.03): (120, 480), (1, 1, 0.08, 0.01): (600,),
    # third and fourth round, seeds 1, 0, 2
    (1, 1, 0.08, 0.03): (600,), (1, 1, 0.04, 0.05): (300, 260, 40), (1, 1, 0.08, 0.05): (600,),
    (1, 1, 0.02, 0.05): (300, 160, 140), (1, 1, 0.04, 0.1): (60, 540), (1, 1, 0.08, 0.1): (600,),
    (1, 1, 0.16, 0.05): (600,), (1, 1, 0.16, 0.1): (600,), (1, 1, 0.01, 0.03): (120, 120, 220),
    (1, 1, 0.01, 0.05): (320, 140), (1, 1, 0.005, 0.03): (140, 200, 120), (1, 1, 0.0075, 0.03): (120, 220, 120),
    (1, 1, 0.015, 0.03): (460,), (1, 1, 0.01, 0.02): (460,), (1, 1, 0.01, 0.04): (100, 100, 240),
    (1, 1, 0.005, 0.02): (360, 80), (2, 2, 0.01, 0.03): (160, 160, 120), (2, 1, 0.01, 0.03): (120, 160, 160),
    (1, 1, 0.0075, 0.02): (120, 180, 140), (1, 1, 0.015, 0.02): (160, 280),
    # fifth and sixth round, seeds 2, 1, 0
    (1, 1, 0.0125, 0.04): (220, 160, 62), (1, 1, 0.02, 0.04): (200, 242), (1, 1, 0.01, 0.045): (380, 62),
    (1, 1, 0.0125, 0.035): (180, 180, 82), (1, 1, 0.0075, 0.04): (180, 262), (1, 1, 0.015, 0.04): (140, 120, 140),
    (2, 2, 0.01, 0.04): (360, 40), (2, 1, 0.01, 0.04): (320, 80), (1, 1, 0.01, 0.06): (180, 100, 120),
    (1, 1, 0.0125, 0.05): (160, 240), (1, 1, 0.0175, 0.04): (160, 240), (1, 1, 0.015, 0.045): (220, 180),
    (1, 1, 0.015, 0.035): (280, 120), (1, 1, 0.0175, 0.045): (400,), (1, 1, 0.015, 0.05): (240, 160),
    (1, 1, 0.02, 0.045): (240, 160), (1, 1, 0.0175, 0.035): (400,), (1, 1, 0.0125, 0.045): (180, 220),
    # seventh round, seeds 2, 1, 0
    (1, 1, 0.005, 0.04): (320, 80), (1, 1, 0.0075, 0.05): (240, 120, 40), (1, 1, 0.01, 0.08): (160, 160, 80),
    (1, 1, 0.015, 0.06): (400,), (1, 1, 0.02, 0.06): (120, 60, 100), (1, 1, 0.015, 0.1): (200, 80),
    (1, 1, 0.03, 0.06): (280,), (2, 2, 0.015, 0.04): (240, 40), (2, 2, 0.02, 0.04): (280,),
    (2, 1, 0.015, 0.04): (280,), (2, 1, 0.02, 0.04): (280,), (4, 4, 0.02, 0.04): (240, 40),
    (4, 2, 0.02, 0.04): (240, 40), (2, 2, 0.03, 0.04): (240, 40),
}
GRID_TOTAL = sum(sum(spent) for spent in GRID_SPENT.values())


def example(method: str) -> dict[str, Any]:
    """The sweep file of a polsearch method (the random one also gives Optuna its space and schedule)."""
    return json.loads((ROOT / "examples" / f"sweep-ars-swimmer-{method}.json").read_text())


def ars_params(values: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """N, b, alpha, nu of a configuration (``values`` at dotted paths) over the base job's ARS parameters."""
    params = dict(base["algorithm"]["params"])
    for path, value in values.items():
        params[path.split(".", 2)[2]] = value
    n = int(params["num_directions"])
    b = n if params.get("top_directions") is None else int(params["top_directions"])
    return {"num_directions": n, "top_directions": b, "step_size": float(params["step_size"]),
            "noise": float(params["noise"])}


# -- polsearch sweeps through the service --------------------------------------------------------


def run_sweep(method: str, seed: int, client: Any) -> dict[str, Any]:
    """One sweep through the service: its best setting and the training episodes all its jobs spent."""
    searcher, _, configurations = method.partition(":")
    spec = example(searcher)
    if configurations:  # "random:45": the file with more configurations
        spec["searcher"]["configurations"] = int(configurations)
        spec["name"] = f"{spec['name']}-{configurations}"
    spec["name"] = f"{spec['name']}-seed{seed}"
    spec["searcher"]["seed"] = seed
    start = time.monotonic()
    sweep = client.sweep(spec)
    sweep = client.wait_sweep(sweep["id"], poll_s=5.0)
    wall_s = time.monotonic() - start
    results = client.sweep_results(sweep["id"])
    best = client.sweep_best_spec(sweep["id"])
    jobs, offset = [], 0
    while True:
        page = client.jobs(limit=1000, offset=offset)
        jobs.extend(j for j in page["items"] if j["name"].startswith(spec["name"] + "/"))
        offset += len(page["items"])
        if not page["items"] or offset >= page["total"]:
            break
    leader = next(row for row in results["leaderboard"] if row["mean"] is not None)
    return {"kind": "run", "method": method, "seed": seed, "state": sweep["state"],
            "best": ars_params(leader["values"], spec["base"]), "best_held_out": leader["mean"],
            "best_rung": leader["rung"], "best_spec_params": best["algorithm"]["params"],
            "spent": sum(j["progress"]["evaluations"] for j in jobs), "jobs": len(jobs),
            "failed_jobs": sum(j["state"] != "succeeded" for j in jobs),
            "configurations": len(results["leaderboard"]), "judged": [r["judged"] for r in results["rungs"]],
            "wall_s": wall_s}


# -- Optuna, training ARS in this process as a sweep's job does ------------------------------------


class Trainer:
    """One (configuration, seed) job of the random sweep's base, iterated as the job runner iterates it."""

    def __init__(self, base: dict[str, Any], values: dict[str, Any], seed: int) -> None:
        spec = configured(base, values, seed=seed, resource="max_evaluations", budget=10**6, name="optuna")
        self.spec = JobSpec.model_validate(spec)
        job = build(self.spec, ObjectiveRegistry(entry_points=False), Settings())
        self.objective, self.opt, self.seed = job.objective, job.optimizer, seed
        self.held_out = validation_seeds(seed, self.spec.pegasus.validation)
        self.episodes, self.iteration, self.validation = 0, 0, None

    def train_to(self, budget: int) -> float:
        """Iterate until ``budget`` training episodes (the job's stop rule); the last iteration's held-out value.

        As in a job, each iteration's held-out value is the incumbent's (the optimizer's mean before the
        iteration's update); only the last iteration's is computed, the others would not be used."""
        while self.episodes < budget:
            incumbent = self.opt.mean.copy()
            X = self.opt.ask()
            if self.episodes + len(X) * self.spec.pegasus.scenarios >= budget:
                self.validation = mean_value([self.objective.evaluate(incumbent, s) for s in self.held_out])
            train = training_seeds(self.seed, self.spec.pegasus.scenarios, self.iteration)
            results = [self.objective.evaluate(x, s) for x in X for s in train]
            told = [mean_value(results[i * len(train):(i + 1) * len(train)], training=True) for i in range(len(X))]
            self.opt.tell(X, told)
            self.objective.update(results)
            self.episodes += len(results)
            self.iteration += 1
        return float(self.validation)


def run_optuna(method: str, seed: int, budget: int) -> dict[str, Any]:
    """TPE with successive halving or Hyperband through Optuna's ask/tell, until the episode budget."""
    import optuna
    from optuna.distributions import CategoricalDistribution, FloatDistribution

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    spec = example("random")
    budgets = [20, 60, 120]
    assert budgets == [spec["schedule"]["min_budget"] * spec["schedule"]["eta"] ** k for k in range(2)] + \
        [spec["schedule"]["max_budget"]]
    space = {}
    for path, dim in spec["space"].items():
        space[path] = (CategoricalDistribution(dim["values"]) if dim["type"] == "choice" else
                       FloatDistribution(dim["low"], dim["high"], log=dim.get("log", False)))
    eta = spec["schedule"]["eta"]
    pruner = (optuna.pruners.SuccessiveHalvingPruner(min_resource=budgets[0], reduction_factor=eta)
              if method == "tpe-sha" else
              optuna.pruners.HyperbandPruner(min_resource=budgets[0], max_resource=budgets[-1], reduction_factor=eta))
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed), pruner=pruner)
    start, spent, trials, stop = time.monotonic(), 0, 0, False
    while not stop:
        trial = study.ask(space)
        trials += 1
        trainers = [Trainer(spec["base"], trial.params, s) for s in spec["seeds"]]
        state, value = optuna.trial.TrialState.COMPLETE, None
        for step in budgets:
            need = sum(max(0, step - t.episodes) for t in trainers)
            if spent + need > budget:  # the next step would pass the budget: stop here
                state, stop = optuna.trial.TrialState.FAIL, True
                break
            before = sum(t.episodes for t in trainers)
            value = statistics.mean(t.train_to(step) for t in trainers)
            spent += sum(t.episodes for t in trainers) - before
            trial.report(value, step)
            if step != budgets[-1] and trial.should_prune():
                state = optuna.trial.TrialState.PRUNED
                break
        study.tell(trial, value if state == optuna.trial.TrialState.COMPLETE else None, state=state)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = study.best_trial if complete else max(
        (t for t in study.trials if t.intermediate_values), key=lambda t: (max(t.intermediate_values),
                                                                          t.intermediate_values[max(t.intermediate_values)]))
    return {"kind": "run", "method": method, "seed": seed, "state": "succeeded",
            "best": ars_params(best.params, spec["base"]),
            "best_held_out": best.value if best.value is not None else best.intermediate_values[max(best.intermediate_values)],
            "spent": spent,
            "trials": trials, "complete": len(complete),
            "pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in study.trials),
            "budget": budget, "optuna": optuna.__version__, "wall_s": time.monotonic() - start}


# -- the grid's score of a setting ----------------------------------------------------------------


def key(params: dict[str, Any]) -> str:
    return json.dumps([params["num_directions"], params["top_directions"], round(params["step_size"], 12),
                       round(params["noise"], 12)])


def score(params: dict[str, Any], cap: int, bound: float) -> dict[str, Any]:
    """The grid's score: mean over seeds 0-2 of the episodes to 325 (bench/ars.py's run, the grid's screen),
    stopped once the mean must exceed ``bound`` (then ``bounded``, the mean a lower bound)."""
    start, total, per_seed, bounded = time.monotonic(), 0.0, [], False
    for i, seed in enumerate(SEEDS):
        before = total
        r = run("swimmer", seed, cap, 10, 20, params, lambda before=before: len(SEEDS) * bound - before, (5, 0.8))
        if r["episodes"] is not None:  # reached 325
            total += r["episodes"]
            per_seed.append(r["episodes"])
        elif r["trained"] >= cap:  # missed within the cap: counts as the cap, as in the grid
            total += cap
            per_seed.append(f">{r['trained']}")
        else:  # stopped by the bound
            total += r["trained"]
            per_seed.append(f">{r['trained']}")
            bounded = True
            break
        if total >= len(SEEDS) * bound and i < len(SEEDS) - 1:
            bounded = True
            break
    return {"kind": "score", "key": key(params), "params": params, "score": total / len(SEEDS),
            "bounded": bounded, "per_seed": per_seed, "cap": cap, "bound": bound,
            "seconds": time.monotonic() - start}


# -- the table ------------------------------------------------------------------------------------


def show(value: float, bounded: bool) -> str:
    return f"> {value:.0f}" if bounded else f"{value:.0f}"


def table(records: list[dict[str, Any]], seeds: list[int]) -> str:
    scores = {r["key"]: r for r in records if r["kind"] == "score"}
    runs = {(r["method"], r["seed"]): r for r in records if r["kind"] == "run"}
    lines = [(f"grid (bench/ars_grid.py, 61 settings): best {GRID_BEST:.0f} episodes (N 1, b 1, alpha 0.02, "
              f"nu 0.06); training episodes {GRID_TOTAL:,} (the {len(GRID_SPENT)} settings docs/algorithms.md "
              f"records; 3 unrecorded)"), "",
             (f"{'method':14s} {'seed':>4s} {'N':>2s} {'b':>2s} {'alpha':>7s} {'nu':>7s} {'held-out':>8s} "
              f"{'score':>6s} {'/ 93':>5s}  per seed          {'episodes':>8s} {'/ grid':>7s}")]
    summary = []
    extra = sorted({r["method"] for r in records if r["kind"] == "run"} - set(METHODS))
    for method in (*METHODS, *extra):
        rows = []
        for seed in seeds[:1] if method == "grid" else seeds:  # the grid has no randomness: one run
            r = runs.get((method, 0 if method == "grid" else seed))
            if r is None:
                continue
            s = scores.get(key(r["best"]))
            p = r["best"]
            if s is not None:
                rows.append((s["score"], s["bounded"], r["spent"]))
            per_seed = ", ".join(map(str, s["per_seed"])) if s else "(not scored)"
            ratio = f"{'>' if s['bounded'] else ''}{s['score'] / GRID_BEST:.2f}" if s else "-"
            lines.append(f"{method:14s} {'all' if method == 'grid' else seed:>4} {p['num_directions']:2d} "
                         f"{p['top_directions']:2d} {p['step_size']:7.4f} {p['noise']:7.4f} {r['best_held_out']:8.1f} "
                         f"{show(s['score'], s['bounded']) if s else '-':>6s} {ratio:>5s}  {per_seed:17s} "
                         f"{r['spent']:8,d} {r['spent'] / GRID_TOTAL:7.3f}")
        if rows:
            ranked = sorted(rows, key=lambda x: (x[1], x[0]))  # a bounded score above every scored one
            mid = ranked[(len(ranked) - 1) // 2] if len(ranked) % 2 else None
            median = (mid[0], mid[1]) if mid else (statistics.mean(x[0] for x in ranked[len(ranked) // 2 - 1:
                                                                                          len(ranked) // 2 + 1]),
                                                    any(x[1] for x in ranked[len(ranked) // 2 - 1:len(ranked) // 2 + 1]))
            summary.append((method, len(rows), median, statistics.median(x[2] for x in rows)))
    lines += ["", (f"{'method':14s} {'runs':>4s} {'median best':>11s} {'/ 93':>5s} {'<= 1.1 x 93':>11s} "
                   f"{'median episodes':>15s} {'/ grid':>7s} {'<= 1/3':>6s}")]
    for method, n, (best, bounded), spent in summary:
        ratio = f"{'>' if bounded else ''}{best / GRID_BEST:.2f}"
        lines.append(f"{method:14s} {n:4d} {show(best, bounded):>11s} {ratio:>5s} "
                     f"{'yes' if best <= 1.1 * GRID_BEST and not bounded else 'no':>11s} {spent:15,.0f} "
                     f"{spent / GRID_TOTAL:7.3f} {'yes' if spent <= GRID_TOTAL / 3 else 'no':>6s}")
    medians = {m: (b, bd) for m, _, (b, bd), _ in summary}
    spending = {m: spent for m, _, _, spent in summary}
    sweeps = [m for m in medians if m.partition(":")[0] in SWEEPS]
    optunas = [m for m in medians if m.partition(":")[0] in OPTUNA]
    for sweep in sweeps:
        for other in optunas:
            (a, ab), (b, bb) = medians[sweep], medians[other]
            ok = (not ab and (bb or a <= b)) or (ab and bb and a <= b)
            lines.append(f"{sweep} median best {show(a, ab)} ({spending[sweep]:,.0f} episodes) <= {other}'s "
                         f"{show(b, bb)} ({spending[other]:,.0f} episodes): {'yes' if ok else 'no'}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/sweep-bench.jsonl")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="sweep seeds")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help="of " + ", ".join(METHODS) + "; random:K or cmaes:K runs the file with K configurations, "
                             "tpe-sha:B or tpe-hyperband:B gives Optuna B training episodes")
    parser.add_argument("--optuna-budget", type=int, default=1700, help="training episodes per Optuna run")
    parser.add_argument("--cap-episodes", type=int, default=TASKS["swimmer"][3], help="per seed, when scoring")
    parser.add_argument("--bound", type=float, default=300.0, help="scoring stops once the mean must exceed it")
    parser.add_argument("--table", action="store_true", help="only print the table of --out")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    records = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.exists() else []

    def record(r: dict[str, Any]) -> None:
        records.append(r)
        with out.open("a") as f:
            f.write(json.dumps(r) + "\n")

    methods = args.methods.split(",")
    if not args.table:
        done = {(r["method"], r["seed"]) for r in records if r["kind"] == "run"}
        todo = [(m, s) for s in args.seeds for m in methods if (m, 0 if m == "grid" else s) not in done
                and not (m == "grid" and s != args.seeds[0])]
        server = served(1) if any(m.partition(":")[0] in SWEEPS for m, _ in todo) else None
        with server or contextlib.nullcontext() as served_at:
            from polsearch.service.cli.client import Client
            client = Client(served_at[0], timeout=60.0) if served_at else None
            for method, seed in todo:
                seed = 0 if method == "grid" else seed
                if method.partition(":")[0] in SWEEPS:
                    r = run_sweep(method, seed, client)
                elif method.partition(":")[2]:  # tpe-sha:B: Optuna with a budget of B episodes (the grid's 3300)
                    r = {**run_optuna(method.partition(":")[0], seed, int(method.partition(":")[2])), "method": method}
                else:  # the larger spending of the random and CMA-ES sweeps of this seed, when measured
                    spent = [x["spent"] for x in records if x["kind"] == "run" and x["method"] in ("random", "cmaes")
                             and x["seed"] == seed]
                    r = run_optuna(method, seed, max(spent) if spent else args.optuna_budget)
                record(r)
                print(f"{method} seed {seed}: best {r['best']} (held-out {r['best_held_out']:.1f}), "
                      f"{r['spent']} episodes, {r['wall_s']:.0f} s", flush=True)
                if key(r["best"]) not in {x["key"] for x in records if x["kind"] == "score"}:
                    s = score(r["best"], args.cap_episodes, args.bound)
                    record(s)
                    print(f"  score {show(s['score'], s['bounded'])} ({', '.join(map(str, s['per_seed']))}; "
                          f"{s['seconds']:.0f} s)", flush=True)
    print(table(records, args.seeds))


if __name__ == "__main__":
    main()
