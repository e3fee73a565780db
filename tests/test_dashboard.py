"""The dashboard in real headless Chromium (Playwright) against a live server, and its curve endpoint.

The server runs with an API token, so the cancel button is tested before and
after a sign-in with it (tests/test_dashboard_signin.py: protected reads and owners). The browser reaches nothing but the server (every other request
is blocked and fails the test), and a page that breaks its Content-Security-Policy
fails too. Screenshots go to ``test-artifacts/``. Without Chromium or
Playwright the browser tests are skipped with the reason, except when ``CI`` is
set: there they fail.
"""

from __future__ import annotations

import datetime as dt
import importlib.util
import json
import os
import re
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import httpx
import numpy as np
import pytest
from sqlalchemy import insert

from polsearch.service.storage.dashboard import minmax_indices
from polsearch.service.storage.db import make_engine, session_factory
from polsearch.service.storage.models import IterationModel, JobModel
from tests.conftest import ROOT, LiveServer, make_database, start_server
from tests.service_helpers import all_pages, wait_for

CHROMIUM = os.environ.get("POLSEARCH_TEST_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = ROOT / "test-artifacts"
TOKEN = "dashboard-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

HOVER_JOB = {"name": "hover-dashboard", "algorithm": {"name": "cmaes", "params": {"popsize": 4, "sigma0": 0.05}},
             "objective": {"name": "helicopter-hover", "params": {"duration_s": 1.0, "wind_mps": 3.0}},
             "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_iterations": 3}, "seed": 0}
SLOW_JOB = {"name": "slow-to-cancel", "algorithm": {"name": "cem", "params": {"popsize": 4}},
            "objective": {"name": "slow-sphere", "params": {"dimension": 3, "delay_s": 0.2}},
            "pegasus": {"scenarios": 1}, "budget": {"max_evaluations": 100_000}, "seed": 1}
FAKE_SPEC = {"name": "bulk", "algorithm": {"name": "cem", "params": {}},
             "objective": {"name": "sphere", "params": {"dimension": 4}},
             "pegasus": {"scenarios": 1, "validation": 1, "resample": False},
             "budget": {"max_iterations": 10_000}, "seed": 0, "x0": None}


def browser_unavailable() -> str | None:
    """Why the browser tests cannot run (None when Playwright and Chromium are there)."""
    if importlib.util.find_spec("playwright") is None:
        return "the Python package playwright is not installed"
    if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
        return f"no Chromium at {CHROMIUM} (Debian package 'chromium')"
    return None


@pytest.fixture(scope="module")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """SQLite only: the browser does not care which database is behind the API."""
    with make_database("sqlite", tmp_path_factory.mktemp("sqlite")) as url:
        yield url


@pytest.fixture(scope="module")
def server(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A live server whose mutating requests need the API token."""
    live = start_server(database_url, tmp_path_factory.mktemp("server"), POLSEARCH_API_TOKEN=TOKEN)
    try:
        yield live
    finally:
        live.stop()


@pytest.fixture(scope="module")
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=60.0, headers=AUTH) as c:
        yield c


@pytest.fixture(scope="module")
def hover_job(client: httpx.Client) -> dict:
    """A finished three-iteration CMA-ES job on the helicopter hover."""
    submitted = client.post("/v1/jobs", json=HOVER_JOB).raise_for_status().json()
    job = wait_for(client, submitted["id"], timeout_s=120)
    assert job["state"] == "succeeded", job["error"]
    return job


@pytest.fixture(scope="module")
def browser():
    reason = browser_unavailable()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and the browser tests need Chromium and Playwright: {reason}")
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


# Every request the browser makes outside the test server (127.0.0.1): a CDN, fonts, anything.
EXTERNAL = re.compile(r"^(?!https?://127\.0\.0\.1[:/])[a-z-]+://")
# The pages' policy refuses evaluated strings: page.wait_for_function takes a function (an expression would be
# evaluated in the page, and count as a violation).
RECORD_CSP_VIOLATIONS = """window.cspViolations = [];
document.addEventListener("securitypolicyviolation",
                          (e) => window.cspViolations.push(`${e.violatedDirective} ${e.blockedURI}`));"""


@pytest.fixture
def page(browser, server: LiveServer):
    """A fresh browser page; fails the test on any uncaught JavaScript error, on any request that leaves the
    server (blocked: the dashboard works offline) and on any Content-Security-Policy violation."""
    context = browser.new_context(base_url=server.url, viewport={"width": 1280, "height": 900})
    external: list[str] = []
    context.route(EXTERNAL, lambda route: (external.append(route.request.url), route.abort()))
    context.add_init_script(RECORD_CSP_VIOLATIONS)
    page = context.new_page()
    page.set_default_timeout(30_000)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    yield page
    violations = page.evaluate("window.cspViolations || []") if page.url.startswith(server.url) else []
    context.close()
    assert not errors, f"JavaScript errors: {errors}"
    assert not external, f"requests outside the server: {external}"
    assert not violations, f"Content-Security-Policy violations: {violations}"


def open_page(page, path: str) -> None:
    """Go to ``path`` and wait until the page has drawn its data."""
    page.goto(path)
    page.wait_for_selector('body[data-loaded="true"]')


def points_of(page, chart: str, role: str = "line", series: str | None = None) -> list[int]:
    """Finite points of each trace of ``role`` ("line", "band", "marker"; of ``series`` if given) of the Plotly
    chart ``chart`` (a selector), once Plotly has drawn every trace that is switched on."""
    page.wait_for_function("""(selector) => {
        const chart = document.querySelector(selector);
        return chart && chart._fullData && chart.querySelectorAll(".scatterlayer .trace").length
               === chart._fullData.filter((t) => t.visible === true).length; }""", arg=chart)
    return page.eval_on_selector(chart, """(chart, [role, series]) => chart.data
        .filter((t) => t.meta.role === role && (series === null || t.meta.series === series))
        .map((t) => t.y.filter((v) => v !== null && isFinite(v)).length)""", [role, series])


def hover_readout(page, chart: str, fraction: float = 0.5) -> str:
    """Move the mouse over the plot area of ``chart`` (at ``fraction`` of its width) and return the read-out."""
    area = page.locator(f"{chart} .nsewdrag").first.bounding_box()
    page.mouse.move(area["x"] + area["width"] * fraction, area["y"] + area["height"] / 2)
    page.wait_for_function("(s) => document.querySelector(s + ' .hoverlayer').textContent.trim() !== ''", arg=chart)
    return page.eval_on_selector(f"{chart} .hoverlayer", "layer => layer.textContent")


def value_axis(page, chart: str) -> dict:
    """Type, title and direction (reversed: up is lower) of the value (y) axis of the Plotly chart ``chart``."""
    return page.eval_on_selector(chart, """chart => ({type: chart._fullLayout.yaxis.type,
        title: chart._fullLayout.yaxis.title.text, reversed: chart._fullLayout.yaxis.range[0] > chart._fullLayout.yaxis.range[1]})""")


def insert_jobs(database_url: str, count: int, *, iterations: int = 0, state: str = "succeeded",
                error: str | None = None) -> list[int]:
    """Insert ``count`` finished jobs directly into the database, each with ``iterations`` curve rows."""
    engine = make_engine(database_url)
    rng = np.random.default_rng(0)
    now = dt.datetime.now(dt.timezone.utc).replace(tzinfo=None)
    try:
        with session_factory(engine)() as session:
            jobs = [JobModel(name=f"bulk-{i}", state=state, error=error, spec=FAKE_SPEC, iterations=iterations,
                             evaluations=8 * iterations, failed_evaluations=0, timesteps=0, elapsed_s=0.1 * iterations,
                             cancel_requested=False, created_at=now, started_at=now, finished_at=now,
                             best_params=[0.0] * 4, best_value=-float(i), best_iteration=0) for i in range(count)]
            session.add_all(jobs)
            session.flush()
            ids = [job.id for job in jobs]
            if iterations:
                values = np.cumsum(rng.normal(0.1, 1.0, iterations))
                rows = [{"job_id": job_id, "index": k, "evaluations": 8 * (k + 1), "timesteps": 0,
                         "best": float(values[k] + 1.0), "mean": float(values[k]), "std": 1.0,
                         "incumbent": float(values[k] + 0.5), "validation": float(values[k] + 0.2) if k % 10 else None,
                         "wall_s": 0.1, "stats": {}, "created_at": now}
                        for job_id in ids for k in range(iterations)]
                session.execute(insert(IterationModel), rows)
            session.commit()
            return ids
    finally:
        engine.dispose()


# -- the curve endpoint (no browser) ----------------------------------------------------------
@pytest.mark.parametrize("max_points", [4, 5, 17, 100, 1000])
def test_minmax_indices_keep_extremes_ends_and_order(max_points):
    values = np.random.default_rng(max_points).normal(size=5000).cumsum()
    kept = minmax_indices(values, max_points)
    assert len(kept) <= max_points
    assert kept[0] == 0 and kept[-1] == len(values) - 1
    assert np.all(np.diff(kept) > 0)
    assert np.argmax(values) in kept and np.argmin(values) in kept


def test_minmax_indices_keeps_short_series_whole_and_rejects_tiny_budgets():
    assert minmax_indices(np.arange(7.0), 7).tolist() == list(range(7))
    with pytest.raises(ValueError, match="max_points"):
        minmax_indices(np.arange(7.0), 3)


def test_curve_endpoint_downsamples_a_long_job(client, database_url):
    (job_id,) = insert_jobs(database_url, 1, iterations=10_000)
    rows = all_pages(client, f"/v1/jobs/{job_id}/iterations", page=10_000)
    curve = client.get(f"/v1/jobs/{job_id}/curve", params={"max_points": 500}).raise_for_status().json()
    assert curve["iterations"] == 10_000 and curve["max_points"] == 500
    wall = np.cumsum([r["wall_s"] for r in rows])
    for name in ("best", "mean", "incumbent", "validation"):
        series = curve["series"][name]
        known = [r for r in rows if r[name] is not None]
        assert 400 <= len(series["value"]) <= 500
        assert max(series["value"]) == max(r[name] for r in known)
        assert min(series["value"]) == min(r[name] for r in known)
        assert series["index"][0] == known[0]["index"] and series["index"][-1] == known[-1]["index"]
        for k, e, t, v in zip(series["index"], series["evaluations"], series["elapsed_s"], series["value"]):
            assert (rows[k]["evaluations"], rows[k][name]) == (e, v)
            assert t == pytest.approx(wall[k])
    best_so_far = np.fmax.accumulate([r["best"] for r in rows])
    assert curve["series"]["best_so_far"]["value"][-1] == best_so_far[-1]


def test_curve_endpoint_without_downsampling_is_the_whole_curve(client, hover_job):
    rows = all_pages(client, f"/v1/jobs/{hover_job['id']}/iterations")
    curve = client.get(f"/v1/jobs/{hover_job['id']}/curve").raise_for_status().json()
    for name in ("best", "mean", "incumbent", "validation"):
        assert curve["series"][name]["value"] == [r[name] for r in rows]
        assert curve["series"][name]["evaluations"] == [r["evaluations"] for r in rows]


def test_curve_and_summary_errors(client):
    assert client.get("/v1/jobs/999999/curve").status_code == 404
    response = client.get("/v1/jobs/1/curve", params={"max_points": 2})
    assert response.status_code == 422 and response.json()["detail"][0]["loc"] == ["query", "max_points"]
    summary = client.get("/v1/dashboard/summary").raise_for_status().json()
    assert summary["total"] == sum(summary["states"].values())
    assert set(summary["states"]) == {"queued", "running", "succeeded", "failed", "cancelled"}


def test_static_assets_are_bundled_and_confined(client):
    assert client.get("/static/charts.js").headers["content-type"].startswith("text/javascript")
    assert client.get("/static/%2e%2e/app.py").status_code == 404
    for path in ("/", "/jobs/1", "/compare", "/studies/1"):
        html = client.get(path).text
        assert "http://" not in html and "https://" not in html, path  # nothing from outside: works offline
        assert set(re.findall(r'<script src="([^"]+)"', html)) <= {
            "/static/common.js", "/static/vendor/plotly.min.js", "/static/charts.js", "/static/jobs.js",
            "/static/job.js", "/static/compare.js", "/static/study.js"}, path


def test_plotly_is_served_from_the_installed_package(client):
    """plotly.js comes from the plotly Python package, not from the repository or a CDN; gzipped, long cached."""
    import importlib.resources

    bundled = (importlib.resources.files("plotly") / "package_data" / "plotly.min.js").read_bytes()
    assert not list((ROOT / "service").rglob("plotly*.js"))
    gzipped = client.get("/static/vendor/plotly.min.js")  # httpx asks for gzip and decodes it
    plain = client.get("/static/vendor/plotly.min.js", headers={"Accept-Encoding": "identity"})
    assert gzipped.status_code == plain.status_code == 200
    assert gzipped.headers["content-encoding"] == "gzip" and "content-encoding" not in plain.headers
    assert int(gzipped.headers["content-length"]) < len(bundled) / 2
    assert gzipped.content == plain.content == bundled
    for answer in (gzipped, plain):
        assert answer.headers["content-type"].startswith("text/javascript")
        assert "public" in answer.headers["cache-control"]
        assert int(re.search(r"max-age=(\d+)", answer.headers["cache-control"])[1]) >= 86_400


def test_pages_carry_a_content_security_policy_without_inline_or_evaluated_script(client):
    for path in ("/", "/jobs/1", "/jobs/1/flight", "/compare", "/studies", "/studies/1"):
        policy = client.get(path).headers["content-security-policy"]
        directives = dict(d.strip().split(" ", 1) for d in policy.split(";"))
        assert directives["script-src"] == "'self'" and directives["default-src"] == "'self'", path
        assert directives["connect-src"] == "'self'" and directives["frame-ancestors"] == "'none'", path
        assert "unsafe-eval" not in policy, path


# -- the pages in Chromium -------------------------------------------------------------------
def test_jobs_table_lists_a_finished_job(page, hover_job):
    open_page(page, "/")
    row = page.locator(f'tr[data-job-id="{hover_job["id"]}"]')
    assert row.get_attribute("data-state") == "succeeded"
    assert "hover-dashboard" in row.inner_text() and "cmaes" in row.inner_text()
    page.screenshot(path=ARTIFACTS / "jobs.png", full_page=True)
    page.click('#filters button[data-state="failed"]')
    page.wait_for_selector(f'tr[data-job-id="{hover_job["id"]}"]', state="detached")
    page.click('#filters button[data-state="succeeded"]')
    page.wait_for_selector(f'tr[data-job-id="{hover_job["id"]}"]')


def test_job_page_draws_the_learning_curve(page, client, hover_job):
    open_page(page, f"/jobs/{hover_job['id']}")
    iterations = hover_job["progress"]["iterations"]
    assert iterations == 3
    for name in ("best", "mean", "incumbent", "validation"):
        assert points_of(page, "#curve", series=name) == [iterations]
    # plotly.js came from this server (a request elsewhere fails the test), and draws five series, one off
    assert page.evaluate("typeof Plotly.react") == "function"
    assert f"{page.url.split('/jobs')[0]}/static/vendor/plotly.min.js" in page.evaluate(
        "performance.getEntriesByType('resource').map((r) => r.name)")
    assert page.evaluate("document.getElementById('curve')._fullData.map((t) => t.visible)") == [True] * 4 + [
        "legendonly"]
    readout = hover_readout(page, "#curve")
    assert "incumbent" in readout and "validation (held out)" in readout and re.search(r"-?\d+\.\d+", readout)
    assert value_axis(page, "#curve")["type"] == "linear"
    page.check("#log-y")
    axis = value_axis(page, "#curve")
    assert axis["type"] == "log" and "log scale" in axis["title"] and axis["reversed"]  # hover returns are < 0
    page.uncheck("#log-y")
    assert value_axis(page, "#curve") == {"type": "linear", "title": "return", "reversed": False}
    page.select_option("#x-axis", "elapsed_s")
    assert points_of(page, "#curve", series="incumbent") == [iterations]
    assert page.locator("#iterations tbody tr").count() == iterations
    best = client.get(f"/v1/jobs/{hover_job['id']}/best").json()
    assert page.locator("#best tbody tr").count() == len(best["params"]) == 12
    assert page.locator("#cancel").is_hidden()
    page.screenshot(path=ARTIFACTS / "job.png", full_page=True)
    with page.expect_download() as download:
        page.click("#download")
    saved = json.loads(Path(download.value.path()).read_text())
    assert saved["params"] == best["params"] and saved["value"] == best["value"]
    assert download.value.suggested_filename == f"job-{hover_job['id']}-best.json"


def test_flight_page_renders_the_replay(page, client, hover_job):
    open_page(page, f"/jobs/{hover_job['id']}/flight?seed=7")
    replay = client.get(f"/v1/jobs/{hover_job['id']}/replay", params={"seed": 7}).json()
    samples = len(replay["t"])
    assert samples == replay["metrics"]["steps"] > 0
    assert points_of(page, "#position") == [samples] * 3
    assert points_of(page, "#attitude") == [samples] * 3
    assert points_of(page, "#controls") == [samples] * 4
    assert points_of(page, "#track") == [samples]
    assert points_of(page, "#track", role="marker") == [2]  # the target and the start
    page.screenshot(path=ARTIFACTS / "flight.png", full_page=True)


def test_api_answers_while_a_replay_flies(client, server):
    # a flight long enough that its replay takes several times a /healthz round trip also on a fast machine
    job = client.post("/v1/jobs", json={**HOVER_JOB, "name": "hover-120s", "budget": {"max_iterations": 1},
                                        "objective": {"name": "helicopter-hover", "params": {"duration_s": 120.0}}})
    job = wait_for(client, job.raise_for_status().json()["id"], timeout_s=120)
    assert job["state"] == "succeeded", job["error"]
    with ThreadPoolExecutor(1) as executor, httpx.Client(base_url=server.url, timeout=60.0) as other:
        started = time.perf_counter()
        replay = executor.submit(client.get, f"/v1/jobs/{job['id']}/replay", params={"seed": 123})
        time.sleep(0.05)  # the replay request is on its way: seconds of flying in the evaluation worker
        health = other.get("/healthz")
        answered = time.perf_counter()
        still_flying = not replay.done()
        response = replay.result()
        replay_s = time.perf_counter() - started
    assert health.status_code == 200 and response.status_code == 200, response.text
    assert len(response.json()["t"]) == 14400
    assert still_flying, f"/healthz was answered only after the replay ({replay_s:.2f} s)"
    assert answered - started < replay_s / 2


def test_flight_page_explains_a_job_that_is_not_a_helicopter(page, database_url):
    (job_id,) = insert_jobs(database_url, 1)
    page.goto(f"/jobs/{job_id}/flight")
    page.wait_for_selector('body[data-loaded="error"]')
    assert "not 'helicopter-hover'" in page.inner_text("#error")


def test_job_page_shows_why_a_job_failed(page, database_url):
    (job_id,) = insert_jobs(database_url, 1, state="failed", error="RuntimeError: the objective exploded")
    open_page(page, f"/jobs/{job_id}")
    assert "RuntimeError: the objective exploded" in page.inner_text("#error")
    assert page.locator('#state [data-state="failed"]').count() == 1


def test_compare_page_draws_one_curve_per_job(page, client, hover_job):
    other = client.post("/v1/jobs", json={**HOVER_JOB, "name": "hover-cem",
                                          "algorithm": {"name": "cem", "params": {"popsize": 4}}}).json()
    other = wait_for(client, other["id"], timeout_s=120)
    open_page(page, f"/compare?ids={hover_job['id']},{other['id']}&series=incumbent")
    assert points_of(page, "#curve") == [3, 3]
    readout = hover_readout(page, "#curve")
    assert f"#{hover_job['id']} hover-dashboard (cmaes)" in readout and f"#{other['id']} hover-cem (cem)" in readout
    page.check("#log-y")
    assert value_axis(page, "#curve")["type"] == "log"
    assert "log=1" in page.url  # the compare page remembers its view in its address
    assert page.locator("#jobs tbody tr").count() == 2
    page.screenshot(path=ARTIFACTS / "compare.png", full_page=True)


def test_cancel_button_appears_after_a_sign_in_then_cancels(page, client):
    job = client.post("/v1/jobs", json=SLOW_JOB).raise_for_status().json()
    try:
        open_page(page, f"/jobs/{job['id']}")
        assert page.locator("#cancel").is_hidden()  # nobody is signed in: the token guards every change
        page.click("#sign-in")
        page.wait_for_url(re.compile(r"/signin\?next="))
        page.fill("#key", "wrong")
        page.click("#submit")
        page.wait_for_selector("#error:not(.hidden)")
        assert "wrong API key" in page.inner_text("#error")
        page.fill("#key", TOKEN)
        page.click("#submit")
        page.wait_for_url(re.compile(rf"/jobs/{job['id']}$"))
        page.wait_for_selector('body[data-loaded="true"]')
        assert "api-token (admin)" in page.inner_text("#identity")
        assert page.evaluate("document.cookie") == ""  # the session cookie is HttpOnly
        page.click("#cancel")
        page.wait_for_selector('#state [data-state="cancelled"]', timeout=60_000)
        page.screenshot(path=ARTIFACTS / "cancelled.png", full_page=True)
        cancelled = client.get(f"/v1/jobs/{job['id']}").json()
        assert cancelled["state"] == "cancelled" and cancelled["cancelled_by"] == "api-token"
    finally:
        client.post(f"/v1/jobs/{job['id']}/cancel")


def test_pages_stay_responsive_with_1000_jobs_and_10000_iterations(page, client, database_url):
    insert_jobs(database_url, 1000)
    (long_job,) = insert_jobs(database_url, 1, iterations=10_000)
    total = client.get("/v1/jobs", params={"limit": 1}).json()["total"]
    started = time.perf_counter()
    open_page(page, "/")
    jobs_s = time.perf_counter() - started
    assert page.locator("#jobs tbody tr").count() == 50
    assert page.inner_text("#range") == f"1–50 of {total}"
    page.click("#next")
    page.wait_for_function("() => document.getElementById('range').textContent.startsWith('51–100')")
    open_page(page, "/compare")  # plotly.js (4.8 MB) in the browser's cache, as after the first visit of a page
    started = time.perf_counter()
    open_page(page, f"/jobs/{long_job}")
    job_s = time.perf_counter() - started
    curve = client.get(f"/v1/jobs/{long_job}/curve", params={"max_points": 1000}).json()
    drawn = points_of(page, "#curve", series="best")
    assert drawn == [len(curve["series"]["best"]["value"])] and drawn[0] <= 1000
    assert page.inner_text("#range") == "9976–10000 of 10000"
    page.screenshot(path=ARTIFACTS / "long-job.png", full_page=True)
    print(f"jobs page with {total} jobs: {jobs_s:.2f} s; job page with 10,000 iterations: {job_s:.2f} s")
    assert jobs_s < 10 and job_s < 10, "a page took more than 10 s to draw"


# -- polsearch plot (matplotlib) ---------------------------------------------------------------
@pytest.fixture(scope="module")
def matplotlib_available() -> None:
    if importlib.util.find_spec("matplotlib") is None:
        if os.environ.get("CI"):
            pytest.fail("CI is set and the plot tests need matplotlib (the 'plot' extra)")
        pytest.skip("matplotlib is not installed (the 'plot' extra)")


def test_plot_job_writes_the_learning_curve(matplotlib_available, server, client, hover_job, tmp_path):
    from matplotlib.image import imread

    from polsearch.service.cli.plotting import learning_curve_figure, plot_job

    out = plot_job(server.url, hover_job["id"], ARTIFACTS / "plot-curve.png")
    height, width, _ = imread(out).shape
    assert (width, height) == (12 * 120, int(4.5 * 120))
    curve = client.get(f"/v1/jobs/{hover_job['id']}/curve").json()
    figure = learning_curve_figure(hover_job, curve)
    by_evaluations = {line.get_label(): line for line in figure.axes[0].lines}
    incumbent = by_evaluations["incumbent"]
    assert list(incumbent.get_xdata()) == curve["series"]["incumbent"]["evaluations"]
    assert list(incumbent.get_ydata()) == curve["series"]["incumbent"]["value"]
    assert len(figure.axes[1].lines) == 5


def test_plot_job_writes_the_hover_flight(matplotlib_available, server, client, hover_job, tmp_path):
    from matplotlib.image import imread

    from polsearch.service.cli.plotting import flight_figure, plot_job

    out = plot_job(server.url, hover_job["id"], ARTIFACTS / "plot-flight.png", replay_seed=2)
    assert imread(out).shape[:2] == (8 * 120, 12 * 120)
    replay = client.get(f"/v1/jobs/{hover_job['id']}/replay", params={"seed": 2}).json()
    figure = flight_figure(hover_job, replay)
    position, track, attitude, controls = figure.axes
    assert [len(line.get_xdata()) for line in position.lines] == [len(replay["t"])] * 3
    assert list(track.lines[0].get_xdata()) == replay["track_m"]["east"]
    assert len(controls.lines) == 4 and len(attitude.lines) == 3


def test_plot_job_reports_what_is_wrong(matplotlib_available, server, tmp_path, database_url):
    from polsearch.service.cli.client import ClientError
    from polsearch.service.cli.plotting import PlotError, plot_job

    with pytest.raises(PlotError, match="file type"):
        plot_job(server.url, 1, tmp_path / "curve.xyz")
    with pytest.raises(ClientError) as missing:
        plot_job(server.url, 999999, tmp_path / "curve.png")
    assert missing.value.status_code == 404
    (sphere,) = insert_jobs(database_url, 1)
    with pytest.raises(ClientError) as conflict:
        plot_job(server.url, sphere, tmp_path / "flight.png", replay_seed=0)
    assert conflict.value.status_code == 409 and "helicopter" in conflict.value.message


def test_cli_plot_writes_png_files_and_reports_errors_in_one_line(matplotlib_available, server, hover_job,
                                                                  tmp_path, capsys):
    from matplotlib.image import imread

    from polsearch.service.cli.main import main

    curve, flight = tmp_path / "curve.png", tmp_path / "flight.png"
    assert main(["--url", server.url, "plot", str(hover_job["id"]), "-o", str(curve)]) == 0
    assert main(["--url", server.url, "plot", str(hover_job["id"]), "-o", str(flight), "--replay", "3"]) == 0
    assert imread(curve).shape[:2] == (int(4.5 * 120), 12 * 120)
    assert imread(flight).shape[:2] == (8 * 120, 12 * 120)
    capsys.readouterr()
    assert main(["--url", server.url, "plot", str(hover_job["id"]), "-o", str(tmp_path / "c.xyz")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("polsearch: error: output") and "file type" in error and "\n" not in error
    assert main(["--url", server.url, "plot", "999999", "-o", str(curve)]) == 2
    assert "404" in capsys.readouterr().err


def test_study_page_draws_bands_tables_and_the_profile(page, client):
    spec = {"name": "dash-study", "objective": {"name": "sphere", "params": {"dimension": 3, "noise": 0.5}},
            "pegasus": {"scenarios": 2, "validation": 2}, "budget": {"max_iterations": 4}, "seeds": [0, 1, 2],
            "arms": [{"name": "cmaes", "algorithm": {"name": "cmaes", "params": {"popsize": 4}}},
                     {"name": "cem", "algorithm": {"name": "cem", "params": {"popsize": 6}}}],
            "target": -30.0, "bootstrap": 200}
    study = client.post("/v1/studies", json=spec).raise_for_status().json()
    for job in study["jobs"]:
        wait_for(client, job["id"], timeout_s=120)
    open_page(page, f"/studies/{study['id']}")
    page.wait_for_function("() => document.querySelector('#state .badge').dataset.state === 'succeeded'")
    assert points_of(page, "#curves") == [50, 50]
    assert points_of(page, "#curves", role="band") == [50] * 4  # each arm's band: its upper and lower edge
    assert page.locator("#curves .scatterlayer .trace").count() == 6
    assert page.locator("#arms tbody tr").count() == 2
    assert page.locator("#pairs tbody tr").count() == 1
    assert points_of(page, "#profile") == [201, 201]
    assert page.locator("#jobs tbody tr").count() == 6
    results = client.get(f"/v1/studies/{study['id']}/results").json()
    shown = page.locator('#arms tbody tr[data-arm="cem"] td').nth(3).inner_text()
    assert float(shown) == pytest.approx(next(a for a in results["arms"] if a["name"] == "cem")["mean"], rel=1e-3)
    readout = hover_readout(page, "#curves", 0.4)  # where both arms have run
    assert "cmaes" in readout and "cem" in readout and "quartiles" in readout
    # the log scale: sphere values are negative, so the axis shows -value, reversed (up is still better)
    assert value_axis(page, "#curves") == {"type": "linear", "title": "validation value", "reversed": False}
    page.check("#log-y")
    assert value_axis(page, "#curves") == {"type": "log", "reversed": True,
                                           "title": "−validation value (log scale, up is better)"}
    median = results["curves"]["cem"]["evaluations"]["median"]
    drawn = page.evaluate("document.getElementById('curves').data.find((t) => t.meta.role === 'line' "
                          "&& t.meta.series === 'cem').y")
    assert drawn == [-v if v is not None else None for v in median]
    assert page.evaluate("""[PSChart.logScale([-90, -0.03], "r").f(-0.03), PSChart.logScale([1, 5], "r").f(5),
                             PSChart.logScale([-1, 2], "r").f(-1), PSChart.logScale([-1, 2], "r").f(2)]""") == [
        0.03, 5, 3, None]
    page.uncheck("#log-y")
    assert value_axis(page, "#curves")["type"] == "linear"
    page.select_option("#x-axis", "wall_s")
    assert points_of(page, "#curves") == [50, 50]
    assert page.locator("#cancel").is_hidden()
    page.screenshot(path=ARTIFACTS / "study.png", full_page=True)

    open_page(page, "/")
    link = page.locator(f'tr[data-job-id="{study["jobs"][0]["id"]}"] a.study-link')
    assert link.get_attribute("href") == f"/studies/{study['id']}"
    open_page(page, "/studies")
    assert page.locator(f'tr[data-study-id="{study["id"]}"]').get_attribute("data-state") == "succeeded"


def test_sweep_page_draws_the_rungs_the_parallel_coordinates_and_the_leaderboard(page, client):
    spec = json.loads((ROOT / "examples" / "sweep-sphere.json").read_text())
    sweep = client.post("/v1/sweeps", json=spec).raise_for_status().json()
    deadline = time.monotonic() + 120
    while client.get(f"/v1/sweeps/{sweep['id']}").json()["state"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    results = client.get(f"/v1/sweeps/{sweep['id']}/results").json()
    open_page(page, f"/sweeps/{sweep['id']}")
    page.wait_for_function("() => document.querySelector('#state .badge').dataset.state === 'succeeded'")
    assert page.locator("#leaderboard tbody tr").count() == len(results["leaderboard"]) == 12
    leader = results["leaderboard"][0]
    first = page.locator("#leaderboard tbody tr").first
    assert first.get_attribute("data-config") == str(leader["config"])
    assert float(first.locator("td").nth(3).inner_text()) == pytest.approx(leader["mean"], rel=1e-3)
    judged = {e["config"]: 0 for r in results["rungs"] for e in r["entries"]}
    for rung in results["rungs"]:
        for entry in rung["entries"]:
            judged[entry["config"]] += entry["judged"]
    drawn = page.eval_on_selector("#rungs", "(c) => c.data.map((t) => [t.meta.series, t.y.length, t.visible])")
    assert sorted(n for _, n, _ in drawn) == sorted(judged.values())
    assert sum(visible is True for _, _, visible in drawn) == 10  # the leaders; the rest switched off
    assert json.loads(page.locator("#parallel").get_attribute("data-axes")) == ["log10 sigma0", "popsize", "rung",
                                                                                  "value"]
    lines = page.eval_on_selector("#parallel", "(c) => c.data.map((t) => t.x.filter((x) => x === null).length)")
    assert sum(lines) == 12  # one polyline per judged configuration
    assert page.locator("#best-spec").get_attribute("href") == f"/v1/sweeps/{sweep['id']}/best-spec"
    assert page.locator("#cancel").is_hidden()
    page.screenshot(path=ARTIFACTS / "sweep.png", full_page=True)
    open_page(page, "/sweeps")
    assert page.locator(f'tr[data-sweep-id="{sweep["id"]}"]').get_attribute("data-state") == "succeeded"
