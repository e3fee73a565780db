"""``polsearch.service.cli.client.Client`` against a real polsearch server (uvicorn on 127.0.0.1)."""

from __future__ import annotations

import socket

import pytest

from polsearch import optimizers
from polsearch.service.cli.client import Client, ClientError, ServerUnreachable, error_message

SPHERE_JOB = {
    "name": "client-sphere",
    "algorithm": {"name": "cmaes", "params": {"popsize": 6, "sigma0": 1.0}},
    "objective": {"name": "sphere", "params": {"dimension": 3}},
    "pegasus": {"scenarios": 2, "validation": 1},
    "budget": {"max_evaluations": 60},
    "seed": 1,
}


@pytest.fixture
def client(shared_server) -> Client:
    """A client of the shared live server of tests/conftest.py (SQLite)."""
    url = getattr(shared_server, "url", shared_server)
    with Client(str(url)) as c:
        yield c


def test_health_algorithms_objectives(client: Client) -> None:
    assert client.health()
    algorithms = client.algorithms()
    items = algorithms.get("items", algorithms) if isinstance(algorithms, dict) else algorithms
    assert set(optimizers.names()) <= {a["name"] for a in items}
    objectives = client.objectives()
    items = objectives.get("items", objectives) if isinstance(objectives, dict) else objectives
    assert {"sphere", "helicopter-hover", "gymnasium"} <= {o["name"] for o in items}


def test_submit_wait_and_read_results(client: Client) -> None:
    job = client.submit(SPHERE_JOB)
    assert job["state"] == "queued" and job["name"] == "client-sphere"
    seen: list[dict] = []
    final = client.wait(job["id"], poll_s=0.1, callback=seen.append)
    assert final["state"] == "succeeded", final["error"]
    assert seen[-1] == final
    assert final["progress"]["evaluations"] == 60

    curve = client.iterations(job["id"])
    rows = curve["items"]
    assert curve["total"] == len(rows) == final["progress"]["iterations"] == 10
    evaluations = [row["evaluations"] for row in rows]
    assert evaluations == sorted(evaluations) and evaluations[-1] == 60

    page = client.evaluations(job["id"], limit=7, offset=5)
    assert page["total"] == 60 and len(page["items"]) == 7 and page["offset"] == 5
    first = client.evaluations(job["id"], iteration=0)["items"]
    assert len(first) == 6 and {e["iteration"] for e in first} == {0}
    assert all(len(e["returns"]) == 2 for e in first)

    everything = client.evaluations(job["id"], limit=100)["items"]
    best = client.best(job["id"])
    assert best == final["best"]
    top = max((e for e in everything if e["status"] == "ok"), key=lambda e: e["value"])
    assert best["value"] == top["value"] and best["params"] == top["params"]

    client.delete(job["id"])
    with pytest.raises(ClientError) as info:
        client.job(job["id"])
    assert info.value.status_code == 404


def test_wait_timeout_then_cancel(client: Client) -> None:
    # evaluations that sleep: the job cannot end by itself (CMA-ES converged on a fast machine) before the cancel
    job = client.submit(dict(SPHERE_JOB, name="client-long", budget={"max_iterations": 100_000},
                             objective={"name": "slow-sphere", "params": {"dimension": 3, "delay_s": 0.05}}))
    with pytest.raises(TimeoutError):
        client.wait(job["id"], poll_s=0.1, timeout_s=0.3)
    client.cancel(job["id"])
    final = client.wait(job["id"], poll_s=0.1, timeout_s=30)
    assert final["state"] == "cancelled"


@pytest.mark.parametrize("call", ["job", "best", "cancel", "delete", "iterations", "evaluations"])
def test_unknown_job_is_404(client: Client, call: str) -> None:
    with pytest.raises(ClientError) as info:
        getattr(client, call)(987654321)
    assert info.value.status_code == 404
    assert info.value.message


@pytest.mark.parametrize("change, field", [
    ({"budget": {"max_evaluations": 0}}, "max_evaluations"),
    ({"algorithm": {"name": "cmaes", "params": {"sigma": 1.0}}}, "sigma"),
    ({"objective": {"name": "sphere", "params": {"dimension": "three"}}}, "dimension"),
])
def test_bad_spec_is_4xx_naming_the_field(client: Client, change: dict, field: str) -> None:
    before = client.jobs()["total"]
    with pytest.raises(ClientError) as info:
        client.submit({**SPHERE_JOB, **change})
    assert 400 <= info.value.status_code < 500
    assert field in info.value.message
    assert client.jobs()["total"] == before


def test_evaluate(client: Client) -> None:
    result = client.evaluate({"name": "sphere", "params": {"dimension": 3}}, [1.0, 2.0, 3.0], [0, 1])
    assert result["value"] == pytest.approx(-14.0)
    assert [s["seed"] for s in result["scenarios"]] == [0, 1]


def test_unreachable_server() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with Client(f"http://127.0.0.1:{port}", timeout=2) as c:
        with pytest.raises(ServerUnreachable) as info:
            c.health()
    assert info.value.status_code is None
    assert f"127.0.0.1:{port}" in info.value.message


def test_error_message_formats_fastapi_details() -> None:
    pydantic_detail = [
        {"loc": ["body", "budget", "max_evaluations"], "msg": "Input should be greater than 0", "type": "x"},
        {"loc": ["body", "seed"], "msg": "Input should be a valid integer", "type": "y"},
    ]
    assert error_message(pydantic_detail) == (
        "budget.max_evaluations: Input should be greater than 0; seed: Input should be a valid integer")
    assert error_message("job 7 not found") == "job 7 not found"
    assert error_message({"field": "algorithm.name", "message": "unknown algorithm"}) == (
        "algorithm.name: unknown algorithm")
