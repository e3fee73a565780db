"""Many concurrent ask/tell clients on one external job: what each did, and the latency of every request.

Used by ``tests/test_asktell_load.py`` (the correctness checks) and
``bench/asktell.py --clients N`` (the latency figures).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import httpx
import numpy as np


def load_job(name: str, *, popsize: int = 16, dimension: int = 6) -> dict:
    """An external CMA-ES job that outlasts the load (the budget is far away), with long trial leases."""
    return {"name": name, "algorithm": {"name": "cmaes", "params": {"popsize": popsize, "sigma0": 0.5}},
            "objective": {"name": "external", "params": {"dimension": dimension, "direction": "minimize"}},
            "budget": {"max_iterations": 1_000_000}, "seed": 3}


@dataclass
class ClientLog:
    """One client's view: trials it was handed and told, failures it reported, non-2xx answers, latencies."""

    asked: list[int] = field(default_factory=list)
    told: list[int] = field(default_factory=list)
    reported_failures: int = 0
    errors: list[str] = field(default_factory=list)
    latencies_s: list[float] = field(default_factory=list)


def run_clients(url: str, job_id: int, *, clients: int, duration_s: float, headers: dict | None = None,
                batch: int = 2) -> list[ClientLog]:
    """``clients`` threads asking up to ``batch`` trials and telling each until ``duration_s`` has passed.

    Every 7th trial a client is handed is told as a failure, so that failed
    trials are counted too. A client tells every trial it was handed (leases
    are long), so no trial is ever handed out twice.
    """
    logs = [ClientLog() for _ in range(clients)]
    deadline = time.monotonic() + duration_s
    start = threading.Barrier(clients)

    def client(log: ClientLog) -> None:
        with httpx.Client(base_url=url, headers=headers or {}, timeout=60) as http:
            start.wait()
            while time.monotonic() < deadline:
                began = time.perf_counter()
                asked = http.post(f"/v1/jobs/{job_id}/ask", json={"n": batch, "lease_s": 3600})
                log.latencies_s.append(time.perf_counter() - began)
                if asked.status_code != 200:
                    log.errors.append(f"ask {asked.status_code}: {asked.text[:200]}")
                    return
                trials = asked.json()["trials"]
                if not trials:  # the population waits for trials others hold
                    time.sleep(0.01)
                    continue
                results = []
                for trial in trials:
                    log.asked.append(trial["trial_id"])
                    if trial["trial_id"] % 7 == 0:
                        results.append({"trial_id": trial["trial_id"], "error": "simulated failure"})
                    else:
                        noise = (trial["trial_id"] * 2654435761 % 1000) / 1000  # keeps CMA-ES from converging
                        value = float(np.sum((np.asarray(trial["params"]) - 0.5) ** 2)) + noise
                        results.append({"trial_id": trial["trial_id"], "value": value, "steps": 1})
                began = time.perf_counter()
                told = http.post(f"/v1/jobs/{job_id}/tell", json={"results": results})
                log.latencies_s.append(time.perf_counter() - began)
                if told.status_code != 200:
                    log.errors.append(f"tell {told.status_code}: {told.text[:200]}")
                    return
                log.told.extend(r["trial_id"] for r in results)
                log.reported_failures += sum("error" in r for r in results)

    threads = [threading.Thread(target=client, args=(log,)) for log in logs]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(duration_s + 120)
    return logs


def percentiles_ms(logs: list[ClientLog]) -> dict[str, float]:
    """p50 and p99 of every request's latency, in milliseconds, with the request count."""
    latencies = np.array([v for log in logs for v in log.latencies_s]) * 1e3
    return {"requests": float(latencies.size), "p50_ms": float(np.percentile(latencies, 50)),
            "p99_ms": float(np.percentile(latencies, 99))}
