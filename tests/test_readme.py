"""The README's commands work as written: every CLI line parses, every file it names exists, every URL is a route.

Each ``sh`` block of README.md is read line by line (continuations joined, comments dropped):
``scripts/...`` lines must name an existing script, and ``scripts/polsearch`` lines must parse
with the CLI's own parser; ``curl`` lines must ask for a route the service has, with the
method the line uses and, for ``-d`` bodies, a body the route's schema accepts. The job in the
README's JSON block is a valid job spec that builds.
"""

from __future__ import annotations

import json
import pathlib
import re
import shlex

import pytest

from polsearch.service.api.app import create_app
from polsearch.service.cli.main import build_parser
from polsearch.service.config import Settings
from polsearch.service.launch import registry_for
from polsearch.service.spec import JobSpec, build
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.storage.db import prepare

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.S)


def commands() -> list[list[str]]:
    """Each command of the sh blocks as shell words (comments dropped; continued and quoted lines joined)."""
    out = []
    for block in blocks("sh"):
        pending = ""
        for line in block.replace("\\\n", " ").splitlines():
            pending = f"{pending}\n{line}" if pending else line
            try:
                words = shlex.split(pending, comments=True)
            except ValueError:  # a quotation that goes on on the next line
                continue
            pending = ""
            if words:
                out.append(words)
        assert not pending, f"unclosed quotation in the README: {pending!r}"
    return out


COMMANDS = commands()


def test_the_readme_has_the_set_up_and_the_tour():
    assert ["scripts/polsearch", "serve"] in COMMANDS and ["scripts/test.sh"] in COMMANDS
    assert len(COMMANDS) >= 10
    assert len(README.splitlines()) <= 300  # read in five minutes


@pytest.mark.parametrize("words", [w for w in COMMANDS if w[0].startswith("scripts/")], ids=" ".join)
def test_script_lines_name_scripts_that_exist_and_parse(words):
    script = ROOT / words[0]
    assert script.exists() and script.stat().st_mode & 0o111, words[0]
    if words[0] == "scripts/polsearch":
        args = build_parser().parse_args(words[1:])  # SystemExit (a failure) when it does not parse
        for value in vars(args).values():
            if isinstance(value, str) and value.startswith("examples/"):
                assert (ROOT / value).exists(), value


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    from fastapi.testclient import TestClient

    settings = Settings(database_url=f"sqlite:///{tmp_path_factory.mktemp('readme')}/readme.db")
    with TestClient(create_app(settings=settings, engine=prepare(settings), registry=registry_for(settings))) as c:
        yield c


def route_exists(client, method: str, path: str) -> bool:
    """Whether the OpenAPI document has ``method`` on a path template that ``path`` fills."""
    for template, operations in client.app.openapi()["paths"].items():
        pattern = "^" + re.sub(r"\{[^}]+\}", "[^/]+", template) + "$"
        if re.match(pattern, path) and method.lower() in operations:
            return True
    return path == "/healthz" or path == "/"


CURLS = [w for w in COMMANDS if w[0] == "curl"]


@pytest.mark.parametrize("words", CURLS, ids=" ".join)
def test_curl_lines_ask_for_routes_the_service_has(client, words):
    """Every URL is an operation of the service; every request with a body is answered with a 2xx."""
    method = words[words.index("-X") + 1] if "-X" in words else "GET"
    url = next(w for w in words if w.startswith("http://127.0.0.1:8000"))
    path = url.removeprefix("http://127.0.0.1:8000").split("?")[0]
    assert route_exists(client, method, path), f"{method} {path} is no operation of the service"
    if "-d" in words:
        body = words[words.index("-d") + 1]
        data = json.loads((ROOT / body[1:]).read_text()) if body.startswith("@") else json.loads(body)
        answer = client.request(method, path, json=data)
        assert 200 <= answer.status_code < 300, answer.text


def test_the_job_of_the_readme_validates_and_builds():
    (job,) = [json.loads(b) for b in blocks("json")]
    built = build(JobSpec.model_validate(job), ObjectiveRegistry(entry_points=False), Settings())
    assert built.dimension == 12
