"""Studies end to end on a live server: one job per arm and seed, common scenarios, results with intervals."""

from __future__ import annotations

import itertools
import json
import time

import httpx
import numpy as np
import pytest
from scipy import stats

from polsearch.service.engine.seeds import training_seeds
from tests.conftest import make_database, start_server
from tests.service_helpers import all_pages, curve_without_timing

STUDY = {
    "name": "sphere-study",
    "objective": {"name": "sphere", "params": {"dimension": 3, "noise": 0.5}},
    "pegasus": {"scenarios": 2, "validation": 3},
    "budget": {"max_iterations": 4},
    "seeds": [0, 1, 2],
    "arms": [{"name": "cmaes", "algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 1.0}}},
             {"name": "cem", "algorithm": {"name": "cem", "params": {"popsize": 6}}}],
    "validation_seed": 7,
    "target": -20.0,
    "bootstrap": 500,
    "bootstrap_seed": 3,
}


def wait_study(client: httpx.Client, study_id: int, timeout_s: float = 120.0, until=None) -> dict:
    """Poll the study until all its jobs have ended (or ``until(study)`` holds)."""
    deadline = time.monotonic() + timeout_s
    while True:
        study = client.get(f"/v1/studies/{study_id}").raise_for_status().json()
        if until(study) if until else study["state"] in ("succeeded", "failed", "cancelled"):
            return study
        if time.monotonic() > deadline:
            raise AssertionError(f"study {study_id} still {study['state']} after {timeout_s} s")
        time.sleep(0.1)


def run_study(client: httpx.Client, spec: dict) -> tuple[dict, dict, dict]:
    """Submit ``spec``, wait for its end: (study, results, each job's iteration rows by job id)."""
    created = client.post("/v1/studies", json=spec)
    assert created.status_code == 201, created.text
    study = wait_study(client, created.json()["id"])
    results = client.get(f"/v1/studies/{study['id']}/results").raise_for_status().json()
    curves = {job["id"]: all_pages(client, f"/v1/jobs/{job['id']}/iterations") for job in study["jobs"]}
    return study, results, curves


@pytest.fixture(scope="module")
def server(shared_server):
    """The shared SQLite server of tests/conftest.py: a study is ordinary jobs on any server."""
    return shared_server


@pytest.fixture(scope="module")
def finished(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        study, results, curves = run_study(client, STUDY)
        rows = {job["id"]: all_pages(client, f"/v1/jobs/{job['id']}/evaluations") for job in study["jobs"]}
        again = client.get(f"/v1/studies/{study['id']}/results").raise_for_status().json()
    return study, results, curves, rows, again


def test_a_study_is_one_ordinary_job_per_arm_and_seed(finished, server):
    study, *_ = finished
    assert study["state"] == "succeeded"
    assert study["arms"] == ["cmaes", "cem"] and study["seeds"] == [0, 1, 2]
    assert sorted((j["arm"], j["seed"]) for j in study["jobs"]) == sorted(itertools.product(["cmaes", "cem"], [0, 1, 2]))
    assert study["progress"]["states"] == {"succeeded": 6} and study["progress"]["fraction"] == 1.0
    with httpx.Client(base_url=server.url, timeout=30) as client:
        listed = {j["id"] for j in client.get("/v1/jobs", params={"limit": 100}).json()["items"]}
        job = client.get(f"/v1/jobs/{study['jobs'][0]['id']}").json()
    assert {j["id"] for j in study["jobs"]} <= listed
    assert job["spec"]["pegasus"]["validation_seed"] == 7 and job["spec"]["seed"] == study["jobs"][0]["seed"]


def test_arms_see_the_same_training_scenarios_per_seed(finished):
    study, _, _, rows, _ = finished
    seen: dict[int, set] = {}
    for job in study["jobs"]:
        seeds = {tuple(r["seeds"]) for r in rows[job["id"]]}
        assert seeds == {tuple(training_seeds(job["seed"], 2))}, "a fixed training set per job seed"
        seen.setdefault(job["seed"], set()).update(seeds)
    assert all(len(s) == 1 for s in seen.values())                  # the same in both arms
    assert len({next(iter(s)) for s in seen.values()}) == 3          # and different across seeds


def test_results_match_values_computed_here(finished):
    study, results, curves, _, again = finished
    assert again == results, "the bootstrap is seeded from the study"
    assert results["compared_on"] == "validation"
    finals = {(j["arm"], j["seed"]): curves[j["id"]][-1]["validation"] for j in study["jobs"]}
    by_arm = {arm["name"]: arm for arm in results["arms"]}
    for name in ("cmaes", "cem"):
        values = np.array([finals[(name, s)] for s in (0, 1, 2)])
        arm = by_arm[name]
        assert arm["n"] == 3
        assert [r["final"] for r in sorted(arm["runs"], key=lambda r: r["seed"])] == values.tolist()
        assert arm["mean"] == pytest.approx(values.mean(), rel=1e-12)
        assert arm["iqm"] == pytest.approx(stats.trim_mean(values, 0.25), rel=1e-12)
        assert arm["median"] == pytest.approx(np.median(values), rel=1e-12)
        low, high = arm["mean_interval"]
        assert values.min() <= low <= arm["mean"] <= high <= values.max()
        for run in arm["runs"]:
            job = next(j for j in study["jobs"] if j["arm"] == name and j["seed"] == run["seed"])
            reached = [row for row in curves[job["id"]] if row["incumbent"] >= STUDY["target"]]
            assert run["evaluations_to_target"] == (reached[0]["evaluations"] if reached else None)
    (pair,) = results["pairs"]
    a = np.array([finals[("cmaes", s)] for s in (0, 1, 2)])
    b = np.array([finals[("cem", s)] for s in (0, 1, 2)])
    assert (pair["a"], pair["b"], pair["seeds"]) == ("cmaes", "cem", 3)
    assert pair["mean_difference"] == pytest.approx((a - b).mean(), rel=1e-12)
    assert pair["wins"] == pytest.approx(np.mean(a > b))
    expected = np.mean([1.0 if x > y else 0.5 if x == y else 0.0 for x in a for y in b])
    assert pair["probability_of_improvement"] == pytest.approx(expected)
    low, high = pair["probability_interval"]
    assert 0.0 <= low <= high <= 1.0


def test_curves_are_the_median_and_quartiles_of_the_runs(finished):
    study, results, curves, _, _ = finished
    band = results["curves"]["cem"]["evaluations"]
    assert len(band["x"]) == 50 and band["runs"][-1] == 3
    last = [curves[j["id"]][-1]["validation"] for j in study["jobs"] if j["arm"] == "cem"]
    assert band["median"][-1] == pytest.approx(np.median(last))
    assert band["low"][-1] == pytest.approx(np.percentile(last, 25))
    assert band["high"][-1] == pytest.approx(np.percentile(last, 75))
    assert set(results["curves"]["cmaes"]) == {"evaluations", "timesteps", "wall_s"}


@pytest.mark.parametrize("change, loc", [
    ({"seeds": [0, 1, 0]}, ["body", "seeds", 2]),
    ({"seeds": [-1]}, ["body", "seeds", 0]),
    ({"arms": [{"name": "a", "algorithm": {"name": "cem", "params": {"popsize": 6}}},
               {"name": "b", "algorithm": {"name": "cem", "params": {"popsiz": 6}}}]},
     ["body", "arms", 1, "algorithm", "params", "popsiz"]),
    ({"arms": [{"name": "a", "algorithm": {"name": "cem"}}, {"name": "a", "algorithm": {"name": "cmaes"}}]},
     ["body", "arms", 1, "name"]),
    ({"objective": {"name": "sphere", "params": {"dimension": 0}}}, ["body", "objective", "params", "dimension"]),
    ({"name": "s" * 195}, ["body", "name"]),                        # its job names would be over 200 characters
    ({"seeds": list(range(101))}, ["body", "seeds"]),
    ({"arms": []}, ["body", "arms"]),
    ({"arms": [{"name": f"cem{i}", "algorithm": {"name": "cem"}} for i in range(20)], "seeds": list(range(11))},
     ["body", "arms"]),                                              # 220 jobs, over POLSEARCH_MAX_STUDY_JOBS
])
def test_a_bad_study_spec_is_a_422_naming_the_field(server, change, loc):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        before = client.get("/v1/studies").json()["total"]
        answer = client.post("/v1/studies", json={**STUDY, **change})
        assert answer.status_code == 422, answer.text
        assert any(error["loc"][:len(loc)] == loc for error in answer.json()["detail"]), answer.json()
        assert client.get("/v1/studies").json()["total"] == before, "nothing is stored"


def test_a_study_without_held_out_scenarios_compares_final_incumbents(server):
    from polsearch.service.cli.main import results_tables

    spec = {**STUDY, "name": "deterministic", "objective": {"name": "sphere", "params": {"dimension": 3}},
            "pegasus": {"scenarios": 1, "validation": 0}, "seeds": [0, 1]}
    with httpx.Client(base_url=server.url, timeout=30) as client:
        study, results, curves = run_study(client, spec)
    assert study["state"] == "succeeded" and results["compared_on"] == "incumbent"
    assert all(row["validation"] is None for curve in curves.values() for row in curve)
    finals = {(j["arm"], j["seed"]): curves[j["id"]][-1]["incumbent"] for j in study["jobs"]}
    for arm in results["arms"]:
        assert arm["n"] == 2 and {(arm["name"], r["seed"]): r["final"] for r in arm["runs"]} == \
            {key: value for key, value in finals.items() if key[0] == arm["name"]}
        assert results["curves"][arm["name"]]["evaluations"]["median"][-1] == pytest.approx(
            np.median([finals[(arm["name"], seed)] for seed in (0, 1)]))
    assert results["pairs"][0]["seeds"] == 2
    assert "final incumbent values" in results_tables(results)


def test_unknown_studies_are_404(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        for path in ("/v1/studies/999999", "/v1/studies/abc", "/v1/studies/999999/results"):
            assert client.get(path).status_code == 404
        assert client.post("/v1/studies/999999/cancel").status_code == 404
        assert client.delete("/v1/studies/999999").status_code == 404


def test_cancel_then_delete_a_running_study(server):
    spec = {**STUDY, "name": "long", "objective": {"name": "slow-sphere", "params": {"delay_s": 0.05}},
            "budget": {"max_iterations": 1000}}
    with httpx.Client(base_url=server.url, timeout=30) as client:
        study = client.post("/v1/studies", json=spec).raise_for_status().json()
        wait_study(client, study["id"], until=lambda s: s["progress"]["states"].get("running", 0) > 0)
        cancelled = client.post(f"/v1/studies/{study['id']}/cancel")
        assert cancelled.status_code == 200, cancelled.text
        ended = wait_study(client, study["id"], timeout_s=30)
        assert ended["state"] == "cancelled"
        assert client.post(f"/v1/studies/{study['id']}/cancel").status_code == 409
        assert client.delete(f"/v1/studies/{study['id']}").status_code == 204
        assert client.get(f"/v1/studies/{study['id']}").status_code == 404
        assert all(client.get(f"/v1/jobs/{job['id']}").status_code == 404 for job in study["jobs"])


def test_kill_minus_nine_mid_study_resumes_every_job_to_the_same_result(tmp_path):
    spec = {**STUDY, "name": "resume", "objective": {"name": "slow-sphere", "params": {"delay_s": 0.01}},
            "budget": {"max_iterations": 6}, "seeds": [0, 1]}
    with make_database("sqlite", tmp_path) as url:
        first = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=first.url, timeout=30) as client:
                study_id = client.post("/v1/studies", json=spec).raise_for_status().json()["id"]
                wait_study(client, study_id, until=lambda s: any(j["progress"]["iterations"] >= 2 for j in s["jobs"]))
        finally:
            first.kill()
        second = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=second.url, timeout=30) as client:
                seen = client.get(f"/v1/studies/{study_id}").json()
                assert seen["state"] != "succeeded", "the kill came too late to test anything"
                resumed = wait_study(client, study_id)
                reference = wait_study(client, client.post("/v1/studies", json=spec).raise_for_status().json()["id"])
                assert resumed["state"] == reference["state"] == "succeeded"
                for job, ref in zip(resumed["jobs"], reference["jobs"]):
                    assert (job["arm"], job["seed"]) == (ref["arm"], ref["seed"])
                    assert curve_without_timing(all_pages(client, f"/v1/jobs/{job['id']}/iterations")) == \
                        curve_without_timing(all_pages(client, f"/v1/jobs/{ref['id']}/iterations"))
                    assert job["best_value"] == ref["best_value"]
                mine = client.get(f"/v1/studies/{study_id}/results").json()
                theirs = client.get(f"/v1/studies/{reference['id']}/results").json()
                assert [a["runs"][0]["final"] for a in mine["arms"]] == [a["runs"][0]["final"] for a in theirs["arms"]]
                assert mine["pairs"][0]["probability_interval"] == theirs["pairs"][0]["probability_interval"]
        finally:
            second.stop()


def test_the_cli_submits_a_study_waits_prints_its_table_and_plots_it(server, tmp_path, capsys):
    from polsearch.service.cli.main import main

    spec_file = tmp_path / "study.json"
    spec_file.write_text(json.dumps({**STUDY, "name": "cli-study", "seeds": [4, 5]}))
    assert main(["--url", server.url, "study", str(spec_file), "--wait", "--poll-s", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "ARM" in out and "cmaes" in out and "cem" in out and "P(A > B)" in out and "cmaes - cem" in out
    assert "final validation values" in out
    with httpx.Client(base_url=server.url, timeout=30) as client:
        study_id = client.get("/v1/studies").json()["items"][0]["id"]
    image = tmp_path / "study.png"
    assert main(["--url", server.url, "plot", "--study", str(study_id), "-o", str(image)]) == 0
    assert image.stat().st_size > 10_000 and image.read_bytes()[:4] == b"\x89PNG"
    assert main(["--url", server.url, "study-results", str(study_id), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["study_id"] == study_id
    assert main(["--url", server.url, "plot", "-o", str(image)]) == 2           # neither a job nor a study
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**STUDY, "seeds": [1, 1]}))
    assert main(["--url", server.url, "study", str(bad)]) == 2
    assert "seeds" in capsys.readouterr().err


def test_a_page_of_studies_is_read_in_a_fixed_number_of_queries(tmp_path):
    """GET /v1/studies: the jobs of the whole page in one query, not one query per study."""
    import warnings

    from sqlalchemy import event

    from polsearch.service.api.app import create_app
    from polsearch.service.config import Settings
    from polsearch.service.launch import registry_for
    from polsearch.service.storage import studies
    from polsearch.service.storage.db import prepare

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'studies.db'}")
    engine = prepare(settings)
    statements: list[str] = []
    event.listen(engine, "before_cursor_execute", lambda *args: statements.append(args[2]))
    job = {"algorithm": {"name": "cem"}, "objective": {"name": "sphere", "params": {"dimension": 2}},
           "budget": {"max_iterations": 1}, "seed": 0}

    def queries_for_the_page(count: int) -> int:
        with app.state.sessions() as session:
            for i in range(count - len(studies.list_studies(session, limit=1000)[0])):
                studies.create_study(session, name=f"s{i}", spec={**STUDY, "name": f"s{i}"},
                                     jobs=[(arm, f"s{i}/{arm}/0", job) for arm in ("a", "b")])
        statements.clear()
        page = client.get("/v1/studies", params={"limit": 1000}).json()
        assert len(page["items"]) == page["total"] == count
        assert all(len(item["jobs"]) == 2 for item in page["items"])
        # the look whether any API key exists (authentication off) is once per second, not per study
        return len([s for s in statements if s.lstrip().upper().startswith("SELECT") and "api_keys" not in s])

    app = create_app(settings=settings, engine=engine, registry=registry_for(settings))
    try:
        with TestClient(app) as client:
            few, many = queries_for_the_page(2), queries_for_the_page(12)
        assert few == many <= 3  # the page, its total, the jobs of all its studies
    finally:
        engine.dispose()
