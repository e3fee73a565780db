"""TRPO and VPG as job algorithms: rollouts on the pool, stats served, best usable, 422s, resume after kill -9."""

from __future__ import annotations

import json
import pathlib
import random
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest

from polsearch.service.engine.seeds import training_seeds
from polsearch.simulators.benchmarks import BenchmarkFunction
from polsearch.simulators.hover_objective import HelicopterHover
from polsearch.simulators.locomotion import get_env
from polsearch.simulators.trajectory_sources import mean_policy_from_metadata, trajectory_source
from tests.conftest import make_database, start_server
from tests.service_helpers import all_pages, curve_without_timing, wait_for

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRESETS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5", "swimmer": "Swimmer-v5"}

PENDULUM_JOB = {
    "name": "pendulum-trpo",
    "algorithm": {"name": "trpo", "params": {"batch_timesteps": 1000, "rollout_chunks": 2, "hidden_sizes": [16],
                                             "max_kl": 0.01}},
    "objective": {"name": "gymnasium", "params": {"env_id": "InvertedPendulum-v5", "episode_steps": 200}},
    "pegasus": {"scenarios": 2, "validation": 2},
    "budget": {"max_timesteps": 4500},
    "seed": 3,
}
HOVER_JOB = {
    "name": "hover-trpo",
    "algorithm": {"name": "trpo", "params": {"batch_timesteps": 240, "rollout_chunks": 2}},
    "objective": {"name": "helicopter-hover", "params": {"duration_s": 1.0}},
    "pegasus": {"scenarios": 2, "validation": 1},
    "budget": {"max_iterations": 2},
    "seed": 1,
}


@pytest.fixture(scope="module")
def client(shared_server):
    with httpx.Client(base_url=shared_server.url, timeout=30) as c:
        yield c


def replay(act, env, seed: int, steps: int) -> float:
    """Return of the deterministic policy ``act`` on one episode from ``reset(seed=seed)``."""
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total += reward
        if terminated or truncated:
            break
    return total


def test_only_gymnasium_and_hover_objectives_give_trajectories():
    with pytest.raises(ValueError, match="cannot give trajectories"):
        trajectory_source(BenchmarkFunction("sphere", 3))
    hover = trajectory_source(HelicopterHover(duration_s=0.5))
    assert hover.policy().n_mean_params == 12 and np.array_equal(hover.x0, HelicopterHover().x0)
    with pytest.raises(ValueError, match="policy.kind"):
        mean_policy_from_metadata({"env_id": "Hopper-v5"}, [0.0])


def test_trpo_job_on_inverted_pendulum_stores_and_serves_its_iterations(client):
    job = wait_for(client, client.post("/v1/jobs", json=PENDULUM_JOB).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    assert job["stop_reason"] == {"max_timesteps": 4500}
    assert job["progress"]["timesteps"] == 4000  # a fifth batch would not fit in the budget
    curve = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert [row["timesteps"] for row in curve] == [1000, 2000, 3000, 4000]
    for row in curve:
        stats = row["stats"]
        assert stats["batch_timesteps"] == 1000 and stats["episodes"] >= 1
        assert 0.0 <= stats["kl"] <= 0.01 and (stats["accepted"] or stats["kl"] == 0.0)
        assert np.isfinite(stats["entropy"]) and stats["value_loss"] >= 0.0
        assert row["mean"] == stats["mean_return"] and row["best"] >= row["mean"]
        assert row["incumbent"] is not None and row["validation"] is not None
    assert sum(row["stats"]["accepted"] for row in curve) >= 3
    assert curve[-1]["mean"] > curve[0]["mean"]  # the stochastic policy balances longer after four steps

    evaluations = all_pages(client, f"/v1/jobs/{job['id']}/evaluations")
    assert [(e["iteration"], e["index"], e["status"]) for e in evaluations] == [(i, 0, "ok") for i in range(4)]
    assert [e["value"] for e in evaluations] == [row["incumbent"] for row in curve]

    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    assert best["value"] == max(row["incumbent"] for row in curve)
    assert best["metadata"]["policy"]["hidden_sizes"] == [16] and best["metadata"]["env_id"] == "InvertedPendulum-v5"
    act = mean_policy_from_metadata(best["metadata"], best["params"])
    env = get_env("InvertedPendulum-v5")
    returns = [replay(act, env, s, 200) for s in training_seeds(PENDULUM_JOB["seed"], 2)]
    assert np.mean(returns) == pytest.approx(best["value"], rel=1e-9)


def test_trpo_job_on_the_helicopter_tunes_the_hover_gains(client):
    job = wait_for(client, client.post("/v1/jobs", json=HOVER_JOB).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    curve = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert [row["timesteps"] for row in curve] == [240, 480]
    for row in curve:
        assert row["stats"]["episodes"] == 2 and 0.0 <= row["stats"]["kl"] <= 0.01
        assert {"entropy", "value_loss", "explained_variance", "line_search_steps"} <= set(row["stats"])
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    assert len(best["params"]) == 12 and best["metadata"]["policy"] == {"kind": "hover-controller", "integral": False}
    objective = HelicopterHover(duration_s=1.0)
    assert not np.allclose(best["params"], objective.x0)  # the update moved the gains
    seeds = training_seeds(HOVER_JOB["seed"], 2)
    assert np.mean([objective.evaluate(np.array(best["params"]), s).value for s in seeds]) == pytest.approx(
        best["value"], rel=1e-9)


def _with(base: dict, change: dict) -> dict:
    """``base`` with top-level fields of ``change``; its ``params`` go over the algorithm's."""
    job = {**base, **{k: v for k, v in change.items() if k != "params"}}
    job["algorithm"] = {"name": base["algorithm"]["name"],
                        "params": {**base["algorithm"]["params"], **change.get("params", {})}}
    return job


BAD_TRPO_JOBS = [
    ({"objective": {"name": "sphere", "params": {"dimension": 3}}}, ["body", "objective", "name"], "trajectories"),
    ({"params": {"max_kl": -0.1}}, ["body", "algorithm", "params", "max_kl"], "max_kl"),
    ({"params": {"hidden_sizes": "64"}}, ["body", "algorithm", "params", "hidden_sizes"], "hidden_sizes"),
    ({"params": {"hidden_sizes": [0]}}, ["body", "algorithm", "params", "hidden_sizes"], "hidden_sizes"),
    ({"params": {"hidden_sizes": [10**5, 10**5]}}, ["body", "algorithm", "params", "hidden_sizes"], "at most"),
    ({"params": {"init_log_std": "big"}}, ["body", "algorithm", "params", "init_log_std"], "init_log_std"),
    ({"params": {"batch_timestep": 100}}, ["body", "algorithm", "params", "batch_timestep"], "batch_timesteps"),
    ({"params": {"batch_timesteps": 10**8}}, ["body", "algorithm", "params", "batch_timesteps"], "at most"),
    ({"params": {"gae_lambda": 1.5}}, ["body", "algorithm", "params", "gae_lambda"], "gae_lambda"),
    ({"params": {"baseline": "quadratic"}}, ["body", "algorithm", "params", "baseline"], "baseline"),
    ({"params": {"rollout_chunks": 2000, "batch_timesteps": 1000}}, ["body", "algorithm", "params", "rollout_chunks"],
     "rollout_chunks"),
    ({"params": {"normalize_observations": "yes"}}, ["body", "algorithm", "params", "normalize_observations"], ""),
    ({"params": {"init": "xavier"}}, ["body", "algorithm", "params", "init"], "orthogonal"),
    ({"budget": {"max_timesteps": 500}}, ["body", "budget", "max_timesteps"], "one batch"),
    ({"x0": [0.0, 1.0]}, ["body", "x0"], "mean parameters"),
]
BAD_HOVER_JOBS = [
    ({"params": {"hidden_sizes": [8]}}, ["body", "algorithm", "params", "hidden_sizes"], "hover controller"),
    ({"params": {"normalize_observations": True}}, ["body", "algorithm", "params", "normalize_observations"], ""),
    ({"x0": [0.0] * 15}, ["body", "x0"], "12 entries"),
    ({"params": {"init": "glorot"}}, ["body", "algorithm", "params", "init"], "helicopter-hover"),
]
BAD_VPG_JOBS = [
    ({"params": {"max_kl": 0.01}}, ["body", "algorithm", "params", "max_kl"], "unknown parameter for vpg"),
    ({"params": {"learning_rate": 0}}, ["body", "algorithm", "params", "learning_rate"], "learning_rate"),
    ({"params": {"policy_steps": 0}}, ["body", "algorithm", "params", "policy_steps"], "policy_steps"),
]
VPG_JOB = {**PENDULUM_JOB, "name": "pendulum-vpg",
           "algorithm": {"name": "vpg", "params": {"batch_timesteps": 1000, "rollout_chunks": 2, "hidden_sizes": [16]}}}


def test_bad_trpo_specs_are_422_naming_the_field(client):
    before = client.get("/v1/jobs").json()["total"]
    for base, cases in ((PENDULUM_JOB, BAD_TRPO_JOBS), (HOVER_JOB, BAD_HOVER_JOBS), (VPG_JOB, BAD_VPG_JOBS)):
        for change, loc, fragment in cases:
            response = client.post("/v1/jobs", json=_with(base, change))
            assert response.status_code == 422, (change, response.status_code, response.text)
            assert any(d["loc"][:len(loc)] == loc for d in response.json()["detail"]), (change, response.text)
            assert fragment in response.text, (change, response.text)
    assert client.get("/v1/jobs").json()["total"] == before
    trpo = next(a for a in client.get("/v1/algorithms").json() if a["name"] == "trpo")
    assert trpo["kind"] == "trajectory" and {"max_kl", "hidden_sizes"} <= {p["name"] for p in trpo["parameters"]}
    vpg = next(a for a in client.get("/v1/algorithms").json() if a["name"] == "vpg")
    names = {p["name"] for p in vpg["parameters"]}
    assert vpg["kind"] == "trajectory" and {"learning_rate", "gae_lambda", "hidden_sizes"} <= names
    assert "max_kl" not in names


def test_vpg_job_runs_and_its_best_replays_to_its_recorded_value(client):
    job = wait_for(client, client.post("/v1/jobs", json=VPG_JOB).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    rows = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert len(rows) == 4 and all("line_search_steps" not in r["stats"] and r["stats"]["accepted"] for r in rows)
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    assert best["metadata"]["algorithm"] == "vpg"
    act = mean_policy_from_metadata(best["metadata"], best["params"])
    seeds = training_seeds(VPG_JOB["seed"], 2)
    assert np.mean([replay(act, get_env("InvertedPendulum-v5"), s, 200) for s in seeds]) == pytest.approx(
        best["value"], rel=1e-9)


RESUME_ITERATIONS = 8
RESUME_JOB = {
    **PENDULUM_JOB,
    "name": "trpo-resume",
    "algorithm": {"name": "trpo", "params": {"batch_timesteps": 1500, "rollout_chunks": 3, "hidden_sizes": [8],
                                             "baseline": "mlp", "value_hidden_sizes": [8], "value_epochs": 2,
                                             "normalize_observations": True}},
    "pegasus": {"scenarios": 2, "validation": 1, "resample": True},
    "budget": {"max_timesteps": 1500 * RESUME_ITERATIONS},
    "seed": 5,
}


def kill_and_resume(tmp_path, job: dict, iterations: int, check) -> None:
    """Run ``job`` on a server, ``kill -9`` it after a random iteration of the first half, resume it on a
    second server beside an uninterrupted run of the same spec; ``check(client, resumed, reference)``.

    At most half-way, and within 0.05 s after that iteration is seen (polled every 0.05 s): an
    iteration of the jobs here takes about 0.06 s, so the kill lands with iterations left to resume.
    """
    kill_after = random.Random().randint(1, iterations // 2)
    with make_database("sqlite", tmp_path) as url:
        first = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=first.url, timeout=30) as client:
                job_id = client.post("/v1/jobs", json=job).raise_for_status().json()["id"]
                wait_for(client, job_id, until=lambda j: j["progress"]["iterations"] >= kill_after)
                time.sleep(random.Random().uniform(0.0, 0.05))
        finally:
            first.kill()

        second = start_server(url, tmp_path)
        try:
            with httpx.Client(base_url=second.url, timeout=30) as client:
                assert client.get(f"/v1/jobs/{job_id}").json()["progress"]["iterations"] < iterations, \
                    "the kill came too late to test anything"
                resumed = wait_for(client, job_id)
                reference = wait_for(client, client.post("/v1/jobs", json=job).raise_for_status().json()["id"])
                assert resumed["state"] == reference["state"] == "succeeded", (resumed["error"], reference["error"])
                assert resumed["best"] == reference["best"]
                curve = curve_without_timing(all_pages(client, f"/v1/jobs/{job_id}/iterations"))
                assert len(curve) == iterations
                assert curve == curve_without_timing(all_pages(client, f"/v1/jobs/{reference['id']}/iterations"))
                check(client, resumed, reference)
        finally:
            second.stop()


@pytest.mark.parametrize("algorithm", ["trpo", "vpg"])
def test_kill_minus_nine_mid_job_resumes_to_the_uninterrupted_result(tmp_path, algorithm):
    job = {**RESUME_JOB, "algorithm": {**RESUME_JOB["algorithm"], "name": algorithm}}

    def check(client, resumed, reference):
        best = resumed["best"]
        assert best["metadata"]["obs_mean"] is not None  # served with the normalization it acts with
        act = mean_policy_from_metadata(best["metadata"], best["params"])
        seeds = training_seeds(job["seed"], 2, best["iteration"])  # resampled training set
        assert np.mean([replay(act, get_env("InvertedPendulum-v5"), s, 200) for s in seeds]) == \
            pytest.approx(best["value"], rel=1e-9)
        assert resumed["progress"]["timesteps"] == reference["progress"]["timesteps"] == 1500 * RESUME_ITERATIONS
        strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
        assert strip(all_pages(client, f"/v1/jobs/{resumed['id']}/evaluations")) == strip(
            all_pages(client, f"/v1/jobs/{reference['id']}/evaluations"))

    kill_and_resume(tmp_path, job, RESUME_ITERATIONS, check)


def test_evaluate_scores_a_trpo_jobs_best_as_the_job_did(client):
    """POST /v1/evaluate {"job"}: the mean action of the stored best, on the job's training seeds = best.value."""
    job = wait_for(client, client.post("/v1/jobs", json=PENDULUM_JOB).raise_for_status().json()["id"])
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    seeds = training_seeds(PENDULUM_JOB["seed"], 2)
    answer = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": seeds})
    assert answer.status_code == 200, answer.text
    assert answer.json()["value"] == pytest.approx(best["value"], rel=1e-12)
    held_out = [77, 78]
    act = mean_policy_from_metadata(best["metadata"], best["params"])
    expected = [replay(act, get_env("InvertedPendulum-v5"), s, 200) for s in held_out]
    got = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": held_out}).json()
    assert [s["seed"] for s in got["scenarios"]] == held_out
    assert [s["return"] for s in got["scenarios"]] == pytest.approx(expected, rel=1e-9)


PRESET_BUDGET, PRESET_SEED = 2 * 2048, 4


@pytest.fixture(scope="session")
def bench_preset_runs(tmp_path_factory) -> pathlib.Path:
    """bench/trpo.py's short runs of the four presets (once per session): the folder of their curves."""
    log_dir = tmp_path_factory.mktemp("trpo-bench")
    bench = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "trpo.py"), "--envs", *PRESETS.values(), "--seeds", str(PRESET_SEED),
         "--timesteps", str(PRESET_BUDGET), "--workers", "2", "--eval-every", "100", "--eval-episodes", "1",
         "--log-dir", str(log_dir)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert bench.returncode == 0, bench.stderr
    return log_dir


def test_trpo_presets_as_jobs_give_the_learning_curve_of_the_bench(client, bench_preset_runs):
    """examples/trpo-<task>.json submitted to the service and run by bench/trpo.py: the same curve, seed for seed."""
    budget, seed = PRESET_BUDGET, PRESET_SEED
    for task, env_id in PRESETS.items():
        spec = json.loads((ROOT / "examples" / f"trpo-{task}.json").read_text())
        assert spec["budget"] == {"max_timesteps": 1_000_000} and spec["objective"]["params"]["env_id"] == env_id
        spec.update(seed=seed, budget={"max_timesteps": budget})
        job = wait_for(client, client.post("/v1/jobs", json=spec).raise_for_status().json()["id"])
        assert job["state"] == "succeeded", job["error"]
        rows = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
        curve = json.loads((bench_preset_runs / f"{task}-trpo-s{seed}.json").read_text())["curve"]
        assert [r["timesteps"] for r in rows] == [c[0] for c in curve] == [2048, 4096]
        assert [r["mean"] for r in rows] == pytest.approx([c[1] for c in curve], rel=1e-12, abs=1e-12), task
