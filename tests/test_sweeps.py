"""Sweeps: the successive-halving decisions (pure, order-independent), the spec's checks, and sweeps end to end."""

from __future__ import annotations

import json
import random
import time

import httpx
import numpy as np
import pytest

from polsearch.service.engine.sweeps import JobView, SweepState, advance, initial_state
from polsearch.service.spec.sweep import SweepSpec, decode, grid
from tests.conftest import DATABASES, make_database, start_server
from tests.service_helpers import all_pages, curve_without_timing, run_cli, wait_for

BASE = {"algorithm": {"name": "cmaes", "params": {}}, "objective": {"name": "sphere", "params": {"dimension": 4}},
        "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_evaluations": 10}}
SPACE = {"algorithm.params.sigma0": {"type": "float", "low": 0.01, "high": 3.0, "log": True},
         "algorithm.params.popsize": {"type": "int", "low": 4, "high": 16}}


def sweep_spec(**overrides) -> dict:
    spec = {"name": "sphere-sweep", "base": BASE, "space": SPACE, "seeds": [0, 1],
            "searcher": {"name": "random", "configurations": 9, "seed": 0},
            "schedule": {"resource": "max_evaluations", "min_budget": 16, "max_budget": 144, "eta": 3,
                         "parallel": 4}}
    spec.update(overrides)
    return spec


# -- the decisions, without a service ----------------------------------------------------------------
def simulate(spec: SweepSpec, order_seed: int) -> SweepState:
    """Run the coordinator against a made-up world whose jobs finish in an order drawn from ``order_seed``."""
    chooser = random.Random(order_seed)
    state = initial_state(spec)
    jobs: dict[int, dict] = {}  # job id -> {"config", "seed", "budget", "state"}

    def value(config: int, seed: int, budget: int) -> float:  # a deterministic result of (config, seed, budget)
        return -abs(config - 3.3) / budget ** 0.5 + 0.01 * seed

    for _ in range(10_000):
        views = [JobView(job_id, j["config"], j["seed"], j["state"], j["budget"],
                         value(j["config"], j["seed"], j["budget"]) if j["state"] == "succeeded" else None, True)
                 for job_id, j in jobs.items()]
        actions = advance(spec, state, views)
        for config, seed, job_spec in actions.create:
            jobs[len(jobs)] = {"config": config, "seed": seed, "budget": job_spec["budget"]["max_evaluations"],
                               "state": "queued"}
        for config, budget in actions.promote:
            for job in jobs.values():
                if job["config"] == config:
                    job.update(budget=budget, state="queued")
        if state.done:
            return state
        queued = [j for j in jobs.values() if j["state"] == "queued"]
        for job in chooser.sample(queued, k=chooser.randint(1, len(queued))) if queued else []:
            job["state"] = "succeeded"
    raise AssertionError("the sweep never ended")


@pytest.mark.parametrize("searcher", ["random", "grid", "cmaes", "cem"])
def test_the_decisions_do_not_depend_on_which_job_finished_first(searcher):
    space = {path: {**dim, "steps": steps} for (path, dim), steps in zip(SPACE.items(), (3, 4))}  # a 12-point grid
    spec = SweepSpec.model_validate(sweep_spec(searcher={"name": searcher, "configurations": 12, "popsize": 4},
                                               space=space, schedule={"min_budget": 16, "max_budget": 144, "eta": 3,
                                                                      "parallel": 3}))
    states = [simulate(spec, order).to_dict() for order in range(4)]
    assert all(state == states[0] for state in states[1:])
    rungs = states[0]["rungs"]
    assert len(rungs[0]) == len(states[0]["configs"]) == 12
    assert len(rungs[1]) >= 12 // 3 >= len(rungs[2]) >= 1  # ASHA promotes the top third of what it has judged
    assert states[0]["judged"] == [len(r) for r in rungs]


def test_asha_promotes_the_top_third_of_each_rung_and_the_leader_reaches_the_top():
    spec = SweepSpec.model_validate(sweep_spec(searcher={"name": "random", "configurations": 27},
                                               schedule={"min_budget": 1, "max_budget": 27, "eta": 3,
                                                         "parallel": 27}))
    state = simulate(spec, 0)
    means = {e["config"]: np.mean(e["values"]) for e in state.rungs[0]}
    best_three = sorted(means, key=lambda c: -means[c])[:3]
    assert {e["config"] for e in state.rungs[1]} >= set(best_three)
    assert len(state.rungs[1]) == 9 and len(state.rungs[2]) == 3 and len(state.rungs[3]) == 1


def test_decode_and_grid_honour_scales_integers_and_choices():
    spec = SweepSpec.model_validate(sweep_spec(space={
        "algorithm.params.sigma0": {"type": "float", "low": 0.01, "high": 1.0, "log": True, "steps": 3},
        "algorithm.params.popsize": {"type": "int", "low": 4, "high": 6, "steps": 5},
        "algorithm.params.active": {"type": "choice", "values": [True, False]}}))
    assert decode(spec.space, [0.5, 0.0, 0.99]) == {"algorithm.params.sigma0": pytest.approx(0.1),
                                                    "algorithm.params.popsize": 4, "algorithm.params.active": False}
    points = grid(spec.space)
    assert len(points) == 3 * 3 * 2  # popsize 4, 5, 6 once each although 5 steps were asked
    assert sorted({round(p["algorithm.params.sigma0"], 9) for p in points}) == [0.01, 0.1, 1.0]


# -- the spec over REST -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client(shared_server) -> httpx.Client:
    with httpx.Client(base_url=shared_server.url, timeout=60.0) as c:
        yield c


@pytest.mark.parametrize("change, loc", [
    ({"space": {"seed": {"type": "int", "low": 0, "high": 3}}}, ["body"]),
    ({"space": {"algorithm.params.sigma0": {"type": "float", "low": 2.0, "high": 1.0}}}, ["body", "space"]),
    ({"space": {"algorithm.params.sigma0": {"type": "float", "low": 0.0, "high": 1.0, "log": True}}}, ["body", "space"]),
    ({"searcher": {"name": "grid", "configurations": 3}}, ["body", "searcher", "configurations"]),
    ({"searcher": {"name": "random", "configurations": 1000}, "seeds": list(range(5))},
     ["body", "searcher", "configurations"]),
    ({"schedule": {"min_budget": 16, "max_budget": 4}}, ["body", "schedule"]),
    ({"schedule": {"min_budget": 1000, "max_budget": 2_000_000, "eta": 10}}, ["body", "schedule", "max_budget"]),
    ({"space": {"algorithm.params.nope": {"type": "int", "low": 1, "high": 3}}},
     ["body", "base", "algorithm", "params", "nope"]),
    ({"seeds": [1, 1]}, ["body"]),
    ({"base": {**BASE, "objective": {"name": "external", "params": {"dimension": 2}}}},
     ["body", "base", "objective", "name"]),
])
def test_a_bad_sweep_is_a_422_naming_the_field(client, change, loc):
    answer = client.post("/v1/sweeps", json=sweep_spec(**change))
    assert answer.status_code == 422, answer.text
    assert answer.json()["detail"][0]["loc"][:len(loc)] == loc, answer.json()


def job_result(client: httpx.Client, job_id: int) -> dict:
    rows = [{k: v for k, v in r.items() if k != "wall_s"} for r in all_pages(client, f"/v1/jobs/{job_id}/evaluations")]
    job = client.get(f"/v1/jobs/{job_id}").json()
    return {"rows": rows, "best": job["best"],
            "curve": curve_without_timing(all_pages(client, f"/v1/jobs/{job_id}/iterations"))}


def test_a_sweep_runs_promotes_by_continuing_its_jobs_and_gives_its_best_as_a_spec(client, shared_server, tmp_path):
    (tmp_path / "sweep.json").write_text(json.dumps(sweep_spec()))
    done = run_cli(["--url", shared_server.url, "sweep", str(tmp_path / "sweep.json"), "--wait", "--poll-s", "0.2"])
    assert done.returncode == 0, done.stderr
    assert "rank" in done.stdout and "sigma0=" in done.stdout
    sweep = client.get("/v1/sweeps").json()["items"][0]
    assert sweep["state"] == "succeeded" and sweep["budgets"] == [16, 48, 144]
    assert sweep["progress"]["started"] == 9 and sweep["progress"]["states"] == {"succeeded": 18}
    results = client.get(f"/v1/sweeps/{sweep['id']}/results").json()
    board = results["leaderboard"]
    assert len(board) == 9 and board[0]["rung"] == 2 and board[0]["budget"] == 144
    assert [r["rung"] for r in board] == sorted((r["rung"] for r in board), reverse=True)
    assert results["rungs"][0]["judged"] == 9 and len(results["rungs"][1]["entries"]) == 3

    jobs = [j for j in all_pages(client, "/v1/jobs", state="succeeded") if j["name"].startswith("sphere-sweep/")]
    leader = [j for j in jobs if j["name"].startswith(f"sphere-sweep/{board[0]['config']}/")]
    assert len(leader) == 2 and all(j["budget"]["max_evaluations"] == 144 for j in leader)
    fresh = client.post("/v1/jobs", json={**leader[0]["spec"], "name": "fresh"}).json()
    assert wait_for(client, fresh["id"])["state"] == "succeeded"
    assert job_result(client, fresh["id"]) == job_result(client, leader[0]["id"])  # promoted = run at 144 from start
    assert leader[0]["spec"]["algorithm"]["params"] == {
        k.rsplit(".", 1)[-1]: v for k, v in board[0]["values"].items()}

    refused = client.post(f"/v1/jobs/{leader[0]['id']}/continue", json={"budget": {"max_evaluations": 999}})
    assert refused.status_code == 409 and "rungs decide" in refused.text
    best = client.get(f"/v1/sweeps/{sweep['id']}/best-spec")
    assert best.status_code == 200 and best.json()["budget"]["max_evaluations"] == 144
    submitted = client.post("/v1/jobs", json=best.json())
    assert submitted.status_code == 201, submitted.text
    wait_for(client, submitted.json()["id"])
    assert client.post(f"/v1/sweeps/{sweep['id']}/cancel").status_code == 409
    assert client.delete(f"/v1/sweeps/{sweep['id']}").status_code == 204
    assert client.get(f"/v1/sweeps/{sweep['id']}").status_code == 404
    assert client.get(f"/v1/jobs/{leader[0]['id']}").status_code == 404


def test_a_cmaes_sweep_asks_generations_and_the_same_sweep_decides_the_same(client):
    spec = sweep_spec(name="cmaes-sweep", searcher={"name": "cmaes", "configurations": 8, "popsize": 4, "seed": 3})
    ids = [client.post("/v1/sweeps", json=spec).json()["id"] for _ in range(2)]
    finals = []
    for sweep_id in ids:
        deadline = time.monotonic() + 120
        while (sweep := client.get(f"/v1/sweeps/{sweep_id}").json())["state"] == "running":
            assert time.monotonic() < deadline, sweep
            time.sleep(0.2)
        assert sweep["state"] == "succeeded" and sweep["progress"]["started"] == 8
        results = client.get(f"/v1/sweeps/{sweep_id}/results").json()
        finals.append((results["rungs"], [(r["config"], r["values"], r["mean"]) for r in results["leaderboard"]]))
        client.delete(f"/v1/sweeps/{sweep_id}")
    assert finals[0] == finals[1]


def test_cancelling_a_sweep_cancels_its_jobs_and_stops_its_decisions(client):
    spec = sweep_spec(name="slow-sweep", base={**BASE, "objective": {"name": "slow-sphere",
                                                                      "params": {"dimension": 3, "delay_s": 0.05}}})
    sweep = client.post("/v1/sweeps", json=spec).json()
    deadline = time.monotonic() + 30
    while not client.get(f"/v1/sweeps/{sweep['id']}").json()["progress"]["jobs"]:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    cancelled = client.post(f"/v1/sweeps/{sweep['id']}/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
    deadline = time.monotonic() + 30
    while client.get(f"/v1/sweeps/{sweep['id']}").json()["progress"]["states"].get("running"):
        assert time.monotonic() < deadline
        time.sleep(0.1)
    final = client.get(f"/v1/sweeps/{sweep['id']}").json()
    assert set(final["progress"]["states"]) <= {"cancelled", "succeeded"} and "cancelled" in final["progress"]["states"]
    time.sleep(1.5)  # several runner passes: a cancelled sweep creates and continues nothing
    assert client.get(f"/v1/sweeps/{sweep['id']}").json()["progress"] == final["progress"]
    assert client.delete(f"/v1/sweeps/{sweep['id']}").status_code == 204


@pytest.mark.parametrize("kind", DATABASES)
def test_kill_minus_nine_mid_sweep_resumes_to_the_same_decisions(kind, tmp_path):
    spec = sweep_spec(name="killed", base={**BASE, "objective": {"name": "slow-sphere",
                                                                  "params": {"dimension": 3, "delay_s": 0.01}}})
    with make_database(kind, tmp_path) as url:
        first = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=first.url, timeout=30) as c:
                sweep_id = c.post("/v1/sweeps", json=spec).raise_for_status().json()["id"]
                deadline = time.monotonic() + 60
                while c.get(f"/v1/sweeps/{sweep_id}").json()["progress"]["judged"][0] < 3:
                    assert time.monotonic() < deadline
                    time.sleep(0.05)
        finally:
            first.kill()
        second = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=second.url, timeout=30) as c:
                assert c.get(f"/v1/sweeps/{sweep_id}").json()["state"] == "running", "the kill came too late"
                reference_id = c.post("/v1/sweeps", json=spec).raise_for_status().json()["id"]
                outcomes = []
                for each in (sweep_id, reference_id):
                    deadline = time.monotonic() + 120
                    while c.get(f"/v1/sweeps/{each}").json()["state"] == "running":
                        assert time.monotonic() < deadline
                        time.sleep(0.2)
                    results = c.get(f"/v1/sweeps/{each}/results").json()
                    outcomes.append((results["state"], results["rungs"], results["leaderboard"]))
                assert outcomes[0] == outcomes[1]
        finally:
            second.stop()
