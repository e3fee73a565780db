"""Dependencies of the route handlers: database session, settings, registry, job, study and sweep ids.

Who may call a route is ``service.api.auth``'s.

Those that only read the request are ``async``: FastAPI runs a plain function
dependency in a worker thread, a hand-off that costs more than such a
dependency's work. Only the session (database I/O) stays in the thread pool.
"""

from __future__ import annotations

from typing import Annotated, Iterator

from fastapi import Depends, Query, Request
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


async def key_id_of(key_id: str) -> int:
    """The API key id in the path (404 for anything that is not one)."""
    return _path_id(key_id, "key")


SessionDep = Annotated[Session, Depends(get_session)]
SessionsDep = Annotated[sessionmaker[Session], Depends(get_sessions)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
RegistryDep = Annotated[ObjectiveRegistry, Depends(get_registry)]
JobIdDep = Annotated[int, Depends(job_id_of)]
StudyIdDep = Annotated[int, Depends(study_id_of)]
SweepIdDep = Annotated[int, Depends(sweep_id_of)]
KeyIdDep = Annotated[int, Depends(key_id_of)]
OwnerFilter = Annotated[str | None, Query(max_length=100, description="only those of this owner (an API key's name)")]
Offset = Annotated[int, Query(ge=0, le=MAX_REQUEST_INTEGER, description="rows to skip")]
