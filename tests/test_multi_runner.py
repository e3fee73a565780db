"""Many runners, one database: ``polsearch worker`` processes sharing a queue, leases, takeover, /v1/workers.

Every runner here is a real ``polsearch worker`` subprocess (one pool process
each) and the API a real ``polsearch serve --no-runner``. A lost machine is
played by a worker whose host name is changed in its own process: the other
runners cannot see its process, so only the expiry of its lease frees its job,
as for a runner on another machine.
"""

from __future__ import annotations

import random
import re
import signal
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from polsearch.service.storage import store
from polsearch.service.storage.db import SQLITE_BUSY_TIMEOUT_MS, upgrade
from polsearch.service.spec import JobSpec
from tests.conftest import LiveServer, ServiceProcess, free_port, make_database
from tests.service_helpers import all_pages, curve_without_timing, migrated_sessions, wait_for

LEASE_S = 3.0
# a poll of 0.1 s: the takeover test measures how soon after the lease a job is taken (docs/workers.md)
RUNNER_ENV = {"POLSEARCH_LEASE_S": str(LEASE_S), "POLSEARCH_HEARTBEAT_S": "1", "POLSEARCH_POLL_S": "0.1"}
ITERATIONS = 10
POPSIZE = 6
SPEC = {
    "name": "multi-runner",
    "algorithm": {"name": "cmaes", "params": {"popsize": POPSIZE, "sigma0": 0.8}},
    "objective": {"name": "slow-sphere", "params": {"dimension": 5, "delay_s": 0.02}},
    "pegasus": {"scenarios": 2, "validation": 2, "resample": True},
    "budget": {"max_iterations": ITERATIONS},
    "seed": 23,
}
OTHER_HOST = "machine-a"
# the takeover test's job: slow enough (about 1 s an iteration) that starting the second
# worker and seeing it heartbeat, seconds on a loaded machine, ends well before the job does
SLOW_SPEC = {**SPEC, "objective": {"name": "slow-sphere", "params": {"dimension": 5, "delay_s": 0.08}}}


class ApiServer(LiveServer):
    """``polsearch serve --no-runner``: the API only; the workers run the jobs."""

    def __init__(self, database_url: str, tmp: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        code = ("from polsearch.service.cli.main import main; "
                f"raise SystemExit(main(['serve', '--no-runner', '--port', '{self.port}']))")
        ServiceProcess.__init__(self, code, database_url, tmp / f"api-{self.port}.log", RUNNER_ENV)
        self._wait_ready()


def start_cli_worker(database_url: str, tmp: Path, name: str, host: str | None = None,
                     sigint_ignored: bool = False) -> ServiceProcess:
    """``polsearch worker --workers 1``; with ``host``, it believes it runs on that machine; with
    ``sigint_ignored``, it starts with SIGINT ignored, as a shell script's ``polsearch worker &`` does."""
    fake_host = f"import socket; socket.gethostname = lambda: {host!r}; " if host else ""
    ignore = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); " if sigint_ignored else ""
    code = (f"{fake_host}{ignore}from polsearch.service.cli.main import main; "
            "raise SystemExit(main(['worker', '--workers', '1']))")
    return ServiceProcess(code, database_url, tmp / f"worker-{name}.log", RUNNER_ENV)


def live_workers(client: httpx.Client) -> dict[int, dict]:
    """``GET /v1/workers`` by process id."""
    return {w["pid"]: w for w in client.get("/v1/workers").raise_for_status().json()["items"]}


def wait_until(condition, what: str, timeout_s: float = 60.0, *logs: ServiceProcess):
    """Poll ``condition()`` until it returns something truthy; fail with ``what`` and the logs on timeout."""
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not within {timeout_s} s\n" + "\n".join(p.log() for p in logs))
        time.sleep(0.05)
    return value


def evaluation_rows(client: httpx.Client, job_id: int) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in all_pages(client, f"/v1/jobs/{job_id}/evaluations")]


def stop_all(*processes: ServiceProcess) -> None:
    for process in processes:
        process.stop()


def test_two_workers_run_each_queued_job_once_and_are_listed(tmp_path):
    with make_database("postgresql", tmp_path) as url:
        upgrade(url)
        api = ApiServer(url, tmp_path)
        workers = [start_cli_worker(url, tmp_path, name) for name in ("one", "two")]
        try:
            with httpx.Client(base_url=api.url, timeout=30) as client:
                pids = {w.process.pid for w in workers}
                listed = wait_until(lambda: (lw := live_workers(client)) and set(lw) == pids and lw,
                                    "both workers listed", 60, api, *workers)
                for worker in listed.values():
                    assert worker["backend"] == "local" and worker["workers"] == 1 and worker["jobs"] == []
                    assert worker["id"].split(":")[1] == str(worker["pid"])

                spec = {**SPEC, "budget": {"max_iterations": 4}}
                ids = [client.post("/v1/jobs", json={**spec, "seed": s}).raise_for_status().json()["id"]
                       for s in range(4)]
                holders: dict[int, set[str]] = {job_id: set() for job_id in ids}
                while True:  # while they run: who holds which job, as the job and the workers list show it
                    jobs = {j: client.get(f"/v1/jobs/{j}").json() for j in ids}
                    for job_id, job in jobs.items():
                        if job["state"] == "running" and job["runner"]:
                            holders[job_id].add(job["runner"])
                    for worker in live_workers(client).values():
                        for job_id in worker["jobs"]:
                            holders[job_id].add(worker["id"])
                    if all(j["state"] in ("succeeded", "failed", "cancelled") for j in jobs.values()):
                        break
                    time.sleep(0.05)

                assert [j["state"] for j in jobs.values()] == ["succeeded"] * 4
                assert all(j["runner"] is None for j in jobs.values())  # a finished job is held by no one
                worker_ids = {w["id"] for w in listed.values()}
                # Who took each job, from the runners' own logs (a short job may run between two polls above).
                took: dict[int, list[str]] = {job_id: [] for job_id in ids}
                for worker in workers:
                    for runner_id, job_id in re.findall(r"runner (\S+) took job (\d+)\n", worker.log()):
                        took[int(job_id)].append(runner_id)
                for job_id in ids:  # each job claimed exactly once over both workers, and seen held by that one only
                    assert len(took[job_id]) == 1 and set(took[job_id]) <= worker_ids, took
                    assert holders[job_id] <= set(took[job_id]), (holders, took)
                    rows = evaluation_rows(client, job_id)
                    assert sorted((r["iteration"], r["index"]) for r in rows) == [
                        (i, j) for i in range(4) for j in range(POPSIZE)]
                    assert [r["index"] for r in all_pages(client, f"/v1/jobs/{job_id}/iterations")] == list(range(4))
                assert {t[0] for t in took.values()} == worker_ids, "both workers should have run jobs"

            stop_all(*workers)  # a graceful exit leaves the list at once
            with httpx.Client(base_url=api.url, timeout=30) as client:
                assert live_workers(client) == {}, "\n".join(w.log() for w in workers)
        finally:
            stop_all(*workers, api)
        assert all(w.process.returncode == 0 for w in workers)


def test_sigint_stops_a_worker_started_with_sigint_ignored(tmp_path):
    with make_database("sqlite", tmp_path) as url, migrated_sessions(url) as sessions:
        worker = start_cli_worker(url, tmp_path, "background", sigint_ignored=True)
        try:
            def listed():
                with sessions() as session:
                    return [r for r, _ in store.live_runners(session, lease_s=LEASE_S)]
            wait_until(listed, "the worker listed", 60, worker)
            worker.process.send_signal(signal.SIGINT)
            assert worker.process.wait(timeout=20) == 0, worker.log()
            assert listed() == [] and "stopped" in worker.log()
        finally:
            worker.stop()


def test_kill_minus_nine_of_a_worker_the_other_takes_over_after_the_lease(tmp_path):
    # at most half-way: on a loaded machine the kill must still come while the job runs
    kill_after = random.Random().randint(1, ITERATIONS // 2 - 1)
    print(f"killing the holder after iteration {kill_after}")
    with make_database("postgresql", tmp_path) as url, migrated_sessions(url) as sessions:
        api = ApiServer(url, tmp_path)
        lost = start_cli_worker(url, tmp_path, "lost", host=OTHER_HOST)
        survivor = None
        try:
            with httpx.Client(base_url=api.url, timeout=30) as client:
                wait_until(lambda: lost.process.pid in live_workers(client), "the first worker listed", 60, api, lost)
                job_id = client.post("/v1/jobs", json=SLOW_SPEC).raise_for_status().json()["id"]
                job = wait_for(client, job_id, until=lambda j: j["state"] == "running")
                lost_id = job["runner"]
                assert lost_id.startswith(f"{OTHER_HOST}:{lost.process.pid}:")
                survivor = start_cli_worker(url, tmp_path, "survivor")
                listed = wait_until(lambda: (lw := live_workers(client)) and len(lw) == 2 and lw,
                                    "both workers listed", 60, api, lost, survivor)
                assert listed[lost.process.pid]["host"] == OTHER_HOST and listed[lost.process.pid]["jobs"] == [job_id]
                assert listed[survivor.process.pid]["jobs"] == []
                before = listed[survivor.process.pid]["last_heartbeat"]
                wait_until(lambda: live_workers(client)[survivor.process.pid]["last_heartbeat"] != before,
                           "a second heartbeat of the survivor", 10)

                wait_for(client, job_id, until=lambda j: j["progress"]["iterations"] >= kill_after)
                lost.kill()
                killed_at = time.monotonic()
                with sessions() as session:
                    held = store.get_job(session, job_id=job_id)
                    assert held.state == "running" and held.runner_id == lost_id, f"killed too late: {held.state}"
                    assert held.iterations < ITERATIONS, "killed too late"
                    lease_left = (held.lease_expires_at - store.db_now(session)).total_seconds()
                assert 0 < lease_left <= LEASE_S

                taken = wait_for(client, job_id, timeout_s=LEASE_S + 10, until=lambda j: j["runner"] != lost_id)
                waited = time.monotonic() - killed_at
                print(f"lease left at the kill {lease_left:.2f} s, taken over after {waited:.2f} s")
                assert waited >= lease_left - 0.2, "the lease of the killed runner was not respected"
                assert waited <= lease_left + 3.0
                survivor_id = live_workers(client)[survivor.process.pid]["id"]
                assert taken["runner"] in (survivor_id, None)  # None: it already finished

                wait_until(lambda: lost.process.pid not in live_workers(client), "the dead worker dropped",
                           LEASE_S + 5)
                resumed = wait_for(client, job_id, timeout_s=120)
                assert resumed["state"] == "succeeded", resumed["error"]
                assert f"took job {job_id}\n" in survivor.log()

                reference = wait_for(client, client.post("/v1/jobs", json=SLOW_SPEC).raise_for_status().json()["id"],
                                     timeout_s=120)
                assert reference["state"] == "succeeded", reference["error"]
                assert resumed["best"] == reference["best"]
                assert resumed["progress"]["evaluations"] == ITERATIONS * POPSIZE
                assert curve_without_timing(all_pages(client, f"/v1/jobs/{job_id}/iterations")) == \
                    curve_without_timing(all_pages(client, f"/v1/jobs/{reference['id']}/iterations"))
                assert evaluation_rows(client, job_id) == evaluation_rows(client, reference["id"])
        finally:
            stop_all(*(p for p in (survivor, lost, api) if p is not None))


def test_a_runner_whose_lease_was_taken_over_cannot_write(tmp_path):
    """A runner that was cut off (paused, partitioned) and comes back finds its job gone and writes nothing."""
    with make_database("postgresql", tmp_path) as url, migrated_sessions(url) as sessions:
        with sessions() as session:
            job_id = store.create_job(session, name="fenced", spec={}).id
            assert store.claim_job(session, runner_id="a:1:x", lease_s=0.2).id == job_id
            assert store.claim_job(session, runner_id="b:2:y", lease_s=60) is None  # a's lease holds
        time.sleep(0.3)
        with sessions() as session:
            assert store.claim_job(session, runner_id="b:2:y", lease_s=60).id == job_id
            assert not store.renew_lease(session, job_id=job_id, runner_id="a:1:x", lease_s=60)
            assert record_first_iteration(session, job_id, "a:1:x") is None
            assert not store.finish_job(session, job_id=job_id, runner_id="a:1:x", state="succeeded")
            job = store.get_job(session, job_id=job_id)
            assert (job.state, job.runner_id, job.iterations) == ("running", "b:2:y", 0)
            # the holder's write tells it about a cancel request, so that it starts no further iteration
            store.cancel_job(session, job_id=job_id)
            assert record_first_iteration(session, job_id, "b:2:y") == store.RecordedIteration(cancel_requested=True)


def record_first_iteration(session, job_id: int, runner_id: str) -> store.RecordedIteration | None:
    """``store.record_iteration`` of an empty iteration 0 by ``runner_id``."""
    return store.record_iteration(
        session, job_id=job_id, runner_id=runner_id, iteration={"index": 0, "evaluations": 0, "timesteps": 0,
                                                                "wall_s": 0.0, "stats": {}},
        evaluations=[], optimizer_state={}, objective_state={}, job_updates={"iterations": 1}, keep_checkpoints=2,
        lease_s=60)


def test_on_sqlite_the_ownership_check_holds_the_write_lock_until_the_commit(tmp_path):
    """Between a runner's check that it still holds its job and its commit, no other runner can take the job."""
    url = f"sqlite:///{tmp_path / 'locks.db'}"
    with migrated_sessions(url) as sessions:
        with sessions() as session:
            job_id = store.create_job(session, name="locked", spec={}).id
            store.claim_job(session, runner_id="a:1:x", lease_s=0.01)
        time.sleep(0.05)  # a's lease has run out, but a is in the middle of writing an iteration
        with sessions() as holder, sessions() as other:
            assert store._owned_job(holder, job_id=job_id, runner_id="a:1:x") is not None  # as record_iteration does
            other.execute(text("PRAGMA busy_timeout=200"))
            with pytest.raises(OperationalError, match="locked"):
                store.claim_job(other, runner_id="b:2:y", lease_s=60)
            other.rollback()
            holder.commit()
            other.execute(text(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}"))
            assert store.claim_job(other, runner_id="b:2:y", lease_s=60).id == job_id  # after a's commit


def test_two_workers_on_one_sqlite_file_run_each_job_once(tmp_path):
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    with migrated_sessions(url) as sessions:
        spec = JobSpec.model_validate({**SPEC, "budget": {"max_iterations": 3}})
        with sessions() as session:
            ids = [store.create_job(session, name=f"sqlite-{s}", spec={**spec.model_dump(mode="json"), "seed": s}).id
                   for s in range(6)]
        workers = [start_cli_worker(url, tmp_path, name) for name in ("one", "two")]
        try:
            def finished():
                with sessions() as session:
                    return all(store.get_job(session, job_id=j).state == "succeeded" for j in ids)
            wait_until(finished, "all jobs succeeded", 120, *workers)
            with sessions() as session:
                for job_id in ids:
                    rows = store.list_evaluations(session, job_id=job_id, limit=1000)[0]
                    expected = [(i, j) for i in range(3) for j in range(POPSIZE)]
                    assert sorted((r.iteration, r.index) for r in rows) == expected
                    assert [r.index for r in store.list_iterations(session, job_id=job_id)[0]] == [0, 1, 2]
        finally:
            stop_all(*workers)
    logs = [w.log() for w in workers]
    for job_id in ids:
        assert sum(f"took job {job_id}\n" in log for log in logs) == 1
    assert all("took job" in log for log in logs), "both workers should have run jobs"
    for log in logs:  # no lock error, no lost claim, no failed write in either worker
        assert "Traceback" not in log and "locked" not in log, log
