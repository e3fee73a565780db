"""The FastAPI application: one router per resource, error handlers and the state they share.

Error contract: bad input is a 422 whose ``detail`` is a list of
``{loc, msg, type}`` naming the field (the same shape FastAPI uses for
schema errors); an unknown job is a 404, an operation that does not fit
the job's state a 409, and so is a job whose stored state cannot be used; a
caller without a valid key is a 401, one whose role or ownership falls short a 403
(``polsearch.service.errors``, mapped here once: :data:`ERROR_STATUS`). None of them
changes stored data.
"""

from __future__ import annotations

import functools
import logging
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError

from polsearch.common.jsonable import jsonable

from polsearch.service.api import (algorithms, asktell, dashboard, evaluate, health, jobs, keys, metrics, objectives,
                                   replay, session, studies, sweeps, workers)
from polsearch.service.api.auth import AuthState, authorize
from polsearch.service.api.metrics import RequestMetrics, app_registry
from polsearch.service.api.openapi import service_openapi
from polsearch.service.config import Settings
from polsearch.service.storage.db import session_factory
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.api.security import BodySizeLimit, limit_active_jobs
from polsearch.service.errors import BadInput, BadState, Conflict, Forbidden, NotFound, ServiceError


log = logging.getLogger("polsearch.api")


def database_problem(exc: OperationalError) -> str:
    """What a client may know of a database failure: its kind, never its text (hosts, users, SQL)."""
    text = str(exc.orig if exc.orig is not None else exc).lower()
    if "readonly" in text or "read-only" in text or "read only" in text:
        return "the database is read-only"
    if "full" in text or "no space" in text:
        return "the database's disk is full"
    return "the database is unavailable"


async def _database_error(_request: Request, exc: OperationalError) -> JSONResponse:
    """503: the database could not do it (the transaction was rolled back, nothing stored changed)."""
    log.error("database error: %s", exc)
    return JSONResponse(status_code=503, content={
        "detail": f"{database_problem(exc)}: nothing was changed; retry later (the service log has the details)"})


async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
    """Starlette's errors; a 405's ``Allow`` lists the methods of every route of the path, not of the first one."""
    if exc.status_code == 405:
        allowed = {method for route in request.app.routes
                   if route.matches(request.scope)[0] in (Match.PARTIAL, Match.FULL)
                   for method in getattr(route, "methods", None) or ()} - {"HEAD"}
        exc.headers = {**(exc.headers or {}), "Allow": ", ".join(sorted(allowed))}
    return await http_exception_handler(request, exc)


async def _schema_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    detail = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", ""),
               "input": jsonable(e.get("input"), non_finite=str)} for e in exc.errors()]
    return JSONResponse(status_code=422, content={"detail": detail})


async def _bad_input(_request: Request, exc: BadInput) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": [
        {"loc": ["body", *exc.loc], "msg": exc.message, "type": "value_error"}]})


# The one place where the service's refusals (service.errors) become statuses; BadInput has its own body.
ERROR_STATUS: dict[type[ServiceError], int] = {NotFound: 404, Conflict: 409, BadState: 409, Forbidden: 403}


async def _refusal(_request: Request, exc: ServiceError) -> JSONResponse:
    status = next(ERROR_STATUS[kind] for kind in type(exc).__mro__ if kind in ERROR_STATUS)
    return JSONResponse(status_code=status, content={"detail": str(exc)})


def create_app(*, settings: Settings, engine: Engine, registry: ObjectiveRegistry,
               evaluate_pool: Any = None) -> FastAPI:
    """The API over ``engine`` (whose schema the caller has prepared); OpenAPI docs at ``/docs``.

    ``evaluate_pool`` runs ``POST /v1/evaluate``; without one it runs in the API process.
    """
    app = FastAPI(title="polsearch", version="0.1.0",
                  description="Derivative-free optimization and policy search as a service.",
                  dependencies=[Depends(authorize)])  # who calls, and whether its role allows it (service.api.auth)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_request_bytes)
    app.state.metrics = app_registry(session_factory(engine), settings.lease_s)
    app.add_middleware(RequestMetrics, registry=app.state.metrics)  # outermost: also counts 413s and 401s
    app.state.settings = settings
    app.state.auth = AuthState(settings, app.state.metrics)
    app.state.engine = engine
    app.state.sessions = session_factory(engine)
    app.state.registry = registry
    app.state.evaluate_pool = evaluate_pool
    app.include_router(health.router)
    app.include_router(algorithms.router)
    app.include_router(objectives.router)
    app.include_router(jobs.router, dependencies=[Depends(limit_active_jobs)])  # 429 on POST /v1/jobs at the cap
    app.include_router(studies.router)
    app.include_router(sweeps.router)
    app.include_router(asktell.router)
    app.include_router(evaluate.router)
    app.include_router(replay.router)
    app.include_router(dashboard.router)
    app.include_router(workers.router)
    app.include_router(keys.router)
    app.include_router(session.router)
    app.include_router(metrics.router)
    app.openapi = functools.partial(service_openapi, app, registry)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(OperationalError, _database_error)
    app.add_exception_handler(RequestValidationError, _schema_error)
    app.add_exception_handler(BadInput, _bad_input)
    for error in ERROR_STATUS:
        app.add_exception_handler(error, _refusal)
    return app
