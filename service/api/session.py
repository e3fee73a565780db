"""``/v1/session``: the dashboard's sign-in (a key in, a session cookie out), who is signed in, sign-out.

The cookie holds an opaque random value whose SHA-256 is the session's row; it is ``HttpOnly``
(no script reads it), ``SameSite=Strict`` (no other site's page sends it), ``Secure`` when the
request came over https, and expires with the session. The dashboard sends the session's CSRF token
(``GET /v1/session`` gives it to its own pages only: a cross-site page cannot read the answer) with
every change it asks for. These routes authenticate themselves (``service.api.auth`` leaves them open).
"""

from __future__ import annotations

import datetime as dt
import json

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from polsearch.service.api.auth import (SESSION_COOKIE, auth_required, authenticate, check_rate, check_same_origin,
                                        principal_of_key, same_origin)
from polsearch.service.api.schemas import as_utc, errors
from polsearch.service.auth import credentials
from polsearch.service.config import Settings
from polsearch.service.errors import BadInput, Conflict, Forbidden
from polsearch.service.storage import keys
from polsearch.service.storage.models import SessionModel

router = APIRouter(prefix="/v1/session", tags=["session"])

_SIGN_IN_BODY = {"required": True, "content": {"application/json": {"schema": {
    "type": "object", "required": ["key"], "additionalProperties": False,
    "properties": {"key": {"type": "string", "description": "an API key (or POLSEARCH_API_TOKEN)"}}}}}}


class SessionPublic(BaseModel):
    """Who the caller is, and whether this server asks for a key at all."""

    auth_required: bool = Field(description="false: authentication is off, everyone may do everything")
    protect_reads: bool
    authenticated: bool
    name: str | None = None
    role: str | None = None
    via: str = Field(description="open, anonymous, token, key or session")
    expires_at: dt.datetime | None = Field(None, description="when the sign-in ends (sessions only)")
    csrf_token: str | None = Field(None, description="send it as X-CSRF-Token with every change (sessions only)")


def _public(request: Request, *, name: str | None, role: str | None, via: str, row: SessionModel | None = None,
            required: bool | None = None) -> SessionPublic:
    settings: Settings = request.app.state.settings
    return SessionPublic(auth_required=auth_required(request) if required is None else required,
                         protect_reads=settings.protect_reads, authenticated=role is not None and via != "open",
                         name=name, role=role, via=via, expires_at=None if row is None else as_utc(row.expires_at),
                         csrf_token=None if row is None else row.csrf_token)


def _key_of_body(body: bytes) -> str:
    """The ``key`` of a sign-in body; a 422 that never repeats what was sent (it may be a key)."""
    try:
        data = json.loads(body)
    except (ValueError, UnicodeDecodeError):
        raise BadInput(("key",), "the body must be a JSON object {\"key\": \"...\"}") from None
    if not isinstance(data, dict) or set(data) != {"key"} or not isinstance(data["key"], str) or not data["key"]:
        raise BadInput(("key",), "the body must be a JSON object with exactly one field, key, a non-empty string")
    return data["key"]


# The body is read by hand (so that no 422 repeats it), which FastAPI cannot see: its 422 is declared here.
_BAD_BODY = {422: {"description": "Validation Error",
                   "content": {"application/json": {"schema": {"$ref": "#/components/schemas/HTTPValidationError"}}}}}


@router.post("", response_model=SessionPublic, responses={**errors(409, 413), **_BAD_BODY},
             openapi_extra={"requestBody": _SIGN_IN_BODY})
async def sign_in(request: Request, response: Response) -> SessionPublic:
    """Sign in with a key: sets the session cookie; the answer holds the session's CSRF token."""
    body = await request.body()
    return await run_in_threadpool(_sign_in, request, response, body)  # its database calls leave the event loop


def _sign_in(request: Request, response: Response, body: bytes) -> SessionPublic:
    if not auth_required(request):
        raise Conflict("this server asks for no key (no POLSEARCH_API_TOKEN, no API key): there is nothing to sign in to")
    origin = request.headers.get("origin")
    if origin is not None and not same_origin(origin, request):  # a browser's; other clients send none
        raise Forbidden("cross-origin sign-in refused (Origin)")
    check_rate(request)
    credential = _key_of_body(body)
    principal, key = principal_of_key(request, credential)
    settings: Settings = request.app.state.settings
    with request.app.state.sessions() as session:
        row, token = keys.create_session(session, key=key, credential_hash=credentials.digest(credential),
                                         name=principal.name, role=principal.role, ttl_s=settings.session_ttl_s)
    max_age = max(1, int((row.expires_at - row.created_at).total_seconds()))
    response.set_cookie(SESSION_COOKIE, token, max_age=max_age, path="/", httponly=True, samesite="strict",
                        secure=request.url.scheme == "https")
    return _public(request, name=row.name, role=row.role, via="session", row=row, required=True)


@router.get("", response_model=SessionPublic, responses=errors())
def whoami(request: Request) -> SessionPublic:
    """Who the caller is (by its bearer key or session cookie), and for a session its CSRF token and expiry."""
    if not auth_required(request):
        return _public(request, name=None, role="admin", via="open", required=False)
    principal = authenticate(request)
    row = None
    if principal.session_id is not None:
        with request.app.state.sessions() as session:
            row = keys.get_session(session, session_id=principal.session_id)
    return _public(request, name=principal.name, role=principal.role, via=principal.via, row=row, required=True)


@router.delete("", status_code=204, responses=errors())
def sign_out(request: Request) -> Response:
    """End the caller's session (from the next request on, in every server process) and clear its cookie."""
    principal = authenticate(request) if auth_required(request) else None
    if principal is not None and principal.session_id is not None:
        check_same_origin(request, principal)
        with request.app.state.sessions() as session:
            keys.end_session(session, session_id=principal.session_id)
    answer = Response(status_code=204)
    answer.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict",
                         secure=request.url.scheme == "https")
    return answer
