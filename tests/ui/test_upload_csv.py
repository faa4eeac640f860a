"""The runs page uploads the paper's authors' CSV recordings with the label their 1s stand for,
through the resumable (tus) upload and through the one-request form alike."""

from __future__ import annotations

import json

import httpx
import pytest

from dataset.schema import CONTACT_LABELS
from tests.conftest import REAL_FILES, real_sample

from .browser import needs_chromium, open_browser
from .test_pages import watch_errors

pytestmark = [needs_chromium, pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)]


def without_resumable_uploads(route) -> None:
    """The server's OpenAPI document less /uploads: the page falls back to POST /runs."""
    spec = route.fetch().json()
    spec["paths"] = {p: v for p, v in spec["paths"].items() if not p.startswith("/api/v1/uploads")}
    route.fulfill(body=json.dumps(spec), content_type="application/json")


def test_a_csv_recording_uploads_from_the_page_with_its_contact_label(live_server):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    link5, link6 = sorted(REAL_FILES)
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        errors = watch_errors(page)
        page.goto(f"{base}/")
        page.fill("#token", tokens["labeler"])
        page.click("#login button")
        assert ".csv" in page.get_attribute("#file", "accept").split(",")
        offered = page.locator("#contact-label option").evaluate_all("os => os.map(o => o.value)")
        assert offered == ["", *CONTACT_LABELS]  # none, or the server's contact labels
        message = page.locator("#message")
        sent: list[str] = []
        page.on("request", lambda r: sent.append(f"{r.method} {r.url.removeprefix(base)}"))
        for name, fallback in ((link6, False), (link5, True)):
            sent.clear()
            if fallback:
                page.route("**/openapi.json", without_resumable_uploads)
                page.reload()
            page.set_input_files("#file", str(real_sample(name)))
            page.select_option("#contact-label", REAL_FILES[name])
            page.click("#upload button")
            expect(message).to_contain_text("ingested run", timeout=120_000)
            run_id = message.inner_text().split()[-1]
            row = page.locator(f"tr[data-run='{run_id}']")
            expect(row).to_contain_text(name)  # the run appears, under its file's name
            expect(row).to_contain_text("100 %")  # labelled whole, by its label column
            labels = httpx.get(f"{base}/api/v1/runs/{run_id}/labels", headers=headers).json()
            assert {i["label"] for i in labels} == {"non_contact", REAL_FILES[name]}
            assert ("POST /api/v1/runs" in sent) == fallback
            assert any(s.startswith("PATCH /api/v1/uploads/") for s in sent) != fallback
        assert errors == []
        browser.close()
    runs = httpx.get(f"{base}/api/v1/runs", headers=headers).json()
    assert sorted(r["filename"] for r in runs) == [link5, link6]
