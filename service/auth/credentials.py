"""API keys and session tokens: how they are made, what of them is stored, how a given one is checked.

A key is ``psk_<prefix>_<secret>``: ``prefix`` (12 hex digits) is public, shown in listings and used
to find the key's row; ``secret`` is 256 random bits (43 URL-safe base64 characters). Only the
SHA-256 of the whole key is stored: the secret is random, so a slow password hash would add nothing
(no dictionary to guess from) but latency to every request. Hashes are compared in constant time.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass

KEY_PREFIX = "psk_"
_PREFIX_HEX = 12
_SECRET_BYTES = 32  # 256 bits
KEY_PATTERN = re.compile(r"^psk_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")
# A key anywhere in a text (a log line): what :func:`redact` hides.
_KEY_ANYWHERE = re.compile(r"psk_[0-9a-f]{12}_[A-Za-z0-9_-]{43}")
# The longest credential worth parsing: a key is 60 characters; anything much longer is no key.
MAX_CREDENTIAL_LENGTH = 512


@dataclass(frozen=True)
class NewKey:
    """A freshly made key: the whole key (shown once), its public prefix and the hash that is stored."""

    key: str
    prefix: str
    secret_hash: str


def digest(text: str) -> str:
    """SHA-256 of ``text`` (UTF-8, any surrogates kept as bytes) in hex."""
    return hashlib.sha256(text.encode("utf-8", "surrogateescape")).hexdigest()


def new_key() -> NewKey:
    """A random API key."""
    prefix = secrets.token_hex(_PREFIX_HEX // 2)
    key = f"{KEY_PREFIX}{prefix}_{secrets.token_urlsafe(_SECRET_BYTES)}"
    return NewKey(key=key, prefix=prefix, secret_hash=digest(key))


def key_prefix(credential: str) -> str | None:
    """The public prefix of a well-formed key, None for anything else."""
    if len(credential) > MAX_CREDENTIAL_LENGTH:
        return None
    match = KEY_PATTERN.match(credential)
    return match.group(1) if match else None


def redact(text: str) -> str:
    """``text`` with the secret of every key in it replaced (its public prefix stays, to tell which key it was)."""
    return _KEY_ANYWHERE.sub(lambda match: match.group(0)[:len(KEY_PREFIX) + _PREFIX_HEX + 1] + "<redacted>", text)


def same_digest(credential: str, stored_hash: str) -> bool:
    """Whether ``credential`` hashes to ``stored_hash``, compared in constant time."""
    return hmac.compare_digest(digest(credential).encode(), stored_hash.encode())


def same_secret(given: str, expected: str) -> bool:
    """Constant-time comparison of two secrets given in clear (the built-in API token)."""
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


def new_session_token() -> str:
    """The opaque value of a session cookie (256 random bits); only its :func:`digest` is stored."""
    return secrets.token_urlsafe(_SECRET_BYTES)


def new_csrf_token() -> str:
    """A session's CSRF token: the dashboard sends it back in ``X-CSRF-Token`` with every change it asks for."""
    return secrets.token_urlsafe(_SECRET_BYTES)
