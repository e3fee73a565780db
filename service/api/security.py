"""What keeps the service safe to expose besides its keys (``service.api.auth``): size limit, job cap, bind warning.

- :class:`BodySizeLimit` answers 413 to a body over ``POLSEARCH_MAX_REQUEST_BYTES``
  before the application reads it (declared length, or counted while chunks arrive).
- :func:`limit_active_jobs` answers 429 to a submission while
  ``POLSEARCH_MAX_ACTIVE_JOBS`` jobs are queued or running.
- :func:`exposure_warning`: the text ``serve`` prints when it listens beyond
  the loopback interface with authentication off.
"""

from __future__ import annotations

import ipaddress
import json
from typing import Any, Awaitable, Callable

from fastapi import HTTPException, Request

from polsearch.service.config import Settings
from polsearch.service.storage import store


def limit_active_jobs(request: Request) -> None:
    """Dependency of job submission: 429 while the queued plus running jobs reach the cap.

    A soft cap: two submissions racing for the last place may both get in.
    """
    if request.method != "POST" or request.scope.get("route") is None or request.scope["route"].path != "/v1/jobs":
        return
    settings: Settings = request.app.state.settings
    with request.app.state.sessions() as session:
        active = store.count_active_jobs(session)
    if active >= settings.max_active_jobs:
        raise HTTPException(status_code=429, detail=f"{active} jobs are queued or running, the limit is "
                                                    f"{settings.max_active_jobs} (POLSEARCH_MAX_ACTIVE_JOBS); "
                                                    "wait for some to finish or cancel some")


Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]


class BodySizeLimit:
    """ASGI middleware: 413 for a request body larger than ``max_bytes``; the app never sees it."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: dict[str, Any], receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        chunks, size, more = [], 0, True
        while more:  # read the body here, counting, so that a chunked upload cannot exceed the limit either
            message = await receive()
            if message["type"] != "http.request":
                break
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body, replayed = b"".join(chunks), False

        async def replay() -> dict[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Send) -> None:
        content = json.dumps({"detail": f"request body larger than {self.max_bytes} bytes "
                                        "(POLSEARCH_MAX_REQUEST_BYTES)"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(content)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": content})


def is_loopback(host: str) -> bool:
    """Whether ``host`` only listens on this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str, settings: Settings, *, keys_exist: bool = False) -> str | None:
    """The warning for listening on ``host`` with authentication off (None when it is loopback, or a token,
    protected reads or an API key turn authentication on)."""
    if is_loopback(host) or settings.api_token or settings.protect_reads or keys_exist:
        return None
    return (f"WARNING: polsearch listens on {host}, reachable from other machines, and neither POLSEARCH_API_TOKEN "
            "nor any API key is set: anyone who can reach it can submit, cancel and delete jobs. Create a key "
            "('polsearch keys create NAME --role admin') or set POLSEARCH_API_TOKEN, or bind 127.0.0.1 (the default).")
