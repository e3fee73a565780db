"""The API fuzzed from its own OpenAPI schema (schemathesis, every phase incl. stateful, one test each) on live servers.

It fails on any 5xx, any answer outside the documented statuses, content
types or headers (a 405's ``Allow``), any body that does not match its
schema, and the other conformance checks. One check is left out:
``positive_data_acceptance``. It wants every schema-valid request accepted, and
some rules span fields and JSON Schema cannot write them: an ``x0`` as long as
the objective's dimension, trial ids that appear once per tell, ``top_directions``
at most ``num_directions``, a hover ``height_m`` above ``min_height_m``, a dimension
within the operator's cap. The service refuses those with a 422 that names the field.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from polsearch.service.config import Settings
from polsearch.service.storage import keys
from polsearch.service.storage.db import prepare, session_factory
from tests.conftest import make_database, start_server

SEED = 20261216
MAX_EXAMPLES = 25  # per operation and phase: ~1,500 requests in all, about a minute here


# One test per phase, each on a server of its own, so that a parallel run spreads them over its workers.
PHASES = ["examples", "coverage", "fuzzing", "stateful"]


# The fuzzing key's id: far from the small ids the fuzzer tries, so that its POST /v1/keys/{key_id}/revoke
# revokes keys it made itself, never the one it runs with.
KEY_ID = 987_654_321


def admin_key(database_url: str) -> str:
    """An admin API key made in the database before the server starts (as ``polsearch keys create`` would)."""
    engine = prepare(Settings(database_url=database_url, auto_migrate=True))
    try:
        with session_factory(engine)() as session:
            row, key = keys.create_key(session, name="fuzzer", role="admin", expires_at=None, created_by="test")
            row.id = KEY_ID
            session.commit()
            return key
    finally:
        engine.dispose()


@pytest.fixture
def server(tmp_path: Path):
    """A live server whose every request needs a key (protected reads), and the admin key the fuzzer sends."""
    with make_database("sqlite", tmp_path) as url:
        key = admin_key(url)
        # the fuzzer signs in with made-up keys: their failures must not rate-limit the key it sends
        live = start_server(url, tmp_path, POLSEARCH_PROTECT_READS="true", POLSEARCH_AUTH_FAILURE_LIMIT="1000000")
        try:
            # the app builds its OpenAPI document at the first request: seconds of CPU on a loaded machine, which
            # schemathesis's 10 s schema read must not include
            httpx.get(f"{live.url}/openapi.json", timeout=120).raise_for_status()
            yield live, key
        finally:
            live.stop()


@pytest.mark.parametrize("phase", PHASES)
def test_no_request_gets_a_5xx_or_an_undocumented_answer(phase, server, tmp_path):
    server, key = server
    cli = Path(sys.executable).with_name("schemathesis")
    command = [str(cli) if cli.exists() else shutil.which("schemathesis") or "schemathesis", "--no-color", "run",
               f"{server.url}/openapi.json", "--header", f"Authorization: Bearer {key}",
               "--seed", str(SEED), "--max-examples", str(MAX_EXAMPLES), "--checks", "all",
               "--exclude-checks", "positive_data_acceptance", "--request-timeout", "30", "--phases", phase]
    run = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=540)
    report = run.stdout[-6000:] + run.stderr[-2000:]
    assert run.returncode == 0, report
    assert "generated" in report and "passed" in report, report
