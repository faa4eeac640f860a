"""A browser upload cut at half way resumes after a reload, from where it stopped (tus)."""

from __future__ import annotations

import httpx

from ingest.simulate import simulate_run, write_log

from .browser import needs_chromium, open_browser

pytestmark = needs_chromium


def test_an_upload_cut_at_half_resumes_after_a_reload(live_server, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    # A server without resumable uploads fails here, saying so: the feature is promised.
    paths = httpx.get(f"{base}/openapi.json").json()["paths"]
    assert "/api/v1/uploads" in paths, "the server has no resumable uploads (/api/v1/uploads)"
    log = tmp_path / "resumed.bag"
    write_log(simulate_run(20.0, seed=8), log, "rosbag1")  # about 50 MB: several 8 MiB chunks
    size = log.stat().st_size
    cut = {"at": None}
    offsets: list[int] = []

    def cut_at_half(route):
        request = route.request
        offset = int(request.headers.get("upload-offset", "-1"))
        if request.method == "PATCH" and cut["at"] is None and offset >= size // 2:
            cut["at"] = offset
            return route.abort("connectionreset")  # the connection drops half way
        return route.continue_()

    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        page.goto(f"{base}/")
        page.fill("#token", tokens["labeler"])
        page.click("#login button")
        page.wait_for_selector("#file")
        page.route("**/api/v1/uploads/**", cut_at_half)
        page.set_input_files("#file", str(log))
        page.click("#upload button")
        expect(page.locator("#message")).to_contain_text("upload again to resume", timeout=60_000)
        assert cut["at"] is not None
        page.unroute("**/api/v1/uploads/**")

        page.reload()  # the tab keeps its token; the upload's URL is in localStorage
        page.on(
            "request",
            lambda r: (
                offsets.append(int(r.headers["upload-offset"])) if r.method == "PATCH" else None
            ),
        )
        page.set_input_files("#file", str(log))
        page.click("#upload button")
        message = page.locator("#message")
        expect(message).to_contain_text("ingested run", timeout=120_000)
        assert offsets[0] == cut["at"]  # resumed where the server stood, not from 0
        assert offsets == sorted(offsets)
        assert page.evaluate("() => localStorage.length") == 0  # forgotten once complete
        run_id = message.inner_text().split()[-1]
        browser.close()
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    run = httpx.get(f"{base}/api/v1/runs/{run_id}", headers=headers).json()
    assert run["samples"] >= 20 * 200 - 5 and run["windows"] > 0
