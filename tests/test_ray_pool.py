"""RayPool on a local Ray instance: same values as LocalPool, failures become outcomes, actors replaced.

One module-scoped pool of two actors, made through ``make_pool``, in a
local Ray instance of three CPUs (Ray start-up is most of this module's run
time): the third CPU holds the small pools of the tests that need one more.
A pool that starts Ray itself (and stops it) runs in a subprocess (slow).
Also at the job level: a hover job on Ray equals the local-pool result, and
a job survives an actor killed mid-iteration. Skipped when Ray is not
installed, except under ``CI``, where a missing Ray fails.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

try:
    import ray
except ImportError:
    if os.environ.get("CI"):
        pytest.fail("ray is not installed but CI is set: install the 'ray' extra", pytrace=False)
    pytest.skip("ray is not installed (pip install polsearch[ray])", allow_module_level=True)

from polsearch.service.storage import store
from polsearch.service.config import Settings
from polsearch.service.storage.db import prepare, session_factory
from polsearch.service.engine.tasks import EvaluationTask, evaluate_task
from polsearch.service.pools import LocalPool
from polsearch.service.pools import make_pool, service_pool
from polsearch.service.pools.ray import RAY_MISSING, RayPool
from polsearch.service.engine.runner import JobRunner
from polsearch.service.launch import registry_for
from polsearch.service.api.schemas import evaluation_public, iteration_public, job_public
from polsearch.service.spec import JobSpec, build
from polsearch.simulators.benchmarks import BenchmarkFunction
from polsearch.simulators.rollout import evaluate
from tests import pool_tasks
from tests.conftest import TEST_PLUGINS

pytestmark = pytest.mark.xdist_group("ray")  # one Ray on the machine at a time (parallel runs)
ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 5.0  # above the 3 s long task of the work-stealing test, with room for a loaded machine


@pytest.fixture(scope="module")
def pool():
    """Two actors in a local Ray instance with one CPU to spare."""
    assert not ray.is_initialized(), "another test left Ray running"
    ray.init(address="local", num_cpus=3, include_dashboard=False, log_to_driver=False,
             object_store_memory=100 * 2**20)
    try:
        with make_pool("ray", 2, timeout_s=TIMEOUT_S) as shared:
            assert isinstance(shared, RayPool) and shared.size == 2
            yield shared
        assert ray.is_initialized(), "a pool that joined a running Ray must leave it running"
    finally:
        ray.shutdown()


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """True once ``pid`` no longer exists (or is a zombie), waiting up to ``within_s``."""
    deadline = time.perf_counter() + within_s
    while time.perf_counter() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as stat:
                if stat.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def _settle(pool: RayPool) -> None:
    """Run short batches until every actor has answered (a replacement's pid is known after its first ping)."""
    for _ in range(50):
        if None not in pool.pids:
            return
        pool.map(pool_tasks.sleep_then_return, [0.1] * pool.size)
    raise AssertionError(f"actors did not settle: {pool.pids}")


def _hover_tasks() -> list[EvaluationTask]:
    from polsearch.simulators.hover_objective import HelicopterHover

    objective = HelicopterHover(duration_s=2)
    rng = np.random.default_rng(7)
    thetas = [objective.x0 * (1 + 0.1 * rng.standard_normal(objective.dimension)) for _ in range(3)]
    return [EvaluationTask(objective, tuple(float(v) for v in theta), (11, 12)) for theta in thetas]


def test_same_values_as_local_pool(pool):
    """On actors of their own, without the module's 5 s limit: a fresh actor's first task imports the service's
    task modules (and a hover task JSBSim), which on a loaded machine took longer than that (CI, twice)."""
    benchmark = BenchmarkFunction("rastrigin", dimension=6, noise=0.5)
    rng = np.random.default_rng(3)
    bench_args = [(benchmark, rng.normal(size=6), [seed, seed + 1]) for seed in range(8)]
    hover = _hover_tasks()
    with LocalPool(2) as local:
        expected_bench = local.starmap(evaluate, bench_args)
        expected_hover = local.map(evaluate_task, hover)
    with RayPool(2, cpus_per_worker=0.5, timeout_s=300) as patient:  # both on the module's spare CPU
        got_bench = patient.starmap(evaluate, bench_args)
        got_hover = patient.map(evaluate_task, hover)
        patient_pids = set(patient.pids)
    for expected, got in ((expected_bench, got_bench), (expected_hover, got_hover)):
        assert all(o.ok for o in expected + got), [o.error for o in expected + got if not o.ok]
        assert [o.value for o in got] == [o.value for o in expected]  # ScenarioResult lists, exact floats
    assert {o.pid for o in got_bench + got_hover} <= patient_pids
    steps = [r.steps for o in got_hover for r in o.value]
    assert steps == [240] * 6 and len({r.value for o in got_hover for r in o.value}) == 6


HOVER_JOB = {"algorithm": {"name": "cmaes", "params": {"popsize": 6, "sigma0": 0.1}},
             "objective": {"name": "helicopter-hover", "params": {"duration_s": 2, "turbulence": "moderate"}},
             "pegasus": {"scenarios": 2, "validation": 1}, "budget": {"max_iterations": 3}, "seed": 5}
SLOW_JOB = {"algorithm": {"name": "cmaes", "params": {"popsize": 5}},
            "objective": {"name": "slow-sphere", "params": {"dimension": 3, "delay_s": 0.4}},
            "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_iterations": 3}, "seed": 1}


@pytest.fixture
def service(tmp_path):
    """Settings, engine and objective registry of a runner on a fresh SQLite database."""
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'runner.db'}", plugins=TEST_PLUGINS)
    engine = prepare(settings)
    yield settings, engine, registry_for(settings)
    engine.dispose()


def _run_job(service, spec: dict, pool, on_iteration=None) -> dict:
    """Submit ``spec``, run it to the end on ``pool``; the job, its curve and evaluations without wall times."""
    settings, engine, registry = service
    parsed = JobSpec.model_validate(spec)
    build(parsed, registry, settings)
    sessions = session_factory(engine)
    with sessions() as session:
        job_id = store.create_job(session, name=parsed.display_name, spec=parsed.model_dump(mode="json")).id
    assert JobRunner(settings=settings, engine=engine, pool=pool, registry=registry,
                     on_iteration=on_iteration).run_next()
    with sessions() as session:
        job = job_public(store.get_job(session, job_id=job_id)).model_dump()
        curve = [iteration_public(r).model_dump(exclude={"wall_s"})
                 for r in store.list_iterations(session, job_id=job_id)[0]]
        rows = [evaluation_public(r).model_dump(exclude={"wall_s"})
                for r in store.list_evaluations(session, job_id=job_id, limit=10**6)[0]]
    return {"state": job["state"], "best": job["best"], "curve": curve, "evaluations": rows}


def test_hover_job_on_ray_equals_the_local_pool_result(pool, service):
    """On actors of their own, without the module's 5 s limit: a loaded machine's hover episode can take longer."""
    with LocalPool(2) as local:
        expected = _run_job(service, HOVER_JOB, local)
    with RayPool(2, cpus_per_worker=0.5, timeout_s=300) as patient:  # both on the module's spare CPU
        got = _run_job(service, HOVER_JOB, patient)
    assert expected["state"] == "succeeded" and len(expected["curve"]) == 3
    assert got == expected


def test_job_survives_an_actor_killed_mid_iteration(pool, service):
    _settle(pool)
    victim_pid = pool.pids[0]
    killers = []

    def kill_during_the_next_iteration(progress):
        if progress["iteration"]["index"] == 0:  # iteration 1 starts now: 3 rounds of 0.4 s on 2 actors
            killers.append(threading.Timer(0.6, ray.kill, args=(pool.actors[0],)))
            killers[0].start()

    result = _run_job(service, SLOW_JOB, pool, kill_during_the_next_iteration)
    killers[0].join()
    assert result["state"] == "succeeded" and len(result["curve"]) == 3
    errors = [row["error"] for row in result["evaluations"] if row["status"] == "failed"]
    errors += [it["stats"]["incumbent_error"] for it in result["curve"] if "incumbent_error" in it["stats"]]
    assert len(errors) == 1 and errors[0].startswith("worker process died (Ray "), errors
    assert all(row["status"] != "failed" for row in result["evaluations"] if row["iteration"] != 1)
    assert victim_pid not in pool.pids


def test_order_and_work_stealing(pool):
    outcomes = pool.map(pool_tasks.square, range(20))
    assert [o.value for o in outcomes] == [x * x for x in range(20)]
    outcomes = pool.map(pool_tasks.sleep_and_clock, [3.0] + [0.1] * 8)
    assert all(o.ok for o in outcomes)
    assert len({o.pid for o in outcomes[1:]}) == 1 and outcomes[1].pid != outcomes[0].pid
    long_end = outcomes[0].value[1]
    assert max(o.value[1] for o in outcomes[1:]) < long_end, "work stealing failed: a short task waited"


def _short_calls(count: int) -> list[tuple]:
    return [(pool_tasks.square, x) for x in range(count)]


def test_a_deep_queue_of_short_tasks_shares_calls_and_each_task_keeps_its_outcome(pool):
    pool.starmap(pool_tasks.call, _short_calls(8))  # this kind of task is timed now: short
    items = _short_calls(40)
    items[7], items[23] = (pool_tasks.raise_value_error, "bad theta"), (pool_tasks.return_unpicklable, 0)
    before = pool.calls
    got = pool.starmap(pool_tasks.call, items)
    assert pool.calls - before <= len(items) / 4  # about queued / actors per call while the queue is deep
    with LocalPool(1) as local:
        expected = local.starmap(pool_tasks.call, items)
    assert [(o.ok, o.value, o.error) for o in got] == [(o.ok, o.value, o.error) for o in expected]
    assert not got[7].ok and not got[23].ok and sum(o.ok for o in got) == 38
    assert pool.map(pool_tasks.sleep_then_return, [0.1])[0].ok  # a new kind starts one task per call


def test_a_task_that_kills_its_actor_in_a_shared_call_fails_alone(pool):
    pool.starmap(pool_tasks.call, _short_calls(8))
    items = _short_calls(12)
    items[1] = (pool_tasks.exit_process, 3)
    before = pool.calls
    outcomes = pool.starmap(pool_tasks.call, items)
    assert not outcomes[1].ok and outcomes[1].error.startswith("worker process died (Ray "), outcomes[1]
    assert [o.value for i, o in enumerate(outcomes) if i != 1] == [x * x for x in range(12) if x != 1]
    # shared calls first (fewer than 12), then the failed call's tasks one per call (3 deaths: the shared
    # call, the task alone, and its one retry of an unexplained death)
    assert pool.calls - before < len(items) + 3
    assert all(o.ok for o in pool.map(pool_tasks.square, range(4)))


def test_a_hung_task_in_a_shared_call_times_out_alone(pool):
    """On actors of their own with a 1 s limit: a call of n tasks may take n s, then its tasks run alone."""
    with RayPool(2, cpus_per_worker=0.5, timeout_s=1.0) as quick:  # both on the module's spare CPU
        quick.starmap(pool_tasks.call, _short_calls(8))
        items = _short_calls(12)
        items[2], items[9] = (pool_tasks.sleep_then_return, 30.0), (pool_tasks.sleep_then_return, 1.5)
        before = quick.calls
        outcomes = quick.starmap(pool_tasks.call, items)
        assert quick.calls - before < len(items)
    for index in (2, 9):  # hung, and over the limit inside a call that came back in time: the same outcome
        assert not outcomes[index].ok and outcomes[index].error == "timed out after 1 s", outcomes[index]
        assert outcomes[index].wall_s >= 1.0
    assert [o.value for i, o in enumerate(outcomes) if i not in (2, 9)] == \
        [x * x for x in range(12) if x not in (2, 9)]


def test_exception_and_unpicklable_as_in_the_local_pools(pool):
    items = [(pool_tasks.raise_value_error, "bad theta"), (pool_tasks.return_unpicklable, 0),
             (pool_tasks.square, 4)]
    with LocalPool(1) as local:
        expected = local.starmap(pool_tasks.call, items)
    got = pool.starmap(pool_tasks.call, items)
    assert [(o.ok, o.error) for o in got] == [(o.ok, o.error) for o in expected]
    assert got[0].error.startswith("ValueError: bad theta (at ")
    assert got[2].value == 16
    unpicklable_task = pool.map(pool_tasks.square, [lambda: 0])[0]
    assert not unpicklable_task.ok and unpicklable_task.error.startswith("task could not be pickled: ")


def test_timeout_kills_and_replaces_the_actor(pool):
    before = pool.pids
    outcomes = pool.map(pool_tasks.sleep_then_return, [30.0, 0.1, 0.1])
    assert not outcomes[0].ok and outcomes[0].error == f"timed out after {TIMEOUT_S:g} s"
    assert outcomes[0].wall_s >= TIMEOUT_S and outcomes[0].pid in before
    assert [o.value for o in outcomes[1:]] == [0.1, 0.1]
    assert _gone(outcomes[0].pid)
    after = pool.map(pool_tasks.pid_of_worker, range(6))
    assert all(o.ok for o in after) and outcomes[0].pid not in {o.value for o in after}
    assert len(set(pool.pids)) == 2 and outcomes[0].pid not in pool.pids


def test_dying_tasks_fail_and_the_batch_goes_on(pool):
    items = [(pool_tasks.exit_process, 3), (pool_tasks.square, 2), (pool_tasks.segfault, 0),
             (pool_tasks.square, 3), (pool_tasks.kill_self, 0), (pool_tasks.square, 5)]
    outcomes = pool.starmap(pool_tasks.call, items)
    for index in (0, 2, 4):
        assert not outcomes[index].ok and outcomes[index].error.startswith("worker process died (Ray "), \
            outcomes[index]
    assert [outcomes[i].value for i in (1, 3, 5)] == [4, 9, 25]
    dead = {outcomes[i].pid for i in (0, 2, 4)}
    assert len(dead) == 3 and not dead & set(pool.pids)
    assert all(o.ok for o in pool.map(pool_tasks.square, range(4)))


def test_actor_killed_from_outside_mid_task(pool):
    """``ray.kill`` of an actor running a task: that task fails, the other finishes, the actor is replaced."""
    _settle(pool)
    victim, victim_pid = pool.actors[0], pool.pids[0]
    killer = threading.Timer(0.5, ray.kill, args=(victim,))
    killer.start()
    outcomes = pool.map(pool_tasks.sleep_then_return, [2.0, 2.0])
    killer.join()
    (failed,) = [o for o in outcomes if not o.ok]
    (finished,) = [o for o in outcomes if o.ok]
    assert failed.pid == victim_pid and failed.error.startswith("worker process died (Ray ")
    assert "ray.kill" in failed.error and 0.3 < failed.wall_s < 1.9
    assert finished.value == 2.0 and finished.pid != victim_pid
    assert victim_pid not in pool.pids
    assert [o.value for o in pool.map(pool_tasks.square, range(4))] == [0, 1, 4, 9]


def test_actor_killed_while_idle_costs_no_task(pool):
    """A SIGKILL between batches (the OOM killer, say) is found by the ping before the batch."""
    _settle(pool)
    victim_pid = pool.pids[1]
    os.kill(victim_pid, signal.SIGKILL)
    assert _gone(victim_pid)
    outcomes = pool.starmap(pool_tasks.call, [(pool_tasks.sleep_then_return, 0.3)] * 3
                            + [(pool_tasks.pid_of_worker, 0)])
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    assert victim_pid not in {o.pid for o in outcomes} | {outcomes[-1].value}
    assert victim_pid not in pool.pids  # its failed ping came back during the batch


def test_close_during_map_from_another_thread(pool):
    small = RayPool(2, cpus_per_worker=0.5)  # both actors on the one spare CPU
    assert small.size == 2 and None not in small.pids
    closer = threading.Timer(0.5, small.close)
    closer.start()
    start = time.perf_counter()
    outcomes = small.map(pool_tasks.sleep_then_return, [10.0, 10.0, 10.0])
    closer.join()
    assert time.perf_counter() - start < 5.0
    assert [o.error for o in outcomes] == ["pool was closed"] * 3
    with pytest.raises(RuntimeError, match="pool is closed"):
        small.map(pool_tasks.square, [1])
    assert all(_gone(pid) for pid in small.pids)


PLUGIN = "import os\n\n\ndef where(_):\n    return os.path.dirname(__file__)\n"

SHIPPED = """
import sys
from pathlib import Path
import ray
from polsearch.service.pools.ray import RayPool
package = Path(sys.argv[1])
sys.path.insert(0, str(package.parent))
from polsearch_ray_plugin import where
with RayPool(1, runtime_env={"py_modules": [str(package)]}) as pool:
    (outcome,) = pool.map(where, [0])
print(outcome.ok, outcome.value, ray.is_initialized())
"""


@pytest.mark.slow
def test_runtime_env_ships_a_plugin_package(pool, tmp_path, monkeypatch):
    """A package the workers cannot import reaches them through ``runtime_env={"py_modules": [...]}``.

    The shipping pool starts (and on close stops) its own Ray, in a subprocess
    (about 15 s): Ray uploads local directories only for the runtime
    environment given to ``ray.init``.
    """
    package = tmp_path / "polsearch_ray_plugin"
    package.mkdir()
    (package / "__init__.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    from polsearch_ray_plugin import where

    with RayPool(1) as plain:
        (missing,) = plain.map(where, [0])
    assert not missing.ok and "No module named 'polsearch_ray_plugin'" in missing.error

    env = {**os.environ, "RAY_ADDRESS": ""}
    result = subprocess.run([sys.executable, "-c", SHIPPED, str(package)], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    ok, where_it_ran, still_initialized = result.stdout.split()
    assert ok == "True" and Path(where_it_ran).name == "polsearch_ray_plugin"
    assert Path(where_it_ran) != package  # Ray's unpacked copy on the node
    assert still_initialized == "False", "the pool that started Ray must shut it down"


def test_make_pool_backends():
    with make_pool("local", 1, timeout_s=5.0) as local:
        assert isinstance(local, LocalPool) and local.size == 1
    with pytest.raises(ValueError, match="backend must be one of 'local', 'ray', got 'dask'"):
        make_pool("dask", 1)
    with pytest.raises(ValueError, match="ray_address needs backend 'ray'"):
        make_pool("local", 1, ray_address="auto")
    with pytest.raises(ValueError, match="ray_runtime_env needs backend 'ray'"):
        make_pool("local", 1, ray_runtime_env={"env_vars": {}})
    with pytest.raises(ValueError, match="ray_tasks_per_call needs backend 'ray'"):
        make_pool("local", 1, ray_tasks_per_call=4)


def test_the_runtime_env_setting_reaches_the_ray_workers_only(pool):
    settings = Settings(ray_runtime_env={"env_vars": {"POLSEARCH_TEST_MARK": "shipped"}}, eval_timeout_s=TIMEOUT_S)
    with service_pool(settings.model_copy(update={"ray_tasks_per_call": 3}), "ray", 1) as shipped:
        assert shipped.tasks_per_call == 3
        (outcome,) = shipped.map(pool_tasks.environment_variable, ["POLSEARCH_TEST_MARK"])
    assert outcome.ok and outcome.value == "shipped"
    (plain,) = pool.map(pool_tasks.environment_variable, ["POLSEARCH_TEST_MARK"])
    assert plain.ok and plain.value is None
    with service_pool(settings, "local", 1) as local:  # a Ray setting does not stop a local pool
        assert isinstance(local, LocalPool) and local.size == 1


@pytest.mark.parametrize("kwargs, field", [({"workers": 0}, "workers"), ({"timeout_s": -1.0}, "timeout_s"),
                                           ({"address": ""}, "address"), ({"runtime_env": ["x"]}, "runtime_env"),
                                           ({"start_timeout_s": 0}, "start_timeout_s"),
                                           ({"tasks_per_call": 0}, "tasks_per_call"),
                                           ({"cpus_per_worker": 0}, "cpus_per_worker"),
                                           ({"cpus_per_worker": 1.5}, "cpus_per_worker")])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RayPool(**kwargs)


def test_without_ray_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ImportError, match=r"pip install polsearch\[ray\]") as info:
        RayPool(1)
    assert str(info.value) == RAY_MISSING
    with pytest.raises(ValueError, match=r"backend 'ray': the ray backend needs `pip install polsearch\[ray\]`"):
        make_pool("ray", 1)


def test_nothing_else_imports_ray_at_module_level():
    code = "import sys, service.pools, service.pools.ray, service.engine.runner, service.cli.main; print('ray' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"
