"""The moderate-turbulence hover preset through the service, per job seed, scored on held-out scenarios.

    python bench/hover_moderate.py [--spec examples/hover-moderate.json] [--seeds 0 1 2 3 4]
                                   [--held-out 32] [--held-out-seed 9000] [--workers 2]
                                   [--set pegasus.aggregate.kind="cvar"] [--set objective.params.heading="into_wind"]
                                   [--json out.json]

Each job seed runs the job file (``--set`` edits a dotted path first, values
parsed as JSON; ``seed`` is replaced by each of ``--seeds``) as a user would:
a ``polsearch serve --workers N`` on a fresh SQLite database gets every job
at once over ``POST /v1/jobs`` (its runner drives them side by side over its
pool). When a job has succeeded, its best parameters (``best_params``, the
best training row under the job's aggregate) are scored by ``POST
/v1/evaluate {"job": id}`` on ``--held-out`` scenarios that no job trained on:
``validation_seeds(--held-out-seed)``, drawn from the range kept for held-out
seeds (disjoint from every training seed), the same set for every job seed.

Printed per job seed: the aggregate the job trained with, the evaluations it
ran, and on the held-out scenarios the mean, median and worst RMS position
error (m), the crashes (flights that left the safety box) and the largest
saturated fraction; then the verdict against the target of issue 33: every
job seed at <= 0.35 m mean RMS with 0 crashes, within 2,000 evaluations.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parents[1]
# bench/ holds a service.py: drop this folder from the import path so that ``import service`` finds the package.
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != pathlib.Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from bench.live_server import served  # noqa: E402
from polsearch.service.cli.client import Client  # noqa: E402
from polsearch.service.engine.seeds import validation_seeds  # noqa: E402

TARGET_M = 0.35
MAX_EVALUATIONS = 2000
HELD_OUT_SEED = 9000  # no job seed of the presets or of this bench's defaults


def set_path(doc: dict, assignment: str) -> None:
    """Apply ``a.b.c=value`` to the nested dict ``doc`` (value parsed as JSON when it is JSON)."""
    key, _, value = assignment.partition("=")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    *parents, leaf = key.split(".")
    node = doc
    for name in parents:
        node = node.setdefault(name, {})
    node[leaf] = parsed


def seed_figures(job: dict[str, Any], scored: dict[str, Any]) -> dict[str, Any]:
    """One job seed's row: what it trained with and how its best flew on the held-out scenarios."""
    rms = [s["metrics"]["rms_position_m"] for s in scored["scenarios"]]
    return {"seed": job["spec"]["seed"], "job": job["id"], "evaluations": job["progress"]["evaluations"],
            "aggregate": job["spec"]["pegasus"]["aggregate"], "mean_rms_m": statistics.fmean(rms),
            "median_rms_m": statistics.median(rms), "worst_rms_m": max(rms),
            "crashes": sum(bool(s["metrics"]["crashed"]) for s in scored["scenarios"]),
            "saturated_max": max(s["metrics"]["saturated_fraction"] for s in scored["scenarios"]),
            "figures": scored["figures"], "held_out": len(rms), "best_params": job["best"]["params"]}


def print_row(row: dict[str, Any]) -> None:
    aggregate = row["aggregate"]
    name = aggregate["kind"] + (f"@{aggregate['alpha']:g}" if aggregate["kind"] == "cvar" else "")
    if aggregate["crash_penalty"]:
        name += f"+crash {aggregate['crash_penalty']:g}"
    print(f"seed {row['seed']:5d}  {name:18s} {row['evaluations']:5d} evals  rms mean {row['mean_rms_m']:.3f} m  "
          f"median {row['median_rms_m']:.3f}  worst {row['worst_rms_m']:.3f}  crashes {row['crashes']} of "
          f"{row['held_out']}  saturated at most {100 * row['saturated_max']:.1f}%", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=str(ROOT / "examples" / "hover-moderate.json"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--set", action="append", default=[], help="dotted.path=value edit of the job file")
    parser.add_argument("--held-out", type=int, default=32, help="held-out scenarios each best is scored on")
    parser.add_argument("--held-out-seed", type=int, default=HELD_OUT_SEED)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the rows here")
    args = parser.parse_args()

    doc = json.loads(pathlib.Path(args.spec).read_text())
    for assignment in args.set:
        set_path(doc, assignment)
    held_out = validation_seeds(args.held_out_seed, args.held_out)
    print(f"== {doc.get('name')}: {json.dumps(doc['objective']['params'])}, {json.dumps(doc['algorithm'])}, "
          f"pegasus {json.dumps(doc['pegasus'])}, budget {json.dumps(doc['budget'])}; job seeds {args.seeds}, "
          f"{args.held_out} held-out scenarios (validation_seeds({args.held_out_seed}))", flush=True)
    rows = []
    with served(args.workers, cwd=str(ROOT)) as (base, _), Client(base, timeout=600) as client:
        ids = [client.submit({**doc, "seed": seed})["id"] for seed in args.seeds]
        for job_id in ids:
            job = client.wait(job_id, poll_s=2.0, timeout_s=6 * 3600)
            if job["state"] != "succeeded":
                raise RuntimeError(f"job {job_id} ended {job['state']}: {job['error']}")
            scored = client.evaluate_job(job_id, held_out)
            rows.append(seed_figures(job, scored))
            print_row(rows[-1])
            if args.json:  # row by row: a long run stopped half-way keeps what it measured
                pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))
    met = all(r["mean_rms_m"] <= TARGET_M and r["crashes"] == 0 and r["evaluations"] <= MAX_EVALUATIONS
              for r in rows)
    print(f"mean of the seeds' mean rms {statistics.fmean(r['mean_rms_m'] for r in rows):.3f} m, "
          f"crashes {sum(r['crashes'] for r in rows)} of {sum(r['held_out'] for r in rows)}; target (every seed "
          f"<= {TARGET_M} m and 0 crashes, <= {MAX_EVALUATIONS} evaluations): {'met' if met else 'NOT met'}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
