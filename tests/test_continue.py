"""``POST /v1/jobs/{id}/continue`` and ``init.from_job`` on a live server: going on equals running on; warm starts."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from polsearch import optimizers
from polsearch.service.config import Settings
from polsearch.service.launch import registry_for
from polsearch.service.spec import JobSpec, build_objective, build_optimizer
from tests.service_helpers import all_pages, curve_without_timing, run_cli, wait_for

TRAJECTORY_PARAMS = {"batch_timesteps": 300, "rollout_chunks": 2, "hidden_sizes": [8]}
TRAJECTORY_EXTRA = {"ppo": {"epochs": 2, "minibatch_size": 50, "value_hidden_sizes": [8]},
                    "vpg": {"baseline": "linear"}, "trpo": {"baseline": "linear"}}


def job_of(algorithm: str, limit: int) -> dict:
    """A small job of ``algorithm`` whose budget is ``limit`` evaluations (episodic) or batches (trajectory)."""
    if optimizers.kind(algorithm) == optimizers.TRAJECTORY:
        params = {**TRAJECTORY_PARAMS, **TRAJECTORY_EXTRA.get(algorithm, {})}
        return {"name": f"continue-{algorithm}", "algorithm": {"name": algorithm, "params": params},
                "objective": {"name": "gymnasium", "params": {"env_id": "InvertedPendulum-v5", "episode_steps": 60}},
                "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_timesteps": 300 * limit}, "seed": 7}
    return {"name": f"continue-{algorithm}", "algorithm": {"name": algorithm, "params": {}},
            "objective": {"name": "sphere", "params": {"dimension": 3}},
            "pegasus": {"scenarios": 2, "validation": 1, "resample": True},
            "budget": {"max_evaluations": 10 * limit}, "seed": 7}


@pytest.fixture(scope="module")
def client(shared_server) -> httpx.Client:
    with httpx.Client(base_url=shared_server.url, timeout=60.0) as c:
        yield c


def run(client: httpx.Client, spec: dict) -> dict:
    job = client.post("/v1/jobs", json=spec)
    assert job.status_code == 201, job.text
    done = wait_for(client, job.json()["id"])
    assert done["state"] == "succeeded", done["error"]
    return done


def result(client: httpx.Client, job: dict) -> dict:
    """What must not depend on whether the job went on or ran on: curve, rows, best, counters, stop."""
    rows = [{k: v for k, v in r.items() if k != "wall_s"} for r in all_pages(client, f"/v1/jobs/{job['id']}/evaluations")]
    curve = curve_without_timing(all_pages(client, f"/v1/jobs/{job['id']}/iterations"))
    progress = {k: v for k, v in job["progress"].items() if k != "elapsed_s"}
    return {"rows": rows, "curve": curve, "best": job["best"], "progress": progress, "stop": job["stop_reason"]}


def budget_key(algorithm: str) -> str:
    return "max_timesteps" if optimizers.kind(algorithm) == optimizers.TRAJECTORY else "max_evaluations"


@pytest.mark.parametrize("algorithm", optimizers.names())
def test_a_continued_job_equals_the_job_run_with_the_larger_budget_from_the_start(client, algorithm):
    short, long = job_of(algorithm, 2), job_of(algorithm, 4)
    key = budget_key(algorithm)
    first = run(client, short)
    continued = client.post(f"/v1/jobs/{first['id']}/continue", json={"budget": {key: long["budget"][key]}})
    assert continued.status_code == 200, continued.text
    assert continued.json()["state"] in ("queued", "running") and continued.json()["budget"][key] == long["budget"][key]
    assert continued.json()["stop_reason"] is None and continued.json()["finished_at"] is None
    went_on = wait_for(client, first["id"])
    assert went_on["state"] == "succeeded", went_on["error"]
    assert went_on["progress"]["iterations"] > first["progress"]["iterations"]
    reference = run(client, long)
    assert result(client, went_on) == result(client, reference)


def test_a_continue_needs_a_budget_beyond_what_the_job_reached(client):
    job = run(client, job_of("cmaes", 2))
    reached = job["progress"]["evaluations"]
    for budget, field in (({"max_evaluations": reached}, ["body", "budget", "max_evaluations"]),
                          ({"max_evaluations": None}, ["body", "budget"]),
                          ({}, ["body", "budget"]),
                          ({"max_evals": 100}, ["body", "budget", "max_evals"]),
                          ({"max_evaluations": "100"}, ["body", "budget", "max_evaluations"])):
        answer = client.post(f"/v1/jobs/{job['id']}/continue", json={"budget": budget})
        assert answer.status_code == 422, (budget, answer.text)
        assert answer.json()["detail"][0]["loc"] == field, (budget, answer.json())
    assert "already reached" in client.post(f"/v1/jobs/{job['id']}/continue",
                                            json={"budget": {"max_evaluations": reached}}).text
    unchanged = client.get(f"/v1/jobs/{job['id']}").json()
    assert unchanged["state"] == "succeeded" and unchanged["budget"] == job["budget"]  # nothing stored changed


def test_only_a_job_that_succeeded_by_its_budget_goes_on(client):
    more = {"budget": {"max_evaluations": 1000}}
    assert client.post("/v1/jobs/999999/continue", json=more).status_code == 404
    stopped_itself = run(client, {**job_of("cmaes", 50), "algorithm": {"name": "cmaes",
                                                                       "params": {"tolfun": 1e3}}})
    assert any(key.startswith("optimizer:") for key in stopped_itself["stop_reason"]), stopped_itself["stop_reason"]
    answer = client.post(f"/v1/jobs/{stopped_itself['id']}/continue", json=more)
    assert answer.status_code == 409 and "not by its budget" in answer.text, answer.text

    queued = client.post("/v1/jobs", json={**job_of("cmaes", 2), "objective": {
        "name": "slow-sphere", "params": {"dimension": 3, "delay_s": 0.05}}}).json()
    answer = client.post(f"/v1/jobs/{queued['id']}/continue", json=more)
    assert answer.status_code == 409 and "only a job that succeeded" in answer.text, answer.text
    client.post(f"/v1/jobs/{queued['id']}/cancel").raise_for_status()
    cancelled = wait_for(client, queued["id"])
    assert client.post(f"/v1/jobs/{queued['id']}/continue", json=more).status_code == 409, cancelled["state"]

    external = client.post("/v1/jobs", json={"algorithm": {"name": "cmaes"}, "objective": {
        "name": "external", "params": {"dimension": 2}}, "budget": {"max_evaluations": 4}}).json()
    assert client.post(f"/v1/jobs/{external['id']}/continue", json=more).status_code == 409
    client.post(f"/v1/jobs/{external['id']}/cancel").raise_for_status()


def test_a_second_continue_of_a_queued_job_is_a_conflict_and_the_cli_follows_one(client, shared_server):
    job = run(client, job_of("cem", 2))
    done = run_cli(["--url", shared_server.url, "continue", str(job["id"]), "--max-evaluations", "40",
                    "--wait", "--poll-s", "0.1"])
    assert done.returncode == 0, done.stderr
    went_on = client.get(f"/v1/jobs/{job['id']}").json()
    assert went_on["state"] == "succeeded" and went_on["progress"]["evaluations"] >= 40
    refused = run_cli(["--url", shared_server.url, "continue", str(job["id"])])
    assert refused.returncode == 2 and "--max-evaluations" in refused.stderr, refused.stderr
    first = client.post(f"/v1/jobs/{job['id']}/continue", json={"budget": {"max_evaluations": 400}})
    second = client.post(f"/v1/jobs/{job['id']}/continue", json={"budget": {"max_evaluations": 500}})
    assert first.status_code == 200 and second.status_code == 409, second.text
    assert wait_for(client, job["id"])["budget"]["max_evaluations"] == 400


# -- init.from_job ----------------------------------------------------------------------------------
def test_a_job_started_from_another_starts_at_its_best_and_records_it(client):
    source = run(client, job_of("cmaes", 3))
    spec = {**job_of("cem", 2), "init": {"from_job": source["id"]}}
    answer = client.post("/v1/jobs", json=spec)
    assert answer.status_code == 201, answer.text
    stored = answer.json()["spec"]
    assert stored["x0"] == source["best"]["params"]
    assert stored["init"] == {"from_job": source["id"], "best_iteration": source["best"]["iteration"], "policy": None}
    job = wait_for(client, answer.json()["id"])
    assert job["state"] == "succeeded", job["error"]
    first_mean = all_pages(client, f"/v1/jobs/{job['id']}/iterations")[0]["incumbent"]
    assert first_mean == pytest.approx(source["best"]["value"])  # the incumbent of iteration 0 is the source's best


def test_a_warm_start_that_does_not_fit_is_a_422_naming_the_field(client):
    source = run(client, job_of("cmaes", 2))  # 3 parameters
    cases = (
        ({"objective": {"name": "sphere", "params": {"dimension": 5}}}, ["body", "init", "from_job"], "has 3"),
        ({"x0": [0.0, 0.0, 0.0]}, ["body", "x0"], "not both"),
        ({"init": {"from_job": 999999}}, ["body", "init", "from_job"], "not found"),
        ({"init": {"from_job": 0}}, ["body", "init", "from_job"], ""),
    )
    for change, loc, text in cases:
        spec = {**job_of("cem", 2), "init": {"from_job": source["id"]}, **change}
        answer = client.post("/v1/jobs", json=spec)
        assert answer.status_code == 422, (change, answer.text)
        assert answer.json()["detail"][0]["loc"] == loc and text in answer.text, (change, answer.json())
    assert "and this job's x0 must have 5 entries" in client.post("/v1/jobs", json={
        **job_of("cem", 2), "init": {"from_job": source["id"]},
        "objective": {"name": "sphere", "params": {"dimension": 5}}}).text


def test_a_ppo_job_started_from_another_takes_its_policy_noise_and_normalization(client):
    params = {**TRAJECTORY_PARAMS, **TRAJECTORY_EXTRA["ppo"], "normalize_observations": True}
    base = {**job_of("ppo", 2), "algorithm": {"name": "ppo", "params": params}}
    source = run(client, base)
    metadata = client.get(f"/v1/jobs/{source['id']}/best").json()["metadata"]
    answer = client.post("/v1/jobs", json={**base, "budget": {"max_timesteps": 300}, "init": {"from_job": source["id"]}})
    assert answer.status_code == 201, answer.text
    stored = answer.json()["spec"]
    assert stored["x0"] == source["best"]["params"]
    warm = stored["init"]["policy"]
    assert warm["log_std"] == metadata["log_std"] and warm["obs_mean"] == metadata["obs_mean"]
    assert warm["obs_count"] == source["progress"]["timesteps"]
    assert wait_for(client, answer.json()["id"])["state"] == "succeeded"

    spec = JobSpec.model_validate(stored)  # what the runner builds from the stored spec
    optimizer = build_optimizer(spec, build_objective(spec.objective, registry_for(Settings())))
    np.testing.assert_allclose(optimizer.mean, source["best"]["params"])
    mean, std = optimizer.observation_normalization
    np.testing.assert_allclose(mean, metadata["obs_mean"])
    np.testing.assert_allclose(std, metadata["obs_std"])
    np.testing.assert_allclose(optimizer.policy.split(optimizer.params)[1], metadata["log_std"])

    raw = {**params, "normalize_observations": False}
    refused = client.post("/v1/jobs", json={**base, "algorithm": {"name": "ppo", "params": raw},
                                            "init": {"from_job": source["id"]}})
    assert refused.status_code == 422 and refused.json()["detail"][0]["loc"] == ["body", "init", "from_job"]
    assert "normalized observations" in refused.text, refused.text
