"""``/v1/keys``: create, list and revoke API keys (the admin role only; ``polsearch keys`` does it without a server).

A key is shown once, in the answer that creates it; the database keeps its SHA-256 and its public
prefix. A revoked key is refused from the next request on, by every server process of the database.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal

from fastapi import APIRouter
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from polsearch.service.api.auth import AdminAccess, PrincipalDep
from polsearch.service.api.dependencies import KeyIdDep, SessionDep
from polsearch.service.api.schemas import as_utc, errors
from polsearch.service.auth.roles import ROLES
from polsearch.service.storage import keys
from polsearch.service.storage.models import ApiKeyModel, utcnow

router = APIRouter(prefix="/v1/keys", tags=["keys"], dependencies=AdminAccess)

# What a key's name may be: it becomes the owner of jobs, is shown in lists and filters them (?owner=).
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,99}$"
Role = Literal[ROLES]  # type: ignore[valid-type]


def _naive_utc(value: dt.datetime) -> dt.datetime:
    """An aware datetime as naive UTC (the database's convention); a naive one is taken as UTC."""
    return value.astimezone(dt.timezone.utc).replace(tzinfo=None) if value.tzinfo else value


def _in_future(value: dt.datetime) -> dt.datetime:
    value = _naive_utc(value)
    if value <= utcnow():
        raise ValueError("must be in the future")
    return value


class KeyRequest(BaseModel):
    """A key to create: its name (the owner of what it creates), its role, and optionally when it expires."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=NAME_PATTERN, description="letters, digits and . _ @ -, at most 100")
    role: Role = Field(description="read: reads; submit: also creates, and changes its own; admin: everything")
    expires_at: Annotated[dt.datetime, AfterValidator(_in_future)] | None = Field(
        None, description="when the key stops working (ISO 8601; without an offset, UTC); none: never")


class KeyPublic(BaseModel):
    """A key as listed: everything but the secret (its ``prefix`` is the public start of the key)."""

    id: int
    name: str
    role: str
    prefix: str
    active: bool
    created_at: dt.datetime
    created_by: str | None
    expires_at: dt.datetime | None
    revoked_at: dt.datetime | None
    revoked_by: str | None


class KeyCreated(KeyPublic):
    """A new key, with the key itself: shown this once, stored nowhere."""

    key: str = Field(description="send it as 'Authorization: Bearer <key>'; it cannot be shown again")


def key_public(key: ApiKeyModel) -> KeyPublic:
    """The listing of ``key``."""
    return KeyPublic(id=key.id, name=key.name, role=key.role, prefix=key.prefix, active=keys.is_active(key, utcnow()),
                     created_at=as_utc(key.created_at), created_by=key.created_by, expires_at=as_utc(key.expires_at),
                     revoked_at=as_utc(key.revoked_at), revoked_by=key.revoked_by)


@router.get("", response_model=list[KeyPublic], responses=errors())
def list_keys(session: SessionDep) -> list[KeyPublic]:
    """Every key, oldest first, revoked ones included."""
    return [key_public(key) for key in keys.list_keys(session)]


@router.post("", status_code=201, response_model=KeyCreated, responses=errors(400, 413))
def create_key(body: KeyRequest, session: SessionDep, principal: PrincipalDep) -> KeyCreated:
    """Create a key; the answer holds the key, which is never shown again."""
    row, secret = keys.create_key(session, name=body.name, role=body.role, expires_at=body.expires_at,
                                  created_by=principal.name)
    return KeyCreated(**key_public(row).model_dump(), key=secret)


@router.post("/{key_id}/revoke", response_model=KeyPublic, responses=errors(404, 409))
def revoke_key(key_id: KeyIdDep, session: SessionDep, principal: PrincipalDep) -> KeyPublic:
    """Revoke a key, and every dashboard sign-in made with it (409 if it was revoked before)."""
    return key_public(keys.revoke_key(session, key_id=key_id, revoked_by=principal.name))
