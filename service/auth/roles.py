"""Roles and the principal of a request: who it is, what it may do, whose things it may change.

- ``read``: reads (needed only with ``POLSEARCH_PROTECT_READS``).
- ``submit``: also creates jobs, studies and sweeps, evaluates, and cancels, deletes, continues and
  drives (ask/tell) only what it owns.
- ``admin``: everything, for every owner, and manages the keys.
"""

from __future__ import annotations

from dataclasses import dataclass

ROLES = ("read", "submit", "admin")
_RANK = {role: rank for rank, role in enumerate(ROLES)}
# The name of the built-in admin key POLSEARCH_API_TOKEN: what owns the jobs it submits.
API_TOKEN_NAME = "api-token"


@dataclass(frozen=True)
class Principal:
    """The caller of a request.

    ``via`` is how it was told: ``open`` (no authentication configured: everyone is an admin, nothing
    is owned), ``anonymous`` (no credential, on a route open to it), ``token`` (``POLSEARCH_API_TOKEN``),
    ``key`` (an API key as bearer) or ``session`` (a dashboard session cookie).
    """

    name: str | None
    role: str | None
    via: str
    session_id: int | None = None
    csrf_token: str | None = None

    def has(self, role: str) -> bool:
        """Whether this caller's role is ``role`` or above it."""
        return self.role is not None and _RANK[self.role] >= _RANK[role]

    def may_change(self, owner: str | None) -> bool:
        """Whether this caller may cancel, delete, continue or drive something owned by ``owner``."""
        return self.has("admin") or (self.has("submit") and owner is not None and owner == self.name)

    @property
    def owner(self) -> str | None:
        """The owner of what this caller creates (None when nobody is authenticated)."""
        return None if self.via in ("open", "anonymous") else self.name


OPEN = Principal(name=None, role="admin", via="open")
ANONYMOUS = Principal(name=None, role=None, via="anonymous")
