"""Who may do what: every request's caller (:class:`~service.auth.roles.Principal`), its role, its ownership.

:func:`authorize` runs for every route (an app-wide dependency, so a new route cannot forget it):

- Authentication is on once ``POLSEARCH_API_TOKEN`` or ``POLSEARCH_PROTECT_READS`` is set or an API
  key exists in the database; before that every caller is an admin and nothing is owned (today's
  open, loopback-only default).
- A caller is told by ``Authorization: Bearer <key>`` (an API key, or the token as the built-in
  admin key ``api-token``) or by the dashboard's session cookie. A change asked with the cookie also
  needs the session's CSRF token in ``X-CSRF-Token`` and an ``Origin`` of this server itself.
- Reads need the ``read`` role under protected reads (except ``/healthz``, the sign-in and the
  dashboard's pages and assets, which carry no data); every other method needs ``submit``; the
  key routes need ``admin`` (:data:`AdminAccess`). No valid credential: 401; a role too low: 403
  naming the role needed.
- What a ``submit`` caller cancels, deletes, continues or drives must be its own
  (:data:`OwnJob`, :data:`OwnStudy`, :data:`OwnSweep`, :func:`require_owner`).
- Failed authentications are counted per client address (:class:`~service.auth.rate_limit.FailureLimiter`):
  past the limit, requests with credentials get 429 with ``Retry-After``. Credentials never reach a
  log line or an answer; the audit log (``polsearch.audit``) names the caller of every change.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Annotated, Callable
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Request
from prometheus_client import CollectorRegistry, Counter
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from polsearch.service.api.dashboard import PAGE_ROUTES
from polsearch.service.api.dependencies import JobIdDep, SessionsDep, StudyIdDep, SweepIdDep
from polsearch.service.auth import credentials
from polsearch.service.auth.rate_limit import FailureLimiter
from polsearch.service.auth.roles import ANONYMOUS, API_TOKEN_NAME, OPEN, Principal
from polsearch.service.config import Settings
from polsearch.service.errors import Forbidden
from polsearch.service.storage import keys, store, studies, sweeps
from polsearch.service.storage.models import ApiKeyModel

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
SESSION_COOKIE = "polsearch_session"
CSRF_HEADER = "X-CSRF-Token"
SESSION_ROUTE = "/v1/session"
# Routes (by template) open to reads whatever the settings: liveness probes, the sign-in, and every page and
# asset of the dashboard (each of its routes outside the API schema, so that a new page cannot be forgotten).
OPEN_READ_ROUTES = frozenset({"/healthz", SESSION_ROUTE}) | PAGE_ROUTES

# How long an open service trusts its last look that no API key exists (a key made elsewhere counts within it).
KEYS_RECHECK_S = 1.0

audit = logging.getLogger("polsearch.audit")


class AuthState:
    """What authentication keeps per app: the failure limiter, its counters, whether keys are known to exist."""

    def __init__(self, settings: Settings, registry: CollectorRegistry) -> None:
        self.limiter = FailureLimiter(settings.auth_failure_limit, settings.auth_failure_window_s)
        self.keys_exist = False  # once true, for good: keys are revoked, never deleted
        self.keys_checked_at = -math.inf
        self.failures = Counter("polsearch_auth_failures_total", "Failed authentications, by reason", ["reason"],
                                registry=registry)
        self.rate_limited = Counter("polsearch_auth_rate_limited_total",
                                    "Requests refused (429) after too many failed authentications from their address",
                                    registry=registry)


def _state(request: Request) -> AuthState:
    return request.app.state.auth


def _required_without_query(request: Request) -> bool | None:
    """:func:`auth_required` when it needs no database query (None when it does)."""
    settings: Settings = request.app.state.settings
    state = _state(request)
    if settings.api_token or settings.protect_reads or state.keys_exist:
        return True
    return False if time.monotonic() - state.keys_checked_at < KEYS_RECHECK_S else None


def auth_required(request: Request) -> bool:
    """Whether callers must say who they are: a token or protected reads are set, or a key exists.

    Without a token or protected reads, whether a key exists is read again at most every
    :data:`KEYS_RECHECK_S`: a first key made by another process turns authentication on within it.
    """
    known = _required_without_query(request)
    if known is not None:
        return known
    state = _state(request)
    with request.app.state.sessions() as session:
        state.keys_exist = keys.any_key(session)
    state.keys_checked_at = time.monotonic()
    return state.keys_exist


def client_address(request: Request) -> str:
    """The caller's address (behind a proxy, the one uvicorn's ``--proxy-headers`` took from it)."""
    return request.client.host if request.client else "unknown"


def unauthenticated(detail: str) -> HTTPException:
    """A 401 asking for a bearer key."""
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": "Bearer"})


def check_rate(request: Request) -> None:
    """429 with ``Retry-After`` while the caller's address is over its failed-authentication limit."""
    state = _state(request)
    wait = state.limiter.retry_after(client_address(request))
    if wait is not None:
        state.rate_limited.inc()
        seconds = max(1, math.ceil(wait))
        raise HTTPException(status_code=429, headers={"Retry-After": str(seconds)},
                            detail=f"too many failed authentications from this address; retry in {seconds} s")


def failed(request: Request, reason: str, detail: str) -> HTTPException:
    """Count a failed authentication (``reason``) against the caller's address; the 401 to raise."""
    state = _state(request)
    state.failures.labels(reason).inc()
    state.limiter.fail(client_address(request))
    return unauthenticated(detail)


_KEY_REFUSALS = {"unknown": "missing or wrong API key (Authorization: Bearer <key>)",
                 "revoked": "this API key was revoked", "expired": "this API key has expired"}


def principal_of_key(request: Request, credential: str) -> tuple[Principal, ApiKeyModel | None]:
    """The caller a key (or the API token) names, with its key row (None for the token); 401 if none."""
    settings: Settings = request.app.state.settings
    if settings.api_token and credentials.same_secret(credential, settings.api_token):
        return Principal(name=API_TOKEN_NAME, role="admin", via="token"), None
    with request.app.state.sessions() as session:
        key, why = keys.key_for(session, credential=credential)
    if key is None:
        raise failed(request, why, _KEY_REFUSALS[why])
    return Principal(name=key.name, role=key.role, via="key"), key


def _without_query(request: Request) -> Principal | None:
    """The caller when no database is needed to tell (no credential, or the API token); None otherwise."""
    header = request.headers.get("authorization")
    if header is None and request.cookies.get(SESSION_COOKIE) is None:
        return ANONYMOUS
    check_rate(request)
    if header is None:
        return None
    scheme, _, credential = header.partition(" ")
    if scheme.lower() != "bearer" or not credential.strip():
        raise failed(request, "malformed", "the Authorization header must be 'Bearer <key>'")
    token = request.app.state.settings.api_token
    if token and credentials.same_secret(credential.strip(), token):
        return Principal(name=API_TOKEN_NAME, role="admin", via="token")
    return None


def authenticate(request: Request) -> Principal:
    """The caller of ``request``: its bearer key, else its session cookie, else anonymous.

    A wrong bearer is a 401 (counted); a cookie of no live session counts as none (it may simply
    have expired).
    """
    known = _without_query(request)
    return known if known is not None else _from_database(request)


def _from_database(request: Request) -> Principal:
    """The caller of a bearer key or a session cookie that :func:`_without_query` could not tell."""
    header = request.headers.get("authorization")
    if header is not None:
        return principal_of_key(request, header.partition(" ")[2].strip())[0]
    settings: Settings = request.app.state.settings
    with request.app.state.sessions() as session:
        row, _key = keys.session_for(session, token=request.cookies[SESSION_COOKIE])
    if row is None or (row.key_id is None and not (
            settings.api_token and credentials.same_digest(settings.api_token, row.credential_hash))):
        return ANONYMOUS  # signed out, expired, its key revoked, or the token it was made with changed
    return Principal(name=row.name, role=row.role, via="session", session_id=row.id, csrf_token=row.csrf_token)


def same_origin(origin: str | None, request: Request) -> bool:
    """Whether ``origin`` (an ``Origin`` header) is this server, as the request's ``Host`` names it."""
    return bool(origin) and urlsplit(origin).netloc.lower() == request.headers.get("host", "").lower()


def check_same_origin(request: Request, principal: Principal) -> None:
    """A change asked with the session cookie: 403 unless it carries the CSRF token and comes from this server."""
    if not same_origin(request.headers.get("origin"), request):
        _state(request).failures.labels("cross_origin").inc()
        raise Forbidden("cross-origin request refused: a change asked with the dashboard's sign-in must come from "
                        "this server's own pages (Origin)")
    given = request.headers.get(CSRF_HEADER, "")
    if not principal.csrf_token or not credentials.same_secret(given, principal.csrf_token):
        _state(request).failures.labels("csrf").inc()
        raise Forbidden(f"missing or wrong CSRF token ({CSRF_HEADER}) for a change asked with the dashboard's "
                        "sign-in")


def require_role(principal: Principal, role: str) -> None:
    """401 without a caller, 403 naming ``role`` when the caller's role is below it."""
    if principal.has(role):
        return
    if principal.role is None:
        raise unauthenticated(f"this needs an API key with the {role} role (Authorization: Bearer <key>)")
    raise Forbidden(f"this needs the {role} role; {principal.name!r} has the {principal.role} role")


async def authorize(request: Request) -> None:
    """App-wide dependency: who the caller is (``request.state.principal``) and whether its role allows the route.

    ``async``: an open service, an anonymous read and the API token are told in the event loop; only a
    key or a session (a database read) goes to the thread pool.
    """
    path = getattr(request.scope.get("route"), "path", None)
    safe = request.method in SAFE_METHODS
    required = _required_without_query(request)
    if required is None:
        required = await run_in_threadpool(auth_required, request)
    if path == SESSION_ROUTE or (safe and path in OPEN_READ_ROUTES):
        request.state.principal = ANONYMOUS if required else OPEN
        return  # the sign-in authenticates itself; the pages carry no data
    if not required:
        request.state.principal = OPEN
        return
    principal = _without_query(request) or await run_in_threadpool(_from_database, request)
    request.state.principal = principal
    if safe:
        if request.app.state.settings.protect_reads:
            require_role(principal, "read")
        return
    if principal.via == "session":
        check_same_origin(request, principal)
    require_role(principal, "admin" if _needs_admin(request.scope.get("route")) else "submit")
    audit.info("%s %s by %s (%s, %s)", request.method, request.url.path, principal.name, principal.role,
               principal.via)


async def get_principal(request: Request) -> Principal:
    """The caller :func:`authorize` found."""
    return getattr(request.state, "principal", OPEN)


PrincipalDep = Annotated[Principal, Depends(get_principal)]


async def _submit(principal: PrincipalDep) -> None:
    require_role(principal, "submit")


async def _admin(principal: PrincipalDep) -> None:
    require_role(principal, "admin")


def _needs_admin(route: object) -> bool:
    """Whether ``route`` declares :data:`AdminAccess` (so that a 403 names the role it needs, not only submit)."""
    dependant = getattr(route, "dependant", None)
    return dependant is not None and any(dep.call is _admin for dep in dependant.dependencies)


SubmitAccess = [Depends(_submit)]
AdminAccess = [Depends(_admin)]


def require_owner(principal: Principal, owner: str | None, what: str) -> None:
    """403 unless the caller may change ``what``, owned by ``owner`` (an admin, or a submit key that owns it)."""
    if not principal.may_change(owner):
        raise Forbidden(f"{what} belongs to {owner!r}; the submit role changes only its own (the admin role "
                        f"changes every one), and {principal.name!r} has the {principal.role} role"
                        if owner is not None else
                        f"{what} was created without a key and belongs to nobody; only the admin role changes it")


def _check_owner(principal: Principal, sessions: SessionsDep, what: str,
                 owner_of: Callable[[Session], str | None]) -> None:
    if principal.has("admin"):
        return  # no query for an admin (or an open service)
    with sessions() as session:
        owner = owner_of(session)
    require_owner(principal, owner, what)


def _own_job(job_id: JobIdDep, principal: PrincipalDep, sessions: SessionsDep) -> None:
    _check_owner(principal, sessions, f"job {job_id}", lambda session: store.get_job(session, job_id=job_id).owner)


def _own_study(study_id: StudyIdDep, principal: PrincipalDep, sessions: SessionsDep) -> None:
    _check_owner(principal, sessions, f"study {study_id}",
                 lambda session: studies.get_study(session, study_id=study_id).owner)


def _own_sweep(sweep_id: SweepIdDep, principal: PrincipalDep, sessions: SessionsDep) -> None:
    _check_owner(principal, sessions, f"sweep {sweep_id}",
                 lambda session: sweeps.get_sweep(session, sweep_id=sweep_id).owner)


# Route dependencies: the submit role, and (below the admin role) ownership of the job, study or sweep in the path.
OwnJob = [*SubmitAccess, Depends(_own_job)]
OwnStudy = [*SubmitAccess, Depends(_own_study)]
OwnSweep = [*SubmitAccess, Depends(_own_sweep)]
