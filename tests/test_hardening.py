"""Inputs that once answered 500, and the cancel/delete races: every answer is a 4xx, every job state consistent."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient

from polsearch.service.api.app import create_app
from polsearch.service.config import Settings
from polsearch.service.launch import registry_for
from polsearch.service.storage import store
from polsearch.service.storage.db import prepare, session_factory

TOKEN = "hardening-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SPHERE = {"algorithm": {"name": "cmaes"}, "objective": {"name": "sphere", "params": {"dimension": 2}},
          "budget": {"max_iterations": 3}}


@pytest.fixture(scope="module")
def engine(database_url):
    settings = Settings(database_url=database_url, auto_migrate=True, api_token=TOKEN)
    engine = prepare(settings)
    yield settings, engine
    engine.dispose()


@pytest.fixture(scope="module")
def client(engine):
    settings, db = engine
    with TestClient(create_app(settings=settings, engine=db, registry=registry_for(settings)),
                    raise_server_exceptions=False) as client:
        yield client


@pytest.mark.parametrize("method, path, headers, body, status", [
    ("GET", "/v1/jobs?offset=49447121324191301632", {}, None, 422),  # past 64 bits
    ("GET", "/v1/jobs/1/evaluations?iteration=99999999999999999999", {}, None, 422),
    ("POST", "/v1/jobs/%C2%B3/cancel", AUTH, None, 404),  # a Unicode digit is no job id
    ("GET", "/v1/jobs/99999999999999999999999", {}, None, 404),
    ("POST", "/v1/jobs/1/cancel", {"Authorization": "Bearer \u00e9t\u00e9".encode("latin-1")}, None, 401),
    ("GET", "/static/a%00b.js", {}, None, 404),  # a NUL byte in a path
    ("POST", "/v1/jobs/1/ask", AUTH, {"n": 10**30}, 422),
    ("POST", "/v1/jobs/1/tell", AUTH, {"results": [{"trial_id": 2**70, "value": 1.0}]}, 422),
])
def test_odd_requests_get_a_4xx_that_names_the_problem(client, method, path, headers, body, status):
    response = client.request(method, path, headers=headers, json=body)
    assert response.status_code == status, response.text
    assert response.json()["detail"]


def claimed_job(sessions, runner_id: str) -> int:
    with sessions() as session:
        job_id = store.create_job(session, name="race", spec=SPHERE).id
    with sessions() as session:
        assert store.claim_job(session, runner_id=runner_id, lease_s=60).id == job_id
    return job_id


def race(*calls) -> list:
    """Run ``calls`` at the same moment in threads; what each returned or raised."""
    barrier, results = threading.Barrier(len(calls)), [None] * len(calls)

    def run(i: int) -> None:
        barrier.wait()
        try:
            results[i] = calls[i]()
        except Exception as exc:  # the loser's Conflict is part of the outcome
            results[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(calls))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    return results


def test_cancel_racing_completion_never_leaves_a_cancelled_job_with_a_runner(engine):
    settings, db = engine
    sessions = session_factory(db)
    for attempt in range(20):
        job_id = claimed_job(sessions, f"host:1:{attempt}")

        def finish():
            with sessions() as session:
                return store.finish_job(session, job_id=job_id, runner_id=f"host:1:{attempt}", state="succeeded",
                                        stop_reason={"max_iterations": 3})

        def cancel():
            with sessions() as session:
                return store.cancel_job(session, job_id=job_id).state

        finished, cancelled = race(finish, cancel)
        with sessions() as session:
            job = store.get_job(session, job_id=job_id)
            state, runner, lease = job.state, job.runner_id, job.lease_expires_at
        assert finished is True  # a runner's finish always lands: cancel only asks a running job to stop
        assert state == "succeeded" and runner is None and lease is None
        # the cancel came first (the job was running; it may have finished before cancel read it back) or was refused
        assert cancelled in ("running", "succeeded") or isinstance(cancelled, store.Conflict)


def test_delete_racing_a_claim_either_deletes_or_refuses(engine):
    settings, db = engine
    sessions = session_factory(db)
    for attempt in range(20):
        with sessions() as session:
            job_id = store.create_job(session, name="race", spec=SPHERE).id

        def claim():
            with sessions() as session:
                return store.claim_job(session, runner_id=f"host:2:{attempt}", lease_s=60)

        def remove():
            with sessions() as session:
                return store.delete_job(session, job_id=job_id)

        claimed, deleted = race(claim, remove)
        with sessions() as session:
            exists = session.get(store.JobModel, job_id) is not None
        if isinstance(deleted, Exception):  # the claim won: the job runs and is kept
            assert isinstance(deleted, store.Conflict) and exists and claimed is not None
        else:  # the delete won: nothing of the job is left, and nobody runs it
            assert not exists and (claimed is None or claimed.id != job_id)


@pytest.mark.parametrize("algorithm, params, field", [
    ("ars", {"num_directions": 10**8}, "num_directions"),  # refused before the population is allocated
    ("fd", {"num_directions": 10**8}, "num_directions"),
    ("trpo", {"cg_iters": 10**9}, "cg_iters"),
    ("trpo", {"max_backtracks": 10**6}, "max_backtracks"),
    ("trpo", {"value_epochs": 10**6}, "value_epochs"),
    ("trpo", {"value_hidden_sizes": [10**6, 10**6]}, "value_hidden_sizes"),
    ("vpg", {"policy_steps": 10**6}, "policy_steps"),
    ("ppo", {"epochs": 10**6}, "epochs"),
    ("ppo", {"value_hidden_sizes": [10**6, 10**6]}, "value_hidden_sizes"),
    ("power", {"memory": 10**9}, "memory"),
])
def test_work_that_scales_with_a_hyperparameter_is_capped_at_submission(client, algorithm, params, field):
    objective = ({"name": "gymnasium", "params": {"env_id": "Swimmer-v5"}} if algorithm in ("trpo", "vpg", "ppo")
                 else {"name": "sphere", "params": {"dimension": 3}})
    response = client.post("/v1/jobs", headers=AUTH, json={"algorithm": {"name": algorithm, "params": params},
                                                           "objective": objective, "budget": {"max_iterations": 2}})
    assert response.status_code == 422, response.text
    assert field in ".".join(map(str, response.json()["detail"][0]["loc"])) + response.json()["detail"][0]["msg"]


def test_metrics_are_scraped_in_the_prometheus_format(client, engine):
    from prometheus_client.parser import text_string_to_metric_families

    settings, db = engine
    client.post("/v1/jobs", headers=AUTH, json=SPHERE).raise_for_status()
    client.get("/v1/jobs/424242")  # a 404, counted under its route template
    response = client.get("/metrics")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/plain")
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value
               for family in text_string_to_metric_families(response.text) for s in family.samples}
    with session_factory(db)() as session:
        queued = store.list_jobs(session, state="queued")[1]
    assert samples[("polsearch_jobs", (("state", "queued"),))] == queued >= 1
    assert samples[("polsearch_http_requests_total",
                    (("method", "POST"), ("route", "/v1/jobs"), ("status", "201")))] >= 1
    assert samples[("polsearch_http_requests_total",
                    (("method", "GET"), ("route", "/v1/jobs/{job_id}"), ("status", "404")))] >= 1
    names = {name for name, _ in samples}
    assert {"polsearch_evaluations", "polsearch_failed_evaluations", "polsearch_runners_live",
            "polsearch_http_request_duration_seconds_bucket", "polsearch_evaluation_seconds_count",
            "polsearch_pool_busy_workers", "polsearch_trials_leased_total"} <= names


def test_the_openapi_schema_carries_the_objective_rules(client):
    schemas = client.get("/openapi.json", headers=AUTH).json()["components"]["schemas"]
    hover = schemas["Objective_helicopter_hover_params"]["properties"]
    assert hover["turbulence"]["enum"] == ["none", "light", "moderate", "severe"]
    assert hover["duration_s"]["maximum"] == 3600.0 and hover["duration_s"]["exclusiveMinimum"] == 0
    assert hover["wind_dir_deg"]["type"] == ["number", "null"]       # its default is null
    gym = schemas["Objective_gymnasium_params"]["properties"]
    assert "Hopper-v5" in gym["env_id"]["enum"]
    assert gym["episode_steps"]["type"] == ["integer", "null"]
    assert schemas["Objective_external_params"]["properties"]["dimension"]["minimum"] == 1
