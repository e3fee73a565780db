"""Dependencies of the route handlers: database session, settings, registry, write access, job and study ids.

Those that only read the request are ``async``: FastAPI runs a plain function
dependency in a worker thread, a hand-off that costs more than such a
dependency's work. Only the session (database I/O) stays in the thread pool.
"""

from __future__ import annotations

import hmac
from typing import Annotated, Iterator

from fastapi import Depends, HTTPException, Query, Request
from sqlalchemy.orm import Session, sessionmaker

from polsearch.service.config import Settings
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.storage.store import NotFound


# The largest id, offset or count a request may carry: far beyond any stored row, well inside
# the 64-bit integers of SQLite and PostgreSQL (a larger one is a 422, never an overflow).
MAX_REQUEST_INTEGER = 2**53
# The longest job id in a path: more digits than MAX_REQUEST_INTEGER has is no job.
_MAX_ID_DIGITS = len(str(MAX_REQUEST_INTEGER))


def get_session(request: Request) -> Iterator[Session]:
    """One session per request, closed (and rolled back if uncommitted) afterwards."""
    with request.app.state.sessions() as session:
        yield session


async def get_sessions(request: Request) -> sessionmaker[Session]:
    """The session factory, for a handler that opens its session in its own thread (one hand-off, not three)."""
    return request.app.state.sessions


async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    return request.app.state.settings


async def get_registry(request: Request) -> ObjectiveRegistry:
    """The objective registry of this service."""
    return request.app.state.registry


def require_write_access(request: Request, settings: Annotated[Settings, Depends(get_settings)]) -> None:
    """With ``POLSEARCH_API_TOKEN`` set, a mutating request needs ``Authorization: Bearer <token>``."""
    if not settings.api_token:
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    # bytes, not str: compare_digest refuses a non-ASCII str, and any header byte may come in
    given = token.strip().encode("utf-8", "surrogateescape")
    if scheme.lower() != "bearer" or not hmac.compare_digest(given, settings.api_token.encode("utf-8")):
        raise HTTPException(status_code=401, detail="missing or wrong API token (Authorization: Bearer <token>)",
                            headers={"WWW-Authenticate": "Bearer"})


async def _write_access(request: Request, settings: Annotated[Settings, Depends(get_settings)]) -> None:
    """:func:`require_write_access` as a dependency that runs in the event loop."""
    require_write_access(request, settings)


def _path_id(text: str, what: str) -> int:
    """The integer id in a path; anything else names no ``what`` (404, not 422)."""
    if not (text.isascii() and text.isdigit()) or len(text) > _MAX_ID_DIGITS or int(text) > MAX_REQUEST_INTEGER:
        raise NotFound(f"{what} {text} not found")
    return int(text)


async def job_id_of(job_id: str) -> int:
    """The job id in the path (404 for anything that is not one)."""
    return _path_id(job_id, "job")


async def study_id_of(study_id: str) -> int:
    """The study id in the path (404 for anything that is not one)."""
    return _path_id(study_id, "study")


async def sweep_id_of(sweep_id: str) -> int:
    """The sweep id in the path (404 for anything that is not one)."""
    return _path_id(sweep_id, "sweep")


SessionDep = Annotated[Session, Depends(get_session)]
SessionsDep = Annotated[sessionmaker[Session], Depends(get_sessions)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
RegistryDep = Annotated[ObjectiveRegistry, Depends(get_registry)]
JobIdDep = Annotated[int, Depends(job_id_of)]
StudyIdDep = Annotated[int, Depends(study_id_of)]
SweepIdDep = Annotated[int, Depends(sweep_id_of)]
WriteAccess = [Depends(_write_access)]
Offset = Annotated[int, Query(ge=0, le=MAX_REQUEST_INTEGER, description="rows to skip")]
