"""Plain database functions for API keys and dashboard sessions (the hashes :mod:`~service.auth.credentials` makes).

Every check reads the database, so a revocation by any process sharing it is seen by the next
request of every other one. Keys are never deleted (their names own jobs); sessions are, a day
after they expired.
"""

from __future__ import annotations

import datetime as dt
from typing import Sequence

from sqlalchemy import delete, exists, select, update
from sqlalchemy.orm import Session

from polsearch.service.auth import credentials
from polsearch.service.errors import Conflict, NotFound
from polsearch.service.storage.models import ApiKeyModel, SessionModel, utcnow

# How long an expired session's row is kept (it answers nothing; it only shows when the sign-in was).
_SESSION_RETENTION = dt.timedelta(days=1)


def create_key(session: Session, *, name: str, role: str, expires_at: dt.datetime | None,
               created_by: str | None) -> tuple[ApiKeyModel, str]:
    """Store a new key; returns its row and the key itself (which is stored nowhere: show it once)."""
    made = credentials.new_key()
    key = ApiKeyModel(name=name, role=role, prefix=made.prefix, secret_hash=made.secret_hash, created_at=utcnow(),
                      created_by=created_by, expires_at=expires_at)
    session.add(key)
    session.commit()
    return key, made.key


def any_key(session: Session) -> bool:
    """Whether any key was ever created (once one was, the service asks every caller for one)."""
    return bool(session.scalar(select(exists().where(ApiKeyModel.id.is_not(None)))))


def list_keys(session: Session) -> Sequence[ApiKeyModel]:
    """Every key, oldest first."""
    return session.scalars(select(ApiKeyModel).order_by(ApiKeyModel.id)).all()


def get_key(session: Session, *, key_id: int) -> ApiKeyModel:
    """The key ``key_id``; :class:`NotFound` if there is none."""
    key = session.get(ApiKeyModel, key_id)
    if key is None:
        raise NotFound(f"key {key_id} not found")
    return key


def find_key(session: Session, *, id_or_prefix: str) -> ApiKeyModel:
    """The key with this id or public prefix (the CLI's ``keys revoke``); :class:`NotFound` otherwise."""
    key = session.scalar(select(ApiKeyModel).where(ApiKeyModel.prefix == id_or_prefix))
    if key is None and id_or_prefix.isdigit():
        key = session.get(ApiKeyModel, int(id_or_prefix))
    if key is None:
        raise NotFound(f"no key with id or prefix {id_or_prefix!r}")
    return key


def revoke_key(session: Session, *, key_id: int, revoked_by: str | None) -> ApiKeyModel:
    """Revoke a key (and so every session signed in with it); 409 if it was revoked before."""
    changed = session.execute(update(ApiKeyModel).where(ApiKeyModel.id == key_id, ApiKeyModel.revoked_at.is_(None))
                              .values(revoked_at=utcnow(), revoked_by=revoked_by)
                              .execution_options(synchronize_session=False))
    if changed.rowcount != 1:
        session.rollback()
        get_key(session, key_id=key_id)
        raise Conflict(f"key {key_id} is already revoked")
    session.commit()
    return session.get(ApiKeyModel, key_id, populate_existing=True)


def is_active(key: ApiKeyModel, now: dt.datetime) -> bool:
    """Neither revoked nor expired at ``now``."""
    return key.revoked_at is None and (key.expires_at is None or key.expires_at > now)


def key_for(session: Session, *, credential: str) -> tuple[ApiKeyModel | None, str]:
    """The active key ``credential`` is, or None and why not (``unknown``, ``revoked``, ``expired``).

    A malformed or unknown key is still hashed and compared, so that the answer takes the same
    time whether or not its prefix exists.
    """
    prefix = credentials.key_prefix(credential)
    key = None if prefix is None else session.scalar(select(ApiKeyModel).where(ApiKeyModel.prefix == prefix))
    matches = credentials.same_digest(credential, key.secret_hash if key is not None else "0" * 64)
    if key is None or not matches:
        return None, "unknown"
    if key.revoked_at is not None:
        return None, "revoked"
    if not is_active(key, utcnow()):
        return None, "expired"
    return key, ""


def create_session(session: Session, *, key: ApiKeyModel | None, credential_hash: str, name: str, role: str,
                   ttl_s: float) -> tuple[SessionModel, str]:
    """Store a dashboard session for ``key`` (None: the API token); returns its row and its cookie value.

    It expires after ``ttl_s`` or with its key, whichever comes first. Sessions expired for more than
    a day are deleted here (bounded: only those).
    """
    now = utcnow()
    expires_at = now + dt.timedelta(seconds=ttl_s)
    if key is not None and key.expires_at is not None:
        expires_at = min(expires_at, key.expires_at)
    session.execute(delete(SessionModel).where(SessionModel.expires_at < now - _SESSION_RETENTION))
    token = credentials.new_session_token()
    row = SessionModel(token_hash=credentials.digest(token), key_id=None if key is None else key.id,
                       credential_hash=credential_hash, name=name, role=role, csrf_token=credentials.new_csrf_token(),
                       created_at=now, expires_at=expires_at)
    session.add(row)
    session.commit()
    return row, token


def session_for(session: Session, *, token: str) -> tuple[SessionModel | None, ApiKeyModel | None]:
    """The live session whose cookie value is ``token`` and its key (None, None when there is none).

    A session is live until its expiry, its sign-out, or its key's revocation or expiry; the
    caller checks a token session against the current API token (:attr:`SessionModel.credential_hash`).
    """
    if len(token) > credentials.MAX_CREDENTIAL_LENGTH:
        return None, None
    found = session.execute(select(SessionModel, ApiKeyModel)
                            .outerjoin(ApiKeyModel, ApiKeyModel.id == SessionModel.key_id)
                            .where(SessionModel.token_hash == credentials.digest(token))).first()
    if found is None:
        return None, None
    row, key = found
    now = utcnow()
    if row.revoked_at is not None or row.expires_at <= now or (key is not None and not is_active(key, now)):
        return None, None
    return row, key


def get_session(session: Session, *, session_id: int) -> SessionModel | None:
    """The session row ``session_id`` (None if there is none)."""
    return session.get(SessionModel, session_id)


def end_session(session: Session, *, session_id: int) -> None:
    """Sign a session out: it is refused from the next request on."""
    session.execute(update(SessionModel).where(SessionModel.id == session_id, SessionModel.revoked_at.is_(None))
                    .values(revoked_at=utcnow()).execution_options(synchronize_session=False))
    session.commit()
