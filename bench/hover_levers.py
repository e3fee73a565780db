"""Levers of the moderate hover preset, screened in-process: which best flies, on many held-out scenarios.

    python bench/hover_levers.py --seed 2 [--spec examples/hover-moderate.json] [--held-out 128]
                                 [--set objective.params.w_control=3] [--select-validation 32] [--procs 2]

The job file (``--set`` edits a dotted path first, as in ``bench/hover_moderate.py``) is
built by the service's own ``build`` and run by the episodic loop the runner runs (ask, the
candidates on the job's training scenarios, the aggregate told), without a server, so a
lever costs what its evaluations cost. Three controllers of the run are scored on
``--held-out`` scenarios that no job trains on (``validation_seeds(9000, 32)`` first, the set
``bench/hover_moderate.py`` uses, then ``validation_seeds(9100, N - 32)``):

- ``best``: the best training row, what a job's best is by default (``pegasus.select``
  ``training``);
- ``mean``: the optimizer's final mean;
- ``vbest`` (with ``--select-validation V``): the incumbent with the best mean return on
  the job's V validation scenarios, what ``pegasus.select: "validation"`` keeps.

Printed as one JSON line: per controller the mean, median and worst RMS position error (m)
and the crashes on all held-out scenarios (with their indices) and on the first 32.
Numerator: these figures; the target they are held against (issue 33): mean <= 0.35 m and
no crash, on every job seed.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != pathlib.Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from bench.hover_moderate import HELD_OUT_SEED, set_path  # noqa: E402
from polsearch.service.config import Settings  # noqa: E402
from polsearch.service.engine.seeds import Scenarios, validation_seeds  # noqa: E402
from polsearch.service.spec import JobSpec, build  # noqa: E402
from polsearch.service.spec.build import scenario_aggregate  # noqa: E402
from polsearch.service.spec.registry import ObjectiveRegistry  # noqa: E402

EXTRA_HELD_OUT_SEED = 9100
_OBJECTIVE = None


def _load(spec_json: str) -> None:
    global _OBJECTIVE
    spec = JobSpec.model_validate_json(spec_json)
    _OBJECTIVE = build(spec, ObjectiveRegistry(entry_points=False), Settings()).objective


def _fly(task: tuple[list[float], int]) -> tuple[float, float, bool]:
    theta, seed = task
    result = _OBJECTIVE.evaluate(np.asarray(theta), seed)
    return result.value, result.metrics["rms_position_m"], bool(result.metrics["crashed"])


def held_out(count: int) -> list[int]:
    """The bench's held-out scenarios: ``bench/hover_moderate.py``'s 32 first, then more from another seed."""
    return validation_seeds(HELD_OUT_SEED, min(32, count)) + validation_seeds(EXTRA_HELD_OUT_SEED, max(0, count - 32))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default=str(ROOT / "examples" / "hover-moderate.json"))
    parser.add_argument("--seed", type=int, required=True, help="the job seed")
    parser.add_argument("--set", action="append", default=[], help="a.b.c=JSON applied to the job file")
    parser.add_argument("--held-out", type=int, default=128)
    parser.add_argument("--select-validation", type=int, default=0, metavar="V")
    parser.add_argument("--procs", type=int, default=2)
    args = parser.parse_args()

    doc = json.loads(pathlib.Path(args.spec).read_text())
    doc["seed"] = args.seed
    for assignment in args.set:
        set_path(doc, assignment)
    doc.setdefault("pegasus", {})["validation"] = 0  # scored here instead, on the incumbent, when asked
    spec = JobSpec.model_validate(doc)
    job = build(spec, ObjectiveRegistry(entry_points=False), Settings())
    optimizer, aggregate, scenarios = job.optimizer, scenario_aggregate(spec), Scenarios(spec.seed, spec.pegasus)
    selection = validation_seeds(spec.seed, args.select_validation) if args.select_validation else []
    pool = multiprocessing.get_context("spawn").Pool(args.procs, initializer=_load,
                                                     initargs=(spec.model_dump_json(),))
    started, evaluations, index = time.time(), 0, 0
    best, by_validation = (-math.inf, None), (-math.inf, None)
    while evaluations < spec.budget.max_evaluations:
        incumbent, X, train = np.array(optimizer.mean), optimizer.ask(), scenarios.training(index)
        tasks = [(list(x), s) for x in X for s in train] + [(list(incumbent), s) for s in selection]
        flown = pool.map(_fly, tasks, chunksize=2)
        if selection:
            value = float(np.mean([f[0] for f in flown[len(X) * len(train):]]))
            by_validation = max(by_validation, (value, incumbent), key=lambda pair: pair[0])
        told = []
        for i, x in enumerate(X):
            rows = flown[i * len(train):(i + 1) * len(train)]
            told.append(aggregate.of_values([r[0] for r in rows], [r[2] for r in rows]))
            if told[-1] > best[0]:
                best = (told[-1], np.array(x))
        optimizer.tell(X, np.array(told))
        evaluations, index = evaluations + len(X), index + 1

    seeds = held_out(args.held_out)

    def scored(theta: np.ndarray) -> dict:
        flights = pool.map(_fly, [(list(theta), s) for s in seeds], chunksize=2)
        rms = [f[1] for f in flights]
        crashed = [i for i, f in enumerate(flights) if f[2]]
        return {"mean_rms_m": float(np.mean(rms)), "median_rms_m": float(np.median(rms)), "worst_rms_m": max(rms),
                "crashes": len(crashed), "crashed_at": crashed, "mean_rms_first_32_m": float(np.mean(rms[:32])),
                "crashes_first_32": sum(i < 32 for i in crashed), "params": [float(v) for v in theta]}

    out = {"seed": args.seed, "set": args.set, "evaluations": evaluations, "held_out": len(seeds),
           "wall_s": round(time.time() - started, 1), "best": scored(best[1]), "mean": scored(np.array(optimizer.mean))}
    if selection:
        out["vbest"] = scored(by_validation[1])
    print(json.dumps(out), flush=True)
    pool.close()


if __name__ == "__main__":
    main()
