"""The service's refusals: one type per meaning, one status each, and a job's unusable stored state is a 409.

A checkpoint that does not fit its optimizer (ask/tell), or a TRPO best without
the metadata that rebuilds its policy (``POST /v1/evaluate``), is answered 409
naming what is wrong: never a 500, never a silent fallback.
"""

from __future__ import annotations

import inspect
import warnings

import pytest

from polsearch.service import errors
from polsearch.service.api.app import ERROR_STATUS, create_app
from polsearch.service.config import Settings
from polsearch.service.engine import asktell
from polsearch.service.launch import registry_for
from polsearch.service.spec import JobSpec, SpecError
from polsearch.service.storage import store
from polsearch.service.storage.db import prepare
from polsearch.service.storage.models import JobModel
from polsearch.simulators.gym_objective import GymnasiumObjective
from polsearch.simulators.trajectory_sources import GymnasiumSource

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

EXTERNAL = {"algorithm": {"name": "cmaes", "params": {"popsize": 4}},
            "objective": {"name": "external", "params": {"dimension": 2}}, "budget": {"max_iterations": 10}}
PENDULUM_TRPO = {"algorithm": {"name": "trpo", "params": {"hidden_sizes": [16], "batch_timesteps": 500}},
                 "objective": {"name": "gymnasium", "params": {"env_id": "InvertedPendulum-v5", "episode_steps": 50}},
                 "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_timesteps": 1000}}


@pytest.fixture
def api(tmp_path):
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'state.db'}")
    engine = prepare(settings)
    app = create_app(settings=settings, engine=engine, registry=registry_for(settings))
    with TestClient(app, raise_server_exceptions=False) as client:  # a bug would show as the 500 it is
        yield client, app.state.sessions
    engine.dispose()


def test_each_refusal_is_one_type_with_one_status_and_none_is_a_runtime_error():
    kinds = [k for _, k in inspect.getmembers(errors, inspect.isclass)
             if issubclass(k, errors.ServiceError) and k is not errors.ServiceError]
    assert {k.__name__ for k in kinds} == {"NotFound", "Conflict", "BadState", "Forbidden", "BadInput"}
    assert not any(issubclass(k, RuntimeError) for k in kinds)
    assert set(ERROR_STATUS) == set(kinds) - {errors.BadInput}  # BadInput: the 422 naming the field
    assert (store.NotFound, store.Conflict, SpecError) == (errors.NotFound, errors.Conflict,
                                                          errors.BadInput)


def _told_one_iteration(client: TestClient) -> int:
    job_id = client.post("/v1/jobs", json=EXTERNAL).json()["id"]
    trials = client.post(f"/v1/jobs/{job_id}/ask", json={"n": 4}).json()["trials"]
    told = client.post(f"/v1/jobs/{job_id}/tell", json={"results": [
        {"trial_id": t["trial_id"], "value": float(sum(t["params"]))} for t in trials]}).json()
    assert told["iteration_completed"], told
    return job_id


@pytest.mark.parametrize("damage, needle", [
    ({"optimizer_state": {"not": "a cmaes state"}}, "checkpoint of iteration 0 cannot be loaded"),
    ({"iteration": 7}, "the last checkpoint is of iteration 7"),
])
def test_a_checkpoint_that_does_not_fit_is_a_409_naming_it(api, damage, needle):
    client, sessions = api
    job_id = _told_one_iteration(client)
    with sessions() as session:
        checkpoint = store.latest_checkpoint(session, job_id=job_id)
        for key, value in damage.items():
            setattr(checkpoint, key, value)
        session.commit()
    asktell._cache.clear()  # as on a freshly started server: the optimizer is rebuilt from the checkpoint
    answer = client.post(f"/v1/jobs/{job_id}/ask", json={"n": 1})
    assert answer.status_code == 409, answer.text
    assert needle in answer.json()["detail"] and f"job {job_id}" in answer.json()["detail"]
    assert client.get(f"/v1/jobs/{job_id}").json()["progress"]["iterations"] == 1  # nothing was changed


def test_a_stored_spec_that_no_longer_builds_is_a_409(api):
    client, sessions = api
    job_id = _told_one_iteration(client)
    with sessions() as session:
        job = session.get(JobModel, job_id)
        job.spec = {**job.spec, "algorithm": {"name": "no-such-algorithm", "params": {}}}
        session.commit()
    asktell._cache.clear()
    answer = client.post(f"/v1/jobs/{job_id}/ask", json={"n": 1})
    assert answer.status_code == 409 and "can no longer be built" in answer.json()["detail"], answer.text


def _trpo_job_with_best(sessions, params: list[float], metadata) -> int:
    spec = JobSpec.model_validate(PENDULUM_TRPO).model_dump(mode="json")
    with sessions() as session:
        job = store.create_job(session, name="trpo-best", spec=spec)
        job.best_params, job.best_value, job.best_iteration, job.best_metadata = params, 1.0, 0, metadata
        session.commit()
        return job.id


def test_evaluate_scores_a_trpo_best_from_its_metadata_and_refuses_a_best_without_usable_metadata(api):
    client, sessions = api
    objective = GymnasiumObjective("InvertedPendulum-v5", episode_steps=50)
    source = GymnasiumSource(objective)
    policy = source.policy(hidden_sizes=[16])
    params = [0.0] * policy.n_mean_params
    metadata = {**source.metadata(policy), "obs_mean": None, "obs_std": None, "obs_clip": None}

    usable = _trpo_job_with_best(sessions, params, metadata)
    answer = client.post("/v1/evaluate", json={"job": usable, "scenarios": [1, 2]})
    assert answer.status_code == 200, answer.text
    assert all(s["steps"] >= 1 for s in answer.json()["scenarios"])

    small = GymnasiumSource(objective).policy(hidden_sizes=[8])
    cases = [
        (params, None, "metadata must have policy.kind"),  # no metadata: no silent fallback to a fresh policy
        (params, {"log_std": [0.0]}, "metadata must have policy.kind"),
        (params[:-1], metadata, "mean parameters"),
        (params, {**metadata, "obs_mean": [0.0, 1.0]}, "obs_mean"),
        ([0.0] * small.n_mean_params, {**metadata, "policy": {**metadata["policy"], "hidden_sizes": [8]}},
         "does not fit the job's objective"),
    ]
    for best, stored, needle in cases:
        job_id = _trpo_job_with_best(sessions, best, stored)
        answer = client.post("/v1/evaluate", json={"job": job_id, "scenarios": [1]})
        assert answer.status_code == 409, (stored, answer.text)
        assert needle in answer.json()["detail"] and f"job {job_id}" in answer.json()["detail"], answer.text
