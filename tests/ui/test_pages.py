"""Every page in a real browser logs no error; the prediction strip is one trace of segments."""

from __future__ import annotations

import csv
import io

import httpx
import pytest

from ingest.simulate import simulate_run, write_log

from .browser import exported, needs_chromium, open_browser, uploaded_run

pytestmark = needs_chromium


def watch_errors(page) -> list[str]:
    """Console errors, uncaught exceptions and failed responses, as they happen."""
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"exception: {e}"))
    page.on(
        "response",
        lambda r: errors.append(f"{r.status} {r.url}") if r.status >= 400 else None,
    )
    return errors


def test_no_page_logs_an_error_and_a_log_uploads_from_the_page(live_server, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    first = uploaded_run(base, tokens, tmp_path / "first.mcap", 6.0, seed=3)
    run_id, source = first["run_id"], first["source"]
    second = tmp_path / "second.mcap"
    write_log(simulate_run(5.0, seed=4, rate_hz=200.0), second, "mcap")
    seen: list[str] = []
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, seen)
        errors = watch_errors(page)
        page.goto(f"{base}/")
        page.fill("#token", tokens["labeler"])
        page.click("#login button")
        row = page.locator(f"tr[data-run='{run_id}']")
        # The file (the name it was uploaded under), robot, recording date and m:ss duration.
        assert first["filename"] == "first.mcap" and source.startswith("logs/")
        expect(row).to_contain_text("first.mcap")
        expect(row).to_contain_text("panda")
        expect(row).to_contain_text("0:06")
        expect(row).to_contain_text(" UTC")

        page.set_input_files("#file", str(second))  # through whichever upload the server has
        page.click("#upload button")
        expect(page.locator("#message")).to_contain_text("ingested run", timeout=120_000)
        expect(page.locator("tr[data-run]")).to_have_count(2)

        row.click()
        page.wait_for_function("() => document.getElementById('plot')?.data?.length >= 28")
        for hash_ in ("#/datasets", "#/models"):
            page.goto(f"{base}/{hash_}")
            expect(page.locator("h2")).to_be_visible()
        page.goto(f"{base}/docs")
        expect(page.locator(".opblock").first).to_be_visible()
        assert errors == []
        assert f"{base}/static/favicon.svg" in seen  # the page names its icon: no /favicon.ico
        assert page.evaluate("() => window.violations") == []
        browser.close()
    assert httpx.get(f"{base}/favicon.ico").headers["content-type"].startswith("image/svg")


# Six overlapping windows (140 ms long, every 70 ms) and, after a gap, a seventh.
CLASSES = ["non_contact"] * 3 + ["intentional"] * 2 + ["non_contact"]
PROBABILITIES = [0.9, 0.8, 0.7, 0.6, 0.8, 0.5]
WINDOWS = [
    {"t_start_ns": k * 70_000_000, "t_end_ns": k * 70_000_000 + 140_000_000, "predicted": c}
    | {"probability": p}
    for k, (c, p) in enumerate(zip(CLASSES, PROBABILITIES, strict=True))
]
WINDOWS.append(
    {"t_start_ns": 10**9, "t_end_ns": 1_140_000_000, "predicted": "collision", "probability": 0.9}
)


def test_prediction_windows_become_one_strip_trace(live_server):
    from playwright.sync_api import sync_playwright

    base, _ = live_server
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        page.goto(f"{base}/")
        page.wait_for_selector("#token")
        strip = page.evaluate(
            """async (windows) => {
            const { asSegments, RunPlot } = await import('/static/plot.js');
            const champion = { name: 'contact-3class', version: 4 };
            const merged = asSegments(windows, champion);
            const info = { t_start_ns: 0, t_end_ns: 2e9 };
            const plot = new RunPlot(document.createElement('div'), info);
            const trace = plot.stripTrace(merged.classes, merged.segments);
            const served = { model: 'm', version: 9, classes: ['a'], segments: [] };
            return { merged, trace, passed: asSegments(served, champion) === served };
        }""",
            WINDOWS,
        )
        browser.close()
    merged = strip["merged"]
    assert merged["model"] == "contact-3class" and merged["version"] == 4
    assert merged["classes"] == ["non_contact", "intentional", "collision"]
    got = [(s["t_start_ns"], s["t_end_ns"], s["predicted"]) for s in merged["segments"]]
    assert got == [
        (0, 280_000_000, "non_contact"),
        (210_000_000, 420_000_000, "intentional"),
        (350_000_000, 490_000_000, "non_contact"),
        (10**9, 1_140_000_000, "collision"),
    ]
    confidences = [s["confidence"] for s in merged["segments"]]
    assert confidences == pytest.approx([0.8, 0.7, 0.5, 0.9])
    trace = strip["trace"]  # one heatmap: cells between edges, overlaps cut, a gap left empty
    assert trace["type"] == "heatmap" and trace["yaxis"] == "y5"
    assert trace["x"] == pytest.approx([0, 0.28, 0.42, 0.49, 1.0, 1.14])
    assert trace["z"] == [[0, 1, 0, None, 2]]
    assert strip["passed"]  # the server's segments are used as they come


def test_csv_export_link(live_server, tmp_path):
    base, tokens = live_server
    info = uploaded_run(base, tokens, tmp_path / "run.mcap", 8.0, seed=2)
    run_id, t0 = info["run_id"], info["t_start_ns"]
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    labels = f"{base}/api/v1/runs/{run_id}/labels"
    # A server without the CSV export fails here, saying so: the run view links to it.
    probe = httpx.get(labels, params={"format": "csv"}, headers=headers)
    assert probe.status_code == 200, f"GET .../labels?format=csv: {probe.status_code} {probe.text}"
    assert probe.headers["content-type"].startswith("text/csv"), probe.headers["content-type"]
    body = {"start_ns": t0 + 2 * 10**9, "end_ns": t0 + 3 * 10**9 + 7, "label": "incidental_link6"}
    assert httpx.post(labels, headers=headers, json=body).status_code == 201
    saved = exported(base, tokens["labeler"], run_id, "#export-csv", tmp_path)
    assert saved.name.endswith(".csv")
    (row,) = list(csv.DictReader(io.StringIO(saved.read_text())))
    assert (int(row["start_ns"]), int(row["end_ns"]), row["label"]) == tuple(body.values())


def test_models_page_shows_each_versions_recipe_and_confusion_table(
    live_server, api_settings, tmp_path
):
    """A model trained for seconds on simulated runs: its row names the recipe, and its
    confusion matrix is a table headed by the class names, holding the API's counts."""
    from playwright.sync_api import expect, sync_playwright

    from api.services.training import train_model
    from api.services.workspace import Workspace
    from trainer.train import TrainConfig

    from ..trainer.simulated import build_source_and_target

    base, tokens = live_server
    ws = Workspace(api_settings)
    build_source_and_target(ws, tmp_path, 20.0)
    config = TrainConfig(arch="conv1d", objective="triplet", epochs=2, seed=5, classifier_epochs=5)
    train_model(ws, "source", None, config)
    ws.close()
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    (version,) = httpx.get(f"{base}/api/v1/models/contact-3class/versions", headers=headers).json()
    classes, matrix = version["metrics"]["classes"], version["metrics"]["confusion_matrix"]
    assert sum(map(sum, matrix)) > 0  # a matrix of zeros would not tell the cells apart

    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        errors = watch_errors(page)
        page.goto(f"{base}/")
        page.fill("#token", tokens["viewer"])
        page.click("#login button")
        expect(page.locator("h2")).to_have_text("Runs")  # logged in: the hash is ours to set
        page.goto(f"{base}/#/models")
        row = page.locator("table[data-model='contact-3class'] tr[data-version='1']")
        expect(row).to_be_visible()
        recipe = row.locator("dl.recipe").inner_text().split("\n")
        shown = dict(zip(recipe[::2], recipe[1::2], strict=True))
        table = row.locator("table.confusion")
        header = table.locator("thead th[scope=col]").all_inner_texts()
        row_names = table.locator("tbody th[scope=row]").all_inner_texts()
        cells = [
            [int(n) for n in tr.locator("td").all_inner_texts()]
            for tr in table.locator("tbody tr").all()
        ]
        assert page.evaluate("() => window.violations") == []
        assert errors == []
        browser.close()
    assert shown == {
        "arch": "conv1d",
        "loss": "triplet",
        "target": "3class",
        "head": "finetune",
        "epochs": "2",
        "seed": "5",
        "dataset": "source@1",
    }
    assert header == row_names == classes == ["non_contact", "intentional", "collision"]
    assert cells == matrix
