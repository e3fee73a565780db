"""Jobs on a multi-node Ray cluster (``ray.cluster_utils.Cluster``: several raylets on this machine).

Two jobs run at once on four actors spread over two nodes; one node is
removed mid-run. The tasks its actors had are not the tasks' fault: they run
again on the remaining node, so both jobs end with the rows and best they
have alone on the local pool. Skipped when Ray is not installed, except
under ``CI``.
"""

from __future__ import annotations

import contextlib
import os
import time

import pytest

try:
    import ray
    from ray.cluster_utils import Cluster
except ImportError:
    if os.environ.get("CI"):
        pytest.fail("ray is not installed but CI is set: install the 'ray' extra", pytrace=False)
    pytest.skip("ray is not installed (pip install polsearch[ray])", allow_module_level=True)

from polsearch.service.pools import LocalPool
from polsearch.service.pools.ray import RayPool
from tests.test_concurrent_jobs import RunnerThread, job_states, solo, wait_until
from tests.test_service_runner import results, service, submit  # noqa: F401 - the fixture

pytestmark = pytest.mark.xdist_group("ray")  # one Ray on the machine at a time (parallel runs)
NODE = {"num_cpus": 2, "object_store_memory": 80 * 2**20}
SPEC = {"algorithm": {"name": "cmaes", "params": {"popsize": 8, "sigma0": 0.5}},
        "objective": {"name": "slow-sphere", "params": {"dimension": 3, "delay_s": 0.06}},
        "pegasus": {"scenarios": 2, "validation": 1}, "budget": {"max_iterations": 4}}


@contextlib.contextmanager
def ray_cluster(nodes: int):
    """A head node and ``nodes - 1`` more, two CPUs each, with this process connected as the driver."""
    assert not ray.is_initialized(), "another test left Ray running"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    cluster = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False})
    try:
        for _ in range(nodes - 1):
            cluster.add_node(**NODE)
        ray.init(address=cluster.address, log_to_driver=False)
        cluster.wait_for_nodes()
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.fixture
def cluster():
    with ray_cluster(2) as nodes:
        yield nodes


@pytest.fixture
def four_nodes():
    with ray_cluster(4) as nodes:
        yield nodes


def test_jobs_across_two_nodes_finish_with_their_undisturbed_results_when_one_node_leaves(cluster, service):
    specs = [{**SPEC, "seed": 5}, {**SPEC, "seed": 6}]
    with LocalPool(2) as local:
        expected = [solo(service, spec, local) for spec in specs]
    ids = [submit(service, spec) for spec in specs]
    with RayPool(4, timeout_s=60) as pool:
        head = ray.get_runtime_context().get_node_id()
        assert len(set(pool.node_ids)) == 2, "the actors should spread over both nodes"
        with RunnerThread(service, pool) as running:
            wait_until(lambda: {job for job, *_ in running.ends} == set(ids), "an iteration of both jobs")
            cluster.remove_node(cluster.list_all_nodes()[1])
            assert set(job_states(service, ids).values()) == {"running"}
            left = [4 - 1 - max(i for job, i, *_ in running.ends if job == job_id) for job_id in ids]
            wait_until(lambda: set(job_states(service, ids).values()) == {"succeeded"}, "both jobs done", 120)
        assert sum(left) >= 2, "the node left too late to test anything"
        assert {node for node in pool.node_ids if node is not None} == {head}
    assert [results(service, job_id) for job_id in ids] == expected


@pytest.mark.parametrize("first_kill_s", [0.0, 0.15])
def test_nodes_killed_without_grace_at_random_moments_change_no_jobs_result(four_nodes, service, first_kill_s):
    """Issue 32: two of the four nodes die hard (``allow_graceful=False``) while their actors run tasks, the
    second at a random moment after the first; the cluster may report the actors dead before the nodes.
    Every job ends with the rows and best it has alone on the local pool."""
    import random

    specs = [{**SPEC, "seed": seed, "budget": {"max_iterations": 8}} for seed in (11, 12, 13)]
    with LocalPool(2) as local:
        expected = [solo(service, spec, local) for spec in specs]
    ids = [submit(service, spec) for spec in specs]
    with RayPool(8, timeout_s=60) as pool:
        head = ray.get_runtime_context().get_node_id()
        assert len(set(pool.node_ids)) == 4, "the actors should spread over the four nodes"
        with RunnerThread(service, pool) as running:
            wait_until(lambda: {job for job, *_ in running.ends} == set(ids), "an iteration of every job")
            victims = [node for node in four_nodes.list_all_nodes() if node is not four_nodes.head_node][:2]
            time.sleep(first_kill_s)
            four_nodes.remove_node(victims[0], allow_graceful=False)
            time.sleep(random.Random().uniform(0.05, 0.4))
            four_nodes.remove_node(victims[1], allow_graceful=False)
            assert set(job_states(service, ids).values()) == {"running"}, "the kills came too late"
            wait_until(lambda: set(job_states(service, ids).values()) == {"succeeded"}, "every job done", 180)
        assert head in set(pool.node_ids)
    assert [results(service, job_id) for job_id in ids] == expected
