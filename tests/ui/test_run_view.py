"""The run view in a real browser: navigation fetches detail, the region list, label export."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import httpx
import pytest

from .browser import exported, login_and_open, needs_chromium, open_browser, uploaded_run

pytestmark = needs_chromium
SECONDS = 120.0  # 24,000 samples at 200 Hz: the whole run is downsampled, a quarter less so


@pytest.fixture
def long_run(live_server, tmp_path):
    """A 120 s run uploaded over HTTP, its API, and its start and end."""
    base, tokens = live_server
    info = uploaded_run(base, tokens, tmp_path / "long.mcap", SECONDS, seed=7)
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    return base, tokens, headers, info["run_id"], info


def view(page) -> dict:
    """The x range shown, and the times of the first trace's points drawn inside it."""
    return page.evaluate("""() => {
        const gd = document.getElementById('plot'), xa = gd._fullLayout.xaxis;
        const [r0, r1] = xa.range, xs = Array.from(gd.data[0].x);
        const ya = gd._fullLayout.yaxis, box = gd.getBoundingClientRect();
        return {r0, r1, xs: xs.filter((x) => x >= r0 && x <= r1), first: xs[0],
                last: xs[xs.length - 1],
                left: box.left + xa._offset, width: xa._length, top: box.top + ya._offset,
                height: ya._length};
    }""")


def wait_for_detail(page, r0: float, r1: float) -> dict:
    """Waits until the view is r0..r1 and the points drawn were fetched for it."""
    page.wait_for_function(
        """([r0, r1]) => { const gd = document.getElementById('plot');
            const [a, b] = gd.layout.xaxis.range, xs = gd.data[0].x, w = r1 - r0;
            return Math.abs(a - r0) < 1e-3 * w && Math.abs(b - r1) < 1e-3 * w
                && xs[0] >= r0 - 0.02 * w && xs[0] <= r0 + 0.02 * w
                && xs[xs.length - 1] >= r1 - 0.02 * w && xs[xs.length - 1] <= r1 + 0.02 * w; }""",
        arg=[r0, r1],
    )
    return view(page)


def test_keys_toolbar_and_wheel_fetch_detail_and_reset_shows_the_whole_run(long_run):
    from playwright.sync_api import sync_playwright

    base, tokens, _, run_id, info = long_run
    span = (info["t_end_ns"] - info["t_start_ns"]) / 1e9
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        login_and_open(page, base, tokens["labeler"], run_id)
        whole = wait_for_detail(page, 0.0, span)

        page.keyboard.press("+")  # each + keeps the middle half of the view
        page.keyboard.press("+")
        lo, hi = 3 * span / 8, 5 * span / 8
        zoomed = wait_for_detail(page, lo, hi)
        before = [x for x in whole["xs"] if lo <= x <= hi]
        assert len(zoomed["xs"]) > 3 * len(before)  # finer detail, fetched for this range
        assert len(zoomed["xs"]) > 0.8 * len(whole["xs"])  # as many points as the whole view had

        page.keyboard.press("ArrowRight")  # a quarter of the view to the right
        width = hi - lo
        wait_for_detail(page, lo + width / 4, hi + width / 4)

        page.mouse.move(zoomed["left"] + zoomed["width"] / 2, zoomed["top"] + 20)
        page.mouse.wheel(0, -400)  # zoom in around the mouse
        page.wait_for_function(
            "(w) => { const [a, b] = document.getElementById('plot').layout.xaxis.range;"
            " return b - a < 0.95 * w; }",
            arg=width,
        )
        r0, r1 = page.evaluate("() => document.getElementById('plot').layout.xaxis.range")
        wait_for_detail(page, r0, r1)

        page.click("[data-title='Reset axes (whole run)']")  # the toolbar's reset button
        reset = wait_for_detail(page, 0.0, span)
        assert reset["first"] < 0.05 and reset["last"] > span - 0.05
        assert len(reset["xs"]) == len(whole["xs"])
        browser.close()


def test_region_list_jumps_and_an_edge_drag_moves_the_label(long_run):
    from playwright.sync_api import expect, sync_playwright

    base, tokens, headers, run_id, info = long_run
    t0 = info["t_start_ns"]
    labels = f"{base}/api/v1/runs/{run_id}/labels"
    first = {"start_ns": t0 + 10 * 10**9, "end_ns": t0 + 12 * 10**9, "label": "intentional_link5"}
    second = {
        "start_ns": t0 + 60 * 10**9,
        "end_ns": t0 + 61_500_000_000,
        "label": "incidental_link6",
    }
    ids = [httpx.post(labels, headers=headers, json=b).json()["label_id"] for b in (first, second)]
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        login_and_open(page, base, tokens["labeler"], run_id)
        rows = page.locator("#regions [data-label]")
        expect(rows).to_have_count(2)
        expect(rows.nth(1)).to_contain_text("incidental_link6")
        expect(rows.nth(1)).to_contain_text("1:00.00")  # start, end, length, annotator
        expect(rows.nth(1)).to_contain_text("1:01.50")
        expect(rows.nth(1)).to_contain_text("1.50 s")
        expect(rows.nth(1)).to_contain_text("labeler-user")

        rows.nth(1).click()  # jumps to the label, a second either side
        shown = wait_for_detail(page, 59.0, 62.5)
        expect(page.locator("#message")).to_contain_text("incidental_link6 selected")

        seconds_to_px = lambda s: shown["left"] + (s - 59.0) / 3.5 * shown["width"]  # noqa: E731
        y = shown["top"] + shown["height"] / 2
        page.mouse.move(seconds_to_px(61.5), y)
        page.mouse.down()
        page.mouse.move(seconds_to_px(62.0), y, steps=8)
        page.mouse.up()
        expect(page.locator("#message")).to_contain_text("moved the end of incidental_link6")
        moved = next(
            x for x in httpx.get(labels, headers=headers).json() if x["label_id"] == ids[1]
        )
        pixel_ns = 3.5e9 / shown["width"]
        assert moved["start_ns"] == second["start_ns"]
        assert abs(moved["end_ns"] - (t0 + 62 * 10**9)) <= 2 * pixel_ns
        history = httpx.get(f"{labels}/{ids[1]}/history", headers=headers).json()
        assert [r["action"] for r in history] == ["create", "update"]
        expect(rows.nth(1)).to_contain_text("1:02.0")

        page.keyboard.press("u")  # the move is undone through the API as well
        expect(page.locator("#message")).to_contain_text("undone")
        back = next(x for x in httpx.get(labels, headers=headers).json() if x["label_id"] == ids[1])
        assert back["end_ns"] == second["end_ns"]

        rows.nth(0).click()
        shown = wait_for_detail(page, 9.0, 13.0)
        seconds_to_px = lambda s: shown["left"] + (s - 9.0) / 4.0 * shown["width"]  # noqa: E731
        page.mouse.move(seconds_to_px(11.5), y)
        page.mouse.down()
        page.mouse.move(seconds_to_px(12.5), y, steps=8)
        page.mouse.up()
        expect(page.locator("#message")).to_contain_text("press 1–5")
        selection = page.evaluate(
            "() => document.getElementById('plot').layout.shapes"
            ".find((s) => s.name === 'selection')"
        )
        assert selection["yref"] == "paper" and selection["y0"] == 0 and selection["y1"] > 0.9
        page.keyboard.press("3")  # overlaps the first label: refused, in seconds, by name
        message = page.locator("#message")
        expect(message).to_contain_text("overlaps label intentional_link5 [10.000 s, 12.000 s)")
        assert not re.search(r"\d{12,}", message.inner_text())  # no nanosecond clock times
        assert "error" in (message.get_attribute("class") or "")
        browser.close()


def test_exported_labels_download_and_import_back(long_run, api_settings, tmp_path):

    base, tokens, headers, run_id, info = long_run
    t0 = info["t_start_ns"]
    labels = f"{base}/api/v1/runs/{run_id}/labels"
    made = [
        {"start_ns": t0 + 5 * 10**9, "end_ns": t0 + 7 * 10**9, "label": "non_contact"},
        {
            "start_ns": t0 + 30 * 10**9 + 1,
            "end_ns": t0 + 31 * 10**9 - 1,
            "label": "incidental_link5",
        },
    ]
    for body in made:
        assert httpx.post(labels, headers=headers, json=body).status_code == 201
    saved = exported(base, tokens["labeler"], run_id, "#export-json", tmp_path)
    got = json.loads(saved.read_text())
    key = lambda x: (x["start_ns"], x["end_ns"], x["label"])  # noqa: E731
    assert sorted(map(key, got)) == sorted(map(key, made))

    for label in httpx.get(labels, headers=headers).json():  # empty the run, then import the file
        httpx.delete(f"{labels}/{label['label_id']}", headers=headers)
    assert httpx.get(labels, headers=headers).json() == []
    command = [sys.executable, "-m", "api", "label", "import", run_id, str(saved), "--json"]
    done = subprocess.run(
        [*command, "--data-dir", str(api_settings.data_dir)],
        capture_output=True,
        text=True,
        env={
            **os.environ,
            **({"CONTACTLAB_DATABASE_URL": url} if (url := api_settings.database_url) else {}),
        },
    )
    assert done.returncode == 0, done.stderr
    assert sorted(map(key, httpx.get(labels, headers=headers).json())) == sorted(map(key, made))
