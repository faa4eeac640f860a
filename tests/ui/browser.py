"""For the browser tests: Debian's chromium through Playwright, a log uploaded over HTTP."""

from __future__ import annotations

import os
import time
from pathlib import Path

import httpx
import pytest

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SAMPLE_NS = 5_000_000

if os.environ.get("CI") and not Path(CHROMIUM).exists():
    raise RuntimeError(f"{CHROMIUM} is missing in CI: .ci/run should have installed it")
needs_chromium = pytest.mark.skipif(
    not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed (.ci/run installs it)"
)


def upload(base: str, token: str, path: Path, **form: str) -> str:
    headers = {"Authorization": f"Bearer {token}"}
    with path.open("rb") as f:
        job_id = httpx.post(
            f"{base}/api/v1/runs",
            headers=headers,
            files={"file": (path.name, f)},
            data=form,
            timeout=60,
        ).json()["job_id"]
    for _ in range(600):
        job = httpx.get(f"{base}/api/v1/jobs/{job_id}", headers=headers).json()
        if job["state"] == "succeeded":
            return job["result"]["run_ids"][0]
        assert job["state"] != "failed", job
        time.sleep(0.05)
    raise AssertionError("ingest did not finish")


def axis(page) -> dict:
    """Where the first plot's x axis lies on the page, and which seconds it spans."""
    return page.evaluate("""() => {
        const gd = document.getElementById('plot'), xa = gd._fullLayout.xaxis;
        const ya = gd._fullLayout.yaxis, box = gd.getBoundingClientRect();
        return {left: box.left + xa._offset, width: xa._length, top: box.top + ya._offset,
                height: ya._length, r0: xa.range[0], r1: xa.range[1]};
    }""")


def drag(page, ax: dict, a: float, b: float) -> tuple[float, float]:
    """Drag across fractions a..b of the axis; returns the seconds under the mouse."""
    y = ax["top"] + ax["height"] / 2
    xa, xb = ax["left"] + a * ax["width"], ax["left"] + b * ax["width"]
    page.mouse.move(xa, y)
    page.mouse.down()
    page.mouse.move(xb, y, steps=12)
    page.mouse.up()
    seconds = lambda px: ax["r0"] + (px - ax["left"]) / ax["width"] * (ax["r1"] - ax["r0"])  # noqa: E731
    return seconds(xa), seconds(xb)


# Playwright's init script runs before the page's own and is exempt from its CSP.
WATCH = """window.violations = [];
document.addEventListener('securitypolicyviolation',
    (e) => window.violations.push(e.violatedDirective + ' ' + e.blockedURI));"""


def open_browser(pw, base: str, seen: list[str]):
    browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.add_init_script(WATCH)
    page.on("request", lambda request: seen.append(request.url))
    return browser, page


def uploaded_run(base: str, tokens: dict, path: Path, seconds: float, seed: int) -> dict:
    """A simulated 200 Hz log of that many seconds, uploaded by the admin: the run's record."""
    from ingest.simulate import simulate_run, write_log

    write_log(simulate_run(seconds, seed=seed, rate_hz=200.0), path, "mcap")
    run_id = upload(base, tokens["admin"], path)
    headers = {"Authorization": f"Bearer {tokens['admin']}"}
    return httpx.get(f"{base}/api/v1/runs/{run_id}", headers=headers).json()


def login_and_open(page, base: str, token: str, run_id: str) -> None:
    """Logs in on the page and opens the run from the runs table, waiting for its plots."""
    page.goto(f"{base}/")
    page.fill("#token", token)
    page.click("#login button")
    page.click(f"tr[data-run='{run_id}']")
    page.wait_for_function("() => document.getElementById('plot')?.data?.length >= 28")


def exported(base: str, token: str, run_id: str, link: str, folder: Path) -> Path:
    """Clicks the run view's export link; the file the browser saved."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        login_and_open(page, base, token, run_id)
        with page.expect_download() as download:
            page.click(link)
        saved = folder / download.value.suggested_filename
        download.value.save_as(saved)
        browser.close()
    return saved
