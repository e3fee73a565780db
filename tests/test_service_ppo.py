"""PPO as a job: its best served with its normalization, 422s naming the field, kill -9 and resume, the presets."""

from __future__ import annotations

import json
import pathlib

import httpx
import numpy as np
import pytest

from polsearch.service.engine.seeds import training_seeds
from polsearch.simulators.locomotion import get_env
from polsearch.simulators.trajectory_sources import mean_policy_from_metadata
from tests.service_helpers import all_pages, wait_for
from tests.test_service_trpo import kill_and_resume, replay

ROOT = pathlib.Path(__file__).resolve().parents[1]

PENDULUM_PPO = {
    "name": "pendulum-ppo",
    "algorithm": {"name": "ppo", "params": {"batch_timesteps": 1000, "rollout_chunks": 2, "hidden_sizes": [16],
                                            "value_hidden_sizes": [16], "epochs": 3, "minibatch_size": 100}},
    "objective": {"name": "gymnasium", "params": {"env_id": "InvertedPendulum-v5", "episode_steps": 200}},
    "pegasus": {"scenarios": 2, "validation": 2},
    "budget": {"max_timesteps": 3000},
    "seed": 3,
}


@pytest.fixture(scope="module")
def client(shared_server):
    with httpx.Client(base_url=shared_server.url, timeout=30) as c:
        yield c


def test_ppo_job_serves_its_best_with_the_normalization_it_was_trained_with(client):
    job = wait_for(client, client.post("/v1/jobs", json=PENDULUM_PPO).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    rows = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert [r["timesteps"] for r in rows] == [1000, 2000, 3000]
    assert {"kl", "clip_fraction", "approx_kl", "updates", "value_loss", "entropy"} <= set(rows[-1]["stats"])
    assert rows[-1]["stats"]["updates"] == 30
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    metadata = best["metadata"]
    assert metadata["algorithm"] == "ppo" and metadata["obs_clip"] == 10.0
    assert len(metadata["obs_mean"]) == len(metadata["obs_std"]) == 4 and metadata["obs_std"] != [1.0] * 4
    act = mean_policy_from_metadata(metadata, best["params"])
    seeds = training_seeds(PENDULUM_PPO["seed"], 2)  # a fixed training set (no resampling)
    assert np.mean([replay(act, get_env("InvertedPendulum-v5"), s, 200) for s in seeds]) == pytest.approx(
        best["value"], rel=1e-9)
    held_out = [501, 502]
    answer = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": held_out})
    assert answer.status_code == 200, answer.text
    expected = [replay(act, get_env("InvertedPendulum-v5"), s, 200) for s in held_out]
    assert [s["return"] for s in answer.json()["scenarios"]] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("params, field", [
    ({"objective": "trust"}, "objective"),
    ({"clip_range": 0}, "clip_range"),
    ({"minibatch_size": 0}, "minibatch_size"),
    ({"epochs": 10**6}, "epochs"),
    ({"target_kl": "small"}, "target_kl"),
    ({"value_epochs": 5}, "value_epochs"),
])
def test_bad_ppo_parameters_are_422_naming_the_field(client, params, field):
    job = {**PENDULUM_PPO, "algorithm": {"name": "ppo", "params": {**PENDULUM_PPO["algorithm"]["params"], **params}}}
    answer = client.post("/v1/jobs", json=job)
    assert answer.status_code == 422, answer.text
    detail = answer.json()["detail"][0]
    assert detail["loc"] == ["body", "algorithm", "params", field] and field in json.dumps(detail), detail


def test_ppo_is_listed_with_its_parameters(client):
    algorithms = {a["name"]: a for a in client.get("/v1/algorithms").raise_for_status().json()}
    ppo = algorithms["ppo"]
    assert ppo["kind"] == "trajectory"
    params = {p["name"]: p for p in ppo["parameters"]}
    assert params["objective"]["schema"] == {"type": "string", "enum": ["clip", "kl_penalty"]}
    assert params["clip_range"]["default"] == 0.2 and params["batch_timesteps"]["default"] == 2048
    assert "baseline" not in params and "value_epochs" not in params  # PPO trains its value function itself


RESUME_ITERATIONS = 8
RESUME_JOB = {
    **PENDULUM_PPO,
    "name": "ppo-resume",
    "algorithm": {"name": "ppo", "params": {"batch_timesteps": 1500, "rollout_chunks": 3, "hidden_sizes": [8],
                                            "value_hidden_sizes": [8], "epochs": 2, "minibatch_size": 250}},
    "pegasus": {"scenarios": 2, "validation": 1, "resample": True},
    "budget": {"max_timesteps": 1500 * RESUME_ITERATIONS},
    "seed": 5,
}


@pytest.mark.parametrize("objective", ["clip", "kl_penalty"])
def test_kill_minus_nine_mid_job_resumes_to_the_uninterrupted_result(tmp_path, objective):
    """Adam moments, the value net, beta, the observation and return statistics and the RNG come back."""
    job = {**RESUME_JOB, "algorithm": {"name": "ppo",
                                       "params": {**RESUME_JOB["algorithm"]["params"], "objective": objective}}}

    def check(client, resumed, reference):
        assert resumed["best"]["metadata"]["obs_mean"] is not None
        assert resumed["progress"]["timesteps"] == reference["progress"]["timesteps"] == 1500 * RESUME_ITERATIONS

    kill_and_resume(tmp_path, job, RESUME_ITERATIONS, check)


@pytest.mark.parametrize("task", ["hopper", "halfcheetah", "walker2d", "swimmer"])
def test_ppo_presets_run_as_jobs(client, task):
    """examples/ppo-<task>.json as submitted, cut to one batch: it runs and learns from 2048 steps."""
    spec = json.loads((ROOT / "examples" / f"ppo-{task}.json").read_text())
    assert spec["budget"] == {"max_timesteps": 1_000_000}
    spec.update(budget={"max_timesteps": 2048}, seed=4)
    job = wait_for(client, client.post("/v1/jobs", json=spec).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    (row,) = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert row["timesteps"] == 2048 and row["stats"]["updates"] == 320 and row["stats"]["kl"] > 0
