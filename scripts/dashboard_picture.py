"""Make the README's picture of the dashboard: docs/dashboard.png.

    .venv/bin/python scripts/dashboard_picture.py [--out docs/dashboard.png]

Starts ``polsearch serve`` on a temporary database (bench/live_server.py), runs a short CMA-ES
hover job (10 s hovers in moderate turbulence, 8 PEGASUS scenarios, 8 held out, 20
iterations), and photographs its job page in headless Chromium (Debian's ``chromium``, driven by
Playwright) at 1280 x 900.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from live_server import served  # noqa: E402
from polsearch.service.cli.client import Client  # noqa: E402

JOB = {"name": "hover-cmaes-moderate", "algorithm": {"name": "cmaes", "params": {"popsize": 12, "sigma0": 0.1}},
       "objective": {"name": "helicopter-hover", "params": {"duration_s": 10, "wind_mps": 3,
                                                             "turbulence": "moderate"}},
       "pegasus": {"scenarios": 8, "validation": 8, "resample": False},
       "budget": {"max_iterations": 20}, "seed": 0}
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "dashboard.png"))
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with served(2) as (base, _), Client(base) as client:
        job = client.wait(client.submit(JOB)["id"], poll_s=1.0)
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(f"{base}/jobs/{job['id']}")
            page.wait_for_selector("#curve .main-svg")
            page.wait_for_timeout(1000)
            page.screenshot(path=args.out)
            browser.close()
    print(f"job {job['id']} ({job['state']}): {args.out}")


if __name__ == "__main__":
    main()
