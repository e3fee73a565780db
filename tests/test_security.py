"""Security: the API token on every mutating route, protected reads, size limits, caps, the bind warning."""

from __future__ import annotations

import time
import warnings

import httpx
import pytest

from polsearch.service.api import dashboard
from polsearch.service.auth import credentials
from polsearch.service.api.app import create_app
from polsearch.service.cli.main import build_parser
from polsearch.service.config import Settings
from polsearch.service.storage.db import prepare
from polsearch.service.launch import registry_for
from polsearch.service.api.security import exposure_warning
from tests.conftest import ServiceProcess, free_port, start_server

with warnings.catch_warnings():  # starlette warns about its httpx dependency; nothing to act on here
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

TOKEN = "correct horse battery staple"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB = {"algorithm": {"name": "cem"}, "objective": {"name": "sphere", "params": {"dimension": 2}},
       "budget": {"max_iterations": 1}}
EXTERNAL_JOB = {"algorithm": {"name": "cmaes"}, "objective": {"name": "external", "params": {"dimension": 2}},
                "budget": {"max_iterations": 100}}


def local_client(tmp_path, **settings) -> TestClient:
    config = Settings(database_url=f"sqlite:///{tmp_path / 'security.db'}", **settings)
    return TestClient(create_app(settings=config, engine=prepare(config), registry=registry_for(config)))


def test_without_a_token_everything_is_open(tmp_path):
    with local_client(tmp_path) as client:
        job = client.post("/v1/jobs", json=JOB)
        assert job.status_code == 201
        assert client.post(f"/v1/jobs/{job.json()['id']}/cancel").status_code == 200
        assert client.delete(f"/v1/jobs/{job.json()['id']}").status_code == 204


def test_every_mutating_route_needs_the_token(tmp_path, monkeypatch):
    compared = []
    real = credentials.hmac.compare_digest
    monkeypatch.setattr(credentials.hmac, "compare_digest", lambda a, b: compared.append(1) or real(a, b))
    with local_client(tmp_path, api_token=TOKEN, auth_failure_limit=10_000) as client:  # many wrong keys on purpose
        routes = [(method.upper(), path) for path, operations in client.app.openapi()["paths"].items()
                  for method in operations if method.upper() not in ("GET", "HEAD", "OPTIONS")
                  and path != "/v1/session"]  # the sign-in and sign-out authenticate themselves
        assert {("POST", "/v1/jobs"), ("POST", "/v1/jobs/{job_id}/ask"), ("POST", "/v1/jobs/{job_id}/tell"),
                ("POST", "/v1/jobs/{job_id}/cancel"), ("DELETE", "/v1/jobs/{job_id}"),
                ("POST", "/v1/evaluate")} <= set(routes)
        for method, path in routes:
            url = path.replace("{job_id}", "1").replace("{key_id}", "1")
            for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
                answer = client.request(method, url, json={}, headers=headers)
                assert answer.status_code == 401, (method, path, headers, answer.text)
                assert answer.headers["www-authenticate"] == "Bearer"
            assert client.request(method, url, json={}, headers=AUTH).status_code != 401, (method, path)
        assert compared  # the token is compared in constant time
        assert client.get("/v1/jobs").status_code == 200  # reads stay open by default
        assert client.post("/v1/jobs", json=JOB, headers={"Authorization": f"bearer {TOKEN}"}).status_code == 201


def test_protected_reads_need_the_token_except_health_and_pages(tmp_path):
    with local_client(tmp_path, protect_reads=True) as client:  # without a token: reads wait for a first API key
        assert client.get("/v1/jobs").status_code == 401
        assert client.get("/healthz").status_code == 200
    with local_client(tmp_path, api_token=TOKEN, protect_reads=True) as client:
        for path in ("/v1/jobs", "/v1/objectives", "/v1/algorithms", "/v1/jobs/1", "/v1/jobs/1/iterations"):
            assert client.get(path).status_code == 401, path
        assert client.get("/v1/jobs", headers=AUTH).status_code == 200
        assert client.get("/healthz").status_code == 200
        assert client.get("/").status_code == 200 and client.get("/jobs/1").status_code == 200
        assert client.get("/openapi.json").status_code == 200  # the API's shape, no data


def test_protected_reads_leave_every_dashboard_page_open(tmp_path):
    """Each HTML page (every dashboard route outside the schema) opens without the token; its data does not."""
    with local_client(tmp_path, api_token=TOKEN, protect_reads=True) as client:
        pages = [route.path for route in dashboard.router.routes
                 if not route.include_in_schema and not route.path.startswith("/static/")]
        assert {"/", "/compare", "/jobs/{job_id}", "/jobs/{job_id}/flight", "/studies",
                "/studies/{study_id}", "/sweeps", "/sweeps/{sweep_id}"} <= set(pages)
        for page in pages:
            url = page.replace("{job_id}", "1").replace("{study_id}", "1").replace("{sweep_id}", "1")
            answer = client.get(url)
            assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/html"), url
        assert client.get("/static/style.css").status_code == 200  # and so are the assets
        assert client.get("/static/vendor/plotly.min.js").status_code == 200  # plotly.js too
        for data in ("/v1/studies", "/v1/studies/1", "/v1/sweeps", "/v1/sweeps/1", "/v1/dashboard/summary", "/metrics"):
            assert client.get(data).status_code == 401, data


def test_the_cli_sends_the_token_of_protected_reads_plot_too(tmp_path, monkeypatch, capsys):
    """`polsearch plot` reads through the Client, so it carries POLSEARCH_API_TOKEN (it sent none and got 401)."""
    pytest.importorskip("matplotlib")
    from polsearch.service.cli.main import main

    with local_client(tmp_path, api_token=TOKEN, protect_reads=True) as api:
        job_id = api.post("/v1/jobs", json=EXTERNAL_JOB, headers=AUTH).json()["id"]
        trials = api.post(f"/v1/jobs/{job_id}/ask", json={"n": 100}, headers=AUTH).json()["trials"]
        api.post(f"/v1/jobs/{job_id}/tell", headers=AUTH, json={"results": [
            {"trial_id": t["trial_id"], "value": -sum(v * v for v in t["params"])} for t in trials]})
        # Every client the CLI opens talks to this app, with the headers it was given.
        monkeypatch.setattr(httpx, "Client", lambda **kw: TestClient(api.app, base_url=kw["base_url"],
                                                                     headers=kw.get("headers")))
        url, out = "http://testserver", tmp_path / "curve.png"
        monkeypatch.setenv("POLSEARCH_API_TOKEN", TOKEN)
        assert main(["--url", url, "plot", str(job_id), "-o", str(out)]) == 0, capsys.readouterr().err
        assert out.read_bytes()[:4] == b"\x89PNG"
        monkeypatch.delenv("POLSEARCH_API_TOKEN")
        capsys.readouterr()
        assert main(["--url", url, "plot", str(job_id), "-o", str(out)]) == 2
        assert "401" in capsys.readouterr().err


def test_operator_caps_refuse_oversized_jobs_with_the_field(tmp_path):
    caps = dict(max_population=20, max_dimension=10, max_scenarios=10, max_evaluations=1000)
    with local_client(tmp_path, **caps) as client:
        def refused(spec: dict, loc: list) -> str:
            answer = client.post("/v1/jobs", json=spec)
            assert answer.status_code == 422, answer.text
            assert answer.json()["detail"][0]["loc"][:len(loc)] == loc, answer.text
            return answer.json()["detail"][0]["msg"]

        assert "at most 20" in refused(dict(JOB, algorithm={"name": "cem", "params": {"popsize": 21}}),
                                       ["body", "algorithm", "params", "popsize"])
        assert "at most 10" in refused(dict(JOB, objective={"name": "sphere", "params": {"dimension": 11}}),
                                       ["body", "objective", "params"])
        assert "at most 10" in refused(dict(JOB, pegasus={"scenarios": 8, "validation": 3}), ["body", "pegasus"])
        assert "at most 1000" in refused(dict(JOB, budget={"max_evaluations": 1001}),
                                         ["body", "budget", "max_evaluations"])
        job = client.post("/v1/jobs", json=EXTERNAL_JOB).json()
        ask = client.post(f"/v1/jobs/{job['id']}/ask", json={"n": 21})
        assert ask.status_code == 422 and ask.json()["detail"][0]["loc"] == ["body", "n"]
        assert client.get("/v1/jobs").json()["total"] == 1


# httpx's default 5 s read timeout is too short for a server on a busy 2-core machine (a parallel test run)
SLOW_MACHINE_S = 30


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("guarded")
    server = start_server(f"sqlite:///{tmp / 'guarded.db'}", tmp, POLSEARCH_API_TOKEN=TOKEN,
                          POLSEARCH_MAX_REQUEST_BYTES="4096", POLSEARCH_MAX_ACTIVE_JOBS="2")
    try:
        yield server
    finally:
        server.stop()


def test_live_server_checks_the_token(guarded):
    assert httpx.post(f"{guarded.url}/v1/jobs", json=JOB, timeout=SLOW_MACHINE_S).status_code == 401
    created = httpx.post(f"{guarded.url}/v1/jobs", json=JOB, headers=AUTH, timeout=SLOW_MACHINE_S)
    assert created.status_code == 201
    assert httpx.get(f"{guarded.url}/v1/jobs/{created.json()['id']}", timeout=SLOW_MACHINE_S).status_code == 200
    assert "WARNING" not in guarded.log()  # loopback: no exposure warning


def test_oversized_bodies_get_413_declared_or_chunked(guarded):
    big = dict(JOB, name="x" * 5000)
    declared = httpx.post(f"{guarded.url}/v1/jobs", json=big, headers=AUTH, timeout=SLOW_MACHINE_S)
    assert declared.status_code == 413 and "4096 bytes" in declared.json()["detail"]

    def chunks():
        for _ in range(10):
            yield b" " * 1000

    chunked = httpx.post(f"{guarded.url}/v1/jobs", content=chunks(),
                         headers={**AUTH, "Content-Type": "application/json"}, timeout=SLOW_MACHINE_S)
    assert chunked.status_code == 413
    assert httpx.get(f"{guarded.url}/healthz", timeout=SLOW_MACHINE_S).status_code == 200


def test_active_jobs_are_capped(guarded):
    def submit() -> httpx.Response:
        return httpx.post(f"{guarded.url}/v1/jobs", json=EXTERNAL_JOB, headers=AUTH, timeout=SLOW_MACHINE_S)

    deadline = time.monotonic() + 30  # the job of the first test may still be queued or running
    def count(state: str) -> int:
        return httpx.get(f"{guarded.url}/v1/jobs", params={"state": state}, timeout=SLOW_MACHINE_S).json()["total"]

    while count("queued") or count("running"):
        assert time.monotonic() < deadline
        time.sleep(0.1)
    first, second = submit(), submit()
    assert first.status_code == second.status_code == 201  # external jobs stay running until told
    third = submit()
    assert third.status_code == 429 and "POLSEARCH_MAX_ACTIVE_JOBS" in third.json()["detail"]
    httpx.post(f"{guarded.url}/v1/jobs/{first.json()['id']}/cancel", headers=AUTH,
               timeout=SLOW_MACHINE_S).raise_for_status()
    assert submit().status_code == 201


def test_binding_beyond_loopback_without_a_token_warns(tmp_path):
    assert build_parser().parse_args(["serve"]).host == "127.0.0.1"
    for host in ("127.0.0.1", "::1", "localhost"):
        assert exposure_warning(host, Settings()) is None
    assert exposure_warning("0.0.0.0", Settings(api_token=TOKEN)) is None
    assert exposure_warning("0.0.0.0", Settings(), keys_exist=True) is None
    assert "neither POLSEARCH_API_TOKEN nor any API key is set" in exposure_warning("0.0.0.0", Settings())

    port = free_port()
    exposed = ServiceProcess(f"from polsearch.service.launch import serve; serve('0.0.0.0', {port}, 1)",
                             f"sqlite:///{tmp_path / 'exposed.db'}", tmp_path / "exposed.log", {})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert exposed.process.poll() is None and time.monotonic() < deadline, exposed.log()
            time.sleep(0.1)
        assert "WARNING: polsearch listens on 0.0.0.0" in exposed.log()
    finally:
        exposed.stop()


@pytest.mark.parametrize("setting, logged", [(None, False), ("true", True)])
def test_access_log_is_off_unless_asked_for(tmp_path, setting, logged):
    live = start_server(f"sqlite:///{tmp_path / 'access.db'}", tmp_path,
                        **({} if setting is None else {"POLSEARCH_ACCESS_LOG": setting}))
    try:
        httpx.get(f"{live.url}/v1/algorithms", timeout=30).raise_for_status()
    finally:
        live.stop()
    assert ('"GET /v1/algorithms HTTP/1.1" 200' in live.log()) is logged, live.log()
