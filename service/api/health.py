"""``GET /healthz``: liveness plus the database's reachability and schema revision."""

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.storage.db import current_revision
from service.api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(request: Request) -> Health | JSONResponse:
    """``ok`` with the schema revision, or 503 when the database does not answer."""
    try:
        revision = current_revision(request.app.state.engine)
    except Exception as exc:
        body = Health(status="unavailable", database=f"{type(exc).__name__}: {exc}", schema_revision=None)
        return JSONResponse(status_code=503, content=body.model_dump())
    return Health(status="ok", database="ok", schema_revision=revision)
