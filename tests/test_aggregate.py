"""Risk-aware PEGASUS aggregates: the mean, the worst scenario, CVaR and a crash penalty, in a job and in /v1/evaluate."""

from __future__ import annotations

import math

import httpx
import numpy as np
import pytest

from polsearch.simulators.aggregate import MEAN, ScenarioAggregate, risk_figures
from polsearch.simulators.objective import ScenarioResult
from polsearch.service.engine.seeds import validation_seeds
from tests.service_helpers import all_pages, wait_for


def _results(values, crashed=()):
    crashed = list(crashed) or [False] * len(values)
    return [ScenarioResult(v, metrics={"crashed": c}) for v, c in zip(values, crashed)]


def test_mean_worst_and_cvar_of_returns():
    values = [-3.0, -1.0, -10.0, -2.0, -5.0]
    assert MEAN(_results(values)) == pytest.approx(-4.2) and MEAN.is_mean
    assert ScenarioAggregate("worst")(_results(values)) == -10.0
    assert ScenarioAggregate("cvar", 0.4)(_results(values)) == pytest.approx(-7.5)  # the worst 2 of 5
    assert ScenarioAggregate("cvar", 0.25)(_results(values)) == pytest.approx(-7.5)  # ceil(1.25) = 2
    assert ScenarioAggregate("cvar", 0.2)(_results(values)) == -10.0  # exactly one
    assert ScenarioAggregate("cvar", 0.01)(_results(values)) == -10.0  # at least one
    assert ScenarioAggregate("cvar", 1.0)(_results(values)) == pytest.approx(-4.2)
    assert math.isnan(ScenarioAggregate("worst")(_results([1.0, math.nan])))


def test_the_crash_penalty_comes_off_the_crashed_scenarios_before_the_aggregate():
    results = _results([-1.0, -2.0, -1.5], crashed=[False, False, True])
    penalized = ScenarioAggregate("mean", crash_penalty=30.0)
    assert not penalized.is_mean
    assert penalized(results) == pytest.approx((-1.0 - 2.0 - 31.5) / 3)
    assert ScenarioAggregate("worst", crash_penalty=30.0)(results) == -31.5
    assert ScenarioAggregate("worst")(results) == -2.0


def test_training_values_are_aggregated_when_training():
    results = [ScenarioResult(-1.0, training_value=-4.0), ScenarioResult(-2.0, training_value=-3.0)]
    assert ScenarioAggregate("worst")(results, training=True) == -4.0
    assert ScenarioAggregate("worst")(results) == -2.0


@pytest.mark.parametrize("kwargs, field", [({"kind": "median"}, "kind"), ({"alpha": 0.0}, "alpha"),
                                           ({"alpha": 1.5}, "alpha"), ({"crash_penalty": -1.0}, "crash_penalty"),
                                           ({"crash_penalty": math.inf}, "crash_penalty")])
def test_a_bad_aggregate_names_its_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ScenarioAggregate(**kwargs)


def test_risk_figures():
    figures = risk_figures(_results([-1.0, -2.0, -9.0, -4.0], crashed=[False, True, False, False]))
    assert figures == {"mean": -4.0, "median": -3.0, "worst": -9.0, "cvar_25": -9.0, "crashes": 1}


NOISY = {"objective": {"name": "sphere", "params": {"dimension": 3, "noise": 2.0}},
         "algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 0.5}},
         "budget": {"max_iterations": 2}, "seed": 3}


@pytest.fixture
def client(shared_server):
    with httpx.Client(base_url=str(shared_server.url), timeout=60) as c:
        yield c


@pytest.mark.parametrize("aggregate", [{"kind": "worst"}, {"kind": "cvar", "alpha": 0.5}])
def test_a_jobs_rows_best_and_curve_are_its_aggregate(client, aggregate):
    spec = {**NOISY, "pegasus": {"scenarios": 4, "validation": 2, "aggregate": aggregate}}
    job = wait_for(client, client.post("/v1/jobs", json=spec).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    assert job["spec"]["pegasus"]["aggregate"] == {"kind": aggregate["kind"], "alpha": aggregate.get("alpha", 0.25),
                                                   "crash_penalty": 0.0}
    scored = ScenarioAggregate(**job["spec"]["pegasus"]["aggregate"])
    rows = all_pages(client, f"/v1/jobs/{job['id']}/evaluations")
    assert len(rows) == 8
    for row in rows:
        assert row["value"] == pytest.approx(scored.of_values(row["returns"]))
        assert row["value"] < float(np.mean(row["returns"]))  # noisy scenarios: a risk measure is below the mean
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    assert best["value"] == max(row["value"] for row in rows)
    curve = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    assert len(curve) == 2 and all(it["incumbent"] is not None and it["validation"] is not None for it in curve)

    on_training = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": rows[0]["seeds"]}).json()
    assert on_training["aggregate"]["kind"] == aggregate["kind"]
    assert on_training["aggregate"]["value"] == pytest.approx(best["value"])  # the job's own measure, again
    returns = [s["return"] for s in on_training["scenarios"]]
    assert on_training["value"] == pytest.approx(np.mean(returns))  # value stays the mean
    assert on_training["figures"]["worst"] == min(returns) and on_training["figures"]["crashes"] == 0
    as_mean = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": rows[0]["seeds"],
                                                "aggregate": {"kind": "mean"}}).json()
    assert as_mean["aggregate"]["value"] == pytest.approx(on_training["value"])


def test_params_are_scored_with_the_mean_unless_an_aggregate_is_given(client):
    body = {"objective": NOISY["objective"], "params": [0.5, 0.5, 0.5], "scenarios": [1, 2, 3]}
    plain = client.post("/v1/evaluate", json=body).raise_for_status().json()
    assert plain["aggregate"] == {"kind": "mean", "alpha": 0.25, "crash_penalty": 0.0, "value": plain["value"]}
    worst = client.post("/v1/evaluate", json={**body, "aggregate": {"kind": "worst"}}).raise_for_status().json()
    assert worst["aggregate"]["value"] == min(s["return"] for s in worst["scenarios"]) == worst["figures"]["worst"]


TRPO_PENDULUM = {"algorithm": {"name": "trpo", "params": {}},
                 "objective": {"name": "gymnasium", "params": {"env_id": "Pendulum-v1"}},
                 "budget": {"max_timesteps": 1000}}
EXTERNAL = {"objective": {"name": "external", "params": {"dimension": 2}}}


@pytest.mark.parametrize("pegasus, changes, loc", [
    ({"aggregate": {"kind": "cvar", "alpha": 0}}, {}, ["body", "pegasus", "aggregate", "alpha"]),
    ({"aggregate": {"kind": "median"}}, {}, ["body", "pegasus", "aggregate", "kind"]),
    ({"aggregate": {"crash_penalty": -1}}, {}, ["body", "pegasus", "aggregate", "crash_penalty"]),
    ({"aggregate": {"kind": "worst"}}, TRPO_PENDULUM, ["body", "pegasus", "aggregate"]),
    ({"aggregate": {"kind": "worst"}}, EXTERNAL, ["body", "pegasus", "aggregate"]),
])
def test_a_bad_or_misplaced_aggregate_is_a_422_naming_it(client, pegasus, changes, loc):
    spec = {**NOISY, **changes, "pegasus": pegasus}
    response = client.post("/v1/jobs", json=spec)
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"][:len(loc)] == loc, response.text


@pytest.mark.parametrize("algorithm", ["cmaes", "ppo"])
def test_a_job_that_selects_by_validation_keeps_the_incumbent_with_the_best_held_out_value(client, algorithm):
    if algorithm == "ppo":
        spec = {"algorithm": {"name": "ppo", "params": {"batch_timesteps": 200, "hidden_sizes": [8], "epochs": 2,
                                                         "minibatch_size": 50, "value_hidden_sizes": [8]}},
                "objective": {"name": "gymnasium", "params": {"env_id": "InvertedPendulum-v5", "episode_steps": 60}},
                "budget": {"max_timesteps": 1000}, "seed": 2}
    else:
        spec = {**NOISY, "budget": {"max_iterations": 6}}
    spec["pegasus"] = {"scenarios": 2, "validation": 3, "select": "validation"}
    job = wait_for(client, client.post("/v1/jobs", json=spec).raise_for_status().json()["id"])
    assert job["state"] == "succeeded", job["error"]
    curve = all_pages(client, f"/v1/jobs/{job['id']}/iterations")
    held_out = [it["validation"] for it in curve]
    best = client.get(f"/v1/jobs/{job['id']}/best").raise_for_status().json()
    assert best["value"] == max(held_out) and best["iteration"] == held_out.index(max(held_out))
    rows = all_pages(client, f"/v1/jobs/{job['id']}/evaluations")
    assert best["value"] != max(row["value"] for row in rows)  # not the best training row
    seeds = validation_seeds(spec["seed"], 3)  # the job's held-out scenarios: its best scores its value there
    scored = client.post("/v1/evaluate", json={"job": job["id"], "scenarios": seeds}).raise_for_status().json()
    assert scored["value"] == pytest.approx(best["value"])


def test_selecting_by_validation_needs_held_out_scenarios(client):
    answer = client.post("/v1/jobs", json={**NOISY, "pegasus": {"scenarios": 2, "select": "validation"}})
    assert answer.status_code == 422 and answer.json()["detail"][0]["loc"] == ["body", "pegasus", "select"]
