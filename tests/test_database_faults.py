"""Database faults under a running job: PostgreSQL restarted mid-job, and an SQLite file that cannot be written."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import make_database, start_server
from tests.service_helpers import all_pages, wait_for

ITERATIONS = 8
SPEC = {"name": "faults", "algorithm": {"name": "cmaes", "params": {"popsize": 6, "sigma0": 0.8}},
        "objective": {"name": "slow-sphere", "params": {"dimension": 4, "delay_s": 0.05}},
        "pegasus": {"scenarios": 2}, "budget": {"max_iterations": ITERATIONS}, "seed": 7}


def evaluations(client: httpx.Client, job_id: int) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in all_pages(client, f"/v1/jobs/{job_id}/evaluations")]


def restart_postgres() -> None:
    cluster = sorted(os.listdir("/etc/postgresql"))[-1]
    subprocess.run(["pg_ctlcluster", "--skip-systemctl-redirect", cluster, "main", "restart"], check=True,
                   capture_output=True, timeout=120)


@pytest.mark.postgres
@pytest.mark.skipif(shutil.which("pg_ctlcluster") is None or not Path("/etc/postgresql").is_dir()
                    or os.geteuid() != 0, reason="restarting PostgreSQL needs pg_ctlcluster as root")
def test_postgres_restarted_under_a_running_job_finishes_with_the_uninterrupted_result(tmp_path):
    with make_database("postgresql", tmp_path) as url:
        server = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=server.url, timeout=30) as client:
                job_id = client.post("/v1/jobs", json=SPEC).raise_for_status().json()["id"]
                wait_for(client, job_id, until=lambda j: j["progress"]["iterations"] >= 2)
                restart_postgres()  # the runner's connections die mid-job
                deadline = time.monotonic() + 60
                while True:  # the API comes back as soon as the database does
                    try:
                        if client.get("/healthz").status_code == 200:
                            break
                    except httpx.HTTPError:
                        pass
                    assert time.monotonic() < deadline, server.log()[-3000:]
                    time.sleep(0.5)
                restarted = wait_for(client, job_id, timeout_s=180)
                assert restarted["state"] == "succeeded", (restarted["error"], server.log()[-3000:])
                reference_id = client.post("/v1/jobs", json=SPEC).raise_for_status().json()["id"]
                reference = wait_for(client, reference_id, timeout_s=180)
                assert restarted["best"] == reference["best"]
                assert restarted["progress"]["evaluations"] == reference["progress"]["evaluations"] == ITERATIONS * 6
                assert evaluations(client, job_id) == evaluations(client, reference_id)
        finally:
            server.stop()


def test_a_read_only_database_is_a_clear_503_and_leaves_the_file_intact(tmp_path):
    import sqlite3

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.config import Settings
    from service.launch import registry_for
    from service.storage.db import make_engine, prepare

    path = tmp_path / "polsearch.db"
    settings = Settings(database_url=f"sqlite:///{path}", auto_migrate=True)
    prepare(settings).dispose()
    read_only = settings.model_copy(update={"database_url": f"sqlite:///file:{path}?mode=ro&uri=true",
                                            "auto_migrate": False})
    engine = make_engine(read_only.database_url)
    with TestClient(create_app(settings=read_only, engine=engine, registry=registry_for(read_only))) as client:
        response = client.post("/v1/jobs", json={**SPEC, "objective": {"name": "sphere", "params": {"dimension": 3}}})
        assert response.status_code == 503 and "read-only" in response.json()["detail"], response.text
        assert client.get("/v1/jobs").json()["total"] == 0  # reads go on; nothing was half-written
    engine.dispose()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
