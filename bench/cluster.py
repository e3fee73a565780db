"""Utilization of a study's jobs on a simulated Ray cluster and on the local pool: one job at a time vs at once.

    python bench/cluster.py [--delays 0.25 0.02] [--pools ray local] [--jobs 16] [--popsize 8]
                            [--evaluations 48] [--nodes 4] [--cpus-per-node 8] [--json out.json]
                            [--ray-tasks-per-call 16 1] [--pool-only]

The study: 2 arms (``cmaes``, ``cem``, popsize ``--popsize``) x ``--jobs / 2``
seeds of the ``slow-sphere`` test objective (``tests/service_objectives.py``),
whose evaluation of one scenario sleeps ``delay`` seconds and does nothing
else, so that 32 slots fit on 2 cores; 1 training scenario, no held-out
ones, ``--evaluations`` evaluations per job (default: 12 s of candidate
sleep per job, ``12 / delay``: 48 at 0.25 s (6 iterations), 600 at 20 ms (75
iterations), so that both studies ask for the same slot-seconds and the 20 ms
one pays 12.5 times the dispatches and database writes).
Each iteration runs ``popsize`` candidates and the incumbent, one scenario
each.

Each service first runs a warm-up job that reaches every worker (a fresh
worker's first task imports numpy and the objective). Pools: ``ray``, a simulated cluster of ``--nodes`` raylets with
``--cpus-per-node`` logical CPUs each (``ray.cluster_utils.Cluster`` on this
machine), served by ``polsearch serve --backend ray --ray-address ADDR
--workers SLOTS``; ``local``, ``polsearch serve --workers SLOTS`` (SLOTS =
nodes x CPUs per node, 32 by default). Each is run twice on a fresh SQLite
database: with ``POLSEARCH_MAX_RUNNING_JOBS=1`` (one job at a time, as
before concurrent jobs) and with the default (as many jobs at once as the
pool has workers).

``--ray-tasks-per-call`` runs the Ray rows once per value given
(``POLSEARCH_RAY_TASKS_PER_CALL``: the most tasks one actor call carries when
the queue is deep and the tasks short; 1 is one task per call, the baseline).
``--pool-only`` leaves the service out: one thread per job submits each
iteration's ``popsize + 1`` sleeping tasks straight to the pool and waits
for them, with no runner, optimizer or database, so that the pool's share of
the loss shows apart from the runner's.

Printed per pool, delay and mode: the study's wall time (from its jobs'
creation to the last one's end, by the service's own timestamps, so that the
client's polling, every 0.25 s, costs the service little and adds nothing) and
the utilization::

    utilization = evaluation slot-seconds / (slots x wall)

where the numerator is the sleep the study's tasks asked for: per
iteration of every job, (popsize candidates + 1 incumbent) x delay (the
iterations actually run, read from the jobs). A pool that kept every slot
sleeping from submission to the end would score 1.0.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
# bench/ holds a service.py: drop this folder from the import path so that ``import service`` finds the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from bench.live_server import served  # noqa: E402
from polsearch.service.cli.client import Client  # noqa: E402

PLUGIN = "slow-sphere=tests.service_objectives:SlowSphere"
# Seconds of candidate evaluations each job asks for, whatever the delay (the default budget).
_CANDIDATE_SLEEP_S = 12.0


def study_spec(delay_s: float, jobs: int, popsize: int, evaluations: int) -> dict[str, Any]:
    """The benchmark study: two arms over ``jobs / 2`` seeds of a sleeping sphere."""
    return {
        "name": f"cluster-bench-{delay_s:g}s",
        "objective": {"name": "slow-sphere", "params": {"dimension": 4, "delay_s": delay_s}},
        "pegasus": {"scenarios": 1, "validation": 0},
        "budget": {"max_evaluations": evaluations},
        "seeds": list(range(jobs // 2)),
        "arms": [{"name": name, "algorithm": {"name": name, "params": {"popsize": popsize}}}
                 for name in ("cmaes", "cem")],
    }


def warm_up(base: str, slots: int) -> None:
    """One short job of ``2 x slots`` candidates, so that every worker has imported the objective.

    A fresh worker's first task imports numpy and the objective's modules
    (about 0.2 s of CPU each); 32 of them at once on 2 cores take seconds
    that belong to the service's start, not to the study.
    """
    spec = {"algorithm": {"name": "cem", "params": {"popsize": 2 * slots}},
            "objective": {"name": "slow-sphere", "params": {"dimension": 4, "delay_s": 0.05}},
            "pegasus": {"scenarios": 1}, "budget": {"max_iterations": 1}}
    with Client(base, timeout=60) as client:
        job = client.wait(client.submit(spec)["id"], poll_s=0.25, timeout_s=600)
    if job["state"] != "succeeded":
        raise RuntimeError(f"the warm-up job ended {job['state']}: {job['error']}")


def run_study(base: str, spec: dict[str, Any]) -> dict[str, Any]:
    """Submit the study, wait for its end; its wall time, iterations run and most jobs seen running at once."""
    with Client(base, timeout=60) as client:
        most_running = 0

        def watch(study: dict[str, Any]) -> None:
            nonlocal most_running
            most_running = max(most_running, sum(job["state"] == "running" for job in study["jobs"]))

        study = client.create_study(spec)
        study = client.wait_study(study["id"], poll_s=0.25, callback=watch, timeout_s=3600)
        jobs = [client.job(job["id"]) for job in study["jobs"]]
    states = {job["state"] for job in jobs}
    if states != {"succeeded"}:
        raise RuntimeError(f"the study's jobs ended {states}: {[job['error'] for job in jobs if job['error']]}")
    created = min(_instant(job["created_at"]) for job in jobs)
    wall_s = (max(_instant(job["finished_at"]) for job in jobs) - created).total_seconds()
    return {"wall_s": wall_s, "iterations": sum(job["progress"]["iterations"] for job in jobs),
            "evaluations": sum(job["progress"]["evaluations"] for job in jobs), "most_running": most_running}


def _instant(stamp: str) -> dt.datetime:
    return dt.datetime.fromisoformat(stamp.replace("Z", "+00:00"))


def measure(pool: str, delay_s: float, args: argparse.Namespace, serve_args: tuple[str, ...],
            tasks_per_call: int = 1) -> list[dict[str, Any]]:
    """The study on ``pool`` one job at a time and then with concurrent jobs."""
    slots = args.nodes * args.cpus_per_node
    evaluations = args.evaluations or round(_CANDIDATE_SLEEP_S / delay_s)
    spec = study_spec(delay_s, args.jobs, args.popsize, evaluations)
    rows = []
    for mode, env in (("one job at a time", {"POLSEARCH_MAX_RUNNING_JOBS": "1"}), ("concurrent jobs", {})):
        env = {"POLSEARCH_PLUGINS": PLUGIN, "POLSEARCH_POLL_S": "0.1", "PYTHONPATH": str(ROOT),
               "POLSEARCH_RAY_TASKS_PER_CALL": str(tasks_per_call), **env}
        with served(slots, args=serve_args, cwd=str(ROOT), env=env) as (base, _):
            warm_up(base, slots)
            result = run_study(base, spec)
        busy = (result["evaluations"] + result["iterations"]) * delay_s  # candidates + one incumbent per iteration
        result.update(pool=pool, delay_s=delay_s, mode=mode, slots=slots, slot_seconds=busy,
                      utilization=busy / (slots * result["wall_s"]), tasks_per_call=tasks_per_call)
        print(f"{_label(pool, tasks_per_call)}  {delay_s * 1000:6.0f} ms  {mode:18s}  wall {result['wall_s']:7.2f} s  "
              f"slot-s {busy:7.1f}  jobs at once {result['most_running']:3d}  "
              f"utilization {result['utilization']:.2f}", flush=True)
        rows.append(result)
    return rows


def measure_pool_only(pool_name: str, delay_s: float, args: argparse.Namespace, tasks_per_call: int,
                      address: str | None) -> dict[str, Any]:
    """The study's tasks straight on a pool: ``--jobs`` threads, one iteration's tasks at a time each."""
    from polsearch.service.pools import make_pool
    from tests import pool_tasks

    slots = args.nodes * args.cpus_per_node
    iterations = round((args.evaluations or round(_CANDIDATE_SLEEP_S / delay_s)) / args.popsize)
    extra = {"ray_address": address, "ray_tasks_per_call": tasks_per_call} if pool_name == "ray" else {}
    with make_pool(pool_name, slots, **extra) as pool:
        pool.map(pool_tasks.sleep_then_return, [0.05] * 2 * slots)  # every worker up and warm
        calls, start = getattr(pool, "calls", 0), time.perf_counter()

        def job(owner: int) -> None:
            for _ in range(iterations):
                pool.submit(pool_tasks.sleep_then_return, [delay_s] * (args.popsize + 1), owner=owner).result()

        threads = [threading.Thread(target=job, args=(owner,)) for owner in range(args.jobs)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        wall_s = time.perf_counter() - start
        calls = getattr(pool, "calls", 0) - calls
    tasks = args.jobs * iterations * (args.popsize + 1)
    busy = tasks * delay_s
    row = {"pool": pool_name, "delay_s": delay_s, "mode": "pool only", "slots": slots, "wall_s": wall_s,
           "slot_seconds": busy, "utilization": busy / (slots * wall_s), "tasks_per_call": tasks_per_call,
           "tasks_per_call_mean": tasks / calls if calls else None}
    print(f"{_label(pool_name, tasks_per_call)}  {delay_s * 1000:6.0f} ms  {'pool only':18s}  wall {wall_s:7.2f} s  "
          f"slot-s {busy:7.1f}  tasks per call {row['tasks_per_call_mean'] or 1:5.2f}  "
          f"utilization {row['utilization']:.2f}", flush=True)
    return row


def _label(pool: str, tasks_per_call: int) -> str:
    return f"{pool} x{tasks_per_call:<2d}" if pool == "ray" else f"{pool:8s}"


def simulated_cluster(nodes: int, cpus: int) -> Any:
    """A Ray cluster of ``nodes`` raylets on this machine, ``cpus`` logical CPUs each."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from ray.cluster_utils import Cluster

    node = {"num_cpus": cpus, "object_store_memory": 100 * 2**20}
    cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
    for _ in range(nodes - 1):
        cluster.add_node(**node)
    return cluster


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delays", type=float, nargs="+", default=[0.25, 0.02])
    parser.add_argument("--pools", nargs="+", choices=("ray", "local"), default=["ray", "local"])
    parser.add_argument("--jobs", type=int, default=16)
    parser.add_argument("--popsize", type=int, default=8)
    parser.add_argument("--evaluations", type=int, default=None, help="per job (default: 12 s / delay)")
    parser.add_argument("--nodes", type=int, default=4)
    parser.add_argument("--cpus-per-node", type=int, default=8)
    parser.add_argument("--json", default=None, help="also write the rows here")
    parser.add_argument("--ray-tasks-per-call", type=int, nargs="+", default=[16],
                        help="one set of Ray rows per value (1: one task per actor call)")
    parser.add_argument("--pool-only", action="store_true", help="drive the pools directly, without the service")
    args = parser.parse_args()
    print(f"study: {args.jobs} jobs (2 arms x {args.jobs // 2} seeds), popsize {args.popsize}, "
          f"{args.evaluations or '12 s / delay'} evaluations each; {args.nodes * args.cpus_per_node} slots", flush=True)
    rows = []
    for pool in args.pools:
        if pool == "ray":
            cluster = simulated_cluster(args.nodes, args.cpus_per_node)
            try:
                serve_args = ("--backend", "ray", "--ray-address", cluster.address)
                for delay_s in args.delays:
                    for tasks_per_call in args.ray_tasks_per_call:
                        if args.pool_only:
                            rows.append(measure_pool_only(pool, delay_s, args, tasks_per_call, cluster.address))
                        else:
                            rows += measure(pool, delay_s, args, serve_args, tasks_per_call)
            finally:
                cluster.shutdown()
        else:
            for delay_s in args.delays:
                rows += [measure_pool_only(pool, delay_s, args, 1, None)] if args.pool_only \
                    else measure(pool, delay_s, args, ())
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
