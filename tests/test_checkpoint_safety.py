"""Checkpoints are data, not code (issue 23).

Every optimizer's state is plain JSON and ``load_state_dict`` checks every
field, refusing anything else with a ``ValueError`` that names the field. The
pickled CMA-ES states that earlier versions wrote are read as data by an
allow-list unpickler. A checkpoint row holding a pickle whose ``__reduce__``
would run code ends its job failed when the runner resumes it (a 409 over
ask/tell), and nothing in it runs.
"""

from __future__ import annotations

import base64
import copy
import io
import json
import os
import pickle
import shlex
import time
import warnings

import numpy as np
import pytest

from polsearch import optimizers
from polsearch.common.jsonable import jsonable
from polsearch.optimizers.base import CheckpointError, array_data, float_data, load_array, load_float
from polsearch.optimizers.cmaes import LegacyUnpickler, cma
from polsearch.policies.mlp import GaussianMLP
from polsearch.service.api.app import create_app
from polsearch.service.config import Settings
from polsearch.service.engine import asktell
from polsearch.service.launch import registry_for
from polsearch.service.spec import JobSpec, build_objective, build_optimizer
from polsearch.service.storage import store
from polsearch.service.storage.db import prepare, session_factory
from polsearch.simulators.benchmarks import BenchmarkFunction
from tests.test_optimizers_cmaes_fd_ars import pickled_as_earlier_versions
from tests.test_service_runner import Crash, runner, service, submit  # noqa: F401  (service is a fixture)


# -- payloads: unpickled by plain pickle, each creates a file -------------------------------------
class OpenFile:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


class Touch:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.path)}",)


def strategy_carrying(payload) -> bytes:
    """A genuine pycma strategy (as earlier versions pickled it) with the payload in one of its attributes."""
    opt = optimizers.make("cmaes", 3, np.zeros(3), seed=0, popsize=4)
    X = opt.ask()
    opt.tell(X, [0.0] * len(X))
    opt._es.fit.note = payload
    return pickled_as_earlier_versions(opt._es)


PAYLOADS = {
    "open": (lambda path: pickle.dumps(OpenFile(path)), "io.open"),
    "os.system": (lambda path: pickle.dumps(Touch(path)), "posix.system"),
    "inside a strategy": (lambda path: strategy_carrying(OpenFile(path)), "io.open"),
}


@pytest.mark.parametrize("kind", PAYLOADS)
def test_the_payloads_run_code_under_plain_pickle(kind, tmp_path):
    """The control: what the service refuses below would create its file if unpickled."""
    target = tmp_path / "pwned"
    pickle.loads(PAYLOADS[kind][0](target))
    assert target.exists()


# -- the service ----------------------------------------------------------------------------------
SPHERE = {"algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 0.5}},
          "objective": {"name": "sphere", "params": {"dimension": 3}}, "pegasus": {"scenarios": 1},
          "budget": {"max_iterations": 7}, "seed": 3}


def crashed_after(svc, spec: dict, index: int) -> int:
    """A job whose runner died right after writing iteration ``index`` (its latest checkpoint)."""
    job_id = submit(svc, spec)

    def crash(progress):
        if progress["iteration"]["index"] == index:
            raise Crash

    with pytest.raises(Crash):
        runner(svc, crash).run_next()
    return job_id


def cmaes_part(state: dict) -> dict:
    """The CMA-ES algorithm state inside a job's optimizer state (under the search-scale wrapper, if any)."""
    while "inner" in state["algorithm_state"]:
        state = state["algorithm_state"]["inner"]
    return state["algorithm_state"]


def rewrite_checkpoint(svc, job_id: int, change) -> int:
    """Apply ``change`` to the job's latest optimizer state in its row; the checkpoint's iteration."""
    with session_factory(svc[1])() as session:
        checkpoint = store.latest_checkpoint(session, job_id=job_id)
        state = copy.deepcopy(checkpoint.optimizer_state)
        change(state)
        checkpoint.optimizer_state = state
        session.commit()
        return checkpoint.iteration


def resumed(svc, job_id: int):
    time.sleep(0.6)  # the dead runner's lease runs out
    assert runner(svc).run_next()
    with session_factory(svc[1])() as session:
        return store.get_job(session, job_id=job_id)


@pytest.mark.parametrize("kind", PAYLOADS)
def test_a_poisoned_checkpoint_runs_nothing_and_fails_its_job_naming_it(service, tmp_path, kind):  # noqa: F811
    make_payload, refused_name = PAYLOADS[kind]
    target = tmp_path / "pwned"
    job_id = crashed_after(service, SPHERE, 3)
    poison = {"es": base64.b64encode(make_payload(target)).decode("ascii"), "pending_ask": False}
    assert rewrite_checkpoint(service, job_id, lambda state: cmaes_part(state).update(poison)) == 3

    job = resumed(service, job_id)
    assert not target.exists()
    assert job.state == "failed"
    assert job.error.startswith("checkpoint of iteration 3 cannot be loaded: "), job.error
    assert refused_name in job.error and "allow-list" in job.error, job.error
    assert job.iterations == 4  # nothing was run past the checkpoint


def test_a_checkpoint_with_a_field_out_of_shape_fails_its_job_naming_the_field(service):  # noqa: F811
    job_id = crashed_after(service, SPHERE, 2)
    rewrite_checkpoint(service, job_id, lambda state: cmaes_part(state)["es"].update(mean=[0.0, 1.0]))
    job = resumed(service, job_id)
    assert job.state == "failed"
    assert job.error.startswith("checkpoint of iteration 2 cannot be loaded: "), job.error
    assert "es.mean: must have shape (3,)" in job.error, job.error


def results(svc, job_id: int) -> dict:
    with session_factory(svc[1])() as session:
        job = store.get_job(session, job_id=job_id)
        rows = store.list_evaluations(session, job_id=job_id, limit=1000)[0]
        return {"state": job.state, "best": (job.best_value, job.best_params), "iterations": job.iterations,
                "rows": sorted((r.iteration, r.index, tuple(r.params), r.value) for r in rows)}


def test_a_checkpoint_of_the_previous_version_resumes_to_the_uninterrupted_result(service):  # noqa: F811
    """Before issue 23 a CMA-ES checkpoint held pycma's pickle: it is read as data and the job goes on exactly."""
    reference = submit(service, SPHERE)
    assert runner(service).run_next()
    job_id = crashed_after(service, SPHERE, 3)

    def to_previous_format(state):
        spec = JobSpec.model_validate(SPHERE)
        optimizer = build_optimizer(spec, build_objective(spec.objective, service[2]))
        optimizer.load_state_dict(state)
        es = optimizer.inner._es if hasattr(optimizer, "inner") else optimizer._es
        cmaes_part(state).clear()  # what optimizers/cmaes.py wrote then: base64 of pycma's pickle_dumps()
        cmaes_part(state).update(es=base64.b64encode(pickled_as_earlier_versions(es)).decode("ascii"),
                                 pending_ask=False)

    rewrite_checkpoint(service, job_id, to_previous_format)
    assert resumed(service, job_id).state == "succeeded"
    assert results(service, job_id) == results(service, reference)


def test_ask_tell_answers_409_for_a_poisoned_checkpoint(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'asktell.db'}")
    engine = prepare(settings)
    target = tmp_path / "pwned"
    spec = {"algorithm": {"name": "cmaes", "params": {"popsize": 4}}, "seed": 1,
            "objective": {"name": "external", "params": {"dimension": 3}}, "budget": {"max_iterations": 5}}
    try:
        with TestClient(create_app(settings=settings, engine=engine, registry=registry_for(settings)),
                        raise_server_exceptions=False) as client:
            job_id = client.post("/v1/jobs", json=spec).raise_for_status().json()["id"]
            trials = client.post(f"/v1/jobs/{job_id}/ask", json={"n": 10}).raise_for_status().json()["trials"]
            client.post(f"/v1/jobs/{job_id}/tell", json={"results": [
                {"trial_id": t["trial_id"], "value": float(np.sum(np.square(t["params"])))} for t in trials]}
            ).raise_for_status()
            poison = base64.b64encode(pickle.dumps(OpenFile(target))).decode("ascii")
            rewrite_checkpoint((settings, engine), job_id, lambda state: cmaes_part(state).update(es=poison))
            asktell._cache.clear()  # as a freshly started server: the optimizer comes from the checkpoint
            answer = client.post(f"/v1/jobs/{job_id}/ask", json={"n": 10})
        assert answer.status_code == 409, answer.text
        detail = answer.json()["detail"]
        assert f"job {job_id}: checkpoint of iteration 0 cannot be loaded: " in detail and "io.open" in detail
        assert not target.exists()
    finally:
        asktell._cache.clear()
        engine.dispose()


# -- every optimizer's state is data, and only data is loaded -------------------------------------
DIM = 4


def trajectory_optimizer(name: str):
    baseline = {"vpg": {"baseline": "mlp"}, "ppo": {"minibatch_size": 4}}.get(name, {"baseline": "linear"})
    return optimizers.make(name, 6, None, 0, policy=GaussianMLP(2, 2, ()), batch_timesteps=12,
                           value_hidden_sizes=(3,), **baseline)


class FakeTrajectory:
    def __init__(self, rng, steps=6):
        self.observations = rng.standard_normal((steps, 2))
        self.actions = rng.standard_normal((steps, 2))
        self.rewards = rng.standard_normal(steps)
        self.terminated = np.zeros(steps, dtype=bool)
        self.final_observation = rng.standard_normal(2)
        self.complete = True


def optimizer_in_a_pending_ask(name: str):
    """An optimizer of ``name`` after two iterations and a third ask: every part of its state is filled."""
    if optimizers.kind(name) == optimizers.TRAJECTORY:
        opt, rng = trajectory_optimizer(name), np.random.default_rng(0)
        for _ in range(2):
            opt.tell(opt.ask(), [FakeTrajectory(rng), FakeTrajectory(rng)])
        opt.ask()
        return opt, lambda: trajectory_optimizer(name)
    f = BenchmarkFunction("sphere", DIM, shift=0.5)
    opt = optimizers.make(name, DIM, np.ones(DIM), seed=1)
    for _ in range(2):
        X = opt.ask()
        opt.tell(X, [f.evaluate(x, 0).value for x in X])
    opt.ask()
    return opt, lambda: optimizers.make(name, DIM, np.ones(DIM), seed=1)


def assert_plain_json(value, path="state"):
    if isinstance(value, dict):
        for key, item in value.items():
            assert isinstance(key, str), f"{path}: key {key!r}"
            assert_plain_json(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            assert_plain_json(item, f"{path}[{i}]")
    else:
        assert value is None or type(value) in (bool, int, float, str), f"{path}: {type(value).__name__}"
        assert not isinstance(value, float) or np.isfinite(value), f"{path}: {value}"


@pytest.mark.parametrize("name", optimizers.names())
def test_every_state_is_plain_json(name):
    opt, _ = optimizer_in_a_pending_ask(name)
    state = opt.state_dict()
    assert_plain_json(state)
    assert jsonable(state) == state == json.loads(json.dumps(state, allow_nan=False))


def positions(value, path=""):
    """``(path, container, key)`` of every value in a state: each field, and the first item of each list."""
    items = value.items() if isinstance(value, dict) else list(enumerate(value))[:1] if isinstance(value, list) else []
    for key, item in items:
        here = f"{path}.{key}" if isinstance(key, str) else f"{path}[{key}]"
        yield here.lstrip("."), value, key
        yield from positions(item, here)


JUNK = ("x", {"__reduce__": ["os.system", ["touch pwned"]]}, [[1.5]], -1)


@pytest.mark.parametrize("name", optimizers.names())
def test_a_malformed_state_is_refused_by_a_value_error_naming_its_field(name):
    """Each field replaced by junk, in turn: the load succeeds, or raises ValueError naming a field (or junk's part)."""
    opt, fresh = optimizer_in_a_pending_ask(name)
    state = json.loads(json.dumps(opt.state_dict()))
    fields = {path for path, _, _ in positions(state)}
    refused = 0
    for path, _, key in list(positions(state)):
        for junk in JUNK:
            mutated = copy.deepcopy(state)
            container = next(c for p, c, _ in positions(mutated) if p == path)
            container[key] = junk
            try:
                fresh().load_state_dict(mutated)
            except ValueError as exc:
                refused += 1
                named = str(exc).split(":")[0]
                assert named in fields or named.startswith(path), f"{path} = {junk!r}: {exc}"
    assert refused >= len(fields)
    with pytest.raises(CheckpointError, match="^state: must be an object"):
        fresh().load_state_dict("gASVAAAA")


def test_non_finite_and_extreme_floats_survive_the_round_trip_bit_for_bit():
    values = np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324, np.finfo(float).max, 0.1 + 0.2])
    data = json.loads(json.dumps(jsonable(array_data(values)), allow_nan=False))
    assert data[:3] == ["nan", "inf", "-inf"]
    assert load_array(data, "x", (7,)).tobytes() == values.tobytes()
    assert [load_float(json.loads(json.dumps(float_data(v))), "x") for v in values[1:]] == list(values[1:])
    with pytest.raises(CheckpointError, match="^x: must be a number array of shape \\(7,\\), found 'nan!' in it"):
        load_array(["nan!", *data[1:]], "x", (7,))
    with pytest.raises(CheckpointError, match="^x: must be a number array of shape \\(2, 2\\), got shape \\(1, 2\\)"):
        load_array([[1, 2]], "x", (2, 2))
    with pytest.raises(CheckpointError, match="^x: must be a number array, found True in it"):
        load_array([1.0, True], "x")


# -- the unpickler of earlier states --------------------------------------------------------------
def unpickled(obj):
    return LegacyUnpickler(io.BytesIO(pickle.dumps(obj))).load()


def test_the_legacy_unpickler_refuses_other_names_and_calls_of_allowed_ones():
    with pytest.raises(pickle.UnpicklingError, match="^builtins.eval$"):
        unpickled(eval)
    with pytest.raises(pickle.UnpicklingError, match="calls cma.evolution_strategy.CMAEvolutionStrategy"):
        unpickled(CallsTheStrategy())
    with pytest.raises(pickle.UnpicklingError, match="dtype 'O8'"):
        unpickled(np.array([None, 1], dtype=object))
    record = unpickled(cma.utilities.utils.BlancClass())  # allowed: a record of it, no pycma code run
    assert type(record).__name__ == "BlancClass" and record.state == {}


def test_the_legacy_unpickler_builds_plain_arrays_and_leaves_numpys_dtypes_alone():
    out = unpickled([np.arange(6.0).reshape(2, 3), np.arange(3), np.float64(0.25), np.dtype(">f8")])
    np.testing.assert_array_equal(out[0], np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(out[1], np.arange(3))
    assert type(out[2]) is np.float64 and out[2] == 0.25
    assert out[3].byteorder == ">" and np.dtype("f8").byteorder == "="  # the BUILD set a copy's state


class CallsTheStrategy:
    def __reduce__(self):
        return cma.CMAEvolutionStrategy, ([0.0, 0.0], 1.0)
