"""API keys, roles and owners: the role x route matrix over the whole OpenAPI schema, ownership, keys' lifecycle.

The rules below are the product's (issue 35), written out by hand rather than read from the code:
``read`` reads; ``submit`` also creates jobs, studies and sweeps, evaluates, drives its own external
jobs and cancels, continues or deletes only its own; ``admin`` does everything for every owner and
manages the keys. No valid key: 401; a role too low or another owner's: 403 naming the role.
"""

from __future__ import annotations

import datetime as dt
import json
import time
import warnings

import pytest

from polsearch.service.api.app import create_app
from polsearch.service.auth import credentials
from polsearch.service.config import Settings
from polsearch.service.engine.sweep_driver import SweepDriver
from polsearch.service.launch import registry_for
from polsearch.service.storage import keys
from polsearch.service.storage.db import prepare, session_factory
from polsearch.service.storage.models import utcnow
from tests.conftest import ROOT

with warnings.catch_warnings():  # starlette warns about its httpx dependency; nothing to act on here
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

JOB = {"algorithm": {"name": "cem"}, "objective": {"name": "sphere", "params": {"dimension": 2}},
       "budget": {"max_iterations": 1}}
EXTERNAL_JOB = {"algorithm": {"name": "cmaes"}, "objective": {"name": "external", "params": {"dimension": 2}},
                "budget": {"max_iterations": 100}}
STUDY = {"name": "s", "objective": {"name": "sphere", "params": {"dimension": 2}}, "pegasus": {"scenarios": 1},
         "budget": {"max_iterations": 1}, "seeds": [0],
         "arms": [{"name": "cem", "algorithm": {"name": "cem", "params": {}}}]}
SWEEP = json.loads((ROOT / "examples" / "sweep-sphere.json").read_text())
EVALUATE = {"objective": {"name": "sphere", "params": {"dimension": 1}}, "params": [1.0]}
ROLES = ("none", "read", "submit", "admin")


class Service:
    """An app under protected reads, with keys: ``root`` (admin), ``alice`` and ``bob`` (submit), ``reader`` (read)."""

    def __init__(self, tmp_path, **settings) -> None:
        self.settings = Settings(database_url=f"sqlite:///{tmp_path / 'keys.db'}", **settings)
        self.engine = prepare(self.settings)
        self.sessions = session_factory(self.engine)
        self.keys = {name: self.make_key(name, role)
                     for name, role in (("root", "admin"), ("alice", "submit"), ("bob", "submit"), ("reader", "read"))}
        self.client = TestClient(create_app(settings=self.settings, engine=self.engine,
                                            registry=registry_for(self.settings)))

    def make_key(self, name: str, role: str, expires_at: dt.datetime | None = None) -> str:
        with self.sessions() as session:
            return keys.create_key(session, name=name, role=role, expires_at=expires_at, created_by="test")[1]

    def auth(self, name: str | None) -> dict[str, str]:
        return {} if name is None else {"Authorization": f"Bearer {self.keys[name]}"}

    def create(self, path: str, body: dict, owner: str) -> int:
        answer = self.client.post(path, json=body, headers=self.auth(owner))
        assert answer.status_code == 201, answer.text
        return answer.json()["id"]


@pytest.fixture
def service(tmp_path):
    svc = Service(tmp_path, protect_reads=True, auth_failure_limit=10_000)
    with svc.client:
        yield svc
    svc.engine.dispose()


# -- the matrix ------------------------------------------------------------------------------

READ, SUBMIT, ADMIN, OPEN, OWNED = "read", "submit", "admin", "open", "owned"
# (method, route) -> who may: OPEN (anyone), READ / SUBMIT / ADMIN (that role or above), OWNED (submit on its
# own, admin on every one). Every route of the OpenAPI schema must be here: a new one fails until it is.
RULES = {
    ("GET", "/healthz"): OPEN,
    ("GET", "/v1/session"): OPEN, ("POST", "/v1/session"): OPEN, ("DELETE", "/v1/session"): OPEN,
    ("GET", "/v1/algorithms"): READ, ("GET", "/v1/objectives"): READ, ("GET", "/v1/workers"): READ,
    ("GET", "/v1/dashboard/summary"): READ,
    ("GET", "/v1/jobs"): READ, ("POST", "/v1/jobs"): SUBMIT,
    ("GET", "/v1/jobs/{job_id}"): READ, ("DELETE", "/v1/jobs/{job_id}"): OWNED,
    ("GET", "/v1/jobs/{job_id}/iterations"): READ, ("GET", "/v1/jobs/{job_id}/evaluations"): READ,
    ("GET", "/v1/jobs/{job_id}/best"): READ, ("GET", "/v1/jobs/{job_id}/curve"): READ,
    ("GET", "/v1/jobs/{job_id}/replay"): READ,
    ("POST", "/v1/jobs/{job_id}/cancel"): OWNED, ("POST", "/v1/jobs/{job_id}/continue"): OWNED,
    ("POST", "/v1/jobs/{job_id}/ask"): OWNED, ("POST", "/v1/jobs/{job_id}/tell"): OWNED,
    ("POST", "/v1/evaluate"): SUBMIT,
    ("GET", "/v1/studies"): READ, ("POST", "/v1/studies"): SUBMIT, ("GET", "/v1/studies/{study_id}"): READ,
    ("GET", "/v1/studies/{study_id}/results"): READ, ("POST", "/v1/studies/{study_id}/cancel"): OWNED,
    ("DELETE", "/v1/studies/{study_id}"): OWNED,
    ("GET", "/v1/sweeps"): READ, ("POST", "/v1/sweeps"): SUBMIT, ("GET", "/v1/sweeps/{sweep_id}"): READ,
    ("GET", "/v1/sweeps/{sweep_id}/results"): READ, ("GET", "/v1/sweeps/{sweep_id}/best-spec"): READ,
    ("POST", "/v1/sweeps/{sweep_id}/cancel"): OWNED, ("DELETE", "/v1/sweeps/{sweep_id}"): OWNED,
    ("GET", "/v1/keys"): ADMIN, ("POST", "/v1/keys"): ADMIN, ("POST", "/v1/keys/{key_id}/revoke"): ADMIN,
}
# Beside the schema: the Prometheus scrape is a read like any other.
EXTRA_ROUTES = {("GET", "/metrics"): READ}
SUBJECT = {"read": "reader", "submit": "alice", "admin": "root", "none": None}
RANK = {"none": -1, "read": 0, "submit": 1, "admin": 2}


def allowed(rule: str, role: str, own: bool) -> bool:
    """What issue 35 says ``role`` may do on a route of ``rule`` (``own``: the resource is the caller's)."""
    if rule == OPEN:
        return True
    if rule == OWNED:
        return role == "admin" or (role == "submit" and own)
    return RANK[role] >= RANK[rule]


def body_for(method: str, route: str, service: Service) -> dict | None:
    """A request body that the route accepts (so that an allowed call gets past validation)."""
    if method != "POST":
        return None
    return {"/v1/jobs": JOB, "/v1/studies": STUDY, "/v1/sweeps": SWEEP, "/v1/evaluate": EVALUATE,
            "/v1/jobs/{job_id}/ask": {"n": 1}, "/v1/jobs/{job_id}/tell": {"results": [{"trial_id": 1, "value": 0.0}]},
            "/v1/jobs/{job_id}/continue": {"budget": {"max_iterations": 5}},
            "/v1/keys": {"name": "made-by-matrix", "role": "read"}, "/v1/session": {"key": service.keys["reader"]},
            }.get(route, {})


def url_for(route: str, service: Service, owner: str) -> str:
    """``route`` with fresh resources owned by ``owner`` in its path (a cancel or delete uses one up)."""
    url = route
    if "{job_id}" in url:
        body = EXTERNAL_JOB if route.endswith(("/ask", "/tell")) else JOB
        url = url.replace("{job_id}", str(service.create("/v1/jobs", body, owner)))
    if "{study_id}" in url:
        url = url.replace("{study_id}", str(service.create("/v1/studies", STUDY, owner)))
    if "{sweep_id}" in url:
        url = url.replace("{sweep_id}", str(service.create("/v1/sweeps", SWEEP, owner)))
    if "{key_id}" in url:
        with service.sessions() as session:
            key = keys.create_key(session, name="to-revoke", role="read", expires_at=None, created_by="test")[0]
        url = url.replace("{key_id}", str(key.id))
    return url


def test_every_role_gets_exactly_what_its_rules_say_on_every_route(service):
    schema = service.client.get("/openapi.json").json()["paths"]
    routes = {(method.upper(), path) for path, operations in schema.items() for method in operations}
    assert routes == set(RULES), f"routes without a rule: {routes - set(RULES)}; rules of no route: {set(RULES) - routes}"
    checked = 0
    for (method, route), rule in {**RULES, **EXTRA_ROUTES}.items():
        for role in ROLES:
            for own in ((True, False) if rule == OWNED else (True,)):
                owner = SUBJECT[role] if own and role in ("submit", "admin") else "bob"
                url = url_for(route, service, owner)
                answer = service.client.request(method, url, json=body_for(method, route, service),
                                                headers=service.auth(SUBJECT[role]))
                service.client.cookies.clear()  # a sign-in's cookie must not carry over to the next call
                where = (method, route, role, "own" if own else "other's", answer.status_code, answer.text[:300])
                if allowed(rule, role, own):
                    assert answer.status_code not in (401, 403), where
                elif role == "none":
                    assert answer.status_code == 401, where
                    assert answer.headers["www-authenticate"] == "Bearer", where
                else:
                    assert answer.status_code == 403, where
                    needed = "submit" if rule == OWNED and role == "read" else rule
                    assert (f"needs the {needed} role" in answer.json()["detail"] if rule != OWNED or role == "read"
                            else "belongs to 'bob'" in answer.json()["detail"]), where
                checked += 1
    assert checked == sum((2 if rule == OWNED else 1) * len(ROLES) for rule in {**RULES, **EXTRA_ROUTES}.values())


def test_without_protected_reads_reads_are_open_and_changes_still_need_a_key(tmp_path):
    svc = Service(tmp_path)  # keys exist: authentication is on, reads stay open
    with svc.client as client:
        assert client.get("/v1/jobs").status_code == 200
        assert client.get("/v1/keys").status_code == 401  # the key listing is the admin's, reads open or not
        assert client.post("/v1/jobs", json=JOB).status_code == 401
        assert client.get("/v1/keys", headers=svc.auth("alice")).status_code == 403
    svc.engine.dispose()


# -- owners ------------------------------------------------------------------------------------

def test_jobs_record_their_owner_and_who_cancelled_and_filter_by_owner(service):
    client = service.client
    mine = service.create("/v1/jobs", JOB, "alice")
    theirs = service.create("/v1/jobs", JOB, "bob")
    assert client.get(f"/v1/jobs/{mine}", headers=service.auth("reader")).json()["owner"] == "alice"
    listed = client.get("/v1/jobs", params={"owner": "alice"}, headers=service.auth("reader")).json()
    assert [job["id"] for job in listed["items"]] == [mine] and listed["total"] == 1
    for route in (f"/v1/jobs/{theirs}/cancel", f"/v1/jobs/{theirs}/continue"):
        refused = client.post(route, json={"budget": {"max_iterations": 2}}, headers=service.auth("alice"))
        assert refused.status_code == 403 and "belongs to 'bob'" in refused.json()["detail"]
    assert client.delete(f"/v1/jobs/{theirs}", headers=service.auth("alice")).status_code == 403
    assert client.get(f"/v1/jobs/{theirs}", headers=service.auth("alice")).json()["state"] == "queued"  # untouched
    cancelled = client.post(f"/v1/jobs/{mine}/cancel", headers=service.auth("alice")).json()
    assert cancelled["state"] == "cancelled" and cancelled["cancelled_by"] == "alice"
    by_admin = client.post(f"/v1/jobs/{theirs}/cancel", headers=service.auth("root")).json()
    assert by_admin["cancelled_by"] == "root" and by_admin["owner"] == "bob"


def test_another_owners_external_job_cannot_be_told_nor_evaluated_through(service):
    client = service.client
    job = service.create("/v1/jobs", EXTERNAL_JOB, "bob")
    trials = client.post(f"/v1/jobs/{job}/ask", json={"n": 2}, headers=service.auth("bob")).json()["trials"]
    told = {"results": [{"trial_id": trials[0]["trial_id"], "value": 1.0}]}
    refused = client.post(f"/v1/jobs/{job}/tell", json=told, headers=service.auth("alice"))
    assert refused.status_code == 403 and "belongs to 'bob'" in refused.json()["detail"]
    assert client.post(f"/v1/jobs/{job}/ask", json={"n": 1}, headers=service.auth("alice")).status_code == 403
    assert client.post(f"/v1/jobs/{job}/tell", json=told, headers=service.auth("bob")).json()["accepted"] == 1
    finished = service.create("/v1/jobs", EXTERNAL_JOB, "bob")
    trials = client.post(f"/v1/jobs/{finished}/ask", json={"n": 100}, headers=service.auth("bob")).json()["trials"]
    client.post(f"/v1/jobs/{finished}/tell", headers=service.auth("bob"), json={"results": [
        {"trial_id": t["trial_id"], "value": -sum(v * v for v in t["params"])} for t in trials]}).raise_for_status()
    through = {"job": finished, "scenarios": [0]}
    refused = client.post("/v1/evaluate", json=through, headers=service.auth("alice"))
    assert refused.status_code == 403 and "belongs to 'bob'" in refused.json()["detail"]
    assert client.post("/v1/evaluate", json=through, headers=service.auth("bob")).status_code not in (401, 403)


def test_studies_and_sweeps_and_their_jobs_are_owned_by_their_creator(service):
    client = service.client
    study = client.post("/v1/studies", json=STUDY, headers=service.auth("alice")).json()
    assert study["owner"] == "alice"
    assert {client.get(f"/v1/jobs/{j['id']}", headers=service.auth("alice")).json()["owner"]
            for j in study["jobs"]} == {"alice"}
    assert client.post(f"/v1/studies/{study['id']}/cancel", headers=service.auth("bob")).status_code == 403
    cancelled = client.post(f"/v1/studies/{study['id']}/cancel", headers=service.auth("alice")).json()
    assert cancelled["cancelled_by"] == "alice" and cancelled["state"] == "cancelled"
    assert client.get("/v1/studies", params={"owner": "bob"}, headers=service.auth("bob")).json()["total"] == 0

    sweep = client.post("/v1/sweeps", json=SWEEP, headers=service.auth("bob")).json()
    assert sweep["owner"] == "bob"
    assert SweepDriver(service.sessions).step() == 1  # the coordinator creates the first configurations' jobs
    jobs = client.get("/v1/jobs", params={"owner": "bob"}, headers=service.auth("bob")).json()["items"]
    assert jobs and all(job["sweep"] == sweep["id"] and job["owner"] == "bob" for job in jobs)
    assert client.post(f"/v1/jobs/{jobs[0]['id']}/cancel", headers=service.auth("alice")).status_code == 403
    assert client.post(f"/v1/sweeps/{sweep['id']}/cancel", headers=service.auth("alice")).status_code == 403
    cancelled = client.post(f"/v1/sweeps/{sweep['id']}/cancel", headers=service.auth("bob")).json()
    assert cancelled["cancelled_by"] == "bob"
    assert {job["cancelled_by"] for job in client.get("/v1/jobs", params={"owner": "bob"},
                                                      headers=service.auth("bob")).json()["items"]} == {"bob"}


def test_the_api_token_is_a_built_in_admin_key_named_api_token(tmp_path):
    svc = Service(tmp_path, api_token="the-old-token")
    with svc.client as client:
        bearer = {"Authorization": "Bearer the-old-token"}
        job = client.post("/v1/jobs", json=JOB, headers=bearer).json()
        assert job["owner"] == "api-token"
        mine = svc.create("/v1/jobs", JOB, "alice")
        assert client.post(f"/v1/jobs/{mine}/cancel", headers=bearer).json()["cancelled_by"] == "api-token"
        assert client.get("/v1/keys", headers=bearer).status_code == 200
    svc.engine.dispose()


# -- keys ----------------------------------------------------------------------------------------

def test_keys_are_shown_once_stored_as_hashes_and_revoked_at_once(service):
    client = service.client
    made = client.post("/v1/keys", json={"name": "carol", "role": "submit"}, headers=service.auth("root"))
    assert made.status_code == 201
    key = made.json()["key"]
    assert key.startswith(f"psk_{made.json()['prefix']}_") and len(key) == 60
    with service.sessions() as session:
        row = keys.get_key(session, key_id=made.json()["id"])
        assert row.secret_hash == credentials.digest(key) and key not in json.dumps(
            {c: str(getattr(row, c)) for c in row.__table__.columns.keys()})
    listing = client.get("/v1/keys", headers=service.auth("root")).text
    assert key not in listing and key.rsplit("_", 1)[1] not in listing and '"carol"' in listing
    assert client.post("/v1/jobs", json=JOB, headers={"Authorization": f"Bearer {key}"}).json()["owner"] == "carol"
    revoked = client.post(f"/v1/keys/{made.json()['id']}/revoke", headers=service.auth("root")).json()
    assert revoked["active"] is False and revoked["revoked_by"] == "root"
    refused = client.get("/v1/jobs", headers={"Authorization": f"Bearer {key}"})
    assert refused.status_code == 401 and refused.json()["detail"] == "this API key was revoked"
    again = client.post(f"/v1/keys/{made.json()['id']}/revoke", headers=service.auth("root"))
    assert again.status_code == 409
    assert client.post("/v1/keys/999999/revoke", headers=service.auth("root")).status_code == 404


def test_key_requests_are_validated_naming_the_field(service):
    client, root = service.client, service.auth("root")
    for body, field in (({"name": "bad name", "role": "read"}, "name"), ({"name": "x", "role": "owner"}, "role"),
                        ({"name": "x", "role": "read", "expires_at": "2020-01-01T00:00:00Z"}, "expires_at"),
                        ({"name": "x", "role": "read", "extra": 1}, "extra")):
        answer = client.post("/v1/keys", json=body, headers=root)
        assert answer.status_code == 422 and answer.json()["detail"][0]["loc"][-1] == field, answer.text


def test_an_expired_key_is_refused(service):
    key = service.make_key("brief", "read", expires_at=utcnow() + dt.timedelta(seconds=1))
    assert service.client.get("/v1/jobs", headers={"Authorization": f"Bearer {key}"}).status_code == 200
    time.sleep(1.2)
    refused = service.client.get("/v1/jobs", headers={"Authorization": f"Bearer {key}"})
    assert refused.status_code == 401 and refused.json()["detail"] == "this API key has expired"


def test_keys_are_compared_in_constant_time(service, monkeypatch):
    compared = []
    real = credentials.hmac.compare_digest
    monkeypatch.setattr(credentials.hmac, "compare_digest", lambda a, b: compared.append(1) or real(a, b))
    wrong = service.keys["alice"][:-1] + ("A" if service.keys["alice"][-1] != "A" else "B")
    for credential in (service.keys["alice"], wrong, "psk_000000000000_" + "x" * 43, "not-a-key"):
        service.client.get("/v1/jobs", headers={"Authorization": f"Bearer {credential}"})
    assert len(compared) == 4  # a hash comparison for each, known prefix or not


def test_failed_authentications_are_rate_limited_per_address_and_counted(tmp_path):
    svc = Service(tmp_path, protect_reads=True, auth_failure_limit=3, auth_failure_window_s=30)
    with svc.client as client:
        for _ in range(3):
            assert client.get("/v1/jobs", headers={"Authorization": "Bearer psk_wrong"}).status_code == 401
        limited = client.get("/v1/jobs", headers=svc.auth("alice"))  # even a right key, from this address
        assert limited.status_code == 429 and 1 <= int(limited.headers["retry-after"]) <= 30
        assert client.post("/v1/session", json={"key": svc.keys["alice"]}).status_code == 429
        assert client.get("/healthz").status_code == 200  # requests without credentials are not refused
        metrics = client.get("/metrics", headers=svc.auth("alice"))
        assert metrics.status_code == 429
    other = TestClient(client.app, client=("10.0.0.7", 50000))  # another address is not limited
    with other:
        metrics = other.get("/metrics", headers=svc.auth("alice")).text
    assert 'polsearch_auth_failures_total{reason="unknown"} 3.0' in metrics
    assert "polsearch_auth_rate_limited_total 3.0" in metrics
    svc.engine.dispose()


def test_the_cli_manages_keys_against_the_database(tmp_path, capsys):
    from polsearch.service.cli.main import main

    url = f"sqlite:///{tmp_path / 'cli.db'}"
    assert main(["keys", "create", "dana", "--role", "submit", "--expires-in", "30d", "--database-url", url]) == 0
    out, err = capsys.readouterr()
    key = out.strip()
    assert credentials.key_prefix(key) and "only time it is shown" in err and key not in err
    assert main(["keys", "list", "--json", "--database-url", url]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [(k["name"], k["role"], k["active"]) for k in listed] == [("dana", "submit", True)]
    assert key not in json.dumps(listed) and listed[0]["expires_at"] is not None
    assert main(["keys", "revoke", listed[0]["prefix"], "--database-url", url]) == 0
    assert main(["keys", "revoke", listed[0]["prefix"], "--database-url", url]) == 2
    assert "already revoked" in capsys.readouterr().err
    assert main(["keys", "revoke", "nope", "--database-url", url]) == 2
    with pytest.raises(SystemExit):
        main(["keys", "create", "dana", "--role", "submit", "--expires-in", "soon", "--database-url", url])
    assert "positive duration" in capsys.readouterr().err


def test_the_cli_and_the_client_send_polsearch_api_key_and_list_by_owner(service, monkeypatch, capsys):
    import httpx

    from polsearch.service.cli.main import main

    mine = service.create("/v1/jobs", {**JOB, "name": "alices"}, "alice")
    service.create("/v1/jobs", {**JOB, "name": "bobs"}, "bob")
    app = service.client.app
    monkeypatch.setattr(httpx, "Client", lambda **kw: TestClient(app, base_url=kw["base_url"], headers=kw.get("headers")))
    for name in ("POLSEARCH_API_KEY", "POLSEARCH_API_TOKEN"):
        monkeypatch.delenv(name, raising=False)
    assert main(["--url", "http://testserver", "jobs"]) == 2  # protected reads, no key
    assert "401" in capsys.readouterr().err
    monkeypatch.setenv("POLSEARCH_API_KEY", service.keys["reader"])
    assert main(["--url", "http://testserver", "jobs", "--owner", "alice"]) == 0
    listed = capsys.readouterr().out
    assert "alices" in listed and "bobs" not in listed and str(mine) in listed
    assert main(["--url", "http://testserver", "cancel", str(mine)]) == 2  # a read key cannot cancel
    err = capsys.readouterr().err
    assert "403" in err and "needs the submit role" in err and "role or ownership" in err
