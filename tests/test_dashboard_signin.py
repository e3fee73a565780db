"""The dashboard under protected reads in real headless Chromium: sign in with a key, see the data, cancel your own.

Two submit keys, alice and bob, made in the database before the server starts (as
``polsearch keys create`` would). Every page's data needs a sign-in; after it the
pages show it, the cancel button appears on alice's own running job and not on bob's.
"""

from __future__ import annotations

import re
from typing import Iterator

import httpx
import pytest

from tests.conftest import LiveServer, make_database, start_server
from tests.service_helpers import make_key, wait_for
from tests.test_dashboard import ARTIFACTS, SLOW_JOB, browser, open_page, page, points_of  # noqa: F401 (fixtures)

CURVE_JOB = {"name": "alice-curve", "algorithm": {"name": "cem", "params": {"popsize": 4}},
             "objective": {"name": "sphere", "params": {"dimension": 3}},
             "pegasus": {"scenarios": 1, "validation": 1}, "budget": {"max_iterations": 4}, "seed": 0}


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    """A live server under protected reads, and the keys of alice and bob (submit)."""
    tmp = tmp_path_factory.mktemp("team")
    with make_database("sqlite", tmp) as url:
        made = {name: make_key(url, name, "submit")[1] for name in ("alice", "bob")}
        live = start_server(url, tmp, POLSEARCH_PROTECT_READS="true")
        try:
            yield live, made
        finally:
            live.stop()


@pytest.fixture(scope="module")
def server(team) -> LiveServer:
    return team[0]


def as_key(team, name: str) -> httpx.Client:
    server, made = team
    return httpx.Client(base_url=server.url, timeout=60, headers={"Authorization": f"Bearer {made[name]}"})


def test_sign_in_shows_the_data_and_cancel_only_on_ones_own_job(page, team):
    server, made = team
    with as_key(team, "alice") as alice, as_key(team, "bob") as bob:
        curve_job = wait_for(alice, alice.post("/v1/jobs", json=CURVE_JOB).raise_for_status().json()["id"])
        assert curve_job["state"] == "succeeded", curve_job["error"]
        mine = alice.post("/v1/jobs", json=SLOW_JOB).raise_for_status().json()
        theirs = bob.post("/v1/jobs", json=SLOW_JOB).raise_for_status().json()
        try:
            assert httpx.get(f"{server.url}/v1/jobs/{mine['id']}").status_code == 401  # no data without a key
            page.goto(f"/jobs/{curve_job['id']}")
            page.wait_for_url(re.compile(r"/signin\?next=%2Fjobs%2F"))  # the page's data asked for a sign-in
            page.fill("#key", made["alice"])
            page.click("#submit")
            page.wait_for_url(re.compile(rf"/jobs/{curve_job['id']}$"))
            page.wait_for_selector('body[data-loaded="true"]')
            assert points_of(page, "#curve", series="incumbent") == [4]  # the curve, drawn from protected reads
            assert "alice (submit)" in page.inner_text("#identity")
            page.screenshot(path=ARTIFACTS / "signed-in-job.png", full_page=True)

            open_page(page, "/")
            assert page.locator(f'tr[data-job-id="{theirs["id"]}"]').count() == 1  # every owner's jobs are listed
            assert "bob" in page.locator(f'tr[data-job-id="{theirs["id"]}"]').inner_text()

            open_page(page, f"/jobs/{theirs['id']}")
            assert page.locator("#cancel").is_hidden()  # bob's: no cancel button for alice
            open_page(page, f"/jobs/{mine['id']}")
            page.wait_for_selector("#cancel:not(.hidden)")
            page.click("#cancel")
            page.wait_for_selector('#state [data-state="cancelled"]', timeout=60_000)
            cancelled = alice.get(f"/v1/jobs/{mine['id']}").json()
            assert cancelled["state"] == "cancelled" and cancelled["cancelled_by"] == "alice"
            assert bob.get(f"/v1/jobs/{theirs['id']}").json()["cancel_requested"] is False

            page.click("#sign-out")
            page.wait_for_url(re.compile(r"/signin\?next="))  # the reload's data needs a sign-in again
        finally:
            bob.post(f"/v1/jobs/{theirs['id']}/cancel")
            alice.post(f"/v1/jobs/{mine['id']}/cancel")
