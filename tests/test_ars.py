"""ARS as published: version switches the objective's normalization, the survival bonus is shifted
off the training returns only, and the presets carry the paper's hyperparameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from polsearch import optimizers
from polsearch.service.storage import store
from polsearch.service.config import Settings
from polsearch.service.storage.db import session_factory
from polsearch.service.engine.seeds import training_seeds
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.spec import JobSpec, SpecError, build
from tests.test_service_runner import runner, service, submit  # noqa: F401  (service is a fixture)

ROOT = Path(__file__).resolve().parents[1]


def job(algorithm_params=None, objective_params=None, algorithm="ars", env_id="Hopper-v5"):
    return {"algorithm": {"name": algorithm, "params": algorithm_params or {}},
            "objective": {"name": "gymnasium", "params": {"env_id": env_id, **(objective_params or {})}},
            "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_iterations": 2}, "seed": 3}


def built(spec):
    return build(JobSpec.model_validate(spec), ObjectiveRegistry(entry_points=False),
                 Settings(max_dimension=10_000))  # Humanoid's linear policy has 5916 parameters


@pytest.mark.parametrize("version, normalized", [("v1", False), ("v2", True)])
def test_version_decides_the_objectives_observation_normalization(version, normalized):
    objective = built(job({"version": version})).objective
    assert objective.normalize_obs is normalized
    assert ("obs_stats" in objective.state_dict()) is normalized
    assert ("obs_stats" in objective.metadata()) is normalized   # shipped with the best parameters


def test_an_objective_setting_that_contradicts_the_version_names_the_field():
    with pytest.raises(SpecError) as info:
        built(job({"version": "v1"}, {"normalize_obs": True}))
    assert info.value.loc[-1] == "normalize_obs" and "v1" in str(info.value)
    assert built(job({"version": "v2"}, {"normalize_obs": True})).objective.normalize_obs


def test_other_algorithms_keep_the_objectives_own_defaults():
    objective = built(job(algorithm="cmaes")).objective
    assert objective.normalize_obs and objective.reward_shift == 0.0
    assert not built(job(algorithm="cmaes", objective_params={"normalize_obs": False})).objective.normalize_obs


@pytest.mark.parametrize("env_id, shift", [("Hopper-v5", 1.0), ("Walker2d-v5", 1.0), ("Ant-v5", 1.0),
                                           ("Humanoid-v5", 5.0), ("Swimmer-v5", 0.0), ("HalfCheetah-v5", 0.0)])
def test_ars_shifts_the_tasks_survival_bonus(env_id, shift):
    assert built(job(env_id=env_id)).objective.reward_shift == shift


def test_shift_can_be_turned_off_or_overridden():
    assert built(job({"shift_rewards": False})).objective.reward_shift == 0.0
    assert built(job(objective_params={"reward_shift": 0.25})).objective.reward_shift == 0.25


def test_the_optimizer_is_told_shifted_returns_and_the_job_reports_unshifted_ones(service):  # noqa: F811
    spec = {**job({"version": "v2", "num_directions": 4, "noise": 0.5}),
            "budget": {"max_iterations": 1}}
    job_id = submit(service, spec)
    assert runner(service).run_next()
    with session_factory(service[1])() as session:
        rows = sorted(store.list_evaluations(session, job_id=job_id, limit=100)[0], key=lambda r: r.index)
        best_value = store.get_job(session, job_id=job_id).best_value
        theta = store.latest_checkpoint(session, job_id=job_id).optimizer_state["algorithm_state"]["theta"]
    assert [r.value for r in rows] == pytest.approx([r.metrics["episode_return"] for r in rows])  # unshifted
    assert best_value == max(r.value for r in rows)

    # Iteration 0 by hand, telling the shifted returns: the optimizer must land where the job's did.
    parsed = JobSpec.model_validate(spec)
    again = build(parsed, ObjectiveRegistry(entry_points=False), Settings())
    X = again.optimizer.ask()
    np.testing.assert_array_equal(X, [r.params for r in rows])
    results = [again.objective.evaluate(x, training_seeds(parsed.seed, 1)[0]) for x in X]
    assert [r.value for r in results] == [r.value for r in rows]
    told = [r.training_value for r in results]
    assert told == pytest.approx([r.value - r.steps for r in results])  # Hopper's bonus is 1 per step
    again.optimizer.tell(X, told)
    np.testing.assert_allclose(again.optimizer.mean, theta, rtol=0, atol=0)
    assert any(results[k].steps != results[k + 4].steps for k in range(4))  # a pair falls at different times
    unshifted = build(parsed, ObjectiveRegistry(entry_points=False), Settings()).optimizer
    unshifted.tell(unshifted.ask(), [r.value for r in results])
    assert not np.allclose(unshifted.mean, theta)


# N, b, alpha, nu: the configuration bench/ars_grid.py chose per task (docs/algorithms.md, "ARS presets"):
# Swimmer alpha 0.02 and nu 0.06, Hopper alpha 0.02 and nu 0.03, HalfCheetah N 4 and b 4; Walker2d keeps the RL
# Zoo's hyperparams/ars.yml ("closest to the original paper"), which the grid did not reach.
PRESETS = {
    "swimmer": ("Swimmer-v5", 1, 1, 0.02, 0.06),
    "hopper": ("Hopper-v5", 8, 4, 0.02, 0.03),
    "halfcheetah": ("HalfCheetah-v5", 4, 4, 0.02, 0.03),
    "walker2d": ("Walker2d-v5", 40, 30, 0.03, 0.025),
}


@pytest.mark.parametrize("task", sorted(PRESETS))
def test_presets_carry_the_hyperparameters_the_grid_chose(task):
    env_id, n, b, alpha, nu = PRESETS[task]
    spec = json.loads((ROOT / "examples" / f"ars-{task}.json").read_text())
    params = spec["algorithm"]["params"]
    assert spec["algorithm"]["name"] == "ars" and spec["objective"]["params"]["env_id"] == env_id
    assert (params["num_directions"], params["top_directions"], params["step_size"], params["noise"]) == \
        (n, b, alpha, nu)
    # the RL Zoo's Swimmer entry leaves normalization out (V1), the others normalize (V2)
    assert params["version"] == ("v1" if task == "swimmer" else "v2")
    assert built(spec).popsize == 2 * n
    assert optimizers.kind("ars") == optimizers.EPISODIC
