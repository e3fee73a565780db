"""The ``polsearch`` command line as a user runs it, against a real server.

The module migrates a fresh SQLite database with the installed ``polsearch db
upgrade`` script and starts ``polsearch serve`` (random free port, an API
token) as subprocesses, so ``db upgrade`` and ``serve`` are exercised as well
(the command line does not care which database is behind the API; the
migrations on both are tests/test_service_db.py's). The commands under test
run in this process through ``main([...])`` (``tests.service_helpers.run_cli``:
exit code, stdout, stderr, a clean environment), but for a few that run the
installed console script as a real subprocess: a job submitted and followed
with ``--wait``, a one-line user error, and the Ray backends.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from polsearch.service.cli.progress_bar import ProgressBar
from tests.conftest import ROOT, TEST_PLUGINS, free_port, make_database
from tests.service_helpers import run_cli

_SCRIPT = Path(sys.executable).with_name("polsearch")  # the installed console script
POLSEARCH = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "polsearch.service.cli.main"]
TOKEN = "cli-test-token"
SPHERE_JOB = {
    "name": "cli-sphere",
    "algorithm": {"name": "cmaes", "params": {"popsize": 6, "sigma0": 1.0}},
    "objective": {"name": "sphere", "params": {"dimension": 3}},
    "pegasus": {"scenarios": 1, "validation": 1},
    "budget": {"max_evaluations": 120},
    "seed": 3,
}


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLSEARCH_")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def database_url(tmp_path_factory: pytest.TempPathFactory):
    """SQLite only: what the command line does is the same whichever database the server has."""
    with make_database("sqlite", tmp_path_factory.mktemp("sqlite")) as url:
        yield url


@pytest.fixture(scope="module")
def server(database_url: str, tmp_path_factory: pytest.TempPathFactory):
    """``polsearch db upgrade``, then ``polsearch serve`` on a free port with an API token; yields the URL."""
    tmp = tmp_path_factory.mktemp("cli-server")
    env = _env(POLSEARCH_DATABASE_URL=database_url, POLSEARCH_API_TOKEN=TOKEN, POLSEARCH_AUTO_MIGRATE="false",
               POLSEARCH_POLL_S="1", POLSEARCH_PLUGINS=TEST_PLUGINS, PYTHONPATH=str(ROOT))
    upgraded = subprocess.run([*POLSEARCH, "db", "upgrade"], cwd=tmp, env=env, capture_output=True, text=True,
                              timeout=60)
    assert upgraded.returncode == 0, upgraded.stderr
    assert "up to date" in upgraded.stderr
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(tmp / "serve.log", "wb")
    proc = subprocess.Popen([*POLSEARCH, "serve", "--port", str(port), "--workers", "2"],
                            cwd=tmp, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90  # as tests/conftest.py's servers: a start on a loaded machine
        while True:
            if proc.poll() is not None:
                pytest.fail(f"polsearch serve exited {proc.returncode}:\n{(tmp / 'serve.log').read_text()}")
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"polsearch serve did not answer in 90 s:\n{(tmp / 'serve.log').read_text()}")
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def polsearch(*args: str, url: str | None = None, token: str | None = TOKEN, timeout: float = 60,
              subprocess_: bool = False) -> subprocess.CompletedProcess:
    """Run the CLI in this process (``main([...])``), or with ``subprocess_`` the installed script as a subprocess;
    ``url`` becomes ``--url``, ``token`` is ``POLSEARCH_API_TOKEN`` (no other ``POLSEARCH_*`` setting either way)."""
    extra = {"POLSEARCH_API_TOKEN": token} if token else {}
    argv = [*(["--url", url] if url else []), *args]
    if not subprocess_:
        return run_cli(argv, env=_env(**extra), cwd=ROOT)
    return subprocess.run([*POLSEARCH, *argv], cwd=ROOT, env=_env(**extra), capture_output=True, text=True,
                          timeout=timeout)


def _write(tmp_path: Path, spec: dict, name: str = "job.json") -> str:
    path = tmp_path / name
    path.write_text(json.dumps(spec, indent=2))
    return str(path)


def _assert_one_line_error(result: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    assert result.returncode == code, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_submit_wait_shows_progress_and_prints_best(server: str, tmp_path: Path) -> None:
    """The installed console script, as a user runs it: a real process writing to real pipes."""
    result = polsearch("submit", _write(tmp_path, SPHERE_JOB), "--wait", "--poll-s", "0.2", url=server,
                       subprocess_=True)
    assert result.returncode == 0, result.stderr
    best = json.loads(result.stdout)
    assert len(best["params"]) == 3
    assert best["value"] <= 0 and best["value"] > -27  # -sphere, better than the start x0 = (3, 3, 3)
    bar_lines = [line for line in result.stderr.splitlines() if "evals" in line]
    assert bar_lines, result.stderr
    assert "/120" in bar_lines[-1] and "succeeded" in bar_lines[-1]
    assert f"{best['value']:.4g}" in bar_lines[-1]

    job_id = result.stderr.split("submitted job ", 1)[1].split(";", 1)[0]
    shown = polsearch("best", job_id, url=server)
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout) == best


def test_submit_jobs_show_cancel(server: str, tmp_path: Path) -> None:
    # 0.2 s per evaluation: the job is still running when it is cancelled, whatever the machine's speed
    long_job = dict(SPHERE_JOB, name="cli-long", objective={"name": "slow-sphere", "params": {"delay_s": 0.2}},
                    budget={"max_iterations": 100_000})
    submitted = polsearch("submit", _write(tmp_path, long_job), url=server)
    assert submitted.returncode == 0, submitted.stderr
    job_id = submitted.stdout.strip()
    assert job_id

    listed = polsearch("jobs", url=server)
    assert listed.returncode == 0, listed.stderr
    header, *rows = listed.stdout.splitlines()
    assert header.split()[:3] == ["ID", "NAME", "STATE"]
    assert any(row.split()[:2] == [job_id, "cli-long"] for row in rows), listed.stdout

    shown = polsearch("show", job_id, url=server)
    assert shown.returncode == 0, shown.stderr
    job = json.loads(shown.stdout)
    assert str(job["id"]) == job_id and job["spec"]["name"] == "cli-long"

    deadline = time.monotonic() + 30  # the serve process's runner claims the job and lists it as its own
    while True:
        workers = polsearch("workers", url=server)
        assert workers.returncode == 0, workers.stderr
        header, *rows = workers.stdout.splitlines()
        assert header.split() == ["HOST", "PID", "BACKEND", "POOL", "JOBS", "LAST", "HEARTBEAT"]
        assert [row.split()[2:4] for row in rows] == [["local", "2"]], workers.stdout
        if job_id in rows[0].split()[4].split(","):
            break
        assert time.monotonic() < deadline, f"job {job_id} not held by the runner:\n{workers.stdout}"
        time.sleep(0.05)

    cancelled = polsearch("cancel", job_id, url=server)
    assert cancelled.returncode == 0, cancelled.stderr
    assert cancelled.stdout.startswith(f"job {job_id}: cancel")
    deadline = time.monotonic() + 30
    while json.loads(polsearch("show", job_id, url=server).stdout)["state"] != "cancelled":
        assert time.monotonic() < deadline, "job not cancelled within 30 s"
        time.sleep(0.05)
    only_cancelled = polsearch("jobs", "--state", "cancelled", url=server)
    assert [row.split()[0] for row in only_cancelled.stdout.splitlines()[1:]] == [job_id]


@pytest.mark.parametrize("content, needles", [
    ('{"name": "x",\n  "seed": 0,,\n}', ("job.json", "invalid JSON", "line 2, column 13")),
    ("[1, 2]", ("job.json", "must be a JSON object", "list")),
])
def test_bad_job_file_is_one_line_exit_2(tmp_path: Path, content: str, needles: tuple) -> None:
    path = tmp_path / "job.json"
    path.write_text(content)
    for command in ("submit", "run"):
        _assert_one_line_error(polsearch(command, str(path)), 2, *needles)


@pytest.mark.parametrize("subprocess_", [False, True], ids=["in-process", "subprocess"])
def test_missing_job_file_is_one_line_exit_2(tmp_path: Path, subprocess_: bool) -> None:
    """In this process, and from the installed script: exit code 2 and one line on stderr, no traceback."""
    _assert_one_line_error(polsearch("submit", str(tmp_path / "nope.json"), subprocess_=subprocess_), 2,
                           "cannot read", "nope.json", "No such file")


def test_server_rejection_names_the_field(server: str, tmp_path: Path) -> None:
    bad = dict(SPHERE_JOB, algorithm={"name": "cmaess", "params": {}})
    line = _assert_one_line_error(polsearch("submit", _write(tmp_path, bad), url=server), 2, "cmaess")
    assert "algorithm" in line and "cmaes" in line
    _assert_one_line_error(polsearch("show", "987654", url=server), 2, "404")


def test_mutating_request_without_token_says_how_to_fix(server: str, tmp_path: Path) -> None:
    _assert_one_line_error(polsearch("submit", _write(tmp_path, SPHERE_JOB), url=server, token=None),
                           2, "401", "POLSEARCH_API_TOKEN")


def test_unreachable_server_message() -> None:
    url = f"http://127.0.0.1:{free_port()}"
    for args in (("jobs",), ("show", "1")):
        _assert_one_line_error(polsearch(*args, url=url), 1,
                               f"cannot reach polsearch at {url}", "polsearch serve")


def test_run_example_in_process() -> None:
    result = polsearch("run", "examples/sphere-cmaes.json", "--workers", "2", timeout=120)
    assert result.returncode == 0, result.stderr
    best = json.loads(result.stdout)
    spec = json.loads((ROOT / "examples" / "sphere-cmaes.json").read_text())
    assert len(best["params"]) == spec["objective"]["params"]["dimension"]
    assert best["value"] > -1e-3  # CMA-ES solves the sphere within the example's budget
    assert "succeeded" in result.stderr.strip().splitlines()[-1]


def test_worker_option_errors_are_one_line() -> None:
    _assert_one_line_error(polsearch("worker", "--ray-address", "auto"), 2, "--ray-address needs --backend ray")
    try:
        import ray  # noqa: F401
    except ImportError:
        _assert_one_line_error(polsearch("worker", "--backend", "ray"), 2, "ray", "polsearch[ray]")


@pytest.mark.parametrize("env, needles", [
    ({"POLSEARCH_HEARTBEAT_S": "60", "POLSEARCH_LEASE_S": "10"}, ("POLSEARCH_HEARTBEAT_S (60 s)", "POLSEARCH_LEASE_S")),
    ({"POLSEARCH_HEARTBEAT_S": "5", "POLSEARCH_LEASE_S": "5"}, ("POLSEARCH_HEARTBEAT_S", "POLSEARCH_LEASE_S (5 s)")),
    ({"POLSEARCH_MIN_EVALUATIONS_BEFORE_FAILING": "50", "POLSEARCH_MAX_EVALUATIONS": "20"},
     ("POLSEARCH_MIN_EVALUATIONS_BEFORE_FAILING (50)", "POLSEARCH_MAX_EVALUATIONS (20)")),
    ({"POLSEARCH_LEASE_S": "-1"}, ("POLSEARCH_LEASE_S: Input should be greater than 0",)),
    ({"POLSEARCH_TRIAL_LEASE_S": "1e12"}, ("POLSEARCH_TRIAL_LEASE_S",)),
])
@pytest.mark.parametrize("command", ["serve", "worker"])
def test_settings_that_contradict_each_other_are_refused_at_start_in_one_line(command, env, needles, monkeypatch,
                                                                                capsys) -> None:
    from polsearch.service import launch
    from polsearch.service.cli.main import main
    from polsearch.service.config import Settings, get_settings

    for name in [n for n in os.environ if n.startswith("POLSEARCH_")]:
        monkeypatch.delenv(name)
    for name, value in env.items():
        monkeypatch.setenv(name, value)

    def started(*_args, **_kwargs):
        raise AssertionError(f"polsearch {command} started with {env}")

    monkeypatch.setattr(launch, "prepare", started)  # refused settings never reach the database
    get_settings.cache_clear()
    try:
        assert main([command]) == 2
    finally:
        get_settings.cache_clear()
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("polsearch: error: "), lines
    assert "Value error" not in lines[0] and "Traceback" not in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    with pytest.raises(ValueError):
        Settings(**{name.removeprefix("POLSEARCH_").lower(): value for name, value in env.items()})
    monkeypatch.undo()
    Settings(heartbeat_s=9.9, lease_s=10, min_evaluations_before_failing=20, max_evaluations=20)  # consistent


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("terminal", [True, False])
def test_progress_bar_redraws_one_line_on_a_terminal_and_writes_lines_to_a_pipe(terminal) -> None:
    stream = _Terminal() if terminal else io.StringIO()
    with ProgressBar({"max_evaluations": 100}, stream=stream) as bar:
        bar.update({"iterations": 1, "evaluations": 10, "fraction": 0.1}, -5.0, "running")
        bar.update({"iterations": 5, "evaluations": 50, "fraction": 0.5}, -0.25, "running")
        bar.update({"iterations": 10, "evaluations": 100, "fraction": 1.0}, -0.125, "succeeded")
    text = stream.getvalue()
    if terminal:  # one line, drawn again after each carriage return
        assert text.count("\n") == 1 and text.endswith("\n") and text.startswith("\r") and text.count("\r") >= 2
        first, last = text.split("\r")[1], text.rsplit("\r", 1)[1]
    else:  # a line per redraw, no carriage returns
        assert "\r" not in text and text.endswith("\n")
        first, last = text.splitlines()[0], text.splitlines()[-1]
    assert "iter 1 | evals 10/100 | best -5 | running" in first and " 10%" in first
    assert "iter 10 | evals 100/100 | best -0.125 | succeeded" in last and "100%" in last


@pytest.mark.xdist_group("ray")  # a Ray of its own: one Ray on the machine at a time (parallel runs)
@pytest.mark.parametrize("workers", [None, "1"])
def test_serve_with_the_ray_backend_starts_runs_a_hover_job_and_evaluates(tmp_path, workers) -> None:
    pytest.importorskip("ray")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = _env(POLSEARCH_DATABASE_URL=f"sqlite:///{tmp_path / 'ray.db'}", POLSEARCH_AUTO_MIGRATE="true",
               POLSEARCH_POLL_S="1", PYTHONPATH=str(ROOT), RAY_ADDRESS="")
    log = open(tmp_path / "serve.log", "wb")
    command = [*POLSEARCH, "serve", "--port", str(port), "--backend", "ray", *(["--workers", workers] if workers else [])]
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()[-3000:]
            assert time.monotonic() < deadline, (tmp_path / "serve.log").read_text()[-3000:]
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        hover = {"name": "ray-hover", "algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 0.05}},
                 "objective": {"name": "helicopter-hover", "params": {"duration_s": 1.0}},
                 "pegasus": {"scenarios": 2, "validation": 1}, "budget": {"max_iterations": 2}, "seed": 1}
        job = polsearch("submit", _write(tmp_path, hover, "hover.json"), "--wait", url=url, token=None, timeout=240)
        assert job.returncode == 0, job.stderr + (tmp_path / "serve.log").read_text()[-3000:]
        scored = httpx.post(f"{url}/v1/evaluate", timeout=60,
                            json={"objective": hover["objective"], "params": json.loads(job.stdout)["params"],
                                  "scenarios": [3]})
        assert scored.status_code == 200 and scored.json()["value"] is not None, scored.text
        workers_listed = httpx.get(f"{url}/v1/workers", timeout=30).json()["items"]
        assert [w["backend"] for w in workers_listed] == ["ray"]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


@pytest.mark.xdist_group("ray")  # `ray stop --force` below ends every Ray of the machine
def test_worker_with_the_ray_backend_on_an_existing_cluster_runs_a_hover_job(tmp_path) -> None:
    pytest.importorskip("ray")
    ray_cli = Path(sys.executable).with_name("ray")
    head_port = free_port()
    address = f"127.0.0.1:{head_port}"
    ray_env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT)}
    started = subprocess.run([str(ray_cli), "start", "--head", "--port", str(head_port), "--num-cpus", "2",
                              "--include-dashboard", "false", "--disable-usage-stats"],
                             env=ray_env, capture_output=True, text=True, timeout=180)
    assert started.returncode == 0, started.stdout[-2000:] + started.stderr[-2000:]
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = _env(POLSEARCH_DATABASE_URL=f"sqlite:///{tmp_path / 'ray.db'}", POLSEARCH_AUTO_MIGRATE="true",
               POLSEARCH_POLL_S="1", PYTHONPATH=str(ROOT))
    processes = []
    try:
        for command in (["serve", "--port", str(port), "--no-runner"],
                        ["worker", "--backend", "ray", "--ray-address", address]):
            processes.append(subprocess.Popen([*POLSEARCH, *command], cwd=tmp_path, env=env,
                                              stdout=open(tmp_path / f"{command[0]}.log", "wb"),
                                              stderr=subprocess.STDOUT))
        deadline = time.monotonic() + 120
        while True:
            assert all(p.poll() is None for p in processes), (tmp_path / "worker.log").read_text()[-3000:]
            assert time.monotonic() < deadline, (tmp_path / "worker.log").read_text()[-3000:]
            try:
                listed = httpx.get(f"{url}/v1/workers", timeout=2).json()["items"]
                if [w["backend"] for w in listed] == ["ray"]:
                    break
            except (httpx.HTTPError, ValueError, KeyError):
                pass
            time.sleep(0.5)
        hover = {"name": "ray-worker-hover", "algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 0.05}},
                 "objective": {"name": "helicopter-hover", "params": {"duration_s": 1.0}},
                 "pegasus": {"scenarios": 2}, "budget": {"max_iterations": 2}, "seed": 1}
        job = polsearch("submit", _write(tmp_path, hover, "hover.json"), "--wait", url=url, token=None, timeout=240)
        assert job.returncode == 0, job.stderr + (tmp_path / "worker.log").read_text()[-3000:]
        assert listed[0]["workers"] == 2  # the cluster's CPUs, one actor each
    finally:
        for process in processes:
            process.send_signal(signal.SIGINT)
        for process in processes:
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
        subprocess.run([str(ray_cli), "stop", "--force"], env=ray_env, capture_output=True, timeout=120)
