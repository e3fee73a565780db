"""Python client for the polsearch REST API (``/v1``), built on httpx.

::

    from polsearch import Client

    with Client("http://127.0.0.1:8000") as client:
        job = client.submit(spec)
        job = client.wait(job["id"], callback=lambda j: print(j["progress"]))
        print(client.best(job["id"])["params"])

        # a black box of your own, the service keeping the optimizer's state (ask/tell):
        job = client.optimize(my_function, 4, budget=200, name="my-run", direction="minimize")

Every method returns the server's JSON as plain dicts and lists. A 4xx or
5xx answer raises :class:`ClientError` with the status code and the
server's message (which names the offending field for bad input); a server
that cannot be reached raises :class:`ServerUnreachable`.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Sequence

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
TERMINAL_STATES = frozenset({"succeeded", "failed", "cancelled"})

JobId = int | str


class ClientError(Exception):
    """The server answered with an error status (or could not be reached).

    ``status_code`` is the HTTP status (None when there was no answer),
    ``message`` the server's explanation as one line, ``detail`` the raw
    ``detail`` field of the JSON error body (or the body text).
    """

    def __init__(self, status_code: int | None, message: str, detail: Any = None) -> None:
        super().__init__(f"{status_code}: {message}" if status_code is not None else message)
        self.status_code = status_code
        self.message = message
        self.detail = detail


class ServerUnreachable(ClientError):
    """No polsearch server answered at the client's base URL."""

    def __init__(self, base_url: str, reason: str) -> None:
        super().__init__(None, f"cannot reach polsearch at {base_url}: {reason}")
        self.base_url = base_url


def _location(loc: Sequence[Any]) -> str:
    """A pydantic error location as a dotted path, without the leading ``body``."""
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path"):
        parts = parts[1:]
    return ".".join(parts)


def error_message(detail: Any) -> str:
    """One line from a FastAPI error ``detail`` (a string, a dict, or pydantic's list of errors)."""
    if isinstance(detail, str):
        return detail
    if isinstance(detail, dict):
        text = detail.get("message") or detail.get("msg") or detail.get("detail")
        field = detail.get("field") or (detail.get("loc") and _location(detail["loc"]))
        if text:
            return f"{field}: {text}" if field else str(text)
        return "; ".join(f"{k}: {v}" for k, v in detail.items())
    if isinstance(detail, list):
        lines = []
        for item in detail:
            if isinstance(item, dict) and "msg" in item:
                where = _location(item.get("loc", ()))
                lines.append(f"{where}: {item['msg']}" if where else str(item["msg"]))
            else:
                lines.append(error_message(item))
        return "; ".join(lines)
    return str(detail)


class Client:
    """A connection to a polsearch server.

    Parameters
    ----------
    base_url: the server's address, e.g. ``http://127.0.0.1:8000`` (a trailing ``/`` is ignored).
    token: API key sent as ``Authorization: Bearer <key>``; default: ``POLSEARCH_API_KEY``, else
        ``POLSEARCH_API_TOKEN`` from the environment (none if neither is set).
    timeout: seconds to wait for each HTTP answer.
    """

    def __init__(self, base_url: str = DEFAULT_URL, token: str | None = None, *,
                 timeout: float = 30.0) -> None:
        self.base_url = base_url.rstrip("/")
        if token is None:
            token = os.environ.get("POLSEARCH_API_KEY") or os.environ.get("POLSEARCH_API_TOKEN") or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        """Close the underlying HTTP connections."""
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _request(self, method: str, path: str, *, json: Any = None,
                 params: dict[str, Any] | None = None) -> Any:
        """Send one request; return the decoded JSON (None for an empty body) or raise ClientError."""
        if params:
            params = {k: v for k, v in params.items() if v is not None}
        try:
            response = self._http.request(method, path, json=json, params=params or None)
        except httpx.ConnectError as exc:
            raise ServerUnreachable(self.base_url, "connection refused or host not found") from exc
        except httpx.TimeoutException as exc:
            raise ServerUnreachable(self.base_url, f"no answer within {self._http.timeout.read}s") from exc
        except httpx.TransportError as exc:
            raise ServerUnreachable(self.base_url, str(exc) or type(exc).__name__) from exc
        if response.is_error:
            try:
                detail = response.json().get("detail", response.text)
            except (ValueError, AttributeError):
                detail = response.text
            message = error_message(detail) or response.reason_phrase
            raise ClientError(response.status_code, message, detail)
        if not response.content:
            return None
        return response.json()

    # -- service ---------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        """``GET /healthz``: the server's health report."""
        return self._request("GET", "/healthz")

    def algorithms(self) -> Any:
        """``GET /v1/algorithms``: algorithm names, descriptions and parameter defaults."""
        return self._request("GET", "/v1/algorithms")

    def objectives(self) -> Any:
        """``GET /v1/objectives``: registered objectives with their parameters."""
        return self._request("GET", "/v1/objectives")

    # -- jobs ------------------------------------------------------------------------------

    def submit(self, spec: dict[str, Any]) -> dict[str, Any]:
        """``POST /v1/jobs``: submit a job spec; returns the new job (state ``queued``)."""
        return self._request("POST", "/v1/jobs", json=spec)

    def jobs(self, state: str | None = None, *, owner: str | None = None, limit: int | None = None,
             offset: int | None = None) -> dict[str, Any]:
        """``GET /v1/jobs``: one page ``{items, total, limit, offset}``, optionally of one state and one owner."""
        return self._request("GET", "/v1/jobs", params={"state": state, "owner": owner, "limit": limit,
                                                        "offset": offset})

    def job(self, job_id: JobId) -> dict[str, Any]:
        """``GET /v1/jobs/{id}``: state, progress, budget, best and error of one job."""
        return self._request("GET", f"/v1/jobs/{job_id}")

    def iterations(self, job_id: JobId, *, limit: int | None = None,
                   offset: int | None = None) -> dict[str, Any]:
        """``GET /v1/jobs/{id}/iterations``: one page of learning-curve rows."""
        return self._request("GET", f"/v1/jobs/{job_id}/iterations",
                             params={"limit": limit, "offset": offset})

    def evaluations(self, job_id: JobId, iteration: int | None = None, *,
                    limit: int | None = None, offset: int | None = None) -> dict[str, Any]:
        """``GET /v1/jobs/{id}/evaluations``: one page of per-candidate rows (of one iteration if given)."""
        return self._request("GET", f"/v1/jobs/{job_id}/evaluations",
                             params={"iteration": iteration, "limit": limit, "offset": offset})

    def best(self, job_id: JobId) -> dict[str, Any]:
        """``GET /v1/jobs/{id}/best``: ``{params, value, iteration}`` of the best candidate so far."""
        return self._request("GET", f"/v1/jobs/{job_id}/best")

    def curve(self, job_id: JobId, *, max_points: int | None = None) -> dict[str, Any]:
        """``GET /v1/jobs/{id}/curve``: the learning curve downsampled to at most ``max_points`` per series."""
        return self._request("GET", f"/v1/jobs/{job_id}/curve", params={"max_points": max_points})

    def replay(self, job_id: JobId, *, seed: int = 0) -> dict[str, Any]:
        """``GET /v1/jobs/{id}/replay``: a helicopter job's best controller flown on scenario ``seed``."""
        return self._request("GET", f"/v1/jobs/{job_id}/replay", params={"seed": seed})

    def cancel(self, job_id: JobId) -> dict[str, Any]:
        """``POST /v1/jobs/{id}/cancel``: ask the runner to stop the job (within one iteration)."""
        return self._request("POST", f"/v1/jobs/{job_id}/cancel")

    def continue_job(self, job_id: JobId, budget: dict[str, Any]) -> dict[str, Any]:
        """``POST /v1/jobs/{id}/continue``: a job that succeeded by its budget goes on with ``budget``'s limits."""
        return self._request("POST", f"/v1/jobs/{job_id}/continue", json={"budget": budget})

    def delete(self, job_id: JobId) -> Any:
        """``DELETE /v1/jobs/{id}``: remove the job and everything stored for it."""
        return self._request("DELETE", f"/v1/jobs/{job_id}")

    def workers(self, *, limit: int | None = None, offset: int | None = None) -> dict[str, Any]:
        """``GET /v1/workers``: one page of live runners (host, pid, backend, pool size, jobs, last heartbeat)."""
        return self._request("GET", "/v1/workers", params={"limit": limit, "offset": offset})

    def evaluate(self, objective: dict[str, Any], params: Sequence[float],
                 scenarios: Sequence[int]) -> dict[str, Any]:
        """``POST /v1/evaluate``: score ``params`` on the given scenario seeds.

        ``objective`` is ``{"name": ..., "params": {...}}``; the answer is
        ``{value, scenarios: [{seed, return, steps, metrics}]}``.
        """
        body = {"objective": objective, "params": [float(p) for p in params],
                "scenarios": [int(s) for s in scenarios]}
        return self._request("POST", "/v1/evaluate", json=body)

    def evaluate_job(self, job_id: JobId, scenarios: Sequence[int], *,
                     aggregate: dict[str, Any] | None = None) -> dict[str, Any]:
        """``POST /v1/evaluate {"job": id}``: score the job's best as the job scores its candidates.

        ``aggregate`` (``{"kind": "cvar", "alpha": 0.25, ...}``) scores the returns
        with it instead of the job's own; the answer has ``value`` (the mean),
        ``aggregate`` (with its value), ``figures`` and ``scenarios``.
        """
        body: dict[str, Any] = {"job": job_id, "scenarios": [int(s) for s in scenarios]}
        if aggregate is not None:
            body["aggregate"] = aggregate
        return self._request("POST", "/v1/evaluate", json=body)

    def wait(self, job_id: JobId, *, poll_s: float = 1.0,
             callback: Callable[[dict[str, Any]], None] | None = None,
             timeout_s: float | None = None) -> dict[str, Any]:
        """Poll the job until it succeeds, fails or is cancelled; return the final job.

        ``callback(job)`` is called after every poll (the last call sees the
        final job). ``timeout_s`` raises ``TimeoutError`` when the job has not
        finished after that many seconds (the job keeps running).
        """
        return _poll_until_ended(lambda: self.job(job_id), f"job {job_id}", poll_s, callback, timeout_s)

    # -- studies -----------------------------------------------------------------------------

    def create_study(self, spec: dict[str, Any]) -> dict[str, Any]:
        """``POST /v1/studies``: submit a study spec; returns the study with its queued jobs."""
        return self._request("POST", "/v1/studies", json=spec)

    def study(self, study_id: JobId) -> dict[str, Any]:
        """``GET /v1/studies/{id}``: state, arms, jobs and progress."""
        return self._request("GET", f"/v1/studies/{study_id}")

    def study_results(self, study_id: JobId) -> dict[str, Any]:
        """``GET /v1/studies/{id}/results``: per arm, per pair and curves, with intervals."""
        return self._request("GET", f"/v1/studies/{study_id}/results")

    def wait_study(self, study_id: JobId, *, poll_s: float = 1.0,
                   callback: Callable[[dict[str, Any]], None] | None = None,
                   timeout_s: float | None = None) -> dict[str, Any]:
        """Poll the study until all its jobs have ended; return the final study (as :meth:`wait` for a job)."""
        return _poll_until_ended(lambda: self.study(study_id), f"study {study_id}", poll_s, callback, timeout_s)

    # -- sweeps --------------------------------------------------------------------------------

    def sweep(self, spec: dict[str, Any]) -> dict[str, Any]:
        """``POST /v1/sweeps``: start a sweep; the service creates and continues its jobs as it decides."""
        return self._request("POST", "/v1/sweeps", json=spec)

    def sweep_status(self, sweep_id: JobId) -> dict[str, Any]:
        """``GET /v1/sweeps/{id}``: state and progress per rung."""
        return self._request("GET", f"/v1/sweeps/{sweep_id}")

    def sweep_results(self, sweep_id: JobId) -> dict[str, Any]:
        """``GET /v1/sweeps/{id}/results``: the leaderboard and every rung's decisions."""
        return self._request("GET", f"/v1/sweeps/{sweep_id}/results")

    def sweep_best_spec(self, sweep_id: JobId) -> dict[str, Any]:
        """``GET /v1/sweeps/{id}/best-spec``: the leading configuration as a job spec at the full budget."""
        return self._request("GET", f"/v1/sweeps/{sweep_id}/best-spec")

    def wait_sweep(self, sweep_id: JobId, *, poll_s: float = 1.0,
                   callback: Callable[[dict[str, Any]], None] | None = None,
                   timeout_s: float | None = None) -> dict[str, Any]:
        """Poll the sweep until it has ended; return the final sweep (as :meth:`wait` for a job)."""
        return _poll_until_ended(lambda: self.sweep_status(sweep_id), f"sweep {sweep_id}", poll_s, callback,
                                 timeout_s)

    # -- external objectives (ask/tell) -------------------------------------------------------

    def ask(self, job_id: JobId, n: int = 1, *, lease_s: float | None = None) -> dict[str, Any]:
        """``POST /v1/jobs/{id}/ask``: lease up to ``n`` trials ``{trials: [{trial_id, params, seed, ...}], ...}``.

        The list is empty while the population waits for trials leased to
        others; a job that has ended answers 409 (:class:`ClientError`).
        """
        return self._request("POST", f"/v1/jobs/{job_id}/ask", json={"n": int(n), "lease_s": lease_s})

    def tell(self, job_id: JobId, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """``POST /v1/jobs/{id}/tell``: report ``[{trial_id, value} | {trial_id, error}]`` (all or none recorded)."""
        return self._request("POST", f"/v1/jobs/{job_id}/tell", json={"results": list(results)})

    def optimize(self, fn: Callable[..., Any], dimension: int, *, algorithm: str = "cmaes",
                 params: dict[str, Any] | None = None, budget: dict[str, Any] | int | None = None,
                 name: str | None = None, bounds: Sequence[Any] | None = None, x0: Sequence[float] | None = None,
                 direction: str = "maximize", scenarios: int | None = None, seed: int = 0, batch: int = 8,
                 lease_s: float | None = None, poll_s: float = 0.2, timeout_s: float | None = None) -> dict[str, Any]:
        """Optimize the local function ``fn`` with the service keeping the optimizer's state; returns the final job.

        Submits a job of the ``external`` objective and runs the ask/tell loop:
        ``fn(params)`` (a numpy array) returns a float, or a dict with
        ``value`` and optionally ``metrics`` and ``steps``; with ``scenarios``
        it is called as ``fn(params, seed)`` once per PEGASUS scenario seed. An
        exception in ``fn`` is told as that trial's error.

        With ``name``, an unfinished external job of that name is resumed
        instead of submitting a new one, so a script that died carries on
        where the service's state is: after the last completed population, its
        lost trials handed out again when their lease (``lease_s``) runs out.
        ``timeout_s`` raises ``TimeoutError`` when the job has not ended after
        that many seconds, as :meth:`wait` does (the job keeps its state; the
        trials this call leased and did not tell are handed out again when
        their lease runs out, so ``optimize`` with the same ``name`` carries on).

        Parameters
        ----------
        fn: the black box, ``fn(params) -> float | dict`` (``fn(params, seed)`` with scenarios).
        dimension: number of parameters.
        algorithm: optimizer name (see ``GET /v1/algorithms``).
        params: the optimizer's hyperparameters, e.g. ``{"popsize": 8, "sigma0": 0.3}``.
        budget: the job's budget dict, or an int for ``{"max_evaluations": budget}`` (required).
        name: job name; an unfinished external job of this name is resumed.
        bounds: ``[lower, upper]`` (numbers or lists of ``dimension`` numbers).
        x0: starting point.
        direction: "maximize" or "minimize" the values ``fn`` returns.
        scenarios: PEGASUS training scenarios per candidate (None: one call per candidate, without seed).
        seed: the job's seed (optimizer and scenario draws).
        batch: trials asked for per round trip.
        lease_s: how long a trial is leased (default: the server's ``POLSEARCH_TRIAL_LEASE_S``).
        poll_s: pause before asking again while other clients hold the population's open trials.
        timeout_s: seconds until ``TimeoutError`` (None: no limit), checked after every round of ask and tell.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        job_id = self._external_job(dimension, algorithm=algorithm, params=params, budget=budget, name=name,
                                    bounds=bounds, x0=x0, direction=direction, scenarios=scenarios, seed=seed)
        while True:
            try:
                trials = self.ask(job_id, batch, lease_s=lease_s)["trials"]
            except ClientError as exc:
                if exc.status_code == 409:  # the job has ended (budget reached, cancelled, failed)
                    break
                raise
            if trials:
                self._tell_all(job_id, [_run_trial(fn, trial, scenarios is not None) for trial in trials])
            if deadline is not None and time.monotonic() >= deadline:
                job = self.job(job_id)
                if job["state"] in TERMINAL_STATES:  # the last tell ended it
                    return job
                raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s}s")
            if not trials:
                time.sleep(poll_s)
        return self.job(job_id)

    def _external_job(self, dimension: int, *, algorithm: str, params: dict[str, Any] | None,
                      budget: dict[str, Any] | int | None, name: str | None, bounds: Sequence[Any] | None,
                      x0: Sequence[float] | None, direction: str, scenarios: int | None, seed: int) -> int:
        """The id of the unfinished external job named ``name``, or of a newly submitted one."""
        if budget is None:
            raise ValueError("budget is required, e.g. budget=200 or budget={'max_iterations': 20}")
        if name is not None:
            for job in self.jobs("running", limit=1000)["items"]:
                objective = job["spec"]["objective"]
                if job["name"] == name and objective["name"] == "external":
                    if objective["params"].get("dimension") != dimension:
                        raise ValueError(f"job {job['id']} named {name!r} has dimension "
                                         f"{objective['params'].get('dimension')}, not {dimension}")
                    return job["id"]
        objective_params: dict[str, Any] = {"dimension": int(dimension), "direction": direction,
                                            "pegasus": scenarios is not None}
        if bounds is not None:
            objective_params["bounds"] = [_floats(b) for b in bounds]
        if x0 is not None:
            objective_params["x0"] = _floats(x0)
        spec: dict[str, Any] = {
            "algorithm": {"name": algorithm, "params": dict(params or {})},
            "objective": {"name": "external", "params": objective_params},
            "budget": {"max_evaluations": int(budget)} if isinstance(budget, int) else dict(budget),
            "seed": int(seed),
        }
        if name is not None:
            spec["name"] = name
        if scenarios is not None:
            spec["pegasus"] = {"scenarios": int(scenarios)}
        return self.submit(spec)["id"]

    def _tell_all(self, job_id: JobId, results: list[dict[str, Any]]) -> None:
        """Tell ``results`` at once; if that is refused (some told by another client), one by one, skipping those."""
        try:
            self.tell(job_id, results)
            return
        except ClientError as exc:
            if exc.status_code != 409:
                raise
        for result in results if len(results) > 1 else []:  # 409 for one alone: told by someone else, or job ended
            try:
                self.tell(job_id, [result])
            except ClientError as single:
                if single.status_code != 409:
                    raise


def _floats(value: Any) -> Any:
    """A number or a sequence of numbers as JSON floats."""
    if isinstance(value, (int, float)):
        return float(value)
    return [float(v) for v in value]


def _run_trial(fn: Callable[..., Any], trial: dict[str, Any], seeded: bool) -> dict[str, Any]:
    """Evaluate one trial with ``fn``: its tell result (value, or the error ``fn`` raised)."""
    import numpy as np  # here, not at the top: the CLI imports this module and should start fast

    x = np.asarray(trial["params"], dtype=float)
    result: dict[str, Any] = {"trial_id": trial["trial_id"], "lease": trial.get("lease")}
    try:
        raw = fn(x, trial["seed"]) if seeded else fn(x)
    except Exception as exc:  # the user's black box failed on this candidate: tell it, go on
        return {**result, "error": f"{type(exc).__name__}: {exc}"[:10_000]}
    if isinstance(raw, dict):
        value = raw.get("value")
        if "metrics" in raw:
            result["metrics"] = raw["metrics"]
        if "steps" in raw:
            result["steps"] = int(raw["steps"])
    else:
        value = raw
    try:
        value = float(value)
    except (TypeError, ValueError):
        return {**result, "error": f"fn returned {type(value).__name__}, not a number"}
    if not math.isfinite(value):
        return {**result, "error": f"fn returned a non-finite value ({value})"}
    result["value"] = value
    return result


def _poll_until_ended(fetch: Callable[[], dict[str, Any]], what: str, poll_s: float,
                      callback: Callable[[dict[str, Any]], None] | None, timeout_s: float | None) -> dict[str, Any]:
    """``fetch()`` every ``poll_s`` until its ``state`` is terminal; ``TimeoutError`` after ``timeout_s``."""
    if poll_s <= 0:
        raise ValueError(f"poll_s must be > 0, got {poll_s!r}")
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        item = fetch()
        if callback is not None:
            callback(item)
        if item["state"] in TERMINAL_STATES:
            return item
        if deadline is not None and time.monotonic() >= deadline:
            raise TimeoutError(f"{what} still {item['state']} after {timeout_s}s")
        time.sleep(poll_s)
