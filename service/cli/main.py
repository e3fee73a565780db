"""The ``polsearch`` command line: serve, run workers, submit and inspect jobs, run one job locally.

Exit codes: 0 success; 1 runtime failure (server unreachable, job failed or
cancelled, server error); 2 bad usage or bad input (unreadable or invalid
job file, a 4xx answer from the server); 130 interrupted. User errors are
one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Sequence

from polsearch.service.cli import keys as keys_cli
from polsearch.service.cli.client import DEFAULT_URL, Client, ClientError, ServerUnreachable
from polsearch.service.cli.progress_bar import ProgressBar

BACKENDS = ("local", "ray")
JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")


class CLIError(Exception):
    """A failure to report as one line with an exit code (2: bad input, 1: runtime failure)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


# -- input ---------------------------------------------------------------------------------

def load_spec(path: str) -> dict[str, Any]:
    """Read a job spec from a JSON file; ``CLIError`` names the file and, for bad JSON, line and column."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CLIError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise CLIError(f"cannot read {path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CLIError(f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    if not isinstance(spec, dict):
        raise CLIError(f"{path}: a job spec must be a JSON object, got {type(spec).__name__}")
    return spec


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


# The budget limits `polsearch continue` can raise, with their argument types.
BUDGET_OPTIONS = {"max_evaluations": positive_int, "max_iterations": positive_int, "max_timesteps": positive_int,
                  "max_seconds": positive_float}


def _validation_message(exc: Exception) -> str:
    """One line from a ValueError, with pydantic's errors as ``field.path: reason``.

    A settings field is named by its environment variable (``POLSEARCH_LEASE_S``), and a
    validator's own message (settings that contradict each other) stands without pydantic's prefix.
    """
    errors = getattr(exc, "errors", None)
    if callable(errors):
        try:
            items = errors()
        except Exception:  # noqa: BLE001 - fall back to the plain text below
            items = None
        if items:
            parts = []
            for item in items:
                where = ".".join(str(p) for p in item.get("loc", ()))
                if where and getattr(exc, "title", None) == "Settings":
                    where = f"POLSEARCH_{where.upper()}"
                msg = str(item.get("msg", ""))
                if item.get("type") == "value_error":
                    msg = msg.removeprefix("Value error, ")
                parts.append(f"{where}: {msg}" if where else msg)
            return "; ".join(parts)
    return " ".join(str(exc).split())


# -- output --------------------------------------------------------------------------------

def print_json(value: Any) -> None:
    """Write ``value`` as indented JSON on stdout."""
    sys.stdout.write(json.dumps(value, indent=2) + "\n")
    sys.stdout.flush()


def info(message: str) -> None:
    """A human-readable status line on stderr (stdout stays machine-readable)."""
    sys.stderr.write(message + "\n")
    sys.stderr.flush()


def finish(job: dict[str, Any]) -> int:
    """Print the best parameters of a finished job; the exit code for its final state."""
    state = job.get("state")
    if state == "succeeded":
        print_json(job.get("best"))
        return 0
    if state == "failed":
        raise CLIError(f"job {job.get('id')} failed: {job.get('error') or 'no error message'}", 1)
    raise CLIError(f"job {job.get('id')} ended {state}", 1)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A fixed-width text table, columns as wide as their widest cell."""
    rows = [tuple(header), *rows]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows)


def job_table(jobs: Sequence[dict[str, Any]]) -> str:
    """A fixed-width table of jobs: id, name, state, iterations, evaluations, done, best."""
    rows = []
    for job in jobs:
        progress = job.get("progress") or {}
        fraction = progress.get("fraction")
        best = job.get("best") or {}
        rows.append((
            _cell(job.get("id")), _cell(job.get("name")), _cell(job.get("state")),
            _cell(progress.get("iterations")), _cell(progress.get("evaluations")),
            f"{100 * fraction:.0f}%" if isinstance(fraction, (int, float)) else "-",
            _cell(best.get("value")),
        ))
    return table(("ID", "NAME", "STATE", "ITER", "EVALS", "DONE", "BEST"), rows)


def worker_table(workers: Sequence[dict[str, Any]]) -> str:
    """A fixed-width table of live runners: host, pid, backend, pool size, jobs held, last heartbeat."""
    rows = [(_cell(w.get("host")), _cell(w.get("pid")), _cell(w.get("backend")), _cell(w.get("workers")),
             ",".join(str(j) for j in w.get("jobs") or []) or "-", _cell(w.get("last_heartbeat")))
            for w in workers]
    return table(("HOST", "PID", "BACKEND", "POOL", "JOBS", "LAST HEARTBEAT"), rows)


# -- commands ------------------------------------------------------------------------------

def _check_backend(backend: str) -> None:
    """Refuse the ray backend early, with the fix, when Ray is not installed."""
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise CLIError("the ray backend needs Ray: install the 'ray' extra (pip install 'polsearch[ray]')") from None


def _check_ray_address(args: argparse.Namespace) -> None:
    """Refuse ``--ray-address`` without ``--backend ray``."""
    if args.ray_address and args.backend != "ray":
        raise CLIError("--ray-address needs --backend ray")


def _run_service(call: Callable[[], Any]) -> int:
    """Run a blocking service entry point (or a database command); configuration errors become one line."""
    from sqlalchemy.exc import OperationalError

    from polsearch.service.storage.db import SchemaOutOfDate

    try:
        call()
    except NotImplementedError as exc:
        raise CLIError(str(exc) or "not available yet") from None
    except ValueError as exc:
        raise CLIError(_validation_message(exc)) from None
    except SchemaOutOfDate as exc:
        raise CLIError(str(exc), 1) from None
    except OperationalError as exc:
        reason = " ".join(str(exc.orig or exc).split())
        raise CLIError(f"cannot use the database: {reason}", 1) from None
    except KeyboardInterrupt:
        return 0
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """API + job runner + local pool, until interrupted."""
    _check_backend(args.backend)
    from polsearch.service import launch

    _check_ray_address(args)
    return _run_service(lambda: launch.serve(args.host, args.port, args.workers, args.backend,
                                             run_jobs=not args.no_runner, ray_address=args.ray_address))


def cmd_worker(args: argparse.Namespace) -> int:
    """A job runner with its pool (no API), until interrupted."""
    _check_backend(args.backend)
    _check_ray_address(args)
    from polsearch.service import launch

    return _run_service(lambda: launch.work(args.workers, args.backend, ray_address=args.ray_address))


def cmd_submit(args: argparse.Namespace) -> int:
    """Submit a job file; with --wait, follow it to the end and print its best parameters."""
    spec = load_spec(args.job)
    with Client(args.url) as client:
        job = client.submit(spec)
        job_id = job["id"]
        if not args.wait:
            info(f"submitted job {job_id} ({job.get('state')}); follow it with `polsearch show {job_id}`")
            print(job_id)
            return 0
        info(f"submitted job {job_id}; waiting for it (Ctrl-C stops waiting, not the job)")
        return _follow(client, job_id, spec.get("budget"), args.poll_s)


def _follow(client: Client, job_id: Any, budget: dict[str, Any] | None, poll_s: float) -> int:
    """Follow a job to its end with a progress bar, then print its best (130 when interrupted)."""
    try:
        with ProgressBar(budget) as bar:
            job = client.wait(job_id, poll_s=poll_s, callback=bar.update_job)
            bar.update_job(job)
    except KeyboardInterrupt:
        info(f"stopped waiting; job {job_id} keeps running (`polsearch cancel {job_id}` stops it)")
        return 130
    return finish(job)


def cmd_continue(args: argparse.Namespace) -> int:
    """Give a job that succeeded by its budget a larger one; with --wait, follow it to the end."""
    budget = {key: getattr(args, key) for key in BUDGET_OPTIONS if getattr(args, key) is not None}
    if not budget:
        raise CLIError(f"give at least one of {', '.join('--' + k.replace('_', '-') for k in BUDGET_OPTIONS)}")
    with Client(args.url) as client:
        job = client.continue_job(args.id, budget)
        if not args.wait:
            info(f"job {args.id} continues ({job.get('state')}) with budget {job.get('budget')}")
            return 0
        return _follow(client, args.id, job.get("budget"), args.poll_s)


def cmd_jobs(args: argparse.Namespace) -> int:
    """List jobs as a table."""
    with Client(args.url) as client:
        page = client.jobs(args.state, owner=args.owner, limit=args.limit, offset=args.offset)
    items = page.get("items", [])
    print(job_table(items))
    total = page.get("total")
    if isinstance(total, int) and total > len(items) + (args.offset or 0):
        info(f"showing {len(items)} of {total} jobs (use --limit and --offset for more)")
    return 0


def cmd_workers(args: argparse.Namespace) -> int:
    """List the live job runners as a table."""
    with Client(args.url) as client:
        page = client.workers()
    print(worker_table(page.get("items", [])))
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    """Print one job as JSON."""
    with Client(args.url) as client:
        print_json(client.job(args.id))
    return 0


def cmd_best(args: argparse.Namespace) -> int:
    """Print the best parameters of one job as JSON."""
    with Client(args.url) as client:
        print_json(client.best(args.id))
    return 0


def cmd_cancel(args: argparse.Namespace) -> int:
    """Ask the runner to stop a job."""
    with Client(args.url) as client:
        job = client.cancel(args.id)
    state = (job or {}).get("state", "unknown")
    if state == "cancelled":
        print(f"job {args.id}: cancelled")
    else:
        print(f"job {args.id}: cancel requested (state {state}; it stops within one iteration)")
    return 0


def cmd_ask(args: argparse.Namespace) -> int:
    """Lease trials of an external job and print them as JSON (empty list: wait for outstanding results)."""
    with Client(args.url) as client:
        print_json(client.ask(args.id, args.n, lease_s=args.lease_s))
    return 0


def cmd_tell(args: argparse.Namespace) -> int:
    """Report one trial's value (or, with --error, its failure)."""
    if (args.value is None) == (args.error is None):
        raise CLIError("give either VALUE or --error MSG")
    result: dict[str, Any] = {"trial_id": args.trial}
    if args.error is not None:
        result["error"] = args.error
    else:
        result["value"] = args.value
    with Client(args.url) as client:
        print_json(client.tell(args.id, [result]))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Save a job's learning curve (or its hover flight), or a study's curves and profile, as an image."""
    from polsearch.service.cli.plotting import PlotError, plot_job, plot_study

    if (args.id is None) == (args.study is None):
        raise CLIError("give a job ID or --study ID")
    if args.study is not None and args.replay is not None:
        raise CLIError("--replay is for a job, not a study")
    try:
        out = (plot_study(args.url, args.study, args.output) if args.study is not None
               else plot_job(args.url, args.id, args.output, replay_seed=args.replay))
    except PlotError as exc:
        raise CLIError(str(exc)) from None
    info(f"wrote {out}")
    return 0


def _interval(values: Any) -> str:
    return "-" if not values else f"[{values[0]:.4g}, {values[1]:.4g}]"


def results_tables(results: dict[str, Any]) -> str:
    """A study's results as two text tables: the arms, then every pair of arms."""
    target = results.get("target")
    arm_rows = [(arm["name"], _cell(arm["n"]), _cell(arm["mean"]), _interval(arm["mean_interval"]),
                 _cell(arm["iqm"]), _interval(arm["iqm_interval"]),
                 "-" if target is None else f"{arm['reached_target']}/{len(arm['runs'])}",
                 _cell(arm["evaluations_to_target_median"])) for arm in results["arms"]]
    arms = table(("ARM", "N", "MEAN", "95% CI", "IQM", "95% CI", "REACHED", "EVALS TO TARGET"), arm_rows)
    pair_rows = [(f"{p['a']} - {p['b']}", _cell(p["seeds"]), _cell(p["mean_difference"]),
                  _interval(p["difference_interval"]), _cell(p["wins"]), _cell(p["probability_of_improvement"]),
                  _interval(p["probability_interval"])) for p in results["pairs"]]
    pairs = table(("PAIR", "SEEDS", "MEAN DIFF", "95% CI", "WINS", "P(A > B)", "95% CI"), pair_rows)
    level = f"final {results['compared_on']} values, {results['bootstrap']['resamples']} bootstrap resamples"
    return f"{arms}\n\n{pairs}\n({level}; target {_cell(target)})"


def cmd_study(args: argparse.Namespace) -> int:
    """Submit a study file; with --wait, follow it to the end and print its results table."""
    spec = load_spec(args.study)
    with Client(args.url) as client:
        study = client.create_study(spec)
        study_id = study["id"]
        if not args.wait:
            info(f"submitted study {study_id} ({len(study['jobs'])} jobs); follow it with `polsearch study-results "
                 f"{study_id}`")
            print(study_id)
            return 0
        info(f"submitted study {study_id} ({len(study['jobs'])} jobs); waiting for it (Ctrl-C stops waiting)")
        try:
            study = client.wait_study(study_id, poll_s=args.poll_s, callback=lambda s: info(
                f"  {s['state']}: {s['progress']['states']}, {100 * (s['progress']['fraction'] or 0):.0f}% done"))
        except KeyboardInterrupt:
            info(f"\nstopped waiting; study {study_id} keeps running")
            return 130
        print(results_tables(client.study_results(study_id)))
    return 0 if study["state"] == "succeeded" else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    """Start a sweep file; with --wait, follow it to the end and print its leaderboard."""
    spec = load_spec(args.sweep)
    with Client(args.url) as client:
        sweep = client.sweep(spec)
        sweep_id = sweep["id"]
        if not args.wait:
            info(f"started sweep {sweep_id}; follow it with `polsearch sweep-results {sweep_id}`")
            print(sweep_id)
            return 0
        info(f"started sweep {sweep_id}; waiting for it (Ctrl-C stops waiting)")
        try:
            sweep = client.wait_sweep(sweep_id, poll_s=args.poll_s, callback=lambda s: info(
                f"  {s['state']}: {s['progress']['started']}/{s['progress']['configurations']} configurations "
                f"started, judged per rung {s['progress']['judged']}"))
        except KeyboardInterrupt:
            info(f"\nstopped waiting; sweep {sweep_id} keeps running")
            return 130
        print(leaderboard_table(client.sweep_results(sweep_id)))
    return 0 if sweep["state"] == "succeeded" else 1


def cmd_sweep_results(args: argparse.Namespace) -> int:
    """Print a sweep's leaderboard (so far), or with --json the whole results document."""
    with Client(args.url) as client:
        results = client.sweep_results(args.id)
    if args.json:
        print_json(results)
    else:
        print(leaderboard_table(results))
    return 0


def leaderboard_table(results: dict[str, Any], rows: int = 10) -> str:
    """The first ``rows`` of a sweep's leaderboard as text: rank, configuration, rung budget, mean, interval."""
    lines = [f"sweep {results['sweep_id']} ({results['state']}), compared on {results['measured_on']}",
             f"{'rank':>4}  {'config':>6}  {'budget':>10}  {'mean':>12}  {'95% interval':>25}  settings"]
    for rank, row in enumerate(results["leaderboard"][:rows], 1):
        mean = "failed" if row["mean"] is None else f"{row['mean']:.6g}"
        interval = "" if row["interval"] is None else f"[{row['interval'][0]:.6g}, {row['interval'][1]:.6g}]"
        settings = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in row["values"].items())
        lines.append(f"{rank:>4}  {row['config']:>6}  {row['budget']:>10}  {mean:>12}  {interval:>25}  {settings}")
    return "\n".join(lines)


def cmd_study_results(args: argparse.Namespace) -> int:
    """Print a study's results table (so far), or with --json the whole results document."""
    with Client(args.url) as client:
        results = client.study_results(args.id)
    if args.json:
        print_json(results)
    else:
        print(results_tables(results))
    return 0


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r} (use --error for a failure)")
    return value


def cmd_run(args: argparse.Namespace) -> int:
    """Run one job in this process (no server, no database) with a progress bar."""
    spec = load_spec(args.job)
    from polsearch.service import launch

    bar = ProgressBar(spec.get("budget"))

    def on_iteration(event: dict[str, Any]) -> None:
        bar.update(event.get("progress") or {}, (event.get("best") or {}).get("value"), "running")

    try:
        with bar:
            job = launch.run_inline(spec, workers=args.workers, on_iteration=on_iteration)
            bar.update_job(job)
    except ValueError as exc:
        raise CLIError(f"{args.job}: {_validation_message(exc)}") from None
    except KeyboardInterrupt:
        info("interrupted")
        return 130
    return finish(job)


def cmd_db_upgrade(args: argparse.Namespace) -> int:
    """Migrate the database schema to the latest revision."""
    from polsearch.service.storage import db

    code = _run_service(lambda: db.upgrade(args.database_url))
    info("database schema is up to date")
    return code


# -- parser --------------------------------------------------------------------------------

def _version() -> str:
    try:
        return metadata.version("polsearch")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="polsearch",
        description="Derivative-free optimization and policy search as a service.",
    )
    parser.add_argument("--version", action="version", version=f"polsearch {_version()}")
    parser.add_argument("--url", default=os.environ.get("POLSEARCH_URL", DEFAULT_URL),
                        help="server address for submit/jobs/workers/show/best/cancel/ask/tell/plot "
                             "(default: $POLSEARCH_URL or %(default)s)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, func: Callable[[argparse.Namespace], int], help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(func=func)
        return p

    p = add("serve", cmd_serve, "start the REST API with a job runner and a worker pool")
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (default %(default)s)")
    p.add_argument("--port", type=positive_int, default=8000, help="port (default %(default)s)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="evaluation worker processes (default: CPU count)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="worker pool (default %(default)s)")
    p.add_argument("--ray-address", default=None, help="Ray cluster address for --backend ray (e.g. auto)")
    p.add_argument("--no-runner", action="store_true",
                   help="serve the API only; 'polsearch worker' processes on the same database run the jobs")

    p = add("worker", cmd_worker, "start a job runner with a worker pool, without the API")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="evaluation worker processes (default: CPU count)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="worker pool (default %(default)s)")
    p.add_argument("--ray-address", default=None, help="Ray cluster address for --backend ray (e.g. auto)")

    p = add("submit", cmd_submit, "submit a job file to the server")
    p.add_argument("job", metavar="JOB.json", help="job spec file")
    p.add_argument("--wait", action="store_true",
                   help="follow the job with a progress bar and print its best parameters")
    p.add_argument("--poll-s", type=positive_float, default=1.0,
                   help="seconds between progress polls with --wait (default %(default)s)")

    p = add("jobs", cmd_jobs, "list jobs")
    p.add_argument("--state", choices=JOB_STATES, default=None, help="only jobs in this state")
    p.add_argument("--owner", default=None, help="only jobs of this owner (an API key's name)")
    p.add_argument("--limit", type=positive_int, default=50, help="at most this many (default %(default)s)")
    p.add_argument("--offset", type=int, default=0, help="skip this many (default %(default)s)")

    add("workers", cmd_workers, "list the live job runners (polsearch serve / polsearch worker) and their jobs")

    for name, func, help_text in (("show", cmd_show, "show one job (state, progress, best) as JSON"),
                                  ("best", cmd_best, "print the best parameters of a job as JSON"),
                                  ("cancel", cmd_cancel, "cancel a job")):
        add(name, func, help_text).add_argument("id", metavar="ID", help="job id")

    p = add("continue", cmd_continue, "give a job that succeeded by its budget a larger one; it goes on from "
                                      "its last checkpoint")
    p.add_argument("id", metavar="ID", help="job id")
    for key, kind in BUDGET_OPTIONS.items():
        p.add_argument("--" + key.replace("_", "-"), type=kind, default=None, help=f"the new {key}")
    p.add_argument("--wait", action="store_true", help="follow the job to its end and print its best parameters")
    p.add_argument("--poll-s", type=positive_float, default=1.0,
                   help="seconds between progress polls with --wait (default %(default)s)")

    p = add("ask", cmd_ask, "lease trials of an external job (objective 'external') and print them as JSON")
    p.add_argument("id", metavar="ID", help="job id")
    p.add_argument("-n", type=positive_int, default=1, help="trials wanted at most (default %(default)s)")
    p.add_argument("--lease-s", type=positive_float, default=None,
                   help="lease length in seconds (default: the server's POLSEARCH_TRIAL_LEASE_S)")

    p = add("tell", cmd_tell, "report the value of a trial of an external job")
    p.add_argument("id", metavar="ID", help="job id")
    p.add_argument("trial", metavar="TRIAL", type=positive_int, help="trial id (from ask)")
    p.add_argument("value", metavar="VALUE", type=finite_float, nargs="?", default=None,
                   help="the trial's value, in the objective's own direction")
    p.add_argument("--error", metavar="MSG", default=None, help="report the trial as failed with this message")

    p = add("study", cmd_study, "submit a study file (algorithms compared over seeds on common scenarios)")
    p.add_argument("study", metavar="STUDY.json", help="study spec file")
    p.add_argument("--wait", action="store_true", help="follow the study and print its results table")
    p.add_argument("--poll-s", type=positive_float, default=2.0,
                   help="seconds between progress polls with --wait (default %(default)s)")

    p = add("study-results", cmd_study_results, "print a study's results table")
    p.add_argument("id", metavar="ID", help="study id")
    p.add_argument("--json", action="store_true", help="print the whole results document as JSON")

    p = add("sweep", cmd_sweep, "start a sweep file (a base job's settings tuned by successive halving)")
    p.add_argument("sweep", metavar="SWEEP.json", help="sweep spec file")
    p.add_argument("--wait", action="store_true", help="follow the sweep and print its leaderboard")
    p.add_argument("--poll-s", type=positive_float, default=2.0,
                   help="seconds between progress polls with --wait (default %(default)s)")

    p = add("sweep-results", cmd_sweep_results, "print a sweep's leaderboard")
    p.add_argument("id", metavar="ID", help="sweep id")
    p.add_argument("--json", action="store_true", help="print the whole results document as JSON")

    p = add("plot", cmd_plot, "save a job's learning curve (or, with --replay, its hover flight), or with "
                              "--study a study's curves and performance profile, as an image")
    p.add_argument("id", metavar="ID", nargs="?", default=None, help="job id")
    p.add_argument("--study", metavar="ID", default=None, help="plot this study instead of a job")
    p.add_argument("-o", "--output", default="curve.png",
                   help="image file; its extension picks the format: png, pdf, svg, ... (default %(default)s)")
    p.add_argument("--replay", metavar="SEED", type=int, default=None,
                   help="plot the best controller's flight on this scenario seed instead of the curve")

    p = add("run", cmd_run, "run one job in this process, without a server")
    p.add_argument("job", metavar="JOB.json", help="job spec file")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="evaluation worker processes (default: CPU count)")

    db = sub.add_parser("db", help="database administration", description="Database administration.")
    db_sub = db.add_subparsers(dest="db_command", required=True, metavar="DB_COMMAND")
    p = db_sub.add_parser("upgrade", help="migrate the database schema to the latest revision",
                          description="Migrate the database schema to the latest revision.")
    p.add_argument("--database-url", default=None,
                   help="database URL (default: $POLSEARCH_DATABASE_URL or sqlite:///./polsearch.db)")
    p.set_defaults(func=cmd_db_upgrade)
    keys_cli.add_commands(sub, _run_service, info, CLIError)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``polsearch`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CLIError as exc:
        info(f"polsearch: error: {exc}")
        return exc.exit_code
    except ServerUnreachable as exc:
        info(f"polsearch: error: cannot reach polsearch at {exc.base_url}: start it with `polsearch serve`"
             " (or pass --url / set POLSEARCH_URL)")
        return 1
    except ClientError as exc:
        hint = {401: " (set POLSEARCH_API_KEY to your API key, or POLSEARCH_API_TOKEN to the server's token)",
                403: " (your API key's role or ownership does not allow it)"}.get(exc.status_code, "")
        info(f"polsearch: error: server answered {exc.status_code}: {exc.message}{hint}")
        return 2 if exc.status_code is not None and 400 <= exc.status_code < 500 else 1
    except KeyboardInterrupt:
        info("\ninterrupted")
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":
    sys.exit(main())
