"""Dashboard sessions (cookie, CSRF, same origin), revocation across server processes, and keys that never leak."""

from __future__ import annotations

import datetime as dt
import json
import time
import warnings
from pathlib import Path

import httpx
import pytest

from polsearch.service.api.app import create_app
from polsearch.service.api.auth import SESSION_COOKIE
from polsearch.service.config import Settings
from polsearch.service.launch import registry_for
from polsearch.service.storage.db import prepare
from polsearch.service.storage.models import utcnow
from tests.conftest import make_database, postgres_schema, postgres_url, start_server
from tests.service_helpers import make_key

with warnings.catch_warnings():  # starlette warns about its httpx dependency; nothing to act on here
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

JOB = {"algorithm": {"name": "cem"}, "objective": {"name": "sphere", "params": {"dimension": 2}},
       "budget": {"max_iterations": 1}}
SAME_ORIGIN = {"Origin": "http://testserver"}


@pytest.fixture
def app(tmp_path):
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'sessions.db'}", protect_reads=True,
                        api_token="the-token")
    engine = prepare(settings)
    yield create_app(settings=settings, engine=engine, registry=registry_for(settings))
    engine.dispose()


def signed_in(app, key: str, base_url: str = "http://testserver") -> tuple[TestClient, dict]:
    client = TestClient(app, base_url=base_url)
    answer = client.post("/v1/session", json={"key": key})
    assert answer.status_code == 200, answer.text
    return client, answer


def test_sign_in_sets_a_strict_http_only_cookie_and_every_read_works(app):
    _key_id, key = make_key(app.state.settings.database_url, "alice", "submit")
    client, answer = signed_in(app, key)
    with client:
        cookie = answer.headers["set-cookie"]
        assert f"{SESSION_COOKIE}=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
        assert "Path=/" in cookie and "Max-Age=" in cookie and "Secure" not in cookie  # plain http here
        assert key not in cookie and key not in answer.text
        me = answer.json()
        assert (me["name"], me["role"], me["via"], me["authenticated"]) == ("alice", "submit", "session", True)
        assert client.get("/v1/jobs").status_code == 200  # protected reads, with the cookie alone
        assert client.get("/v1/session").json()["csrf_token"] == me["csrf_token"]
    secure, answer = signed_in(app, key, base_url="https://testserver")
    with secure:
        assert "Secure" in answer.headers["set-cookie"]  # over https (as a TLS proxy forwards it)


def test_changes_with_the_cookie_need_the_csrf_token_and_the_same_origin(app):
    _key_id, key = make_key(app.state.settings.database_url, "alice", "submit")
    client, answer = signed_in(app, key)
    csrf = {"X-CSRF-Token": answer.json()["csrf_token"]}
    with client:
        for headers, why in (({}, "Origin"), (SAME_ORIGIN, "CSRF"), ({**csrf, "Origin": "http://evil.example"}, "Origin"),
                             ({**csrf}, "Origin"), ({"X-CSRF-Token": "forged", **SAME_ORIGIN}, "CSRF")):
            refused = client.post("/v1/jobs", json=JOB, headers=headers)
            assert refused.status_code == 403 and why in refused.json()["detail"], (headers, refused.text)
        assert client.get("/v1/jobs").json()["total"] == 0  # nothing was created
        created = client.post("/v1/jobs", json=JOB, headers={**csrf, **SAME_ORIGIN})
        assert created.status_code == 201 and created.json()["owner"] == "alice"
        job = created.json()["id"]
        cross = client.post(f"/v1/jobs/{job}/cancel", headers={**csrf, "Origin": "http://evil.example"})
        assert cross.status_code == 403
        assert client.post(f"/v1/jobs/{job}/cancel", headers={**csrf, **SAME_ORIGIN}).json()["cancelled_by"] == "alice"
        metrics = client.get("/metrics").text
        assert 'polsearch_auth_failures_total{reason="cross_origin"}' in metrics


def test_sign_out_and_revocation_end_the_session(app):
    url = app.state.settings.database_url
    key_id, key = make_key(url, "alice", "submit")
    client, answer = signed_in(app, key)
    csrf = {"X-CSRF-Token": answer.json()["csrf_token"], **SAME_ORIGIN}
    with client:
        cookie = client.cookies[SESSION_COOKIE]
        assert client.delete("/v1/session", headers=csrf).status_code == 204
        stale = TestClient(app, cookies={SESSION_COOKIE: cookie})  # the old cookie, replayed
        assert stale.get("/v1/jobs").status_code == 401
    client, _ = signed_in(app, key)
    with client:
        assert client.get("/v1/jobs").status_code == 200
        revoked = client.post(f"/v1/keys/{key_id}/revoke", headers={"Authorization": "Bearer the-token"})
        assert revoked.status_code == 200
        assert client.get("/v1/jobs").status_code == 401  # the key's sessions end with it
    wrong = TestClient(app).post("/v1/session", json={"key": key})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "this API key was revoked"


def test_a_session_of_the_token_ends_when_the_token_changes(tmp_path):
    database = f"sqlite:///{tmp_path / 'token.db'}"
    first = Settings(database_url=database, protect_reads=True, api_token="first-token")
    engine = prepare(first)
    client = TestClient(create_app(settings=first, engine=engine, registry=registry_for(first)))
    assert client.post("/v1/session", json={"key": "first-token"}).json()["name"] == "api-token"
    cookie = client.cookies[SESSION_COOKIE]
    assert client.get("/v1/jobs").status_code == 200
    second = Settings(database_url=database, protect_reads=True, api_token="second-token")
    restarted = TestClient(create_app(settings=second, engine=engine, registry=registry_for(second)),
                           cookies={SESSION_COOKIE: cookie})
    assert restarted.get("/v1/jobs").status_code == 401
    engine.dispose()


def test_sign_in_errors_never_repeat_what_was_sent(app):
    _key_id, key = make_key(app.state.settings.database_url, "alice", "submit")
    client = TestClient(app)
    for body in (json.dumps(key), json.dumps({"key": key, "extra": 1}), json.dumps({"key": [key]}), key,
                 json.dumps({"key": key + "x"})):
        answer = client.post("/v1/session", content=body, headers={"Content-Type": "application/json"})
        assert answer.status_code in (401, 422) and key not in answer.text, (body, answer.text)
    assert client.post("/v1/session", json={"key": key}, headers={"Origin": "http://evil.example"}).status_code == 403


def test_a_service_without_keys_has_nothing_to_sign_in_to(tmp_path):
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'open.db'}")
    engine = prepare(settings)
    with TestClient(create_app(settings=settings, engine=engine, registry=registry_for(settings))) as client:
        assert client.get("/v1/session").json() == {
            "auth_required": False, "protect_reads": False, "authenticated": False, "name": None, "role": "admin",
            "via": "open", "expires_at": None, "csrf_token": None}
        assert client.post("/v1/session", json={"key": "x"}).status_code == 409
        assert client.post("/v1/jobs", json=JOB).json()["owner"] is None
    engine.dispose()


@pytest.mark.skipif(postgres_url()[0] is None, reason="no PostgreSQL: " + str(postgres_url()[1]))
def test_a_revoked_or_expired_key_is_refused_by_a_second_server_process(tmp_path):
    """Two server processes on one PostgreSQL: a key revoked through one is refused by the other at once."""
    with postgres_schema() as url:
        first = start_server(url, tmp_path, POLSEARCH_PROTECT_READS="true")
        second = start_server(url, tmp_path, POLSEARCH_PROTECT_READS="true")
        try:
            _admin_id, admin = make_key(url, "root", "admin")
            alice_id, alice = make_key(url, "alice", "submit")
            _brief_id, brief = make_key(url, "brief", "read", expires_at=utcnow() + dt.timedelta(seconds=3))
            bearer = lambda key: {"Authorization": f"Bearer {key}"}  # noqa: E731
            for server in (first, second):
                for key in (alice, brief):
                    assert httpx.get(f"{server.url}/v1/jobs", headers=bearer(key)).status_code == 200
            revoked = httpx.post(f"{first.url}/v1/keys/{alice_id}/revoke", headers=bearer(admin))
            assert revoked.status_code == 200
            refused = httpx.get(f"{second.url}/v1/jobs", headers=bearer(alice))
            assert refused.status_code == 401 and refused.json()["detail"] == "this API key was revoked"
            time.sleep(3.2)
            refused = httpx.get(f"{second.url}/v1/jobs", headers=bearer(brief))
            assert refused.status_code == 401 and refused.json()["detail"] == "this API key has expired"
        finally:
            first.stop()
            second.stop()


def test_keys_and_session_cookies_never_appear_in_logs_answers_or_the_database(tmp_path):
    """A live server with its access log on, every kind of failure, then a grep of all it and the test wrote."""
    with make_database("sqlite", tmp_path) as url:
        _admin_id, admin = make_key(url, "root", "admin")
        _alice_id, alice = make_key(url, "alice", "submit")
        server = start_server(url, tmp_path, POLSEARCH_PROTECT_READS="true", POLSEARCH_ACCESS_LOG="true",
                              POLSEARCH_AUTH_FAILURE_LIMIT="5")
        written: list[str] = []
        try:
            with httpx.Client(base_url=server.url, timeout=30) as http:
                def call(method: str, path: str, **kwargs) -> httpx.Response:
                    answer = http.request(method, path, **kwargs)
                    written.append(f"{answer.status_code} {answer.headers} {answer.text}")
                    return answer

                bearer = {"Authorization": f"Bearer {alice}"}
                call("GET", "/v1/jobs", headers=bearer)
                job = call("POST", "/v1/jobs", json=JOB, headers=bearer).json()["id"]
                call("POST", "/v1/jobs", json={**JOB, "seed": -1}, headers=bearer)  # a 422
                call("POST", f"/v1/jobs/{job}/cancel", headers={"Authorization": f"Bearer {admin}"})
                call("GET", "/v1/keys", headers=bearer)  # a 403
                call("GET", f"/v1/jobs?token={alice}")  # a key in a query string: no credential (401), and redacted
                call("GET", "/v1/jobs", headers={"Authorization": f"Bearer {alice[:-1]}x"})
                call("GET", "/v1/jobs", headers={"Authorization": f"Basic {alice}"})
                call("POST", "/v1/session", content=json.dumps(alice), headers={"Content-Type": "application/json"})
                call("POST", "/v1/session", json={"key": alice, "more": 1})
                # the sign-in's own answer is the one place its cookie goes (in Set-Cookie): not in `written`
                signed = http.post("/v1/session", json={"key": alice}, headers={"Origin": server.url})
                assert alice not in signed.text
                cookie = signed.cookies[SESSION_COOKIE]
                call("GET", "/v1/session")  # with the cookie, which the client keeps
                call("POST", "/v1/jobs", json=JOB)  # the cookie without CSRF token: 403
                http.cookies.clear()
                for _ in range(6):  # over the limit: 429s
                    call("GET", "/v1/jobs", headers={"Authorization": "Bearer psk_000000000000_" + "y" * 43})
                call("GET", "/v1/jobs", headers=bearer)
                call("GET", "/openapi.json")
                other = httpx.get(f"{server.url}/metrics", headers={"Authorization": f"Bearer {admin}"})
                written.append(other.text)
        finally:
            server.stop()
        written.append(server.log())
        secrets = {"alice's key": alice, "alice's secret": alice.rsplit("_", 1)[1], "admin's key": admin,
                   "admin's secret": admin.rsplit("_", 1)[1], "the session cookie": cookie}
        files = [path for path in Path(tmp_path).rglob("*") if path.is_file()]
        assert any(path.suffix == ".db" for path in files) and any(path.suffix == ".log" for path in files)
        for path in files:  # the database (and its journal), the server's log, everything else written there
            data = path.read_bytes()
            for what, secret in secrets.items():
                assert secret.encode() not in data, f"{what} in {path}"
        text = "\n".join(written)
        assert "POST /v1/jobs" in text  # the access log was on and captured
        assert f"token={alice[:17]}<redacted>" in text  # the key a client put in its URL, hidden in the access log
        assert f"polsearch.audit INFO POST /v1/jobs/{job}/cancel by root (admin, key)" in text  # who did what
        for what, secret in secrets.items():
            assert secret not in text, f"{what} in an answer or the log"
