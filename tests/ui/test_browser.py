"""The web UI in a real browser: Debian's chromium, headless, driven by Playwright."""

from __future__ import annotations

import re
from pathlib import Path

import httpx

from ingest.simulate import simulate_run, write_log

from .browser import SAMPLE_NS, axis, drag, needs_chromium, open_browser, upload

pytestmark = needs_chromium


def test_label_a_run_in_the_browser(live_server, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    log = tmp_path / "run.bag"
    write_log(simulate_run(20.0, seed=5), log, "rosbag1")
    run_id = upload(base, tokens["admin"], log)
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    t0 = httpx.get(f"{base}/api/v1/runs/{run_id}", headers=headers).json()["t_start_ns"]

    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        page.goto(f"{base}/")
        page.fill("#token", tokens["labeler"])
        page.click("#login button")
        page.click(f"tr[data-run='{run_id}']")
        page.wait_for_function(  # functions, not strings: the CSP forbids eval
            "() => document.getElementById('plot') && document.getElementById('plot').data"
            " && document.getElementById('plot').data.length >= 28"
        )
        ax = axis(page)
        mouse_a, mouse_b = drag(page, ax, 0.30, 0.40)
        expect(page.locator("#message")).to_contain_text("press 1–5")
        box = page.evaluate(
            "() => { const s = document.getElementById('plot').layout.selections;"
            " return s[s.length - 1]; }"
        )
        page.keyboard.press("2")
        expect(page.locator("#message")).to_contain_text("labelled intentional_link5")

        (label,) = httpx.get(f"{base}/api/v1/runs/{run_id}/labels", headers=headers).json()
        assert label["label"] == "intentional_link5" and label["annotator"] == "labeler-user"
        selected = sorted([box["x0"], box["x1"]])
        assert abs(label["start_ns"] - (t0 + selected[0] * 1e9)) <= SAMPLE_NS  # within one sample
        assert abs(label["end_ns"] - (t0 + selected[1] * 1e9)) <= SAMPLE_NS
        pixel_s = (ax["r1"] - ax["r0"]) / ax["width"]
        assert abs((label["start_ns"] - t0) / 1e9 - mouse_a) <= 2 * pixel_s  # where the mouse went
        assert abs((label["end_ns"] - t0) / 1e9 - mouse_b) <= 2 * pixel_s

        page.reload()
        page.wait_for_function(
            "() => document.getElementById('plot') && document.getElementById('plot').layout"
            " && (document.getElementById('plot').layout.shapes || []).length > 0"
        )
        shapes = page.evaluate("() => document.getElementById('plot').layout.shapes")
        (region,) = [s for s in shapes if s["name"] == "intentional_link5"]  # one path per label
        starts = [float(m) for m in re.findall(r"M([-\d.e]+),", region["path"])]
        assert any(abs(x - (label["start_ns"] - t0) / 1e9) < 1e-6 for x in starts)

        ax = axis(page)
        drag(page, ax, 0.35, 0.45)  # overlaps the label just made
        expect(page.locator("#message")).to_contain_text("press 1–5")
        page.keyboard.press("4")
        expect(page.locator("#message")).to_contain_text("overlaps label")
        assert len(httpx.get(f"{base}/api/v1/runs/{run_id}/labels", headers=headers).json()) == 1

        middle = (label["start_ns"] + label["end_ns"]) / 2e9 - t0 / 1e9  # click inside the label
        x = ax["left"] + (middle - ax["r0"]) / (ax["r1"] - ax["r0"]) * ax["width"]
        page.mouse.click(x, ax["top"] + ax["height"] / 2)
        expect(page.locator("#message")).to_contain_text("selected: 1–5 relabels")
        page.keyboard.press("5")
        expect(page.locator("#message")).to_contain_text("relabelled as incidental_link6")
        (now,) = httpx.get(f"{base}/api/v1/runs/{run_id}/labels", headers=headers).json()
        assert now["label"] == "incidental_link6" and now["label_id"] == label["label_id"]
        page.keyboard.press("u")  # undo the relabel
        expect(page.locator("#message")).to_contain_text("undone")
        (back,) = httpx.get(f"{base}/api/v1/runs/{run_id}/labels", headers=headers).json()
        assert back["label"] == "intentional_link5"
        screenshot = tmp_path / "run-view.png"
        page.screenshot(path=str(screenshot), full_page=True)
        assert screenshot.stat().st_size > 20_000
        assert page.evaluate("() => window.violations") == []  # Plotly works under the CSP
        browser.close()


# Each would run script if it reached innerHTML: it sets a flag and asks the server for /pwned.
PAYLOAD = "<img src=x onerror=\"window.pwned=1;fetch('/pwned')\">"
TOPIC = "/<img src=y onerror=\"window.pwned=2;fetch('/pwned')\">"


def bag_on_topic(path: Path, seconds: float, topic: str) -> None:
    """A Panda log whose state topic has a name of the uploader's choosing."""
    from rosbags.rosbag1 import Writer

    from ingest.shapes import bundled_typestore
    from ingest.simulate.messages import FRANKA_STATE, serialized_messages

    with Writer(path) as writer:
        conn = writer.add_connection(topic, FRANKA_STATE.msgtype, typestore=bundled_typestore(1))
        for log_ns, raw in serialized_messages(FRANKA_STATE, simulate_run(seconds, seed=6), "ros1"):
            writer.write(conn, log_ns, raw)


def test_stored_markup_is_shown_as_text_and_never_run(live_server, tmp_path):
    """A labeler's upload names its robot with markup; an admin's browser shows it, runs nothing."""
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    log = tmp_path / "run.bag"
    bag_on_topic(log, 3.0, TOPIC)
    run_id = upload(base, tokens["labeler"], log, robot=PAYLOAD)
    seen: list[str] = []
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, seen)
        page.goto(f"{base}/")
        page.fill("#token", tokens["admin"])
        page.click("#login button")
        row = page.locator(f"tr[data-run='{run_id}']")
        expect(row).to_contain_text(PAYLOAD)  # the literal text, as typed
        expect(row).to_contain_text(TOPIC)
        assert row.locator("img").count() == 0
        row.click()
        heading = page.locator("h2")
        # The first champion look-up loads the trainer, which takes a while.
        expect(heading).to_contain_text(f"{PAYLOAD}, {TOPIC}", timeout=60_000)
        assert heading.locator("img").count() == 0
        page.wait_for_function("() => document.getElementById('plot')?.data")
        assert page.evaluate("() => window.pwned") is None
        assert not [url for url in seen if url.endswith("/pwned")]
        assert page.evaluate("() => localStorage.length") == 0  # the token is not kept there
        assert page.evaluate("() => window.violations") == []  # the UI itself needs no exception
        browser.close()


def test_csp_blocks_inline_script(live_server):
    from playwright.sync_api import sync_playwright

    base, _ = live_server
    for path in ("/", "/api/v1/health", "/docs", "/static/app.js"):
        headers = httpx.get(f"{base}{path}").headers
        assert "default-src 'self'" in headers["content-security-policy"], path
        assert "script-src 'self'" in headers["content-security-policy"], path
        assert headers["x-content-type-options"] == "nosniff"
        assert headers["x-frame-options"] == "DENY"
        assert headers["referrer-policy"] == "no-referrer"
    seen: list[str] = []
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, seen)
        page.goto(f"{base}/")
        page.wait_for_selector("#token")
        page.evaluate("""() => { const s = document.createElement('script');
            s.textContent = 'window.inlineRan = 1'; document.body.append(s); }""")
        page.wait_for_function("() => window.violations.length > 0")
        assert page.evaluate("() => window.inlineRan") is None
        assert page.evaluate("() => window.violations")[0].startswith("script-src-elem")
        browser.close()


def test_docs_work_offline_under_the_csp(live_server):
    from playwright.sync_api import expect, sync_playwright

    base, _ = live_server
    seen: list[str] = []
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, seen)
        page.goto(f"{base}/docs")
        expect(page.locator(".opblock").first).to_be_visible()  # Swagger UI drew the operations
        expect(
            page.locator(".opblock-summary-path", has_text="/api/v1/tokens").first
        ).to_be_visible()
        assert all(url.startswith(base) for url in seen), seen  # nothing from a CDN
        assert page.evaluate("() => window.violations") == []
        browser.close()
