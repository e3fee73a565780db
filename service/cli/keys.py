"""``polsearch keys create|list|revoke``: API keys, straight against the database (no server needed).

Like ``polsearch db upgrade``, these take ``--database-url`` (default ``$POLSEARCH_DATABASE_URL``), so the
first admin key can be made before any server runs. ``create`` prints the key on stdout, once: it is
stored only as a hash. Revoking takes effect on the next request of every server on the database.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import re
from typing import Any, Callable

from polsearch.service.auth.roles import ROLES

_DURATION = re.compile(r"^(\d+(?:\.\d+)?)([smhd])$")
_SECONDS = {"s": 1, "m": 60, "h": 3600, "d": 86400}


def duration(text: str) -> dt.timedelta:
    """argparse type: a duration such as ``90d``, ``12h``, ``30m`` or ``45s``."""
    match = _DURATION.match(text.strip())
    if not match or float(match.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive duration like 90d, 12h, 30m or 45s, got {text!r}")
    return dt.timedelta(seconds=float(match.group(1)) * _SECONDS[match.group(2)])


def key_name(text: str) -> str:
    """argparse type: a key name as the API accepts it."""
    from polsearch.service.api.keys import NAME_PATTERN

    if not re.match(NAME_PATTERN, text):
        raise argparse.ArgumentTypeError(f"must be 1 to 100 letters, digits and . _ @ - (starting with a letter or "
                                         f"digit), got {text!r}")
    return text


def _with_database(args: argparse.Namespace, run_service: Callable[[Callable[[], Any]], int],
                   work: Callable[[Any], None]) -> int:
    """Run ``work(session)`` on the database of ``--database-url`` (its schema migrated or checked, as ``serve``)."""
    from polsearch.service.config import Settings
    from polsearch.service.storage.db import prepare, session_factory

    def call() -> None:
        settings = Settings(**({"database_url": args.database_url} if args.database_url else {}))
        engine = prepare(settings)
        try:
            with session_factory(engine)() as session:
                work(session)
        finally:
            engine.dispose()

    return run_service(call)


def _row(key: Any) -> dict[str, Any]:
    from polsearch.service.api.keys import key_public

    return key_public(key).model_dump(mode="json")


def add_commands(sub: Any, run_service: Callable[[Callable[[], Any]], int], info: Callable[[str], None],
                 error: type[Exception]) -> None:
    """Add ``keys create|list|revoke`` to the subcommands ``sub``; ``error`` is the CLI's one-line failure."""
    from polsearch.service.errors import ServiceError

    def create(args: argparse.Namespace) -> int:
        from polsearch.service.storage import keys
        from polsearch.service.storage.models import utcnow

        def work(session: Any) -> None:
            expires_at = None if args.expires_in is None else utcnow() + args.expires_in
            row, secret = keys.create_key(session, name=args.name, role=args.role, expires_at=expires_at,
                                          created_by="cli")
            info(f"created key {row.id} ({row.name}, {row.role}, prefix {row.prefix}"
                 f"{', expires ' + row.expires_at.isoformat(timespec='seconds') + ' UTC' if row.expires_at else ''}); "
                 "this is the only time it is shown:")
            print(secret)

        return _with_database(args, run_service, work)

    def listing(args: argparse.Namespace) -> int:
        from polsearch.service.storage import keys

        def work(session: Any) -> None:
            rows = [_row(key) for key in keys.list_keys(session)]
            if args.json:
                print(json.dumps(rows, indent=2))
                return
            print(f"{'id':>4}  {'name':<20} {'role':<7} {'prefix':<13} {'state':<8} {'created':<20} expires")
            for row in rows:
                state = "active" if row["active"] else ("revoked" if row["revoked_at"] else "expired")
                print(f"{row['id']:>4}  {row['name']:<20} {row['role']:<7} {row['prefix']:<13} {state:<8} "
                      f"{row['created_at'][:19]:<20} {(row['expires_at'] or 'never')[:19]}")

        return _with_database(args, run_service, work)

    def revoke(args: argparse.Namespace) -> int:
        from polsearch.service.storage import keys

        def work(session: Any) -> None:
            try:
                key = keys.revoke_key(session, key_id=keys.find_key(session, id_or_prefix=args.key).id,
                                      revoked_by="cli")
            except ServiceError as exc:
                raise error(str(exc)) from None
            info(f"revoked key {key.id} ({key.name}, prefix {key.prefix})")

        return _with_database(args, run_service, work)

    parser = sub.add_parser("keys", help="API keys: create, list, revoke (against the database)",
                            description="API keys, managed against the database like 'db upgrade': "
                                        "no server is needed, so the first admin key can be made before one runs.")
    commands = parser.add_subparsers(dest="keys_command", required=True, metavar="KEYS_COMMAND")
    p = commands.add_parser("create", help="create a key and print it (only this once)",
                            description="Create an API key and print it on stdout; only its hash is stored.")
    p.add_argument("name", type=key_name, help="its name: the owner of the jobs, studies and sweeps it creates")
    p.add_argument("--role", choices=ROLES, required=True,
                   help="read: reads; submit: also creates, and changes its own; admin: everything")
    p.add_argument("--expires-in", type=duration, default=None, metavar="DURATION",
                   help="it stops working after this long, e.g. 90d, 12h (default: never)")
    p.set_defaults(func=create)
    p = commands.add_parser("list", help="list the keys (never their secrets)", description="List the API keys.")
    p.add_argument("--json", action="store_true", help="as JSON")
    p.set_defaults(func=listing)
    p = commands.add_parser("revoke", help="revoke a key by id or prefix",
                            description="Revoke an API key: refused from the next request on, by every server.")
    p.add_argument("key", metavar="ID_OR_PREFIX", help="the key's id or its prefix (from 'keys list')")
    p.set_defaults(func=revoke)
    for p in commands.choices.values():
        p.add_argument("--database-url", default=None,
                       help="database URL (default: $POLSEARCH_DATABASE_URL or sqlite:///./polsearch.db)")
