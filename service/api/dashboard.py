"""The dashboard: HTML pages at ``/``, their bundled assets, and the read-only data they poll.

Pages (plain HTML, CSS and JavaScript from ``service/api/static``; no CDN, no build step; the charts are drawn
by plotly.js as the ``plotly`` Python package ships it, served at ``/static/vendor/plotly.min.js``):

- ``/``                   jobs table, filter by state, live update
- ``/jobs/{id}``          learning curve, progress, spec, best parameters, iterations, cancel
- ``/jobs/{id}/flight``   hover flight of a helicopter job's best gains (``/v1/jobs/{id}/replay``)
- ``/compare?ids=1,2``    learning curves of several jobs on one plot
- ``/studies``            studies table
- ``/studies/{id}``       one study: curves per arm with bands, arms and pairs tables, performance profile
- ``/sweeps``             sweeps table
- ``/sweeps/{id}``        one sweep: values against budget, parallel coordinates of settings, leaderboard
- ``/signin``             the sign-in form (an API key in, a session cookie out; ``service.api.session``)

Each page carries a Content-Security-Policy (:data:`CONTENT_SECURITY_POLICY`): scripts, data and images from
this server only, no inline or evaluated script.

Data beyond the jobs API: ``GET /v1/dashboard/summary`` (job counts by state) and
``GET /v1/jobs/{id}/curve?max_points=N`` (the learning curve downsampled on the server).
"""

from __future__ import annotations

import functools
import gzip
import importlib.resources
import mimetypes
from pathlib import Path

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel

from polsearch.service.storage import dashboard as dashboard_queries, store
from polsearch.service.api.dependencies import JobIdDep, SessionDep, StudyIdDep, SweepIdDep
from polsearch.service.api.schemas import errors

STATIC_DIR = Path(__file__).resolve().parent / "static"
DEFAULT_CURVE_POINTS = 1000
MAX_CURVE_POINTS = 20_000
_NO_CACHE = {"Cache-Control": "no-cache"}
# The pages load nothing from elsewhere and run no inline or evaluated script (plotly.js needs no 'unsafe-eval'
# for its SVG charts). Inline styles stay allowed: plotly.js adds its stylesheet as a <style> element, and the
# pages' markup has a few style attributes. img-src data: and blob: for the chart's PNG download.
CONTENT_SECURITY_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
                           "img-src 'self' data: blob:; connect-src 'self'; font-src 'self'; object-src 'none'; "
                           "base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
_PAGE_HEADERS = {**_NO_CACHE, "Content-Security-Policy": CONTENT_SECURITY_POLICY, "X-Content-Type-Options": "nosniff"}
# plotly.js changes only when the plotly package does: a week in the browser's cache, then revalidated.
_VENDOR_HEADERS = {"Cache-Control": "public, max-age=604800", "X-Content-Type-Options": "nosniff",
                   "Vary": "Accept-Encoding"}

router = APIRouter()


class Summary(BaseModel):
    """How many jobs there are, in total and in each state."""

    total: int
    states: dict[str, int]


class CurvePoints(BaseModel):
    """One downsampled series: parallel lists, one entry per kept iteration."""

    index: list[int]
    evaluations: list[int]
    elapsed_s: list[float]
    value: list[float]


class Curve(BaseModel):
    """A job's learning curve with at most ``max_points`` points per series."""

    job_id: int
    iterations: int
    max_points: int
    series: dict[str, CurvePoints]


@router.get("/v1/dashboard/summary", response_model=Summary, tags=["dashboard"], responses=errors())
def summary(session: SessionDep) -> Summary:
    """Job counts by state (for the filter of the jobs page)."""
    counts = dashboard_queries.state_counts(session)
    return Summary(total=sum(counts.values()), states=counts)


@router.get("/v1/jobs/{job_id}/curve", response_model=Curve, tags=["dashboard"], responses=errors(404))
def curve(job_id: JobIdDep, session: SessionDep,
          max_points: int = Query(DEFAULT_CURVE_POINTS, ge=4, le=MAX_CURVE_POINTS,
                                  description="most points per series (min-max bucketing above it)")) -> Curve:
    """Best, mean, incumbent, validation and best-so-far against evaluations and wall time, downsampled."""
    return Curve(**dashboard_queries.learning_curve(session, job_id=job_id, max_points=max_points))


def _page(name: str) -> FileResponse:
    return FileResponse(STATIC_DIR / name, media_type="text/html", headers=_PAGE_HEADERS)


@router.get("/", include_in_schema=False)
def jobs_page() -> FileResponse:
    """The jobs table."""
    return _page("index.html")


@router.get("/jobs/{job_id}", include_in_schema=False)
def job_page(job_id: JobIdDep) -> FileResponse:
    """One job: curve, progress, spec, best parameters, iterations."""
    return _page("job.html")


@router.get("/jobs/{job_id}/flight", include_in_schema=False)
def flight_page(job_id: JobIdDep) -> FileResponse:
    """The hover flight of a helicopter job's best controller."""
    return _page("flight.html")


@router.get("/compare", include_in_schema=False)
def compare_page() -> FileResponse:
    """Learning curves of several jobs on one plot."""
    return _page("compare.html")


@router.get("/studies", include_in_schema=False)
def studies_page() -> FileResponse:
    """The studies table."""
    return _page("studies.html")


@router.get("/studies/{study_id}", include_in_schema=False)
def study_page(study_id: StudyIdDep) -> FileResponse:
    """One study: curves with bands, the arms and pairwise tables, the performance profile, its jobs."""
    return _page("study.html")


@router.get("/sweeps", include_in_schema=False)
def sweeps_page() -> FileResponse:
    """The sweeps table."""
    return _page("sweeps.html")


@router.get("/signin", include_in_schema=False)
def signin_page() -> FileResponse:
    """The sign-in form: an API key in, a session cookie out (``POST /v1/session``)."""
    return _page("signin.html")


@router.get("/sweeps/{sweep_id}", include_in_schema=False)
def sweep_page(sweep_id: SweepIdDep) -> FileResponse:
    """One sweep: values against budget per configuration, parallel coordinates, the leaderboard."""
    return _page("sweep.html")


def plotly_bundle() -> Path:
    """Where the installed ``plotly`` package keeps its plotly.js bundle (404 when it is missing)."""
    try:
        path = Path(str(importlib.resources.files("plotly") / "package_data" / "plotly.min.js"))
    except ModuleNotFoundError:
        raise store.NotFound("plotly.js: the Python package plotly is not installed") from None
    if not path.is_file():
        raise store.NotFound(f"plotly.js: no {path}")
    return path


@functools.lru_cache(maxsize=1)
def _gzipped(path: Path, size: int, mtime_ns: int) -> bytes:
    """``path`` compressed once per version of the file (4.8 MB of plotly.js are 1.4 MB gzipped)."""
    return gzip.compress(path.read_bytes(), compresslevel=6, mtime=0)


# Declared before /static/{path:path}, which would answer 404 for a file that is not in service/api/static.
@router.get("/static/vendor/plotly.min.js", include_in_schema=False)
def plotly_js(request: Request) -> Response:
    """plotly.js from the installed ``plotly`` package, gzipped when the browser accepts it."""
    path = plotly_bundle()
    if "gzip" in request.headers.get("accept-encoding", "").lower():
        stat = path.stat()
        return Response(_gzipped(path, stat.st_size, stat.st_mtime_ns), media_type="text/javascript",
                        headers={**_VENDOR_HEADERS, "Content-Encoding": "gzip"})
    return FileResponse(path, media_type="text/javascript", headers=_VENDOR_HEADERS)


@router.get("/static/{path:path}", include_in_schema=False)
def static_file(path: str) -> FileResponse:
    """A bundled asset; nothing outside ``service/api/static`` is ever served."""
    try:
        target = (STATIC_DIR / path).resolve()
    except (OSError, ValueError):  # a NUL byte, a name too long: no such asset
        raise store.NotFound(f"no asset {path!r}") from None
    if not target.is_relative_to(STATIC_DIR) or not target.is_file():
        raise store.NotFound(f"no asset {path!r}")
    media_type = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
    return FileResponse(target, media_type=media_type, headers=_NO_CACHE)


# Every route above outside the OpenAPI schema: the HTML pages and the assets, which carry no data (their
# data calls are reads under /v1), so service.api.auth leaves them open under POLSEARCH_PROTECT_READS.
PAGE_ROUTES = frozenset(route.path for route in router.routes if not getattr(route, "include_in_schema", True))
