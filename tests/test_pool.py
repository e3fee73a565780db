"""LocalPool and SerialPool: order, parallelism, failures become outcomes, clean shutdown."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from polsearch.service.pools import LocalPool, SerialPool, TaskOutcome, WorkerPool
from tests import pool_tasks


@pytest.fixture(scope="module")
def pool():
    """Two workers shared by the tests that leave the pool healthy (starting costs ~0.1 s each)."""
    with LocalPool(2, timeout_s=3.0) as shared:
        yield shared


def _alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _children() -> list[int]:
    """Process ids whose parent is this process (zombies included)."""
    me, found = os.getpid(), []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    fields = stat.read().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == me:
                found.append(int(entry))
    return found


def test_map_preserves_order_and_reports_outcomes(pool):
    outcomes = pool.map(pool_tasks.square, range(20))
    assert [o.value for o in outcomes] == [x * x for x in range(20)]
    assert all(o.ok and o.error is None and o.wall_s >= 0 for o in outcomes)
    assert {o.pid for o in outcomes} <= set(pool.pids)


def test_empty_batch(pool):
    assert pool.map(pool_tasks.square, []) == []


def _ran_at_once(outcomes) -> bool:
    """Whether the run times of pool_tasks.sleep_and_clock outcomes all overlap."""
    return max(o.value[0] for o in outcomes) < min(o.value[1] for o in outcomes)


def test_two_workers_run_two_tasks_at_once(pool):
    outcomes = pool.map(pool_tasks.sleep_and_clock, [0.5, 0.5])
    assert all(o.ok for o in outcomes)
    assert len({o.pid for o in outcomes}) == 2
    assert _ran_at_once(outcomes), "the tasks ran one after the other"


def test_slow_task_does_not_block_the_others(pool):
    # One 1.5 s task and eight 0.1 s tasks: the short ones all go to the other worker and all
    # finish while the long one runs (a fixed split of four and four would queue some behind it).
    outcomes = pool.map(pool_tasks.sleep_and_clock, [1.5] + [0.1] * 8)
    assert all(o.ok for o in outcomes)
    assert len({o.pid for o in outcomes[1:]}) == 1 and outcomes[1].pid != outcomes[0].pid
    long_end = outcomes[0].value[1]
    assert max(o.value[1] for o in outcomes[1:]) < long_end, "work stealing failed: a short task waited"


def test_exception_becomes_failed_outcome(pool):
    before = pool.pids
    outcomes = pool.map(pool_tasks.raise_value_error, ["bad theta"])
    (outcome,) = outcomes
    assert not outcome.ok and outcome.value is None
    assert outcome.error.startswith("ValueError: bad theta (at ")
    assert "pool_tasks.py" in outcome.error and "raise_value_error" in outcome.error
    assert pool.pids == before  # an exception does not cost the worker


def test_starmap_unpacks_arguments(pool):
    outcomes = pool.starmap(divmod, [(7, 2), (9, 4)])
    assert [o.value for o in outcomes] == [(3, 1), (2, 1)]


def test_unpicklable_task_and_result_fail_alone(pool):
    outcomes = pool.map(pool_tasks.square, [2, lambda: 1, 3])
    assert [o.ok for o in outcomes] == [True, False, True]
    assert outcomes[1].error.startswith("task could not be pickled")
    (result,) = pool.map(pool_tasks.return_unpicklable, [None])
    assert not result.ok and result.error.startswith("result could not be pickled")


def test_env_cache_survives_between_map_calls(pool):
    first = pool.map(pool_tasks.cached_env, ["hover"] * 6)
    second = pool.map(pool_tasks.cached_env, ["hover"] * 6)
    pids = {o.value[0] for o in first + second}
    assert pids <= set(pool.pids)
    # Each process built the environment once and reused it in both calls.
    assert all(o.value[1] == 1 for o in first + second)


def test_timeout_kills_and_replaces_the_worker():
    with LocalPool(2, timeout_s=0.8) as local:
        old = local.pids
        start = time.perf_counter()
        outcomes = local.map(pool_tasks.sleep_then_return, [30.0, 0.1, 0.1])
        assert time.perf_counter() - start < 5.0
        assert not outcomes[0].ok and outcomes[0].error == "timed out after 0.8 s"
        assert 0.8 <= outcomes[0].wall_s < 2.5
        assert [o.ok for o in outcomes[1:]] == [True, True]
        assert not _alive(outcomes[0].pid)
        assert local.size == 2 and len(set(local.pids)) == 2
        assert outcomes[0].pid not in local.pids and len(set(old) & set(local.pids)) == 1
        # Both workers, the new one included, run tasks in parallel again: once the new one has
        # started (on a loaded machine the first batch may come before it is ready). Parallel
        # means the two tasks' run times overlap (CLOCK_MONOTONIC is system-wide on Linux).
        for _ in range(3):
            again = local.map(pool_tasks.sleep_and_clock, [0.3, 0.3])  # well inside the pool's 0.8 s timeout
            assert all(o.ok for o in again)
            if {o.pid for o in again} == set(local.pids):
                break
        assert {o.pid for o in again} == set(local.pids), "the new worker never took a task"
        assert _ran_at_once(again), "the tasks ran one after the other"


@pytest.mark.parametrize("task, expected", [
    (pool_tasks.kill_self, "worker process died (signal SIGKILL)"),
    (pool_tasks.segfault, "worker process died (signal SIGSEGV)"),
])
def test_worker_that_dies_is_replaced_and_the_batch_goes_on(task, expected):
    with LocalPool(2) as local:
        outcomes = local.starmap(pool_tasks.call, [(pool_tasks.square, 3)] * 3 + [(task, None)]
                                 + [(pool_tasks.square, 4)] * 3)
        assert outcomes[3] == TaskOutcome(False, None, expected, outcomes[3].wall_s, outcomes[3].pid)
        assert [o.value for o in outcomes[:3] + outcomes[4:]] == [9, 9, 9, 16, 16, 16]
        assert not _alive(outcomes[3].pid) and outcomes[3].pid not in local.pids
        assert local.size == 2 and all(_alive(pid) for pid in local.pids)


def test_exit_code_and_death_of_an_idle_worker():
    with LocalPool(1) as local:
        (outcome,) = local.map(pool_tasks.exit_process, [3])
        assert outcome.error == "worker process died (exit code 3)"
        # A worker killed from outside while idle is replaced before the next batch.
        os.kill(local.pids[0], 9)
        time.sleep(0.1)
        assert [o.value for o in local.map(pool_tasks.square, [5, 6])] == [25, 36]


def test_close_leaves_no_child_processes():
    local = LocalPool(2, timeout_s=5.0)
    pids = local.pids
    outcomes = local.map(pool_tasks.pid_of_worker, range(4))
    assert {o.value for o in outcomes} == set(pids)
    local.close()
    local.close()  # a second close does nothing
    assert not any(_alive(pid) for pid in pids)
    assert not set(pids) & set(_children())  # reaped, not zombies
    with pytest.raises(RuntimeError, match="closed"):
        local.map(pool_tasks.square, [1])


def test_close_kills_busy_workers_from_another_thread():
    import threading

    local = LocalPool(2)
    pids = local.pids
    result: list[list[TaskOutcome]] = []
    runner = threading.Thread(target=lambda: result.append(
        local.map(pool_tasks.sleep_then_return, [30.0, 30.0, 30.0])))
    runner.start()
    time.sleep(0.3)
    start = time.perf_counter()
    local.close()
    runner.join(timeout=5.0)
    assert not runner.is_alive() and time.perf_counter() - start < 5.0
    assert [o.error for o in result[0]] == ["pool was closed"] * 3
    assert not any(_alive(pid) for pid in pids) and not set(pids) & set(_children())


def test_startup_failure_raises_and_cleans_up():
    before = set(_children())
    with pytest.raises(RuntimeError, match="failed to start: ModuleNotFoundError"):
        LocalPool(2, preload=["no_such_module_for_polsearch"])
    assert set(_children()) <= before


@pytest.mark.parametrize("kwargs, field", [
    ({"workers": 0}, "workers"), ({"workers": 1.5}, "workers"), ({"workers": True}, "workers"),
    ({"timeout_s": 0}, "timeout_s"), ({"timeout_s": float("nan")}, "timeout_s"),
    ({"start_timeout_s": None}, "start_timeout_s"), ({"preload": "numpy"}, "preload"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        LocalPool(**kwargs)


def test_serial_pool_has_the_same_outcomes():
    with SerialPool() as serial:
        assert isinstance(serial, WorkerPool) and serial.size == 1
        good, bad = serial.map(pool_tasks.square, [3]) + serial.map(pool_tasks.raise_value_error, ["no"])
        assert good.ok and good.value == 9 and good.pid == os.getpid()
        assert not bad.ok and bad.error.startswith("ValueError: no (at ")
        assert [o.value for o in serial.starmap(divmod, [(7, 2)])] == [(3, 1)]
    with pytest.raises(RuntimeError, match="closed"):
        serial.map(pool_tasks.square, [1])


def test_runner_call_shape_with_a_real_objective(pool):
    """What the job runner sends: ``rollout.evaluate`` over (objective, theta, seeds)."""
    import numpy as np

    from polsearch.simulators.benchmarks import BenchmarkFunction
    from polsearch.simulators.rollout import evaluate

    objective = BenchmarkFunction("rosenbrock", dimension=3)
    thetas = np.random.default_rng(0).normal(size=(5, 3))
    outcomes = pool.starmap(evaluate, [(objective, theta, [0, 1]) for theta in thetas])
    assert all(o.ok for o in outcomes)
    assert [[r.value for r in o.value] for o in outcomes] == \
        [[r.value for r in evaluate(objective, theta, [0, 1])] for theta in thetas]


def test_batches_of_two_owners_share_the_workers_fairly(pool):
    """A small batch submitted behind a large one starts as soon as a worker frees, not after the large one."""
    large = pool.submit(pool_tasks.sleep_and_clock, [0.1] * 16, owner="large")
    small = pool.submit(pool_tasks.sleep_and_clock, [0.1] * 2, owner="small")
    small_ends = [o.value[1] for o in small.result()]
    large_ends = sorted(o.value[1] for o in large.result())
    assert all(o.ok for o in large.result() + small.result())
    # Fair share: the small batch's tasks go to the first two workers that free up (about 0.3 s in);
    # first come, first served would run them after all sixteen (0.8 s in).
    assert max(small_ends) < large_ends[7], (small_ends, large_ends)


def test_cancel_ends_one_batch_and_leaves_the_other(pool):
    doomed = pool.submit(pool_tasks.sleep_then_return, [30.0, 30.0, 30.0], owner="a")
    kept = pool.submit(pool_tasks.sleep_then_return, [0.2, 0.2], owner="b")
    deadline = time.perf_counter() + 10
    while pool.busy < 2:  # both workers have taken a task
        assert time.perf_counter() < deadline, "the tasks did not start"
        time.sleep(0.01)
    start = time.perf_counter()
    pool.cancel(doomed)
    assert [o.error for o in doomed.result(timeout=5)] == ["batch cancelled"] * 3
    assert time.perf_counter() - start < 1.0
    assert [o.value for o in kept.result(timeout=10)] == [0.2, 0.2]
    assert pool.size == 2 and all(_alive(pid) for pid in pool.pids if pid is not None)


def test_many_callers_submitting_at_once_each_get_every_outcome(pool):
    """Batches submitted from several threads while the dispatcher hands out the earlier ones."""
    import threading

    got: list[list[int]] = []

    def caller(base: int) -> None:
        batches = [pool.submit(pool_tasks.square, [base + k], owner=base) for k in range(50)]
        got.append([b.result(timeout=30)[0].value for b in batches])

    threads = [threading.Thread(target=caller, args=(1000 * t,)) for t in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert sorted(got) == [[(1000 * t + k) ** 2 for k in range(50)] for t in range(4)]


def test_a_worker_process_starts_without_the_settings_the_http_client_or_the_package_metadata():
    """What a spawned worker imports before its first task: none of the service's heavy modules."""
    heavy = ("pydantic", "polsearch.service.config", "importlib.metadata", "httpx", "numpy", "sqlalchemy")
    code = f"import sys, polsearch.service.pools.worker; print([m for m in {heavy!r} if m in sys.modules])"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert loaded.stdout.strip() == "[]", loaded.stdout
